#!/usr/bin/env bash
# Reproduce the numbers of BENCHMARKS.md, section by section, on the machine it runs on.
#
#     bash experiments/reproduce_benchmarks.sh [SECTION ...]      # default: all GPU sections
#     ROBOTS=../shared/unimals_100/train OUT=bench_out bash experiments/reproduce_benchmarks.sh profile
#
# Sections (each writes OUT/SECTION.log, and JSON/CSV/PNG where its script makes them):
#   template     padding statistics of the template                      (CPU, seconds)
#   groups       the template's size if the robots were split into 2/4/6 groups (CPU, seconds)
#   equivalence  template vs native MuJoCo on every robot                (CPU, ~5 min per 100 robots)
#   terrain      MJX vs MuJoCo C contacts on generated terrain, per task (CPU, minutes)
#   solver       what C's solver / line search need, the template check with the env's line-search
#                cap, and the padded batch with MuJoCo's 50 vs 10 line-search iterations
#   contacts     the contact cap (--env.max-contacts): the template check with "exact", the 2048-env
#                pair ls10 / capexact / cap32 / cap24, and the trainer's iteration without a cap, with
#                exact (the default) and with 24, float32 and bf16-activation model (one process each),
#                and run G's levers as one iteration without and with exact
#   env          padded 100-robot batch vs native MJX on the largest robot, 4k-64k envs
#   scaling      env steps/s vs number of envs (1k-64k) and vs K robots (10, 100, 1000 generated)
#   model        the model side alone: forward and gradient step at full f32 precision, JAX's
#                default precision, bf16 operands, bf16 activations, no dropout, elementwise
#                attention, the fused FFN kernels (checked against the dense layers first), with
#                XLA's FLOPs and the achieved rate; the fused kernels' Triton lowering, and the
#                feed-forward block alone under the kernels' tilings (bench_ffn)
#   profile      where an iteration's time goes (rollout / update / iteration, float32 vs
#                bfloat16, PROFILE_SHAPES) and env-only steps/s of every task, one process each
#   train        the default training run on the robots, TIME_MIN minutes
#   ft1e8        the 1e8-step run on flat terrain (issue 21), TIME_MIN minutes a call: continued from
#                FT_RUN or from the pack kept in FT_PACK, then packed into OUT/ft_1e8_run
#   vt1e8, obstacles1e8  the same run on variable terrain / obstacles: continued from /tmp/vt
#                (/tmp/obstacles) or from the pack experiments/vt_1e8_run (obstacles_1e8_run)
#                when one is kept, else started; packed into OUT/vt_1e8_run (obstacles_1e8_run)
#   baselines    MetaMorph vs MLP vs GNN vs NM (BASELINES) at an equal budget of BUDGET env steps
#   ft2escape    the paper's transfer study on the 1e8 run's checkpoint (issue 21): fine-tuning it vs
#                training from scratch on the escape task, ESC_BUDGET env steps each, ESC_MIN minutes a
#                call (run again to go on), in ESC_OUT, after unpacking into it the finished runs
#                kept in ESC_RUNS; its figure and curves (no checkpoints) packed into OUT/ft2escape.tgz
#   zeroshot     the trained run on the test robots and the six variant kinds, into ZS_OUT; a call
#                again with the same ZS_OUT goes on where a cut-off one stopped (per action mode).
#                A ZS_OUT outside OUT (a device machine's /tmp, kept while it is warm) is also
#                packed, without its variants, into OUT/zero_shot.tgz: few files to bring back
#   trace        a jax.profiler trace of one warm default iteration, by phase and op category
#   precision    the template's float32 error against MuJoCo C at JAX's default matmul precision
#                (TF32 on NVIDIA GPUs) and at highest (the env's default), first 25 robots
#   physics      MJX's forward stages timed one by one at the training batch (2048 envs)
#   eval         the periodic evaluation alone (one episode per robot) beside the default iteration,
#                one process: what --eval-every costs
#   parity       the learning-parity runs A/B/C/D (experiments/learning_parity.sh; call again
#                to resume them); RUNS="E F H" and RUNS="G" the throughput levers' curves,
#                RUNS="I" the levers whose curves held, together (E-I, read from the environment)
#   checkpoint   the default run's carry in memory, part by part, and its Orbax checkpoint on disk
#                after 20 env steps: what a resume on another machine moves (CPU, minutes)
#   warp         MJX's Warp backend on the GPU (needs warp-lang): the template check on Warp and
#                the 2048-env pair ls10 / warpls10 with XLA's command buffers off (Warp needs it),
#                beside ls10 with them on (the trainer's setting), each its own process
#   brax         Brax's own PPO (experiments/brax_ppo.py, needs the [brax] extra) beside mmjax's
#                MetaMorph and MLP at an equal budget of BRAX_BUDGET env steps, and their figure
# "all" = env scaling model profile train baselines zeroshot (the accelerator sections).
#
# Variables: ROBOTS (training robots; default the unimals_100 benchmark files when present, else
# the bundled robots), OUT (default bench_out), TIME_MIN (train, default 8), BUDGET (baselines,
# default 800000), BASELINE_SHAPE (baselines' envs and rollout steps, default
# "--envs 1024 --ppo.rollout-steps 20": 39 iterations of 20 480 samples in 0.8 M steps; "" = the
# default preset's shape), SWEEP_MIN (baselines: minutes for one call, then call again to resume;
# default 0 = no limit), BASELINES (baselines: the variants, default "metamorph mlp gnn nm"; a
# subset per session, the figure of all of them then by sweep_baselines.py --plot-only),
# PROFILE_SHAPES (profile: NxT shapes, default 2048x40; e.g. "2048x40 16384x5"), SEEDS
# (baselines, default "0"), TRIALS (zeroshot, default 10), MAX_ENVS (zeroshot: envs per batch,
# default 8192), ZS_RUN (the run zeroshot evaluates, default OUT/train_ft; e.g. OUT/baselines/metamorph/seed_0), TRAIN_FLAGS (more
# `python -m mmjax.train` flags for train and baselines, e.g. "--model.matmul-dtype bfloat16"),
# BRAX_BUDGET (brax, default 5242880: 64 iterations of the default preset, 16 Brax epochs of 4),
# FT_RUN (ft1e8: the run folder, default /tmp/ft), FT_PACK (ft1e8: the pack it continues from,
# default experiments/ft_1e8_run), ZS_OUT (zeroshot: its folder, default OUT/zero_shot), ZS_MIN
# (zeroshot: stop after that many minutes, keeping the modes and the batches of MAX_ENVS episodes
# it finished; run again to go on), ESC_ROBOTS (ft2escape: the robots, default ROBOTS), ESC_BUDGET
# (ft2escape: env steps per run, default 4000000), ESC_MIN (ft2escape: minutes for one call, both
# runs together; default 0 = no limit), ESC_OUT (ft2escape: its folder, default /tmp/ft2escape),
# ESC_RUNS (ft2escape: a .tgz of runs of the study that finished on an earlier machine, unpacked into
# ESC_OUT where it lacks them and where they were trained to ESC_BUDGET, so only the rest is trained; default
# experiments/ft2escape/runs.tgz, '' for none).
# Timed pieces take a file lock (MMJAX_BENCH_LOCK) so that concurrent benchmark processes compile
# together but never time together.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-bench_out}
mkdir -p "$OUT"
if [[ -z "${ROBOTS:-}" ]]; then
  if [[ -d ../shared/unimals_100/train ]]; then ROBOTS=../shared/unimals_100/train; else ROBOTS=unimals/data/train; fi
fi
TIME_MIN=${TIME_MIN:-8}
BUDGET=${BUDGET:-800000}
BASELINE_SHAPE=${BASELINE_SHAPE-"--envs 1024 --ppo.rollout-steps 20"}
SWEEP_MIN=${SWEEP_MIN:-0}
BASELINES=${BASELINES:-"metamorph mlp gnn nm"}
SEEDS=${SEEDS:-0}
TRIALS=${TRIALS:-10}
TRAIN_FLAGS=${TRAIN_FLAGS:-}
MAX_ENVS=${MAX_ENVS:-8192}
ZS_RUN=${ZS_RUN:-$OUT/train_ft}
ZS_OUT=${ZS_OUT:-$OUT/zero_shot}
FT_RUN=${FT_RUN:-/tmp/ft}
FT_PACK=${FT_PACK:-experiments/ft_1e8_run}
BRAX_BUDGET=${BRAX_BUDGET:-5242880}
ESC_ROBOTS=${ESC_ROBOTS:-$ROBOTS}
ESC_BUDGET=${ESC_BUDGET:-4000000}
ESC_MIN=${ESC_MIN:-0}
ESC_OUT=${ESC_OUT:-/tmp/ft2escape}
ESC_RUNS=${ESC_RUNS-experiments/ft2escape/runs.tgz}
export MMJAX_BENCH_LOCK=${MMJAX_BENCH_LOCK:-$OUT/.bench.lock}
export XLA_PYTHON_CLIENT_PREALLOCATE=${XLA_PYTHON_CLIENT_PREALLOCATE:-false}
PY=${PYTHON:-python}
sections=("$@")
if [[ ${#sections[@]} -eq 0 || "${sections[0]}" == all ]]; then
  sections=(env scaling model profile train baselines zeroshot)
fi

run() {  # run NAME CMD...: echo the command, tee its output to OUT/NAME.log
  local name=$1; shift
  echo "== $name: $*" | tee "$OUT/$name.log"
  "$@" 2>&1 | tee -a "$OUT/$name.log"
}

unpack_run() {  # unpack_run NAME RUN PACK: the run into RUN from the pack PACK, unless RUN holds it
  if [[ ! -f "$2/config.json" && -f "$3/manifest.json" ]]; then
    run "$1" $PY -m mmjax.checkpoint unpack "$3" "$2"
  fi
}

long_run() {  # long_run NAME TASK RUN PACK: the default preset's 1e8-step run on TASK, TIME_MIN
  # minutes a call: resumed from RUN when that folder holds it (a warm machine), else from the pack
  # PACK kept in the repository, else started; then packed (pieces of 15 MiB) into the folder of
  # OUT named as PACK is, to replace PACK for the next machine.
  local name=$1 task=$2 dir=$3 pack=$4
  unpack_run "${name}_unpack" "$dir" "$pack"
  if [[ -f "$dir/config.json" ]]; then
    run "$name" $PY -m mmjax.train --resume "$dir" --robots "$ROBOTS" --time-limit-min "$TIME_MIN" --progress False
  else
    # shellcheck disable=SC2086
    run "$name" $PY -m mmjax.train --preset default --task "$task" --robots "$ROBOTS" --out "$dir" \
      --keep-checkpoints 1 --checkpoint-every 10 --time-limit-min "$TIME_MIN" --progress False $TRAIN_FLAGS
  fi
  run "${name}_pack" $PY -m mmjax.checkpoint pack "$dir" "$OUT/${pack##*/}"
}

for section in "${sections[@]}"; do
  case $section in
    template) run template $PY -m mmjax.template info "$ROBOTS" ;;
    groups) run groups $PY experiments/template_groups.py --robots "$ROBOTS" --groups 1 2 4 6 ;;
    equivalence) run equivalence $PY -m mmjax.template check "$ROBOTS" --no-float32 --rollout-steps 0 ;;
    terrain)
      for task in vt obstacles cylinders escape; do
        run "terrain_$task" $PY -m mmjax.envs check-terrain --task "$task" --robots "$ROBOTS" --envs 8 --steps 40
      done ;;
    solver)
      run solver_stats $PY experiments/solver_stats.py --robots "$ROBOTS"
      run solver_check $PY -m mmjax.template check "$ROBOTS" --no-float32 --rollout-steps 0 --ls-iterations 10
      run solver_env $PY experiments/bench_env.py --robots "$ROBOTS" --envs 16384 --steps 10 --repeats 2 \
        --variants default ls10 --json "$OUT/solver_env.json"
      run solver_batch $PY experiments/solver_stats.py --robots "$ROBOTS" --mjx-envs 2048 --steps 60
      run solver_cap $PY experiments/bench_env.py --robots "$ROBOTS" --envs 64 2048 --steps 20 --repeats 3 \
        --variants ls10 solver4 solver2 solver1 --json "$OUT/solver_cap.json"
      for n in 4 8 16; do  # what a solver cap changes against C (first 5 robots)
        run "solver_check_iter$n" $PY -m mmjax.template check "$ROBOTS" --limit 5 --no-float32 --rollout-steps 0 \
          --ls-iterations 10 --solver-iterations "$n" --json || echo "solver cap $n: not exact (the check exits 1)"
      done ;;
    contacts)
      run contacts_check $PY -m mmjax.template check "$ROBOTS" --no-float32 --rollout-steps 0 --ls-iterations 10 \
        --max-contacts exact
      run contacts_check24 $PY -m mmjax.template check "$ROBOTS" --no-float32 --rollout-steps 0 --ls-iterations 10 \
        --max-contacts 24 || echo "contact cap 24: not exact by the check (it exits 1)"
      run contacts_env $PY experiments/bench_env.py --robots "$ROBOTS" --envs 2048 --steps 20 --repeats 3 \
        --variants ls10 capexact cap32 cap24 ls10 --json "$OUT/contacts_env.json"
      run contacts_iteration $PY experiments/profile_iteration.py --robots "$ROBOTS" --pieces env iteration \
        --dtypes float32 --max-contacts none exact 24 --json "$OUT/contacts_iteration.json"
      run contacts_iteration_bf16act $PY experiments/profile_iteration.py --robots "$ROBOTS" --pieces iteration \
        --dtypes bfloat16act --max-contacts none exact 24 --json "$OUT/contacts_iteration_bf16act.json"
      # run G's levers as one full iteration (bf16 activations, fused FFN, solver cap 4), without and
      # with the exact cap
      run contacts_iteration_g $PY experiments/profile_iteration.py --robots "$ROBOTS" --pieces iteration \
        --dtypes bfloat16act_fusedffn --solver-iterations 4 --max-contacts none exact \
        --json "$OUT/contacts_iteration_g.json" ;;
    checkpoint)
      run checkpoint $PY experiments/checkpoint_size.py --robots "$ROBOTS" --steps 20 ;;
    env)
      run env $PY experiments/bench_env.py --robots "$ROBOTS" --envs 4096 16384 65536 --steps 20 \
        --variants native default --json "$OUT/env.json" ;;
    scaling)
      run scaling_envs $PY experiments/bench_env.py --robots "$ROBOTS" --envs 1024 4096 16384 \
        --steps 20 --variants default --json "$OUT/scaling_envs.json"
      # 64k envs x 20 steps would be ~80 s a call: 5 steps, 2 timed calls
      run scaling_envs64k $PY experiments/bench_env.py --robots "$ROBOTS" --envs 65536 --steps 5 --repeats 2 \
        --variants default --json "$OUT/scaling_envs64k.json"
      run scaling_k10 $PY experiments/bench_env.py --robots "$ROBOTS" --limit 10 --envs 16384 --steps 20 \
        --variants default --json "$OUT/scaling_k10.json"
      if [[ ! -d "$OUT/generated_1000/xml" ]]; then
        run generate_1000 $PY -m unimals.generate --n 1000 --seed 1000 --out "$OUT/generated_1000" --quiet
      fi
      run scaling_k1000 $PY experiments/bench_env.py --robots "$OUT/generated_1000" --envs 16384 --steps 20 \
        --variants default --json "$OUT/scaling_k1000.json"
      run plot_scaling $PY experiments/plot_scaling.py "$OUT"/scaling_*.json --out "$OUT/scaling.png" ;;
    model)
      run lower_fused_ffn $PY experiments/lower_fused_ffn.py
      run model $PY experiments/bench_model.py --json "$OUT/bench_model.json"
      run ffn $PY experiments/bench_ffn.py --json "$OUT/bench_ffn.json" ;;
    profile)
      # 17 programs (2 shapes x 2 dtypes x 4 pieces + tasks) did not finish compiling in one
      # 9-minute call on an H100: the training shape only, float32 against bfloat16
      run profile $PY experiments/profile_iteration.py --robots "$ROBOTS" --shapes ${PROFILE_SHAPES:-2048x40} \
        --dtypes float32 bfloat16 bfloat16act --pieces rollout update iteration --repeats 2 --threads 8 \
        --max-contacts none --json "$OUT/profile.json"
      # one task per process: compiled side by side, VT's and obstacles' env programs did not
      # finish compiling in 200 s on an H100 while escape's and cylinders' took 105 s
      for task in ft vt obstacles cylinders escape; do
        run "profile_$task" $PY experiments/profile_iteration.py --robots "$ROBOTS" --shapes --tasks "$task" \
          --task-envs 2048 --task-steps 40 --repeats 2 --max-contacts none --json "$OUT/profile_$task.json"
      done ;;
    trace)
      # first a reduced iteration (10 rollout steps, 1 epoch; its phase times scaled to the full
      # iteration's), whose trace is ~1/10 of the size
      run trace_reduced $PY experiments/profile_trace.py --robots "$ROBOTS" --trace-rollout-steps 10 --trace-epochs 1 \
        --json "$OUT/trace_reduced_f32.json" -- --env.max-contacts None
      # the profile "after": the same reduced iteration with every measured lever (parity run G)
      run trace_reduced_g $PY experiments/profile_trace.py --robots "$ROBOTS" --trace-rollout-steps 10 --trace-epochs 1 \
        --json "$OUT/trace_reduced_g.json" -- --model.activation-dtype bfloat16 --model.ffn-impl fused \
        --env.solver-iterations 4 --env.max-contacts None
      run trace $PY experiments/profile_trace.py --robots "$ROBOTS" --json "$OUT/trace_f32.json" -- --env.max-contacts None
      run trace_bf16 $PY experiments/profile_trace.py --robots "$ROBOTS" --json "$OUT/trace_bf16.json" \
        -- --model.matmul-dtype bfloat16 --env.max-contacts None ;;
    precision)
      for prec in default highest; do
        run "precision_$prec" $PY -m mmjax.template check "$ROBOTS" --limit 25 --rollout-steps 0 \
          --ls-iterations 10 --physics-precision "$prec" --json
      done ;;
    physics)
      run physics $PY experiments/profile_physics.py --robots "$ROBOTS" --first 0 --last 100 --envs 2048 \
        --repeats 3 --ls-iterations 10 ;;
    eval) run eval $PY experiments/profile_iteration.py --robots "$ROBOTS" --pieces iteration eval \
      --dtypes float32 --max-contacts none --json "$OUT/eval.json" ;;
    parity) ROBOTS="$ROBOTS" OUT="$OUT/parity" run parity bash experiments/learning_parity.sh ;;
    warp)
      run warp_jax_cb $PY experiments/bench_env.py --robots "$ROBOTS" --envs 2048 --steps 20 --repeats 3 \
        --variants ls10 --json "$OUT/warp_jax_cb.json"
      XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=" run warp_check $PY -m mmjax.template check \
        "$ROBOTS" --limit 5 --backend warp --rollout-steps 0 --json
      XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=" run warp_pair $PY experiments/bench_env.py \
        --robots "$ROBOTS" --envs 2048 --steps 20 --repeats 3 --variants ls10 warpls10 --json "$OUT/warp_pair.json" ;;
    train)
      # shellcheck disable=SC2086
      run train $PY -m mmjax.train --robots "$ROBOTS" --out "$OUT/train_ft" --time-limit-min "$TIME_MIN" \
        --keep-checkpoints 1 $TRAIN_FLAGS ;;
    ft1e8) long_run ft1e8 ft "$FT_RUN" "$FT_PACK" ;;
    vt1e8) long_run vt1e8 vt /tmp/vt experiments/vt_1e8_run ;;
    obstacles1e8) long_run obstacles1e8 obstacles /tmp/obstacles experiments/obstacles_1e8_run ;;
    ft2escape)
      # The source is the 1e8 run: FT_RUN when the machine holds it, else the pack in the repository.
      unpack_run ft2escape_unpack "$FT_RUN" "$FT_PACK"
      kept=()  # finished runs from an earlier machine, each taken unless ESC_OUT holds it
      if [[ -n "$ESC_RUNS" && -f "$ESC_RUNS" ]]; then kept=(--kept "$ESC_RUNS"); fi
      # shellcheck disable=SC2086
      run ft2escape $PY experiments/finetune_vs_scratch.py --source "$FT_RUN" --out "$ESC_OUT" "${kept[@]}" \
        --time-limit-min "$ESC_MIN" -- --task escape --robots "$ESC_ROBOTS" --total-steps "$ESC_BUDGET" \
        --keep-checkpoints 1 --progress False $TRAIN_FLAGS
      tar -C "$ESC_OUT" --exclude=checkpoints --exclude=tb -czf "$OUT/ft2escape.tgz" . ;;
    baselines)
      # shellcheck disable=SC2086
      run baselines $PY experiments/sweep_baselines.py --variants $BASELINES --seeds $SEEDS \
        --parallel 4 --time-limit-min "$SWEEP_MIN" --out "$OUT/baselines" -- --preset default --robots "$ROBOTS" --task ft \
        --total-steps "$BUDGET" $BASELINE_SHAPE --keep-checkpoints 1 $TRAIN_FLAGS ;;
    brax)
      # shellcheck disable=SC2086
      run brax_mmjax $PY experiments/sweep_baselines.py --variants metamorph mlp --seeds 0 --out "$OUT/brax" -- \
        --preset default --robots "$ROBOTS" --task ft --total-steps "$BRAX_BUDGET" --keep-checkpoints 1 $TRAIN_FLAGS
      run brax_ppo $PY experiments/brax_ppo.py --robots "$ROBOTS" --task ft --num-timesteps "$BRAX_BUDGET" \
        --num-evals 17 --seed 0 --out "$OUT/brax/brax_ppo/seed_0"
      run brax_plot $PY -m mmjax.metrics compare "$OUT/brax/metamorph/seed_0" "$OUT/brax/mlp/seed_0" \
        "$OUT/brax/brax_ppo/seed_0" --labels MetaMorph "mmjax MLP" "Brax PPO (MLP)" --out "$OUT/brax/brax_ppo_ft.png" ;;
    zeroshot)
      # ZS_MIN: stop after that many minutes (a device call's limit); the modes and batches done by
      # then stay in ZS_OUT and are packed, and the same command goes on with the rest.
      limit=(); [[ -n "${ZS_MIN:-}" ]] && limit=(timeout "${ZS_MIN}m")
      status=0
      run zeroshot "${limit[@]}" $PY experiments/zero_shot.py --runs "$ZS_RUN" --labels MetaMorph --task ft \
        --out "$ZS_OUT" --trials "$TRIALS" --per-robot 1 --with-train \
        --train-robots "$ROBOTS" --one-compile --max-envs "$MAX_ENVS" || status=$?
      if [[ $status -eq 124 ]]; then echo "== zeroshot: stopped after ZS_MIN=$ZS_MIN min; run it again to go on" | tee -a "$OUT/zeroshot.log"; fi
      if [[ "$(realpath -m "$ZS_OUT")" != "$(realpath -m "$OUT")"/* && -d "$ZS_OUT" ]]; then
        tar -C "$ZS_OUT" --exclude=./variants -czf "$OUT/zero_shot.tgz" .
      fi
      [[ $status -eq 0 || $status -eq 124 ]] || exit "$status" ;;
    *) echo "unknown section '$section' (see the header of $0)" >&2; exit 2 ;;
  esac
done
echo "== done: ${sections[*]} -> $OUT"
