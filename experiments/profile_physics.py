"""Where one ``mjx.step`` of a padded template goes: MJX's stages timed one by one.

    python experiments/profile_physics.py --robots DIR --first 0 --last 10 --envs 64

Builds the template of robots [first, last) of DIR (sorted by name), lets N envs (env i runs robot
i mod K) fall for 5 control steps, then times each stage of MJX's forward dynamics as its own
jitted, vmapped program on that state (median of --repeats calls after a warm-up), and the whole
``mjx.step``. The stages do not sum exactly to the step (each stage program also moves its data),
but a stage that dominates shows. Found with it: XLA's CPU fusion emitters make ``kinematics``
of some templates 200-400x slower (BENCHMARKS.md, "CPU: XLA fusion emitters"); compare a run with
``XLA_FLAGS=--xla_cpu_use_fusion_emitters=true`` against the default mmjax sets.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mmjax import physics  # noqa: E402  (first: mmjax sets its XLA flags before JAX starts)
from bench_env import reset_batch  # noqa: E402
from profile_iteration import median_call_s  # noqa: E402

from mmjax.template import build_template  # noqa: E402
from mujoco import mjx  # noqa: E402
from mujoco.mjx._src import collision_driver, constraint, forward, smooth, solver  # noqa: E402
from unimals.robot import load_robot_dir  # noqa: E402


def stages():
    """(name, fn(m, d) -> d, the stage whose output it reads) in MJX's order of forward dynamics."""
    return [
        ("kinematics", smooth.kinematics, None),
        ("com_pos", smooth.com_pos, "kinematics"),
        ("crb", smooth.crb, "com_pos"),
        ("factor_m", smooth.factor_m, "crb"),
        ("collision", collision_driver.collision, "factor_m"),
        ("make_constraint", constraint.make_constraint, "collision"),
        ("transmission", smooth.transmission, "make_constraint"),
        ("fwd_velocity", forward.fwd_velocity, "transmission"),
        ("fwd_actuation", forward.fwd_actuation, "fwd_velocity"),
        ("fwd_acceleration", forward.fwd_acceleration, "fwd_actuation"),
        ("solve", solver.solve, "fwd_acceleration"),
    ]


def profile(template, num_envs: int, repeats: int) -> list[tuple[str, float]]:
    """(stage, ms per call of N envs) for every stage of ``stages()`` and the whole step."""
    data, idx = reset_batch(template, num_envs)
    zeros = jnp.zeros((num_envs, template.mj_model.nu))
    for _ in range(5):
        data = physics.step(template.model, idx, data, zeros, 4)
    models = physics.robot_models(template.model, idx)
    inputs, rows = {None: data}, []
    for name, fn, reads in stages():
        prog = jax.jit(jax.vmap(fn)).lower(models, inputs[reads]).compile()
        inputs[name] = prog(models, inputs[reads])
        rows.append((name, 1e3 * median_call_s(prog, (models, inputs[reads]), repeats)))
    prog = jax.jit(jax.vmap(mjx.step)).lower(models, data).compile()
    rows.append(("mjx.step (all)", 1e3 * median_call_s(prog, (models, data), repeats)))
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    default_dir = Path(__file__).resolve().parents[1] / "unimals" / "data" / "train"
    p.add_argument("--robots", default=str(default_dir))
    p.add_argument("--first", type=int, default=0)
    p.add_argument("--last", type=int, default=10)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--ls-iterations", type=int, default=None,
                   help="the solver's line-search iterations (default: MuJoCo's 50; the env uses 10)")
    args = p.parse_args()
    robots = load_robot_dir(args.robots, limit=args.last)[args.first:]
    template = build_template(robots)
    if args.ls_iterations:
        opt = template.model.opt.replace(ls_iterations=args.ls_iterations)
        template = dataclasses.replace(template, model=template.model.replace(opt=opt))
    s = template.summary()
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}, "
          f"{datetime.date.today()}, XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
    print(f"robots {args.first}-{args.last} of {args.robots}: template {s['template_bodies']} bodies, "
          f"{s['template_dofs']} dofs, {s['contact_pairs']} pairs; {args.envs} envs; line search "
          f"{int(template.model.opt.ls_iterations)}\n")
    print("| stage | ms per call |\n| --- | --- |")
    for name, ms in profile(template, args.envs, args.repeats):
        print(f"| {name} | {ms:.2f} |")


if __name__ == "__main__":
    main()
