"""How many constraint-solver and line-search iterations MuJoCo C needs on the robots.

MJX's JAX solver under vmap runs its line search for all ``opt.ls_iterations`` (MuJoCo's
default: 50) on every solver iteration, and its solver loop until the slowest env of the batch
has converged, where MuJoCo C stops each as soon as it is done. This counts what C needs, per
physics substep, on random-action episodes of every robot (``mjData.solver_niter`` and the
largest ``mjData.solver[i].neval`` of the step), to choose ``EnvConfig.ls_iterations``.

    python experiments/solver_stats.py --robots ../shared/unimals_100/train --episodes 2 --steps 300
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from unimals.robot import load_robot_dir, native_mjcf  # noqa: E402

FRAME_SKIP = 4


def robot_counts(robot, episodes: int, steps: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """(solver iterations per substep, max line-search evaluations per substep) of one robot."""
    m = mujoco.MjModel.from_xml_string(native_mjcf(robot, ground_z=1.0))
    d = mujoco.MjData(m)
    niter, neval = [], []
    for _ in range(episodes):
        mujoco.mj_resetData(m, d)
        for t in range(steps * FRAME_SKIP):
            if t % FRAME_SKIP == 0:
                d.ctrl[:] = rng.uniform(-1.0, 1.0, m.nu)
            mujoco.mj_step(m, d)
            n = int(d.solver_niter[0])
            niter.append(n)
            if n:
                neval.append(max(int(d.solver[i].neval) for i in range(min(n, len(d.solver)))))
    return np.asarray(niter), np.asarray(neval)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", required=True, help="folder with xml/NAME.xml")
    p.add_argument("--limit", type=int, default=None)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--steps", type=int, default=300, help="control steps per episode (4 substeps each)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.episodes < 1 or args.steps < 1:
        raise SystemExit("--episodes and --steps must be positive")
    robots = load_robot_dir(args.robots, limit=args.limit)
    rng = np.random.default_rng(args.seed)
    niter, neval = zip(*(robot_counts(r, args.episodes, args.steps, rng) for r in robots))
    niter, neval = np.concatenate(niter), np.concatenate(neval)
    print(f"{len(robots)} robots from {args.robots}, {len(niter)} substeps, MuJoCo {mujoco.__version__}")
    print("| per substep | mean | p99 | max |")
    print("| --- | --- | --- | --- |")
    for name, a in (("solver iterations", niter), ("line-search evaluations (most in one iteration)", neval)):
        print(f"| {name} | {a.mean():.2f} | {np.percentile(a, 99):.0f} | {a.max()} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
