"""Mutation operators of the UNIMAL design space, each keeping the robot valid.

Operators: ``grow_limb, joint_angle, limb_params, dof, density, gear, delete_limb`` (reference
order). :func:`random_mutation` picks one as the reference does: drop ``grow_limb`` at the limb
cap, drop ``delete_limb`` at two limbs or fewer, only ``grow_limb`` for a bare torso, then
uniform. Every operator returns True when it changed the robot.

Bugs of the original fixed here, each on purpose:

* **limb_params tip marker.** The original moves ``limb/btm_pos/k`` to r + h; here the
  tip marker is derived from the parameters and always sits at the capsule's far tip, 2r + h,
  so the head height puts the lowest capsule tip exactly at the floor offset.
* **limb_params without checks.** The new height is now validated (symmetry and no new
  self-intersection) before it is kept; an invalid draw is undone and redrawn, up to
  ``space.grow_attempts`` times, after which the operator changes nothing.
* **delete_limb keeps the old head height.** Here the head height is recomputed
  after a deletion too, so every robot starts with its lowest tip at the floor offset.
* **delete_limb exclusion matching by last character, and stale mirror sites.** Contact pairs naming a deleted limb are removed by exact name, and the deleted
  limbs' entries of ``mirror_sites`` are dropped (they were never read again in the original).

Children re-placement after ``limb_params`` is automatic: positions are derived from the
parameters, so a child's body position is always (new mid or btm point) + S(r, theta, phi).
"""

from __future__ import annotations

import numpy as np

from unimals.design_space import DEFAULT, DesignSpace
from unimals.generator import grow_limb
from unimals.state import RobotState, _pick, draw_hinges, new_robot, update_head_height
from unimals.writer import check_validity

OPERATORS = ("grow_limb", "joint_angle", "limb_params", "dof", "density", "gear", "delete_limb")


def op_grow_limb(state: RobotState, rng: np.random.Generator, space: DesignSpace = DEFAULT) -> bool:
    return grow_limb(state, rng, space) > 0


def leaf_groups(state: RobotState) -> list[list[int]]:
    """Groups whose first limb has no child body (deletable)."""
    return [g for g in state.limb_list if not state.child_list(f"limb/{g[0]}")]


def delete_limb(state: RobotState, rng: np.random.Generator, space: DesignSpace = DEFAULT) -> bool:
    """Removes a uniformly chosen leaf group (its bodies, motors and touch sensors go with it,
    as they are derived from the state), its contact pairs and mirror-site entries; the head
    height is recomputed (fixed: the original keeps the old one). Limb indices are not reused."""
    groups = leaf_groups(state)
    groups = [g for g in groups if all(not state.child_list(f"limb/{k}") for k in g)]
    if not groups:
        return False
    g = groups[int(rng.integers(len(groups)))]
    names = {f"limb/{k}" for k in g}
    for k in g:
        limb = state.limbs.pop(k)
        state.children[limb.parent].remove(k)
        state.children.pop(limb.name, None)
        for kind in ("mid", "btm"):
            state.mirror_sites.pop(f"limb/{kind}/{k}", None)
    state.limb_list.remove(g)
    state.contact_pairs = {p for p in state.contact_pairs if not (set(p) & names)}
    update_head_height(state, space)
    return True


def limb_params(state: RobotState, rng: np.random.Generator, space: DesignSpace = DEFAULT) -> bool:
    """New height for one uniformly chosen group (r is fixed), keeping theta and phi; children
    follow their attach sites; head height recomputed; validity re-checked (both fixes of the original
    fixed). Returns False (robot unchanged) if no valid height was found."""
    if not state.limb_list:
        return False
    g = state.limb_list[int(rng.integers(len(state.limb_list)))]
    old = {k: state.limbs[k].h for k in g}
    for _ in range(space.grow_attempts):
        h = _pick(rng, space.limb_height_values, space.limb_height_weights)
        for k in g:
            state.limbs[k].h = h
        if check_validity(state, None, space).ok:
            update_head_height(state, space)
            return h != old[g[0]]
    for k in g:
        state.limbs[k].h = old[k]
    update_head_height(state, space)
    return False


def density(state: RobotState, rng: np.random.Generator, space: DesignSpace = DEFAULT) -> bool:
    """Redraws the shared limb density and the torso density (symmetry is unaffected)."""
    state.limb_density = _pick(rng, space.limb_density_values, space.limb_density_weights)
    state.torso_density = _pick(rng, space.torso_density_values, space.torso_density_weights)
    return True


def _groups_to_change(state: RobotState, rng: np.random.Generator) -> list[list[int]]:
    if not state.limb_list:
        return []
    if rng.integers(2) == 1:  # heads: every group
        return list(state.limb_list)
    return [state.limb_list[int(rng.integers(len(state.limb_list)))]]


def gear(state: RobotState, rng: np.random.Generator, space: DesignSpace = DEFAULT) -> bool:
    """New gears (one per hinge, shared by both limbs of a group) for all groups or one."""
    groups = _groups_to_change(state, rng)
    for g in groups:
        gears = [_pick(rng, space.gear_values, space.gear_weights) for _ in state.limbs[g[0]].hinges]
        for k in g:
            for hg, gv in zip(state.limbs[k].hinges, gears):
                hg.gear = gv
    return bool(groups)


def joint_angle(state: RobotState, rng: np.random.Generator, space: DesignSpace = DEFAULT) -> bool:
    """New joint ranges (one per hinge, shared within a group) for all groups or one."""
    groups = _groups_to_change(state, rng)
    lst = space.joint_angle_list
    for g in groups:
        ranges = [tuple(lst[int(rng.integers(len(lst)))]) for _ in state.limbs[g[0]].hinges]
        for k in g:
            for hg, rv in zip(state.limbs[k].hinges, ranges):
                hg.range = rv
    return bool(groups)


def dof(state: RobotState, rng: np.random.Generator, space: DesignSpace = DEFAULT) -> bool:
    """New axis type (uniform, may equal the old one) with fresh ranges and gears, for all
    groups or one. Hinges stay at the old position (derived from the geometry)."""
    groups = _groups_to_change(state, rng)
    for g in groups:
        axis_type = _pick(rng, list(space.joint_axis))
        hinges = draw_hinges(rng, axis_type, space)
        for k in g:
            state.limbs[k].joint_axis = axis_type
            state.limbs[k].hinges = [
                type(h)(axis=h.axis, range=h.range, gear=h.gear) for h in hinges
            ]
    return bool(groups)


FUNCTIONS = {
    "grow_limb": op_grow_limb,
    "joint_angle": joint_angle,
    "limb_params": limb_params,
    "dof": dof,
    "density": density,
    "gear": gear,
    "delete_limb": delete_limb,
}


def available_operators(state: RobotState, space: DesignSpace = DEFAULT) -> list[str]:
    if state.num_limbs == 0:
        return ["grow_limb"]
    ops = list(OPERATORS)
    if state.num_limbs >= space.max_limbs:
        ops.remove("grow_limb")
    if state.num_limbs <= 2:
        ops.remove("delete_limb")
    return ops


def mutate(state: RobotState, op: str, rng: np.random.Generator, space: DesignSpace = DEFAULT) -> bool:
    """Applies operator ``op`` in place."""
    return FUNCTIONS[op](state, rng, space)


def random_mutation(state: RobotState, rng: np.random.Generator, space: DesignSpace = DEFAULT) -> str:
    """One random mutation as the original chooses it; returns the operator's name."""
    ops = available_operators(state, space)
    op = ops[int(rng.integers(len(ops)))]
    mutate(state, op, rng, space)
    return op


def random_robot(
    rng: np.random.Generator,
    target_limbs: int | None = None,
    space: DesignSpace = DEFAULT,
    max_ops: int = 2000,
) -> tuple[RobotState, list[str]]:
    """The original's procedure for one robot: bare torso, one ``grow_limb``, then random mutations
    (:func:`random_mutation`) until ``num_limbs >= target_limbs`` (default:
    drawn from the design space's initial target range). Returns the state and the list of
    operators applied (the recipe)."""
    if target_limbs is None:
        target_limbs = _pick(rng, space.num_limbs_values)
    target_limbs = min(int(target_limbs), space.max_limbs)
    state = new_robot(rng, space)
    ops = ["grow_limb"]
    grow_limb(state, rng, space)
    while state.num_limbs < target_limbs:
        if len(ops) >= max_ops:
            raise RuntimeError(f"no robot with {target_limbs} limbs after {max_ops} operations")
        ops.append(random_mutation(state, rng, space))
    return state, ops
