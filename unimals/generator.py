"""UNIMAL limb growth (``grow_limb``) on a robot state (:mod:`unimals.state`), kept valid by
the rest-pose checks of :mod:`unimals.writer`.

The reference generator edits an XML document in place; here the robot is a small Python state
(:class:`RobotState`) from which the MJCF is rebuilt on demand (:mod:`unimals.writer`). The
state is exactly the original's state record: torso parameters, ``limb_list`` (groups
in creation order), per-limb metadata (axis type, orientation, parent, attach site, gears),
``mirror_sites``, ``contact_pairs`` and ``limb_idx``, plus the order in which limbs were attached
to each body (document order).

All geometry is derived from the limb parameters with the rounding map ``S`` (:mod:`unimals.design_space`).
Choices made where the design space allows one (documented again in ``docs/unimals.md``):

* **Mirror by exact y negation.** Coordinates use :func:`unimals.design_space.sph_sym`, which
  for an azimuth above 180 degrees returns the exact y-mirror of the in-(0, 180) direction. A
  mirrored limb is therefore always an exact y-mirror of its partner and the symmetry test
  (COM y exactly 0.0) fails only for real asymmetry, never for rounding. It
  admits diagonal-down pairs (theta 45/135, phi 135) that the reference's rounding rejects.
* **Pairs on partner sites keep the original's identical orientation**: the second limb copies (h, theta, phi) unreflected, so only in-plane orientations pass
  the symmetry test below a pair, as in the benchmark.
* **Primary site of a partner pair** is chosen by string comparison of site names as in the
  original; it only decides which of the two gets the lower index.
* **Hinge positions** are ``S(r, theta + 180, 180 - phi)`` computed with the same symmetric
  map, so they too are exact mirrors.
* **Tip markers** (``limb/btm_pos/k``) are always at ``S(2r + h)``, also after ``limb_params``
  (the original's r + h there is a bug, fixed).
* **Rest-pose checks** run MuJoCo (C bindings) on a stripped model of the robot (same bodies,
  joints and geoms, no assets, sensors or motors): ``mj_forward``, then ``subtree_com`` of the
  torso and the contact list with ``filterparent`` disabled and no exclusions.
* **Hinge axes** are the geom-frame columns (:func:`unimals.writer.hinge_axis`) at all times (the original writes
  placeholders during growth and the real axes at save; axes do not change the rest pose).

Randomness comes only from the ``numpy.random.Generator`` passed in; dictionaries and sets are
never iterated in hash order, so the same seed gives the same bytes.
"""

from __future__ import annotations

import copy

import numpy as np

from unimals.design_space import DEFAULT, DesignSpace
from unimals.state import (
    GROWTH,
    MIRROR,
    Limb,
    RobotState,
    _pick,
    body_of_site,
    draw_hinges,
    growth_sites,
    limb_index,
    link_mirror_sites,
    update_head_height,
)
from unimals.writer import check_validity


# ---------------------------------------------------------------------------------------------
# grow_limb


def _same_direction(a: Limb, theta: int, phi: int) -> bool:
    if a.phi == 180 and phi == 180:
        return True
    return a.theta % 360 == theta % 360 and a.phi == phi


def _attach(state: RobotState, limb: Limb) -> None:
    state.limbs[limb.idx] = limb
    state.children.setdefault(limb.parent, []).append(limb.idx)


def _detach(state: RobotState, k: int) -> None:
    limb = state.limbs.pop(k)
    state.children[limb.parent].remove(k)
    state.children.pop(limb.name, None)


def grow_limb(state: RobotState, rng: np.random.Generator, space: DesignSpace = DEFAULT) -> int:
    """One ``grow_limb`` operation: up to ``space.grow_attempts`` attempts, the first
    valid one is committed. Returns the number of limbs added (0, 1 or 2). The head height is
    recomputed afterwards, successful or not."""
    added = 0
    for _ in range(space.grow_attempts):
        sites = growth_sites(state)
        site, cls = sites[int(rng.integers(len(sites)))]
        # 2. how many limbs
        if cls == GROWTH:
            count = 1 + int(rng.integers(2))
            partner = None
        else:
            count = 2
            partner = state.mirror_sites[site]
            if partner < site and "torso" not in partner:  # string order, as the original
                site, partner = partner, site
        # 3. cap
        if state.num_limbs + count > space.max_limbs:
            continue
        # 4. parameters (shared by both limbs of a pair)
        h = _pick(rng, space.limb_height_values, space.limb_height_weights)
        axis_type = _pick(rng, list(space.joint_axis))
        hinges = draw_hinges(rng, axis_type, space)
        theta = _pick(rng, list(space.theta_deg))
        phi = _pick(rng, list(space.phi_deg), space.phi_weights)
        if count == 2 and theta > 180:  # theta fold for pairs (a pair's first limb on the +y side)
            theta = 360 - theta
        parent = body_of_site(site)
        # 6. same-direction rule at mid sites
        if "/mid/" in site:
            if _same_direction(state.limbs[limb_index(parent)], theta, phi):
                continue
        # 7. mirror limb placement
        if count == 2 and cls == GROWTH and (theta in (0, 180) or phi == 180):
            continue
        k = state.limb_idx
        site_class = GROWTH if count == 1 else MIRROR
        new = [
            Limb(
                idx=k, parent=parent, site=site, h=h, theta=theta, phi=phi,
                joint_axis=axis_type, hinges=copy.deepcopy(hinges), site_class=site_class,
                radius=space.limb_radius,
            )
        ]
        if count == 2:
            if cls == GROWTH:  # same site, reflected azimuth
                m_site, m_theta = site, (360 - theta) % 360
            else:  # partner site, identical orientation (the original's rule)
                m_site, m_theta = partner, theta
            new.append(
                Limb(
                    idx=k + 1, parent=body_of_site(m_site), site=m_site, h=h, theta=m_theta,
                    phi=phi, joint_axis=axis_type, hinges=copy.deepcopy(hinges),
                    site_class=site_class, radius=space.limb_radius,
                )
            )
        # 8. attach, 9. validate
        for limb in new:
            _attach(state, limb)
        allowed = set(state.contact_pairs)
        for limb in new:
            allowed.add(tuple(sorted((limb.parent, limb.name))))
        if count == 2 and new[0].site == new[1].site:
            allowed.add(tuple(sorted((new[0].name, new[1].name))))
        if not check_validity(state, allowed, space).ok:
            for limb in reversed(new):
                _detach(state, limb.idx)
            continue
        # 10. commit
        state.contact_pairs = allowed
        state.limb_list.append([limb.idx for limb in new])
        if count == 2:
            link_mirror_sites(state, new[0].idx, new[1].idx)
        state.limb_idx += count
        added = count
        break
    update_head_height(state, space)
    return added
