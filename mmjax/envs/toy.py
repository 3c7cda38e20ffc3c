"""A tiny pure-JAX stand-in env with MetaMorph-shaped observations, behind the same interface
as `mmjax.envs.core.Env` (reset(key, robot_probs), step(state, actions, robot_probs) with
auto-reset inside step, `Obs`-shaped observations, episode statistics in ``info``). The
trainer runs on it without physics (``python -m mmjax.train --task toy``), and the tests use
it to check that the trainer's own iteration (`mmjax.rollout.make_iteration`) learns.

The task ("token reach") is a contextual bandit over limbs: every real token i carries two
target features f_i = (f_i0, f_i1) ~ U(-1, 1), drawn anew every step; the reward of a step is
-mean over real action slots of (a_slot - TARGET_SCALE * f)^2. Three robots differ in their
number of tokens, which action slots exist, a static per-robot "morphology" feature block, and
how their episodes end: robot 0 "falls" (terminates) at step 5, the others reach the time
limit (truncation), so both kinds of episode end occur.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mmjax.envs.core import Obs, draw_robots
from mmjax.envs.observations import TOKEN_DIM

TARGET_SCALE = 1.5
FALL_STEPS = (5, 0, 0)  # step at which each robot's episode terminates; 0 = never (time limit)
HFIELD_DIM = 6  # the all-zero heightmap given to a model that reads one (small: tests)


@struct.dataclass
class ToyRobots:
    """Per-robot tables (K, ...), gathered by each env's robot index."""

    obs_padding_mask: jax.Array  # (K, L) True = padding token
    act_padding_mask: jax.Array  # (K, 2L) True = no joint in that slot
    morphology: jax.Array  # (K, L, F - 2) static features, zero on padding
    fall_step: jax.Array  # (K,) step at which the episode terminates; 0 = never
    limb_parent: jax.Array  # (K, L) parent token of each token; -1 for the torso and padding


def make_toy_robots(max_limbs: int = 5, token_dim: int = TOKEN_DIM, seed: int = 0) -> ToyRobots:
    """Three robots with 2, 3 and 4 real tokens (the torso has no joint). Trees: a torso with
    one limb; a torso with two limbs; a torso with a two-limb branch (tokens 1, 2) and a limb
    (token 3), in depth-first order like the real robots'."""
    rng = np.random.default_rng(seed)
    real_tokens = [2, 3, 4]
    # Joint layout of limbs 1..3: x only, x and y, y only.
    limb_slots = [(False, True), (False, False), (True, False)]
    obs_mask = np.ones((3, max_limbs), bool)
    act_mask = np.ones((3, 2 * max_limbs), bool)
    morph = np.zeros((3, max_limbs, token_dim - 2), np.float32)
    parent = np.full((3, max_limbs), -1, np.int32)
    for k, tree in enumerate([(-1, 0), (-1, 0, 0), (-1, 0, 1, 0)]):
        parent[k, : len(tree)] = tree
    for k, n in enumerate(real_tokens):
        obs_mask[k, :n] = False
        for i in range(1, n):
            act_mask[k, 2 * i : 2 * i + 2] = limb_slots[i - 1]
        morph[k, :n] = rng.normal(size=(n, token_dim - 2))
    return ToyRobots(
        obs_padding_mask=jnp.asarray(obs_mask),
        act_padding_mask=jnp.asarray(act_mask),
        morphology=jnp.asarray(morph),
        fall_step=jnp.asarray(FALL_STEPS, jnp.int32),
        limb_parent=jnp.asarray(parent),
    )


@struct.dataclass
class ToyState:
    tokens: jax.Array  # (N, L, F) raw observation of the current step
    obs: Obs  # the observation after this step (after auto-reset where done)
    final_obs: Obs  # the observation before auto-reset (= obs where not done)
    reward: jax.Array  # (N,) raw
    terminated: jax.Array  # (N,) bool
    truncated: jax.Array  # (N,) bool, time limit
    robot_idx: jax.Array  # (N,) int32, the current episode's robot
    step_count: jax.Array  # (N,) int32 steps taken in the current episode
    key: jax.Array
    info: dict  # (N,) arrays valid on done steps: episode_return, episode_length, episode_robot
    episode_return: jax.Array  # (N,) running raw return of the current episode


class ToyEnv:
    """N envs of the token-reach task (see the module docstring)."""

    task = "toy"

    def __init__(self, num_envs: int, max_limbs: int = 5, hfield_dim: int = 0, episode_length: int = 8,
                 seed: int = 0):
        self.robots = make_toy_robots(max_limbs, TOKEN_DIM, seed)
        self.num_envs = num_envs
        self.num_robots = int(self.robots.fall_step.shape[0])
        self.max_limbs = max_limbs
        self.token_dim = TOKEN_DIM
        self.hfield_dim = hfield_dim
        self.episode_length = episode_length

    def _tokens(self, key, robot):
        morph = self.robots.morphology[robot]
        targets = jax.random.uniform(key, morph.shape[:-1] + (2,), minval=-1.0, maxval=1.0)
        real = ~self.robots.obs_padding_mask[robot]
        return jnp.concatenate([targets, morph], -1) * real[..., None]

    def _obs(self, robot, tokens) -> Obs:
        hfield = jnp.zeros(tokens.shape[:1] + (self.hfield_dim,), jnp.float32)
        return Obs(tokens=tokens, obs_padding_mask=self.robots.obs_padding_mask[robot],
                   act_padding_mask=self.robots.act_padding_mask[robot], hfield=hfield, robot_idx=robot,
                   limb_parent=self.robots.limb_parent[robot])

    def target_actions(self, tokens):
        return TARGET_SCALE * tokens[..., :2].reshape(tokens.shape[:-2] + (-1,))

    def action_error(self, obs: Obs, actions):
        """(N,) mean over real action slots of the squared distance to the targets: the
        negative reward of `actions` on the observation `obs`."""
        act_mask = obs.act_padding_mask
        err = jnp.where(act_mask, 0.0, jnp.square(actions - self.target_actions(obs.tokens)))
        return jnp.sum(err, -1) / jnp.sum(~act_mask, -1)

    def reset(self, key, robot_probs, robot_idx=None) -> ToyState:
        """All N envs reset, robots drawn from ``robot_probs`` or, with ``robot_idx``, given."""
        key, robot_key, reset_key = jax.random.split(key, 3)
        if robot_idx is None:
            robot_idx = draw_robots(robot_key, robot_probs, self.num_envs)
        robot_idx = jnp.asarray(robot_idx, jnp.int32).reshape(self.num_envs)
        tokens = self._tokens(reset_key, robot_idx)
        obs = self._obs(robot_idx, tokens)
        zeros = jnp.zeros((self.num_envs,), jnp.float32)
        false = jnp.zeros((self.num_envs,), bool)
        izeros = jnp.zeros((self.num_envs,), jnp.int32)
        info = dict(episode_return=zeros, episode_length=izeros, episode_robot=robot_idx)
        return ToyState(tokens=tokens, obs=obs, final_obs=obs, reward=zeros, terminated=false, truncated=false,
                        robot_idx=robot_idx, step_count=izeros, key=key, info=info, episode_return=zeros)

    def step(self, state: ToyState, actions, robot_probs) -> ToyState:
        key, step_key = jax.random.split(state.key)
        obs_key, robot_key, reset_key = jax.random.split(step_key, 3)
        robot = state.robot_idx
        reward = -self.action_error(state.obs, actions)
        step = state.step_count + 1
        fall = self.robots.fall_step[robot]
        terminated = (fall > 0) & (step >= fall)
        truncated = step >= self.episode_length
        done = terminated | truncated
        final_tokens = self._tokens(obs_key, robot)  # the targets of the next step
        new_robot = jnp.where(done, draw_robots(robot_key, robot_probs, self.num_envs), robot)
        tokens = jnp.where(done[:, None, None], self._tokens(reset_key, new_robot), final_tokens)
        running = state.episode_return + reward
        info = dict(episode_return=running, episode_length=step, episode_robot=robot)
        return ToyState(
            tokens=tokens,
            obs=self._obs(new_robot, tokens),
            final_obs=self._obs(robot, final_tokens),
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            robot_idx=new_robot,
            step_count=jnp.where(done, 0, step),
            key=key,
            info=info,
            episode_return=jnp.where(done, 0.0, running),
        )
