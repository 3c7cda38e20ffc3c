"""MetaMorph actor-critic: two independent Transformers over limb tokens, and
the paper's baselines and ablations as other networks / inputs behind the same interface.

Inputs per sample: normalised tokens (L, 52), `obs_padding_mask` (L,) with True = padding
token, optionally the raw heightmap (1410,) and a `RobotStructure` (robot index, parent token
of every token). The actor returns action means (2L,) token-major (slot 2i = x joint of token
i, 2i+1 = y joint); the critic returns one value, the mean of its per-token values over real
tokens (one output for the MLP baselines).

Variants (`ModelConfig.arch`, `obs`, `pos_embedding`, `context_token`; flags in
`mmjax.config.VARIANTS`), each trained by the same PPO loop:

* `arch=metamorph` the Transformer (default; unchanged parameters and outputs).
* `arch=mlp` multi-task MLP: the L padded tokens flattened (padding tokens zeroed) with the
  padding mask as L more inputs and the raw heightmap on terrain tasks; 3 hidden ReLU layers
  sized to the Transformer's parameter count (`mlp_hidden_dims`).
* `arch=per_robot_mlp` one MLP per robot on the same input, its parameters stacked (K, ...);
  every sample goes through its robot's MLP as a grouped matmul (`jax.lax.ragged_dot` over
  the samples sorted by robot), so K MLPs cost one MLP's compute in one jitted loop.
* `arch=gnn` NerveNet-style: per-token encoder, `num_layers` rounds of message passing over
  the kinematic tree (a message from the parent and the mean message of the children, each
  with its own weights, folded in by a GRU cell; padding tokens send and receive nothing),
  then MetaMorph's heightmap fusion and per-token decoder.
* `obs=nm` / `obs=ao` (NM, Amorpheus-style) select token features before the first layer;
  `pos_embedding=none` (NPE) / `onehot` (HPE); `context_token` (NMT with obs=nm) adds a
  robot-ID token.

Initialisation follows PyTorch 1.9 as the original does, not Flax's defaults. Attention weights are sown into
the `intermediates` collection (see `attention_weights`).

Dropout is active iff per-sample PRNG keys `dropout_keys` (B,) are passed; every dropout mask of
sample b is a function of `dropout_keys[b]` and the layer only, so storing a transition's key
reproduces its act-time network exactly in the update (FidelityConfig.rollout_dropout_consistent).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import zlib
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from mmjax.config import ModelConfig
from mmjax.envs.observations import HFIELD_DIM, TOKEN_DIM, TOKEN_SLICES
from mmjax.ffn import fused_ffn

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@dataclasses.dataclass(frozen=True)
class ModelSpec(ModelConfig):
    """A network completely: the user's `ModelConfig` and the sizes of its inputs, which the
    env (or a run's record of it) gives: features per token, the heightmap's width, the number
    of robots K (per_robot_mlp and the context token know robots by index)."""

    token_dim: int = TOKEN_DIM
    hfield_dim: int = HFIELD_DIM
    num_robots: int = 1

    @staticmethod
    def of(cfg: ModelConfig, **dims) -> ModelSpec:
        """`cfg` with the input sizes `dims` (token_dim, hfield_dim, num_robots)."""
        return ModelSpec(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(ModelConfig)}, **dims)

    @property
    def config(self) -> ModelConfig:
        """The user's part."""
        return ModelConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(ModelConfig)})


def uniform_init(bound: float):
    """U(-bound, bound), PyTorch's `nn.init.uniform_` / Linear default with bound 1/sqrt(fan_in)."""

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class TorchLinear(nn.Module):
    """`torch.nn.Linear`: y = x W + b with PyTorch's default init, weight and bias
    U(+-1/sqrt(fan_in)); `kernel_init` / `bias_init` override either (e.g. zeros).
    The product runs in `matmul_dtype` with float32 accumulation; the output is `out_dtype`
    (a bfloat16 output implies bfloat16 operands). Parameters are float32 either way."""

    features: int
    kernel_init: nn.initializers.Initializer | None = None
    bias_init: nn.initializers.Initializer | None = None
    matmul_dtype: str = "float32"
    out_dtype: str = "float32"

    @nn.compact
    def weights(self, fan_in: int):
        """(kernel (fan_in, features), bias (features,)), for kernels that do the product."""
        default = uniform_init(1.0 / math.sqrt(fan_in))
        kernel = self.param("kernel", self.kernel_init or default, (fan_in, self.features))
        bias = self.param("bias", self.bias_init or default, (self.features,))
        return kernel, bias

    @property
    def operand_dtype(self) -> str:
        """The product's operand dtype (bfloat16 whenever the output is)."""
        return "bfloat16" if jnp.dtype(self.out_dtype) == jnp.bfloat16 else self.matmul_dtype

    def __call__(self, x):
        kernel, bias = self.weights(x.shape[-1])
        out = jnp.dtype(self.out_dtype)
        dt = jnp.dtype(self.operand_dtype)
        y = jnp.matmul(x.astype(dt), kernel.astype(dt), preferred_element_type=out)
        return y + bias.astype(out)


class SampleDropout(nn.Module):
    """Inverted dropout with one key per sample: the mask of sample b depends only on
    dropout_keys[b] and this layer's path (hashed into a salt). No keys = identity."""

    rate: float

    @nn.compact
    def __call__(self, x, dropout_keys):
        if dropout_keys is None or self.rate == 0.0:
            return x
        salt = zlib.crc32("/".join(self.path).encode())
        keep_prob = 1.0 - self.rate
        keep = jax.vmap(lambda k: jax.random.bernoulli(jax.random.fold_in(k, salt), keep_prob, x.shape[1:]))(
            dropout_keys
        )
        return jnp.where(keep, x / keep_prob, 0.0)


class SelfAttention(nn.Module):
    """`torch.nn.MultiheadAttention` self-attention with a key-padding mask (True = ignore key).
    Padded queries are still computed; they are masked downstream. The projections write
    `activation_dtype`; the scores and their softmax are float32 (small: L x L per head)."""

    num_heads: int
    dropout_rate: float
    matmul_dtype: str = "float32"
    activation_dtype: str = "float32"
    impl: str = "einsum"  # ModelConfig.attention_impl

    @nn.compact
    def __call__(self, x, key_padding_mask, dropout_keys):
        batch, length, d_model = x.shape
        head_dim = d_model // self.num_heads
        # Stacked q/k/v projection, Xavier-uniform over the stacked (d, 3d) matrix, bias 0.
        qkv = TorchLinear(
            3 * d_model,
            kernel_init=nn.initializers.xavier_uniform(),
            bias_init=nn.initializers.zeros,
            matmul_dtype=self.matmul_dtype,
            out_dtype=self.activation_dtype,
            name="in_proj",
        )(x)
        q, k, v = jnp.split(qkv.reshape(batch, length, 3, self.num_heads, head_dim), 3, axis=2)
        q, k, v = q[:, :, 0], k[:, :, 0], v[:, :, 0]  # (B, L, H, hd)
        if self.impl == "elementwise":
            # (B, Lq, Lk, H, hd) products summed over hd: one fused kernel instead of B*H tiny
            # matrix products (L is 12)
            f32 = jnp.float32
            logits = jnp.sum(q.astype(f32)[:, :, None] * k.astype(f32)[:, None], axis=-1).transpose(0, 3, 1, 2)
        else:
            logits = jnp.einsum("bqhd,bkhd->bhqk", q, k, preferred_element_type=jnp.float32)
        logits = logits / math.sqrt(head_dim)
        big_negative = jnp.finfo(logits.dtype).min
        logits = jnp.where(key_padding_mask[:, None, None, :], big_negative, logits)
        weights = jax.nn.softmax(logits, axis=-1)
        self.sow("intermediates", "attention_weights", weights)
        weights = SampleDropout(self.dropout_rate, name="attn_dropout")(weights, dropout_keys)
        if self.impl == "elementwise":
            w = weights.transpose(0, 2, 3, 1)[..., None]  # (B, Lq, Lk, H, 1)
            out = jnp.sum(w * v.astype(jnp.float32)[:, None], axis=2).astype(v.dtype)
        else:
            out = jnp.einsum("bhqk,bkhd->bqhd", weights.astype(v.dtype), v)
        out = out.reshape(batch, length, d_model)
        return TorchLinear(
            d_model, bias_init=nn.initializers.zeros, matmul_dtype=self.matmul_dtype,
            out_dtype=self.activation_dtype, name="out_proj",
        )(out)


class EncoderBlock(nn.Module):
    """Pre-LayerNorm `TransformerEncoderLayer` with ReLU FFN; dropouts as PyTorch places them.
    The residual stream `h` stays float32; what branches off it (layer-norm outputs, attention,
    the FFN's hidden layer) is `cfg.activation_dtype`, added back in float32."""

    cfg: ModelSpec

    @nn.compact
    def __call__(self, h, key_padding_mask, dropout_keys):
        cfg = self.cfg
        act = cfg.activation_dtype
        drop = lambda x, name: SampleDropout(cfg.encoder_dropout, name=name)(x, dropout_keys)
        linear = lambda features, name: TorchLinear(features, matmul_dtype=cfg.matmul_dtype, out_dtype=act, name=name)
        y = nn.LayerNorm(epsilon=cfg.layer_norm_eps, dtype=act, name="norm1")(h)
        y = SelfAttention(cfg.num_heads, cfg.encoder_dropout, cfg.matmul_dtype, act, cfg.attention_impl,
                          name="self_attn")(
            y, key_padding_mask, dropout_keys
        )
        h = h + drop(y, "dropout1").astype(h.dtype)
        y = nn.LayerNorm(epsilon=cfg.layer_norm_eps, dtype=act, name="norm2")(h)
        if cfg.ffn_impl == "fused":  # the same layers' parameters, the hidden layer kept on chip
            if cfg.encoder_dropout > 0:
                raise ValueError("ffn_impl='fused' has no dropout inside the block: it needs encoder_dropout 0")
            linear1 = linear(cfg.ffn_dim, "linear1")
            w1, b1 = linear1.weights(cfg.d_model)
            w2, b2 = linear(cfg.d_model, "linear2").weights(cfg.ffn_dim)
            y = fused_ffn(y, w1, b1, w2, b2, linear1.operand_dtype)
        else:
            y = linear(cfg.d_model, "linear2")(drop(nn.relu(linear(cfg.ffn_dim, "linear1")(y)), "dropout"))
        return h + drop(y, "dropout2").astype(h.dtype)


def sinusoidal_positions(length: int, d_model: int) -> jnp.ndarray:
    """Fixed sin (even dims) / cos (odd dims) table with frequencies 10000^(-2k/d)."""
    position = jnp.arange(length, dtype=jnp.float32)[:, None]
    freq = jnp.exp(jnp.arange(0, d_model, 2, dtype=jnp.float32) * (-math.log(10000.0) / d_model))
    table = jnp.zeros((length, d_model), jnp.float32)
    table = table.at[:, 0::2].set(jnp.sin(position * freq))
    return table.at[:, 1::2].set(jnp.cos(position * freq))


# --------------------------------------------------------------------------------------------
# Inputs of the variants: the robot's structure, token feature selection, robot-ID context
# --------------------------------------------------------------------------------------------


class RobotStructure(NamedTuple):
    """Which robot each sample is of and its kinematic tree in token terms (the env's
    `Obs.robot_idx` / `Obs.limb_parent`). Read by per_robot_mlp and context_token (robot_idx)
    and by gnn (limb_parent); the Transformer ignores it."""

    robot_idx: jax.Array  # (B,) int32
    limb_parent: jax.Array  # (B, L) int32 parent token of each token; -1 for the torso and padding

    @staticmethod
    def of(obs) -> RobotStructure:
        """The structure of an env observation (`mmjax.envs.core.Obs` or the toy env's)."""
        return RobotStructure(obs.robot_idx, obs.limb_parent)


def example_structure(cfg: ModelSpec, batch: int = 1) -> RobotStructure:
    """Robot 0, every token a root, for `init`."""
    return RobotStructure(jnp.zeros((batch,), jnp.int32), jnp.full((batch, cfg.max_limbs), -1, jnp.int32))


# Token features kept by the observation ablations (names of `observations.TOKEN_SLICES`). NM:
# proprioception only. AO: what Amorpheus / SMP give a limb besides proprioception, the joint
# ranges and a limb type (here torso or limb, all UNIMAL limbs being capsules).
PROPRIOCEPTIVE_FEATURES = (
    "body_xpos", "body_xvelp", "body_xvelr", "body_xquat", "x/qpos", "x/qvel", "y/qpos", "y/qvel",
)
AMORPHEUS_EXTRA_FEATURES = ("x/joint_range", "y/joint_range")


def token_feature_indices(obs: str) -> np.ndarray | None:
    """Indices into the 52-vector that the `obs` variant keeps, in token order; None = all."""
    if obs == "full":
        return None
    names = PROPRIOCEPTIVE_FEATURES + (AMORPHEUS_EXTRA_FEATURES if obs == "ao" else ())
    return np.sort(np.concatenate([np.arange(TOKEN_SLICES[n].start, TOKEN_SLICES[n].stop) for n in names]))


def network_token_dim(cfg: ModelSpec) -> int:
    """Width of the tokens the networks see (`select_token_features`)."""
    idx = token_feature_indices(cfg.obs)
    width = cfg.token_dim if idx is None else len(idx)
    return width + (2 if cfg.obs == "ao" else 0)


def select_token_features(cfg: ModelSpec, tokens):
    """(B, L, 52) normalised tokens -> the features of the `obs` variant, before any parameter,
    so nothing of the dropped features can reach the network. ao appends a (torso, limb)
    one-hot: the torso is token 0 in every depth-first order, the augmented ones included."""
    idx = token_feature_indices(cfg.obs)
    if idx is None:
        return tokens
    if tokens.shape[-1] != TOKEN_DIM:
        raise ValueError(f"obs={cfg.obs!r} selects features of the {TOKEN_DIM}-number token; got {tokens.shape[-1]}")
    x = tokens[..., idx]
    if cfg.obs == "ao":
        is_torso = jnp.arange(tokens.shape[-2]) == 0
        limb_type = jnp.stack([is_torso, ~is_torso], axis=-1).astype(x.dtype)
        x = jnp.concatenate([x, jnp.broadcast_to(limb_type, x.shape[:-1] + (2,))], axis=-1)
    return x


def context_dim(cfg: ModelSpec) -> int:
    """Width of the robot-ID code: ceil(log2 K) bits (at least 1) or K, 0 without context."""
    if cfg.context_token == "binary":
        return max(1, (cfg.num_robots - 1).bit_length())
    if cfg.context_token == "onehot":
        return cfg.num_robots
    return 0


def robot_context(cfg: ModelSpec, robot_idx):
    """(B, context_dim) robot-ID code (binary: bit i of the index at column i)."""
    if cfg.context_token == "binary":
        bits = jnp.arange(context_dim(cfg))
        return ((robot_idx[:, None] >> bits) & 1).astype(jnp.float32)
    return jax.nn.one_hot(robot_idx, cfg.num_robots, dtype=jnp.float32)


def _fuse_and_decode(cfg: ModelSpec, h, hfield, out_dim: int):
    """Late heightmap fusion and the per-token decoder (the last two steps of a network's forward pass) on (B, L, D) features;
    called inside a module's compact method, so the layers are that module's."""
    if cfg.uses_hfield:
        g = hfield
        for i, width in enumerate(cfg.ext_hidden_dims):
            g = nn.relu(TorchLinear(width, name=f"hfield_encoder_{i}")(g))
        g = jnp.broadcast_to(g[:, None, :], h.shape[:2] + g.shape[-1:])
        h = jnp.concatenate([h, g], axis=-1)
    for i, width in enumerate(cfg.decoder_dims):
        h = nn.relu(TorchLinear(width, name=f"decoder_{i}")(h))
    return TorchLinear(
        out_dim,
        kernel_init=uniform_init(cfg.decoder_init),
        bias_init=nn.initializers.zeros,
        name="decoder_out",
    )(h)


# --------------------------------------------------------------------------------------------
# The networks (one actor or critic each)
# --------------------------------------------------------------------------------------------


class LimbTransformer(nn.Module):
    """One network (actor or critic): embed, positions, encoder, optional heightmap fusion,
    per-token decoder. Returns (B, L, out_dim).

    HPE (pos_embedding=onehot) appends the one-hot token index to the features instead of
    adding positions (the original's optional `body_idx` feature, unshifted and not normalised:
    per-slot statistics would turn a per-slot constant into 0). A robot-ID `context` (B, C)
    becomes one extra always-real token after the L limb tokens, embedded by its own linear
    layer without a position; only the limb tokens are decoded."""

    cfg: ModelSpec
    out_dim: int

    @nn.compact
    def __call__(self, tokens, obs_padding_mask, hfield, dropout_keys, context=None, structure=None):
        cfg = self.cfg
        length = tokens.shape[1]
        if cfg.pos_embedding == "onehot":
            index = jnp.broadcast_to(jnp.eye(length, dtype=tokens.dtype), tokens.shape[:2] + (length,))
            tokens = jnp.concatenate([tokens, index], axis=-1)
        # Linear embedding, the bias scaled by sqrt(d) together with the weight.
        h = TorchLinear(cfg.d_model, kernel_init=uniform_init(cfg.embed_init), name="embed")(tokens)
        h = h * math.sqrt(cfg.d_model)
        positional = cfg.pos_embedding in ("learnt", "abs")
        if positional:
            if cfg.pos_embedding == "learnt":
                positions = self.param(
                    "pos_embedding", nn.initializers.normal(1.0), (cfg.max_limbs, cfg.d_model)
                )
            else:
                positions = sinusoidal_positions(cfg.max_limbs, cfg.d_model)
            h = h + positions
        if context is not None:
            c = TorchLinear(cfg.d_model, kernel_init=uniform_init(cfg.embed_init), name="context_embed")(context)
            h = jnp.concatenate([h, c[:, None, :] * math.sqrt(cfg.d_model)], axis=1)
            obs_padding_mask = jnp.concatenate([obs_padding_mask, jnp.zeros_like(obs_padding_mask[:, :1])], axis=1)
        if positional:
            h = SampleDropout(cfg.embed_dropout, name="embed_dropout")(h, dropout_keys)
        for i in range(cfg.num_layers):
            h = EncoderBlock(cfg, name=f"layer_{i}")(h, obs_padding_mask, dropout_keys)
        return _fuse_and_decode(cfg, h[:, :length], hfield, self.out_dim)


class TorchGRUCell(nn.Module):
    """`torch.nn.GRUCell`: gates r, z, n; every weight and bias U(+-1/sqrt(features))."""

    features: int

    @nn.compact
    def __call__(self, inputs, h):
        init = uniform_init(1.0 / math.sqrt(self.features))
        gi = TorchLinear(3 * self.features, kernel_init=init, bias_init=init, name="input")(inputs)
        gh = TorchLinear(3 * self.features, kernel_init=init, bias_init=init, name="hidden")(h)
        i_r, i_z, i_n = jnp.split(gi, 3, axis=-1)
        h_r, h_z, h_n = jnp.split(gh, 3, axis=-1)
        r = jax.nn.sigmoid(i_r + h_r)
        z = jax.nn.sigmoid(i_z + h_z)
        n = jnp.tanh(i_n + r * h_n)
        return (1.0 - z) * n + z * h


class TreeMessageRound(nn.Module):
    """One propagation step over the kinematic tree (NerveNet): token i receives
    M_parent(h of its parent) + M_children(mean h of its children), each zero where there is
    none, and updates h_i <- GRU(m_i, h_i). The two directions have their own weights (NerveNet's
    edge types). Padding tokens neither send nor receive; their state stays 0."""

    features: int

    @nn.compact
    def __call__(self, h, limb_parent, real):
        length = h.shape[1]
        has_parent = (limb_parent >= 0) & real
        from_parent = jnp.take_along_axis(h, jnp.maximum(limb_parent, 0)[..., None], axis=1)
        # children[b, i, j]: token j is a real child of token i.
        children = (limb_parent[:, None, :] == jnp.arange(length)[None, :, None]) & real[:, None, :]
        num_children = jnp.sum(children, axis=-1)
        child_mean = jnp.einsum("bij,bjd->bid", children.astype(h.dtype), h)
        child_mean = child_mean / jnp.maximum(num_children, 1)[..., None].astype(h.dtype)
        m = jnp.where(has_parent[..., None], TorchLinear(self.features, name="from_parent")(from_parent), 0.0)
        m = m + jnp.where(
            (num_children > 0)[..., None], TorchLinear(self.features, name="from_children")(child_mean), 0.0
        )
        h = TorchGRUCell(self.features, name="gru")(m, h)
        return jnp.where(real[..., None], h, 0.0)


class TreeGNN(nn.Module):
    """NerveNet-style network: per-token encoder tanh(W x + b) to width d_model, `num_layers`
    message-passing rounds over the tree (each with its own weights, like the Transformer's
    layers; NerveNet shares them), MetaMorph's heightmap fusion and per-token decoder.
    Needs `structure.limb_parent`. A robot-ID context is appended to every token's features.
    Returns (B, L, out_dim)."""

    cfg: ModelSpec
    out_dim: int

    @nn.compact
    def __call__(self, tokens, obs_padding_mask, hfield, dropout_keys, context=None, structure=None):
        cfg = self.cfg
        if structure is None:
            raise ValueError("arch=gnn needs the robots' structure (RobotStructure with limb_parent)")
        real = ~obs_padding_mask
        if context is not None:
            tokens = jnp.concatenate(
                [tokens, jnp.broadcast_to(context[:, None, :], tokens.shape[:2] + context.shape[-1:])], axis=-1
            )
        h = jnp.tanh(TorchLinear(cfg.d_model, name="embed")(tokens))
        h = jnp.where(real[..., None], h, 0.0)
        for i in range(cfg.num_layers):
            h = TreeMessageRound(cfg.d_model, name=f"round_{i}")(h, structure.limb_parent, real)
        return _fuse_and_decode(cfg, h, hfield, self.out_dim)


def flat_mlp_input(tokens, obs_padding_mask, hfield=None, context=None):
    """The MLP baselines' input (B, L*F + L [+ H] [+ C]): every token slot flattened, padding
    tokens zeroed (their normalised values are not zero), the padding mask as numbers, the raw
    heightmap and the robot-ID code where given."""
    x = jnp.where(obs_padding_mask[..., None], 0.0, tokens).reshape(tokens.shape[0], -1)
    parts = [x, obs_padding_mask.astype(x.dtype)]
    parts += [a for a in (hfield, context) if a is not None]
    return jnp.concatenate(parts, axis=-1)


def flat_input_dim(cfg: ModelSpec) -> int:
    hfield = cfg.hfield_dim if cfg.uses_hfield else 0
    return cfg.max_limbs * (network_token_dim(cfg) + 1) + hfield + context_dim(cfg)


class FlatMLP(nn.Module):
    """Multi-task MLP: `flat_mlp_input` -> ReLU layers of `mlp_hidden_dims` -> out_dim (last
    layer U(+-decoder_init), bias 0, as the Transformer's decoder). Returns (B, out_dim)."""

    cfg: ModelSpec
    out_dim: int

    @nn.compact
    def __call__(self, tokens, obs_padding_mask, hfield, dropout_keys, context=None, structure=None):
        cfg = self.cfg
        x = flat_mlp_input(tokens, obs_padding_mask, hfield if cfg.uses_hfield else None, context)
        for i, width in enumerate(mlp_hidden_dims(cfg)):
            x = nn.relu(TorchLinear(width, name=f"hidden_{i}")(x))
        return TorchLinear(
            self.out_dim, kernel_init=uniform_init(cfg.decoder_init), bias_init=nn.initializers.zeros, name="out"
        )(x)


class StackedLinear(nn.Module):
    """K independent `TorchLinear`s, kernel (K, in, out) and bias (K, out), each with PyTorch's
    init. Applied to rows sorted by robot: `group_sizes` (K,) rows per robot, `row_robot` the
    robot of each row; one grouped matmul, so K layers cost one layer's FLOPs."""

    num_robots: int
    features: int
    kernel_init: nn.initializers.Initializer | None = None
    bias_init: nn.initializers.Initializer | None = None

    @nn.compact
    def __call__(self, x, group_sizes, row_robot):
        fan_in = x.shape[-1]
        default = uniform_init(1.0 / math.sqrt(fan_in))
        kernel = self.param("kernel", self.kernel_init or default, (self.num_robots, fan_in, self.features))
        bias = self.param("bias", self.bias_init or default, (self.num_robots, self.features))
        return jax.lax.ragged_dot(x, kernel, group_sizes) + bias[row_robot]


class PerRobotMLP(nn.Module):
    """One `FlatMLP` per robot (parameters stacked along a leading K axis): every sample goes
    through the MLP of `structure.robot_idx`, all K in one jitted program. Returns
    (B, out_dim)."""

    cfg: ModelSpec
    out_dim: int

    @nn.compact
    def __call__(self, tokens, obs_padding_mask, hfield, dropout_keys, context=None, structure=None):
        cfg = self.cfg
        if structure is None:
            raise ValueError("arch=per_robot_mlp needs each sample's robot (RobotStructure.robot_idx)")
        x = flat_mlp_input(tokens, obs_padding_mask, hfield if cfg.uses_hfield else None, context)
        robot = structure.robot_idx.astype(jnp.int32)
        order = jnp.argsort(robot)
        group_sizes = jnp.bincount(robot, length=cfg.num_robots).astype(jnp.int32)
        x, row_robot = x[order], robot[order]
        for i, width in enumerate(mlp_hidden_dims(cfg)):
            x = nn.relu(StackedLinear(cfg.num_robots, width, name=f"hidden_{i}")(x, group_sizes, row_robot))
        x = StackedLinear(
            cfg.num_robots, self.out_dim, kernel_init=uniform_init(cfg.decoder_init),
            bias_init=nn.initializers.zeros, name="out",
        )(x, group_sizes, row_robot)
        return jnp.zeros_like(x).at[order].set(x)  # back to sample order


NETWORKS = {"metamorph": LimbTransformer, "gnn": TreeGNN, "mlp": FlatMLP, "per_robot_mlp": PerRobotMLP}
PER_TOKEN_ARCHS = ("metamorph", "gnn")  # per-token outputs; the MLPs output whole vectors


class ActorCritic(nn.Module):
    """Independent actor and critic networks of `cfg.arch`; no shared parameters.

    __call__(tokens (B, L, F), obs_padding_mask (B, L) bool, hfield (B, H) or None,
    dropout_keys (B,) or None, structure RobotStructure or None) returns (action mean (B, 2L),
    action log-std (2L,), value (B,)). `structure` is needed by per_robot_mlp, gnn and the
    robot-ID context token.
    """

    cfg: ModelSpec

    def setup(self):
        cfg = self.cfg
        network = NETWORKS[cfg.arch]
        per_token = cfg.arch in PER_TOKEN_ARCHS
        self.actor = network(cfg, 2 if per_token else 2 * cfg.max_limbs)
        self.critic = network(cfg, 1)
        if not self.cfg.action_std_fixed:
            self.log_std_param = self.param("log_std", nn.initializers.zeros, (2 * self.cfg.max_limbs,))

    def log_std(self):
        if self.cfg.action_std_fixed:
            return jnp.full((2 * self.cfg.max_limbs,), math.log(self.cfg.action_std), jnp.float32)
        return self.log_std_param

    def _inputs(self, tokens, structure):
        context = None
        if self.cfg.context_token != "none":
            if structure is None:
                raise ValueError("context_token needs each sample's robot (RobotStructure.robot_idx)")
            context = robot_context(self.cfg, structure.robot_idx)
        return select_token_features(self.cfg, tokens), context

    def policy_mean(self, tokens, obs_padding_mask, hfield=None, dropout_keys=None, structure=None):
        x, context = self._inputs(tokens, structure)
        out = self.actor(x, obs_padding_mask, hfield, dropout_keys, context, structure)
        return out.reshape(out.shape[0], -1)  # (B, 2L) token-major

    def value(self, tokens, obs_padding_mask, hfield=None, dropout_keys=None, structure=None):
        x, context = self._inputs(tokens, structure)
        out = self.critic(x, obs_padding_mask, hfield, dropout_keys, context, structure)[..., 0]
        if self.cfg.arch not in PER_TOKEN_ARCHS:
            return out
        real = (~obs_padding_mask).astype(out.dtype)
        return jnp.sum(out * real, axis=-1) / jnp.sum(real, axis=-1)

    def __call__(self, tokens, obs_padding_mask, hfield=None, dropout_keys=None, structure=None):
        mean = self.policy_mean(tokens, obs_padding_mask, hfield, dropout_keys, structure)
        value = self.value(tokens, obs_padding_mask, hfield, dropout_keys, structure)
        return mean, self.log_std(), value


def example_inputs(cfg: ModelSpec, batch: int = 1):
    """Zeros of the right shapes for `init` (token 0 real, the rest padding)."""
    tokens = jnp.zeros((batch, cfg.max_limbs, cfg.token_dim), jnp.float32)
    mask = jnp.ones((batch, cfg.max_limbs), bool).at[:, 0].set(False)
    hfield = jnp.zeros((batch, cfg.hfield_dim), jnp.float32) if cfg.uses_hfield else None
    return tokens, mask, hfield


def init_params(model: ActorCritic, key):
    return model.init(key, *example_inputs(model.cfg), None, example_structure(model.cfg))


def apply_model(model: ActorCritic, params, tokens, obs_padding_mask, hfield=None, dropout_keys=None,
                structure=None):
    """(mean (B, 2L), log_std (2L,), value (B,)); dropout active iff `dropout_keys` (B,) given."""
    return model.apply(params, tokens, obs_padding_mask, hfield, dropout_keys, structure)


def attention_weights(model: ActorCritic, params, tokens, obs_padding_mask, hfield=None, structure=None):
    """Deterministic forward of the Transformer returning {"actor"|"critic": [(B, H, L', L')
    per layer]} (L' = L, or L + 1 with a context token)."""
    _, state = model.apply(params, tokens, obs_padding_mask, hfield, None, structure, mutable=["intermediates"])
    inter = state["intermediates"]
    return {
        net: [inter[net][f"layer_{i}"]["self_attn"]["attention_weights"][0] for i in range(model.cfg.num_layers)]
        for net in ("actor", "critic")
    }


MLP_AUTO_LAYERS = 3
PER_ROBOT_MIN_WIDTH = 32


@functools.lru_cache(maxsize=None)
def mlp_hidden_dims(cfg: ModelSpec) -> tuple[int, ...]:
    """Hidden widths of the MLP baselines: `cfg.mlp_dims`, or `MLP_AUTO_LAYERS` equal layers of
    the width (a multiple of 8) whose actor + critic parameter count, times K for per_robot_mlp,
    is nearest to the Transformer's for the same inputs and heads (`parameter_counts` of
    arch=metamorph): the baselines get the same parameter budget. Per-robot MLPs are at least
    `PER_ROBOT_MIN_WIDTH` wide (with many robots the equal budget leaves each only a few units)."""
    if cfg.mlp_dims:
        return tuple(cfg.mlp_dims)
    reference = parameter_counts(dataclasses.replace(cfg, arch="metamorph"))
    target = reference["actor"] + reference["critic"]
    copies = cfg.num_robots if cfg.arch == "per_robot_mlp" else 1
    n_in, n = flat_input_dim(cfg), MLP_AUTO_LAYERS

    def count(width):
        nets = sum(n_in * width + width + (n - 1) * (width * width + width) + width * out + out
                   for out in (2 * cfg.max_limbs, 1))
        return copies * nets

    width = min(range(8, 8193, 8), key=lambda w: abs(count(w) - target))
    if cfg.arch == "per_robot_mlp":
        width = max(width, PER_ROBOT_MIN_WIDTH)
    return (width,) * n


def count_params(tree) -> int:
    return int(sum(x.size for x in jax.tree_util.tree_leaves(tree)))


def parameter_counts(cfg: ModelSpec) -> dict[str, int]:
    """Trainable parameters per network, without allocating them (shape evaluation only)."""
    model = ActorCritic(cfg, parent=None)  # top-level even when called inside another module
    shapes = jax.eval_shape(lambda k: init_params(model, k), jax.random.key(0))
    p = shapes["params"]
    counts = {"actor": count_params(p["actor"]), "critic": count_params(p["critic"])}
    counts["log_std"] = count_params(p.get("log_std", ()))
    counts["total"] = count_params(p)
    return counts


# --- Masked diagonal Gaussian (the policy's distribution). Masks: True = padded slot, contributes nothing. ---


def masked_gaussian_log_prob(mean, log_std, action, act_padding_mask):
    """Sum over real action slots of log N(a; mean, exp(log_std)); shape (B,)."""
    z = (action - mean) * jnp.exp(-log_std)
    per_slot = -0.5 * jnp.square(z) - log_std - LOG_SQRT_2PI
    return jnp.sum(jnp.where(act_padding_mask, 0.0, per_slot), axis=-1)


def masked_gaussian_entropy(log_std, act_padding_mask):
    """Per-slot entropy, zero on padded slots, averaged over all B*2L entries (the reference's
    definition; it is only a loss term when entropy_coef > 0)."""
    per_slot = jnp.broadcast_to(0.5 + LOG_SQRT_2PI + log_std, act_padding_mask.shape)
    return jnp.mean(jnp.where(act_padding_mask, 0.0, per_slot))


def sample_gaussian(key, mean, log_std):
    """a ~ N(mean, std) on every slot (no tanh, no clip); the env discards padded slots."""
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
