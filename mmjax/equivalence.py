"""Equivalence of the padded template with native MuJoCo, robot by robot.

For every robot, random valid states (hinge angles inside their ranges, random velocities and
controls, the torso at heights that do and do not touch the floor, slightly tilted) are set both
in native MuJoCo (C, the robot's own MJCF plus the same floor) and in the robot's row of the
template (MJX), then compared:

* (a) ``qacc`` after forward dynamics, and
* (b) ``qpos`` and ``qvel`` after one control step (``frame_skip`` physics steps),

as relative errors ``||template - native|| / max(||native||, 1)`` under float64; both must be
<= ``tol`` (1e-6), and ghost accelerations must be 0.

Contacts are checked in two parts. MJX's collision functions follow other conventions than C's
(a sphere-capsule contact's tangent frame; a 1e-6 regulariser in segment closest points), which
alone make the *unpadded* MJX model differ from C by up to ~5e-2 in ``qacc`` on self-contact
states. So (c) the active contacts must be the same geom pairs (a contact only one side has is allowed at
the activation threshold, |distance| <= ``geometry_tol``), with distances within
``geometry_tol`` (1e-4 m; normals and points are figures, see :func:`inject_contacts`), and then the C pipeline runs on MJX's contact geometry
for (a) and (b): everything downstream of collision detection is compared exactly.

Reported as figures, not pass criteria: ``qacc`` against C with its own collision conventions,
the same errors in float32, and the divergence of a 50-control-step rollout from the rest pose
under the same random actions, against plain C (contact events make long rollouts chaotic).

The physics checked is the trainer's own: `mmjax.physics.forward` and `mmjax.physics.step`,
the functions every env steps through, on either MJX backend (``backend``, as the env's
``EnvConfig.physics_backend``). Warp computes in float32 only: with ``backend="warp"`` the
pass criteria apply to its float32 results with the float32 tolerance ``TOL_F32`` (the
float32 columns then repeat them), and MuJoCo C stays float64.

Command line: ``python -m mmjax.template check ROBOT_DIR [--limit N] [--backend jax|warp] [--json]``
(the same as ``python -m mmjax.equivalence check ...``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
import time
import warnings
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from rich.console import Console
from rich.table import Table
from tqdm import tqdm

from mmjax import physics
from mmjax.config import contact_cap_problem
from mmjax.errors import reports_user_errors
from mmjax.template import build_template
from unimals.robot import load_robot_dir, native_mjcf, with_old_capsule_inertia

TOL = 1e-6
# Warp's float32 against C's float64: float32 rounding (6e-8) grown by the contact solve stays
# orders of magnitude below what a wrong model field does (one robot's masses or gears given to
# another: relative errors of 1e-2 to 1); BENCHMARKS.md, "MJX's Warp backend (issue 20)".
TOL_F32 = 1e-3
SOLVER_TOLERANCE = 1e-10  # both sides solve the contact problem this tightly for the check
GEOMETRY_TOL = 1e-4  # MJX regularises segment closest points by 1e-6 (distances move by ~1e-6 m)


@dataclasses.dataclass
class RobotResult:
    name: str
    bodies: int
    dof: int
    qacc_err: float
    qpos_err: float
    qvel_err: float
    ghost_qacc: float
    same_contacts: bool  # same active contacts (geom pairs, counts), up to threshold ones
    threshold_contacts: int  # states with a contact at the activation threshold on one side only
    dist_err: float  # largest contact distance difference, m
    normal_err: float  # largest contact normal difference (a figure)
    point_err: float  # largest contact point difference, m (a figure)
    contact_fraction: float
    qacc_err_plain_c: float  # against C with its own collision conventions (a figure)
    qacc_err_f32: float = float("nan")
    qpos_err_f32: float = float("nan")
    rollout_qpos_div: float = float("nan")
    passed: bool = False


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ||a - b|| / max(||b||, 1)."""
    return np.linalg.norm(a - b, axis=-1) / np.maximum(np.linalg.norm(b, axis=-1), 1.0)


def _random_quat(rng: np.random.Generator, max_tilt: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0, max_tilt)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def sample_states(native, robot, n: int, rng: np.random.Generator, ground_z: float):
    """(qpos, qvel, ctrl) of n random valid native states; half of them low enough to touch."""
    nq, nv, nu = native.nq, native.nv, native.nu
    qpos = np.zeros((n, nq))
    qvel = rng.uniform(-1.0, 1.0, (n, nv))
    ctrl = rng.uniform(-1.2, 1.2, (n, nu))  # beyond +-1 checks the clamping too
    lo, hi = native.jnt_range[1:, 0], native.jnt_range[1:, 1]
    z0 = robot.torso_height + ground_z
    for i in range(n):
        qpos[i, 7:] = rng.uniform(lo, hi)
        qpos[i, 0:2] = rng.uniform(-0.5, 0.5, 2)
        # the lowest point sits 0.2 below the torso's rest height: dip into the floor or float.
        dz = rng.uniform(-0.3, -0.1) if i % 2 == 0 else rng.uniform(0.1, 0.4)
        qpos[i, 2] = z0 + dz
        qpos[i, 3:7] = _random_quat(rng, 0.4)
    return qpos, qvel, ctrl


def _complete_forward(m, d) -> None:
    """The rest of ``mj_forward`` after ``mj_fwdPosition`` and an edit of ``d.contact``."""
    mujoco.mj_makeConstraint(m, d)
    mujoco.mj_island(m, d)
    mujoco.mj_projectConstraint(m, d)
    mujoco.mj_fwdVelocity(m, d)
    mujoco.mj_fwdActuation(m, d)
    mujoco.mj_fwdAcceleration(m, d)
    mujoco.mj_fwdConstraint(m, d)


def inject_contacts(d, contacts, geom_map: dict) -> tuple[float, np.ndarray]:
    """Replaces the geometry (distance, point, frame) of every C contact by that of the matching
    active MJX contact (same geom pair, nearest point). Returns (the largest |distance| of a
    contact that only one side has, or -1 if the sets are equal; largest differences of
    [distance, normal, point] between matched contacts). A contact that only one side has is
    acceptable only at the activation threshold (|distance| within the geometry tolerance),
    where the libraries' regularisers decide; its force is then ~0, which (a) and (b) verify.

    Why: MJX's collision functions differ from C's in conventions, not in physics: a
    sphere-capsule contact gets MJX's generic tangent frame where C aligns it with the capsule
    (with a pyramidal friction cone that changes the friction pyramid), and segment closest
    points carry a 1e-6 regulariser. Unpadded MJX then differs from C by up to ~5e-2 in ``qacc``
    on self-contact states. With the geometry shared, everything else (mass matrix, bias,
    passive and actuator forces, constraint assembly, solver, integrator) is compared exactly,
    and the geometry itself is compared separately: the distance is the criterion; the normal
    (ill-conditioned when two capsule axes nearly cross, where the regulariser moves it by
    ~1e-6 / axis distance) and the point (not unique for parallel capsules) are figures."""
    dist, pos, frame, geom, active = contacts
    idx = np.nonzero(active)[0]
    used: set = set()
    unmatched, worst = -1.0, np.zeros(3)
    for j in range(d.ncon):
        pair = {d.contact.geom1[j], d.contact.geom2[j]}
        cand = [a for a in idx if a not in used and {geom_map[geom[a][0]], geom_map[geom[a][1]]} == pair]
        if not cand:
            unmatched = max(unmatched, abs(float(d.contact.dist[j])))
            continue
        a = min(cand, key=lambda a: np.linalg.norm(pos[a] - d.contact.pos[j]))
        used.add(a)
        f = frame[a].copy()
        if geom_map[geom[a][0]] != d.contact.geom1[j]:
            # the template lists the pair the other way round: the normal points from geom1 to
            # geom2, so flip it (and the second tangent, keeping the frame right-handed)
            f[0:3], f[6:9] = -f[0:3], -f[6:9]
        diff = [abs(float(dist[a] - d.contact.dist[j])), float(np.abs(f[:3] - d.contact.frame[j][:3]).max()),
                float(np.abs(pos[a] - d.contact.pos[j]).max())]
        worst = np.maximum(worst, diff)
        d.contact.dist[j], d.contact.pos[j], d.contact.frame[j] = dist[a], pos[a], f
    for a in set(idx.tolist()) - used:
        unmatched = max(unmatched, abs(float(dist[a])))
    return unmatched, worst


def native_reference(native, qpos, qvel, ctrl, frame_skip: int, contacts=None, geom_map=None):
    """Per state, in MuJoCo C: ``qacc`` after forward dynamics and (qpos, qvel) after
    ``frame_skip`` Euler steps, plus contact counts. With ``contacts`` (MJX contact arrays per
    state and substep, see :func:`inject_contacts`) the C pipeline runs on MJX's contact
    geometry, and contact-set equality and the geometry difference are returned too."""
    d = mujoco.MjData(native)
    n = len(qpos)
    out = dict(
        qacc=np.zeros((n, native.nv)), qpos=np.zeros((n, native.nq)), qvel=np.zeros((n, native.nv)),
        ncon=np.zeros(n, int), unmatched=np.full(n, -1.0), geometry=np.zeros((n, 3)),
    )

    def forward(i, sub):
        mujoco.mj_fwdPosition(native, d)
        if contacts is not None:
            unmatched, worst = inject_contacts(d, [c[i, sub] for c in contacts], geom_map)
            out["unmatched"][i] = max(out["unmatched"][i], unmatched)
            out["geometry"][i] = np.maximum(out["geometry"][i], worst)
        _complete_forward(native, d)

    for i in range(n):
        mujoco.mj_resetData(native, d)
        d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[i], qvel[i], ctrl[i]
        forward(i, 0)
        out["qacc"][i] = d.qacc
        out["ncon"][i] = d.ncon
        mujoco.mj_resetData(native, d)
        d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[i], qvel[i], ctrl[i]
        for sub in range(frame_skip):
            mujoco.mj_checkPos(native, d)
            mujoco.mj_checkVel(native, d)
            forward(i, sub)
            mujoco.mj_checkAcc(native, d)
            mujoco.mj_Euler(native, d)
        out["qpos"][i], out["qvel"][i] = d.qpos, d.qvel
    return out


def native_geom_map(template, k: int) -> dict:
    """Template geom id -> native geom id of robot k (floor first in both)."""
    slots = template.layout.tree.slot_of[k]
    mapping = {0: 0}
    for i, s in enumerate(slots):
        mapping[int(template.maps.token_geom[k, i])] = i + 1
    return mapping


def native_ctrl_map(template, k: int, native) -> np.ndarray:
    """Template motor index of each native motor of robot k."""
    m = template.mj_model
    slots = template.layout.tree.slot_of[k]
    names = {limb.name: i for i, limb in enumerate(template.robots[k].limbs)}
    out = np.zeros(native.nu, int)
    for a in range(native.nu):
        jid = native.actuator_trnid[a, 0]
        jname = mujoco.mj_id2name(native, mujoco.mjtObj.mjOBJ_JOINT, jid)
        body = mujoco.mj_id2name(native, mujoco.mjtObj.mjOBJ_BODY, native.jnt_bodyid[jid])
        s = slots[names[body]]
        out[a] = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"s{s}{jname[4]}")
    return out


def _contacts(d):
    """The contact arrays (distance, point, frame, geom pair, active) of a batch's `mjx.Data`
    after a step (those of the state it started from): on JAX per env, (N, C, ...); on Warp one
    buffer that all envs share, (A, ...), plus each entry's env (entries past the count are
    stale)."""
    if d.impl != mjx.Impl.WARP:
        c = d._impl.contact
        return c.dist, c.pos, c.frame.reshape(c.frame.shape[:-2] + (9,)), c.geom, c.dist < c.includemargin
    w = d._impl
    dist, frame = w.contact__dist, w.contact__frame
    active = (dist < w.contact__includemargin) & (jnp.arange(dist.shape[0]) < w.nacon[0])
    return dist, w.contact__pos, frame.reshape(frame.shape[:-2] + (9,)), w.contact__geom, active, w.contact__worldid


def _per_env_contacts(cons, num_envs: int, backend: str):
    """The contacts of `_contacts` of every substep, (F, ...) each, as per-env arrays
    (N, F, C, ...): Warp's shared buffer split by env (C: the most any env has, padded with
    inactive entries); JAX's arrays are per env already."""
    cons = [np.asarray(c) for c in cons]
    if backend == "jax":
        return [np.moveaxis(c, 0, 1) for c in cons]
    *fields, active, world = cons
    F = active.shape[0]
    sub, entry = np.nonzero(active)  # in buffer order within each substep
    env = world[sub, entry]
    group = env * F + sub
    order = np.argsort(group, kind="stable")
    slot = np.empty(len(order), int)  # each entry's index among its env's contacts of its substep
    slot[order] = np.arange(len(order)) - np.searchsorted(group[order], group[order])
    shape = (num_envs, F, int(slot.max(initial=0)) + 1)
    out = []
    for x in fields:
        o = np.zeros(shape + x.shape[2:], x.dtype)
        o[env, sub, slot] = x[sub, entry]
        out.append(o)
    is_active = np.zeros(shape, bool)
    is_active[env, sub, slot] = True
    return out + [is_active]


def _template_programs(frame_skip: int):
    """(qacc after forward dynamics, qpos and qvel after one control step, the contacts of
    every substep's start state) of each env: the trainer's `physics.forward` and
    `physics.step` (``frame_skip`` steps of one substep each, read between them), jitted."""

    def fwd_and_step(stacked, robot_idx, data):
        qacc = physics.forward(stacked, robot_idx, data).qacc

        def substep(d, _):
            d = physics.step(stacked, robot_idx, d, d.ctrl, 1)
            return d, _contacts(d)

        d, cons = jax.lax.scan(substep, data, None, length=frame_skip)
        return qacc, d.qpos, d.qvel, cons

    return jax.jit(fwd_and_step)


def _rollout_program(frame_skip: int):
    """qpos (T, N, nq) after each of T control steps (`physics.step`) with controls (T, N, nu)."""

    def rollout(stacked, robot_idx, data, ctrls):
        def control_step(d, u):
            d = physics.step(stacked, robot_idx, d, u, frame_skip)
            return d, d.qpos

        return jax.lax.scan(control_step, data, ctrls)[1]

    return jax.jit(rollout)


def check_template(
    template,
    *,
    num_states: int = 20,
    seed: int = 0,
    frame_skip: int = 4,
    tol: float | None = None,
    geometry_tol: float = GEOMETRY_TOL,
    float32: bool = True,
    rollout_steps: int = 50,
    solver_tolerance: float | None = SOLVER_TOLERANCE,
    ls_iterations: int | None = None,
    solver_iterations: int | None = None,
    physics_precision: str = "highest",
    backend: str = "jax",
    progress: bool = False,
) -> list[RobotResult]:
    """Compares every robot of ``template`` with native MuJoCo (see the module docstring).
    Needs float64 (``jax_enable_x64``); the float32 figures are computed on cast copies.
    ``solver_tolerance`` replaces the constraint solver's tolerance on both sides (None: keep
    MuJoCo's 1e-8), so that the comparison measures the models, not where two Newton solvers
    with different line searches happen to stop on a stiff contact state. ``ls_iterations``
    caps the template's line-search iterations (None: MuJoCo's 50; MuJoCo C keeps its own),
    to check that a cap changes nothing; ``solver_iterations`` caps its solver iterations (None:
    MuJoCo's 100) to measure what that cap changes. ``physics_precision`` is the matmul precision of the
    float32 figures, as the env's ``EnvConfig.physics_precision`` (the float64 run is exact
    whatever it is). ``backend`` is the MJX backend checked; "warp" runs in float32 only, and
    its results are checked against ``tol`` (None: ``TOL`` on JAX, ``TOL_F32`` on Warp)."""
    if jnp.zeros(()).dtype != jnp.float64:
        raise RuntimeError("check_template needs float64: set jax_enable_x64")
    if tol is None:
        tol = tolerance(backend)
    lay, maps = template.layout, template.maps
    K, S = template.num_robots, num_states
    rng = np.random.default_rng(seed)
    m0 = template.mj_model
    for name, value in [("ls_iterations", ls_iterations), ("solver_iterations", solver_iterations)]:
        if value is not None and value < 1:
            raise ValueError(f"{name} must be positive, got {value}")
    stacked = physics.prepare(template, iterations=solver_iterations, ls_iterations=ls_iterations,
                              tolerance=solver_tolerance, backend=backend)
    natives, samples, index = [], [], []
    qpos_t, qvel_t, ctrl_t = np.zeros((K, S, m0.nq)), np.zeros((K, S, m0.nv)), np.zeros((K, S, m0.nu))
    for k, robot in enumerate(template.robots):
        native = mujoco.MjModel.from_xml_string(
            native_mjcf(robot, ground_z=lay.ground_z, keep_exclusions=lay.keep_exclusions)
        )
        if solver_tolerance is not None:
            native.opt.tolerance = solver_tolerance
        qpos, qvel, ctrl = sample_states(native, robot, S, rng, lay.ground_z)
        qa, va = maps.native_qposadr[k, : native.nq], maps.native_dofadr[k, : native.nv]
        cm = native_ctrl_map(template, k, native)
        qpos_t[k][:, qa], qvel_t[k][:, va], ctrl_t[k][:, cm] = qpos, qvel, ctrl
        natives.append(native)
        samples.append((qpos, qvel, ctrl))
        index.append((qa, va, cm))

    program = _template_programs(frame_skip)

    def run(dtype):
        cast = lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x  # noqa: E731
        robot_idx = jnp.asarray(np.repeat(np.arange(K), S), jnp.int32)
        data = jax.tree.map(cast, physics.batch_data(template, K * S, backend)).replace(
            qpos=jnp.asarray(qpos_t.reshape(K * S, -1), dtype),
            qvel=jnp.asarray(qvel_t.reshape(K * S, -1), dtype),
            ctrl=jnp.asarray(ctrl_t.reshape(K * S, -1), dtype),
        )
        qacc, qpos, qvel, cons = program(jax.tree.map(cast, stacked), robot_idx, data)
        split = lambda x: np.asarray(x).reshape((K, S) + x.shape[1:])  # noqa: E731
        return split(qacc), split(qpos), split(qvel), [split(c) for c in _per_env_contacts(cons, K * S, backend)]

    # *_x: the results checked against C, float64 on JAX; Warp has float32 only, whose results
    # are then both the checked ones and the float32 figures
    if backend == "warp":
        with _float32(physics_precision):
            qacc_x, qpos_x, qvel_x, cons = run(jnp.float32)
        qacc32, qpos32 = qacc_x, qpos_x
    else:
        qacc_x, qpos_x, qvel_x, cons = run(jnp.float64)
    if float32 and backend != "warp":
        with _float32(physics_precision):
            qacc32, qpos32, _, _ = run(jnp.float32)

    iterator = tqdm(range(K), desc="native MuJoCo reference", file=sys.stderr, disable=not progress)
    results = []
    for k in iterator:
        native, (qpos, qvel, ctrl), (qa, va, _) = natives[k], samples[k], index[k]
        ref = native_reference(native, qpos, qvel, ctrl, frame_skip, [c[k] for c in cons], native_geom_map(template, k))
        plain = native_reference(native, qpos, qvel, ctrl, frame_skip)
        ghost_v = np.setdiff1d(np.arange(m0.nv), va)
        r = RobotResult(
            name=template.robots[k].name,
            bodies=len(template.robots[k].limbs),
            dof=template.robots[k].dof,
            qacc_err=float(_rel(qacc_x[k][:, va], ref["qacc"]).max()),
            qpos_err=float(_rel(qpos_x[k][:, qa], ref["qpos"]).max()),
            qvel_err=float(_rel(qvel_x[k][:, va], ref["qvel"]).max()),
            ghost_qacc=float(np.abs(qacc_x[k][:, ghost_v]).max()) if len(ghost_v) else 0.0,
            same_contacts=bool((ref["unmatched"] <= geometry_tol).all()),
            threshold_contacts=int((ref["unmatched"] >= 0).sum()),
            dist_err=float(ref["geometry"][:, 0].max()),
            normal_err=float(ref["geometry"][:, 1].max()),
            point_err=float(ref["geometry"][:, 2].max()),
            contact_fraction=float(np.mean(ref["ncon"] > 0)),
            qacc_err_plain_c=float(_rel(qacc_x[k][:, va], plain["qacc"]).max()),
        )
        if float32 or backend == "warp":
            r.qacc_err_f32 = float(_rel(qacc32[k][:, va], ref["qacc"]).max())
            r.qpos_err_f32 = float(_rel(qpos32[k][:, qa], ref["qpos"]).max())
        r.passed = bool(
            r.qacc_err <= tol and r.qpos_err <= tol and r.qvel_err <= tol and r.ghost_qacc <= 1e-9
            and r.same_contacts and r.dist_err <= geometry_tol
        )
        results.append(r)
    if rollout_steps:
        with _float32(physics_precision) if backend == "warp" else contextlib.nullcontext():
            div = _rollout_divergence(template, stacked, natives, index, rollout_steps, frame_skip, rng, backend)
        for r, x in zip(results, div):
            r.rollout_qpos_div = float(x)
    return results


@contextlib.contextmanager
def _float32(physics_precision: str):
    """The context of a float32 run: JAX without x64 (MJX's own constants in float32 too) and
    the matmul precision of the env's physics."""
    with jax.enable_x64(False), warnings.catch_warnings(), physics.matmul_precision(physics_precision):
        warnings.simplefilter("ignore", UserWarning)  # int64 index fields become int32
        yield


def tolerance(backend: str) -> float:
    """The pass tolerance of a backend's results: float64 on JAX, float32 on Warp."""
    return TOL if backend == "jax" else TOL_F32


def _rollout_divergence(template, stacked, natives, index, steps, frame_skip, rng, backend="jax"):
    """Max |qpos| difference over a rollout of ``steps`` control steps from the rest pose with
    the same random actions, template (float64; Warp: float32) vs native."""
    K = template.num_robots
    m0 = template.mj_model
    qpos0 = np.zeros((K, m0.nq))
    ctrls_t = np.zeros((K, steps, m0.nu))
    native_traj = []
    for k in range(K):
        native = natives[k]
        qa, _, cm = index[k]
        d = mujoco.MjData(native)
        mujoco.mj_resetData(native, d)
        # start from the rest pose at spawn height: the episode start of training
        d.qpos[:] = native.qpos0
        mujoco.mj_forward(native, d)
        ctrl = rng.uniform(-1, 1, (steps, native.nu))
        traj = np.zeros((steps, native.nq))
        for t in range(steps):
            d.ctrl[:] = ctrl[t]
            for _ in range(frame_skip):
                mujoco.mj_step(native, d)
            traj[t] = d.qpos
        native_traj.append(traj)
        qpos0[k][qa] = native.qpos0
        ctrls_t[k][:, cm] = ctrl
    program = _rollout_program(frame_skip)
    data = physics.batch_data(template, K, backend)
    data = data.replace(qpos=jnp.asarray(qpos0, data.qpos.dtype))
    qpos = program(stacked, jnp.arange(K, dtype=jnp.int32), data, jnp.asarray(ctrls_t.transpose(1, 0, 2)))
    traj_t = np.asarray(qpos).transpose(1, 0, 2)  # (K, steps, nq)
    out = np.zeros(K)
    for k in range(K):
        qa = index[k][0]
        out[k] = np.abs(traj_t[k][:, qa] - native_traj[k]).max()
    return out


# ----------------------------------------------------------------------------- command line


def _print_table(results: list[RobotResult], summary: dict, wall: float, backend: str = "jax", tol: float = TOL):
    precision = "float64" if backend == "jax" else "float32"
    table = Table(title=f"padded template (MJX, {backend} backend) vs native MuJoCo (C); {precision} pass criteria, "
                        "the rest are figures")
    cols = ("robot", "bodies", "dof", "qacc", "qpos", "qvel", "ghost qacc", "contacts", "dist",
            "normal", "point", "touching", "qacc plain C", "qacc f32", "qpos f32", "rollout50 |dq|", "pass")
    for col in cols:
        table.add_column(col, justify="left" if col == "robot" else "right")
    for r in results:
        table.add_row(
            r.name, str(r.bodies), str(r.dof), f"{r.qacc_err:.1e}", f"{r.qpos_err:.1e}", f"{r.qvel_err:.1e}",
            f"{r.ghost_qacc:.0e}", ("same" if not r.threshold_contacts else f"same~{r.threshold_contacts}") if r.same_contacts else "[red]differ[/red]", f"{r.dist_err:.1e}",
            f"{r.normal_err:.1e}", f"{r.point_err:.1e}", f"{r.contact_fraction:.2f}", f"{r.qacc_err_plain_c:.1e}", f"{r.qacc_err_f32:.1e}", f"{r.qpos_err_f32:.1e}",
            f"{r.rollout_qpos_div:.1e}", "yes" if r.passed else "[red]NO[/red]",
        )
    console = Console(width=220)
    console.print(table)
    n_pass = sum(r.passed for r in results)
    console.print(
        f"template: {summary['template_bodies']} bodies, {summary['template_dofs']} hinge dofs, "
        f"{summary['contact_pairs']} contact pairs ({summary['floor_pairs']} floor + {summary['self_pairs']} self); "
        f"robots mean {summary['robot_bodies_mean']:.2f} bodies, {summary['robot_dofs_mean']:.2f} dofs, "
        f"{summary['robot_pairs_mean']:.1f} pairs"
    )
    worst = lambda f: max(getattr(r, f) for r in results)  # noqa: E731
    console.print(
        f"{n_pass}/{len(results)} robots pass (tol {tol:g}, contact distance {GEOMETRY_TOL:g} m); worst {precision} qacc "
        f"{worst('qacc_err'):.1e}, qpos {worst('qpos_err'):.1e}, qvel {worst('qvel_err'):.1e}, contact distance "
        f"{worst('dist_err'):.1e} m; figures: contact normal {worst('normal_err'):.1e}, qacc vs plain C {worst('qacc_err_plain_c'):.1e}, float32 qacc "
        f"{worst('qacc_err_f32'):.1e}, 50-step rollout |dqpos| {worst('rollout_qpos_div'):.1e}; wall time {wall:.1f} s"
    )


def max_contacts_arg(text: str) -> int | str | None:
    """``--max-contacts`` of a command line (this one's and the benchmarks'): 'exact', 'none' or N,
    as `EnvConfig.max_contacts` ("exact", None or N)."""
    if text in ("exact", "none", "None"):
        return None if text != "exact" else text
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"'exact', 'none' or a positive integer (got {text!r})")
    return n


@reports_user_errors
def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mmjax.template", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("check", help="verify the padded template against native MuJoCo")
    p.add_argument("robot_dir", help="folder with xml/NAME.xml (+ metadata/NAME.json)")
    p.add_argument("--limit", type=int, default=None, help="only the first N robots (sorted by name)")
    p.add_argument("--states", type=int, default=20, help="random states per robot (>= 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frame-skip", type=int, default=4)
    p.add_argument("--rollout-steps", type=int, default=50, help="control steps of the divergence figure (0: off)")
    p.add_argument("--no-float32", action="store_true", help="skip the float32 figures")
    p.add_argument("--solver-tolerance", type=float, default=SOLVER_TOLERANCE,
                   help="constraint solver tolerance on both sides (MuJoCo's default is 1e-8)")
    p.add_argument("--ls-iterations", type=int, default=None,
                   help="cap the template's line-search iterations (MuJoCo's default is 50)")
    p.add_argument("--solver-iterations", type=int, default=None,
                   help="cap the template's solver iterations (MuJoCo's default is 100; the env's --env.solver-iterations)")
    p.add_argument("--drop-exclusions", action="store_true", help="the reference's contact rule")
    p.add_argument("--old-capsule-inertia", action="store_true",
                   help="MuJoCo 2.0's capsule inertia, as the reference trained with (the env's --env.exact-capsule-inertia False)")
    p.add_argument("--max-contacts", type=max_contacts_arg, default="exact",
                   help="cap the contacts per env: 'exact' (the env's default), N or 'none' (the env's --env.max-contacts)")
    p.add_argument("--physics-precision", choices=("default", "high", "highest"), default="highest",
                   help="matmul precision of the float32 figures (the env's setting; default = JAX's, TF32 on GPUs)")
    p.add_argument("--backend", choices=physics.BACKENDS, default="jax",
                   help="MJX backend of the template (the env's --env.physics-backend); warp: float32 only, "
                        f"pass tolerance {TOL_F32:g}")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--max-limbs", type=int, default=12, help="tokens per robot, torso included")
    info = sub.add_parser("info", help="print the template's padding report")
    info.add_argument("robot_dir")
    info.add_argument("--limit", type=int, default=None)
    info.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    # scoped: callers in the same process keep their setting; with --json, what libraries print
    # (Warp's start-up and kernel-compile lines) goes to stderr, so stdout holds the JSON only
    out = sys.stdout
    with jax.enable_x64(True), contextlib.redirect_stdout(sys.stderr if args.json else out):
        return _run(args, out)


def _run(args, out) -> int:
    t0 = time.time()
    if problem := contact_cap_problem(getattr(args, "max_contacts", "exact"), getattr(args, "backend", "jax")):
        print(f"error: --{problem}", file=sys.stderr)
        return 2
    robots = load_robot_dir(args.robot_dir, limit=args.limit, max_limbs=getattr(args, "max_limbs", 12))
    if getattr(args, "old_capsule_inertia", False):
        robots = [with_old_capsule_inertia(r) for r in robots]
    template = build_template(robots, keep_exclusions=not getattr(args, "drop_exclusions", False),
                              max_contacts=getattr(args, "max_contacts", "exact"), progress=not args.json)
    summary = template.summary()
    if args.command == "info":
        print(json.dumps(summary, indent=2) if args.json else "\n".join(f"{k}: {v}" for k, v in summary.items()),
              file=out)
        return 0
    physics.check_backend(args.backend)
    if args.states < 1:
        print("error: --states must be positive", file=sys.stderr)
        return 2
    for flag, value in [("--ls-iterations", args.ls_iterations), ("--solver-iterations", args.solver_iterations)]:
        if value is not None and value < 1:
            print(f"error: {flag} must be positive", file=sys.stderr)
            return 2
    results = check_template(
        template,
        num_states=args.states,
        seed=args.seed,
        frame_skip=args.frame_skip,
        float32=not args.no_float32,
        physics_precision=args.physics_precision,
        rollout_steps=args.rollout_steps,
        solver_tolerance=args.solver_tolerance,
        ls_iterations=args.ls_iterations,
        solver_iterations=args.solver_iterations,
        backend=args.backend,
        progress=not args.json,
    )
    wall = time.time() - t0
    ok = all(r.passed for r in results)
    tol = tolerance(args.backend)
    if args.json:
        print(json.dumps({**summary, "backend": args.backend, "tolerance": tol, "wall_time_s": wall, "passed": ok,
                          "results": [dataclasses.asdict(r) for r in results]}, indent=2), file=out)
    else:
        _print_table(results, summary, wall, args.backend, tol)
    return 0 if ok else 1
