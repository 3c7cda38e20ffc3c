"""The UNIMAL robot state and its geometry: what a robot is, independent of how it grows.

The original generator edits an XML document in place; here the robot is a small Python state
(:class:`RobotState`) from which the MJCF is rebuilt on demand (:mod:`unimals.writer`). The
state is the original's state record: torso parameters, ``limb_list`` (groups in creation
order), per-limb metadata (axis type, orientation, parent, attach site, gears),
``mirror_sites``, ``contact_pairs`` and ``limb_idx``, plus the order in which limbs were
attached to each body (document order). All geometry is derived from the limb parameters with
the design space's rounding map (:func:`unimals.design_space.sph_sym`); see
:mod:`unimals.generator` for the choices made where the design space allows one.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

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
    """Per-limb metadata (the original's ``limb_metadata``) plus its geometry parameters."""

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
    """A UNIMAL robot under construction."""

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
    """A bare torso: draws torso mode, torso density and the shared limb density."""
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
    """Body owning a site: names containing 'torso' -> torso/<i>, else limb/<i>."""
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
    """The head height: Z such that the lowest tip marker (torso (0, 0, -R) included) is at the floor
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
    each in document order (where ``grow_limb`` draws its site)."""
    grow = [(TORSO, GROWTH)]
    mirror = []
    for k in state.body_order():
        limb = state.limbs[k]
        for s in (f"limb/mid/{k}", f"limb/btm/{k}"):
            (grow if limb.site_class == GROWTH else mirror).append((s, limb.site_class))
    return grow + mirror


def link_mirror_sites(state: RobotState, a: int, b: int) -> None:
    """Record limbs a and b as a mirrored pair: each one's mid and btm sites mirror the other's."""
    for kind in ("mid", "btm"):
        state.mirror_sites[f"limb/{kind}/{a}"] = f"limb/{kind}/{b}"
        state.mirror_sites[f"limb/{kind}/{b}"] = f"limb/{kind}/{a}"


def base_contact_pairs(state: RobotState) -> set[tuple[str, str]]:
    """The allowed pairs implied by the tree: every limb with its parent geom and the two limbs
    of a pair grown on one shared site (what ``contact_pairs`` accumulates as ``grow_limb`` commits limbs)."""
    pairs = set()
    for limb in state.limbs.values():
        pairs.add(tuple(sorted((limb.parent, limb.name))))
    for g in state.limb_list:
        if len(g) == 2 and state.limbs[g[0]].site == state.limbs[g[1]].site:
            pairs.add(tuple(sorted((f"limb/{g[0]}", f"limb/{g[1]}"))))
    return pairs
