"""The MetaMorph tasks on the padded template: N envs of mixed robots, pure and jittable.

``Env.reset(key, robot_probs)`` and ``Env.step(state, actions, robot_probs)`` over N envs; each
env carries its robot index, and a finished episode is auto-reset inside ``step`` with a new
robot drawn from ``robot_probs`` and, for terrain tasks, a freshly generated terrain.

Semantics (those of the original MetaMorph environments, with the fixes of `EnvConfig`):

* one control step = ``frame_skip`` (4) MJX physics steps with the action held (`mmjax.physics`);
  observations, reward and termination read ``mjx.Data`` right after the last substep
  (positions one substep stale, velocities post-step, as in the original);
* reward: FT/VT/obstacles/cylinders ``(x_after - x_before) / dt`` of the torso body; escape
  ``|xy_after| - |xy_before|`` (not divided by dt) plus ``escape_bonus`` on success;
* terminated: fall (``round(z_torso - ground, 3) <= ratio * (z_xml - 0.2)``, ground = 1 on FT, the
  heightmap cell under the torso clipped at 0 otherwise), side edge (``|y| >= 19`` on VT and
  obstacle tasks), escape success (``|xy| >= S - 8``);
* truncated: the 1000-step time limit (and not terminated), or a NaN reset (below);
* NaN safety: an env whose physics produced a non-finite ``qpos``/``qvel`` or a velocity above
  ``nan_velocity_limit`` is rolled back to its previous (finite) state, gets reward 0, is
  reported truncated (``info['nan_reset']``) and is reset; no NaN reaches obs or reward.

``info`` holds per-env arrays for this step: ``fell``, ``edge``, ``success``, ``timeout``,
``nan_reset``, ``terrain_reused``, ``contact_cap_reached`` (`mmjax.physics.contact_cap_reached`),
``phase_cut`` (bool) and, valid where ``terminated | truncated``,
``episode_return``, ``episode_length``, ``episode_robot``.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import flax.struct
import jax
import jax.numpy as jnp
from mujoco import mjx

import mmjax.envs.observations as O
import mmjax.envs.terrain as T
from mmjax import physics
from mmjax.config import TASKS, EnvConfig
from mmjax.errors import UserError
from mmjax.template import Template, build_template, contact_cap
from unimals.robot import with_old_capsule_inertia

FALL_RATIOS = {"ft": 0.5, "vt": 0.3, "obstacles": 0.5, "cylinders": 0.5, "escape": 0.5}
TORSO = 1  # MuJoCo body id of the torso (template slot 0)
# What `Env.step` reads of the previous state's ``mjx.Data`` besides the integration state: the
# torso's position (the reward's displacement) and what `Env.observe` reads of a state that is
# kept after a non-finite step. A checkpoint of the env state keeps these and
# `physics.INTEGRATION_STATE` and leaves the rest out (`mmjax.checkpoint`).
STEP_READS = ("xpos", "xquat", "xmat", "cdof", "subtree_com")
CHECKPOINTED_DATA = physics.INTEGRATION_STATE + STEP_READS


@flax.struct.dataclass
class Obs:
    tokens: jax.Array  # (N, L, 52) float32 raw token features, zeros on padding
    obs_padding_mask: jax.Array  # (N, L) bool, True = padding token
    act_padding_mask: jax.Array  # (N, 2L) bool, True = no joint in that action slot
    hfield: jax.Array  # (N, 1410) heightmap (terrain tasks), (N, 0) for ft
    robot_idx: jax.Array  # (N,) int32, the robot this observation is of
    # (N, L) int32 token index of each token's parent limb; -1 for the torso and padding. The
    # original's `edges` key in another form (read by the GNN baseline and the DFS augmentation).
    limb_parent: jax.Array


@flax.struct.dataclass
class EnvState:
    data: mjx.Data  # batched over N
    obs: Obs  # observation after this step (after auto-reset where done)
    final_obs: Obs  # observation before auto-reset (equals obs where not done)
    reward: jax.Array  # (N,)
    terminated: jax.Array  # (N,) bool
    truncated: jax.Array  # (N,) bool
    robot_idx: jax.Array  # (N,) int32, robot of the current episode
    step_count: jax.Array  # (N,) int32, steps in the current episode
    key: jax.Array
    info: dict
    terrain: jax.Array  # (N, nrow * ncol) physics elevation data of each env; (N, 0) for ft
    episode_return: jax.Array  # (N,) running raw return of the current episode
    time_limit: jax.Array  # (N,) int32 steps allowed in the current episode (spread_phases)


def _where(mask, a, b):
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)


class EnvError(UserError):
    """An env that cannot be built as asked (task, number of envs, template)."""


def draw_robots(key, robot_probs, n: int):
    """(n,) int32 robot indices, i.i.d. from the balancing probabilities (every robot draw of
    an env's reset and auto-reset)."""
    logits = jnp.log(jnp.asarray(robot_probs, jnp.float32))
    return jax.random.categorical(key, logits, shape=(n,)).astype(jnp.int32)


class Env:
    """N envs of one task over a template (see the module docstring)."""

    def __init__(self, template: Template, config: EnvConfig, task: str = "ft", num_envs: int = 32):
        if task not in TASKS:
            raise EnvError(f"unknown task {task!r}; expected one of {', '.join(TASKS)}")
        problems = config.problems() + ([f"num_envs must be >= 1 (got {num_envs})"] if num_envs < 1 else [])
        if problems:
            raise EnvError("; ".join(problems))
        self.template, self.config, self.task, self.num_envs = template, config, task, int(num_envs)
        self.spec = T.spec_for(task, config.exact_heightmap, config.obstacles_on_floor)
        T.check_terrain_memory(self.spec, self.num_envs, T.device_bytes_limit())
        want = None if self.spec is None else self.spec.geom()
        if template.layout.terrain != want:
            raise EnvError(
                f"template terrain {template.layout.terrain} does not match task {task!r} ({want}); "
                "build it with make_env(robots, config, task)"
            )
        lay = template.layout
        cap = contact_cap(config.max_contacts, lay.tree.slot_of, lay.self_pairs, lay.terrain is not None)
        if lay.max_contact_points != cap:
            raise EnvError(
                f"template contact cap {lay.max_contact_points} does not match --env.max-contacts "
                f"{config.max_contacts!r} ({cap}); build it with make_env(robots, config, task)"
            )
        maps = template.maps
        self.num_robots = template.num_robots
        self.max_limbs = maps.token_mask.shape[1]
        self.token_dim = O.TOKEN_DIM
        self.hfield_dim = 0 if self.spec is None else O.HFIELD_DIM
        self.episode_length = config.episode_length
        self.fall_ratio = FALL_RATIOS[task] if config.fall_ratio is None else config.fall_ratio
        if config.max_terrain_resets is not None:
            self.terrain_resets = max(1, min(self.num_envs, config.max_terrain_resets))
        else:
            self.terrain_resets = min(self.num_envs, max(8, self.num_envs // 16))
        tabs = O.token_tables(template)
        self._tab = {f.name: jnp.asarray(getattr(tabs, f.name)) for f in dataclasses.fields(tabs)}
        self._act_map = jnp.asarray(maps.actuator_action)
        self._act_mask = jnp.asarray(maps.actuator_mask)
        self._obs_pad = jnp.asarray(~maps.token_mask)
        self._act_pad = jnp.asarray(~maps.joint_mask.reshape(maps.joint_mask.shape[0], -1))
        self._qmask, self._vmask = jnp.asarray(maps.qpos_mask), jnp.asarray(maps.qvel_mask)
        # (K,) each robot's height the fall test scales: its initial torso height less 0.2 m
        self.fall_reference = jnp.asarray([r.torso_height - 0.2 for r in template.robots], jnp.float32)
        self.stacked = physics.prepare(template, iterations=config.solver_iterations, ls_iterations=config.ls_iterations,
                                       per_env_terrain=self.spec is not None, backend=config.physics_backend)
        self._dt = template.mj_model.opt.timestep * config.frame_skip
        self._ground_z = template.layout.ground_z
        self._escape_radius = (
            config.escape_radius if config.escape_radius is not None else T.BOWL_S - 8.0
        )

    # ------------------------------------------------------------------ pieces

    def _precision(self):
        return physics.matmul_precision(self.config.physics_precision)

    def physics_terrain(self, terrain):
        """The per-env elevation data physics reads: the state's, None on flat terrain."""
        return None if self.spec is None else terrain

    def _start(self, data, robot_idx, key, terrain):
        """``data`` at the start of new episodes of these robots (`mmjax.physics.reset`)."""
        return physics.reset(self.stacked, self._qmask, self._vmask, data, robot_idx, key, self.config.reset_noise,
                             self.config.renormalize_reset_quat, self.physics_terrain(terrain))

    def torso_height(self, data, terrain):
        """(N,) each env's torso height above the ground under it, to the millimetre: an episode
        ends as fallen at or below ``fall_ratio * fall_reference`` of its robot."""
        ground, _ = jax.vmap(self._ground_and_hfield)(data, terrain)
        return jnp.round(data.xpos[:, TORSO, 2] - ground, 3)

    def _ground_and_hfield(self, d, terrain):
        """(ground height under the torso, 1410 heightmap) for one env."""
        x, y = d.xpos[TORSO, 0], d.xpos[TORSO, 1]
        if self.spec is None:
            return jnp.asarray(self._ground_z, d.xpos.dtype), jnp.zeros((0,), jnp.float32)
        r0, c0 = self.spec.cell(x, y)
        X = d.xmat[TORSO][:, 0]
        heading = jnp.arctan2(X[1], X[0])
        lookup = lambda r, c: self.spec.lookup(terrain, r, c)  # noqa: E731
        hf = O.heightmap(lookup, r0, c0, heading)
        return jnp.maximum(0.0, lookup(r0, c0)), hf.astype(jnp.float32)

    def observe(self, data, robot_idx, terrain) -> Obs:
        tokens = jax.vmap(lambda k, d: O.tokens_one(self._tab, k, d))(robot_idx, data)
        _, hf = jax.vmap(self._ground_and_hfield)(data, terrain)
        finite = lambda x: jnp.where(jnp.isfinite(x), x, 0.0).astype(jnp.float32)  # noqa: E731
        tokens, hf = finite(tokens), finite(hf)  # a belt to NaN safety's braces
        return Obs(
            tokens=tokens,
            obs_padding_mask=self._obs_pad[robot_idx],
            act_padding_mask=self._act_pad[robot_idx],
            hfield=hf,
            robot_idx=robot_idx,
            limb_parent=self._tab["limb_parent"][robot_idx],
        )

    def _new_terrain(self, key, n):
        if self.spec is None:
            return jnp.zeros((n, 0), jnp.float32)
        spec = self.spec
        return jax.vmap(lambda k: T.generate_data(k, spec))(jax.random.split(key, n)).astype(jnp.float32)

    # ------------------------------------------------------------------ API

    def reset(self, key, robot_probs, robot_idx=None) -> EnvState:
        """All N envs reset, robots drawn from ``robot_probs``; or, with ``robot_idx`` (N,),
        env i on robot ``robot_idx[i]`` (evaluation pins each env to one robot; the PRNG
        stream is the same either way)."""
        with self._precision():
            return self._reset(key, robot_probs, robot_idx)

    def _reset(self, key, robot_probs, robot_idx) -> EnvState:
        N, limit = self.num_envs, self.config.episode_length
        key, kr, kq, kt = jax.random.split(key, 4)
        if robot_idx is None:
            robot_idx = draw_robots(kr, robot_probs, N)
        else:
            robot_idx = jnp.asarray(robot_idx, jnp.int32).reshape(N)
        terrain = self._new_terrain(kt, N)
        data = self._start(physics.batch_data(self.template, N, self.config.physics_backend), robot_idx, kq, terrain)
        obs = self.observe(data, robot_idx, terrain)
        zf, zi, zb = jnp.zeros((N,), jnp.float32), jnp.zeros((N,), jnp.int32), jnp.zeros((N,), bool)
        info = dict(fell=zb, edge=zb, success=zb, timeout=zb, nan_reset=zb, terrain_reused=zb, contact_cap_reached=zb,
                    episode_return=zf, episode_length=zi, episode_robot=robot_idx)
        time_limit = jnp.full((N,), limit, jnp.int32)
        if self.config.spread_phases:  # its own key: the other draws stay those of a plain reset
            time_limit = time_limit - jax.random.randint(jax.random.fold_in(key, 1), (N,), 0, limit)
        info["phase_cut"] = zb
        return EnvState(
            data=data, obs=obs, final_obs=obs, reward=zf, terminated=zb, truncated=zb, robot_idx=robot_idx,
            step_count=zi, key=key, info=info, terrain=terrain, episode_return=zf, time_limit=time_limit,
        )

    def step(self, state: EnvState, actions, robot_probs) -> EnvState:
        with self._precision():
            return self._step(state, actions, robot_probs)

    def _step(self, state: EnvState, actions, robot_probs) -> EnvState:
        cfg, N = self.config, self.num_envs
        k = state.robot_idx
        ctrl = physics.actions_to_ctrl(self._act_map[k], self._act_mask[k], actions)
        stepped = physics.step(self.stacked, k, state.data, ctrl, cfg.frame_skip, self.physics_terrain(state.terrain))

        bad = ~(jnp.isfinite(stepped.qpos).all(-1) & jnp.isfinite(stepped.qvel).all(-1))
        bad |= (jnp.abs(jnp.where(jnp.isfinite(stepped.qvel), stepped.qvel, 0.0)) > cfg.nan_velocity_limit).any(-1)
        bad |= ~jnp.isfinite(stepped.xpos).all((-1, -2))
        data = physics.select(bad, state.data, stepped)

        final_obs = self.observe(data, k, state.terrain)
        before, after = state.data.xpos[:, TORSO], data.xpos[:, TORSO]
        fell = self.torso_height(data, state.terrain) <= self.fall_ratio * self.fall_reference[k]
        edge = jnp.zeros_like(fell)
        success = jnp.zeros_like(fell)
        if self.task == "escape":
            r_after = jnp.linalg.norm(after[:, :2], axis=-1)
            reward = r_after - jnp.linalg.norm(before[:, :2], axis=-1)
            success = r_after >= self._escape_radius
            reward = reward + jnp.where(success, cfg.escape_bonus, 0.0)
        else:
            reward = (after[:, 0] - before[:, 0]) / self._dt
            if self.task != "ft":
                edge = jnp.abs(after[:, 1]) >= cfg.edge_y
        if cfg.ctrl_cost_weight:
            real = ~self._act_pad[k]
            reward = reward - cfg.ctrl_cost_weight * jnp.sum(jnp.where(real, actions, 0.0) ** 2, -1)
        reward = jnp.where(bad | ~jnp.isfinite(reward), 0.0, reward).astype(jnp.float32)
        fell, edge, success = fell & ~bad, edge & ~bad, success & ~bad
        terminated = fell | edge | success
        step_count = state.step_count + 1
        timeout = (step_count >= state.time_limit) & ~terminated & ~bad
        phase_cut = timeout & (state.time_limit < cfg.episode_length)
        truncated = timeout | bad
        done = terminated | truncated
        ret = state.episode_return + reward

        # ---- auto-reset
        key, kr, kq, kt = jax.random.split(state.key, 4)
        new_k = jnp.where(done, draw_robots(kr, robot_probs, N), k)
        terrain = state.terrain
        reused = jnp.zeros_like(done)
        if self.spec is not None:
            B = self.terrain_resets
            idx = jnp.nonzero(done, size=B, fill_value=N)[0]
            terrain = jax.lax.cond(
                done.any(),
                lambda t: t.at[idx].set(self._new_terrain(kt, B), mode="drop"),
                lambda t: t,
                terrain,
            )
            reused = done & (jnp.cumsum(done) > B)
        finite = jax.tree.map(lambda x: jnp.nan_to_num(x) if jnp.issubdtype(x.dtype, jnp.floating) else x, data)
        fresh = self._start(finite, new_k, kq, terrain)
        data_next = physics.select(done, fresh, data)
        obs = _where(done, self.observe(data_next, new_k, terrain), final_obs)

        info = dict(
            fell=fell, edge=edge, success=success, timeout=timeout, nan_reset=bad, terrain_reused=reused,
            contact_cap_reached=physics.contact_cap_reached(self.template, stepped),
            phase_cut=phase_cut, episode_return=ret, episode_length=step_count, episode_robot=k,
        )
        return EnvState(
            data=data_next, obs=obs, final_obs=final_obs, reward=reward, terminated=terminated, truncated=truncated,
            robot_idx=new_k, step_count=jnp.where(done, 0, step_count), key=key, info=info, terrain=terrain,
            episode_return=jnp.where(done, 0.0, ret),
            time_limit=jnp.where(done, cfg.episode_length, state.time_limit),
        )


def template_for(robots: Sequence, config: EnvConfig, task: str = "ft", **kw) -> Template:
    """The template of ``robots`` with the task's terrain geom."""
    spec = T.spec_for(task, config.exact_heightmap, config.obstacles_on_floor)
    if not config.exact_capsule_inertia:
        robots = [with_old_capsule_inertia(r) for r in robots]
    return build_template(
        robots, keep_exclusions=config.keep_contact_exclusions, terrain=None if spec is None else spec.geom(),
        max_contacts=config.max_contacts, **kw
    )


def make_env(robots_or_template, config: EnvConfig = EnvConfig(), task: str = "ft", num_envs: int = 32,
             **template_kw) -> Env:
    """An ``Env`` from a ``Template`` (its terrain must match the task) or a list of robots
    (``template_kw``: `build_template` options such as ``max_limbs``)."""
    if isinstance(robots_or_template, Template):
        return Env(robots_or_template, config, task, num_envs)
    return Env(template_for(list(robots_or_template), config, task, **template_kw), config, task, num_envs)
