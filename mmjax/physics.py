"""Batched physics over a template: N envs of mixed robots stepped in one vmap.

Each env carries a robot index k. Its model is a gather of row k from the template's stacked
(K, ...) tables (`robot_model`), so switching an env to another robot at reset changes an
index, not the compiled program. Terrain tasks give every env its own height-field elevation
data (`terrain`, (N, nrow * ncol)); it replaces the model's ``hfield_data`` in the same place.

This is the one physics path: the envs (`mmjax.envs`), the equivalence check against MuJoCo C
(`mmjax.equivalence`), the terrain check and the benchmarks all step through `step`,
`forward`, `kinematics` and `reset` here. The per-env model and the MJX call it feeds meet in
`robot_model` and `_substeps` only, the place where the MJX backend is selected.

Backends (``prepare(..., backend=...)``, `batch_data` likewise; the env's
``EnvConfig.physics_backend``):

* ``"jax"``: MJX's own JAX pipeline (the template as built, `mmjax.template`).
* ``"warp"``: MJX's Warp backend (``impl="warp"``; needs warp-lang, float32 only). Every robot's
  template model is put into Warp; the fields that differ between robots are stacked (K, ...)
  and gathered per env as in the JAX backend, and become Warp's per-world model fields; the
  fields all robots share are stored once. Warp keeps one contact buffer that all envs of a
  batch share (`batch_data` sizes it), so whole batches of data are merged with `select`, not
  leaf by leaf. Terrain tasks are refused: Warp shares ``hfield_data`` among all worlds (it is
  not one of its per-world model fields), so envs cannot have their own.
"""

from __future__ import annotations

import contextlib
import os
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco.mjx import warp as mjx_warp
from mujoco.mjx._src.types import tree_path_to_attr_str

from mmjax.errors import UserError
from mmjax.template import PAIR_OFF_MARGIN, Template, static_differences

# XLA records a GPU program's kernels as CUDA graphs ("command buffers"), and MJX's Warp calls
# bring graphs of their own to nest in them, which the CUDA driver refused at the first step;
# with this XLA flag (every command buffer off) the same programs ran (BENCHMARKS.md, Warp).
NO_COMMAND_BUFFERS_FLAG = "--xla_gpu_enable_command_buffer="
RESET_NOISE = 0.005  # half-width of the uniform reset noise on every real qpos and qvel entry
BACKENDS = ("jax", "warp")
# The fields of ``mjx.Data`` that a step reads: MuJoCo's integration state (``mjSTATE_INTEGRATION``
# of ``mj_getState``). On the JAX backend the step's forward pass recomputes every other field
# from these before reading it, so a saved state needs no more of the physics than them.
INTEGRATION_STATE = ("time", "qpos", "qvel", "act", "history", "qacc_warmstart", "plugin_state", "ctrl",
                     "qfrc_applied", "xfrc_applied", "eq_active", "mocap_pos", "mocap_quat", "userdata")

# Warp's own tables of its fields: which model fields may be per world, and every field's rank
# with the world axis (a field that has it one axis more than put_model gives is per world).
_WARP_PER_WORLD = mjx_warp.types._BATCH_DIM["Model"]
_WARP_NDIM = mjx_warp.types._NDIM["Model"]
# Static (numpy) Warp model fields that may differ between robots because nothing of the
# template's physics reads them: fluid forces (density and viscosity are 0) and sleeping (off).
_WARP_UNREAD_STATICS = {"_impl.body_fluid_box_adr", "_impl.dof_length"}
# The most contacts one collision of a geom pair of the template's types makes in Warp.
_G = mujoco.mjtGeom
_MAX_PAIR_CONTACTS = {
    frozenset([_G.mjGEOM_PLANE, _G.mjGEOM_SPHERE]): 1, frozenset([_G.mjGEOM_SPHERE, _G.mjGEOM_CAPSULE]): 1,
    frozenset([_G.mjGEOM_PLANE, _G.mjGEOM_CAPSULE]): 2, frozenset([_G.mjGEOM_CAPSULE]): 2,
}


class BackendError(UserError):
    """A physics backend that cannot run as asked (not installed, or not for this task)."""


def matmul_precision(precision: str):
    """The context the physics runs in: JAX's float32 matmul precision ``precision``
    ("highest": full float32, as on the CPU; "high"; "default": JAX's own, TF32 on recent
    NVIDIA GPUs). `mmjax.envs` steps and resets under it, `mmjax.equivalence` checks under it."""
    return contextlib.nullcontext() if precision == "default" else jax.default_matmul_precision(precision)


def prepare(template: Template, *, iterations: int | None = None, ls_iterations: int | None = None,
            tolerance: float | None = None, per_env_terrain: bool = False, backend: str = "jax") -> mjx.Model:
    """The template's stacked model on ``backend`` ("jax" or "warp", see the module docstring)
    with the solver settings of a run: its ``iterations`` and ``ls_iterations`` (static fields:
    they bound the solver's loops) and its ``tolerance`` (None keeps the template's). With
    ``per_env_terrain`` the template's own elevation data is dropped, as every env passes its
    own to `step` and friends."""
    check_backend(backend, per_env_terrain)
    model = template.model if backend == "jax" else _warp_model(template)
    opt = model.opt
    if iterations is not None:
        opt = opt.replace(iterations=iterations)
    if ls_iterations is not None:
        opt = opt.replace(ls_iterations=ls_iterations)
    if tolerance is not None:
        opt = opt.replace(tolerance=jnp.full_like(opt.tolerance, tolerance))
    model = model.replace(opt=opt)
    if per_env_terrain:
        model = model.replace(hfield_data=jnp.zeros((template.num_robots, 0), model.hfield_data.dtype))
    return model


def check_backend(backend: str, per_env_terrain: bool = False) -> None:
    """Raises `BackendError` (one line) if ``backend`` cannot run here or with per-env terrain."""
    if backend not in BACKENDS:
        raise BackendError(f"unknown physics backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    if backend == "warp" and not mjx_warp.WARP_INSTALLED:
        raise BackendError("physics backend 'warp' needs warp-lang: pip install 'mmjax[warp]'")
    if backend == "warp" and per_env_terrain:
        raise BackendError("physics backend 'warp' cannot step terrain tasks: Warp shares the height field's "
                           "elevation data among all envs (hfield_data is not per world); use 'jax'")
    if backend == "warp" and jax.default_backend() == "gpu" and not command_buffers_off(os.environ.get("XLA_FLAGS", "")):
        raise BackendError(f"physics backend 'warp' on a GPU needs XLA's command buffers off: start the process "
                           f"with XLA_FLAGS={NO_COMMAND_BUFFERS_FLAG} (XLA reads it once, at start)")


def command_buffers_off(xla_flags: str) -> bool:
    """Whether ``xla_flags`` (XLA_FLAGS' text) switches every kind of XLA's GPU command buffer off:
    its last ``--xla_gpu_enable_command_buffer`` has an empty value."""
    values = re.findall(re.escape(NO_COMMAND_BUFFERS_FLAG) + r"(\S*)", xla_flags)
    return bool(values) and values[-1].strip("'\"") == ""


def _warp_model(template: Template) -> mjx.Model:
    """The template on Warp: each robot's model put with ``impl="warp"``, the fields that differ
    between robots stacked (K, ...) as Warp's per-world fields, the shared ones stored once.
    MJX fields Warp never reads (``stat``, ``dof_M0``) are the first robot's."""
    models = [mjx.put_model(m, device=jax.devices("cpu")[0], impl="warp") for m in template.mj_models]
    first = models[0]._impl
    unread = {name: getattr(first, name.removeprefix("_impl.")) for name in _WARP_UNREAD_STATICS}
    for i, robot in enumerate(template.robots[1:], 1):
        diffs = set(static_differences(models[0], models[i])) - set(unread)
        if diffs:
            raise BackendError(f"{robot.path}: the template on Warp differs from the first robot's in static "
                               f"fields {sorted(diffs)}")
        models[i] = models[i].replace(_impl=models[i]._impl.replace(
            **{name.removeprefix("_impl."): v for name, v in unread.items()}))

    def stack(path, *xs):  # on the default device, as the JAX template's tables
        name = tree_path_to_attr_str(path)
        rows = [np.asarray(x) for x in xs]
        if name not in _WARP_NDIM or all(np.array_equal(rows[0], r) for r in rows[1:]):
            return jnp.asarray(rows[0])
        if not _WARP_PER_WORLD.get(name, False):
            raise BackendError(f"the template's robots differ in {name}, which Warp shares among all worlds")
        return jnp.asarray(np.stack(rows))

    model = jax.tree_util.tree_map_with_path(stack, *models)
    # Warp prints a warning on every step that reaches the solver's iteration or line-search
    # limit; they are the run's settings (ls_iterations caps the line search on purpose), which
    # the JAX backend keeps silently. Its warnings of full contact or constraint buffers stay.
    limits = mjx_warp.mjwp_types.OverflowType.ITERATIONS | mjx_warp.mjwp_types.OverflowType.LS_ITERATIONS
    opt = model.opt.replace(_impl=model.opt._impl.replace(warn_overflow=model.opt._impl.warn_overflow & ~limits))
    return model.replace(opt=opt)


def _per_world(path, x) -> bool:
    """Whether a leaf of a Warp model has the robot axis (see `_warp_model`)."""
    name = tree_path_to_attr_str(path)
    return _WARP_PER_WORLD.get(name, False) and x.ndim == _WARP_NDIM[name]


def robot_model(stacked: mjx.Model, k: jax.Array, terrain: jax.Array | None = None) -> mjx.Model:
    """Robot k's model (row k of every traced field; on Warp, of every per-world field), with
    this env's elevation data if given."""
    if stacked.impl == mjx.Impl.WARP:
        m = jax.tree_util.tree_map_with_path(lambda p, x: x[k] if _per_world(p, x) else x, stacked)
    else:
        m = jax.tree.map(lambda x: x[k], stacked)
    return m if terrain is None else m.replace(hfield_data=terrain)


def _per_env(fn, stacked, robot_idx, terrain, *args):
    """vmap over envs of fn(model of the env, *args of the env)."""
    return jax.vmap(lambda k, h, *a: fn(robot_model(stacked, k, h), *a))(robot_idx, terrain, *args)


def _substeps(m: mjx.Model, d: mjx.Data, frame_skip: int) -> mjx.Data:
    """``frame_skip`` MJX steps of one env, on the backend of the model (``m.impl``: MJX's
    ``step`` dispatches on it; under the envs' vmap Warp steps all envs in one call)."""
    return jax.lax.scan(lambda d, _: (mjx.step(m, d), None), d, None, length=frame_skip)[0]


def step(stacked: mjx.Model, robot_idx: jax.Array, data: mjx.Data, ctrl: jax.Array, frame_skip: int = 4,
         terrain: jax.Array | None = None) -> mjx.Data:
    """One control step of every env: ``frame_skip`` physics steps with ``ctrl`` held."""
    return _per_env(lambda m, d, u: _substeps(m, d.replace(ctrl=u), frame_skip), stacked, robot_idx, terrain,
                    data, ctrl)


def forward(stacked: mjx.Model, robot_idx: jax.Array, data: mjx.Data, terrain: jax.Array | None = None) -> mjx.Data:
    """``mjx.forward`` of every env with its own robot (and terrain)."""
    return _per_env(mjx.forward, stacked, robot_idx, terrain, data)


def kinematics(stacked: mjx.Model, robot_idx: jax.Array, data: mjx.Data, terrain: jax.Array | None = None) -> mjx.Data:
    """Positions only (body frames and centres of mass) of every env: what an observation of a
    freshly reset state reads."""
    return _per_env(lambda m, d: mjx.com_pos(m, mjx.kinematics(m, d)), stacked, robot_idx, terrain, data)


def batch_data(template: Template, num_envs: int, backend: str = "jax") -> mjx.Data:
    """An all-zero ``mjx.Data`` batch of the template's shape on ``backend``: every per-env
    field with a leading axis ``num_envs``; on Warp the contact buffer all envs share stays one
    (MJX's vmap rule for Warp data keeps it unbatched)."""
    check_backend(backend)
    if backend == "jax":
        one = mjx.make_data(template.mj_model, impl="jax")
    else:
        ncon, nefc = _warp_capacity(template)
        one = mjx.make_data(template.mj_model, impl="warp", naconmax=num_envs * ncon, njmax=nefc)
    return jax.vmap(lambda _: one)(jnp.arange(num_envs))


def _warp_capacity(template: Template) -> tuple[int, int]:
    """(contacts, constraint rows) one env can have at most on Warp, so neither of its buffers
    can overflow (Warp would drop the excess silently): every pair of a robot's own (its
    ``pair_margin`` not switched off) touching at once with the most contacts its geom types
    make (`_MAX_PAIR_CONTACTS`), the worst robot; rows: 2 (condim - 1) per contact of the
    pyramidal cone (1 if frictionless), one limit per hinge and one per dof with friction loss.
    A bound, not a typical count: the buffers are sized for it once, at no cost per step
    beyond their memory."""
    ncon, nefc = 0, 0
    for m in template.mj_models:
        on = np.nonzero(m.pair_margin != PAIR_OFF_MARGIN)[0]
        types = [frozenset([_G(m.geom_type[m.pair_geom1[p]]), _G(m.geom_type[m.pair_geom2[p]])]) for p in on]
        per_pair = np.array([_MAX_PAIR_CONTACTS[t] for t in types], int)
        rows = np.where(m.pair_dim[on] > 1, 2 * (m.pair_dim[on] - 1), 1)
        limits = int(np.sum(m.jnt_limited[m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE]))
        ncon = max(ncon, int(per_pair.sum()))
        nefc = max(nefc, int((per_pair * rows).sum()) + limits + int(np.sum(m.dof_frictionloss > 0)))
    return max(ncon, 1), max(nefc, 1)


def contact_cap_reached(template: Template, data: mjx.Data) -> jax.Array:
    """(N,) bool: the template's contact cap (``max_contact_points``) was full at the last
    physics substep, i.e. every contact it kept was within its margin, so nearer-than-margin
    contacts may have been dropped. False everywhere without a cap, and on Warp (which keeps only
    contacts within their margins, in a buffer sized for every robot: `batch_data`)."""
    if template.layout.max_contact_points is None or data.impl.value != "jax":
        return jnp.zeros(data.qpos.shape[:1], bool)
    c = data._impl.contact
    return jnp.all(c.dist < c.includemargin, axis=-1)


def select(mask: jax.Array, a: mjx.Data, b: mjx.Data) -> mjx.Data:
    """Per env, ``a`` where ``mask`` (N,) else ``b``: MJX's ``Data.where`` under the envs' vmap
    (on Warp the shared contact buffer is ``b``'s: every step rewrites it before reading it)."""
    return jax.vmap(lambda m, x, y: y.where(m, x))(mask, a, b)


def actions_to_ctrl(actuator_action: jax.Array, actuator_mask: jax.Array, actions: jax.Array):
    """Token-major actions (..., 2L) to template motor controls (..., nu); ghosts get 0.
    MuJoCo clamps ``ctrl`` to [-1, 1] itself (``ctrllimited``)."""
    ctrl = jnp.take_along_axis(actions, actuator_action, axis=-1)
    return jnp.where(actuator_mask, ctrl, 0.0)


def reset_state(
    stacked: mjx.Model,
    qpos_mask: jax.Array,
    qvel_mask: jax.Array,
    robot_idx: jax.Array,
    key: jax.Array,
    noise: float = RESET_NOISE,
    renormalize_quat: bool = True,
) -> tuple[jax.Array, jax.Array]:
    """Initial (qpos, qvel) per env: the robot's rest pose (``qpos0``: torso at its XML height
    above the ground, hinges at 0, at rest) plus Uniform(-noise, noise) on every coordinate the
    robot really has. The noise is added to the free joint's quaternion too; with
    ``renormalize_quat`` it is made a unit quaternion again (the original code leaves it
    slightly off unit length)."""
    qpos0 = jax.vmap(lambda k: robot_model(stacked, k).qpos0)(robot_idx)
    kq, kv = jax.random.split(key)
    qmask, vmask = qpos_mask[robot_idx], qvel_mask[robot_idx]
    qpos = qpos0 + jnp.where(qmask, jax.random.uniform(kq, qpos0.shape, minval=-noise, maxval=noise), 0.0)
    if renormalize_quat:
        quat = qpos[..., 3:7]
        qpos = qpos.at[..., 3:7].set(quat / jnp.linalg.norm(quat, axis=-1, keepdims=True))
    qvel = jnp.where(vmask, jax.random.uniform(kv, vmask.shape, minval=-noise, maxval=noise), 0.0)
    return qpos, qvel


def restart(data: mjx.Data, qpos: jax.Array, qvel: jax.Array) -> mjx.Data:
    """``data`` at the start of an episode in (qpos, qvel): no control, no solver warm start,
    time 0. Positions derived from qpos are stale until `forward` or `kinematics`."""
    return data.replace(
        qpos=qpos, qvel=qvel, ctrl=jnp.zeros_like(data.ctrl), qacc_warmstart=jnp.zeros_like(data.qacc_warmstart),
        time=jnp.zeros_like(data.time),
    )


def reset(
    stacked: mjx.Model,
    qpos_mask: jax.Array,
    qvel_mask: jax.Array,
    data: mjx.Data,
    robot_idx: jax.Array,
    key: jax.Array,
    noise: float = RESET_NOISE,
    renormalize_quat: bool = True,
    terrain: jax.Array | None = None,
) -> mjx.Data:
    """Each env's robot at its initial pose (`reset_state`), `restart`ed, with the positions an
    observation reads (`kinematics`): the start of every episode, the first and each auto-reset.
    Not forward dynamics: the first `step` computes all of it from (qpos, qvel, ctrl) and the
    zeroed warm start, whatever else ``data`` holds, and a full forward compiles the collision
    and solver code a second time in every program that resets."""
    qpos, qvel = reset_state(stacked, qpos_mask, qvel_mask, robot_idx, key, noise, renormalize_quat)
    return kinematics(stacked, robot_idx, restart(data, qpos, qvel), terrain)
