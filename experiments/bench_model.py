"""The model side of an iteration alone: is the Transformer's PPO step bound by its matmuls?

    python experiments/bench_model.py [--batch 5120] [--rollout-batch 2048] [--steps 16] \
        [--variants highest default bf16 bf16act nodrop elemattn fusedffn fusedffn_bf16act]

Times, on random tokens of the default config's shapes (12 tokens of 52 features, some padded),
(a) ``forward``: actor + critic on a rollout batch, the policy call of one env step, and
(b) ``step``: one gradient step of both networks (value-and-grad of a loss of every output,
plain SGD so XLA cannot drop it) on a PPO minibatch, `--steps` of them in one `lax.scan` so the
launch cost is spread. Variants: ``highest`` f32 matmuls at full precision
(`jax.default_matmul_precision("highest")`), ``default`` JAX's default precision (on NVIDIA
Ampere and later float32 matmuls may run as TF32 on tensor cores), ``bf16``
(`ModelConfig.matmul_dtype = "bfloat16"`, float32 accumulation), ``bf16act`` bf16 operands and
bf16 activations off the residual stream (`ModelConfig.activation_dtype`), ``nodrop`` default precision
without the embedding dropout (what its per-sample masks cost), ``elemattn`` default precision
with the attention's per-head products as fused broadcast-multiply-sums
(`ModelConfig.attention_impl = "elementwise"`), ``fusedffn`` default precision with the
feed-forward layers as `mmjax.ffn`'s kernels (`ModelConfig.ffn_impl = "fused"`),
``fusedffn_bf16act`` that with bf16act. FLOPs are XLA's
`cost_analysis()` of each compiled program; the rate is FLOPs / median seconds.

If the rate at ``default`` is far below the card's TF32 / float32 peak and ``bf16`` gains
little, the step is bound by something other than matmul throughput (elementwise work, memory
traffic, small per-head attention products).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from mmjax import config as C  # noqa: E402
from mmjax.model import ActorCritic, ModelSpec, apply_model, init_params  # noqa: E402
from profile_iteration import _dtypes, median_call_s  # noqa: E402

VARIANTS = ("highest", "default", "bf16", "bf16act", "nodrop", "elemattn", "fusedffn", "fusedffn_bf16act")


def model_config(variant: str, base: ModelSpec) -> ModelSpec:
    if variant in ("bf16", "bf16act"):  # profile_iteration's --dtypes bfloat16 / bfloat16act
        return dataclasses.replace(base, **_dtypes("bfloat16" if variant == "bf16" else "bfloat16act"))
    if variant == "nodrop":
        return dataclasses.replace(base, embed_dropout=0.0)
    if variant == "elemattn":
        return dataclasses.replace(base, attention_impl="elementwise")
    if variant == "fusedffn":
        return dataclasses.replace(base, ffn_impl="fused")
    if variant == "fusedffn_bf16act":
        return dataclasses.replace(base, **_dtypes("bfloat16act_fusedffn"))
    if variant in ("highest", "default"):
        return base
    raise ValueError(f"unknown variant {variant!r}; choose from {VARIANTS}")


def random_inputs(cfg: ModelSpec, batch: int, key):
    """Tokens ~ N(0, 1) and a padding mask with 1 to L real tokens per sample (real first)."""
    k_tok, k_len = jax.random.split(key)
    tokens = jax.random.normal(k_tok, (batch, cfg.max_limbs, cfg.token_dim), jnp.float32)
    num_real = jax.random.randint(k_len, (batch, 1), 1, cfg.max_limbs + 1)
    mask = jnp.arange(cfg.max_limbs)[None, :] >= num_real
    return tokens, mask


def programs(cfg: ModelSpec, batch: int, rollout_batch: int, steps: int):
    """{'forward' | 'step': (timed fn, its args, steps per call, fn of one step or None)} for one
    model config. The one-step fn is what the FLOPs are counted on: XLA's cost analysis counts a
    loop body once. None: the timed program is one step (its compiled program is counted)."""
    model = ActorCritic(cfg)
    params = init_params(model, jax.random.key(0))
    uses_dropout = cfg.uses_dropout

    def forward(params, tokens, mask, key):
        keys = jax.random.split(key, tokens.shape[0]) if uses_dropout else None
        mean, _, value = apply_model(model, params, tokens, mask, None, keys)
        return mean, value

    def loss(params, tokens, mask, key):
        mean, value = forward(params, tokens, mask, key)
        return jnp.mean(jnp.square(mean)) + jnp.mean(jnp.square(value))

    def sgd_step(params, tokens, mask, key):
        g = jax.grad(loss)(params, tokens, mask, key)
        return jax.tree_util.tree_map(lambda a, b: a - 1e-6 * b, params, g)

    def train_steps(params, tokens, mask, key):
        body = lambda p, k: (sgd_step(p, tokens, mask, k), None)
        return jax.lax.scan(body, params, jax.random.split(key, steps))[0]

    roll_in = random_inputs(cfg, rollout_batch, jax.random.key(1))
    mb_in = random_inputs(cfg, batch, jax.random.key(2))
    return {
        "forward": (forward, (params, *roll_in, jax.random.key(3)), 1, None),
        "step": (train_steps, (params, *mb_in, jax.random.key(4)), steps, sgd_step),
    }


def error_vs_dense_ffn(cfg: ModelSpec, batch: int = 512) -> float:
    """Largest difference between a fused-FFN network's outputs (parameter gradients) and the
    dense layers', relative to the largest output (gradient), at `highest` precision (TF32 would
    hide a wrong kernel in its own rounding): the kernels checked on the card they are timed on."""
    dense = dataclasses.replace(cfg, ffn_impl="xla", activation_dtype="float32", matmul_dtype="float32")
    fused = dataclasses.replace(dense, ffn_impl="fused")
    tokens, mask = random_inputs(cfg, batch, jax.random.key(5))
    params = init_params(ActorCritic(dense), jax.random.key(0))

    def outputs_and_grads(c):
        model = ActorCritic(c)
        fn = lambda p: apply_model(model, p, tokens, mask)  # noqa: E731
        loss = lambda p: sum(jnp.sum(jnp.sin(x)) for x in jax.tree_util.tree_leaves(fn(p)))  # noqa: E731
        return jax.jit(lambda p: (fn(p), jax.grad(loss)(p)))(params)

    with jax.default_matmul_precision("highest"):
        a, b = outputs_and_grads(dense), outputs_and_grads(fused)
    errors = []
    for x, y in zip(a, b):  # outputs, then gradients
        xs, ys = jax.tree_util.tree_leaves(x), jax.tree_util.tree_leaves(y)
        scale = max(float(jnp.max(jnp.abs(v))) for v in xs)
        errors.append(max(float(jnp.max(jnp.abs(u - v))) for u, v in zip(xs, ys)) / scale)
    return max(errors)


def compile_program(fn, args):
    return jax.jit(fn).lower(*args).compile()


def flops_of(compiled) -> float:
    """XLA's FLOP count of a compiled program."""
    analysis = compiled.cost_analysis()
    if isinstance(analysis, (list, tuple)):  # older jax: one dict per computation
        analysis = analysis[0] if analysis else {}
    return float((analysis or {}).get("flops", float("nan")))


def time_program(fn, args, repeats: int):
    """(compiled program, compile seconds, median seconds of a call after a warm-up, under the
    bench lock)."""
    t0 = time.perf_counter()
    compiled = compile_program(fn, args)
    compile_s = time.perf_counter() - t0
    return compiled, compile_s, median_call_s(compiled, args, repeats)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, default=5120, help="minibatch of one gradient step (PPO.BATCH_SIZE)")
    p.add_argument("--rollout-batch", type=int, default=2048, help="envs of one policy call")
    p.add_argument("--steps", type=int, default=16, help="gradient steps per timed call (one epoch)")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    for name, value in (("batch", args.batch), ("rollout-batch", args.rollout_batch), ("steps", args.steps),
                        ("repeats", args.repeats)):
        if value < 1:
            p.error(f"--{name} must be >= 1, got {value}")

    device = jax.devices()[0]
    print(f"device: {device.device_kind} ({jax.default_backend()}), jax {jax.__version__}")
    print(f"{'variant':<9} {'piece':<8} {'samples':>8} {'compile s':>9} {'ms/call':>9} {'ms/step':>9} "
          f"{'GFLOP/step':>10} {'TFLOP/s':>8}")
    rows = []
    base = ModelSpec.of(C.default().model)  # flat terrain's inputs: 52 features per token
    for variant in args.variants:
        cfg = model_config(variant, base)
        precision = "highest" if variant == "highest" else None
        if cfg.ffn_impl == "fused":
            try:
                error = error_vs_dense_ffn(cfg)
                print(f"{variant:<9} fused FFN vs dense layers, highest precision: max relative error {error:.2e}",
                      flush=True)
                rows.append(dict(variant=variant, piece="check", max_relative_error=error))
            except Exception as e:
                print(f"{variant:<9} check failed: {type(e).__name__}: {str(e)[:300]}", flush=True)
        with jax.default_matmul_precision(precision):
            for piece, (fn, fn_args, steps, one_step) in programs(
                    cfg, args.batch, args.rollout_batch, args.steps).items():
                try:
                    compiled, compile_s, seconds = time_program(fn, fn_args, args.repeats)
                except Exception as e:  # a variant the backend cannot build must not end the run
                    print(f"{variant:<9} {piece:<8} failed: {type(e).__name__}: {str(e)[:300]}", flush=True)
                    rows.append(dict(variant=variant, piece=piece, error=f"{type(e).__name__}: {e}"[:2000]))
                    continue
                flops = flops_of(compiled if one_step is None else compile_program(one_step, fn_args))
                per_step = seconds / steps
                samples = fn_args[1].shape[0]
                row = dict(variant=variant, piece=piece, samples=samples, compile_s=compile_s,
                           ms_per_call=1e3 * seconds, ms_per_step=1e3 * per_step, gflop_per_step=flops / 1e9,
                           tflop_per_s=flops / per_step / 1e12)
                rows.append(row)
                print(f"{variant:<9} {piece:<8} {samples:>8} {compile_s:>9.1f} {row['ms_per_call']:>9.2f} "
                      f"{row['ms_per_step']:>9.2f} {row['gflop_per_step']:>10.1f} {row['tflop_per_s']:>8.2f}",
                      flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(dict(
            device=device.device_kind, backend=jax.default_backend(), jax=jax.__version__,
            date=datetime.date.today().isoformat(), argv=sys.argv, rows=rows), indent=1))


if __name__ == "__main__":
    main()
