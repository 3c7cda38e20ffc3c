"""Frozen configuration dataclasses: everything a user of ``python -m mmjax.train`` chooses.

A `Config` holds choices only. What follows from them and from the robots (the env's token and
heightmap widths, the number of robots, the episode-length scale of balancing, how the envs
split over devices) is derived once, by `mmjax.run.build_run`, and never stored here.

Defaults follow the original MetaMorph implementation's hyperparameters (its config keys are
named in the comments, e.g. ``PPO.BATCH_SIZE``), with its plain bugs fixed; every fix is a
boolean (`FidelityConfig`, and the fix flags of `EnvConfig`). Presets:

* `default()`   the original hyperparameters, all fixes on, N envs x T steps with the
                original's 81 920 samples per iteration;
* `reference()` the original implementation as far as this goes: all fixes off, 32 envs x 2560;
* `paper()`     the paper's table where it differs from the code (1 head, Transformer dropout
                0.1, entropy 0.01), fixes on;
* `smoke()`     a tiny model and batch that trains in seconds on a 2-core CPU.

Nothing here imports JAX or MJX: a configuration can be read, checked and written anywhere.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro

from mmjax.errors import UserError
from mmjax.files import write_json

Task = Literal["ft", "vt", "obstacles", "cylinders", "escape"]
TASKS: tuple[str, ...] = typing.get_args(Task)
# The trainer's --task also takes the stand-in env without physics (`mmjax.envs.toy`).
TrainTask = Literal["ft", "vt", "obstacles", "cylinders", "escape", "toy"]


@dataclass(frozen=True)
class ModelConfig:
    """Actor and critic networks; both networks share this config. The input widths the env
    gives (token features, heightmap, number of robots) are not choices: `mmjax.model.ModelSpec`
    adds them."""

    d_model: int = 128  # MODEL.LIMB_EMBED_SIZE
    num_layers: int = 5  # TRANSFORMER.NLAYERS
    num_heads: int = 2  # TRANSFORMER.NHEAD (the paper says 1)
    ffn_dim: int = 1024  # TRANSFORMER.DIM_FEEDFORWARD
    embed_dropout: float = 0.1  # hard-coded dropout after the position embedding
    encoder_dropout: float = 0.0  # TRANSFORMER.DROPOUT: attention, FFN and residual dropouts
    pos_embedding: Literal["learnt", "abs", "none", "onehot"] = "learnt"
    """learnt: an N(0, 1) table; abs: sinusoidal; none: the NPE ablation; onehot: the HPE
    ablation (a one-hot of the token index appended to every token's features, no position
    table, no embedding dropout). Transformer only; the other archs have no position embedding."""
    ext_mix: Literal["none", "late"] = "none"
    """Exteroceptive fusion: none (flat terrain) or late (the heightmap's MLP output concatenated
    to every token before the decoder)."""
    ext_hidden_dims: tuple[int, ...] = (64, 64)  # heightmap MLP, ReLU after every layer
    decoder_dims: tuple[int, ...] = ()  # hidden widths of the per-token decoder
    action_std: float = 0.9  # fixed Gaussian std (MODEL.ACTION_STD)
    action_std_fixed: bool = True  # False: trainable log-std vector of size 2L, initialised to 0
    max_limbs: int = 12
    """L, token slots per robot (torso included; MODEL.MAX_LIMBS): every robot is padded to L
    tokens and a robot with more limbs is refused. 12 fits the unimals_100 train split."""
    embed_init: float = 0.1  # token-embedding weight ~ U(-embed_init, embed_init)
    decoder_init: float = 0.01  # last decoder layer weight ~ U(-decoder_init, decoder_init)
    layer_norm_eps: float = 1e-5
    matmul_dtype: Literal["float32", "bfloat16"] = "float32"
    """Operand dtype of the encoder's matmuls (accumulation, parameters and everything else stay
    float32). bfloat16 is a speed option for GPUs; the original computes in float32."""
    activation_dtype: Literal["float32", "bfloat16"] = "float32"
    """Dtype of what each encoder block computes off its residual stream: layer-norm outputs,
    attention projections, the FFN's hidden layer, and their gradients (the residual stream,
    softmax, heads and parameters stay float32). bfloat16 halves the bytes of the update's
    largest tensors and implies bfloat16 matmul operands; the original computes in float32."""
    attention_impl: Literal["einsum", "elementwise"] = "einsum"
    """How self-attention's two small products per head (scores, weighted values; L x L) are
    computed: einsum (batched matrix products) or elementwise (broadcast multiply and sum, which
    XLA fuses into one kernel each). In float32 the same attention up to summation order (einsum
    rounds the weights to bfloat16 under bfloat16 activations, elementwise keeps them float32); a
    speed option."""
    ffn_impl: Literal["xla", "fused"] = "xla"
    """How each encoder block's feed-forward layers (d_model -> ffn_dim -> d_model, ReLU) run:
    xla (two dense layers) or fused (`mmjax.ffn`: kernels that keep the ffn_dim-wide hidden layer
    on chip and recompute it in the backward pass). The same layers and parameters, equal up to
    summation order; a GPU speed option for bf16 operands (with float32 operands XLA's dense
    layers are faster; other backends interpret the kernels, slowly). Needs
    encoder_dropout 0 (the default) and power-of-two widths of at least 16."""

    # ---- Baselines and ablations of the paper, all trained by the same PPO loop. The table of
    # paper names -> flags is `VARIANTS` below; docs in `mmjax/model.py`.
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

    @property
    def uses_hfield(self) -> bool:
        return self.ext_mix == "late"

    @property
    def uses_dropout(self) -> bool:
        if self.arch != "metamorph":
            return False  # the baselines have no dropout
        embed = self.embed_dropout > 0 and self.pos_embedding in ("learnt", "abs")
        return embed or self.encoder_dropout > 0


# Per-task model heads of the original's shipped configs: (ext_mix, decoder hidden dims). It
# ships ft, csr (variable terrain) and obstacle only (the other names are its names for the same
# tasks); cylinders get the obstacle heads and the escape bowl (terrain, like VT) the VT heads.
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
    """The model config with the heightmap encoder and decoder the original uses for `task`."""
    ext_mix, decoder_dims = TASK_MODEL_HEADS[task]
    return dataclasses.replace(model, ext_mix=ext_mix, decoder_dims=decoder_dims)


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters. Samples per iteration = num_envs * rollout_steps."""

    # `--envs` and `--total-steps` are the trainer's short flags for these two.
    num_envs: Annotated[int, tyro.conf.arg(aliases=("--envs",))] = 2048
    rollout_steps: int = 40  # 2048 x 40 = 81 920 = the original's 32 x 2560
    total_env_steps: Annotated[int, tyro.conf.arg(aliases=("--total-steps",))] = 100_000_000  # PPO.MAX_STATE_ACTION_PAIRS
    epochs: int = 8
    minibatch_size: int = 5120  # PPO.BATCH_SIZE; minibatches per epoch = samples // this (drop-last)
    clip_eps: float = 0.2  # ratio clipping, and value clipping when clip_value
    clip_value: bool = True  # PPO.USE_CLIP_VALUE_FUNC
    gamma: float = 0.99
    gae_lambda: float = 0.95
    value_coef: float = 0.5  # multiplies the value loss, which already carries its own factor 0.5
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
        # The original: 1e8 // 2560 // 32 = 1220.
        return self.total_env_steps // self.batch_size


@dataclass(frozen=True)
class BalanceConfig:
    """Dynamic replay-buffer balancing: robots whose episodes end early are drawn more often at
    reset, P_k proportional to (T / E_k)^prob_alpha, with E_k robot k's smoothed episode length
    and T the env's time limit."""

    enabled: bool = True  # False: uniform robot draws (ENV.TASK_SAMPLING = uniform_random_strategy)
    ema_alpha: float = 0.1  # E_k <- alpha * len + (1 - alpha) * E_k, per completed episode
    prob_alpha: float = 1.0  # the exponent (TASK_SAMPLING.PROB_ALPHA)
    warmup_iters: int = 30  # probabilities written after iterations < this are uniform
    seed_episodes: int = 10  # E_k is seeded with the mean of a robot's first this-many episodes


@dataclass(frozen=True)
class FidelityConfig:
    """Fixes of plain bugs of the original implementation on the learning side. True = fixed
    (the default); the `reference` preset sets them all False to reproduce the original."""

    rollout_dropout_consistent: bool = True
    """The original samples a fresh embedding-dropout mask in every forward pass, so the stored
    log-prob and value of a transition come from another network than the update's first
    forward pass (the ratio is not 1 before any step). Fix: each transition's dropout key is
    drawn at act time, stored in the rollout and reused by every update pass, so log-probs and
    values are computed by the same function in both places. False: fresh masks per pass."""

    bootstrap_time_limit: bool = True
    """At a time limit the original zeroes the step's advantage and drops its reward (delta is
    multiplied by 'not truncated'). Fix: a truncated step bootstraps from the value of the
    final in-episode observation (`Rollout.truncation_values`); only a termination bootstraps
    from 0."""

    obs_norm_ignores_padding: bool = True
    """The original's running observation statistics are per padded slot and include the zeros
    of the padding tokens of smaller robots. Fix: padding tokens are left out of the statistics
    (per-token counts)."""

    balancing_without_lag: bool = True
    """The original's robot-sampling list lags the statistics by 1-2 iterations (episodes
    started in iteration k use the list written after iteration k-2). Fix: the probabilities
    written after iteration k are used from iteration k+1. (The original's crash on a robot with
    fewer than 10 finished episodes is always avoided, see `ppo.balance_weights`.)"""

    @staticmethod
    def reference() -> FidelityConfig:
        return FidelityConfig(
            rollout_dropout_consistent=False,
            bootstrap_time_limit=False,
            obs_norm_ignores_padding=False,
            balancing_without_lag=False,
        )


def contact_cap_problem(max_contacts, backend: str) -> str | None:
    """Why a contact cap cannot run on this MJX backend (None when it can), as a flag's message:
    an integer cap is the JAX backend's; Warp sizes its own contact buffer and keeps only contacts
    within margin, which is what "exact" keeps anyway."""
    if isinstance(max_contacts, int) and not isinstance(max_contacts, bool) and backend != "jax":
        return (f"max-contacts {max_contacts} is MJX's JAX-backend contact cap; the {backend} backend sizes "
                "its own contact buffer (use exact or None there)")
    return None


@dataclass(frozen=True)
class EnvConfig:
    """The env's settings and its fidelity flags (True = the original's bug fixed). The task
    and the number of envs are the run's (`--task`, `--envs`), given to the env beside this."""

    frame_skip: int = 4
    episode_length: int = 1000  # the time limit, in control steps
    fall_ratio: float | None = None
    """ENV.STAND_HEIGHT_RATIO: an episode ends when the torso is below this fraction of its
    starting height above the ground. None: 0.3 on variable terrain, 0.5 elsewhere."""
    edge_y: float = 19.0  # |y| >= this ends VT/obstacle episodes (20 - |y| <= 1)
    escape_bonus: float = 100.0
    escape_radius: float | None = None  # None: the bowl's half size minus 8 m = 42 m
    ctrl_cost_weight: float = 0.0  # ENV.CTRL_COST_WEIGHT (0 in every shipped config)
    reset_noise: float = 0.005  # Uniform(-x, x) on every real qpos and qvel entry at reset
    nan_velocity_limit: float = 1e3  # |qvel| above this counts as a blown-up simulation
    max_terrain_resets: int | None = None
    """Terrains generated per step for auto-resets (the envs that finished); None:
    min(num_envs, max(8, num_envs // 16)). Envs finishing beyond it in one step keep their
    previous terrain (counted in ``info['terrain_reused']``)."""

    ls_iterations: int = 10
    """Line-search iterations of the constraint solver per solver iteration (MuJoCo's default
    is 50). Under vmap MJX's line search runs all of them on every solver iteration (its loop
    over the batch becomes a select), where MuJoCo C stops when done; on random actions of the
    benchmark robots C never needed more than 10, and the template passes the equivalence check
    against C unchanged with the cap (BENCHMARKS.md, "Solver line search"). 50 is MuJoCo's."""

    solver_iterations: int | None = None
    """Cap on the constraint solver's iterations per physics step; None keeps the template's
    (MuJoCo's 100, the reference's). Under vmap MJX's solver loop runs until the slowest env of
    the batch has converged, so every env pays for the slowest one's iterations; a cap bounds
    that, and changes what is computed where an env would need more (BENCHMARKS.md, "The solver
    loop under vmap")."""

    max_contacts: int | Literal["exact"] | None = "exact"
    """Contacts kept per env and physics step, the nearest ones (MJX's ``max_contact_points``,
    the template's contact cap: `mmjax.template`). None keeps every contact of every pair of the
    template; most involve ghost geoms, which never touch, yet each is a set of constraint rows
    the solver works through. "exact" (the default) keeps as many as the pairs among one robot's
    own geoms can make (the worst robot), so only ghost contacts are dropped and nothing computed
    changes but the order of sums; the solver has fewer rows, so the env steps faster
    (BENCHMARKS.md, "A contact cap"). An integer N keeps N, which changes the physics only where
    more than N contacts are near at once (``info['contact_cap_reached']`` counts the steps where
    every kept contact was within its margin). The Warp backend keeps only contacts within their
    margins anyway, so "exact" and None are the same there and an integer is refused."""

    spread_phases: bool = False
    """Start every env at a random point of its first episode's time limit: the first episode
    of env i may last only ``episode_length - o_i`` steps, o_i ~ Uniform{0, ..., episode_length - 1}.
    With all envs reset together and short rollouts (40 steps), no episode can reach the time
    limit for the first episode_length / 40 iterations and the resets then come in waves; with
    spread phases time-limit episodes arrive from the first iteration on, as they do in a run
    whose rollouts span several episodes per env. A first episode that hits its shortened limit
    is reported in ``info['phase_cut']`` and is left out of the episode statistics and the
    balancing (it is still a truncation for the PPO targets); one that ends by a fall first is a
    complete episode like any other. Off by default, as in the reference: on the GPU it changed
    neither the learning curve nor when the reference's headline first exists (BENCHMARKS.md,
    "Learning parity on an H100")."""

    physics_precision: Literal["default", "high", "highest"] = "highest"
    """Precision of the float32 matrix products inside the env's physics (MJX's mass matrix,
    constraint Jacobians and solver; `mmjax.physics.matmul_precision` around the env's step and
    reset). "highest" (the default) is full float32, what the CPU computes and the equivalence
    check verifies; "default" leaves JAX's setting alone, which on NVIDIA GPUs since Ampere runs
    float32 products as TF32 (about 10 mantissa bits) and makes the template's accelerations on
    the GPU far less accurate than on the CPU (BENCHMARKS.md, "Physics precision on the GPU").
    The policy's matmuls are set separately (``ModelConfig.matmul_dtype``)."""

    physics_backend: Literal["jax", "warp"] = "jax"
    """MJX backend that steps the env (`mmjax.physics`). "jax": MJX's JAX pipeline, the one the
    equivalence check verifies in float64. "warp": MJX's Warp backend (``pip install
    'mmjax[warp]'``; float32, its kernels compiled by Warp on first use and cached on disk),
    checked against MuJoCo C by ``python -m mmjax.template check --backend warp``; flat terrain
    only (Warp shares one height field among all envs, where terrain tasks give every env its
    own). On a GPU it needs XLA's command buffers off, ``XLA_FLAGS=--xla_gpu_enable_command_buffer=``
    set before the process starts (`mmjax.physics.check_backend` says so otherwise)."""

    renormalize_reset_quat: bool = True
    """The original adds the reset noise to the torso quaternion and does not renormalise it.
    True: the quaternion is renormalised after the noise."""

    exact_heightmap: bool = True
    """The original writes the heightmap array into MuJoCo height fields mirrored in y (rubble
    and bowl bumps are felt on the other side than seen) with a vertex spacing of 2 L/(n-1)
    instead of the observation's 0.1 m. True: physics = observation (vertices at cell centres,
    0.1 m apart, not mirrored); rows also use floor(10 (y_top - y)) instead of the original's
    R/2 - floor(10 y), which is one row off for y not on the grid."""

    obstacles_on_floor: bool = True
    """The original's obstacle boxes float 0.1 m above the floor up to z = 5.1 while its
    heightmap reports 3.0, and its walls reach z = 3 while it reports 4. Here obstacles and walls
    are 2 m blocks on the floor (top z = 3) either way; True reports the true height (3) for
    walls, False the original's 4. (The 0.1 m gap under the obstacles is not modelled.)"""

    keep_contact_exclusions: bool = True
    """The original drops the robots' <contact><exclude> pairs. True: kept. (A template option:
    used when the env's template is built from robots.)"""

    exact_capsule_inertia: bool = True
    """The original ran MuJoCo 2.0, which gave a capsule limb the mass and inertia of a cylinder
    of its radius, as long as its middle section plus one radius (3-5 % lighter than the
    capsule); MuJoCo from 2.1.1 on gives the capsule's own. True: the capsule's own. False: the
    original's (`unimals.robot.with_old_capsule_inertia`). (Used when the env's template is
    built from robots.)"""

    dfs_augmentation: bool = False
    """DFS-order augmentation (the paper's): every episode sees its robot's tokens in a random
    depth-first order (the children of every limb visited in a random order), actions mapped
    back to the robot's own order; the trainer wraps the env in
    ``mmjax.envs.augment.DFSAugmentedEnv``. (The original's partial version, a full mirror with
    probability 0.5, is not reproduced.)"""

    @staticmethod
    def reference(**kw) -> EnvConfig:
        """Every env-side fix off (the original's behaviour)."""
        return EnvConfig(
            renormalize_reset_quat=False, exact_heightmap=False, obstacles_on_floor=False,
            keep_contact_exclusions=False, exact_capsule_inertia=False, **kw,
        )

    def problems(self) -> list[str]:
        """What is wrong with these settings (empty when nothing), one line each."""
        out = [f"--env.{name.replace('_', '-')} must be >= 1 (got {getattr(self, name)})"
               for name in ("frame_skip", "episode_length", "ls_iterations") if getattr(self, name) < 1]
        if self.max_terrain_resets is not None and self.max_terrain_resets < 1:
            out.append(f"--env.max-terrain-resets must be >= 1 (got {self.max_terrain_resets})")
        if self.solver_iterations is not None and self.solver_iterations < 1:
            out.append(f"--env.solver-iterations must be >= 1 (got {self.solver_iterations})")
        if self.max_contacts is not None and self.max_contacts != "exact" and (
                isinstance(self.max_contacts, bool) or not isinstance(self.max_contacts, int) or self.max_contacts < 1):
            out.append(f"--env.max-contacts must be 'exact', an integer >= 1 or None (got {self.max_contacts!r})")
        if problem := contact_cap_problem(self.max_contacts, self.physics_backend):
            out.append(f"--env.{problem}")
        return out


@dataclass(frozen=True)
class FinetuneConfig:
    """Fine-tuning (transfer) from another run's checkpoint (`mmjax.finetune`).

    With `init_from` the new run starts from the source's parameters (every array whose name and
    shape match; the rest, e.g. a heightmap encoder the source lacked, keep their fresh init and
    are listed at start-up) and, with `init_obs_stats`, its observation normaliser; the optimiser
    state is fresh. The model's architecture flags default to the source's (the new task still
    picks its heads). The original loads the same two things; its default
    (``FULL_MODEL = False`` with an empty substring list) freezes every weight; here all weights
    train unless `trainable` / `frozen` say otherwise."""

    init_from: Annotated[str, tyro.conf.arg(aliases=("--init-from",))] = ""
    """A run folder (its latest checkpoint) or one checkpoint, RUN/checkpoints/STEP."""
    init_obs_stats: bool = True
    """Start from the source's observation normaliser (it keeps updating, as in the original)."""
    trainable: tuple[str, ...] = ()
    """Train only parameters whose path (e.g. params/actor/decoder_out/kernel) contains one of
    these substrings (the original's MODEL.FINETUNE.LAYER_SUBSTRING); empty = all."""
    frozen: tuple[str, ...] = ()
    """Then freeze parameters whose path contains one of these (e.g. embed pos_embedding layer_)."""

    @property
    def freezes(self) -> bool:
        return bool(self.trainable or self.frozen)


@dataclass(frozen=True)
class TrainConfig:
    """What `python -m mmjax.train` trains on and where it writes. On the command line these
    fields have no prefix (`--task`, `--robots`, `--num-robots`, `--out`, ...)."""

    task: TrainTask = "ft"
    """ft (flat terrain), vt (variable terrain), obstacles, cylinders, escape (`mmjax.envs`);
    toy = the stand-in env of `mmjax.envs.toy` (no physics, for tests of the trainer)."""
    robots: str = ""
    """Robot folder (xml/NAME.xml + metadata/NAME.json); empty = the bundled unimals/data/train."""
    num_robots: int = 0
    """Train on the first this-many robots of the folder (sorted by name); 0 = all of them."""
    out: str = ""
    """Output folder (config.json, run.json, metrics.csv, tb/, checkpoints/, curve.png); empty =
    runs/<timestamp>."""
    checkpoint_every: int = 10
    """Save a checkpoint every this-many iterations (and after the last one); the original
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
    """Everything a training run is given: model, PPO, balancing, fidelity fixes, env and the run.
    `--task` also picks the model's task heads (`model_for_task`) before the other flags apply."""

    model: ModelConfig = field(default_factory=ModelConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    balance: BalanceConfig = field(default_factory=BalanceConfig)
    fidelity: FidelityConfig = field(default_factory=FidelityConfig)
    seed: int = 1409  # RNG_SEED of all three shipped configs
    train: Annotated[TrainConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=TrainConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)


# The presets' periodic evaluation: each one is a whole 1000-step episode per robot, stepped
# in sequence at a small batch, so it costs several training iterations of device time; every
# 50 iterations (4.1 M env steps) keeps it a small share of a run (BENCHMARKS.md, "Learning
# parity on an H100"). Short runs that want a denser curve pass --eval-every.
EVAL_EVERY = 50


def default() -> Config:
    """The original hyperparameters with every fix on; the current policy is evaluated every
    `EVAL_EVERY` iterations (`TrainConfig.eval_every`)."""
    return Config(train=TrainConfig(eval_every=EVAL_EVERY))


def reference() -> Config:
    """The original implementation: all fixes off (model/PPO and env side) and its 32 envs x
    2560 steps."""
    return Config(
        ppo=PPOConfig(num_envs=32, rollout_steps=2560),
        fidelity=FidelityConfig.reference(),
        env=EnvConfig.reference(),
        train=TrainConfig(eval_every=EVAL_EVERY),
    )


def paper() -> Config:
    """The paper's hyperparameter table where it differs from the code; fixes on."""
    return Config(
        model=ModelConfig(num_heads=1, encoder_dropout=0.1),
        ppo=PPOConfig(entropy_coef=0.01),
        train=TrainConfig(eval_every=EVAL_EVERY),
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
# JSON round trip (a run's config.json)
# --------------------------------------------------------------------------------------------

# Values config.json held before they became derived (`mmjax.run`): read from old run folders
# (their model widths still describe the old runs' networks), never written.
DERIVED_BEFORE = {"env": ("task", "num_envs"), "balance": ("max_episode_length",),
                  "model": ("token_dim", "hfield_dim", "num_robots")}
# Settings a run saved before they existed took these values, not today's defaults: one device
# before --devices, MuJoCo's 50 line-search iterations before env.ls_iterations, JAX's own
# matmul precision before env.physics_precision, MJX's JAX backend before env.physics_backend,
# every contact of the template before env.max_contacts.
ADDED_LATER = {("train", "devices"): 1, ("env", "ls_iterations"): 50, ("env", "physics_precision"): "default",
               ("env", "physics_backend"): "jax", ("env", "max_contacts"): None}


class ConfigFileError(UserError):
    """A config.json that cannot be read as a Config; the message names the file."""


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
    if origin is Literal:
        if value not in typing.get_args(hint):
            raise ValueError(f"{value!r} is not one of {', '.join(map(repr, typing.get_args(hint)))}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        item = args[0] if args else typing.Any
        return tuple(_from_data(item, v) for v in value)
    if hint is float and isinstance(value, int):
        return float(value)
    return value


def from_dict(cls, data: dict):
    """Inverse of `to_dict`; unknown keys and values outside a Literal are errors, missing keys
    take their defaults."""
    hints = typing.get_type_hints(cls, include_extras=True)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown config fields {sorted(unknown)}")
    out = {}
    for k, v in data.items():
        try:
            out[k] = _from_data(hints[k], v)
        except ValueError as e:
            raise ValueError(f"{cls.__name__}.{k}: {e}") from None
    return cls(**out)


def save_json(cfg: Config, path) -> None:
    """Writes atomically, so a kill never leaves half a file."""
    write_json(path, to_dict(cfg))


def read_saved(path) -> tuple[Config, dict]:
    """(the Config of a config.json, the derived values it holds if an old version wrote it:
    {"model.token_dim": 52, ...}, empty for a current one). Settings that did not exist when the
    run was saved take the values it used (`ADDED_LATER`)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        old = {}
        for section, names in DERIVED_BEFORE.items():
            part = dict(data.get(section, {}))
            old.update({f"{section}.{n}": part.pop(n) for n in names if n in part})
            data[section] = part
        for (section, name), value in ADDED_LATER.items():
            data.setdefault(section, {}).setdefault(name, value)
        return from_dict(Config, data), old
    except (OSError, ValueError, TypeError, AttributeError) as e:
        raise ConfigFileError(f"{path}: not a readable mmjax config ({e})") from None


def load_json(path) -> Config:
    return read_saved(path)[0]


# --------------------------------------------------------------------------------------------
# run.json: what the trainer derived for a run (`mmjax.run.Run.record`)
# --------------------------------------------------------------------------------------------

RUN_RECORD = "run.json"


def read_record(run_dir) -> dict:
    """A run folder's record of its derived values: run.json, or for a run saved before it
    existed, the model widths its config.json held ({"model": {...}}). Empty if neither."""
    run_dir = Path(run_dir)
    path = run_dir / RUN_RECORD
    if path.is_file():
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise ConfigFileError(f"{path}: unreadable ({e})") from None
    if not (run_dir / "config.json").is_file():
        return {}
    _, old = read_saved(run_dir / "config.json")
    model = {k.split(".", 1)[1]: v for k, v in old.items() if k.startswith("model.")}
    return {"model": model} if model else {}
