"""Batched physics over a template: N envs of mixed robots stepped in one vmap.

Each env carries a robot index k. Its model is a gather of row k from the template's stacked
(K, ...) tables, so switching an env to another robot at reset changes an index, not the
compiled program.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from mujoco import mjx

from mmjax.template import Template

RESET_NOISE = 0.005  # Uniform(-0.005, 0.005) on every real qpos and qvel entry (reference §5.7)


def robot_models(stacked: mjx.Model, robot_idx: jax.Array) -> mjx.Model:
    """Per-env models: row ``robot_idx[n]`` of every traced field (leading axis N)."""
    return jax.tree.map(lambda x: x[robot_idx], stacked)


def batch_data(template: Template, num_envs: int) -> mjx.Data:
    """An all-zero ``mjx.Data`` batch of the template's shape."""
    one = mjx.make_data(template.mj_model, impl="jax")
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (num_envs,) + x.shape), one)


def actions_to_ctrl(actuator_action: jax.Array, actuator_mask: jax.Array, actions: jax.Array):
    """Token-major actions (..., 2L) to template motor controls (..., nu); ghosts get 0.
    MuJoCo clamps ``ctrl`` to [-1, 1] itself (``ctrllimited``)."""
    ctrl = jnp.take_along_axis(actions, actuator_action, axis=-1)
    return jnp.where(actuator_mask, ctrl, 0.0)


@functools.partial(jax.jit, static_argnames=("frame_skip",))
def step(
    stacked: mjx.Model, robot_idx: jax.Array, data: mjx.Data, ctrl: jax.Array, frame_skip: int = 4
) -> mjx.Data:
    """``frame_skip`` physics steps with ``ctrl`` held, for every env (vmap over N)."""

    def one(m, d, u):
        d = d.replace(ctrl=u)
        return jax.lax.fori_loop(0, frame_skip, lambda _, x: mjx.step(m, x), d)

    return jax.vmap(one)(robot_models(stacked, robot_idx), data, ctrl)


def reset_state(
    stacked: mjx.Model,
    qpos_mask: jax.Array,
    qvel_mask: jax.Array,
    robot_idx: jax.Array,
    key: jax.Array,
    noise: float = RESET_NOISE,
) -> tuple[jax.Array, jax.Array]:
    """Initial (qpos, qvel) per env: the robot's rest pose (``qpos0``: torso at its XML height
    above the ground, hinges at 0) plus uniform noise on the coordinates the robot really has.
    The free joint's quaternion is renormalised (the reference does not; design note fix)."""
    qpos0 = stacked.qpos0[robot_idx]
    kq, kv = jax.random.split(key)
    qmask, vmask = qpos_mask[robot_idx], qvel_mask[robot_idx]
    qpos = qpos0 + jnp.where(qmask, jax.random.uniform(kq, qpos0.shape, minval=-noise, maxval=noise), 0.0)
    quat = qpos[..., 3:7]
    qpos = qpos.at[..., 3:7].set(quat / jnp.linalg.norm(quat, axis=-1, keepdims=True))
    nv = qvel_mask.shape[-1]
    qvel = jnp.where(vmask, jax.random.uniform(kv, qpos0.shape[:-1] + (nv,), minval=-noise, maxval=noise), 0.0)
    return qpos, qvel


@jax.jit
def reset(
    stacked: mjx.Model,
    qpos_mask: jax.Array,
    qvel_mask: jax.Array,
    data: mjx.Data,
    robot_idx: jax.Array,
    key: jax.Array,
) -> mjx.Data:
    """Places each env's robot at its initial pose (with noise) and runs forward kinematics."""
    qpos, qvel = reset_state(stacked, qpos_mask, qvel_mask, robot_idx, key)
    data = data.replace(
        qpos=qpos, qvel=qvel, ctrl=jnp.zeros_like(data.ctrl), qacc_warmstart=jnp.zeros_like(data.qacc_warmstart),
        time=jnp.zeros_like(data.time),
    )
    return jax.vmap(mjx.forward)(robot_models(stacked, robot_idx), data)
