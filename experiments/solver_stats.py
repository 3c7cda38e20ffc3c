"""How many constraint-solver and line-search iterations MuJoCo C needs on the robots.

MJX's JAX solver under vmap runs its line search for all ``opt.ls_iterations`` (MuJoCo's
default: 50) on every solver iteration, and its solver loop until the slowest env of the batch
has converged, where MuJoCo C stops each as soon as it is done. This counts what C needs, per
physics substep, on random-action episodes of every robot (``mjData.solver_niter`` and the
largest ``mjData.solver[i].neval`` of the step), to choose ``EnvConfig.ls_iterations``, and how
many contacts enter its constraint problem, to choose a contact cap (``EnvConfig.max_contacts``).

With ``--mjx-envs N`` it counts the other half too, on the env's own physics: N envs of the
padded template (env i runs robot i mod K, float32, the env's line-search cap) stepped by
`mmjax.physics.step` under vmap from a reset, random actions. Each env's solver iterations per
substep are read out of MJX's solver loop while it is traced (its loop state, through a debug
callback; nothing of the physics changes), grouped by substep; the batch's loop runs as many
iterations as its slowest env, so the table compares that with what the envs need on average.

    python experiments/solver_stats.py --robots ../shared/unimals_100/train --episodes 2 --steps 300
    python experiments/solver_stats.py --robots ../shared/unimals_100/train --mjx-envs 256 --steps 100
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import sys
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from unimals.robot import load_robot_dir, native_mjcf  # noqa: E402

FRAME_SKIP = 4


def robot_counts(robot, episodes: int, steps: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(solver iterations, max line-search evaluations, contacts in the constraint problem) per
    substep of one robot; the last is what a contact cap (``--env.max-contacts N``) must hold."""
    m = mujoco.MjModel.from_xml_string(native_mjcf(robot, ground_z=1.0))
    d = mujoco.MjData(m)
    niter, neval, ncon = [], [], []
    for _ in range(episodes):
        mujoco.mj_resetData(m, d)
        for t in range(steps * FRAME_SKIP):
            if t % FRAME_SKIP == 0:
                d.ctrl[:] = rng.uniform(-1.0, 1.0, m.nu)
            mujoco.mj_step(m, d)
            n = int(d.solver_niter[0])
            niter.append(n)
            ncon.append(int(np.sum(d.contact.efc_address[:d.ncon] >= 0)))
            if n:
                neval.append(max(int(d.solver[i].neval) for i in range(min(n, len(d.solver)))))
    return np.asarray(niter), np.asarray(neval), np.asarray(ncon)


@contextlib.contextmanager
def counting_mjx_solver(record):
    """While tracing inside this context, every MJX constraint solve calls
    ``record(time, solver_niter)`` at run time (per env under vmap). MJX's solve keeps its
    iteration count in its while loop's state only, so the loop's result is caught as it leaves
    `jax.lax.while_loop` and reported by the solve that ran it."""
    import jax
    from mujoco.mjx._src import solver

    orig_solve, orig_while, caught = solver.solve, jax.lax.while_loop, []

    def while_loop(cond, body, init):
        out = orig_while(cond, body, init)
        if isinstance(init, solver.Context):
            caught.append(out.solver_niter)
        return out

    def solve(m, d):
        out = orig_solve(m, d)
        # with opt.iterations == 1 MJX runs the loop's body once, without a while loop
        jax.debug.callback(record, d.time, caught.pop() if caught else 1)
        return out

    solver.solve, jax.lax.while_loop = solve, while_loop
    try:
        yield
    finally:
        solver.solve, jax.lax.while_loop = orig_solve, orig_while


def mjx_batch_counts(robots, num_envs: int, steps: int, seed: int) -> tuple[np.ndarray, int]:
    """(substeps, num_envs) solver iterations of each env at each substep on the padded template."""
    import jax
    from bench_env import reset_batch

    from mmjax import physics
    from mmjax.config import EnvConfig
    from mmjax.template import build_template

    template = build_template(robots)
    model = physics.prepare(template, ls_iterations=EnvConfig().ls_iterations)
    data, idx = reset_batch(template, num_envs, model, seed=seed)
    by_time = collections.defaultdict(list)
    record = lambda t, n: by_time[round(float(t), 9)].append(int(n))  # noqa: E731

    def rollout(data, key):
        def body(d, k):
            ctrl = jax.random.uniform(k, (num_envs, template.mj_model.nu), minval=-1.0, maxval=1.0)
            return physics.step(model, idx, d, ctrl, FRAME_SKIP), None

        return jax.lax.scan(body, data, jax.random.split(key, steps))[0]

    with counting_mjx_solver(record), physics.matmul_precision("highest"):
        jax.block_until_ready(jax.jit(rollout)(data, jax.random.key(seed + 1)))
    counts = [by_time[t] for t in sorted(by_time)]
    if any(len(c) != num_envs for c in counts):
        raise RuntimeError(f"expected {num_envs} solves per substep, got {sorted({len(c) for c in counts})}")
    return np.asarray(counts), template.summary()["template_dofs"]


def print_mjx_table(counts: np.ndarray) -> None:
    """Per substep: what the envs need and what the batch's loop runs, for sub-batches too."""
    substeps, n = counts.shape
    print("| envs per batch | per-env iterations: mean / p99 / max | the batch's loop: mean / max "
          "| loop iterations per needed one |")
    print("| --- | --- | --- | --- |")
    sizes = sorted({s for s in (1, 16, 64, 256, 1024, n) if s <= n})
    for size in sizes:
        groups = counts[:, : n // size * size].reshape(substeps, n // size, size)
        loop = groups.max(axis=-1)
        print(f"| {size} | {counts.mean():.2f} / {np.percentile(counts, 99):.0f} / {counts.max()} | "
              f"{loop.mean():.2f} / {loop.max()} | {loop.mean() / counts.mean():.2f} |")


def compaction_work(counts: np.ndarray, first: int, chunk: int) -> float:
    """The solver work of a loop that stops per env, as a fraction of the batched loop's: every
    env runs the first ``first`` iterations together, then the envs still running are gathered
    (in env order) into chunks of ``chunk`` envs, each chunk looping until its own slowest env
    has converged. Work is counted in env-iterations (the batched loop: every env for as many
    iterations as the slowest one); chunks have a fixed size (static shapes), so the last one of
    a substep is counted full. Gathers and scatters, and chunks too small to fill the device,
    are not counted, so this bounds the gain from above."""
    substeps, n = counts.shape
    batched = n * counts.max(axis=1).sum()
    if batched == 0:  # no substep ran the solver
        return 1.0
    work = n * np.minimum(counts.max(axis=1), first).sum()
    for row in counts:
        left = row[row > first] - first
        for i in range(0, len(left), chunk):
            work += chunk * left[i:i + chunk].max()
    return float(work / batched)


def print_compaction_table(counts: np.ndarray, firsts=(2, 3, 4, 5, 6), chunks=(32, 128, 256, 512)) -> None:
    """`compaction_work` for a grid of (first, chunk), and the share of envs still running."""
    n = counts.shape[1]
    chunks = [c for c in chunks if c < n]
    print("\nA loop that stops per env (all envs for the first k iterations, then the envs still running in "
          "chunks): its solver work as a fraction of the batched loop's (env-iterations; an upper bound of the gain)")
    print("| first k | envs still running after k (mean / max per substep) | "
          + " | ".join(f"chunks of {c}" for c in chunks) + " |")
    print("| --- | --- | " + " | ".join("---" for c in chunks) + " |")
    for k in firsts:
        running = (counts > k).sum(axis=1)
        cells = " | ".join(f"{compaction_work(counts, k, c):.2f}" for c in chunks)
        print(f"| {k} | {running.mean():.0f} / {running.max()} of {n} | {cells} |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", required=True, help="folder with xml/NAME.xml")
    p.add_argument("--limit", type=int, default=None)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--steps", type=int, default=300, help="control steps per episode (4 substeps each)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mjx-envs", type=int, default=0,
                   help="count MJX's batched solver loop on the padded template with this many envs instead")
    p.add_argument("--save-counts", default=None, help="with --mjx-envs: write the (substeps, envs) counts to this .npy")
    p.add_argument("--from-counts", default=None, help="read counts saved by --save-counts instead of running")
    args = p.parse_args(argv)
    if args.from_counts:
        counts = np.load(args.from_counts)
        print(f"counts of {counts.shape[1]} envs x {counts.shape[0]} substeps from {args.from_counts}")
        print_mjx_table(counts)
        print_compaction_table(counts)
        return 0
    if args.episodes < 1 or args.steps < 1 or args.mjx_envs < 0:
        raise SystemExit("--episodes and --steps must be positive, --mjx-envs not negative")
    robots = load_robot_dir(args.robots, limit=args.limit)
    if args.mjx_envs:
        import jax

        counts, dofs = mjx_batch_counts(robots, args.mjx_envs, args.steps, args.seed)
        print(f"{len(robots)} robots from {args.robots} in one {dofs}-dof template, {args.mjx_envs} envs x "
              f"{args.steps} control steps ({counts.shape[0]} substeps) from a reset, MJX on "
              f"{jax.default_backend()}, jax {jax.__version__}")
        print_mjx_table(counts)
        print_compaction_table(counts)
        if args.save_counts:
            np.save(args.save_counts, counts)
        return 0
    rng = np.random.default_rng(args.seed)
    niter, neval, ncon = (np.concatenate(x) for x in zip(*(robot_counts(r, args.episodes, args.steps, rng)
                                                             for r in robots)))
    print(f"{len(robots)} robots from {args.robots}, {len(niter)} substeps, MuJoCo {mujoco.__version__}")
    print("| per substep | mean | p99 | max |")
    print("| --- | --- | --- | --- |")
    for name, a in (("solver iterations", niter), ("line-search evaluations (most in one iteration)", neval),
                    ("contacts in the constraint problem", ncon)):
        print(f"| {name} | {a.mean():.2f} | {np.percentile(a, 99):.0f} | {a.max()} |")
    print(f"substeps with more than 16 / 24 / 32 contacts: {(ncon > 16).sum()} / {(ncon > 24).sum()} / {(ncon > 32).sum()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
