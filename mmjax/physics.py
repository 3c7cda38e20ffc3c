"""Batched physics over a template: N envs of mixed robots stepped in one vmap.

Each env carries a robot index k. Its model is a gather of row k from the template's stacked
(K, ...) tables (`robot_model`), so switching an env to another robot at reset changes an
index, not the compiled program. Terrain tasks give every env its own height-field elevation
data (`terrain`, (N, nrow * ncol)); it replaces the model's ``hfield_data`` in the same place.

This is the one physics path: the envs (`mmjax.envs`), the equivalence check against MuJoCo C
(`mmjax.equivalence`), the terrain check and the benchmarks all step through `step`,
`forward`, `kinematics` and `reset` here. The per-env model and the MJX call it feeds meet in
`robot_model` and `_substeps` only, the place where another MJX backend would be selected.
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
from mujoco import mjx

from mmjax.template import Template

RESET_NOISE = 0.005  # half-width of the uniform reset noise on every real qpos and qvel entry


def matmul_precision(precision: str):
    """The context the physics runs in: JAX's float32 matmul precision ``precision``
    ("highest": full float32, as on the CPU; "high"; "default": JAX's own, TF32 on recent
    NVIDIA GPUs). `mmjax.envs` steps and resets under it, `mmjax.equivalence` checks under it."""
    return contextlib.nullcontext() if precision == "default" else jax.default_matmul_precision(precision)


def prepare(template: Template, *, ls_iterations: int | None = None, tolerance: float | None = None,
            per_env_terrain: bool = False) -> mjx.Model:
    """The template's stacked model with the solver settings of a run: ``ls_iterations`` (a
    static field: it sizes the line-search loop) and the solver ``tolerance`` (None keeps the
    template's). With ``per_env_terrain`` the template's own elevation data is dropped, as every
    env passes its own to `step` and friends."""
    model = template.model
    opt = model.opt
    if ls_iterations is not None:
        opt = opt.replace(ls_iterations=ls_iterations)
    if tolerance is not None:
        opt = opt.replace(tolerance=jnp.full_like(opt.tolerance, tolerance))
    model = model.replace(opt=opt)
    if per_env_terrain:
        model = model.replace(hfield_data=jnp.zeros((template.num_robots, 0), model.hfield_data.dtype))
    return model


def robot_model(stacked: mjx.Model, k: jax.Array, terrain: jax.Array | None = None) -> mjx.Model:
    """Robot k's model (row k of every traced field), with this env's elevation data if given."""
    m = jax.tree.map(lambda x: x[k], stacked)
    return m if terrain is None else m.replace(hfield_data=terrain)


def _per_env(fn, stacked, robot_idx, terrain, *args):
    """vmap over envs of fn(model of the env, *args of the env)."""
    return jax.vmap(lambda k, h, *a: fn(robot_model(stacked, k, h), *a))(robot_idx, terrain, *args)


def _substeps(m: mjx.Model, d: mjx.Data, frame_skip: int, trace=None):
    """``frame_skip`` MJX steps of one env; ``trace(d)`` of every substep's result if given."""

    def substep(d, _):
        d = mjx.step(m, d)
        return d, None if trace is None else trace(d)

    return jax.lax.scan(substep, d, None, length=frame_skip)


def step(stacked: mjx.Model, robot_idx: jax.Array, data: mjx.Data, ctrl: jax.Array, frame_skip: int = 4,
         terrain: jax.Array | None = None, trace=None):
    """One control step of every env: ``frame_skip`` physics steps with ``ctrl`` held. With
    ``trace`` (a function of one env's ``mjx.Data``) returns (data, trace of each substep,
    leading axes (N, frame_skip)), else data."""

    def one(m, d, u):
        return _substeps(m, d.replace(ctrl=u), frame_skip, trace)

    data, traced = _per_env(one, stacked, robot_idx, terrain, data, ctrl)
    return data if trace is None else (data, traced)


def forward(stacked: mjx.Model, robot_idx: jax.Array, data: mjx.Data, terrain: jax.Array | None = None) -> mjx.Data:
    """``mjx.forward`` of every env with its own robot (and terrain)."""
    return _per_env(mjx.forward, stacked, robot_idx, terrain, data)


def kinematics(stacked: mjx.Model, robot_idx: jax.Array, data: mjx.Data, terrain: jax.Array | None = None) -> mjx.Data:
    """Positions only (body frames and centres of mass) of every env: what an observation of a
    freshly reset state reads."""
    return _per_env(lambda m, d: mjx.com_pos(m, mjx.kinematics(m, d)), stacked, robot_idx, terrain, data)


def batch_data(template: Template, num_envs: int) -> mjx.Data:
    """An all-zero ``mjx.Data`` batch of the template's shape."""
    one = mjx.make_data(template.mj_model, impl="jax")
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (num_envs,) + x.shape), one)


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
    qpos0 = stacked.qpos0[robot_idx]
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
    """Places each env's robot at its initial pose (`reset_state`) and runs forward dynamics."""
    qpos, qvel = reset_state(stacked, qpos_mask, qvel_mask, robot_idx, key, noise, renormalize_quat)
    return forward(stacked, robot_idx, restart(data, qpos, qvel), terrain)
