"""Observations as the original MetaMorph environments give them: the 52-number token per limb and
the 47 x 30 exteroceptive heightmap.

The token layout is written down once, in ``LIMB_FEATURES`` and ``JOINT_FEATURES``; ``TOKEN_SLICES``
maps every feature name (joint features as ``"x/qpos"``, ``"y/gear"``...) to its slice of the
52-vector. Static features (model constants) are precomputed per robot into a (K, L, 52) table
on the host; dynamic ones are filled in from ``mjx.Data`` on device.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np

# (name, size, dynamic) in token order. Positions and velocities are world-frame; the
# static ones are the model's own constants in the parent / body frame.
LIMB_FEATURES: tuple[tuple[str, int, bool], ...] = (
    ("body_xpos", 3, True),  # body origin; only x has the torso's x subtracted (as in the original: y and z are world)
    ("body_xvelp", 3, True),  # J_pos(body origin) . qvel (stale kinematics, post-step qvel)
    ("body_xvelr", 3, True),  # J_rot(body) . qvel
    ("body_xquat", 4, True),  # (w, x, y, z), not sign-canonicalised
    ("body_pos", 3, False),  # model.body_pos (torso: spawn position incl. the 1 m base)
    ("body_ipos", 3, False),
    ("body_iquat", 4, False),
    ("geom_quat", 4, False),
    ("body_mass", 1, False),
    ("body_shape", 2, False),  # geom_size[:2]: sphere (r, 0), capsule (r, half-length)
)
# The joint block, once for the limb's x hinge and once for its y hinge; zeros if absent.
JOINT_FEATURES: tuple[tuple[str, int, bool], ...] = (
    ("qpos", 1, True),  # (q - lo) / (hi - lo)
    ("qvel", 1, True),
    ("jnt_pos", 3, False),
    ("joint_range", 2, False),  # lo, hi in radians
    ("joint_axis", 3, False),
    ("gear", 1, False),
)
LIMB_DIM = sum(n for _, n, _ in LIMB_FEATURES)  # 30
JOINT_DIM = sum(n for _, n, _ in JOINT_FEATURES)  # 11
TOKEN_DIM = LIMB_DIM + 2 * JOINT_DIM  # 52


def _slices() -> dict[str, slice]:
    out, o = {}, 0
    for name, n, _ in LIMB_FEATURES:
        out[name] = slice(o, o + n)
        o += n
    for letter in ("x", "y"):
        for name, n, _ in JOINT_FEATURES:
            out[f"{letter}/{name}"] = slice(o, o + n)
            o += n
    assert o == TOKEN_DIM
    return out


TOKEN_SLICES: dict[str, slice] = _slices()


# ----------------------------------------------------------------------------- tokens


@dataclasses.dataclass(frozen=True)
class TokenTables:
    """Per-robot tables (numpy, leading axis K) for building tokens on device."""

    static: np.ndarray  # (K, L, 52) float32: static features, zeros elsewhere and on padding
    token_mask: np.ndarray  # (K, L) bool
    token_body: np.ndarray  # (K, L) int32
    joint_mask: np.ndarray  # (K, L, 2) bool
    joint_qposadr: np.ndarray  # (K, L, 2) int32
    joint_dofadr: np.ndarray  # (K, L, 2) int32
    joint_lo: np.ndarray  # (K, L, 2) float32
    joint_span: np.ndarray  # (K, L, 2) float32: hi - lo (1 where masked)
    ancestors: np.ndarray  # (nbody, nv) float32: dof d moves body b (static tree)
    limb_parent: np.ndarray  # (K, L) int32: parent token of each token; -1 for torso and padding


def token_tables(template) -> TokenTables:
    maps = template.maps
    K, L = maps.token_mask.shape
    static = np.zeros((K, L, TOKEN_DIM), np.float32)
    lo = np.zeros((K, L, 2), np.float32)
    span = np.ones((K, L, 2), np.float32)
    for k, m in enumerate(template.mj_models):
        for t in range(L):
            if not maps.token_mask[k, t]:
                continue
            b, g = maps.token_body[k, t], maps.token_geom[k, t]
            row = static[k, t]
            row[TOKEN_SLICES["body_pos"]] = m.body_pos[b]
            row[TOKEN_SLICES["body_ipos"]] = m.body_ipos[b]
            row[TOKEN_SLICES["body_iquat"]] = m.body_iquat[b]
            row[TOKEN_SLICES["geom_quat"]] = m.geom_quat[g]
            row[TOKEN_SLICES["body_mass"]] = m.body_mass[b]
            row[TOKEN_SLICES["body_shape"]] = m.geom_size[g, :2]
            for a, letter in enumerate("xy"):
                if not maps.joint_mask[k, t, a]:
                    continue
                j = maps.joint_id[k, t, a]
                u = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j))
                row[TOKEN_SLICES[f"{letter}/jnt_pos"]] = m.jnt_pos[j]
                row[TOKEN_SLICES[f"{letter}/joint_range"]] = m.jnt_range[j]
                row[TOKEN_SLICES[f"{letter}/joint_axis"]] = m.jnt_axis[j]
                row[TOKEN_SLICES[f"{letter}/gear"]] = m.actuator_gear[u, 0]
                lo[k, t, a] = m.jnt_range[j, 0]
                span[k, t, a] = m.jnt_range[j, 1] - m.jnt_range[j, 0]
    m = template.mj_model
    anc = np.zeros((m.nbody, m.nv), np.float32)
    for b in range(m.nbody):
        chain, x = set(), b
        while x > 0:
            chain.add(x)
            x = m.body_parentid[x]
        anc[b] = [m.dof_bodyid[d] in chain for d in range(m.nv)]
    parent = np.full((K, L), -1, np.int32)
    for k, robot in enumerate(template.robots):  # token t is limb t (depth-first order)
        parent[k, : len(robot.limbs)] = [limb.parent for limb in robot.limbs]
    return TokenTables(
        static=static, token_mask=maps.token_mask, token_body=maps.token_body, joint_mask=maps.joint_mask,
        joint_qposadr=maps.joint_qposadr, joint_dofadr=maps.joint_dofadr, joint_lo=lo, joint_span=span,
        ancestors=anc, limb_parent=parent,
    )


def body_velocities(ancestors, d):
    """(nbody, 3) linear velocity of every body origin and (nbody, 3) angular velocity: the
    body Jacobians (``mj_jacBody``, from the kinematics stored in ``d``) times ``d.qvel``.
    Equal to ``mjx.support.jac(m, d, d.xpos[b], b)`` applied to ``qvel``, for all bodies at once
    (every agent body has the torso as its root)."""
    cdof_qv = d.cdof * d.qvel[:, None]  # (nv, 6): [angular, linear] per dof
    w = ancestors @ cdof_qv[:, :3]
    v = ancestors @ cdof_qv[:, 3:]
    offset = d.xpos - d.subtree_com[1]  # root of every agent body: body 1 (the torso)
    return v + jnp.cross(w, offset), w


def tokens_one(tab, k, d):
    """The (L, 52) token matrix of one env (robot ``k``, data ``d``); ``tab`` holds jnp arrays."""
    body = tab["token_body"][k]
    xpos = d.xpos[body]
    xpos = xpos.at[:, 0].add(-d.xpos[1, 0])
    vel, ang = body_velocities(tab["ancestors"], d)
    qadr, dadr = tab["joint_qposadr"][k], tab["joint_dofadr"][k]
    qn = (d.qpos[qadr] - tab["joint_lo"][k]) / tab["joint_span"][k]
    jm = tab["joint_mask"][k]
    qn, qv = jnp.where(jm, qn, 0.0), jnp.where(jm, d.qvel[dadr], 0.0)
    limb = jnp.concatenate([xpos, vel[body], ang[body], d.xquat[body]], axis=-1)  # (L, 13)
    tok = tab["static"][k]
    tok = tok.at[:, 0:13].set(limb)
    for a, letter in enumerate("xy"):
        tok = tok.at[:, TOKEN_SLICES[f"{letter}/qpos"]].set(qn[:, a : a + 1])
        tok = tok.at[:, TOKEN_SLICES[f"{letter}/qvel"]].set(qv[:, a : a + 1])
    return jnp.where(tab["token_mask"][k][:, None], tok, 0.0)


# ----------------------------------------------------------------------------- heightmap

OBS_SIZE = (1, 4, 4, 4)  # HFIELD.OBS_SIZE: behind, front, right, left (m)
NUM_DIVS = 10  # cells per metre
GAP_DEPTH = -10.0  # HFIELD.GAP_DEPTH: the value of cells outside the terrain


def _offsets(n: int) -> list[int]:
    """The heightmap's sample offsets along one axis, denser near the robot: p_j = j/n,
    p -> -ln(1-p), rescaled so the last equals n, truncated, unique."""
    p = np.arange(n) / n
    x = -np.log(1 - p)
    x = x / x[-1] * n
    return sorted(set(int(v) for v in x))


def grid_offsets() -> tuple[np.ndarray, np.ndarray]:
    """(row offsets (47,), column offsets (30,)) in cells, ascending."""
    behind, front, right, left = (NUM_DIVS * s for s in OBS_SIZE)
    cols = sorted(set([-v for v in _offsets(behind)] + _offsets(front)))
    rows = sorted(set([-v for v in _offsets(left)] + _offsets(right)))
    return np.array(rows, np.int32), np.array(cols, np.int32)


ROW_OFFSETS, COL_OFFSETS = grid_offsets()
HFIELD_DIM = len(ROW_OFFSETS) * len(COL_OFFSETS)  # 1410


def heightmap(lookup, r0, c0, heading):
    """The 1410 heightmap values: ``lookup(r, c)`` is the absolute height of cell (r, c)
    (GAP_DEPTH outside), (r0, c0) the cell under the torso, ``heading`` the torso yaw. The grid
    is rotated in cell space with round-half-to-even, as the reference."""
    dr, dc = jnp.meshgrid(jnp.asarray(ROW_OFFSETS, jnp.float32), jnp.asarray(COL_OFFSETS, jnp.float32), indexing="ij")
    cos, sin = jnp.cos(heading), jnp.sin(heading)
    dc2 = jnp.round(cos * dc + sin * dr).astype(jnp.int32)
    dr2 = jnp.round(-sin * dc + cos * dr).astype(jnp.int32)
    h = lookup(r0 + dr2.reshape(-1), c0 + dc2.reshape(-1))
    return h - lookup(r0, c0)
