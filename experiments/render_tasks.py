"""Renders a few frames of each task with robots on it to PNG (MuJoCo renderer).

    MUJOCO_GL=egl python experiments/render_tasks.py --robots tests/robots --out renders [--tasks ft vt ...]

For each task: one env batch is reset and stepped with random actions in MJX; at a few steps,
env 0's state (its robot's template model, its own terrain elevation data, its qpos) is drawn
by MuJoCo's renderer from a camera following the torso, plus one overview frame of the terrain.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--robots", default="tests/robots")
    p.add_argument("--out", default="renders")
    p.add_argument("--tasks", nargs="+", default=["ft", "vt", "obstacles", "cylinders", "escape"])
    p.add_argument("--envs", type=int, default=2)
    p.add_argument("--frames", type=int, nargs="+", default=[0, 20, 60])
    p.add_argument("--limit", type=int, default=None)
    args = p.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np
    from PIL import Image

    from mmjax.envs import EnvConfig, make_env
    from unimals.robot import load_robot_dir

    robots = load_robot_dir(args.robots, limit=args.limit)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for task in args.tasks:
        env = make_env(robots, EnvConfig(), task, args.envs)
        probs = jnp.ones(env.num_robots) / env.num_robots
        step = jax.jit(env.step)
        s = jax.jit(env.reset)(jax.random.PRNGKey(0), probs)
        key = jax.random.PRNGKey(1)
        t = 0
        for frame in sorted(args.frames):
            while t < frame:
                key, sub = jax.random.split(key)
                s = step(s, jax.random.uniform(sub, (env.num_envs, 2 * env.max_limbs), minval=-1, maxval=1), probs)
                t += 1
            k = int(s.robot_idx[0])
            m = env.template.mj_models[k]
            if env.spec is not None:
                m.hfield_data[:] = np.asarray(s.terrain[0])
            m.vis.global_.offwidth, m.vis.global_.offheight = 960, 720
            m.vis.headlight.ambient[:] = 0.35
            m.vis.headlight.diffuse[:] = 0.65
            if env.spec is not None:
                m.geom_rgba[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain")] = (0.55, 0.45, 0.3, 1)
            d = mujoco.MjData(m)
            d.qpos[:] = np.asarray(s.data.qpos[0])
            mujoco.mj_forward(m, d)
            r = mujoco.Renderer(m, 720, 960)
            cams = {"follow": (d.xpos[1], 4.0, 150.0, -25.0)}
            if frame == sorted(args.frames)[0] and task != "ft":
                cams["overview"] = (d.xpos[1] + np.array([10.0, 0, 0]), 28.0, 225.0, -35.0)
            for name, (look, dist, az, el) in cams.items():
                cam = mujoco.MjvCamera()
                cam.lookat[:], cam.distance, cam.azimuth, cam.elevation = look, dist, az, el
                r.update_scene(d, camera=cam)
                path = out / f"{task}_{name}_step{frame:04d}_{robots[k].name}.png"
                Image.fromarray(r.render()).save(path)
                print(path)
            r.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
