"""Lower the fused feed-forward kernels (`mmjax.ffn`) to Triton IR for an NVIDIA GPU on a machine
without one: a check that the kernels are within what Pallas's Triton backend can express,
before a GPU call is spent on them (compiling the IR to PTX happens on the GPU).

    python experiments/lower_fused_ffn.py [--gpu H100] [--rows 5120x12]

It exports the value and gradient of the default block's shapes (d_model 128, ffn_dim 1024) for
CUDA, in float32 and bfloat16 operands, and prints the Triton kernels the program calls. JAX
0.11's Triton lowering asks the runtime which GPU to target; it is told `--gpu` instead (older
JAX lowers without it).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

try:  # JAX >= 0.10: the lowering reads the target GPU from here
    from jax._src.pallas.triton import gpu_info
except ImportError:
    gpu_info = None

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mmjax import ffn  # noqa: E402

TRITON_CALL = "__gpu$xla.gpu.triton"


def target(gpu: str, patch=setattr) -> str:
    """Make Pallas lower the kernels with Triton for `gpu` (a `gpu_info.GpuVersion` name; older
    JAX needs no target) on any machine, through `patch(object, name, value)` (a test passes
    its monkeypatch's, which undoes it); returns the target's description."""
    patch(ffn, "_use_triton", lambda: True)  # the Triton path, not the interpreter
    if gpu_info is None:
        return gpu
    info = gpu_info.get_gpu_info_from_version(gpu_info.GpuVersion[gpu])
    patch(gpu_info, "get_gpu_info", lambda: info)  # the GPU Pallas lowers for (no runtime here)
    return f"{gpu}, sm {info.arch_name}"


def triton_kernels(matmul_dtype: str, batch: int = 5120, tokens: int = 12, d_model: int = 128,
                   ffn_dim: int = 1024) -> list[str]:
    """Names of the Triton kernels that the block's value and gradient, exported for CUDA, call."""
    shapes = [(batch, tokens, d_model), (d_model, ffn_dim), (ffn_dim,), (ffn_dim, d_model), (d_model,)]
    loss = lambda *a: jnp.sum(ffn.fused_ffn(*a, matmul_dtype))  # noqa: E731
    exported = jax.export.export(
        jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2, 3, 4))), platforms=["cuda"],
        disabled_checks=[jax.export.DisabledSafetyCheck.custom_call(TRITON_CALL)],
    )(*[jnp.zeros(s, jnp.float32) for s in shapes])
    return [line.split('name = "')[1].split('"')[0] for line in exported.mlir_module().splitlines()
            if TRITON_CALL in line and 'name = "' in line]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--gpu", default="H100", help="a name of gpu_info.GpuVersion (JAX >= 0.10)")
    p.add_argument("--rows", default="5120x12", help="samples x tokens of the block's input")
    p.add_argument("--d-model", type=int, default=128)
    p.add_argument("--ffn-dim", type=int, default=1024)
    args = p.parse_args()
    gpu = target(args.gpu)
    batch, tokens = (int(n) for n in args.rows.split("x"))
    for dt in ("float32", "bfloat16"):
        kernels = triton_kernels(dt, batch, tokens, args.d_model, args.ffn_dim)
        print(f"{dt}: lowered for {gpu}, Triton kernels {kernels}")


if __name__ == "__main__":
    main()
