"""Env throughput: K robots in one padded template vs native MJX on the largest robot alone.

Both run the same program: a jitted ``lax.scan`` of ``--steps`` control steps (frame skip 4,
random actions drawn on device) over N envs, so steps/s = N * steps / wall time of one call
(median of ``--repeats`` calls after a warm-up). Compile time is the time of
``jit(...).lower(...).compile()``; the first call's time is reported too (on the Warp backend it
holds Warp's own kernel compilation, or their load from Warp's kernel cache).

    python experiments/bench_env.py --robots DIR --envs 4096 16384 [--variants default iter4 ...]

Variants (levers of the design note), each a row of the table:
    native       the largest robot's own model (the baseline)
    default      the padded template (self-collision pairs capped per robot with MJX's
                 max_geom_pairs, which is exact: see mmjax/template.py), MuJoCo's solver defaults
    nocap        the padded template colliding every pair of the union
    iterN        the padded template with N solver iterations (and N line-search iterations)
    lsN          the padded template with MuJoCo's solver iterations but N line-search
                 iterations (under vmap MJX's line search runs all of its iterations every solver
                 iteration, where MuJoCo C stops when done: see BENCHMARKS.md)
    solverN      the padded template with N solver iterations and the env's line-search cap
                 (10): the pair of ls10 (under vmap the solver loop runs until the batch's
                 slowest env has converged; ``solver_stats.py --mjx-envs`` counts how far that is)
    capexact     ls10 with the contact cap "exact" (`--env.max-contacts exact`: only ghost contacts
                 dropped, exact; see mmjax/template.py): the pair of ls10, and the env's default
    capN         ls10 keeping the N nearest contacts per env (`--env.max-contacts N`; exact only
                 while no more than N are near at once)
    nativeiterN  the baseline with the same solver setting
    nativelsN    the baseline with N line-search iterations (the fair pair of lsN)
    bucketsG     G templates (robots split by the number of torso children, as equal as it
                 gets), each stepped by its own compiled program on its share of the envs
    warp         the padded template on MJX's Warp backend (`mmjax.physics`, needs warp-lang),
                 MuJoCo's solver defaults: the pair of default
    warplsN      the same with N line-search iterations: the pair of lsN (the env's setting
                 is ls10, so ``--variants ls10 warpls10`` compares the backends as the env runs)

Every variant but capexact and capN keeps all of the template's contacts (no contact cap), so
their rows compare with each other and with the measurements made before the env's default cap.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mmjax import physics  # noqa: E402
from mmjax.template import build_template  # noqa: E402
from unimals.robot import load_robot_dir, native_mjcf  # noqa: E402

FRAME_SKIP = 4


def _rollout(step_fn, nu: int, num_envs: int, steps: int):
    # the model tables and robot indices come in as ``aux``, an argument, not closed-over
    # constants: XLA constant-folded the gather of constants into (envs, ...) tables (its
    # "constant folding is taking > 1 s" alarms at 16384 envs on an H100), and training gathers
    # traced indices anyway
    def run(data, key, aux):
        def body(carry, _):
            d, k = carry
            k, sub = jax.random.split(k)
            ctrl = jax.random.uniform(sub, (num_envs, nu), minval=-1.0, maxval=1.0)
            return (step_fn(d, ctrl, aux), k), None

        (data, key), _ = jax.lax.scan(body, (data, key), None, length=steps)
        return data

    return jax.jit(run)


def _nonfinite(data) -> int:
    """Envs whose qpos is not finite (a tuple of batches for the bucket variant)."""
    batches = data if isinstance(data, tuple) else (data,)
    return sum(int(jnp.sum(~jnp.isfinite(d.qpos).all(axis=-1))) for d in batches)


@contextlib.contextmanager
def timing_lock():
    """With MMJAX_BENCH_LOCK=FILE, timed sections of several benchmark processes on one device
    run one at a time (an exclusive flock), so they may compile concurrently without their
    timings overlapping; without it, nothing."""
    path = os.environ.get("MMJAX_BENCH_LOCK")
    if not path:
        yield
        return
    import fcntl

    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _time(fn, data, repeats: int, aux=()):
    """(compile s, first call s, median call s, non-finite envs) of ``fn(data, key, aux)``."""
    t0 = time.perf_counter()
    compiled = fn.lower(data, jax.random.PRNGKey(0), aux).compile()
    compile_s = time.perf_counter() - t0
    with timing_lock():
        t0 = time.perf_counter()
        out = compiled(data, jax.random.PRNGKey(1), aux)
        jax.block_until_ready(out)
        first_s = time.perf_counter() - t0
        times = []
        for r in range(repeats):
            t0 = time.perf_counter()
            out = compiled(out, jax.random.PRNGKey(2 + r), aux)
            jax.block_until_ready(out)
            times.append(time.perf_counter() - t0)
    return compile_s, first_s, statistics.median(times), _nonfinite(out)


def _with_solver(m: mujoco.MjModel, iterations: int | None, ls_iterations: int | None = None) -> mujoco.MjModel:
    if iterations is not None:
        m.opt.iterations = iterations
        m.opt.ls_iterations = iterations
    if ls_iterations is not None:
        m.opt.ls_iterations = ls_iterations
    return m


def bench_native(robot, num_envs, steps, repeats, iterations=None, ls_iterations=None):
    m = _with_solver(mujoco.MjModel.from_xml_string(native_mjcf(robot, ground_z=1.0)), iterations, ls_iterations)
    mx = mjx.put_model(m)
    d0 = mjx.make_data(m)
    data = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_envs,) + x.shape), d0)
    data = data.replace(qpos=jnp.broadcast_to(jnp.asarray(m.qpos0), data.qpos.shape))

    def step_fn(d, ctrl, model):
        def one(d, u):
            d = d.replace(ctrl=u)
            return jax.lax.fori_loop(0, FRAME_SKIP, lambda _, x: mjx.step(model, x), d)

        return jax.vmap(one)(d, ctrl)

    return _time(_rollout(step_fn, m.nu, num_envs, steps), data, repeats, aux=mx)


def reset_batch(template, num_envs: int, model=None, backend: str = "jax", seed: int = 0):
    """(data, robot index) of N envs freshly reset on the template, env i running robot i mod K;
    ``model``: the template's stacked model on ``backend`` (`physics.prepare`; None: the
    template's own, JAX); ``seed``: the reset noise's."""
    idx = jnp.arange(num_envs) % template.num_robots
    maps = template.maps
    data = physics.reset(template.model if model is None else model, jnp.asarray(maps.qpos_mask),
                         jnp.asarray(maps.qvel_mask), physics.batch_data(template, num_envs, backend), idx,
                         jax.random.PRNGKey(seed))
    return data, idx


def bench_template(template, num_envs, steps, repeats, iterations=None, ls_iterations=None, backend="jax"):
    # iterN caps both solver loops at N (lsN the line search alone, solverN the solver alone)
    model = physics.prepare(template, iterations=iterations,
                            ls_iterations=iterations if ls_iterations is None else ls_iterations, backend=backend)
    data, idx = reset_batch(template, num_envs, model, backend)
    step_fn = lambda d, u, aux: physics.step(aux[0], aux[1], d, u, FRAME_SKIP)  # noqa: E731
    return _time(_rollout(step_fn, template.mj_model.nu, num_envs, steps), data, repeats, aux=(model, idx))


def bench_buckets(robots, groups, num_envs, steps, repeats):
    """G templates stepped one after the other inside one jitted step; envs split by robots."""
    templates = [build_template([robots[i] for i in g], max_contacts=None) for g in groups]
    shares = [max(1, round(num_envs * len(g) / len(robots))) for g in groups]
    parts = []
    for t, n in zip(templates, shares):
        d, idx = reset_batch(t, n)
        parts.append((t, idx, d))

    nus = [t.mj_model.nu for t in templates]

    def run(datas, key, aux):
        def body(carry, _):
            ds, k = carry
            out = []
            for (model, idx), d, nu in zip(aux, ds, nus):
                k, sub = jax.random.split(k)
                ctrl = jax.random.uniform(sub, (idx.shape[0], nu), minval=-1.0, maxval=1.0)
                out.append(physics.step(model, idx, d, ctrl, FRAME_SKIP))
            return (tuple(out), k), None

        (ds, key), _ = jax.lax.scan(body, (datas, key), None, length=steps)
        return ds

    compile_s, first_s, call_s, bad = _time(jax.jit(run), tuple(p[2] for p in parts), repeats,
                                            aux=tuple((t.model, idx) for t, idx, _ in parts))
    sizes = [f"{t.layout.num_slots}b/{t.mj_model.npair}p" for t in templates]
    return compile_s, first_s, call_s, bad, sum(shares), sizes


def torso_child_buckets(robots, g: int):
    """Robots grouped by the torso's number of children; neighbouring counts merged until g."""
    counts = {}
    for i, r in enumerate(robots):
        counts.setdefault(len(r.children(0)), []).append(i)
    groups = [counts[c] for c in sorted(counts)]
    while len(groups) > g:
        j = min(range(len(groups) - 1), key=lambda i: len(groups[i]) + len(groups[i + 1]))
        groups[j:j + 2] = [groups[j] + groups[j + 1]]
    return groups


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    default_dir = Path(__file__).resolve().parents[1] / "unimals" / "data" / "train"
    p.add_argument("--robots", default=str(default_dir))
    p.add_argument("--limit", type=int, default=None)
    p.add_argument("--envs", type=int, nargs="+", default=[4096, 16384])
    p.add_argument("--steps", type=int, default=50, help="control steps per timed call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--variants", nargs="+", default=["native", "default"])
    p.add_argument("--json", default=None, help="also write the rows to this file")
    args = p.parse_args()

    robots = load_robot_dir(args.robots, limit=args.limit)
    largest = max(robots, key=lambda r: (len(r.limbs), r.dof, r.name))
    t0 = time.perf_counter()
    template = build_template(robots, max_contacts=None)
    build_s = time.perf_counter() - t0
    s = template.summary()
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}, "
          f"mujoco {mujoco.__version__}, {platform.node()}, {datetime.date.today()}")
    print(f"robots: {len(robots)} from {args.robots}; largest {largest.name} ({len(largest.limbs)} bodies, "
          f"{largest.dof} dof); template {s['template_bodies']} bodies, {s['template_dofs']} dofs, "
          f"{s['contact_pairs']} pairs; template build {build_s:.1f} s")
    rows = []
    for n in args.envs:
        for v in args.variants:
            sizes = ""
            if v == "native":
                c, f, t, bad = bench_native(largest, n, args.steps, args.repeats)
            elif v.startswith("nativels"):
                c, f, t, bad = bench_native(largest, n, args.steps, args.repeats, ls_iterations=int(v[8:]))
            elif v.startswith("nativeiter"):
                c, f, t, bad = bench_native(largest, n, args.steps, args.repeats, int(v[10:]))
            elif v == "default":
                c, f, t, bad = bench_template(template, n, args.steps, args.repeats)
            elif v == "nocap":
                c, f, t, bad = bench_template(build_template(robots, cap_self_pairs=False, max_contacts=None), n, args.steps, args.repeats)
            elif v.startswith("cap"):
                cap = "exact" if v == "capexact" else int(v[3:])
                c, f, t, bad = bench_template(build_template(robots, max_contacts=cap), n, args.steps, args.repeats,
                                              ls_iterations=10)
            elif v.startswith("ls"):
                c, f, t, bad = bench_template(template, n, args.steps, args.repeats, ls_iterations=int(v[2:]))
            elif v.startswith("solver"):
                c, f, t, bad = bench_template(template, n, args.steps, args.repeats, int(v[6:]), ls_iterations=10)
            elif v.startswith("iter"):
                c, f, t, bad = bench_template(template, n, args.steps, args.repeats, int(v[4:]))
            elif v == "warp" or v.startswith("warpls"):
                ls = int(v[6:]) if v != "warp" else None
                c, f, t, bad = bench_template(template, n, args.steps, args.repeats, ls_iterations=ls, backend="warp")
            elif v.startswith("buckets"):
                groups = torso_child_buckets(robots, int(v[7:]))
                c, f, t, bad, n_eff, sizes = bench_buckets(robots, groups, n, args.steps, args.repeats)
                sizes = " ".join(sizes)
            else:
                raise SystemExit(f"unknown variant {v!r}")
            sps = n * args.steps / t
            rows.append(dict(variant=v, envs=n, robots=1 if v.startswith("native") else len(robots), steps_per_s=sps,
                             compile_s=c, first_call_s=f, call_s=t, nonfinite=bad, note=sizes,
                             device=jax.devices()[0].device_kind))
            if args.json:  # after every row: a run cut short keeps what it measured
                Path(args.json).write_text(json.dumps(rows, indent=2))
            print(f"  {v:>12} N={n:>6}: {sps:12,.0f} env steps/s  compile {c:6.1f} s  first call {f:6.1f} s  "
                  f"call {t:6.2f} s  "
                  f"non-finite envs {bad} {sizes}", flush=True)
    print("\n| variant | envs | env steps/s | vs native | compile s | first call s | notes |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        base = next((b for b in rows if b["variant"] == "native" and b["envs"] == r["envs"]), None)
        ratio = f"{r['steps_per_s'] / base['steps_per_s']:.2f}" if base else "-"
        print(f"| {r['variant']} | {r['envs']} | {r['steps_per_s']:,.0f} | {ratio} | {r['compile_s']:.1f} | "
              f"{r['first_call_s']:.1f} | {r['note']} |")


if __name__ == "__main__":
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    main()
