"""MetaMorph actor-critic: two independent Transformers over limb tokens (reference §8).

Inputs per sample: normalised tokens (L, 52), `obs_padding_mask` (L,) with True = padding
token, optionally the raw heightmap (1410,). The actor returns action means (2L,) token-major
(slot 2i = x joint of token i, 2i+1 = y joint); the critic returns one value, the mean of its
per-token values over real tokens.

Initialisation follows PyTorch 1.9 (§8.3), not Flax's defaults. Attention weights are sown into
the `intermediates` collection (see `attention_weights`).

Dropout is active iff per-sample PRNG keys `dropout_keys` (B,) are passed; every dropout mask of
sample b is a function of `dropout_keys[b]` and the layer only, so storing a transition's key
reproduces its act-time network exactly in the update (FidelityConfig.rollout_dropout_consistent).
"""

from __future__ import annotations

import math
import zlib

import flax.linen as nn
import jax
import jax.numpy as jnp

from mmjax.config import ModelConfig

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def uniform_init(bound: float):
    """U(-bound, bound), PyTorch's `nn.init.uniform_` / Linear default with bound 1/sqrt(fan_in)."""

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class TorchLinear(nn.Module):
    """`torch.nn.Linear`: y = x W + b with PyTorch's default init, weight and bias
    U(+-1/sqrt(fan_in)); `kernel_init` / `bias_init` override either (e.g. zeros).
    The product runs in `matmul_dtype` with float32 accumulation and output."""

    features: int
    kernel_init: nn.initializers.Initializer | None = None
    bias_init: nn.initializers.Initializer | None = None
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, x):
        fan_in = x.shape[-1]
        default = uniform_init(1.0 / math.sqrt(fan_in))
        kernel = self.param("kernel", self.kernel_init or default, (fan_in, self.features))
        bias = self.param("bias", self.bias_init or default, (self.features,))
        dt = jnp.dtype(self.matmul_dtype)
        y = jnp.matmul(x.astype(dt), kernel.astype(dt), preferred_element_type=jnp.float32)
        return y + bias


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
    Padded queries are still computed; they are masked downstream."""

    num_heads: int
    dropout_rate: float
    matmul_dtype: str = "float32"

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
            name="in_proj",
        )(x)
        q, k, v = jnp.split(qkv.reshape(batch, length, 3, self.num_heads, head_dim), 3, axis=2)
        q, k, v = q[:, :, 0], k[:, :, 0], v[:, :, 0]  # (B, L, H, hd)
        logits = jnp.einsum("bqhd,bkhd->bhqk", q, k) / math.sqrt(head_dim)
        big_negative = jnp.finfo(logits.dtype).min
        logits = jnp.where(key_padding_mask[:, None, None, :], big_negative, logits)
        weights = jax.nn.softmax(logits, axis=-1)
        self.sow("intermediates", "attention_weights", weights)
        weights = SampleDropout(self.dropout_rate, name="attn_dropout")(weights, dropout_keys)
        out = jnp.einsum("bhqk,bkhd->bqhd", weights, v).reshape(batch, length, d_model)
        return TorchLinear(
            d_model, bias_init=nn.initializers.zeros, matmul_dtype=self.matmul_dtype, name="out_proj"
        )(out)


class EncoderBlock(nn.Module):
    """Pre-LayerNorm `TransformerEncoderLayer` with ReLU FFN; dropouts as PyTorch places them."""

    cfg: ModelConfig

    @nn.compact
    def __call__(self, h, key_padding_mask, dropout_keys):
        cfg = self.cfg
        drop = lambda x, name: SampleDropout(cfg.encoder_dropout, name=name)(x, dropout_keys)
        y = nn.LayerNorm(epsilon=cfg.layer_norm_eps, name="norm1")(h)
        y = SelfAttention(cfg.num_heads, cfg.encoder_dropout, cfg.matmul_dtype, name="self_attn")(
            y, key_padding_mask, dropout_keys
        )
        h = h + drop(y, "dropout1")
        y = nn.LayerNorm(epsilon=cfg.layer_norm_eps, name="norm2")(h)
        y = TorchLinear(cfg.ffn_dim, matmul_dtype=cfg.matmul_dtype, name="linear1")(y)
        y = TorchLinear(cfg.d_model, matmul_dtype=cfg.matmul_dtype, name="linear2")(drop(nn.relu(y), "dropout"))
        return h + drop(y, "dropout2")


def sinusoidal_positions(length: int, d_model: int) -> jnp.ndarray:
    """Fixed sin (even dims) / cos (odd dims) table with frequencies 10000^(-2k/d)."""
    position = jnp.arange(length, dtype=jnp.float32)[:, None]
    freq = jnp.exp(jnp.arange(0, d_model, 2, dtype=jnp.float32) * (-math.log(10000.0) / d_model))
    table = jnp.zeros((length, d_model), jnp.float32)
    table = table.at[:, 0::2].set(jnp.sin(position * freq))
    return table.at[:, 1::2].set(jnp.cos(position * freq))


class LimbTransformer(nn.Module):
    """One network (actor or critic): embed, positions, encoder, optional heightmap fusion,
    per-token decoder. Returns (B, L, out_dim)."""

    cfg: ModelConfig
    out_dim: int

    @nn.compact
    def __call__(self, tokens, obs_padding_mask, hfield, dropout_keys):
        cfg = self.cfg
        # Linear embedding, the bias scaled by sqrt(d) together with the weight.
        h = TorchLinear(cfg.d_model, kernel_init=uniform_init(cfg.embed_init), name="embed")(tokens)
        h = h * math.sqrt(cfg.d_model)
        if cfg.pos_embedding in ("learnt", "abs"):
            if cfg.pos_embedding == "learnt":
                positions = self.param(
                    "pos_embedding", nn.initializers.normal(1.0), (cfg.max_limbs, cfg.d_model)
                )
            else:
                positions = sinusoidal_positions(cfg.max_limbs, cfg.d_model)
            h = h + positions
            h = SampleDropout(cfg.embed_dropout, name="embed_dropout")(h, dropout_keys)
        for i in range(cfg.num_layers):
            h = EncoderBlock(cfg, name=f"layer_{i}")(h, obs_padding_mask, dropout_keys)
        if cfg.uses_hfield:
            g = hfield
            for i, width in enumerate(cfg.ext_hidden_dims):
                g = nn.relu(TorchLinear(width, name=f"hfield_encoder_{i}")(g))
            g = jnp.broadcast_to(g[:, None, :], h.shape[:2] + g.shape[-1:])
            h = jnp.concatenate([h, g], axis=-1)
        for i, width in enumerate(cfg.decoder_dims):
            h = nn.relu(TorchLinear(width, name=f"decoder_{i}")(h))
        return TorchLinear(
            self.out_dim,
            kernel_init=uniform_init(cfg.decoder_init),
            bias_init=nn.initializers.zeros,
            name="decoder_out",
        )(h)


class ActorCritic(nn.Module):
    """Independent actor and critic Transformers; no shared parameters (§8.1).

    __call__(tokens (B, L, F), obs_padding_mask (B, L) bool, hfield (B, H) or None,
    dropout_keys (B,) or None) returns (action mean (B, 2L), action log-std (2L,), value (B,)).
    """

    cfg: ModelConfig

    def setup(self):
        self.actor = LimbTransformer(self.cfg, 2)
        self.critic = LimbTransformer(self.cfg, 1)
        if not self.cfg.action_std_fixed:
            self.log_std_param = self.param("log_std", nn.initializers.zeros, (2 * self.cfg.max_limbs,))

    def log_std(self):
        if self.cfg.action_std_fixed:
            return jnp.full((2 * self.cfg.max_limbs,), math.log(self.cfg.action_std), jnp.float32)
        return self.log_std_param

    def policy_mean(self, tokens, obs_padding_mask, hfield=None, dropout_keys=None):
        per_token = self.actor(tokens, obs_padding_mask, hfield, dropout_keys)
        return per_token.reshape(per_token.shape[0], -1)  # (B, 2L) token-major

    def value(self, tokens, obs_padding_mask, hfield=None, dropout_keys=None):
        per_token = self.critic(tokens, obs_padding_mask, hfield, dropout_keys)[..., 0]
        real = (~obs_padding_mask).astype(per_token.dtype)
        return jnp.sum(per_token * real, axis=-1) / jnp.sum(real, axis=-1)

    def __call__(self, tokens, obs_padding_mask, hfield=None, dropout_keys=None):
        mean = self.policy_mean(tokens, obs_padding_mask, hfield, dropout_keys)
        value = self.value(tokens, obs_padding_mask, hfield, dropout_keys)
        return mean, self.log_std(), value


def example_inputs(cfg: ModelConfig, batch: int = 1):
    """Zeros of the right shapes for `init` (token 0 real, the rest padding)."""
    tokens = jnp.zeros((batch, cfg.max_limbs, cfg.token_dim), jnp.float32)
    mask = jnp.ones((batch, cfg.max_limbs), bool).at[:, 0].set(False)
    hfield = jnp.zeros((batch, cfg.hfield_dim), jnp.float32) if cfg.uses_hfield else None
    return tokens, mask, hfield


def init_params(model: ActorCritic, key):
    return model.init(key, *example_inputs(model.cfg))


def apply_model(model: ActorCritic, params, tokens, obs_padding_mask, hfield=None, dropout_keys=None):
    """(mean (B, 2L), log_std (2L,), value (B,)); dropout active iff `dropout_keys` (B,) given."""
    return model.apply(params, tokens, obs_padding_mask, hfield, dropout_keys)


def attention_weights(model: ActorCritic, params, tokens, obs_padding_mask, hfield=None):
    """Deterministic forward returning {"actor"|"critic": [(B, H, L, L) per layer]}."""
    _, state = model.apply(params, tokens, obs_padding_mask, hfield, mutable=["intermediates"])
    inter = state["intermediates"]
    return {
        net: [inter[net][f"layer_{i}"]["self_attn"]["attention_weights"][0] for i in range(model.cfg.num_layers)]
        for net in ("actor", "critic")
    }


def count_params(tree) -> int:
    return int(sum(x.size for x in jax.tree_util.tree_leaves(tree)))


def parameter_counts(cfg: ModelConfig) -> dict[str, int]:
    """Trainable parameters per network, without allocating them (shape evaluation only)."""
    shapes = jax.eval_shape(lambda k: init_params(ActorCritic(cfg), k), jax.random.key(0))
    p = shapes["params"]
    counts = {"actor": count_params(p["actor"]), "critic": count_params(p["critic"])}
    counts["log_std"] = count_params(p.get("log_std", ()))
    counts["total"] = count_params(p)
    return counts


# --- Masked diagonal Gaussian (§8.4). Masks: True = padded slot, contributes nothing. ---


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
