"""The MetaMorph tasks on the padded template: N envs of mixed robots, pure and jittable.

``Env.reset(key, robot_probs)`` and ``Env.step(state, actions, robot_probs)`` over N envs; each
env carries its robot index, and a finished episode is auto-reset inside ``step`` with a new
robot drawn from ``robot_probs`` and, for terrain tasks, a freshly generated terrain.

Semantics (`metamorph_reference.md` §1-§5):

* one control step = ``frame_skip`` (4) MJX physics steps with the action held; observations,
  reward and termination read ``mjx.Data`` right after the last substep (positions one substep
  stale, velocities post-step, as the reference);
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
``nan_reset``, ``terrain_reused``, ``phase_cut`` (bool) and, valid where ``terminated | truncated``,
``episode_return``, ``episode_length``, ``episode_robot``.
"""

from __future__ import annotations

import dataclasses
import contextlib
from typing import Literal, Sequence

import flax.struct
import jax
import jax.numpy as jnp
from mujoco import mjx

from mmjax.envs import observations as O
from mmjax.envs import terrain as T
from mmjax.physics import actions_to_ctrl
from mmjax.template import Template, build_template

TASKS = ("ft", "vt", "obstacles", "cylinders", "escape")
FALL_RATIOS = {"ft": 0.5, "vt": 0.3, "obstacles": 0.5, "cylinders": 0.5, "escape": 0.5}
TORSO = 1  # MuJoCo body id of the torso (template slot 0)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Task, batch and the env-side fidelity flags (True = the reference's bug fixed)."""

    task: str = "ft"
    num_envs: int = 32
    frame_skip: int = 4
    episode_length: int = 1000
    fall_ratio: float | None = None  # ENV.STAND_HEIGHT_RATIO; None: per task (0.5, VT 0.3)
    edge_y: float = 19.0  # |y| >= this ends VT/obstacle episodes (20 - |y| <= 1)
    escape_bonus: float = 100.0
    escape_radius: float | None = None  # None: TERRAIN.SIZE[0] - 8 = 42 m
    ctrl_cost_weight: float = 0.0  # ENV.CTRL_COST_WEIGHT (0 in every shipped config)
    reset_noise: float = 0.005  # Uniform(-x, x) on every real qpos and qvel entry (§5.7)
    nan_velocity_limit: float = 1e3  # |qvel| above this counts as a blown-up simulation
    max_terrain_resets: int | None = None
    """Terrains generated per step for auto-resets (the envs that finished); None:
    min(num_envs, max(8, num_envs // 16)). Envs finishing beyond it in one step keep their
    previous terrain (counted in ``info['terrain_reused']``)."""

    ls_iterations: int = 10
    """Line-search iterations of the constraint solver per solver iteration (MuJoCo's default
    is 50). Under vmap MJX's line search runs all of them on every solver iteration (its loop
    over the batch becomes a select), where MuJoCo C stops when done: in 240 000 substeps of
    random actions on the 100 benchmark robots C never took more than 10 line-search
    evaluations, and the template passes the equivalence check against C unchanged at 4 or 10
    (BENCHMARKS.md, "Solver line search"). 10 is that much faster and changes nothing measured;
    50 is MuJoCo's setting."""

    spread_phases: bool = False
    """Start every env at a random point of its first episode's time limit: the first episode
    of env i may last only ``episode_length - o_i`` steps, o_i ~ Uniform{0, ..., episode_length - 1}.
    With all envs reset together and short rollouts (40 steps), no episode can reach the time
    limit for the first episode_length / 40 iterations and the resets then come in waves; with
    spread phases time-limit episodes arrive from the first iteration on, as they do in a run
    whose rollouts span several episodes per env. A first episode that hits its shortened limit
    is reported in ``info['phase_cut']`` and is left out of the episode statistics and the
    balancing (it is still a truncation for the PPO targets); one that ends by a fall first is a
    complete episode like any other."""

    physics_precision: Literal["default", "high", "highest"] = "highest"
    """Precision of the float32 matrix products inside the env's physics (MJX's mass matrix,
    constraint Jacobians and solver): ``jax.default_matmul_precision`` around the env's step and
    reset. "highest" (the default) is full float32, what the CPU computes and the equivalence
    check verifies; "default" leaves JAX's setting alone, which on NVIDIA GPUs since Ampere runs
    float32 products as TF32 (about 10 mantissa bits) and makes the template's accelerations on
    the GPU ~30x less accurate than on the CPU (BENCHMARKS.md, "Physics precision on the GPU").
    The policy's matmuls are set separately (``ModelConfig.matmul_dtype``)."""

    renormalize_reset_quat: bool = True
    """§5.7 / quirk 9. The reference adds the reset noise to the torso quaternion and does not
    renormalise it. True: the quaternion is renormalised after the noise."""

    exact_heightmap: bool = True
    """§2.7, §5.1 / quirks 2-3. The reference writes the heightmap array into MuJoCo height
    fields mirrored in y (rubble and bowl bumps are seen on the wrong side) with vertex spacing
    2 L/(n-1) instead of the observation's 0.1 m. True: physics = observation (vertices at cell
    centres, 0.1 m apart, not mirrored); rows also use floor(10 (y_top - y)) instead of the
    reference's R/2 - floor(10 y), which is one row off for y not on the grid."""

    obstacles_on_floor: bool = True
    """§5.4 / quirk 4. The reference's obstacle boxes float 0.1 m above the floor up to z = 5.1
    while its heightmap reports 3.0, and walls reach z = 3 while it reports 4. Here obstacles
    and walls are 2 m blocks on the floor (top z = 3) in both settings; True reports the true
    height (3) for walls, False reports the reference's 4. (The reference's 0.1 m gap under the
    obstacles is not modelled.)"""

    keep_contact_exclusions: bool = True
    """§11.2 / quirk 5. The reference drops the robots' <contact><exclude> pairs. True: kept.
    (A template option: used when ``make_env`` builds the template from robots.)"""

    dfs_augmentation: bool = False
    """§9 / §14. DFS-order augmentation: every episode sees its robot's tokens in a random depth-
    first order (the children of every limb visited in a random order), actions mapped back to
    the robot's own order. Applied by the trainer, which wraps the env in
    ``mmjax.envs.augment.DFSAugmentedEnv`` (the reference's partial version, a full mirror
    with probability 0.5, is not reproduced)."""

    @staticmethod
    def reference(**kw) -> EnvConfig:
        """Every env-side fix off (the reference's behaviour)."""
        return EnvConfig(
            renormalize_reset_quat=False, exact_heightmap=False, obstacles_on_floor=False,
            keep_contact_exclusions=False, **kw,
        )

    @property
    def ratio(self) -> float:
        return FALL_RATIOS[self.task] if self.fall_ratio is None else self.fall_ratio

    @property
    def terrain_resets(self) -> int:
        if self.max_terrain_resets is not None:
            return max(1, min(self.num_envs, self.max_terrain_resets))
        return min(self.num_envs, max(8, self.num_envs // 16))

    def validate(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"unknown task {self.task!r}; expected one of {TASKS}")
        if self.num_envs < 1 or self.frame_skip < 1 or self.episode_length < 1:
            raise ValueError("num_envs, frame_skip and episode_length must be positive")
        if self.ls_iterations < 1:
            raise ValueError(f"ls_iterations must be positive, got {self.ls_iterations}")
        if self.physics_precision not in ("default", "high", "highest"):
            raise ValueError(f"physics_precision {self.physics_precision!r}: choose default, high or highest")


@flax.struct.dataclass
class Obs:
    tokens: jax.Array  # (N, L, 52) float32 raw token features, zeros on padding
    obs_padding_mask: jax.Array  # (N, L) bool, True = padding token
    act_padding_mask: jax.Array  # (N, 2L) bool, True = no joint in that action slot
    hfield: jax.Array  # (N, 1410) heightmap (terrain tasks), (N, 0) for ft
    robot_idx: jax.Array  # (N,) int32, the robot this observation is of
    # (N, L) int32 token index of each token's parent limb; -1 for the torso and padding. The
    # reference's `edges` key in another form (read by the GNN baseline and the DFS augmentation).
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


class Env:
    """N envs of one task over a template (see the module docstring)."""

    def __init__(self, template: Template, config: EnvConfig):
        config.validate()
        self.template, self.config = template, config
        self.spec = T.spec_for(config.task, config.exact_heightmap, config.obstacles_on_floor)
        T.check_terrain_memory(self.spec, config.num_envs, T.device_bytes_limit())
        want = None if self.spec is None else self.spec.geom()
        if template.layout.terrain != want:
            raise ValueError(
                f"template terrain {template.layout.terrain} does not match task {config.task!r} ({want}); "
                "build it with make_env(robots, config)"
            )
        maps = template.maps
        self.num_envs = config.num_envs
        self.num_robots = template.num_robots
        self.max_limbs = maps.token_mask.shape[1]
        self.token_dim = O.TOKEN_DIM
        self.hfield_dim = 0 if self.spec is None else O.HFIELD_DIM
        tabs = O.token_tables(template)
        self._tab = {f.name: jnp.asarray(getattr(tabs, f.name)) for f in dataclasses.fields(tabs)}
        self._act_map = jnp.asarray(maps.actuator_action)
        self._act_mask = jnp.asarray(maps.actuator_mask)
        self._obs_pad = jnp.asarray(~maps.token_mask)
        self._act_pad = jnp.asarray(~maps.joint_mask.reshape(maps.joint_mask.shape[0], -1))
        self._qmask, self._vmask = jnp.asarray(maps.qpos_mask), jnp.asarray(maps.qvel_mask)
        self._h0 = jnp.asarray([r.torso_height - 0.2 for r in template.robots], jnp.float32)
        # opt.ls_iterations is a static field of the MJX model (it sizes the line-search scan)
        stacked = template.model.replace(opt=template.model.opt.replace(ls_iterations=config.ls_iterations))
        if self.spec is not None:  # per-env elevation data replaces the template's
            stacked = stacked.replace(hfield_data=jnp.zeros((self.num_robots, 0), stacked.hfield_data.dtype))
        self._stacked = stacked
        self._dt = template.mj_model.opt.timestep * config.frame_skip
        self._ground_z = template.layout.ground_z
        self._escape_radius = (
            config.escape_radius if config.escape_radius is not None else T.BOWL_S - 8.0
        )

    # ------------------------------------------------------------------ pieces

    def _precision(self):
        p = self.config.physics_precision
        return contextlib.nullcontext() if p == "default" else jax.default_matmul_precision(p)

    def _model(self, k, terrain):
        m = jax.tree.map(lambda x: x[k], self._stacked)
        if self.spec is not None:
            m = m.replace(hfield_data=terrain)
        return m

    def physics_step(self, robot_idx, terrain, data, ctrl):
        """``frame_skip`` MJX steps for every env with its own robot and terrain."""

        def one(k, h, d, u):
            m = self._model(k, h)
            d = d.replace(ctrl=u)
            return jax.lax.fori_loop(0, self.config.frame_skip, lambda _, x: mjx.step(m, x), d)

        return jax.vmap(one)(robot_idx, terrain, data, ctrl)

    def reset_qpos_qvel(self, robot_idx, key):
        """Rest pose (torso at z_xml + 1, hinges 0, zero velocity) plus Uniform noise on every
        coordinate the robot has (§5.7), quaternion renormalised iff the flag says so."""
        noise = self.config.reset_noise
        qpos0 = self._stacked.qpos0[robot_idx]
        kq, kv = jax.random.split(key)
        qm, vm = self._qmask[robot_idx], self._vmask[robot_idx]
        qpos = qpos0 + jnp.where(qm, jax.random.uniform(kq, qpos0.shape, minval=-noise, maxval=noise), 0.0)
        if self.config.renormalize_reset_quat:
            quat = qpos[..., 3:7]
            qpos = qpos.at[..., 3:7].set(quat / jnp.linalg.norm(quat, axis=-1, keepdims=True))
        qvel = jnp.where(vm, jax.random.uniform(kv, vm.shape, minval=-noise, maxval=noise), 0.0)
        return qpos, qvel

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

    def _kinematics(self, robot_idx, terrain, data):
        def one(k, h, d):
            m = self._model(k, h)
            return mjx.com_pos(m, mjx.kinematics(m, d))

        return jax.vmap(one)(robot_idx, terrain, data)

    def _draw(self, key, robot_probs, n):
        logits = jnp.log(jnp.asarray(robot_probs, jnp.float32))
        return jax.random.categorical(key, logits, shape=(n,)).astype(jnp.int32)

    # ------------------------------------------------------------------ API

    def reset(self, key, robot_probs, robot_idx=None) -> EnvState:
        """All N envs reset, robots drawn from ``robot_probs``; or, with ``robot_idx`` (N,),
        env i on robot ``robot_idx[i]`` (evaluation pins each env to one robot; the PRNG
        stream is the same either way)."""
        with self._precision():
            return self._reset(key, robot_probs, robot_idx)

    def _reset(self, key, robot_probs, robot_idx) -> EnvState:
        N, T = self.num_envs, self.config.episode_length
        key, kr, kq, kt = jax.random.split(key, 4)
        if robot_idx is None:
            robot_idx = self._draw(kr, robot_probs, N)
        else:
            robot_idx = jnp.asarray(robot_idx, jnp.int32).reshape(N)
        terrain = self._new_terrain(kt, N)
        one = mjx.make_data(self.template.mj_model, impl="jax")
        data = jax.tree.map(lambda x: jnp.broadcast_to(x, (N,) + x.shape), one)
        qpos, qvel = self.reset_qpos_qvel(robot_idx, kq)
        data = data.replace(qpos=qpos, qvel=qvel)
        data = jax.vmap(lambda k, h, d: mjx.forward(self._model(k, h), d))(robot_idx, terrain, data)
        obs = self.observe(data, robot_idx, terrain)
        zf, zi, zb = jnp.zeros((N,), jnp.float32), jnp.zeros((N,), jnp.int32), jnp.zeros((N,), bool)
        info = dict(fell=zb, edge=zb, success=zb, timeout=zb, nan_reset=zb, terrain_reused=zb,
                    episode_return=zf, episode_length=zi, episode_robot=robot_idx)
        time_limit = jnp.full((N,), T, jnp.int32)
        if self.config.spread_phases:  # its own key: the other draws stay those of a plain reset
            time_limit = time_limit - jax.random.randint(jax.random.fold_in(key, 1), (N,), 0, T)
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
        ctrl = actions_to_ctrl(self._act_map[k], self._act_mask[k], actions)
        stepped = self.physics_step(k, state.terrain, state.data, ctrl)

        bad = ~(jnp.isfinite(stepped.qpos).all(-1) & jnp.isfinite(stepped.qvel).all(-1))
        bad |= (jnp.abs(jnp.where(jnp.isfinite(stepped.qvel), stepped.qvel, 0.0)) > cfg.nan_velocity_limit).any(-1)
        bad |= ~jnp.isfinite(stepped.xpos).all((-1, -2))
        data = _where(bad, state.data, stepped)

        final_obs = self.observe(data, k, state.terrain)
        ground, _ = jax.vmap(self._ground_and_hfield)(data, state.terrain)
        before, after = state.data.xpos[:, TORSO], data.xpos[:, TORSO]
        torso_height = jnp.round(after[:, 2] - ground, 3)
        fell = torso_height <= cfg.ratio * self._h0[k]
        edge = jnp.zeros_like(fell)
        success = jnp.zeros_like(fell)
        if cfg.task == "escape":
            r_after = jnp.linalg.norm(after[:, :2], axis=-1)
            reward = r_after - jnp.linalg.norm(before[:, :2], axis=-1)
            success = r_after >= self._escape_radius
            reward = reward + jnp.where(success, cfg.escape_bonus, 0.0)
        else:
            reward = (after[:, 0] - before[:, 0]) / self._dt
            if cfg.task != "ft":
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
        new_k = jnp.where(done, self._draw(kr, robot_probs, N), k)
        terrain = state.terrain
        reused = jnp.zeros_like(done)
        if self.spec is not None:
            B = cfg.terrain_resets
            idx = jnp.nonzero(done, size=B, fill_value=N)[0]
            terrain = jax.lax.cond(
                done.any(),
                lambda t: t.at[idx].set(self._new_terrain(kt, B), mode="drop"),
                lambda t: t,
                terrain,
            )
            reused = done & (jnp.cumsum(done) > B)
        qpos, qvel = self.reset_qpos_qvel(new_k, kq)
        fresh = data.replace(
            qpos=qpos, qvel=qvel, ctrl=jnp.zeros_like(data.ctrl), qacc_warmstart=jnp.zeros_like(data.qacc_warmstart),
            time=jnp.zeros_like(data.time),
        )
        fresh = jax.tree.map(lambda x: jnp.nan_to_num(x) if jnp.issubdtype(x.dtype, jnp.floating) else x, fresh)
        fresh = self._kinematics(new_k, terrain, fresh)
        data_next = _where(done, fresh, data)
        obs = _where(done, self.observe(data_next, new_k, terrain), final_obs)

        info = dict(
            fell=fell, edge=edge, success=success, timeout=timeout, nan_reset=bad, terrain_reused=reused,
            phase_cut=phase_cut, episode_return=ret, episode_length=step_count, episode_robot=k,
        )
        return EnvState(
            data=data_next, obs=obs, final_obs=final_obs, reward=reward, terminated=terminated, truncated=truncated,
            robot_idx=new_k, step_count=jnp.where(done, 0, step_count), key=key, info=info, terrain=terrain,
            episode_return=jnp.where(done, 0.0, ret),
            time_limit=jnp.where(done, cfg.episode_length, state.time_limit),
        )


def template_for(robots: Sequence, config: EnvConfig, **kw) -> Template:
    """The template of ``robots`` with the task's terrain geom."""
    spec = T.spec_for(config.task, config.exact_heightmap, config.obstacles_on_floor)
    return build_template(
        robots, keep_exclusions=config.keep_contact_exclusions, terrain=None if spec is None else spec.geom(), **kw
    )


def make_env(robots_or_template, config: EnvConfig) -> Env:
    """An ``Env`` from a ``Template`` (its terrain must match the task) or a list of robots."""
    if isinstance(robots_or_template, Template):
        return Env(robots_or_template, config)
    return Env(template_for(list(robots_or_template), config), config)
