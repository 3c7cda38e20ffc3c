#!/usr/bin/env bash
# The learning-parity experiment (BENCHMARKS.md, "Learning parity"): four runs of the same seed on
# one GPU, side by side, each to STOP iterations of 81 920 samples (default 35) with the default
# preset's 1e8-step learning-rate schedule, scored by reference_mean_return and the periodic
# evaluation:
#   A  the default preset
#   B  A with JAX's default matmul precision in the physics (TF32 on NVIDIA GPUs)
#   C  the reference's batch shape at 256 envs x 320 steps (32 x 2560 is slower still)
#   D  A with spread episode phases
# and two throughput levers that change what is computed, run only when named in RUNS:
#   E  A with bf16 activations in the encoder (--model.activation-dtype bfloat16)
#   F  A with the constraint solver capped at 4 iterations (--env.solver-iterations 4)
#   G  every measured throughput lever at once: E and F with the fused feed-forward kernels
#   H  A keeping the 24 nearest contacts per env (--env.max-contacts 24; `exact` needs no curve:
#      it computes what A computes)
#   I  the levers whose curves stayed inside A's spread, together: E's bf16 activations with the
#      fused feed-forward kernels (their bf16 tiling) and H's 24-contact cap
# A-G keep every contact (--env.max-contacts None), as A-D were measured before the env's default
# became the exact cap, so that the table holds one physics program.
#
#     ROBOTS=../shared/unimals_100/train OUT=runs/parity TIME_MIN=9 bash experiments/learning_parity.sh
#
# Calling it again with the same OUT resumes every run that has not reached STOP (a device call
# of TIME_MIN minutes each time: the runs checkpoint and stop before it ends), then draws
# OUT/parity.png and writes its table at equal env steps, OUT/parity.md, with
# `python -m mmjax.metrics compare`. RUNS="A D" runs a subset (default A B C D; RUNS="A E F G H I" the levers).
# NGPU=N overrides the number of GPUs found by nvidia-smi (runs are spread over the first N).
# On one GPU, one run per call (RUNS=A, then RUNS=B, ... with the same OUT) costs about the same
# card time as four at once (a lone run steps at ~14 000 env steps/s on an H100, four together at
# ~15 000) and loses less when a lent machine is taken back: B alone took 262 s with its compile
# (A and D are the same size), C steps about three times slower (BENCHMARKS.md, "B to 35 iterations").
set -uo pipefail
cd "$(dirname "$0")/.."
ROBOTS=${ROBOTS:-../shared/unimals_100/train}
OUT=${OUT:-runs/parity}
STOP=${STOP:-35}
TIME_MIN=${TIME_MIN:-9}
# denser than the presets' 50 (mmjax.config.EVAL_EVERY): a lone evaluation (1000 sequential
# steps) is ~21 % of a run's device time at 10 on an H100 (BENCHMARKS.md, "B to 35 iterations")
EVAL_EVERY=${EVAL_EVERY:-10}
PY=${PYTHON:-python}
RUNS=${RUNS:-A B C D}
mkdir -p "$OUT"
declare -A FLAGS=(
  [A]="--env.max-contacts None"
  [B]="--env.max-contacts None --env.physics-precision default"
  [C]="--env.max-contacts None --envs 256 --ppo.rollout-steps 320"
  [D]="--env.max-contacts None --env.spread-phases True"
  [E]="--env.max-contacts None --model.activation-dtype bfloat16"
  [F]="--env.max-contacts None --env.solver-iterations 4"
  [G]="--env.max-contacts None --model.activation-dtype bfloat16 --model.ffn-impl fused --env.solver-iterations 4"
  [H]="--env.max-contacts 24"
  [I]="--env.max-contacts 24 --model.activation-dtype bfloat16 --model.ffn-impl fused"
)
for name in $RUNS; do
  [[ -v FLAGS[$name] ]] || { echo "RUNS: unknown run '$name' (choose from A B C D E F G H I)" >&2; exit 2; }
done
# On a machine with several GPUs each run gets its own card (round-robin), so the runs go in
# parallel and each one's env steps/s is a lone run's; with one GPU they share it.
NGPU=${NGPU:-$(nvidia-smi -L 2>/dev/null | grep -c '^GPU')}
i=0
for name in $RUNS; do
  run="$OUT/$name"
  card=""
  (( ${NGPU:-0} > 1 )) && card="CUDA_VISIBLE_DEVICES=$(( i % NGPU ))"
  i=$(( i + 1 ))
  if [[ -f $run/config.json ]]; then
    args=(--resume "$run")
  else
    # shellcheck disable=SC2206
    args=(--preset default --out "$run" --eval-every "$EVAL_EVERY" --eval-trials 2 --keep-checkpoints 1
          --checkpoint-every 5 ${FLAGS[$name]})
  fi
  # shellcheck disable=SC2086
  env $card $PY -m mmjax.train "${args[@]}" --robots "$ROBOTS" --stop-after "$STOP" --time-limit-min "$TIME_MIN" \
    --progress False > "$OUT/$name.log" 2>&1 &
done
wait
tail -n 3 "$OUT"/?.log
declare -A LABELS=([A]="A default" [B]="B physics TF32" [C]="C 256x320" [D]="D spread phases"
                   [E]="E bf16 activations" [F]="F solver cap 4" [G]="G bf16 + fused FFN + solver cap 4"
                   [H]="H contact cap 24" [I]="I bf16 + fused FFN + contact cap 24")
dirs=() labels=()
for name in $RUNS; do dirs+=("$OUT/$name"); labels+=("${LABELS[$name]}"); done
$PY -m mmjax.metrics compare "${dirs[@]}" --labels "${labels[@]}" --out "$OUT/parity.png" \
  --title "learning parity, $STOP iterations"
# runs that shared a card step slower than alone: say so beside the table's env steps/s
shared=$(( ${NGPU:-0} > 1 ? NGPU : 1 ))
n=$(wc -w <<< "$RUNS")
if (( n > shared )); then
  echo "note: $n runs shared $shared device(s) in this call, so their env steps/s are not a lone run's" | tee -a "$OUT/parity.md"
fi
