"""A training run's derived values, computed once from its `Config`: ``build_run(cfg) -> Run``.

The config holds what the user chose; everything that follows from it and from the robots is
worked out here and nowhere else: the device layout (D devices, N / D envs and minibatch / D
samples per device), the env of one device (its robots, task, time limit, DFS augmentation),
the network's input sizes (`ModelSpec`: token features, heightmap width, number of robots),
and the programs of one iteration (`Programs`: single device, or data parallel through
`mmjax.parallel`) and of the periodic evaluation. ``Run.record`` is the part a run folder
keeps as run.json.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

from mmjax import parallel
from mmjax.config import Config
from mmjax.envs import make_env
from mmjax.envs.augment import DFSAugmentedEnv
from mmjax.envs.toy import HFIELD_DIM as TOY_HFIELD_DIM
from mmjax.envs.toy import ToyEnv
from mmjax.errors import UserError
from mmjax.model import ActorCritic, ModelSpec
from mmjax.policy import make_act
from mmjax.ppo import shard_sizes
from mmjax.rollout import make_episode_fn, make_iteration
from unimals.robot import BUNDLED_TRAIN, load_robot_dir


class RunError(UserError):
    """A configuration that cannot run here (devices, their split); the message says why."""


@dataclasses.dataclass(frozen=True)
class DeviceLayout:
    num_devices: int
    envs_per_device: int
    minibatch_per_device: int


def device_layout(cfg: Config) -> DeviceLayout:
    """How the run's envs and minibatches split over its devices (``--devices``, 0 = all)."""
    if cfg.train.devices < 0:
        raise RunError(f"--devices must be >= 0 (got {cfg.train.devices})")
    d, available = parallel.resolve_devices(cfg.train.devices), jax.device_count()
    if d > available:
        raise RunError(f"--devices {d}: only {available} device(s) present ({jax.default_backend()}); a resumed "
                       "run keeps the number of devices it started with")
    try:
        envs, minibatch = shard_sizes(cfg.ppo, d)
    except ValueError as e:
        raise RunError(str(e)) from None
    return DeviceLayout(d, envs, minibatch)


@dataclasses.dataclass(frozen=True)
class Run:
    cfg: Config
    layout: DeviceLayout
    env: Any  # one device's env: N / D envs (`mmjax.envs.Env`, `ToyEnv`, maybe DFS-augmented)
    model: ModelSpec
    robot_names: tuple[str, ...]

    @property
    def record(self) -> dict:
        """What a run folder keeps of the derived values (run.json)."""
        m = self.model
        return {
            "task": self.env.task, "robots": list(self.robot_names), "episode_length": self.env.episode_length,
            "devices": self.layout.num_devices, "envs_per_device": self.layout.envs_per_device,
            "minibatch_per_device": self.layout.minibatch_per_device,
            "model": {"token_dim": m.token_dim, "hfield_dim": m.hfield_dim, "num_robots": m.num_robots},
        }


def build_env(cfg: Config, num_envs: int, num_devices: int = 1):
    """The env of one of `num_devices` devices (`num_envs` of the run's envs) and its robots'
    names: the toy env, or the task's env over the robot folder (its first ``--num-robots``)."""
    t = cfg.train
    if t.task == "toy":
        env = ToyEnv(num_envs, max_limbs=cfg.model.max_limbs,
                     hfield_dim=TOY_HFIELD_DIM if cfg.model.uses_hfield else 0)
        names = tuple(f"toy{k}" for k in range(env.num_robots))
    else:
        robots = load_robot_dir(t.robots or BUNDLED_TRAIN, limit=t.num_robots or None, max_limbs=cfg.model.max_limbs)
        env_cfg = parallel.shard_env_config(cfg.env, num_devices)
        env = make_env(robots, env_cfg, t.task, num_envs, max_limbs=cfg.model.max_limbs)
        names = tuple(r.name for r in robots)
    if cfg.env.dfs_augmentation:
        env = DFSAugmentedEnv(env)
    return env, names


def build_run(cfg: Config) -> Run:
    """Every derived value of the run configured by `cfg` (builds its env: robots are loaded
    and compiled into the template)."""
    layout = device_layout(cfg)
    env, names = build_env(cfg, layout.envs_per_device, layout.num_devices)
    model = ModelSpec.of(cfg.model, token_dim=int(env.token_dim), hfield_dim=int(env.hfield_dim),
                         num_robots=int(env.num_robots))
    return Run(cfg=cfg, layout=layout, env=env, model=model, robot_names=names)


@dataclasses.dataclass(frozen=True)
class Programs:
    """One iteration on the run's devices: ``first(seed)`` the initial carry, ``place(carry)``
    a carry (restored, fine-tuned) put onto the devices' layout, ``compile(carry)`` the
    compiled iteration, (carry) -> (carry, metrics)."""

    optimizer: Any
    first: Callable
    place: Callable
    compile: Callable


def programs(run: Run) -> Programs:
    cfg, d, model = run.cfg, run.layout.num_devices, ActorCritic(run.model)
    if d == 1:
        optimizer, _, init, iteration = make_iteration(cfg, run.env, model)
        # A fresh carry committed to the device as a restored one is: JAX lowers uncommitted PRNG
        # keys with sharding constraints, so the iteration of a resumed session would be another
        # program, never found in a persistent compilation cache (JAX_COMPILATION_CACHE_DIR).
        place = lambda c: jax.device_put(c, jax.devices()[0])  # noqa: E731
        return Programs(optimizer, first=lambda seed: place(jax.jit(init)(jax.random.key(seed))), place=place,
                        compile=lambda c: jax.jit(iteration).lower(c).compile())
    mesh = parallel.make_mesh(d)
    optimizer, _, init, iteration = parallel.make_parallel_iteration(cfg, run.env, model, d, mesh)
    place = lambda c: parallel.place(c, mesh)  # noqa: E731
    return Programs(
        optimizer,
        # The key is made inside the jit, so no process passes a host-local array to the mesh.
        first=lambda seed: place(jax.jit(lambda: init(jax.random.key(seed)))()),
        place=place,
        compile=lambda c: parallel.jit_iteration(iteration, c, mesh).lower(c).compile(),
    )


EVAL_COLUMNS = ("eval_return", "eval_length")


def periodic_eval(run: Run) -> Callable | None:
    """evaluate(params, obs_stats) -> {eval_return, eval_length} (device scalars), or None when
    ``--eval-every`` is 0 or the task has no robots (toy). Every training robot runs
    ``eval_trials`` whole episodes (`mmjax.rollout.make_episode_fn`) on an env of its own over
    the training template, without spread phases; actions are sampled (dropout on) as in the
    rollout; the reset noise is the same at every evaluation, so successive figures differ by
    the policy."""
    cfg = run.cfg
    if cfg.train.eval_every <= 0 or cfg.train.task == "toy":
        return None
    base = getattr(run.env, "env", run.env)  # the plain env under the DFS-order augmentation
    K, R = base.num_robots, cfg.train.eval_trials
    eval_cfg = dataclasses.replace(base.config, spread_phases=False, max_terrain_resets=None)
    act = make_act(ActorCritic(run.model), cfg.ppo)
    episodes = make_episode_fn(lambda p, s, obs, k: act(p, s, obs, k, False),
                               make_env(base.template, eval_cfg, base.task, K * R))
    robot_idx = jnp.repeat(jnp.arange(K, dtype=jnp.int32), R)
    key = jax.random.fold_in(jax.random.key(cfg.seed), 0xE7A1)

    def evaluate(params, obs_stats):
        ret, length, _ = episodes(params, obs_stats, robot_idx, key)
        return dict(eval_return=jnp.mean(ret.reshape(K, R).mean(axis=1)), eval_length=jnp.mean(length))

    return evaluate
