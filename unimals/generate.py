"""Generate random, trainable UNIMAL robots that resemble the unimals_100 benchmark in size.

    python -m unimals.generate --n 100 --seed 0 --out OUT [--min-limbs 4 --max-limbs 10]

Recipe per robot ``gen-S-INDEX`` (its own random stream ``numpy.random.default_rng([S, INDEX])``,
so robots do not depend on each other and any one can be regenerated alone):

1. Draw a target limb count N from the benchmark's limb-count histogram (4:1, 5:5, 6:8,
   7:16, 8:28, 9:26, 10:16), clipped to [min-limbs, max-limbs].
2. Bare torso, one ``grow_limb``, then random mutation operators (the original's
   choice rule) until the robot has >= N limbs (as the original's initial population is
   made, with the benchmark's target instead of its 2-8).
3. Keep it only if it is trainable and inside the benchmark's envelope: limb count within
   [min-limbs, max-limbs], DoF within [min-dof, max-dof] (default 5-15, the benchmark's
   range), torso height <= max-height (default 1.05 m; benchmark 0.30-1.04), total mass
   within [min-mass, max-mass]
   (default: the benchmark's 12.5-40.9 kg) and a stable standing pose (:func:`standing_check`).
   Otherwise go back to 1 with the same stream.

``--bias benchmark`` (the default) samples heights, gears, densities and the straight-down
share with the benchmark's marginals (:data:`unimals.design_space.BENCHMARK_BIASED`);
``--bias none`` samples uniformly as the reference does. The robots stay inside the design
space either way.

The metadata JSON of each robot records the seed, index, target, rejected attempts and the
operator sequence.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import mujoco
import numpy as np
from tqdm import tqdm

from unimals.design_space import BENCHMARK_BIASED, BENCHMARK_LIMB_HISTOGRAM, DEFAULT, DesignSpace
from unimals.mutations import random_robot
from unimals.state import RobotState
from unimals.writer import robot_xml, save_robot

GENERATOR_VERSION = 1


@dataclasses.dataclass(frozen=True)
class Standing:
    ok: bool
    reason: str
    mass: float
    min_torso_z: float
    final_torso_z: float
    max_speed: float


def total_mass(state: RobotState, space: DesignSpace = DEFAULT) -> float:
    model = mujoco.MjModel.from_xml_string(robot_xml(state, space=space, minimal=True))
    return float(model.body_mass.sum())


def standing_check(
    state: RobotState,
    *,
    seconds: float = 1.0,
    min_clearance: float = 0.02,
    max_speed: float = 10.0,
    space: DesignSpace = DEFAULT,
) -> Standing:
    """Native MuJoCo rollout with zero control on a floor plane, ``filterparent`` enabled and the
    robot's own contact excludes (the training setting of mmjax): the torso must never touch the
    floor (torso z stays above R + ``min_clearance``), every state stays finite and the torso
    speed stays below ``max_speed`` m/s. (The 100 benchmark robots: 64 % keep the torso off the
    floor for 1 s with zero control, all stay below 3 m/s.)"""
    xml = robot_xml(state, space=space, filterparent=True, floor=True)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mass = float(model.body_mass.sum())
    zmin, vmax = float(data.qpos[2]), 0.0
    for _ in range(int(round(seconds / model.opt.timestep))):
        mujoco.mj_step(model, data)
        if not np.all(np.isfinite(data.qpos)) or not np.all(np.isfinite(data.qvel)):
            return Standing(False, "simulation diverged", mass, zmin, float("nan"), float("inf"))
        zmin = min(zmin, float(data.qpos[2]))
        vmax = max(vmax, float(np.linalg.norm(data.qvel[:3])))
    z = float(data.qpos[2])
    if vmax > max_speed:
        return Standing(False, f"torso speed {vmax:.1f} m/s (exploding)", mass, zmin, z, vmax)
    if zmin < state.torso_radius + min_clearance:
        return Standing(False, f"torso fell to z = {zmin:.3f}", mass, zmin, z, vmax)
    return Standing(True, "ok", mass, zmin, z, vmax)


def draw_target(rng: np.random.Generator, lo: int, hi: int) -> int:
    counts = np.array(list(BENCHMARK_LIMB_HISTOGRAM.values()), dtype=float)
    values = list(BENCHMARK_LIMB_HISTOGRAM)
    n = values[int(rng.choice(len(values), p=counts / counts.sum()))]
    return int(np.clip(n, lo, hi))


def generate_one(
    seed: int,
    index: int,
    *,
    min_limbs: int = 4,
    max_limbs: int = 10,
    min_mass: float = 12.5,
    max_mass: float = 40.9,
    min_dof: int = 5,
    max_dof: int = 15,
    max_height: float = 1.05,
    check_standing: bool = True,
    max_tries: int = 500,
    space: DesignSpace = DEFAULT,
) -> tuple[RobotState, dict]:
    """One trainable robot and its recipe record (see the module docstring)."""
    rng = np.random.default_rng([seed, index])
    rejected: dict[str, int] = {}
    for attempt in range(max_tries):
        target = draw_target(rng, min_limbs, max_limbs)
        state, ops = random_robot(rng, target, space)
        why = None
        if not (min_limbs <= state.num_limbs <= max_limbs):
            why = "limb count"
        elif not (min_dof <= state.dof <= max_dof):
            why = "dof"
        elif state.torso_z > max_height:
            why = "height"
        else:
            mass = total_mass(state, space)
            if not (min_mass <= mass <= max_mass):
                why = "mass"
            elif check_standing and not standing_check(state, space=space).ok:
                why = "standing"
        if why is None:
            recipe = {
                "generator": "unimals.generate",
                "version": GENERATOR_VERSION,
                "seed": seed,
                "index": index,
                "target_limbs": target,
                "attempt": attempt,
                "rejected": dict(sorted(rejected.items())),
                "ops": ops,
            }
            return state, recipe
        rejected[why] = rejected.get(why, 0) + 1
    raise GenerationError(
        f"no trainable robot for seed {seed} index {index} after {max_tries} tries "
        f"(rejections: {rejected}); relax --min-mass/--max-mass or the limb range"
    )


class GenerationError(RuntimeError):
    """No robot within the asked limits was found; the message says which limits to relax."""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m unimals.generate", description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, required=True, help="number of robots")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="output folder (gets xml/ and metadata/)")
    ap.add_argument("--min-limbs", type=int, default=4)
    ap.add_argument("--max-limbs", type=int, default=10)
    ap.add_argument("--min-mass", type=float, default=12.5)
    ap.add_argument("--max-mass", type=float, default=40.9)
    ap.add_argument("--min-dof", type=int, default=5)
    ap.add_argument("--max-dof", type=int, default=15)
    ap.add_argument("--max-height", type=float, default=1.05, help="max torso z (m)")
    ap.add_argument("--bias", choices=("none", "benchmark"), default="benchmark",
                    help="sampling weights of heights/gears/densities/phi")
    ap.add_argument("--start", type=int, default=0, help="first robot index")
    ap.add_argument("--no-standing-check", action="store_true")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if not (1 <= args.min_limbs <= args.max_limbs <= DEFAULT.max_limbs):
        ap.error(f"need 1 <= --min-limbs <= --max-limbs <= {DEFAULT.max_limbs}")

    space = BENCHMARK_BIASED if args.bias == "benchmark" else DEFAULT
    t0 = time.time()
    limbs, dofs = [], []
    for i in tqdm(range(args.start, args.start + args.n), disable=args.quiet, desc="robots"):
        try:
            state, recipe = generate_one(
                args.seed, i, min_limbs=args.min_limbs, max_limbs=args.max_limbs,
                min_mass=args.min_mass, max_mass=args.max_mass, min_dof=args.min_dof,
                max_dof=args.max_dof, max_height=args.max_height, check_standing=not args.no_standing_check,
                space=space,
            )
        except GenerationError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        recipe["bias"] = args.bias
        save_robot(state, args.out, f"gen-{args.seed}-{i}", extra={"recipe": recipe})
        limbs.append(state.num_limbs)
        dofs.append(state.dof)
    print(
        f"wrote {args.n} robots to {args.out} in {time.time() - t0:.1f} s: "
        f"limbs {min(limbs)}-{max(limbs)} (mean {np.mean(limbs):.2f}), "
        f"DoF {min(dofs)}-{max(dofs)} (mean {np.mean(dofs):.2f})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
