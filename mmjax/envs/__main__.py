"""``python -m mmjax.envs rollout --task TASK --robots DIR --envs N --steps S [--seed K] [--json]``

A random-action rollout (actions ~ Uniform(-1, 1) on every slot) of a mixed batch of the robots
in DIR (robots drawn uniformly at every reset), printing per-task statistics: mean reward per
env step, finished episodes by cause (fall, edge, escape success, time limit), NaN resets, and
env steps/s of the jitted scan (compile time separate).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.config import TASKS, EnvConfig
from mmjax.envs.core import make_env
from mmjax.envs.terrain_check import check
from mmjax.errors import reports_user_errors
from unimals.robot import load_robot_dir


def _rollout(args) -> dict:
    t0 = time.perf_counter()
    robots = load_robot_dir(args.robots, limit=args.limit)
    env = make_env(robots, EnvConfig.reference() if args.reference else EnvConfig(), args.task, args.envs)
    build_s = time.perf_counter() - t0
    probs = jnp.ones(env.num_robots) / env.num_robots
    A = 2 * env.max_limbs

    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (env.num_envs, A), minval=-1.0, maxval=1.0)
            s = env.step(s, a, probs)
            done = s.terminated | s.truncated
            i = s.info
            stats = dict(
                reward=s.reward.sum(), fell=i["fell"].sum(), edge=i["edge"].sum(), success=i["success"].sum(),
                timeout=i["timeout"].sum(), nan_reset=i["nan_reset"].sum(), episodes=done.sum(),
                terrain_reused=i["terrain_reused"].sum(),
                episode_return=jnp.where(done, i["episode_return"], 0.0).sum(),
                episode_length=jnp.where(done, i["episode_length"], 0).sum(),
                nonfinite_obs=(~jnp.isfinite(s.obs.tokens)).sum() + (~jnp.isfinite(s.obs.hfield)).sum(),
            )
            return s, stats

        state, stats = jax.lax.scan(body, state, jax.random.split(key, args.steps))
        return state, jax.tree.map(lambda x: x.sum(0), stats)

    key = jax.random.PRNGKey(args.seed)
    t0 = time.perf_counter()
    state = jax.jit(env.reset)(key, probs)
    jax.block_until_ready(state)
    reset_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    fn = jax.jit(run).lower(state, key).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, stats = fn(state, jax.random.fold_in(key, 1))
    jax.block_until_ready(stats)
    wall = time.perf_counter() - t0
    stats = {k: float(np.asarray(v)) for k, v in stats.items()}
    n_steps = args.envs * args.steps
    eps = max(stats["episodes"], 1.0)
    return {
        "task": args.task, "robots": env.num_robots, "envs": args.envs, "steps": args.steps, "seed": args.seed,
        "template_bodies": env.template.layout.num_slots, "contact_pairs": int(env.template.mj_model.npair),
        "mean_reward_per_step": stats["reward"] / n_steps,
        "episodes": int(stats["episodes"]), "ended_by_fall": int(stats["fell"]), "ended_by_edge": int(stats["edge"]),
        "ended_by_success": int(stats["success"]), "ended_by_time_limit": int(stats["timeout"]),
        "nan_resets": int(stats["nan_reset"]), "terrain_reused": int(stats["terrain_reused"]),
        "mean_episode_return": stats["episode_return"] / eps if stats["episodes"] else None,
        "mean_episode_length": stats["episode_length"] / eps if stats["episodes"] else None,
        "nonfinite_obs": int(stats["nonfinite_obs"]),
        "env_steps_per_s": n_steps / wall, "rollout_wall_s": wall, "compile_s": compile_s,
        "reset_s": reset_s, "build_s": build_s, "device": str(jax.devices()[0]),
    }


@reports_user_errors
def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mmjax.envs", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("rollout", help="random-action rollout with per-task statistics")
    p.add_argument("--task", required=True, choices=TASKS)
    p.add_argument("--robots", required=True, help="robot folder (xml/NAME.xml + metadata/NAME.json)")
    p.add_argument("--envs", type=int, required=True)
    p.add_argument("--steps", type=int, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--limit", type=int, default=None, help="only the first N robots (sorted by name)")
    p.add_argument("--reference", action="store_true", help="the reference preset (env-side fixes off)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    c = sub.add_parser("check-terrain", help="robots dropped on generated terrain: MJX against MuJoCo C")
    c.add_argument("--task", required=True, choices=[t for t in TASKS if t != "ft"])
    c.add_argument("--robots", required=True, help="robot folder (xml/NAME.xml + metadata/NAME.json)")
    c.add_argument("--envs", type=int, default=4, help="drops (robots spread evenly over the folder, cycling if more drops than robots)")
    c.add_argument("--steps", type=int, default=50, help="control steps of the passive settle")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--limit", type=int, default=None, help="only the first N robots (sorted by name)")
    c.add_argument("--json", action="store_true", help="machine-readable output")
    args = parser.parse_args(argv)
    if args.envs < 1 or args.steps < 1:
        print("error: --envs and --steps must be positive", file=sys.stderr)
        return 2
    if args.limit is not None and args.limit < 1:
        print("error: --limit must be positive", file=sys.stderr)
        return 2
    if args.command == "check-terrain":
        return _check_terrain(args)
    out = _rollout(args)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k:>22}: {v:.4g}" if isinstance(v, float) else f"{k:>22}: {v}")
    return 0 if out["nonfinite_obs"] == 0 else 1


def _check_terrain(args) -> int:
    results = check(load_robot_dir(args.robots, limit=args.limit), args.task, num_envs=args.envs,
                    steps=args.steps, seed=args.seed)
    if args.json:
        print(json.dumps([dataclasses.asdict(r) for r in results], indent=2))
    else:
        print(f"{'robot':>30} {'x':>6} {'y':>6} {'first':>5} {'depth gap':>9} {'gap +5':>8} {'end gap':>8} "
              f"{'rest MJX':>8} {'rest C':>8}  pass")
        for r in results:
            print(f"{r.robot:>30} {r.x:6.1f} {r.y:6.1f} {r.first_contact_step:5d} {r.depth_gap:9.2e} "
                  f"{r.torso_gap_after_contact:8.4f} {r.torso_gap:8.4f} {r.rest_height_mjx:8.3f} "
                  f"{r.rest_height_c:8.3f}  {'yes' if r.passed else 'NO'}")
        print(f"{sum(r.passed for r in results)}/{len(results)} pass")
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
