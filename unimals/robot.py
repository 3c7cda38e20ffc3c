"""Loading MetaMorph-format UNIMAL robots into a typed, immutable limb tree.

A robot folder holds ``xml/NAME.xml`` (a complete MJCF document) and ``metadata/NAME.json``
(``dof``, ``num_limbs``, ``symmetric_limbs``). The tree is read from the XML in document order,
which is the order MuJoCo numbers bodies (depth-first pre-order), and every number is taken from
MuJoCo's own compile of the file, so defaults classes, ``fromto`` capsules and degree angles are
resolved exactly as the simulator resolves them.

Every problem with the input raises :class:`RobotError` naming the file and the problem.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Iterable

import mujoco

MAX_LIMBS = 12  # tokens, torso included (MetaMorph's value for the unimals_100 train split)
METADATA_KEYS = ("num_limbs", "dof")  # what a robot's metadata/NAME.json must hold (checked against the XML)
# The robots shipped with the package (made by its generator): the trainer's default folder.
BUNDLED_TRAIN = Path(__file__).resolve().parent / "data" / "train"
MAX_JOINTS_PER_LIMB = 2
TORSO = "torso/0"
_JOINT_NAME = re.compile(r"^limb([xy])/(\d+)$")

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class RobotError(ValueError):
    """A robot file that mmjax cannot use; the message names the file and the problem."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


@dataclasses.dataclass(frozen=True)
class Joint:
    """One hinge of a limb, in the limb body's frame; angles in radians."""

    name: str
    axis_letter: str  # "x" or "y": which token joint block it fills (from the name limbx/limby)
    axis: Vec3
    pos: Vec3
    range: tuple[float, float]
    gear: float
    damping: float
    stiffness: float
    springref: float
    armature: float
    frictionloss: float
    solref_limit: tuple[float, float]
    solimp_limit: tuple[float, float, float, float, float]
    margin: float


@dataclasses.dataclass(frozen=True)
class Limb:
    """One agent body (the torso is limb 0) with its single geom and its hinges."""

    name: str
    parent: int  # index of the parent limb, -1 for the torso
    pos: Vec3  # body frame origin in the parent frame (torso: in the world)
    quat: Quat
    mass: float
    inertia: Vec3  # principal moments
    ipos: Vec3  # centre of mass in the body frame
    iquat: Quat  # principal-axes frame in the body frame
    geom_type: str  # "sphere" (torso) or "capsule"
    geom_size: Vec3
    geom_pos: Vec3
    geom_quat: Quat
    geom_friction: Vec3
    joints: tuple[Joint, ...]


@dataclasses.dataclass(frozen=True)
class Robot:
    """A UNIMAL robot: limbs in depth-first (token) order, contact exclusions, and its source."""

    name: str
    path: str
    limbs: tuple[Limb, ...]
    exclusions: tuple[tuple[int, int], ...]  # limb index pairs from <contact><exclude>
    xml: str  # the source document, for building the native MuJoCo model
    metadata: tuple[tuple[str, object], ...] = ()

    @property
    def num_limbs(self) -> int:
        """Bodies excluding the torso (the metadata's ``num_limbs``)."""
        return len(self.limbs) - 1

    @property
    def joints(self) -> tuple[Joint, ...]:
        return tuple(j for limb in self.limbs for j in limb.joints)

    @property
    def dof(self) -> int:
        return len(self.joints)

    @property
    def torso_height(self) -> float:
        """Torso z in the XML (the floor is z = 0 in a robot file)."""
        return self.limbs[0].pos[2]

    def children(self, i: int) -> tuple[int, ...]:
        return tuple(k for k, limb in enumerate(self.limbs) if limb.parent == i)

    def self_collision_pairs(self, keep_exclusions: bool = True) -> tuple[tuple[int, int], ...]:
        """Limb pairs that can touch in training: all pairs except parent-child (MuJoCo's
        ``filterparent``, which the original training environments enable) and, unless
        ``keep_exclusions`` is False (the reference's behaviour), the file's exclusions."""
        excluded = set(self.exclusions) if keep_exclusions else set()
        pairs = []
        for a in range(len(self.limbs)):
            for b in range(a + 1, len(self.limbs)):
                if self.limbs[b].parent == a or self.limbs[a].parent == b:
                    continue
                if (a, b) in excluded:
                    continue
                pairs.append((a, b))
        return tuple(pairs)


def _tuple(x: Iterable[float]) -> tuple[float, ...]:
    return tuple(float(v) for v in x)


def _parse_tree(path: Path, root: ET.Element):
    """Agent bodies in document order with parents, plus motor and exclusion elements."""
    worldbody = root.find("worldbody")
    if worldbody is None:
        raise RobotError(path, "no <worldbody> element")
    torso = [b for b in worldbody.iter("body") if b.get("name") == TORSO]
    if not torso:
        raise RobotError(path, f"no body named '{TORSO}'")
    bodies: list[tuple[ET.Element, int]] = []

    def visit(elem: ET.Element, parent: int):
        name = elem.get("name", "")
        if not (name.startswith("torso") or name.startswith("limb")):
            raise RobotError(path, f"body '{name}' is not a torso or limb body")
        index = len(bodies)
        bodies.append((elem, parent))
        for child in elem.findall("body"):
            visit(child, index)

    visit(torso[0], -1)
    return bodies


def load_robot(
    xml_path: str | os.PathLike,
    metadata_path: str | os.PathLike | None = None,
    *,
    max_limbs: int = MAX_LIMBS,
) -> Robot:
    """Reads one MetaMorph-format robot. ``metadata_path`` defaults to the benchmark layout
    (``../metadata/NAME.json`` next to ``xml/``) when that file exists."""
    path = Path(xml_path)
    try:
        text = path.read_text()
    except OSError as e:
        raise RobotError(path, f"cannot read file ({e.strerror})") from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise RobotError(path, f"unparsable XML ({e})") from None
    if root.tag != "mujoco":
        raise RobotError(path, f"root element is <{root.tag}>, expected <mujoco>")

    tree = _parse_tree(path, root)
    if len(tree) < 2:
        raise RobotError(path, f"no limbs: '{TORSO}' alone has no joint or motor to control")
    if len(tree) > max_limbs:
        raise RobotError(
            path, f"{len(tree)} limbs (torso included) exceed MAX_LIMBS = {max_limbs}"
        )

    # Structure checks that give clearer messages than MuJoCo's compiler would.
    joint_elems: dict[str, int] = {}
    for index, (elem, _) in enumerate(tree):
        name = elem.get("name")
        joints = elem.findall("joint")
        geoms = elem.findall("geom")
        if len(geoms) != 1:
            raise RobotError(path, f"body '{name}' has {len(geoms)} geoms, expected exactly 1")
        if index == 0:
            if not joints or joints[0].get("type") != "free":
                raise RobotError(path, f"'{TORSO}' must start with a free joint")
            if len(joints) > 1:
                raise RobotError(path, f"'{TORSO}' has joints besides its free joint")
            continue
        if not joints:
            raise RobotError(path, f"limb '{name}' has no joint")
        if len(joints) > MAX_JOINTS_PER_LIMB:
            raise RobotError(
                path, f"limb '{name}' has {len(joints)} joints, at most {MAX_JOINTS_PER_LIMB}"
            )
        letters = []
        for j in joints:
            jname = j.get("name", "")
            match = _JOINT_NAME.match(jname)
            if not match:
                raise RobotError(path, f"joint '{jname}' of '{name}' is not named limbx/K or limby/K")
            letters.append(match.group(1))
            joint_elems[jname] = index
        if letters not in (["x"], ["y"], ["x", "y"]):
            raise RobotError(path, f"limb '{name}' has joints {letters}; expected x, y, or x then y")

    motors = []
    actuator = root.find("actuator")
    if actuator is not None:
        for m in actuator:
            if m.tag != "motor":
                raise RobotError(path, f"actuator <{m.tag}> is not a motor")
            jname = m.get("joint")
            if not jname:
                raise RobotError(path, f"motor '{m.get('name', '?')}' has no joint")
            if jname not in joint_elems:
                raise RobotError(path, f"motor '{m.get('name', '?')}' drives unknown joint '{jname}'")
            motors.append(jname)
    for jname in joint_elems:
        if motors.count(jname) != 1:
            raise RobotError(path, f"joint '{jname}' has {motors.count(jname)} motors, expected 1")

    try:
        model = mujoco.MjModel.from_xml_string(text)
    except Exception as e:  # MuJoCo raises ValueError with its compiler message
        raise RobotError(path, f"MuJoCo cannot compile it: {e}") from None

    def bid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)

    limbs = []
    for index, (elem, parent) in enumerate(tree):
        name = elem.get("name")
        b = bid(name)
        g = int(model.body_geomadr[b])
        gtype = mujoco.mjtGeom(model.geom_type[g]).name.removeprefix("mjGEOM_").lower()
        if index == 0 and gtype != "sphere":
            raise RobotError(path, f"'{TORSO}' geom is a {gtype}, expected a sphere")
        if index > 0 and gtype != "capsule":
            raise RobotError(path, f"limb '{name}' geom is a {gtype}, expected a capsule")
        joints = []
        for jadr in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
            if model.jnt_type[jadr] == mujoco.mjtJoint.mjJNT_FREE:
                continue
            if model.jnt_type[jadr] != mujoco.mjtJoint.mjJNT_HINGE:
                jn = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, jadr)
                raise RobotError(path, f"joint '{jn}' of '{name}' is not a hinge")
            jname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, jadr)
            if not model.jnt_limited[jadr]:
                raise RobotError(path, f"joint '{jname}' has no range (limited must be true)")
            dof = model.jnt_dofadr[jadr]
            act = [a for a in range(model.nu) if model.actuator_trnid[a, 0] == jadr]
            joints.append(
                Joint(
                    name=jname,
                    axis_letter=_JOINT_NAME.match(jname).group(1),
                    axis=_tuple(model.jnt_axis[jadr]),
                    pos=_tuple(model.jnt_pos[jadr]),
                    range=_tuple(model.jnt_range[jadr]),
                    gear=float(model.actuator_gear[act[0], 0]),
                    damping=float(model.dof_damping[dof]),
                    stiffness=float(model.jnt_stiffness[jadr]),
                    springref=float(model.qpos_spring[model.jnt_qposadr[jadr]]),
                    armature=float(model.dof_armature[dof]),
                    frictionloss=float(model.dof_frictionloss[dof]),
                    solref_limit=_tuple(model.jnt_solref[jadr]),
                    solimp_limit=_tuple(model.jnt_solimp[jadr]),
                    margin=float(model.jnt_margin[jadr]),
                )
            )
        limbs.append(
            Limb(
                name=name,
                parent=parent,
                pos=_tuple(model.body_pos[b]),
                quat=_tuple(model.body_quat[b]),
                mass=float(model.body_mass[b]),
                inertia=_tuple(model.body_inertia[b]),
                ipos=_tuple(model.body_ipos[b]),
                iquat=_tuple(model.body_iquat[b]),
                geom_type=gtype,
                geom_size=_tuple(model.geom_size[g]),
                geom_pos=_tuple(model.geom_pos[g]),
                geom_quat=_tuple(model.geom_quat[g]),
                geom_friction=_tuple(model.geom_friction[g]),
                joints=tuple(joints),
            )
        )

    names = {limb.name: i for i, limb in enumerate(limbs)}
    exclusions = []
    contact = root.find("contact")
    if contact is not None:
        for ex in contact.findall("exclude"):
            b1, b2 = ex.get("body1"), ex.get("body2")
            if b1 not in names or b2 not in names:
                raise RobotError(path, f"contact exclude '{ex.get('name', '?')}' names an unknown body")
            exclusions.append(tuple(sorted((names[b1], names[b2]))))

    metadata: dict = {}
    if metadata_path is None:
        guess = path.parent.parent / "metadata" / (path.stem + ".json")
        metadata_path = guess if guess.exists() else None
    if metadata_path is not None:
        try:
            metadata = json.loads(Path(metadata_path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise RobotError(metadata_path, f"unreadable metadata ({e})") from None
        robot_dof = sum(len(limb.joints) for limb in limbs)
        if not isinstance(metadata, dict):
            raise RobotError(metadata_path, "metadata is not a JSON object")
        missing = [key for key in METADATA_KEYS if key not in metadata]
        if missing:
            raise RobotError(metadata_path, f"metadata lacks {', '.join(missing)} (the robot's limb and hinge counts)")
        for key, value in (("num_limbs", len(limbs) - 1), ("dof", robot_dof)):
            if not isinstance(metadata[key], int) or metadata[key] != value:
                raise RobotError(
                    path, f"metadata says {key} = {metadata[key]!r} but the XML has {value}"
                )

    return Robot(
        name=path.stem,
        path=str(path),
        limbs=tuple(limbs),
        exclusions=tuple(sorted(set(exclusions))),
        xml=text,
        metadata=tuple(sorted((k, json.dumps(v)) for k, v in metadata.items())),
    )


def robot_files(folder: str | os.PathLike) -> list[Path]:
    """The XML files of a robot folder: ``folder/xml/*.xml`` (benchmark layout) or
    ``folder/*.xml``, sorted by name so robot indices do not depend on the file system."""
    folder = Path(folder)
    if not folder.is_dir():
        raise RobotError(folder, "robot folder does not exist")
    xml_dir = folder / "xml" if (folder / "xml").is_dir() else folder
    files = sorted(xml_dir.glob("*.xml"))
    if not files:
        raise RobotError(folder, "no robot XML files found (expected xml/NAME.xml)")
    return files


def load_robot_dir(
    folder: str | os.PathLike, *, limit: int | None = None, max_limbs: int = MAX_LIMBS
) -> list[Robot]:
    """Reads every robot of a folder (sorted by name; the first ``limit`` if given)."""
    files = robot_files(folder)
    if limit is not None:
        files = files[:limit]
    return [load_robot(f, max_limbs=max_limbs) for f in files]


def with_old_capsule_inertia(robot: Robot) -> Robot:
    """``robot`` with the capsule inertia of MuJoCo before 2.1.1, the one the original method
    trained with (MuJoCo 2.0). Those versions gave a capsule whose mass and inertia come from its
    geom those of a cylinder of the same radius and density (or the geom's own ``mass``), as
    long as the capsule's middle section plus one radius; later versions give the capsule's own,
    which weighs more. Each capsule limb without an ``<inertial>`` of its own gets that
    cylinder's as an explicit ``<inertial>`` in the XML (so the native model and the template
    agree), and its limb records the values MuJoCo compiles from it. The torso's sphere is the
    same in every version."""
    root = ET.fromstring(robot.xml)
    compiler = root.find("compiler")
    mode = "auto" if compiler is None else compiler.get("inertiafromgeom", "auto")
    if mode == "false":
        return robot  # no inertia comes from the geoms
    if mode == "true":  # the geoms' inertia replaces any inertial: make the ones written below count
        compiler.set("inertiafromgeom", "auto")
    bodies = {b.get("name"): b for b in root.find("worldbody").iter("body")}
    changed = []
    for limb in robot.limbs:
        body = bodies[limb.name]
        own = body.find("inertial")
        if limb.geom_type != "capsule" or (own is not None and mode == "auto"):
            continue  # a sphere, or an inertia the XML gives itself
        if own is not None:
            body.remove(own)
        r, half = limb.geom_size[0], limb.geom_size[1]
        mass = limb.mass  # a geom's own mass stays; from a density, the shorter solid weighs less
        if body.find("geom").get("mass") is None:
            mass *= (2 * half + r) / (2 * half + 4 * r / 3)
        axial, transverse = mass * r**2 / 2, mass * (3 * r**2 + (2 * half + r) ** 2) / 12
        inertial = ET.Element("inertial", pos=" ".join(map(repr, limb.geom_pos)),
                              quat=" ".join(map(repr, limb.geom_quat)), mass=repr(mass),
                              diaginertia=f"{transverse!r} {transverse!r} {axial!r}")
        body.insert(0, inertial)
        changed.append(limb.name)
    xml = ET.tostring(root, encoding="unicode")
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except Exception as e:
        raise RobotError(robot.path, f"MuJoCo cannot compile it with the old capsule inertia: {e}") from None

    def compiled(limb: Limb) -> Limb:
        if limb.name not in changed:
            return limb
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, limb.name)
        return dataclasses.replace(limb, mass=float(model.body_mass[b]), inertia=_tuple(model.body_inertia[b]),
                                   ipos=_tuple(model.body_ipos[b]), iquat=_tuple(model.body_iquat[b]))

    return dataclasses.replace(robot, limbs=tuple(compiled(limb) for limb in robot.limbs), xml=xml)


def native_mjcf(robot: Robot, *, ground_z: float = 0.0, keep_exclusions: bool = True) -> str:
    """The robot's own MJCF as MetaMorph trains it: a floor plane at ``ground_z`` (the torso is
    raised by the same amount), ``filterparent`` enabled, and the contact exclusions kept or
    dropped (the reference drops them). Used as the ground truth for the padded template."""
    root = ET.fromstring(robot.xml)
    option = root.find("option")
    if option is None:
        option = ET.SubElement(root, "option")
    flag = option.find("flag")
    if flag is None:
        flag = ET.SubElement(option, "flag")
    flag.set("filterparent", "enable")
    worldbody = root.find("worldbody")
    floor = ET.Element(
        "geom",
        name="floor",
        type="plane",
        pos=f"0 0 {ground_z!r}",
        size="100 100 1",
        condim="3",
        friction="0.7 0.1 0.1",
    )
    worldbody.insert(0, floor)
    torso = [b for b in worldbody.iter("body") if b.get("name") == TORSO][0]
    x, y, z = robot.limbs[0].pos
    torso.set("pos", f"{x!r} {y!r} {z + ground_z!r}")
    if not keep_exclusions:
        for contact in root.findall("contact"):
            for ex in contact.findall("exclude"):
                contact.remove(ex)
    return ET.tostring(root, encoding="unicode")
