"""The encoder's feed-forward block, y = relu(x W1 + b1) W2 + b2, as fused kernels whose wide
hidden layer never reaches device memory.

Under XLA the block writes its (tokens, ffn_dim) hidden activations to memory in the forward
pass, keeps them for the backward pass and reads and writes several more tensors of that size
there; at the default sizes (128 -> 1024 -> 128) those tensors are most of the bytes a gradient
step moves. Here the forward kernel walks the hidden units in chunks, each chunk's activations
staying on chip, and the backward pass recomputes them the same way (two kernels: one
for the input's gradient, one for the weights'), so the block costs half again its matrix
products and almost none of its memory traffic.

The kernels are Pallas programs for the GPU on Pallas's Triton backend (JAX 0.11 deprecates it
in favour of Mosaic GPU; it is there in every JAX this project supports); on other backends the
same programs run in Pallas's interpreter (exact, slow: for tests). Inputs are float32 or bfloat16; the products
run in `matmul_dtype` with float32 accumulation, at JAX's default precision (TF32 for float32 on
NVIDIA GPUs, like the XLA block's), so the result equals the XLA block's up to the order of
summation. No dropout inside the block (the encoder's default): it would need the hidden layer's
masks.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pl_triton


class Tiles(NamedTuple):
    """The kernels' tile sizes (powers of two >= 16 for Triton's products, except ``splits`` and
    ``warps``), a choice of speed only: every tiling computes the same products, summed in
    another order."""

    rows: int = 64  # tokens per program of the forward and input-gradient kernels
    weight_rows: int = 32  # tokens per inner step of the weight-gradient kernel
    chunk: int = 32  # hidden units per inner step (at most ffn_dim)
    splits: int = 16  # row ranges of the weight-gradient kernel, partial sums added after it
    warps: int = 4  # Triton warps per program


# float32 operands: sized so that a program's operands, double-buffered, stay well inside an
# H100's shared memory (~130 KB of its 227). bf16 operands take half the bytes, so their programs
# hold twice the tokens and hidden units; of the tilings timed on the block alone
# (experiments/bench_ffn.py, BENCHMARKS.md) this was the fastest.
TILES = Tiles()
TILES_BY_DTYPE = {"float32": TILES, "bfloat16": Tiles(rows=128, weight_rows=128, chunk=64, splits=8, warps=8)}


def default_tiles(matmul_dtype: str) -> Tiles:
    """The kernels' tiling for operands of this dtype (another dtype: float32's, the largest case)."""
    return TILES_BY_DTYPE.get(str(jnp.dtype(matmul_dtype)), TILES)


_F32 = jnp.float32
_T = (((1,), (1,)), ((), ()))  # a @ b.T
_TA = (((0,), (0,)), ((), ()))  # a.T @ b


def _dot(a, b, dims=(((1,), (0,)), ((), ()))):
    return lax.dot_general(a, b, dims, preferred_element_type=_F32)


def _use_triton() -> bool:
    """Compile the kernels for the GPU (else Pallas interprets them)."""
    return jax.default_backend() == "gpu"


def _call(kernel, out_shape, grid, num_warps):
    interpret = not _use_triton()
    return pl.pallas_call(
        kernel,
        out_shape=out_shape,
        grid=grid,
        interpret=interpret,
        compiler_params=None if interpret else pl_triton.CompilerParams(num_warps=num_warps, num_stages=2),
    )


def _forward_kernel(x_ref, w1_ref, b1_ref, w2_ref, b2_ref, y_ref, *, tiles, dt):
    chunk = tiles.chunk
    rows = pl.ds(pl.program_id(0) * tiles.rows, tiles.rows)
    x = x_ref[rows, :].astype(dt)

    def body(c, acc):
        hidden = pl.ds(c * chunk, chunk)
        h = jnp.maximum(_dot(x, w1_ref[:, hidden].astype(dt)) + b1_ref[hidden][None, :], 0.0)
        return acc + _dot(h.astype(dt), w2_ref[hidden, :].astype(dt))

    acc = lax.fori_loop(0, w1_ref.shape[1] // chunk, body, jnp.zeros((tiles.rows, y_ref.shape[1]), _F32))
    y_ref[rows, :] = (acc + b2_ref[...][None, :]).astype(y_ref.dtype)


def _input_grad_kernel(x_ref, dy_ref, w1_ref, b1_ref, w2_ref, dx_ref, *, tiles, dt):
    chunk = tiles.chunk
    rows = pl.ds(pl.program_id(0) * tiles.rows, tiles.rows)
    x = x_ref[rows, :].astype(dt)
    dy = dy_ref[rows, :].astype(dt)

    def body(c, acc):
        hidden = pl.ds(c * chunk, chunk)
        w1 = w1_ref[:, hidden].astype(dt)
        pre = _dot(x, w1) + b1_ref[hidden][None, :]
        dh = jnp.where(pre > 0, _dot(dy, w2_ref[hidden, :].astype(dt), _T), 0.0)
        return acc + _dot(dh.astype(dt), w1, _T)

    acc = lax.fori_loop(0, w1_ref.shape[1] // chunk, body, jnp.zeros((tiles.rows, dx_ref.shape[1]), _F32))
    dx_ref[rows, :] = acc.astype(dx_ref.dtype)


def _weight_grad_kernel(x_ref, dy_ref, w1_ref, b1_ref, w2_ref, dw1_ref, db1_ref, dw2_ref, *, tiles, dt):
    # program (c, s): hidden units [c*chunk, (c+1)*chunk) over the s-th range of rows
    chunk, step = tiles.chunk, tiles.weight_rows
    c, split = pl.program_id(0), pl.program_id(1)
    d_model = x_ref.shape[1]
    steps = x_ref.shape[0] // (step * tiles.splits)
    hidden = pl.ds(c * chunk, chunk)
    w1 = w1_ref[:, hidden].astype(dt)
    b1 = b1_ref[hidden][None, :]
    w2 = w2_ref[hidden, :].astype(dt)

    def body(t, carry):
        dw1, db1, dw2 = carry
        rows = pl.ds((split * steps + t) * step, step)
        x = x_ref[rows, :].astype(dt)
        dy = dy_ref[rows, :].astype(dt)
        pre = _dot(x, w1) + b1
        dh = jnp.where(pre > 0, _dot(dy, w2, _T), 0.0)
        h = jnp.maximum(pre, 0.0).astype(dt)
        return (
            dw1 + _dot(x, dh.astype(dt), _TA),
            db1 + jnp.sum(dh, axis=0, keepdims=True),
            dw2 + _dot(h, dy, _TA),
        )

    init = (jnp.zeros((d_model, chunk), _F32), jnp.zeros((1, chunk), _F32), jnp.zeros((chunk, d_model), _F32))
    dw1, db1, dw2 = lax.fori_loop(0, steps, body, init)
    dw1_ref[pl.ds(split * d_model, d_model), hidden] = dw1
    db1_ref[pl.ds(split, 1), hidden] = db1
    dw2_ref[pl.ds(split * w1_ref.shape[1] + c * chunk, chunk), :] = dw2


def _fit(tiles: Tiles, ffn_dim: int) -> Tiles:
    return tiles._replace(chunk=min(tiles.chunk, ffn_dim))


def size_problems(d_model: int, ffn_dim: int, tiles: Tiles = TILES) -> list[str]:
    """The kernels' tiles are powers of two of at least 16 (Triton's matrix products)."""
    sizes = (("d_model", d_model), ("ffn_dim", ffn_dim), ("tiles.rows", tiles.rows),
             ("tiles.weight_rows", tiles.weight_rows), ("tiles.chunk", tiles.chunk))
    out = [f"the fused feed-forward block needs {name} a power of two >= 16 (got {n})"
           for name, n in sizes if n < 16 or n & (n - 1)]
    return out + [f"the fused feed-forward block needs tiles.{name} >= 1 (got {n})"
                  for name, n in (("splits", tiles.splits), ("warps", tiles.warps)) if n < 1]


def _padded_rows(a, tiles: Tiles):
    """(a as (rows, last axis) padded with zero rows to whole tiles of every kernel and split,
    the rows a had). Zero rows add nothing to the weight gradients."""
    a2 = a.reshape(-1, a.shape[-1])
    block = math.lcm(tiles.rows, tiles.weight_rows * tiles.splits)
    rows = -(-a2.shape[0] // block) * block
    return jnp.pad(a2, ((0, rows - a2.shape[0]), (0, 0))), a2.shape[0]


def fused_ffn(x, w1, b1, w2, b2, matmul_dtype: str = "float32", tiles: Tiles | None = None):
    """relu(x @ w1 + b1) @ w2 + b2 over the last axis of x (..., d_model), output x's dtype;
    ``tiles`` None: `default_tiles` of the operands' dtype."""
    return _fused_ffn(x, w1, b1, w2, b2, matmul_dtype, tiles or default_tiles(matmul_dtype))


@functools.partial(jax.custom_vjp, nondiff_argnums=(5, 6))
def _fused_ffn(x, w1, b1, w2, b2, matmul_dtype, tiles):
    return _forward(x, w1, b1, w2, b2, matmul_dtype, tiles)


def _forward(x, w1, b1, w2, b2, matmul_dtype, tiles):
    d_model, ffn_dim = w1.shape
    if problems := size_problems(d_model, ffn_dim, tiles):
        raise ValueError(problems[0])
    tiles = _fit(tiles, ffn_dim)
    xp, n = _padded_rows(x, tiles)
    rows = xp.shape[0]
    kernel = functools.partial(_forward_kernel, tiles=tiles, dt=jnp.dtype(matmul_dtype))
    y = _call(kernel, jax.ShapeDtypeStruct((rows, d_model), x.dtype), (rows // tiles.rows,), tiles.warps)(xp, w1, b1, w2, b2)
    return y[:n].reshape(x.shape)


def _fused_ffn_fwd(x, w1, b1, w2, b2, matmul_dtype, tiles):
    return _forward(x, w1, b1, w2, b2, matmul_dtype, tiles), (x, w1, b1, w2, b2)


def _fused_ffn_bwd(matmul_dtype, tiles, residuals, dy):
    x, w1, b1, w2, b2 = residuals
    d_model, ffn_dim = w1.shape
    dt = jnp.dtype(matmul_dtype)
    tiles = _fit(tiles, ffn_dim)
    splits = tiles.splits
    (xp, n), (dyp, _) = _padded_rows(x, tiles), _padded_rows(dy, tiles)
    rows = xp.shape[0]
    dx = _call(
        functools.partial(_input_grad_kernel, tiles=tiles, dt=dt),
        jax.ShapeDtypeStruct((rows, d_model), x.dtype), (rows // tiles.rows,), tiles.warps,
    )(xp, dyp, w1, b1, w2)
    dw1, db1, dw2 = _call(
        functools.partial(_weight_grad_kernel, tiles=tiles, dt=dt),
        (
            jax.ShapeDtypeStruct((splits * d_model, ffn_dim), _F32),
            jax.ShapeDtypeStruct((splits, ffn_dim), _F32),
            jax.ShapeDtypeStruct((splits * ffn_dim, d_model), _F32),
        ),
        (ffn_dim // tiles.chunk, splits), tiles.warps,
    )(xp, dyp, w1, b1, w2)
    dw1 = dw1.reshape(splits, d_model, ffn_dim).sum(0).astype(w1.dtype)
    dw2 = dw2.reshape(splits, ffn_dim, d_model).sum(0).astype(w2.dtype)
    db2 = jnp.sum(dyp.astype(_F32), axis=0)  # the zero rows add nothing
    return dx[:n].reshape(x.shape), dw1, db1.sum(0).astype(b1.dtype), dw2, db2.astype(b2.dtype)


_fused_ffn.defvjp(_fused_ffn_fwd, _fused_ffn_bwd)
