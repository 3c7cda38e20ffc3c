"""Writes UNIMAL robots as MetaMorph-format MJCF (``xml/NAME.xml``) plus ``metadata/NAME.json``.

The document has the sections of the MetaMorph/DERL robot files in their order:
``compiler, size, option (timestep .005, filterparent disabled), default (motor, joint classes
incl. normal_joint, site classes, geom), worldbody (light + the torso/0 subtree), actuator
(one motor per hinge, document order), sensor (IMU, subtree angular momentum, one touch sensor
per body), asset (empty, reserved for height fields), contact (excludes), asset (materials),
asset (textures), visual``. The template text itself is written here from the format's facts
(no template file is copied); visual-only elements are reduced to what a viewer needs.

Before writing, :func:`save_robot` finalises the robot as the original does when saving (motors rebuilt in document
order, sensors, hinge axes from the geom frame, contact excludes computed at rest with
``filterparent`` enabled) and refuses a robot outside the design space with
:class:`DesignSpaceError` (a ``ValueError``) naming the problem.

Numbers are written without float noise: coordinates are already on the 0.01 grid, axes are
rounded to 4 decimals, other floats use Python ``repr``; integers stay integers.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Iterable

import mujoco

from unimals.design_space import DEFAULT, DesignSpace
from unimals.state import (
    GROWTH,
    MIRROR,
    TORSO,
    Limb,
    RobotState,
    base_contact_pairs,
    head_height,
    limb_geom,
)


class DesignSpaceError(ValueError):
    """A robot that violates the UNIMAL design space; the message names every problem."""

    def __init__(self, name: str, problems: list[str]):
        self.name = name
        self.problems = list(problems)
        super().__init__(f"robot {name!r} violates the UNIMAL design space: " + "; ".join(problems))


# ---------------------------------------------------------------------------------------------
# number formatting


def num(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    f = float(v) + 0.0
    if f.is_integer() and not isinstance(v, float):
        return str(int(f))
    return repr(round(f, 10) + 0.0)


def vec(vals: Iterable[Any]) -> str:
    return " ".join(num(v) for v in vals)


def hinge_axis(end: tuple[float, float, float], letter: str) -> tuple[float, float, float]:
    """Column ``letter`` of MuJoCo's frame of a ``fromto`` capsule from the origin to ``end``:
    z = n = -end/|end|, x and y from the shortest-arc rotation of +z onto n; 4 decimals."""
    norm = math.sqrt(end[0] ** 2 + end[1] ** 2 + end[2] ** 2)
    nx, ny, nz = (-end[0] / norm, -end[1] / norm, -end[2] / norm)
    c = nz
    if c <= -1 + 1e-12:  # pointing straight up: not reachable in the design space
        ax = (1.0, 0.0, 0.0) if letter == "x" else (0.0, -1.0, 0.0)
    elif letter == "x":
        ax = (1 - nx * nx / (1 + c), -nx * ny / (1 + c), -nx)
    else:
        ax = (-nx * ny / (1 + c), 1 - ny * ny / (1 + c), -ny)
    return tuple(round(a, 4) + 0.0 for a in ax)  # type: ignore[return-value]


# ---------------------------------------------------------------------------------------------
# document


def _sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    e = ET.SubElement(parent, tag)
    for k, v in attrs.items():
        e.set(k.rstrip("_"), v)
    return e


def _defaults(root: ET.Element, space: DesignSpace, minimal: bool) -> None:
    d = _sub(root, "default")
    if not minimal:
        d.append(ET.Comment(" motors: torque = gear * ctrl, ctrl in [-1, 1] "))
        _sub(d, "motor", ctrlrange="-1 1", ctrllimited="true")
        d.append(ET.Comment(" joint classes "))
    nj = _sub(d, "default", class_="normal_joint")
    _sub(
        nj, "joint", type="hinge", damping=f"{space.joint_damping:g}",
        stiffness=f"{space.joint_stiffness:g}", armature=f"{space.joint_armature:g}",
        limited="true", range="-120 120", solimplimit="0 0.99 0.01",
    )
    if not minimal:
        wj = _sub(d, "default", class_="walker_joint")
        _sub(wj, "joint", type="hinge", damping="0.2", stiffness="1", armature=".01",
             limited="true", range="-120 120", solimplimit="0 0.99 0.01")
        sj = _sub(d, "default", class_="stiff_joint")
        _sub(sj, "joint", type="hinge", damping="5", stiffness="10", armature=".01",
             limited="true", solimplimit="0 0.99 0.01")
    fr = _sub(d, "default", class_="free")
    _sub(fr, "joint", limited="false", damping="0", armature="0", stiffness="0")
    for cls in ("growth_site", "torso_growth_site", "mirror_growth_site", "btm_pos_site",
                "box_face_site"):
        _sub(_sub(d, "default", class_=cls), "site", size="1e-6 1e-6 1e-6")
    _sub(_sub(d, "default", class_="imu_vel"), "site", type="box", size="0.05", rgba="1 0 0 1")
    _sub(_sub(d, "default", class_="touch_site"), "site", group="3", rgba="0 0 1 .3")
    if minimal:
        _sub(d, "geom", type="capsule", condim="3", friction="0.7 0.1 0.1")
    else:
        d.append(ET.Comment(" geoms "))
        _sub(d, "geom", type="capsule", condim="3", friction="0.7 0.1 0.1", material="self")


def _limb_body(parent_elem: ET.Element, state: RobotState, limb: Limb, space: DesignSpace) -> None:
    g = limb_geom(state, limb, space)
    k = limb.idx
    body = _sub(parent_elem, "body", name=f"limb/{k}", pos=vec(g.pos))
    for hg in limb.hinges:
        attrs = dict(
            name=f"limb{hg.axis}/{k}", type="hinge", class_="normal_joint",
            range=vec(hg.range), pos=vec(g.hinge), axis=vec(hinge_axis(g.end, hg.axis)),
        )
        if hg.armature is not None:
            attrs["armature"] = num(hg.armature)
        if hg.damping is not None:
            attrs["damping"] = num(hg.damping)
        _sub(body, "joint", **attrs)
    density = state.limb_density if limb.density is None else limb.density
    fromto = vec((0.0, 0.0, 0.0) + g.end)
    _sub(body, "geom", name=f"limb/{k}", type="capsule", fromto=fromto, size=num(limb.radius),
         density=num(density))
    _sub(body, "site", name=f"limb/mid/{k}", class_=limb.site_class, pos=vec(g.mid))
    _sub(body, "site", name=f"limb/btm/{k}", class_=limb.site_class, pos=vec(g.end))
    _sub(body, "site", name=f"limb/btm_pos/{k}", class_="btm_pos_site", pos=vec(g.tip))
    _sub(body, "site", name=f"limb/touch/{k}", class_="touch_site",
         size=num(round(limb.radius + 0.01, 6)), fromto=fromto, type="capsule")
    for c in state.child_list(f"limb/{k}"):
        _limb_body(body, state, state.limbs[c], space)


def _torso(parent_elem: ET.Element, state: RobotState, space: DesignSpace) -> None:
    R = state.torso_radius
    body = _sub(parent_elem, "body", name=TORSO, pos=vec((0, 0, state.torso_z)))
    _sub(body, "joint", name="root", type="free", class_="free")
    _sub(body, "site", name="root", class_="imu_vel")
    _sub(body, "geom", name=TORSO, type="sphere", size=num(R), condim=num(space.torso_condim),
         density=num(state.torso_density))
    _sub(body, "camera", name="side", pos="0 -7 2", xyaxes="1 0 0 0 1 2", mode="trackcom")
    _sub(body, "site", name=TORSO, class_="growth_site", pos="0 0 0")
    _sub(body, "site", name="torso/btm_pos/0", class_="btm_pos_site", pos=vec((0, 0, -R)))
    _sub(body, "site", name="torso/touch/0", class_="touch_site", size=num(round(R + 0.01, 6)))
    if state.torso_mode == "vertical":
        _sub(body, "site", name="torso/vertical/0", class_="torso_growth_site", pos=vec((0, 0, -R)))
    else:
        _sub(body, "site", name="torso/horizontal_y/0", class_="torso_growth_site",
             pos=vec((-R, 0, 0)))
    for c in state.child_list(TORSO):
        _limb_body(body, state, state.limbs[c], space)


def compute_excludes(state: RobotState, space: DesignSpace = DEFAULT) -> list[tuple[str, str]]:
    """The contact excludes: every distinct geom pair in contact at rest with ``filterparent`` enabled."""
    _, pairs = rest_contacts(state, filterparent=True, space=space)
    return list(pairs)


def robot_xml(
    state: RobotState,
    *,
    space: DesignSpace = DEFAULT,
    minimal: bool = False,
    filterparent: bool = False,
    excludes: Iterable[tuple[str, str]] | None = None,
    floor: bool = False,
) -> str:
    """The robot's MJCF text. ``minimal`` drops everything but the kinematic tree (used for the
    rest-pose checks: compiles several times faster). ``excludes=None`` computes them (:func:`compute_excludes`).
    ``floor`` adds a floor plane at z = 0 (for standing checks and pictures; robot files have
    none)."""
    root = ET.Element("mujoco", model="unimal")
    _sub(root, "compiler", angle="degree")
    if not minimal:
        _sub(root, "size", njmax="2000", nconmax="500")
    opt = _sub(root, "option", timestep=f"{space.timestep:g}")
    _sub(opt, "flag", filterparent="enable" if filterparent else "disable")
    _defaults(root, space, minimal)
    wb = _sub(root, "worldbody")
    if not minimal:
        _sub(wb, "light", diffuse="1 1 1", directional="true", pos="0 0 8", dir="0 0 -1",
             specular=".1 .1 .1")
    if floor:
        _sub(wb, "geom", name="floor", type="plane", pos="0 0 0", size="50 50 1",
             condim="3", friction="0.7 0.1 0.1", **({} if minimal else {"material": "grid"}))
    elif not minimal:
        wb.append(ET.Comment(" no floor: z = 0 is the floor level the robot stands on "))
    _torso(wb, state, space)
    if minimal:
        return ET.tostring(root, encoding="unicode")

    order = state.body_order()
    act = _sub(root, "actuator")
    for k in order:
        for hg in state.limbs[k].hinges:
            j = f"limb{hg.axis}/{k}"
            _sub(act, "motor", joint=j, gear=num(hg.gear), name=j)
    sens = _sub(root, "sensor")
    _sub(sens, "accelerometer", name="torso_accel", site="root")
    _sub(sens, "gyro", name="torso_gyro", site="root")
    _sub(sens, "velocimeter", name="torso_vel", site="root")
    _sub(sens, "subtreeangmom", name="unimal_am", body=TORSO)
    _sub(sens, "touch", name=TORSO, site="torso/touch/0")
    for k in order:
        _sub(sens, "touch", name=f"limb/{k}", site=f"limb/touch/{k}")
    root.append(ET.Comment(" height-field assets (none) "))
    _sub(root, "asset")
    root.append(ET.Comment(" self-contacts excluded: limbs touching at rest "))
    con = _sub(root, "contact")
    if excludes is None:
        excludes = compute_excludes(state, space)
    for a, b in excludes:
        _sub(con, "exclude", name=f"{a}:{b}", body1=a, body2=b)
    mats = _sub(root, "asset")
    _sub(mats, "material", name="grid", texture="grid", texrepeat="1 1", texuniform="true",
         reflectance="0")
    _sub(mats, "material", name="self", rgba=".7 .5 .3 1")
    tex = _sub(root, "asset")
    _sub(tex, "texture", name="grid", type="2d", builtin="checker", rgb1=".1 .2 .3",
         rgb2=".2 .3 .4", width="300", height="300", mark="edge", markrgb=".2 .3 .4")
    _sub(tex, "texture", name="skybox", type="skybox", builtin="gradient", rgb1=".4 .6 .8",
         rgb2="0 0 0", width="64", height="64")
    vis = _sub(root, "visual")
    _sub(vis, "headlight", ambient=".4 .4 .4", diffuse=".8 .8 .8", specular="0.1 0.1 0.1")
    _sub(vis, "map", znear=".01")
    _sub(vis, "quality", shadowsize="2048")
    ET.indent(root, space="  ")
    body = ET.tostring(root, encoding="unicode").replace(" />", "/>")
    return "<?xml version='1.0' encoding='UTF-8'?>\n" + body + "\n"


# ---------------------------------------------------------------------------------------------
# Validity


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
    """Validity on the rest pose: COM y exactly 0.0 and every contact (filterparent disabled, no
    exclusions, no floor) between an allowed geom pair (default: ``state.contact_pairs``)."""
    allowed_set = set(state.contact_pairs if allowed is None else (tuple(sorted(p)) for p in allowed))
    com, contacts = rest_contacts(state, filterparent=False, space=space)
    bad = tuple(p for p in contacts if p not in allowed_set)
    return Validity(ok=(com[1] == 0.0 and not bad), com_y=com[1], bad_contacts=bad, contacts=contacts)


# ---------------------------------------------------------------------------------------------
# design-space validation


def design_space_problems(
    state: RobotState, *, strict: bool = True, space: DesignSpace = DEFAULT
) -> list[str]:
    """Every way ``state`` leaves the design space (empty list: valid).

    Always checked: at most ``max_limbs`` limbs; every limb has 1-2 hinges named by its axis
    type (x, y or x then y; hinges are the only joint type); joint ranges contain 0 and are
    increasing; limb groups are lone limbs or pairs; the tree is consistent; orientations lie on
    the design-space grid with the limb pointing into the lower hemisphere; bilateral symmetry
    (COM y exactly 0) and no self-intersection at rest outside the allowed pairs. With
    ``strict`` also: heights, radii, densities, gears and joint ranges take design-space values
    and the torso stands at the head height. Variants relax this: one that keeps the geometry
    keeps its robot's start height, which in the benchmark's files follows their own tip
    markers (:mod:`unimals.reader`).
    """
    p: list[str] = []
    if state.num_limbs > space.max_limbs:
        p.append(f"{state.num_limbs} limbs, more than the maximum of {space.max_limbs}")
    seen = set()
    for g in state.limb_list:
        if len(g) not in (1, 2):
            p.append(f"limb group {g} has {len(g)} limbs (1 or 2 allowed)")
        seen.update(g)
    if seen != set(state.limbs):
        p.append("limb_list does not match the limbs of the robot")
    attached = set(state.body_order())
    if attached != set(state.limbs):
        p.append("some limbs are not attached to the tree")
    heights = space.limb_height_values
    for k, limb in state.limbs.items():
        if limb.joint_axis not in space.joint_axis:
            p.append(
                f"limb/{k} has joint axis type {limb.joint_axis!r}; only hinges about x, y or "
                f"both ({', '.join(space.joint_axis)}) are allowed"
            )
        letters = "".join(h.axis for h in limb.hinges)
        if letters != limb.joint_axis:
            p.append(f"limb/{k} hinges {letters!r} do not match its axis type {limb.joint_axis!r}")
        for hg in limb.hinges:
            lo, hi = hg.range
            if not (lo <= 0 <= hi and lo < hi):
                p.append(f"limb{hg.axis}/{k} range {hg.range} must be increasing and contain 0")
            if strict and tuple(hg.range) not in space.joint_angle_list:
                p.append(f"limb{hg.axis}/{k} range {tuple(hg.range)} is not in the joint-angle list")
            if strict and hg.gear not in space.gear_values:
                p.append(f"limb{hg.axis}/{k} gear {hg.gear} is not one of {space.gear_values}")
            if not hg.gear > 0:
                p.append(f"limb{hg.axis}/{k} gear {hg.gear} must be positive")
            if strict and (hg.armature is not None or hg.damping is not None):
                p.append(f"limb{hg.axis}/{k} overrides the normal_joint armature/damping")
        if limb.theta not in space.theta_deg or limb.phi not in space.phi_deg:
            p.append(f"limb/{k} orientation (theta {limb.theta}, phi {limb.phi}) is off the grid")
        if not limb.radius > 0 or not limb.h > 0:
            p.append(f"limb/{k} has radius {limb.radius} and height {limb.h}; both must be > 0")
        if strict:
            if not any(abs(limb.h - v) < 1e-9 for v in heights):
                p.append(f"limb/{k} height {limb.h} is not one of {heights}")
            if limb.radius != space.limb_radius:
                p.append(f"limb/{k} radius {limb.radius} is not {space.limb_radius}")
            if limb.density is not None:
                p.append(f"limb/{k} has its own density (all limbs share the limb density)")
    if strict:
        if state.limb_density not in space.limb_density_values:
            p.append(f"limb density {state.limb_density} is not in {space.limb_density_values}")
        if state.torso_density not in space.torso_density_values:
            p.append(f"torso density {state.torso_density} is not in {space.torso_density_values}")
        if state.torso_radius != space.torso_radius:
            p.append(f"torso radius {state.torso_radius} is not {space.torso_radius}")
    if p:  # the MuJoCo checks need a consistent tree
        return p
    v = check_validity(state, base_contact_pairs(state) | state.contact_pairs, space)
    if not v.ok:
        p.append(v.reason)
    z = head_height(state, space)
    if strict and abs(state.torso_z - z) > 1e-9:
        p.append(f"torso z {state.torso_z} is not the head height {z} of the design space")
    return p


def validate(state: RobotState, name: str = "unimal", *, strict: bool = True,
             space: DesignSpace = DEFAULT) -> None:
    problems = design_space_problems(state, strict=strict, space=space)
    if problems:
        raise DesignSpaceError(name, problems)


def check_mjcf_file(xml_path: str | os.PathLike, space: DesignSpace = DEFAULT) -> list[str]:
    """Design-space problems of a written MJCF file, read back through MuJoCo: limb count, joint
    types (free root + hinges only), one motor per hinge in hinge order, COM y exactly 0."""
    p: list[str] = []
    model = mujoco.MjModel.from_xml_path(str(xml_path))
    nlimbs = model.nbody - 2  # world and torso
    if nlimbs > space.max_limbs:
        p.append(f"{nlimbs} limbs, more than the maximum of {space.max_limbs}")
    for j in range(model.njnt):
        t = model.jnt_type[j]
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        if j == 0 and t != mujoco.mjtJoint.mjJNT_FREE:
            p.append("the first joint is not the free root joint")
        if j > 0 and t != mujoco.mjtJoint.mjJNT_HINGE:
            p.append(f"joint {name!r} is not a hinge")
    if model.nu != model.njnt - 1 or any(model.actuator_trnid[i, 0] != i + 1 for i in range(model.nu)):
        p.append("motors are not one per hinge in hinge order")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    if data.subtree_com[1][1] != 0.0:
        p.append(f"centre of mass y = {data.subtree_com[1][1]!r} (not bilaterally symmetric)")
    return p


# ---------------------------------------------------------------------------------------------
# files


def metadata(state: RobotState, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Benchmark keys first (``symmetric_limbs``, ``dof``, ``num_limbs``), then ``extra``, then
    the full generator state under ``unimal_state`` (used to reload and vary the robot)."""
    out: dict[str, Any] = {
        "symmetric_limbs": state.symmetric_limbs(),
        "dof": state.dof,
        "num_limbs": state.num_limbs,
    }
    if extra:
        out.update(extra)
    out["unimal_state"] = state.to_dict()
    return out


def save_robot(
    state: RobotState,
    out_dir: str | os.PathLike,
    name: str,
    *,
    extra: dict[str, Any] | None = None,
    strict: bool = True,
    space: DesignSpace = DEFAULT,
    excludes: Iterable[tuple[str, str]] | None = None,
) -> tuple[Path, Path]:
    """Validates, finalises and writes ``out_dir/xml/NAME.xml`` and ``out_dir/metadata/NAME.json``.
    Raises :class:`DesignSpaceError` for a robot outside the design space (nothing is written).
    ``excludes``: the self-contact excludes to write (default: computed at rest)."""
    validate(state, name, strict=strict, space=space)
    text = robot_xml(state, space=space, excludes=excludes)
    out = Path(out_dir)
    (out / "xml").mkdir(parents=True, exist_ok=True)
    (out / "metadata").mkdir(parents=True, exist_ok=True)
    xml_path = out / "xml" / f"{name}.xml"
    json_path = out / "metadata" / f"{name}.json"
    xml_path.write_text(text)
    json_path.write_text(json.dumps(metadata(state, extra), indent=2) + "\n")
    return xml_path, json_path


def load_state(json_path: str | os.PathLike) -> RobotState:
    """The generator state saved by :func:`save_robot` in a metadata file."""
    d = json.loads(Path(json_path).read_text())
    if "unimal_state" not in d:
        raise ValueError(
            f"{json_path}: no 'unimal_state' (only robots written by unimals.writer carry the "
            "generator state needed to re-derive them)"
        )
    return RobotState.from_dict(d["unimal_state"])


__all__ = [
    "DesignSpaceError", "GROWTH", "MIRROR", "robot_xml", "save_robot", "validate",
    "design_space_problems", "check_mjcf_file", "compute_excludes", "metadata", "load_state",
    "hinge_axis",
]
