"""The multi-robot UNIMAL env as ONE env in Brax's functional shape, for other JAX RL code.

    env = UnimalEnv(robots, EnvConfig(), "ft")             # robots: a list or a Template
    state = env.reset(rng)                                  # the episode's robot drawn from rng
    state = env.step(state, action)                         # action (2L,), in [-1, 1]
    states = jax.vmap(env.reset)(jax.random.split(rng, n))  # a batch of n envs is a vmap
    states = jax.vmap(env.step)(states, actions)

``State(pipeline_state, obs, reward, done, metrics, info)`` has the fields of Brax's
``brax.envs.base.State`` (and ``reset`` / ``step`` / ``observation_size`` / ``action_size`` /
``backend`` / ``unwrapped`` those of ``brax.envs.base.Env``), so Brax's training code and
wrappers take the env as it is; Brax itself is not needed to use it.

**One implementation.** ``UnimalEnv`` is the trainer's ``mmjax.envs.Env`` with ``num_envs = 1``,
its leading batch axis squeezed away: the physics, observations, rewards, terminations and
resets are that env's code. ``pipeline_state`` is that env's whole ``EnvState`` (MJX data, robot
index, terrain, episode counters and PRNG key of this env), so anything that stores and restores
it (Brax's ``AutoResetWrapper``) keeps a robot, its physics and its terrain together. Under vmap
each env gathers its robot's rows of the template's stacked tables; the batch of a vmapped
``UnimalEnv`` equals the trainer's batched env on the same robots and actions
(``tests/test_brax_env.py``).

**Robots.** ``reset(rng)`` draws the episode's robot from ``robot_probs`` (default uniform over
the template's K robots) with ``rng``; ``reset_robot(rng, k)`` pins it. A finished episode is
followed, inside ``step``, by a fresh episode whose robot is drawn again from ``robot_probs``,
with fresh reset noise and (terrain tasks) a fresh terrain.

**Episodes: the env is its own EpisodeWrapper and AutoResetWrapper.** ``step`` applies the time
limit (``EnvConfig.episode_length``) and resets finished episodes itself, and reports what
Brax's ``EpisodeWrapper`` would have added: ``done`` (float, 1 on the step an episode ended: the
observation returned on that step is already the next episode's), ``info['truncation']`` (1 if it
was cut: time limit or a NaN reset, not a fall), ``info['steps']`` (steps of the episode so far;
its length on its last step), ``info['episode_done']`` and ``info['episode_metrics']``
(``sum_reward``, ``length``: the running sums, complete on the last step). Therefore:

* ``brax.envs.wrappers.training.VmapWrapper`` and ``EvalWrapper`` take it as it is;
* Brax's PPO trains it through ``wrap_for_brax_training`` (``ppo.train(env,
  wrap_env_fn=wrap_for_brax_training, episode_length=env.episode_length, ...)``), which vmaps
  it and checks that Brax's episode length is the env's;
* Brax's ``EpisodeWrapper`` and ``AutoResetWrapper`` (``brax.envs.training.wrap``) are not to be
  stacked on it: the auto-reset wrapper would restore each env's first state on every done (every
  episode of an env slot would then replay its first robot, terrain and reset noise) and the
  episode wrapper would add the rewards a second time into ``episode_metrics``.

**Observations** (``obs="dict"``, raw values, the trainer's ``Obs`` without its batch axis):
``tokens`` (L, 52) float32 (one 52-number token per limb slot, zeros on padding; layout in
``mmjax.envs.TOKEN_SLICES``), ``obs_padding_mask`` (L,) bool (True = no limb), ``act_padding_mask``
(2L,) bool (True = no joint in that action slot), ``hfield`` (H,) float32 (the 1410-cell heightmap
on terrain tasks, H = 0 on flat terrain), ``limb_parent`` (L,) int32 (parent token, -1 for the
torso and padding), ``robot_idx`` () int32, and ``state``: the flat vector of the MLP baselines
(``mmjax.model.flat_mlp_input``: tokens with padding zeroed, the padding mask as 0/1, the
heightmap). ``obs="flat"`` returns that vector alone, the form Brax's MLP networks read.

**Actions** (2L,): slot 2i drives the x hinge of limb token i, slot 2i + 1 its y hinge; slots with
``act_padding_mask`` True have no joint and are ignored; MuJoCo clips controls to [-1, 1].
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Literal

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from mmjax.config import EnvConfig
from mmjax.envs import EnvState, Obs, make_env
from mmjax.model import flat_mlp_input


@flax.struct.dataclass
class State:
    """One env's state, with the fields of ``brax.envs.base.State``."""

    pipeline_state: EnvState  # the trainer env's EnvState of this env (no batch axis)
    obs: Any  # dict of arrays (obs="dict") or the flat vector (obs="flat")
    reward: jax.Array  # () float32, raw
    done: jax.Array  # () float32, 1.0 on the step an episode ended
    metrics: dict = flax.struct.field(default_factory=dict)
    info: dict = flax.struct.field(default_factory=dict)


def _without_key(fn, s: EnvState) -> EnvState:
    """fn on every array of the EnvState except its PRNG key (the env's only unbatched field)."""
    return jax.tree.map(fn, s.replace(key=None)).replace(key=s.key)


def squeeze(s: EnvState) -> EnvState:
    """A one-env EnvState of the trainer's env without its batch axis."""
    return _without_key(lambda x: x[0], s)


def unsqueeze(s: EnvState) -> EnvState:
    """The inverse of ``squeeze``."""
    return _without_key(lambda x: x[None], s)


def flat_observation(obs: Obs) -> jax.Array:
    """The MLP input vector (…, L*53 + H) of observations with any leading batch shape."""
    lead = obs.tokens.shape[:-2]
    n = int(np.prod(lead, dtype=int))
    flat = lambda x: x.reshape((n,) + x.shape[len(lead):])  # noqa: E731
    x = flat_mlp_input(flat(obs.tokens), flat(obs.obs_padding_mask), flat(obs.hfield))
    return x.reshape(lead + x.shape[-1:])


def _robot_probs(robot_probs, num_robots: int) -> jax.Array:
    if robot_probs is None:
        return jnp.full((num_robots,), 1.0 / num_robots, jnp.float32)
    p = np.asarray(robot_probs, np.float64).reshape(-1)
    if p.shape != (num_robots,) or not np.all(np.isfinite(p)) or np.any(p < 0) or p.sum() <= 0:
        raise ValueError(f"robot_probs must be {num_robots} non-negative numbers with a positive sum "
                         f"(one per robot), got {np.asarray(robot_probs).tolist()}")
    return jnp.asarray(p / p.sum(), jnp.float32)


class UnimalEnv:
    """One env of the multi-robot UNIMAL tasks in Brax's functional shape (module docstring).

    ``robots_or_template``, ``config``, ``task``: as ``mmjax.envs.make_env`` (robots: a list of
    ``unimals.robot.Robot`` or a ``Template``; ``max_terrain_resets`` is not used: a batch is a
    vmap); ``robot_probs``: (K,) probabilities of the robots of new episodes (normalised; default
    uniform); ``obs``: "dict" or "flat"."""

    def __init__(self, robots_or_template, config: EnvConfig = EnvConfig(), task: str = "ft", robot_probs=None,
                 obs: Literal["dict", "flat"] = "dict"):
        if obs not in ("dict", "flat"):
            raise ValueError(f"obs must be 'dict' or 'flat', got {obs!r}")
        self.env = make_env(robots_or_template, dataclasses.replace(config, max_terrain_resets=None), task, 1)
        self.obs_type = obs
        self.robot_probs = _robot_probs(robot_probs, self.env.num_robots)

    # ------------------------------------------------------------------ sizes and names

    @property
    def config(self) -> EnvConfig:
        return self.env.config

    @property
    def template(self):
        return self.env.template

    @property
    def num_robots(self) -> int:
        return self.env.num_robots

    @property
    def robot_names(self) -> list[str]:
        return [r.name for r in self.env.template.robots]

    @property
    def task(self) -> str:
        return self.env.task

    @property
    def episode_length(self) -> int:
        return self.env.episode_length

    @property
    def action_size(self) -> int:
        return 2 * self.env.max_limbs

    @functools.cached_property
    def observation_size(self):
        """int (obs="flat") or {name: shape} (obs="dict"), as Brax's ``PipelineEnv`` reports it."""
        obs = jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs
        return obs.shape[-1] if self.obs_type == "flat" else {k: v.shape for k, v in obs.items()}

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def unwrapped(self) -> UnimalEnv:
        return self

    # ------------------------------------------------------------------ API

    def reset(self, rng: jax.Array) -> State:
        """A new episode; its robot drawn from ``robot_probs`` with ``rng``."""
        return self._state(squeeze(self.env.reset(rng, self.robot_probs)), None)

    def reset_robot(self, rng: jax.Array, robot) -> State:
        """A new episode of robot ``robot`` (an int or a () int array); the same PRNG stream as
        ``reset`` otherwise. Later episodes draw their robot from ``robot_probs``."""
        robot_idx = jnp.reshape(jnp.asarray(robot, jnp.int32), (1,))
        return self._state(squeeze(self.env.reset(rng, self.robot_probs, robot_idx=robot_idx)), None)

    def step(self, state: State, action: jax.Array) -> State:
        """One control step (``frame_skip`` physics steps); auto-reset where the episode ended."""
        s = self.env.step(unsqueeze(state.pipeline_state), jnp.asarray(action)[None], self.robot_probs)
        return self._state(squeeze(s), state)

    def observation(self, obs: Obs):
        """The observation of this env's ``Obs`` in the chosen form (any leading batch shape)."""
        flat = flat_observation(obs)
        if self.obs_type == "flat":
            return flat
        return dict(tokens=obs.tokens, obs_padding_mask=obs.obs_padding_mask, act_padding_mask=obs.act_padding_mask,
                    hfield=obs.hfield, limb_parent=obs.limb_parent, robot_idx=obs.robot_idx, state=flat)

    def _state(self, s: EnvState, prev: State | None) -> State:
        done = (s.terminated | s.truncated).astype(jnp.float32)
        length = s.info["episode_length"].astype(jnp.float32)
        # Entries that outer wrappers put into info / metrics are carried along, as Brax's
        # envs do (AutoResetWrapper reads its own entries back after the inner step).
        info = dict(prev.info) if prev is not None else {}
        info.update(s.info)
        info.update(
            truncation=s.truncated.astype(jnp.float32),
            steps=length,
            episode_done=done,
            episode_metrics=dict(sum_reward=s.info["episode_return"], length=length),
        )
        metrics = dict(prev.metrics) if prev is not None else {}
        return State(pipeline_state=s, obs=self.observation(s.obs), reward=s.reward, done=done, metrics=metrics,
                     info=info)


def wrap_for_brax_training(env: UnimalEnv, episode_length: int | None = None, action_repeat: int = 1,
                           randomization_fn=None):
    """The batched env for Brax's trainers: pass as ``wrap_env_fn`` (the signature of
    ``brax.envs.training.wrap``). It is ``VmapWrapper(env)``: the env applies its own time limit
    and auto-reset (module docstring), so Brax's episode length must be the env's and there is
    no action repeat (the env's ``frame_skip`` is its repeat) or domain randomisation."""
    from brax.envs.wrappers.training import VmapWrapper  # brax is an optional extra: pip install mmjax[brax]

    if episode_length is not None and episode_length != env.episode_length:
        raise ValueError(f"episode_length {episode_length} differs from the env's {env.episode_length} "
                         "(EnvConfig.episode_length is the time limit; pass the same number)")
    if action_repeat != 1:
        raise ValueError(f"action_repeat must be 1 (got {action_repeat}); EnvConfig.frame_skip sets the physics "
                         "steps per action")
    if randomization_fn is not None:
        raise ValueError("randomization_fn is not supported: the env's robots and terrains are its randomisation")
    return VmapWrapper(env)
