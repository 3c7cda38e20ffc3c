"""Zero-shot variant sets of MetaMorph: dynamics (armature, density, damping, gear) and
kinematics (limb_shape, joint_angle) variations of a robot folder.

    python -m unimals.variants --robots DIR --out DIR --kind KIND --per-robot 4 --seed S

Each robot's generator state is varied and the robot rebuilt and re-validated. Robots written by
:mod:`unimals.writer` carry that state in their metadata (``unimal_state``); for other
MetaMorph-format files (the UNIMAL benchmark's) it is recovered from the XML by
:mod:`unimals.reader`, and only if writing it again reproduces the file's model exactly. Kinds
that keep the geometry keep the robot's own self-contact excludes; ``limb_shape`` recomputes
them for the new shape. Variant
``i`` of robot ``NAME`` is ``NAME-KIND-i`` and uses its own random stream
``default_rng([S, crc32(NAME), kind number, i])``, so it does not depend on the folder's order.

Ranges are MetaMorph's (:data:`unimals.design_space.VARIANT_RANGES`). Choices the released material leaves open, made here:

* **Per module, mirrored pairs shared.** Every module (limb; the torso too for density) or
  every hinge gets its own value, but the two limbs of a mirrored pair share theirs, so every
  variant stays bilaterally symmetric (COM y exactly 0) like the design space demands.
* **armature** [0.1, 2], **damping** [0.01, 5]: with probability 1/2 uniform below the default
  (1), else uniform from the default up to the top of the range (the "half below, half above the
  breakpoint" helper of the released utilities); rounded to 3 decimals.
* **density** (torso and limbs) and **gear**: the module's own value times a factor uniform in
  [0.8, 1.2]; densities rounded to 0.1 kg/m^3, gears to 0.1.
* **limb_shape**: per limb group a radius uniform in [0.03, 0.05] (3 decimals) and a height
  uniform in [0.15, 0.45] (2 decimals). Children are re-placed on the new mid/btm sites,
  the head height is recomputed, and the variant must pass the validity checks
  (symmetric, no self-intersection at rest outside the tree's allowed pairs); a failing draw
  is redrawn (up to 200 times). Coordinates keep the design space's 0.01 rounding.
* **joint_angle**: every hinge (shared within a pair) draws uniformly among the 13 ranges that
  cover >= 50 % of its original range (:func:`unimals.design_space.allowed_joint_ranges`).
"""

from __future__ import annotations

import argparse
import sys
import zlib
from pathlib import Path

import numpy as np
from tqdm import tqdm

from unimals.design_space import DEFAULT, VARIANT_RANGES, DesignSpace, allowed_joint_ranges
from unimals.state import RobotState, base_contact_pairs, update_head_height
from unimals.reader import file_excludes, robot_state, roundtrip_problems
from unimals.writer import check_validity, save_robot

KINDS = ("armature", "density", "damping", "gear", "limb_shape", "joint_angle")


def _split_uniform(rng: np.random.Generator, lo: float, default: float, hi: float) -> float:
    if rng.integers(2) == 0:
        return float(rng.uniform(lo, default))
    return float(rng.uniform(default, hi))


def _hinge_groups(state: RobotState):
    """For each limb group, the per-hinge lists of Hinge objects shared by the group."""
    for g in state.limb_list:
        limbs = [state.limbs[k] for k in g]
        for i in range(len(limbs[0].hinges)):
            yield [limb.hinges[i] for limb in limbs]


def make_variant(
    state: RobotState, kind: str, rng: np.random.Generator, space: DesignSpace = DEFAULT,
    max_tries: int = 200,
) -> RobotState:
    """A varied copy of ``state`` (see the module docstring for the rules)."""
    v = state.copy()
    if kind in ("armature", "damping"):
        lo, hi = VARIANT_RANGES[kind]
        default = space.joint_armature if kind == "armature" else space.joint_damping
        for hinges in _hinge_groups(v):
            val = round(_split_uniform(rng, lo, default, hi), 3)
            for hg in hinges:
                setattr(hg, kind, val)
    elif kind == "gear":
        lo, hi = VARIANT_RANGES["gear_scale"]
        for hinges in _hinge_groups(v):
            val = round(hinges[0].gear * float(rng.uniform(lo, hi)), 1)
            for hg in hinges:
                hg.gear = val
    elif kind == "density":
        lo, hi = VARIANT_RANGES["density_scale"]
        v.torso_density = round(v.torso_density * float(rng.uniform(lo, hi)), 1)
        for g in v.limb_list:
            base = v.limbs[g[0]].density if v.limbs[g[0]].density is not None else v.limb_density
            val = round(base * float(rng.uniform(lo, hi)), 1)
            for k in g:
                v.limbs[k].density = val
    elif kind == "joint_angle":
        for hinges in _hinge_groups(v):
            options = allowed_joint_ranges(tuple(hinges[0].range), space)
            new = options[int(rng.integers(len(options)))]
            for hg in hinges:
                hg.range = tuple(new)
    elif kind == "limb_shape":
        r_lo, r_hi = VARIANT_RANGES["limb_radius"]
        h_lo, h_hi = VARIANT_RANGES["limb_height"]
        allowed = base_contact_pairs(v) | v.contact_pairs
        for _ in range(max_tries):
            for g in v.limb_list:
                r = round(float(rng.uniform(r_lo, r_hi)), 3)
                h = round(float(rng.uniform(h_lo, h_hi)), 2)
                for k in g:
                    v.limbs[k].radius, v.limbs[k].h = r, h
            if check_validity(v, allowed, space).ok:
                break
        else:
            raise RuntimeError(f"no valid limb_shape variant after {max_tries} draws")
        v.contact_pairs = allowed
        update_head_height(v, space)
    else:
        raise ValueError(f"unknown variant kind {kind!r}; choose from {', '.join(KINDS)}")
    return v


def variant_rng(seed: int, name: str, kind: str, i: int) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(name.encode()), KINDS.index(kind), i])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m unimals.variants", description=__doc__.split("\n")[0])
    ap.add_argument("--robots", required=True, help="robot folder (xml/ + metadata/ from unimals)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--kind", required=True, choices=KINDS)
    ap.add_argument("--per-robot", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    meta_dir = Path(args.robots) / "metadata"
    files = sorted(meta_dir.glob("*.json"))
    if not files:
        ap.error(f"no metadata/*.json under {args.robots}")
    n = 0
    for f in tqdm(files, disable=args.quiet, desc=f"{args.kind} variants"):
        name = f.stem
        xml = Path(args.robots) / "xml" / f"{name}.xml"
        try:
            state = robot_state(args.robots, name)
            problems = roundtrip_problems(xml, state)
        except (OSError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if problems:
            print(f"error: {xml}: written again from its state it differs ({'; '.join(problems)}), so its "
                  "variants would change more than their kind", file=sys.stderr)
            return 2
        excludes = None if args.kind == "limb_shape" else file_excludes(xml)
        for i in range(args.per_robot):
            v = make_variant(state, args.kind, variant_rng(args.seed, name, args.kind, i))
            extra = {"variant": {"kind": args.kind, "of": name, "index": i, "seed": args.seed}}
            save_robot(v, args.out, f"{name}-{args.kind}-{i}", extra=extra, strict=False, excludes=excludes)
            n += 1
    print(f"wrote {n} {args.kind} variants of {len(files)} robots to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
