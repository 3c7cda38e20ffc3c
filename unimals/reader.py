"""Reads a MetaMorph-format robot file back into the generator's state: the writer's inverse.

Robots written by :mod:`unimals.writer` carry their :class:`~unimals.state.RobotState` in the
metadata (``unimal_state``); robot files from elsewhere (the UNIMAL benchmark's, written by the
original generator) carry only ``dof``, ``num_limbs`` and ``symmetric_limbs``. For those the state
is recovered from the XML: every limb's length and orientation is the design-space choice whose
rounded geometry reproduces its capsule exactly, its attach site the parent site that
reproduces its body position, hinges, ranges, gears and densities are read as written, and
mirrored groups come from ``symmetric_limbs``.

A recovered state is only as good as its round trip, so :func:`roundtrip_problems` writes the
state again (with the file's own self-contact excludes) and compares MuJoCo's compile of both
files: every body, geom, site, joint and motor number, masses, inertias and excludes. One thing
is left out: the ``btm_pos`` tip-marker sites, which the original places inconsistently (at the
capsule's end for some limbs, a radius beyond it for others); they have no mass, touch nothing
and are read by nothing here, and the writer puts them a radius beyond the end. Variants are
made only of robots whose round trip is exact: then a variant differs from its robot in what
the variant changes and nothing else.

    python -m unimals.reader DIR      # the round trip of every robot of a folder
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from unimals.design_space import DEFAULT, DesignSpace, sph_sym
from unimals.state import (
    GROWTH,
    TORSO,
    Hinge,
    Limb,
    RobotState,
    base_contact_pairs,
    limb_geom,
    limb_index,
    link_mirror_sites,
)
from unimals.writer import load_state, robot_xml

# MjModel fields compared by the round trip: the kinematic tree, geometry, inertia, joints, motors.
_COMPARED = (
    "body_parentid", "body_pos", "body_quat", "body_ipos", "body_iquat", "body_mass", "body_inertia",
    "geom_type", "geom_size", "geom_pos", "geom_quat", "geom_friction", "geom_condim",
    "site_pos", "site_size",
    "jnt_type", "jnt_pos", "jnt_axis", "jnt_range", "jnt_stiffness",
    "dof_armature", "dof_damping",
    "actuator_trnid", "actuator_gear", "actuator_ctrlrange", "exclude_signature",
)


class ReadError(ValueError):
    """A robot file whose state cannot be recovered; the message names the file and the limb."""


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split())


def _number(text: str) -> float | int:
    """An attribute as written: integers stay integers (so the writer writes them back alike)."""
    v = float(text)
    return int(v) if v.is_integer() and "." not in text and "e" not in text.lower() else v


def _match_orientation(end: tuple[float, ...], radius: float, space: DesignSpace):
    """The (h, theta, phi) of the design space whose rounded capsule end is ``end``."""
    found = [(h, t, p) for h in space.limb_height_values for t in space.theta_deg for p in space.phi_deg
             if sph_sym(radius + h, t, p, space.decimals) == end]
    # Straight down (phi 180) is the same point for every theta: the writer's frame ignores it.
    return found[0] if found and len({(h, p) for h, _, p in found}) == 1 else None


def state_from_mjcf(xml_path: str | os.PathLike, metadata: dict | None = None,
                    space: DesignSpace = DEFAULT) -> RobotState:
    """The generator state of a MetaMorph-format robot file (see the module docstring).
    ``metadata``: the robot's metadata JSON (its ``symmetric_limbs`` give the mirrored groups)."""
    path = Path(xml_path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise ReadError(f"{path}: {e}") from None
    torso = root.find(f"./worldbody/body[@name='{TORSO}']")
    if torso is None:
        raise ReadError(f"{path}: no body {TORSO!r} in the worldbody")
    tgeom = torso.find(f"./geom[@name='{TORSO}']")
    if tgeom is None:
        raise ReadError(f"{path}: no geom {TORSO!r}")
    mode = "vertical" if torso.find("./site[@name='torso/vertical/0']") is not None else "horizontal_y"
    gears = {m.get("joint"): _number(m.get("gear", "1")) for m in root.iter("motor") if m.get("joint")}
    state = RobotState(torso_density=_number(tgeom.get("density", "1000")), limb_density=0,
                       torso_mode=mode, torso_radius=float(tgeom.get("size")),
                       torso_z=_floats(torso.get("pos", "0 0 0"))[2])
    densities: dict[int, float | int] = {}

    def visit(body: ET.Element, parent: str):
        for child in body.findall("./body"):
            name = child.get("name", "")
            k = limb_index(name) if name.startswith("limb/") else None
            if k is None:
                raise ReadError(f"{path}: body {name!r} is not a limb (limb/<i>)")
            geom = child.find(f"./geom[@name='{name}']")
            if geom is None or geom.get("fromto") is None:
                raise ReadError(f"{path}: limb {name!r} has no capsule geom with fromto")
            fromto = _floats(geom.get("fromto"))
            radius = float(geom.get("size"))
            if fromto[:3] != (0.0, 0.0, 0.0):
                raise ReadError(f"{path}: limb {name!r}: its capsule does not start at the body origin")
            orient = _match_orientation(fromto[3:], radius, space)
            if orient is None:
                raise ReadError(f"{path}: limb {name!r}: capsule end {fromto[3:]} is no design-space "
                                "length and orientation")
            h, theta, phi = orient
            hinges = []
            for j in child.findall("./joint"):
                jname = j.get("name", "")
                letter = jname[4:5] if jname.startswith("limb") else ""
                if letter not in ("x", "y"):
                    raise ReadError(f"{path}: joint {jname!r} is not limbx/<i> or limby/<i>")
                lo, hi = (_number(v) for v in j.get("range", "-120 120").split())
                if jname not in gears:
                    raise ReadError(f"{path}: joint {jname!r} has no motor")
                hinges.append(Hinge(axis=letter, range=(lo, hi), gear=gears[jname],
                                    armature=float(j.get("armature")) if j.get("armature") else None,
                                    damping=float(j.get("damping")) if j.get("damping") else None))
            mid = child.find(f"./site[@name='limb/mid/{k}']")
            limb = Limb(idx=k, parent=parent, site="", h=h, theta=theta, phi=phi,
                        joint_axis="".join(hg.axis for hg in hinges), hinges=hinges,
                        site_class=GROWTH if mid is None else mid.get("class", GROWTH), radius=radius)
            state.limbs[k] = limb
            pos = _floats(child.get("pos", "0 0 0"))
            sites = [TORSO] if parent == TORSO else [f"limb/mid/{limb_index(parent)}",
                                                       f"limb/btm/{limb_index(parent)}"]
            for s in sites:  # the original adds without rounding: compare up to float noise
                limb.site = s
                if np.allclose(limb_geom(state, limb, space).pos, pos, rtol=0, atol=1e-9):
                    break
            else:
                raise ReadError(f"{path}: limb {name!r}: its position {pos} is at none of {sites}")
            densities[k] = _number(geom.get("density", "1000"))
            state.children.setdefault(parent, []).append(k)
            visit(child, name)

    visit(torso, TORSO)
    values = list(densities.values())
    state.limb_density = max(set(values), key=values.count) if values else state.torso_density
    for k, d in densities.items():
        state.limbs[k].density = None if d == state.limb_density else d
    pairs = [sorted(p) for p in (metadata or {}).get("symmetric_limbs", [])]
    paired = {k for p in pairs for k in p}
    missing = paired - set(state.limbs)
    if missing:
        raise ReadError(f"{path}: symmetric_limbs names limbs {sorted(missing)} the file does not have")
    groups = [list(p) for p in pairs] + [[k] for k in state.limbs if k not in paired]
    state.limb_list = sorted(groups, key=min)
    for a, b in (g for g in state.limb_list if len(g) == 2):
        link_mirror_sites(state, a, b)
    state.contact_pairs = base_contact_pairs(state)
    state.limb_idx = max(state.limbs, default=-1) + 1
    return state


def robot_state(robot_dir: str | os.PathLike, name: str, space: DesignSpace = DEFAULT) -> RobotState:
    """The state of robot ``name`` of a folder: the saved generator state when the metadata
    has one, else the one recovered from its XML."""
    meta_path = Path(robot_dir) / "metadata" / f"{name}.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    if "unimal_state" in meta:
        return load_state(meta_path)
    return state_from_mjcf(Path(robot_dir) / "xml" / f"{name}.xml", meta, space)


def file_excludes(xml_path: str | os.PathLike) -> list[tuple[str, str]]:
    """The self-contact excludes (body pairs) of a robot file, in its order."""
    return [(e.get("body1"), e.get("body2")) for e in ET.parse(xml_path).getroot().iter("exclude")]


def roundtrip_problems(xml_path: str | os.PathLike, state: RobotState,
                       space: DesignSpace = DEFAULT) -> list[str]:
    """What differs between a robot file and the file the writer makes of ``state`` with the
    file's excludes (as a variant that keeps the geometry is written): every compared MjModel
    field, up to float noise (the tip markers ``btm_pos`` aside)."""
    original = Path(xml_path)
    text = robot_xml(state, space=space, excludes=file_excludes(original))
    a = mujoco.MjModel.from_xml_path(str(original))
    with tempfile.TemporaryDirectory() as tmp:  # from a file: MuJoCo resolves nothing else
        rewritten = Path(tmp) / original.name
        rewritten.write_text(text)
        b = mujoco.MjModel.from_xml_path(str(rewritten))
    return list(model_differences(a, b).values())


def model_differences(a: mujoco.MjModel, b: mujoco.MjModel) -> dict[str, str]:
    """{field: what differs} over the compared MjModel fields, up to float noise; the tip
    markers (``btm_pos`` sites) aside, see the module docstring."""
    markers = [i for i in range(a.nsite) if "/btm_pos/" in (mujoco.mj_id2name(a, mujoco.mjtObj.mjOBJ_SITE, i) or "")]
    out = {}
    for field in _COMPARED:
        x, y = np.asarray(getattr(a, field)), np.asarray(getattr(b, field))
        if field == "site_pos" and x.shape == y.shape:
            x, y = np.delete(x, markers, axis=0), np.delete(y, markers, axis=0)
        if x.shape != y.shape:
            out[field] = f"{field}: shape {x.shape} vs {y.shape}"
        elif not np.allclose(x, y, rtol=1e-6, atol=1e-9):
            i = np.unravel_index(np.argmax(np.abs(x - y)), x.shape)
            out[field] = f"{field}{list(i)}: {x[i]!r} in the file, {y[i]!r} rewritten"
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m unimals.reader", description=__doc__.split("\n")[0])
    ap.add_argument("robots", help="robot folder (xml/ + metadata/)")
    args = ap.parse_args(argv)
    files = sorted((Path(args.robots) / "xml").glob("*.xml"))
    if not files:
        print(f"error: no xml/*.xml under {args.robots}", file=sys.stderr)
        return 2
    bad = 0
    for f in files:
        try:
            problems = roundtrip_problems(f, robot_state(args.robots, f.stem))
        except ValueError as e:
            problems = [str(e)]
        if problems:
            bad += 1
            print(f"{f.stem}: " + "; ".join(problems))
    print(f"{len(files) - bad}/{len(files)} robots of {args.robots} round-trip exactly")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
