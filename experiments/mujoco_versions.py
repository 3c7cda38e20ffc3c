"""Do the robots' dynamics depend on the MuJoCo version? Native MuJoCo C of two versions on the
same robots, states and actions.

The original method was trained on MuJoCo 2.0; this project's physics is checked against the
MuJoCo it pins (4.x). This measures what changes between versions on the robots themselves, in
three steps, each a subcommand:

* ``export`` (this project's environment): every robot's native MJCF (its own XML with the
  floor, as the equivalence check builds it), the same with MuJoCo 2.0's capsule inertia
  (`unimals.robot.with_old_capsule_inertia`, explicit inertials), random valid states and
  random actions, written to OUT.
* ``measure`` (any Python with ``mujoco`` and ``numpy``, so an old MuJoCo can run it; it imports
  nothing of this project): per robot, the compiled model's inertial and joint parameters;
  ``qacc`` of ``mj_forward`` and the state after one control step (4 ``mj_step``) from each
  state; and the torso's path over 50 control steps of random actions from the rest pose. The
  model with MuJoCo 2.0's capsule inertia gives its masses and ``qacc`` beside. Written to
  OUT/mujoco-VERSION.npz.
* ``compare A B``: the differences, as a Markdown table, and what the old capsule inertia
  changes in B.

MuJoCo before 2.1.1 computed a capsule's mass and inertia (``inertiafromgeom``) as those of a
cylinder of the capsule's radius and of its middle section's length plus one radius (MuJoCo's
changelog, 2.1.1); from 2.1.1 on they are the capsule's own. The limbs of the robots are
capsules whose inertia comes from their geoms, so the original method's robots had other masses
and inertias than the same XML has now, whatever else the versions share (the env's
``--env.exact-capsule-inertia False`` gives the old ones).

    python experiments/mujoco_versions.py export --robots ../shared/unimals_100/train --out /tmp/mjv
    python experiments/mujoco_versions.py measure --out /tmp/mjv          # with this MuJoCo
    OLD/bin/python experiments/mujoco_versions.py measure --out /tmp/mjv  # with another one
    python experiments/mujoco_versions.py compare /tmp/mjv/mujoco-2.2.0.npz /tmp/mjv/mujoco-4.0.1.npz
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import mujoco
import numpy as np

FRAME_SKIP = 4
TORSO = "torso/0"
MODEL_FIELDS = ("body_mass", "body_inertia", "body_ipos", "dof_armature", "dof_damping", "jnt_stiffness",
                "actuator_gear", "geom_size", "geom_friction")
RANDOM_STEPS = 50


def export(robots_dir: str, out: Path, states: int, seed: int) -> None:
    """Writes OUT/xml/NAME.xml, OUT/xml_old/NAME.xml (MuJoCo 2.0's capsule inertia) and
    OUT/inputs.npz (per robot: qpos, qvel, ctrl of the states, and the random actions)."""
    # Imported here: ``measure`` must run where only mujoco and numpy are installed.
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from mmjax.equivalence import sample_states
    from unimals.robot import load_robot_dir, native_mjcf, with_old_capsule_inertia

    rng = np.random.default_rng(seed)
    for sub in ("xml", "xml_old"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    arrays, names = {}, []
    for robot in load_robot_dir(robots_dir):
        xml = native_mjcf(robot)
        native = mujoco.MjModel.from_xml_string(xml)
        (out / "xml" / f"{robot.name}.xml").write_text(xml)
        (out / "xml_old" / f"{robot.name}.xml").write_text(native_mjcf(with_old_capsule_inertia(robot)))
        qpos, qvel, ctrl = sample_states(native, robot, states, rng, 0.0)
        arrays.update({f"{robot.name}/qpos": qpos, f"{robot.name}/qvel": qvel, f"{robot.name}/ctrl": ctrl,
                       f"{robot.name}/random": rng.uniform(-1, 1, (RANDOM_STEPS, native.nu))})
        names.append(robot.name)
    np.savez_compressed(out / "inputs.npz", **arrays)
    (out / "robots.json").write_text(json.dumps(names))
    print(f"exported {len(names)} robots, {states} states each -> {out}")


def _torso_path(m, d, torso: int, actions: np.ndarray) -> np.ndarray:
    """Torso position after each control step of ``actions`` from the rest pose, (T, 3)."""
    mujoco.mj_resetData(m, d)
    mujoco.mj_forward(m, d)
    path = np.zeros((len(actions), 3))
    for t, a in enumerate(actions):
        d.ctrl[:] = a
        for _ in range(FRAME_SKIP):
            mujoco.mj_step(m, d)
        path[t] = d.xpos[torso]
    return path


def _from_states(m, qpos, qvel, ctrl) -> dict:
    """``qacc`` after ``mj_forward``, contacts, and (qpos, qvel) after one control step, per state."""
    d = mujoco.MjData(m)
    out = {"qacc": [], "ncon": [], "qpos_after": [], "qvel_after": []}
    for q, v, c in zip(qpos, qvel, ctrl):
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:], d.ctrl[:] = q, v, c
        mujoco.mj_forward(m, d)
        out["qacc"].append(d.qacc.copy())
        out["ncon"].append(d.ncon)
        for _ in range(FRAME_SKIP):
            mujoco.mj_step(m, d)
        out["qpos_after"].append(d.qpos.copy())
        out["qvel_after"].append(d.qvel.copy())
    return {k: np.array(v) for k, v in out.items()}


def measure(out: Path) -> Path:
    names = json.loads((out / "robots.json").read_text())
    inputs = np.load(out / "inputs.npz")
    result = {}
    for name in names:
        xml = (out / "xml" / f"{name}.xml").read_text()
        m = mujoco.MjModel.from_xml_string(xml)
        for field in MODEL_FIELDS:
            result[f"{name}/{field}"] = np.array(getattr(m, field))
        states = [inputs[f"{name}/{k}"] for k in ("qpos", "qvel", "ctrl")]
        result.update({f"{name}/{k}": v for k, v in _from_states(m, *states).items()})
        torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TORSO)
        result[f"{name}/random_path"] = _torso_path(m, mujoco.MjData(m), torso, inputs[f"{name}/random"])
        old = mujoco.MjModel.from_xml_string((out / "xml_old" / f"{name}.xml").read_text())
        result[f"{name}/old_body_mass"] = np.array(old.body_mass)
        result[f"{name}/old_qacc"] = _from_states(old, *states)["qacc"]
    path = out / f"mujoco-{mujoco.__version__}.npz"
    np.savez_compressed(path, **result)
    print(f"measured {len(names)} robots with MuJoCo {mujoco.__version__} -> {path}")
    return path


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ||a - b|| / max(||b||, 1)."""
    a, b = a.reshape(len(a), -1), b.reshape(len(b), -1)
    return np.linalg.norm(a - b, axis=-1) / np.maximum(np.linalg.norm(b, axis=-1), 1.0)


def compare(a_path: str, b_path: str) -> str:
    a, b = np.load(a_path), np.load(b_path)
    names = sorted({k.split("/")[0] for k in b.files})
    la, lb = Path(a_path).stem, Path(b_path).stem
    lines = [f"{len(names)} robots, {la} against {lb} (relative errors ||a - b|| / max(||b||, 1); "
             "max over robots unless said)", "", "| quantity | max | median robot | robots above 1e-6 |",
             "| --- | --- | --- | --- |"]

    def row(label, per_robot):
        per_robot = np.asarray(per_robot)
        lines.append(f"| {label} | {per_robot.max():.2e} | {np.median(per_robot):.2e} | "
                     f"{int((per_robot > 1e-6).sum())} |")

    for field in MODEL_FIELDS:
        row(f"model `{field}`", [_rel(a[f"{n}/{field}"][None], b[f"{n}/{field}"][None])[0] for n in names])
    contact = {n: b[f"{n}/ncon"] > 0 for n in names}
    for key, label in (("qacc", "`qacc` after `mj_forward`"), ("qpos_after", "`qpos` after a control step"),
                       ("qvel_after", "`qvel` after a control step")):
        for touching, which in ((False, "free states"), (True, "states with contacts")):
            errs = [_rel(a[f"{n}/{key}"][contact[n] == touching], b[f"{n}/{key}"][contact[n] == touching]).max()
                    for n in names if (contact[n] == touching).any()]
            if errs:  # some robot has states of this kind
                row(f"{label}, {which} (worst state)", errs)
    row(f"torso position after {RANDOM_STEPS} random-action control steps (m, not relative)", [
        np.linalg.norm(a[f"{n}/random_path"][-1] - b[f"{n}/random_path"][-1]) for n in names])
    # What MuJoCo 2.0's capsule inertia changes, in B.
    total = np.array([b[f"{n}/old_body_mass"].sum() / b[f"{n}/body_mass"].sum() for n in names])
    limbs = np.concatenate([b[f"{n}/old_body_mass"][2:] / b[f"{n}/body_mass"][2:] for n in names])
    acc = np.array([_rel(b[f"{n}/old_qacc"], b[f"{n}/qacc"]) for n in names])
    lines += ["", f"MuJoCo 2.0's capsule inertia in {lb}: a robot's mass is {total.min():.3f}-{total.max():.3f} of "
              f"its own (median {np.median(total):.3f}), a limb's {limbs.min():.3f}-{limbs.max():.3f} (median "
              f"{np.median(limbs):.3f}); `qacc` after `mj_forward` differs by a relative {np.median(acc):.3f} "
              f"(median state), {acc.max():.3f} at most."]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("export")
    p.add_argument("--robots", required=True)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--states", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p = sub.add_parser("measure")
    p.add_argument("--out", required=True, type=Path)
    p = sub.add_parser("compare")
    p.add_argument("a")
    p.add_argument("b")
    args = parser.parse_args(argv)
    if args.command == "export":
        export(args.robots, args.out, args.states, args.seed)
    elif args.command == "measure":
        if not (args.out / "inputs.npz").exists():
            parser.error(f"{args.out}: no inputs.npz (run export first)")
        measure(args.out)
    else:
        print(compare(args.a, args.b))
    return 0


if __name__ == "__main__":
    sys.exit(main())
