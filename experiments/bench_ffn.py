"""The encoder's feed-forward block alone, forward and backward, at the training shape: XLA's
dense layers against `mmjax.ffn`'s fused kernels under several tilings (`mmjax.ffn.Tiles`).

    python experiments/bench_ffn.py [--dtype bfloat16] [--tilings default r128w64c64s16n8 ...] [--json F]

One program per row: the block's output and its vjp (the input's and every weight's gradient)
for ``--tokens`` rows of ``--d-model`` (default 61 440 = 5120 samples x 12 tokens, one
minibatch of the default preset, 128 -> 1024 -> 128), activations and matmul operands in
``--dtype`` with float32 accumulation, as the model runs them. A tiling is written
``rRwWcCsSnN``: R tokens per program of the forward and input-gradient kernels, W tokens per
inner step and S row splits of the weight-gradient kernel, C hidden units per inner step, N
Triton warps; ``default`` is `mmjax.ffn.default_tiles` of ``--dtype``. A tiling that does not
compile (shared memory, Triton's limits) is reported as such. Each row gives the median seconds
of a call, the block's share of one training iteration (x blocks per iteration: 2 networks x
layers x gradient steps), and the rate on the block's own products (12 x tokens x d_model x
ffn_dim FLOPs for a value and vjp; the kernels recompute the hidden layer on top of that). Off
the GPU the kernels run in Pallas's interpreter: use small ``--tokens`` there, as a check that
the script runs.
"""

from __future__ import annotations

import argparse
import datetime
import json
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from mmjax import config as C  # noqa: E402
from mmjax import ffn  # noqa: E402
from profile_iteration import median_call_s  # noqa: E402

TILING = re.compile(r"r(\d+)w(\d+)c(\d+)s(\d+)n(\d+)")
DEFAULT_TILINGS = ("default", "r64w32c32s16n4", "r128w32c32s16n4", "r64w64c64s16n4", "r128w64c64s16n8",
                   "r64w32c64s16n4", "r128w128c64s8n8", "r64w64c128s8n8")


def parse_tiling(text: str) -> ffn.Tiles | None:
    """A tiling, or None for the dtype's default (resolved once the dtype is known)."""
    if text == "default":
        return None
    m = TILING.fullmatch(text)
    if not m:
        raise argparse.ArgumentTypeError(f"a tiling is 'default' or rRwWcCsSnN, e.g. r64w32c32s16n4 (got {text!r})")
    return ffn.Tiles(*(int(v) for v in m.groups()))


def name_of(tiles: ffn.Tiles) -> str:
    return "r{}w{}c{}s{}n{}".format(*tiles)


def dense_block(x, w1, b1, w2, b2, dtype):
    """The XLA block as the model runs it: operands in ``dtype``, float32 accumulation."""
    h = jnp.dot(x.astype(dtype), w1.astype(dtype), preferred_element_type=jnp.float32) + b1
    h = jnp.maximum(h, 0.0).astype(dtype)
    return (jnp.dot(h, w2.astype(dtype), preferred_element_type=jnp.float32) + b2).astype(x.dtype)


def _relative_difference(a, b) -> float:
    """Largest |a - b| relative to b's largest magnitude."""
    a, b = a.astype(jnp.float32), b.astype(jnp.float32)
    return float(jnp.max(jnp.abs(a - b)) / (jnp.max(jnp.abs(b)) + 1e-12))


def value_and_vjp(block):
    def run(x, w1, b1, w2, b2, dy):
        y, vjp = jax.vjp(block, x, w1, b1, w2, b2)
        return y, vjp(dy)
    return run


def main(argv=None) -> int:
    model = C.ModelConfig()
    ppo = C.PPOConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tokens", type=int, default=ppo.minibatch_size * 12)
    p.add_argument("--d-model", type=int, default=model.d_model)
    p.add_argument("--ffn-dim", type=int, default=model.ffn_dim)
    p.add_argument("--dtype", choices=("float32", "bfloat16"), default="bfloat16")
    p.add_argument("--tilings", nargs="+", type=parse_tiling, default=[parse_tiling(t) for t in DEFAULT_TILINGS])
    p.add_argument("--no-xla", action="store_true", help="skip the XLA dense block's row")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)

    dtype = jnp.dtype(args.dtype)
    default = ffn.default_tiles(args.dtype)
    tilings = list(dict.fromkeys(t or default for t in args.tilings))  # each tiling once, in order
    # blocks per training iteration: actor and critic, each num_layers blocks, once per gradient step
    per_iteration = 2 * model.num_layers * ppo.epochs * ppo.num_minibatches
    flops = 12 * args.tokens * args.d_model * args.ffn_dim
    keys = jax.random.split(jax.random.key(0), 6)
    d, f = args.d_model, args.ffn_dim
    inputs = (jax.random.normal(keys[0], (args.tokens, d), dtype), jax.random.normal(keys[1], (d, f)) / d ** 0.5,
              jnp.zeros((f,)), jax.random.normal(keys[2], (f, d)) / f ** 0.5, jnp.zeros((d,)),
              jax.random.normal(keys[3], (args.tokens, d), dtype))
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}, "
          f"{datetime.date.today()}; {args.tokens} tokens, {d} -> {f} -> {d}, {args.dtype}; "
          f"{per_iteration} blocks per training iteration", flush=True)
    rows = [("xla", lambda *a: dense_block(*a, dtype))] if not args.no_xla else []
    rows += [(f"fused {name_of(t)}" + (" (default)" if t == default else ""),
              lambda *a, t=t: ffn.fused_ffn(*a, args.dtype, t)) for t in tilings]
    results, reference = [], None
    for name, block in rows:
        try:
            compiled = jax.jit(value_and_vjp(block)).lower(*inputs).compile()
        except Exception as e:  # noqa: BLE001  (a tiling Triton refuses is a result, not a crash)
            print(f"{name:<32} does not compile: {str(e).splitlines()[0][:160]}", flush=True)
            results.append({"name": name, "error": str(e).splitlines()[0][:400]})
            continue
        out = jax.block_until_ready(compiled(*inputs))
        if reference is None:
            reference = out
        error = max(_relative_difference(a, b)
                    for a, b in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(reference)))
        s = median_call_s(compiled, inputs, args.repeats)
        row = {"name": name, "seconds": s, "iteration_s": s * per_iteration, "tflops": flops / s / 1e12,
               "max_rel_diff_vs_first": error}
        results.append(row)
        print(f"{name:<32} {s * 1e3:8.3f} ms  {row['iteration_s']:6.3f} s per iteration  "
              f"{row['tflops']:6.1f} TFLOP/s  (max relative difference to the first row {error:.1e})", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
