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

import jax
import jax.numpy as jnp
from jax import lax
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pl_triton

# Tiles sized so that a program's operands, double-buffered, stay well inside an H100's shared
# memory in float32 (the largest case): ~130 KB of its 227.
ROWS = 64  # tokens per program of the forward and input-gradient kernels
WEIGHT_ROWS = 32  # tokens per inner step of the weight-gradient kernel
CHUNK = 32  # hidden units per inner step (at most)
SPLITS = 16  # row ranges of the weight-gradient kernel, partial sums added after it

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


def _forward_kernel(x_ref, w1_ref, b1_ref, w2_ref, b2_ref, y_ref, *, chunk, dt):
    rows = pl.ds(pl.program_id(0) * ROWS, ROWS)
    x = x_ref[rows, :].astype(dt)

    def body(c, acc):
        hidden = pl.ds(c * chunk, chunk)
        h = jnp.maximum(_dot(x, w1_ref[:, hidden].astype(dt)) + b1_ref[hidden][None, :], 0.0)
        return acc + _dot(h.astype(dt), w2_ref[hidden, :].astype(dt))

    acc = lax.fori_loop(0, w1_ref.shape[1] // chunk, body, jnp.zeros((ROWS, y_ref.shape[1]), _F32))
    y_ref[rows, :] = (acc + b2_ref[...][None, :]).astype(y_ref.dtype)


def _input_grad_kernel(x_ref, dy_ref, w1_ref, b1_ref, w2_ref, dx_ref, *, chunk, dt):
    rows = pl.ds(pl.program_id(0) * ROWS, ROWS)
    x = x_ref[rows, :].astype(dt)
    dy = dy_ref[rows, :].astype(dt)

    def body(c, acc):
        hidden = pl.ds(c * chunk, chunk)
        w1 = w1_ref[:, hidden].astype(dt)
        pre = _dot(x, w1) + b1_ref[hidden][None, :]
        dh = jnp.where(pre > 0, _dot(dy, w2_ref[hidden, :].astype(dt), _T), 0.0)
        return acc + _dot(dh.astype(dt), w1, _T)

    acc = lax.fori_loop(0, w1_ref.shape[1] // chunk, body, jnp.zeros((ROWS, dx_ref.shape[1]), _F32))
    dx_ref[rows, :] = acc.astype(dx_ref.dtype)


def _weight_grad_kernel(x_ref, dy_ref, w1_ref, b1_ref, w2_ref, dw1_ref, db1_ref, dw2_ref, *, chunk, dt):
    # program (c, s): hidden units [c*chunk, (c+1)*chunk) over the s-th range of rows
    c, split = pl.program_id(0), pl.program_id(1)
    d_model = x_ref.shape[1]
    tiles = x_ref.shape[0] // (WEIGHT_ROWS * SPLITS)
    hidden = pl.ds(c * chunk, chunk)
    w1 = w1_ref[:, hidden].astype(dt)
    b1 = b1_ref[hidden][None, :]
    w2 = w2_ref[hidden, :].astype(dt)

    def body(t, carry):
        dw1, db1, dw2 = carry
        rows = pl.ds((split * tiles + t) * WEIGHT_ROWS, WEIGHT_ROWS)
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
    dw1, db1, dw2 = lax.fori_loop(0, tiles, body, init)
    dw1_ref[pl.ds(split * d_model, d_model), hidden] = dw1
    db1_ref[pl.ds(split, 1), hidden] = db1
    dw2_ref[pl.ds(split * w1_ref.shape[1] + c * chunk, chunk), :] = dw2


def _chunk(ffn_dim: int) -> int:
    return min(CHUNK, ffn_dim)


def size_problems(d_model: int, ffn_dim: int) -> list[str]:
    """The kernels' tiles are powers of two of at least 16 (Triton's matrix products)."""
    return [
        f"the fused feed-forward block needs {name} a power of two >= 16 (got {n})"
        for name, n in (("d_model", d_model), ("ffn_dim", ffn_dim))
        if n < 16 or n & (n - 1)
    ]


def _padded_rows(a):
    """(a as (rows, last axis) padded with zero rows to whole tiles of every kernel and split,
    the rows a had). Zero rows add nothing to the weight gradients."""
    a2 = a.reshape(-1, a.shape[-1])
    block = math.lcm(ROWS, WEIGHT_ROWS * SPLITS)
    rows = -(-a2.shape[0] // block) * block
    return jnp.pad(a2, ((0, rows - a2.shape[0]), (0, 0))), a2.shape[0]


@functools.partial(jax.custom_vjp, nondiff_argnums=(5,))
def fused_ffn(x, w1, b1, w2, b2, matmul_dtype: str = "float32"):
    """relu(x @ w1 + b1) @ w2 + b2 over the last axis of x (..., d_model), output x's dtype."""
    return _forward(x, w1, b1, w2, b2, matmul_dtype)


def _forward(x, w1, b1, w2, b2, matmul_dtype):
    d_model, ffn_dim = w1.shape
    if problems := size_problems(d_model, ffn_dim):
        raise ValueError(problems[0])
    xp, n = _padded_rows(x)
    rows = xp.shape[0]
    kernel = functools.partial(_forward_kernel, chunk=_chunk(ffn_dim), dt=jnp.dtype(matmul_dtype))
    y = _call(kernel, jax.ShapeDtypeStruct((rows, d_model), x.dtype), (rows // ROWS,), 4)(xp, w1, b1, w2, b2)
    return y[:n].reshape(x.shape)


def _fused_ffn_fwd(x, w1, b1, w2, b2, matmul_dtype):
    return _forward(x, w1, b1, w2, b2, matmul_dtype), (x, w1, b1, w2, b2)


def _fused_ffn_bwd(matmul_dtype, residuals, dy):
    x, w1, b1, w2, b2 = residuals
    d_model, ffn_dim = w1.shape
    dt = jnp.dtype(matmul_dtype)
    chunk = _chunk(ffn_dim)
    (xp, n), (dyp, _) = _padded_rows(x), _padded_rows(dy)
    rows = xp.shape[0]
    dx = _call(
        functools.partial(_input_grad_kernel, chunk=chunk, dt=dt),
        jax.ShapeDtypeStruct((rows, d_model), x.dtype), (rows // ROWS,), 4,
    )(xp, dyp, w1, b1, w2)
    dw1, db1, dw2 = _call(
        functools.partial(_weight_grad_kernel, chunk=chunk, dt=dt),
        (
            jax.ShapeDtypeStruct((SPLITS * d_model, ffn_dim), _F32),
            jax.ShapeDtypeStruct((SPLITS, ffn_dim), _F32),
            jax.ShapeDtypeStruct((SPLITS * ffn_dim, d_model), _F32),
        ),
        (ffn_dim // chunk, SPLITS), 4,
    )(xp, dyp, w1, b1, w2)
    dw1 = dw1.reshape(SPLITS, d_model, ffn_dim).sum(0).astype(w1.dtype)
    dw2 = dw2.reshape(SPLITS, ffn_dim, d_model).sum(0).astype(w2.dtype)
    db2 = jnp.sum(dyp.astype(_F32), axis=0)  # the zero rows add nothing
    return dx[:n].reshape(x.shape), dw1, db1.sum(0).astype(b1.dtype), dw2, db2.astype(b2.dtype)


fused_ffn.defvjp(_fused_ffn_fwd, _fused_ffn_bwd)
