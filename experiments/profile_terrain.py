"""Where a terrain task's env step goes: physics alone vs the full step, terrain regeneration,
and MJX's height-field collision work (prism tests per env per substep) of the template.

    python experiments/profile_terrain.py --robots DIR --tasks ft cylinders escape --envs 128 --steps 10

Prints one table row per task: milliseconds per control step of the env's physics (``mmjax.physics.step``) alone
(frame skip substeps of ``mjx.step`` with random controls), env steps/s of the full env step
(observations, rewards, auto-reset) with the default number of terrains regenerated per step and
with at most one, and the number of geom-hfield pairs and prism tests MJX's collision driver
groups for the template. Timings are medians of --repeats calls after a warm-up.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from profile_iteration import _config, _env_only, median_call_s  # noqa: E402

from mujoco.mjx._src import collision_driver  # noqa: E402

from mmjax import physics as P  # noqa: E402
from mmjax.envs import make_env  # noqa: E402
from mmjax.run import build_run  # noqa: E402


def _median_s(fn, args, repeats: int) -> float:
    return median_call_s(jax.jit(fn).lower(*args).compile(), args, repeats)


def hfield_work(env) -> tuple[int, int]:
    """(geom-hfield pairs, prism tests per substep) as MJX's collision driver groups them."""
    one = jax.tree.map(lambda x: np.asarray(x[0]) if hasattr(x, "ndim") and x.ndim > 0 else x, env.stacked)
    groups = collision_driver._geom_groups(one)
    pairs = prisms = 0
    for key, members in groups.items():
        if int(key.types[0]) == int(mujoco.mjtGeom.mjGEOM_HFIELD):
            pairs += len(members)
            prisms += 2 * key.subgrid_size[0] * key.subgrid_size[1] * len(members)
    return pairs, prisms


def profile_task(robots: str, task: str, n: int, t: int, repeats: int) -> dict:
    env = build_run(_config(robots, task, n, t, "float32")).env
    probs = jnp.ones(env.num_robots) / env.num_robots
    state = jax.jit(env.reset)(jax.random.key(0), probs)
    A = 2 * env.max_limbs

    def physics(s, key):
        def body(d, k):
            a = jax.random.uniform(k, (n, A), minval=-1.0, maxval=1.0)
            ctrl = P.actions_to_ctrl(env._act_map[s.robot_idx], env._act_mask[s.robot_idx], a)
            return P.step(env.stacked, s.robot_idx, d, ctrl, env.config.frame_skip, env.physics_terrain(s.terrain)), None

        return jax.lax.scan(body, s.data, jax.random.split(key, t))[0]

    row = dict(task=task, envs=n, steps=t)
    row["physics_ms"] = 1e3 * _median_s(physics, (state, jax.random.key(1)), repeats) / t
    row["env_steps_per_s"] = n * t / _median_s(_env_only(env, n, t, A, probs), (state, jax.random.key(1)), repeats)
    row["terrain_resets"] = env.terrain_resets if env.spec is not None else 0
    if env.spec is not None:
        # the same template (built once), one terrain regenerated per step
        env1 = make_env(env.template, dataclasses.replace(env.config, max_terrain_resets=1), env.task, env.num_envs)
        state1 = jax.jit(env1.reset)(jax.random.key(0), probs)
        row["env_steps_per_s_1_reset"] = n * t / _median_s(_env_only(env1, n, t, A, probs),
                                                         (state1, jax.random.key(1)), repeats)
        row["hfield_pairs"], row["prism_tests"] = hfield_work(env)
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robots", required=True)
    p.add_argument("--tasks", nargs="+", default=["ft", "vt", "obstacles", "cylinders", "escape"])
    p.add_argument("--envs", type=int, default=128)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}, "
          f"{datetime.date.today()}", flush=True)
    rows = []
    for task in args.tasks:
        rows.append(profile_task(args.robots, task, args.envs, args.steps, args.repeats))
        print(rows[-1], flush=True)
    print("\n| task | envs | physics ms per control step | env steps/s | env steps/s, 1 terrain per step "
          "| hfield pairs | prism tests per substep |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        one = f"{r['env_steps_per_s_1_reset']:,.0f}" if "env_steps_per_s_1_reset" in r else "-"
        print(f"| {r['task']} | {r['envs']} | {r['physics_ms']:.1f} | {r['env_steps_per_s']:,.0f} | {one} "
              f"| {r.get('hfield_pairs', 0)} | {r.get('prism_tests', 0)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
