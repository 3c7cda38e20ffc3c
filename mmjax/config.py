"""Frozen configuration dataclasses for the MetaMorph model, PPO and robot balancing.

Defaults follow the reference implementation's hyperparameters (`metamorph_reference.md` §6.1,
§7, §8) with its plain bugs fixed; every fix is a boolean in `FidelityConfig`. Presets:

* `default()`   reference hyperparameters, all fixes on, N envs x T steps with the reference's
                81 920 samples per iteration;
* `reference()` the reference exactly as far as this part goes: all fixes off, 32 envs x 2560;
* `paper()`     the paper's table where it differs from the code (1 head, Transformer dropout
                0.1, entropy 0.01), fixes on;
* `smoke()`     a tiny model and batch that trains in seconds on a 2-core CPU.

Environment/task configuration lives elsewhere; `model_for_task` only picks the per-task model
heads (heightmap encoder and decoder widths, §8.2 table).
"""

from __future__ import annotations

import dataclasses
import json
import os
import types
import typing
from dataclasses import dataclass, field
from typing import Annotated, Literal

import tyro

from mmjax.envs.core import TASKS as ENV_TASKS
from mmjax.envs.core import EnvConfig


@dataclass(frozen=True)
class ModelConfig:
    """Actor and critic Transformers (reference §8). Both networks share this config."""

    d_model: int = 128  # MODEL.LIMB_EMBED_SIZE
    num_layers: int = 5  # TRANSFORMER.NLAYERS
    num_heads: int = 2  # TRANSFORMER.NHEAD (the paper says 1)
    ffn_dim: int = 1024  # TRANSFORMER.DIM_FEEDFORWARD
    embed_dropout: float = 0.1  # hard-coded dropout after the position embedding
    encoder_dropout: float = 0.0  # TRANSFORMER.DROPOUT: attention, FFN and residual dropouts
    # "learnt" (N(0,1) table) | "abs" (sinusoidal) | "none" (the NPE ablation) | "onehot" (the
    # HPE ablation: a hand-designed one-hot of the token index appended to every token's
    # features, no position table, no embedding dropout). Transformer only; the other archs
    # have no position embedding.
    pos_embedding: str = "learnt"
    # Exteroceptive fusion: "none" (FT) or "late" (heightmap MLP output concatenated per token).
    ext_mix: str = "none"
    ext_hidden_dims: tuple[int, ...] = (64, 64)  # heightmap MLP, ReLU after every layer
    decoder_dims: tuple[int, ...] = ()  # hidden widths of the per-token decoder
    action_std: float = 0.9  # fixed Gaussian std (MODEL.ACTION_STD)
    action_std_fixed: bool = True  # False: trainable log-std vector of size 2L, initialised to 0
    max_limbs: int = 12  # L, tokens per robot (12 for the unimals_100 train split)
    token_dim: int = 52  # 30 limb + 2 x 11 joint features
    hfield_dim: int = 1410  # 47 x 30 heightmap grid
    embed_init: float = 0.1  # token-embedding weight ~ U(-embed_init, embed_init)
    decoder_init: float = 0.01  # last decoder layer weight ~ U(-decoder_init, decoder_init)
    layer_norm_eps: float = 1e-5
    # Operand dtype of the encoder's matmuls (accumulation, parameters and everything else stay
    # float32). "bfloat16" is a speed option for GPUs; the reference computes in float32.
    matmul_dtype: str = "float32"

    # ---- Baselines and ablations of the paper (§5), all trained by the same PPO loop. The
    # table of paper names -> flags is `VARIANTS` below; docs in `mmjax/model.py`.
    arch: Literal["metamorph", "mlp", "per_robot_mlp", "gnn"] = "metamorph"
    """Network of actor and critic (two independent copies, as the Transformer's). metamorph:
    the Transformer. mlp: the multi-task MLP over the flattened padded tokens, their padding
    mask and the raw heightmap, sized to the Transformer's parameter count. per_robot_mlp: one
    MLP per robot, stacked parameters with a leading robot axis, each sample through its own
    robot's. gnn: NerveNet-style (per-token encoder, `num_layers` rounds of GRU message passing
    over the kinematic tree of width `d_model`, the Transformer's per-token decoder)."""
    obs: Literal["full", "nm", "ao"] = "full"
    """Token features the network sees. full: all 52. nm (the NM ablation): proprioception only,
    17 = body_xpos, body_xvelp, body_xvelr, body_xquat and each joint's qpos, qvel. ao
    (Amorpheus/SMP-style observations): nm plus each joint's range and a torso/limb type
    one-hot, 23; no other morphology."""
    context_token: Literal["none", "binary", "onehot"] = "none"
    """Robot-ID context (the NMT ablation with obs=nm): the robot index, as ceil(log2 K) bits
    (binary, at least 1) or a K one-hot, embedded as one extra always-real Transformer token
    (an extra input of the MLPs, a per-token input of the GNN). The 'task' is the robot: a run
    has one env task, so its ID would be constant; with one robot the code is constant too."""
    mlp_dims: tuple[int, ...] = ()
    """Hidden widths of the MLP baselines; () = 3 equal layers sized so that actor + critic
    (all K copies for per_robot_mlp, at least 32 wide) have the Transformer's parameter count
    for the same observations and heads (`mmjax.model.mlp_hidden_dims`)."""
    num_robots: int = 1  # K; set from the env by the trainer (per_robot_mlp, context_token)

    @property
    def uses_hfield(self) -> bool:
        return self.ext_mix == "late"

    @property
    def uses_dropout(self) -> bool:
        if self.arch != "metamorph":
            return False  # the baselines have no dropout
        embed = self.embed_dropout > 0 and self.pos_embedding in ("learnt", "abs")
        return embed or self.encoder_dropout > 0


# Per-task model heads (reference §8.2 table / §12): (ext_mix, decoder hidden dims).
# The reference ships configs for ft, csr (VT) and obstacle only; cylinders get the obstacle
# heads and the escape bowl (terrain, like VT) the VT heads.
TASK_MODEL_HEADS: dict[str, tuple[str, tuple[int, ...]]] = {
    "ft": ("none", ()),
    "vt": ("late", (64,)),
    "csr": ("late", (64,)),
    "obstacle": ("late", (64, 64)),
    "obstacles": ("late", (64, 64)),
    "cylinders": ("late", (64, 64)),
    "escape": ("late", (64,)),
}


def model_for_task(model: ModelConfig, task: str) -> ModelConfig:
    """The model config with the heightmap encoder and decoder the reference uses for `task`."""
    ext_mix, decoder_dims = TASK_MODEL_HEADS[task]
    return dataclasses.replace(model, ext_mix=ext_mix, decoder_dims=decoder_dims)


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (reference §6.1). Samples per iteration = num_envs * rollout_steps."""

    # `--envs` and `--total-steps` are the trainer's short flags for these two.
    num_envs: Annotated[int, tyro.conf.arg(aliases=("--envs",))] = 2048
    rollout_steps: int = 40  # 2048 x 40 = 81 920 = the reference's 32 x 2560
    total_env_steps: Annotated[int, tyro.conf.arg(aliases=("--total-steps",))] = 100_000_000  # PPO.MAX_STATE_ACTION_PAIRS
    epochs: int = 8
    minibatch_size: int = 5120  # PPO.BATCH_SIZE; minibatches per epoch = samples // this (drop-last)
    clip_eps: float = 0.2  # ratio clipping, and value clipping when clip_value
    clip_value: bool = True  # PPO.USE_CLIP_VALUE_FUNC
    gamma: float = 0.99
    gae_lambda: float = 0.95
    value_coef: float = 0.5  # multiplies L_V, which already carries its own factor 0.5 (§6.6)
    entropy_coef: float = 0.0
    learning_rate: float = 3e-4  # PPO.BASE_LR
    min_learning_rate: float = 0.0  # PPO.MIN_LR, reached by the cosine at num_iterations
    warmup_iters: int = 5
    warmup_factor: float = 0.1
    max_grad_norm: float = 0.5
    adam_eps: float = 1e-5
    kl_early_stop: float | None = 0.2  # KL_TARGET_COEF * 0.01; None disables the early stop
    advantage_eps: float = 1e-5  # (A - mean) / (std + eps)
    normalize_obs: bool = True
    normalize_rewards: bool = True
    obs_clip: float = 10.0
    reward_clip: float = 10.0
    norm_eps: float = 1e-8  # x / sqrt(var + eps) in both normalisers

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.rollout_steps

    @property
    def num_minibatches(self) -> int:
        return self.batch_size // self.minibatch_size

    @property
    def num_iterations(self) -> int:
        # The reference: 1e8 // 2560 // 32 = 1220.
        return self.total_env_steps // self.batch_size


@dataclass(frozen=True)
class BalanceConfig:
    """Dynamic replay-buffer balancing (reference §7): robots with short episodes are drawn
    proportionally more often at reset, P_k ~ (max_episode_length / E_k)^prob_alpha."""

    enabled: bool = True  # False: uniform robot draws (ENV.TASK_SAMPLING = uniform_random_strategy)
    ema_alpha: float = 0.1  # E_k <- alpha * len + (1 - alpha) * E_k, per completed episode
    prob_alpha: float = 1.0  # the exponent beta (TASK_SAMPLING.PROB_ALPHA)
    warmup_iters: int = 30  # probabilities written after iterations < this are uniform
    max_episode_length: int = 1000
    seed_episodes: int = 10  # E_k is seeded with the mean of a robot's first this-many episodes


@dataclass(frozen=True)
class FidelityConfig:
    """Fixes of plain bugs in the reference (`metamorph_reference.md` §13). True = fixed (the
    default); the `reference` preset sets them all False to reproduce the reference."""

    rollout_dropout_consistent: bool = True
    """§8.5 / quirk 1. The reference samples a fresh embedding-dropout mask in every forward pass,
    so the stored log-prob and value of a transition come from a different network than the
    update's first forward pass (ratio != 1 before any step). Fix: each transition's dropout key
    is drawn at act time, stored in the rollout and reused by every update pass, so log-probs and
    values are computed by the same function in both places. False: fresh masks per pass."""

    bootstrap_time_limit: bool = True
    """§6.3 / quirk 7. The reference zeroes the advantage of a time-limit step and drops its
    reward (delta * tau). Fix: a truncated step bootstraps from the value of the final in-episode
    observation (`Rollout.truncation_values`); only a termination bootstraps from 0."""

    obs_norm_ignores_padding: bool = True
    """§2.9 / quirk 8. The reference's running observation statistics are per padded slot and
    include the zeros of the padding tokens of smaller robots. Fix: padding tokens are left out of
    the statistics (per-token counts)."""

    balancing_without_lag: bool = True
    """§7 / quirk 10. The reference's robot-sampling list lags the statistics by 1-2 iterations
    (episodes started in iteration k use the list written after iteration k-2). Fix: the
    probabilities written after iteration k are used from iteration k+1. (The reference's crash
    on a robot with fewer than 10 finished episodes is always avoided, see `ppo.balance_weights`.)"""

    @staticmethod
    def reference() -> FidelityConfig:
        return FidelityConfig(
            rollout_dropout_consistent=False,
            bootstrap_time_limit=False,
            obs_norm_ignores_padding=False,
            balancing_without_lag=False,
        )


TASKS = (*ENV_TASKS, "toy")  # the trainer's --task choices


@dataclass(frozen=True)
class FinetuneConfig:
    """Fine-tuning (transfer) from another run's checkpoint (`mmjax.finetune`, reference §10).

    With `init_from` the new run starts from the source's parameters (every array whose name and
    shape match; the rest, e.g. a heightmap encoder the source lacked, keep their fresh init and
    are listed at start-up) and, with `init_obs_stats`, its observation normaliser; the optimiser
    state is fresh. The model's architecture flags default to the source's (the new task still
    picks its heads). The reference loads the same two things; its default
    (`FULL_MODEL = False`, empty substring list) freezes every weight (quirk 11); here all
    weights train unless `trainable` / `frozen` say otherwise."""

    init_from: Annotated[str, tyro.conf.arg(aliases=("--init-from",))] = ""
    """A run folder (its latest checkpoint) or one checkpoint, RUN/checkpoints/STEP."""
    init_obs_stats: bool = True
    """Start from the source's observation normaliser (it keeps updating, as in the reference)."""
    trainable: tuple[str, ...] = ()
    """Train only parameters whose path (e.g. params/actor/decoder_out/kernel) contains one of
    these substrings (the reference's MODEL.FINETUNE.LAYER_SUBSTRING); empty = all."""
    frozen: tuple[str, ...] = ()
    """Then freeze parameters whose path contains one of these (e.g. embed pos_embedding layer_)."""

    @property
    def freezes(self) -> bool:
        return bool(self.trainable or self.frozen)


@dataclass(frozen=True)
class TrainConfig:
    """What `python -m mmjax.train` trains on and where it writes. On the command line these
    fields have no prefix (`--task`, `--robots`, `--num-robots`, `--out`, ...)."""

    task: str = "ft"
    """ft (flat terrain), vt (variable terrain), obstacles, cylinders, escape (`mmjax.envs`);
    toy = the stand-in env of `mmjax.testing` (no physics, for tests of the trainer). The
    trainer sets env.task to this."""
    robots: str = ""
    """Robot folder (xml/NAME.xml + metadata/NAME.json); empty = the bundled unimals/data/train."""
    num_robots: int = 0
    """Train on the first this-many robots of the folder (sorted by name); 0 = all of them."""
    out: str = ""
    """Output folder (config.json, metrics.csv, tb/, checkpoints/, curve.png); empty =
    runs/<timestamp>."""
    checkpoint_every: int = 10
    """Save a checkpoint every this-many iterations (and after the last one); the reference
    saves every 10."""
    keep_checkpoints: int = 3
    """How many of the most recent checkpoints to keep."""
    tensorboard: bool = True
    """Write TensorBoard event files to OUT/tb (needs tensorboardX)."""
    progress: bool = True
    """Show a progress bar with steps/s and the mean return."""
    eval_every: int = 0
    """Every this-many iterations, evaluate the current policy (`mmjax.rollout.make_episode_fn`):
    every training robot for ``eval_trials`` full episodes (to its fall or the time limit, never
    cut by the rollout's length), actions sampled as in training, statistics frozen; the mean
    over robots of their mean raw return is the ``eval_return`` column of metrics.csv, in the
    row of the iteration whose parameters were evaluated. 0 = off."""
    eval_trials: int = 1
    """Episodes per robot in each periodic evaluation (different reset noise)."""
    devices: int = 0
    """Data-parallel training over this many devices (`mmjax.parallel`): the envs split evenly,
    one shard per device, gradients and statistics averaged across them; 0 = all devices (of
    all processes after `jax.distributed.initialize`). 1 is the single-device trainer. The run
    records the number it used; a D-device run equals its 1-device emulation, not a 1-device
    run (each shard has its own PRNG stream and draws minibatches within itself)."""


@dataclass(frozen=True)
class Config:
    """Everything a training run needs: model, PPO, balancing, fidelity fixes, env and the run.

    The trainer derives a few fields (its config.json holds the result): `env.task` and
    `env.num_envs` from `train.task` and `ppo.num_envs` (give `--task` and `--envs`),
    `balance.max_episode_length` from `env.episode_length`, and `model.max_limbs`,
    `model.token_dim`, `model.hfield_dim` from the env; `--task` also picks the model's task
    heads (`model_for_task`) before the other flags apply."""

    model: ModelConfig = field(default_factory=ModelConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    balance: BalanceConfig = field(default_factory=BalanceConfig)
    fidelity: FidelityConfig = field(default_factory=FidelityConfig)
    seed: int = 1409  # RNG_SEED of all three shipped configs
    train: Annotated[TrainConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=TrainConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)


def default() -> Config:
    """Reference hyperparameters with every fix on; the current policy is evaluated every 10
    iterations (`TrainConfig.eval_every`)."""
    return Config(train=TrainConfig(eval_every=10))


def reference() -> Config:
    """The reference implementation: all fixes off (model/PPO and env side) and its 32 envs x
    2560 steps."""
    return Config(
        ppo=PPOConfig(num_envs=32, rollout_steps=2560),
        fidelity=FidelityConfig.reference(),
        env=EnvConfig.reference(),
        train=TrainConfig(eval_every=10),
    )


def paper() -> Config:
    """The paper's table (§14) where it differs from the code; fixes on."""
    return Config(
        model=ModelConfig(num_heads=1, encoder_dropout=0.1),
        ppo=PPOConfig(entropy_coef=0.01),
        train=TrainConfig(eval_every=10),
    )


def smoke() -> Config:
    """Seconds to minutes on a 2-core CPU: a 1-layer d=32 model, 16 envs x 32 steps, 20
    iterations, the first 4 robots of the folder."""
    return Config(
        model=ModelConfig(d_model=32, num_layers=1, num_heads=2, ffn_dim=64),
        ppo=PPOConfig(
            num_envs=16,
            rollout_steps=32,
            total_env_steps=16 * 32 * 20,
            epochs=2,
            minibatch_size=128,
        ),
        balance=BalanceConfig(warmup_iters=2),
        train=TrainConfig(num_robots=4, checkpoint_every=5),
    )


PRESETS = {"default": default, "reference": reference, "paper": paper, "smoke": smoke}

# The paper's baselines and ablations as flags of `python -m mmjax.train`, given after a run's
# preset and other flags, so every variant is trained by the same loop with the same budget
# (`experiments/sweep_baselines.py` runs a set of them over seeds). Paper names: MLP =
# multi-task MLP, per-robot MLP, GNN (NerveNet-style), NM / NPE / HPE / AO / NMT ablations,
# without dynamic balancing, with DFS-order augmentation.
VARIANTS: dict[str, tuple[str, ...]] = {
    "metamorph": (),
    "mlp": ("--model.arch", "mlp"),
    "per_robot_mlp": ("--model.arch", "per_robot_mlp"),
    "gnn": ("--model.arch", "gnn"),
    "nm": ("--model.obs", "nm"),
    "npe": ("--model.pos-embedding", "none"),
    "hpe": ("--model.pos-embedding", "onehot"),
    "ao": ("--model.obs", "ao"),
    "nmt": ("--model.obs", "nm", "--model.context-token", "binary"),
    "no_balance": ("--balance.enabled", "False"),
    "dfs_aug": ("--env.dfs-augmentation", "True"),
}


# --------------------------------------------------------------------------------------------
# JSON round trip (the trainer's config.json)
# --------------------------------------------------------------------------------------------


def to_dict(cfg) -> dict:
    """A config dataclass as plain JSON-able data (tuples become lists)."""
    return dataclasses.asdict(cfg)


def _from_data(hint, value):
    origin = typing.get_origin(hint)
    if origin is Annotated:
        return _from_data(typing.get_args(hint)[0], value)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        return _from_data(options[0], value) if len(options) == 1 else value
    if origin is tuple:
        args = typing.get_args(hint)
        item = args[0] if args else typing.Any
        return tuple(_from_data(item, v) for v in value)
    if hint is float and isinstance(value, int):
        return float(value)
    return value


def from_dict(cls, data: dict):
    """Inverse of `to_dict`; unknown keys are an error, missing keys take their defaults."""
    hints = typing.get_type_hints(cls, include_extras=True)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown config fields {sorted(unknown)}")
    return cls(**{k: _from_data(hints[k], v) for k, v in data.items()})


def save_json(cfg: Config, path) -> None:
    """Writes atomically (a temporary file renamed over `path`), so a kill never leaves half a file."""
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(to_dict(cfg), f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


def load_json(path) -> Config:
    with open(path) as f:
        return from_dict(Config, json.load(f))
