"""UNIMAL robot state, limb growth (§5.2), validity checks (§5.4) and head height (§5.6).

The reference generator edits an XML document in place; here the robot is a small Python state
(:class:`RobotState`) from which the MJCF is rebuilt on demand (:mod:`unimals.writer`). The
state is exactly the reference's state record (§7.2): torso parameters, ``limb_list`` (groups
in creation order), per-limb metadata (axis type, orientation, parent, attach site, gears),
``mirror_sites``, ``contact_pairs`` and ``limb_idx``, plus the order in which limbs were attached
to each body (document order).

All geometry is derived from the limb parameters with the rounding map ``S`` of §0.2. Choices
made where the spec allows one (documented again in ``docs/unimals.md``):

* **Mirror by exact y negation.** Coordinates use :func:`unimals.design_space.sph_sym`, which
  for an azimuth above 180 degrees returns the exact y-mirror of the in-(0, 180) direction. A
  mirrored limb is therefore always an exact y-mirror of its partner and the symmetry test
  (COM y exactly 0.0) fails only for real asymmetry, never for rounding (§5.4 allows this). It
  admits diagonal-down pairs (theta 45/135, phi 135) that the reference's rounding rejects.
* **Pairs on partner sites keep the reference's identical orientation** (rule 7, quirk 2 of
  §10): the second limb copies (h, theta, phi) unreflected, so only in-plane orientations pass
  the symmetry test below a pair, as in the benchmark.
* **Primary site of a partner pair** is chosen by string comparison of site names as in the
  reference (quirk 11); it only decides which of the two gets the lower index.
* **Hinge positions** are ``S(r, theta + 180, 180 - phi)`` computed with the same symmetric
  map, so they too are exact mirrors.
* **Tip markers** (``limb/btm_pos/k``) are always at ``S(2r + h)``, also after ``limb_params``
  (the reference's r + h there is quirk 3, fixed).
* **Rest-pose checks** run MuJoCo (C bindings) on a stripped model of the robot (same bodies,
  joints and geoms, no assets, sensors or motors): ``mj_forward``, then ``subtree_com`` of the
  torso and the contact list with ``filterparent`` disabled and no exclusions.
* **Hinge axes** are the geom-frame columns of §4.1 at all times (the reference writes
  placeholders during growth and the real axes at save; axes do not change the rest pose).

Randomness comes only from the ``numpy.random.Generator`` passed in; dictionaries and sets are
never iterated in hash order, so the same seed gives the same bytes.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any, Iterable

import mujoco
import numpy as np

from unimals.design_space import DEFAULT, DesignSpace, sph_sym

TORSO = "torso/0"
GROWTH = "growth_site"
MIRROR = "mirror_growth_site"

Vec3 = tuple[float, float, float]


# ---------------------------------------------------------------------------------------------
# State


@dataclasses.dataclass
class Hinge:
    """One limb hinge: axis letter, range in degrees, motor gear. ``armature`` and ``damping``
    override the ``normal_joint`` class defaults (used only by dynamics variants)."""

    axis: str  # "x" or "y"
    range: tuple[float, float]
    gear: float
    armature: float | None = None
    damping: float | None = None


@dataclasses.dataclass
class Limb:
    """Per-limb metadata (§7.2 ``limb_metadata``) plus its geometry parameters."""

    idx: int
    parent: str  # body name: "torso/0" or "limb/<j>"
    site: str  # attach site name: "torso/0", "limb/mid/<j>" or "limb/btm/<j>"
    h: float
    theta: int  # degrees, azimuth
    phi: int  # degrees, polar angle from +z
    joint_axis: str  # "x", "y" or "xy"
    hinges: list[Hinge]
    site_class: str  # class of this limb's mid/btm sites: growth_site (lone) or mirror_growth_site
    radius: float = 0.05
    density: float | None = None  # None: the robot's shared limb density

    @property
    def name(self) -> str:
        return f"limb/{self.idx}"


@dataclasses.dataclass
class RobotState:
    """A UNIMAL robot under construction (§5.1, §7.2)."""

    torso_density: float
    limb_density: float
    torso_mode: str = "horizontal_y"
    torso_radius: float = 0.1
    torso_z: float = 0.0
    limbs: dict[int, Limb] = dataclasses.field(default_factory=dict)
    children: dict[str, list[int]] = dataclasses.field(default_factory=dict)
    limb_list: list[list[int]] = dataclasses.field(default_factory=list)
    mirror_sites: dict[str, str] = dataclasses.field(default_factory=dict)
    contact_pairs: set[tuple[str, str]] = dataclasses.field(default_factory=set)
    limb_idx: int = 0

    # -- queries -------------------------------------------------------------------------------

    @property
    def num_limbs(self) -> int:
        return len(self.limbs)

    @property
    def dof(self) -> int:
        return sum(len(limb.hinges) for limb in self.limbs.values())

    def child_list(self, body: str) -> list[int]:
        return self.children.get(body, [])

    def body_order(self) -> list[int]:
        """Limb indices in document order (depth-first pre-order, children in attach order)."""
        out: list[int] = []

        def visit(body: str):
            for k in self.child_list(body):
                out.append(k)
                visit(f"limb/{k}")

        visit(TORSO)
        return out

    def group_of(self, k: int) -> list[int]:
        for g in self.limb_list:
            if k in g:
                return g
        raise KeyError(k)

    def symmetric_limbs(self) -> list[list[int]]:
        return [list(g) for g in self.limb_list if len(g) == 2]

    def depth(self) -> int:
        """Tree depth in limb generations (0 for a bare torso)."""
        best = 0

        def visit(body: str, d: int):
            nonlocal best
            best = max(best, d)
            for k in self.child_list(body):
                visit(f"limb/{k}", d + 1)

        visit(TORSO, 0)
        return best

    def copy(self) -> "RobotState":
        return copy.deepcopy(self)

    # -- serialisation (stored in the metadata JSON so the robot can be reloaded/varied) -------

    def to_dict(self) -> dict[str, Any]:
        return {
            "torso": {
                "radius": self.torso_radius,
                "density": self.torso_density,
                "mode": self.torso_mode,
                "z": self.torso_z,
            },
            "limb_density": self.limb_density,
            "limb_idx": self.limb_idx,
            "limb_list": [list(g) for g in self.limb_list],
            "limbs": [
                {
                    "idx": limb.idx,
                    "parent": limb.parent,
                    "site": limb.site,
                    "h": limb.h,
                    "theta": limb.theta,
                    "phi": limb.phi,
                    "joint_axis": limb.joint_axis,
                    "site_class": limb.site_class,
                    "radius": limb.radius,
                    "density": limb.density,
                    "hinges": [
                        {
                            "axis": hg.axis,
                            "range": list(hg.range),
                            "gear": hg.gear,
                            "armature": hg.armature,
                            "damping": hg.damping,
                        }
                        for hg in limb.hinges
                    ],
                }
                for limb in self.limbs.values()
            ],
            "children": {b: list(v) for b, v in sorted(self.children.items()) if v},
            "mirror_sites": dict(sorted(self.mirror_sites.items())),
            "contact_pairs": [list(p) for p in sorted(self.contact_pairs)],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RobotState":
        s = cls(
            torso_density=d["torso"]["density"],
            limb_density=d["limb_density"],
            torso_mode=d["torso"]["mode"],
            torso_radius=d["torso"]["radius"],
            torso_z=d["torso"]["z"],
            limb_idx=d["limb_idx"],
        )
        for ld in d["limbs"]:
            s.limbs[ld["idx"]] = Limb(
                idx=ld["idx"],
                parent=ld["parent"],
                site=ld["site"],
                h=ld["h"],
                theta=ld["theta"],
                phi=ld["phi"],
                joint_axis=ld["joint_axis"],
                site_class=ld["site_class"],
                radius=ld["radius"],
                density=ld["density"],
                hinges=[
                    Hinge(
                        axis=hd["axis"],
                        range=tuple(hd["range"]),
                        gear=hd["gear"],
                        armature=hd["armature"],
                        damping=hd["damping"],
                    )
                    for hd in ld["hinges"]
                ],
            )
        s.limb_list = [list(g) for g in d["limb_list"]]
        s.children = {b: list(v) for b, v in d["children"].items()}
        s.mirror_sites = dict(d["mirror_sites"])
        s.contact_pairs = {tuple(p) for p in d["contact_pairs"]}
        return s


def new_robot(rng: np.random.Generator, space: DesignSpace = DEFAULT) -> RobotState:
    """A bare torso: draws torso mode, torso density and the shared limb density (§2, §3.1)."""
    mode = space.torso_modes[int(rng.integers(len(space.torso_modes)))]
    tdens = _pick(rng, space.torso_density_values, space.torso_density_weights)
    ldens = _pick(rng, space.limb_density_values, space.limb_density_weights)
    return RobotState(
        torso_density=tdens, limb_density=ldens, torso_mode=mode, torso_radius=space.torso_radius
    )


def _pick(rng: np.random.Generator, values, weights=None):
    """A uniform (or ``weights``-weighted) draw from ``values``."""
    if weights is None:
        return values[int(rng.integers(len(values)))]
    w = np.asarray(weights, dtype=float)
    if len(w) != len(values):
        raise ValueError(f"{len(w)} weights for {len(values)} values")
    return values[int(rng.choice(len(values), p=w / w.sum()))]


def draw_hinges(rng: np.random.Generator, axis_type: str, space: DesignSpace = DEFAULT) -> list[Hinge]:
    """One hinge per letter of ``axis_type`` (x first), each with its own range and gear."""
    out = []
    for a in axis_type:
        rng_ = space.joint_angle_list[int(rng.integers(len(space.joint_angle_list)))]
        gear = _pick(rng, space.gear_values, space.gear_weights)
        out.append(Hinge(axis=a, range=tuple(rng_), gear=gear))
    return out


# ---------------------------------------------------------------------------------------------
# Geometry (all in world-aligned frames; bodies carry no rotation)


def body_of_site(site: str) -> str:
    """Body owning a site: names containing 'torso' -> torso/<i>, else limb/<i> (§3.2)."""
    i = site.split("/")[-1]
    return f"torso/{i}" if "torso" in site else f"limb/{i}"


def limb_index(body: str) -> int | None:
    return None if body.startswith("torso") else int(body.split("/")[-1])


def _add(a: Vec3, b: Vec3, decimals: int | None = None) -> Vec3:
    if decimals is None:
        return (a[0] + b[0], a[1] + b[1], a[2] + b[2])
    return tuple(round(a[i] + b[i], decimals) + 0.0 for i in range(3))  # type: ignore[return-value]


@dataclasses.dataclass(frozen=True)
class LimbGeom:
    """Local geometry of one limb body, in its body frame (except ``pos``: in the parent's)."""

    pos: Vec3  # body origin in the parent body frame
    hinge: Vec3  # hinge position (rear tip of the capsule)
    end: Vec3  # geom fromto end point = btm site
    mid: Vec3
    tip: Vec3  # btm_pos marker, far tip of the capsule


def site_local(state: RobotState, site: str, space: DesignSpace = DEFAULT) -> Vec3:
    """Position of a growth site in its body's frame."""
    if "torso" in site:
        return (0.0, 0.0, 0.0)
    k = int(site.split("/")[-1])
    limb = state.limbs[k]
    if "/mid/" in site:
        return sph_sym(limb.radius + limb.h / 2, limb.theta, limb.phi, space.decimals)
    if "/btm/" in site:
        return sph_sym(limb.radius + limb.h, limb.theta, limb.phi, space.decimals)
    raise ValueError(f"not a growth site: {site}")


def parent_radius(state: RobotState, limb: Limb) -> float:
    j = limb_index(limb.parent)
    return state.torso_radius if j is None else state.limbs[j].radius


def limb_geom(state: RobotState, limb: Limb, space: DesignSpace = DEFAULT) -> LimbGeom:
    d = space.decimals
    r, h, t, p = limb.radius, limb.h, limb.theta, limb.phi
    pos = _add(site_local(state, limb.site, space), sph_sym(parent_radius(state, limb), t, p, d), d)
    return LimbGeom(
        pos=pos,
        hinge=sph_sym(r, (t + 180) % 360, 180 - p, d),
        end=sph_sym(r + h, t, p, d),
        mid=sph_sym(r + h / 2, t, p, d),
        tip=sph_sym(2 * r + h, t, p, d),
    )


def world_positions(state: RobotState, space: DesignSpace = DEFAULT) -> dict[int, Vec3]:
    """World position of every limb body origin with the torso at the origin."""
    out: dict[int, Vec3] = {}

    def visit(body: str, origin: Vec3):
        for k in state.child_list(body):
            o = _add(origin, limb_geom(state, state.limbs[k], space).pos)
            out[k] = o
            visit(f"limb/{k}", o)

    visit(TORSO, (0.0, 0.0, 0.0))
    return out


def head_height(state: RobotState, space: DesignSpace = DEFAULT) -> float:
    """§5.6: Z such that the lowest tip marker (torso (0, 0, -R) included) is at the floor
    offset: ``round(FLOOR_OFFSET - min z, 2)`` with the torso at the origin."""
    zs = [-state.torso_radius]
    world = world_positions(state, space)
    for k, o in world.items():
        zs.append(o[2] + limb_geom(state, state.limbs[k], space).tip[2])
    return round(space.floor_offset - min(zs), 2) + 0.0


def update_head_height(state: RobotState, space: DesignSpace = DEFAULT) -> None:
    state.torso_z = head_height(state, space)


def growth_sites(state: RobotState) -> list[tuple[str, str]]:
    """(site name, class) of every growth site, growth sites first then mirror growth sites,
    each in document order (§5.2 step 1)."""
    grow = [(TORSO, GROWTH)]
    mirror = []
    for k in state.body_order():
        limb = state.limbs[k]
        for s in (f"limb/mid/{k}", f"limb/btm/{k}"):
            (grow if limb.site_class == GROWTH else mirror).append((s, limb.site_class))
    return grow + mirror


# ---------------------------------------------------------------------------------------------
# Validity (§5.4)


@dataclasses.dataclass(frozen=True)
class Validity:
    ok: bool
    com_y: float
    bad_contacts: tuple[tuple[str, str], ...]
    contacts: tuple[tuple[str, str], ...]

    @property
    def reason(self) -> str:
        parts = []
        if self.com_y != 0.0:
            parts.append(f"centre of mass y = {self.com_y!r} (not bilaterally symmetric)")
        if self.bad_contacts:
            parts.append(
                "self-intersection at rest between "
                + ", ".join(f"{a} and {b}" for a, b in self.bad_contacts)
            )
        return "; ".join(parts) or "valid"


def rest_contacts(state: RobotState, *, filterparent: bool = False, space: DesignSpace = DEFAULT):
    """(torso subtree COM, sorted distinct geom-name pairs in contact at rest)."""
    from unimals.writer import robot_xml  # lazy: writer imports this module

    xml = robot_xml(state, space=space, minimal=True, filterparent=filterparent, excludes=())
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, TORSO)
    pairs = set()
    for i in range(data.ncon):
        c = data.contact[i]
        a = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(c.geom1))
        b = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(c.geom2))
        pairs.add(tuple(sorted((a, b))))
    return tuple(float(v) for v in data.subtree_com[torso]), tuple(sorted(pairs))


def check_validity(
    state: RobotState,
    allowed: Iterable[tuple[str, str]] | None = None,
    space: DesignSpace = DEFAULT,
) -> Validity:
    """§5.4 on the rest pose: COM y exactly 0.0 and every contact (filterparent disabled, no
    exclusions, no floor) between an allowed geom pair (default: ``state.contact_pairs``)."""
    allowed_set = set(state.contact_pairs if allowed is None else (tuple(sorted(p)) for p in allowed))
    com, contacts = rest_contacts(state, filterparent=False, space=space)
    bad = tuple(p for p in contacts if p not in allowed_set)
    return Validity(ok=(com[1] == 0.0 and not bad), com_y=com[1], bad_contacts=bad, contacts=contacts)


def base_contact_pairs(state: RobotState) -> set[tuple[str, str]]:
    """The allowed pairs implied by the tree: every limb with its parent geom and the two limbs
    of a pair grown on one shared site (what ``contact_pairs`` accumulates in §5.2 step 10)."""
    pairs = set()
    for limb in state.limbs.values():
        pairs.add(tuple(sorted((limb.parent, limb.name))))
    for g in state.limb_list:
        if len(g) == 2 and state.limbs[g[0]].site == state.limbs[g[1]].site:
            pairs.add(tuple(sorted((f"limb/{g[0]}", f"limb/{g[1]}"))))
    return pairs


# ---------------------------------------------------------------------------------------------
# grow_limb (§5.2)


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
    """One ``grow_limb`` operation (§5.2): up to ``space.grow_attempts`` attempts, the first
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
            if partner < site and "torso" not in partner:  # string order, quirk 11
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
        if count == 2 and theta > 180:  # theta fold for pairs (§3.1)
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
            else:  # partner site, identical orientation (reference rule, quirk 2)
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
            a, b = new[0].idx, new[1].idx
            for kind in ("mid", "btm"):
                state.mirror_sites[f"limb/{kind}/{a}"] = f"limb/{kind}/{b}"
                state.mirror_sites[f"limb/{kind}/{b}"] = f"limb/{kind}/{a}"
        state.limb_idx += count
        added = count
        break
    update_head_height(state, space)
    return added


def random_robot(
    rng: np.random.Generator,
    target_limbs: int | None = None,
    space: DesignSpace = DEFAULT,
    max_ops: int = 2000,
) -> tuple[RobotState, list[str]]:
    """§6.2 procedure for one robot: bare torso, one ``grow_limb``, then random mutations
    (:func:`unimals.mutations.random_mutation`) until ``num_limbs >= target_limbs`` (default:
    drawn from the design space's initial target range). Returns the state and the list of
    operators applied (the recipe)."""
    from unimals import mutations  # lazy: mutations imports this module

    if target_limbs is None:
        target_limbs = _pick(rng, space.num_limbs_values)
    target_limbs = min(int(target_limbs), space.max_limbs)
    state = new_robot(rng, space)
    ops = ["grow_limb"]
    grow_limb(state, rng, space)
    while state.num_limbs < target_limbs:
        if len(ops) >= max_ops:
            raise RuntimeError(f"no robot with {target_limbs} limbs after {max_ops} operations")
        ops.append(mutations.random_mutation(state, rng, space))
    return state, ops
