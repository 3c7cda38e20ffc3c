"""The paper's baselines / ablations figure: train a set of variants over seeds with the same
budget, then plot the mean return against env steps (mean over seeds, +-1 standard deviation
band) and tabulate the final returns.

    # CPU, minutes: 3 variants x 2 seeds of the smoke preset on flat terrain
    python experiments/sweep_baselines.py --variants metamorph mlp nm --seeds 0 1 \\
        --out runs/baselines -- --preset smoke --task ft
    # GPU, the paper's comparison at full size (each run 1e8 steps)
    python experiments/sweep_baselines.py --variants metamorph mlp per_robot_mlp gnn nm npe hpe ao nmt \\
        --seeds 0 1 2 --out runs/baselines_ft -- --preset default --task ft
    python experiments/sweep_baselines.py --out runs/baselines_ft --plot-only   # redraw only
    # in pieces of 9 minutes (e.g. one device call each): the same command again goes on
    python experiments/sweep_baselines.py --variants metamorph mlp gnn nm --seeds 0 --parallel 4 \
        --time-limit-min 9 --out runs/baselines_1e7 -- --preset default --task ft --total-steps 10000000

Variants are the names of `mmjax.config.VARIANTS` (each a few `python -m mmjax.train` flags).
Everything after ``--`` is given to every run first (preset, task, robots, budget), so all
variants share one configuration except their own flags and are trained by the same loop. Run
(variant, seed) is ``python -m mmjax.train <common flags> <variant flags> --seed S --out
OUT/VARIANT/seed_S``, in this process or, with ``--subprocess``, in a fresh one each (GPU
memory is freed between runs). A finished run is skipped and an unfinished one resumed, so a
sweep can simply be started again after an interruption; a larger ``--total-steps`` after
``--`` goes on with finished runs to the new budget; ``--time-limit-min`` bounds one call of
it, resumed runs included.

Outputs in OUT: ``baselines.png`` (the figure), ``final_returns.md`` (one row per variant:
mean +- std over seeds of the final return, the seeds' values, their last periodic evaluation,
parameters) and ``final_returns.csv`` (one row per run). The curve is each run's
``reference_mean_return`` column, the reference's training figure (per robot the mean of its
last 10 episode returns, averaged over all robots; undefined until every robot has finished an
episode), ``mean_return`` for runs written before that column existed; a run's final return is
the mean of that column over its last ``--final-fraction`` of iterations (at least one). The
figure lags the policy by the iterations an episode spans, the same for every variant of one
shape; the periodic evaluation (``eval_return``, one fresh episode per robot) does not.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import functools
import math
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # runnable as a script from anywhere
    sys.path.insert(0, str(REPO))

from mmjax.config import VARIANTS, load_json  # noqa: E402
from mmjax.model import parameter_counts  # noqa: E402
from mmjax.policy import model_spec  # noqa: E402
from mmjax.metrics import latest_evaluation, read_csv, reference_column, run_state, table_cell  # noqa: E402
from mmjax import train  # noqa: E402


def run_dir(out: Path, variant: str, seed: int) -> Path:
    return out / variant / f"seed_{seed}"


def train_args(common: list[str], variant: str, seed: int, out: Path) -> list[str]:
    return [*common, *VARIANTS[variant], "--seed", str(seed), "--out", str(out)]


BUDGET_FLAGS = ("--total-steps", "--ppo.total-env-steps")


def resume_args(common: list[str], path: Path) -> list[str]:
    """`--resume PATH`, with the sweep's budget flag when one is given after ``--`` (a larger
    budget goes on with a finished run; without one a run keeps its own)."""
    budget: list[str] = []
    for i, a in enumerate(common):
        if a in BUDGET_FLAGS and i + 1 < len(common):
            budget = [a, common[i + 1]]
        elif a.startswith(tuple(f + "=" for f in BUDGET_FLAGS)):
            budget = [a]
    return ["--resume", str(path), *budget]


def launch(args: list[str], in_subprocess: bool) -> int:
    if in_subprocess:
        return subprocess.call([sys.executable, "-m", "mmjax.train", *args], cwd=REPO)
    return train.main(args)


def run_sweep(variants: list[str], seeds: list[int], out: Path, common: list[str],
              in_subprocess: bool = False, log=print, parallel: int = 1,
              time_limit_min: float = 0.0) -> list[Path]:
    """Train every (variant, seed) not finished yet; returns the run folders. With parallel > 1,
    up to that many runs at once, each in its own process logging to OUT/VARIANT/seed_S.log
    (on one GPU their compiles overlap on the host's cores and the device is shared, so compare
    their curves by env steps, not by wall time).

    time_limit_min > 0 bounds the whole sweep: each run is started with the minutes left (its
    trainer checkpoints and stops there), a run is not started with less than
    `mmjax.train.MIN_START_MIN` left, and calling the sweep again resumes where it stopped. This is how a
    sweep longer than one job (a device call, a queue slot) is run in pieces."""
    deadline = time.monotonic() + 60.0 * time_limit_min if time_limit_min > 0 else None
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variants {unknown}; choose from {', '.join(VARIANTS)}")
    if parallel < 1:
        raise SystemExit(f"--parallel must be >= 1, got {parallel}")
    out.mkdir(parents=True, exist_ok=True)
    folders, todo = [], []
    for variant in variants:
        for seed in seeds:
            path = run_dir(out, variant, seed)
            folders.append(path)
            resume = resume_args(common, path)
            try:
                iterations = (train.parse_args(resume).config.ppo.num_iterations
                              if (path / "config.json").exists() else None)
            except train.ConfigError as e:
                raise SystemExit(f"[sweep] {variant} seed {seed}: {e}") from None
            state = run_state(path, iterations)
            if state == "finished":
                log(f"[sweep] {variant} seed {seed}: finished, skipped")
                continue
            args = resume if state == "partial" else train_args(common, variant, seed, path)
            log(f"[sweep] {variant} seed {seed}: python -m mmjax.train {' '.join(args)}")
            todo.append((variant, seed, path, args))

    def timed(variant, seed, args):
        """args with the minutes left, or None when too few are left to start the run."""
        left, start = train.minutes_left(deadline)
        if not start:
            log(f"[sweep] {variant} seed {seed}: not started, {max(left, 0):.1f} min of the time limit left "
                "(run the sweep again to go on)")
            return None
        return [*args, "--time-limit-min", f"{left:.2f}"] if deadline is not None else args

    if parallel == 1:
        for variant, seed, _, args in todo:
            args = timed(variant, seed, args)
            if args is None:
                continue
            code = launch(args, in_subprocess)
            if code != 0:
                raise SystemExit(f"[sweep] {variant} seed {seed} failed with exit status {code}")
        return folders

    def launch_logged(job):
        variant, seed, path, args = job
        args = timed(variant, seed, args)
        if args is None:
            return 0
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path.parent / f"{path.name}.log", "a") as f:
            return subprocess.call([sys.executable, "-m", "mmjax.train", *args, "--progress", "False"],
                                   cwd=REPO, stdout=f, stderr=subprocess.STDOUT)

    with cf.ThreadPoolExecutor(parallel) as ex:
        codes = list(ex.map(launch_logged, todo))
    failed = [f"{v} seed {s} (exit {c}, log {p.parent / (p.name + '.log')})"
              for (v, s, p, _), c in zip(todo, codes) if c != 0]
    if failed:
        raise SystemExit(f"[sweep] failed: {'; '.join(failed)}")
    return folders


# --------------------------------------------------------------------------------------------
# Aggregation
# --------------------------------------------------------------------------------------------


def final_return(rows: list[dict], fraction: float, column: str = "reference_mean_return") -> float:
    """Mean of `column` over the last `fraction` of the rows (at least one), NaNs skipped."""
    if not rows:
        return math.nan
    tail = rows[-max(1, int(round(fraction * len(rows)))):]
    values = np.array([r.get(column, math.nan) for r in tail], float)
    return float(np.nanmean(values)) if np.isfinite(values).any() else math.nan


def last_evaluation(rows: list[dict]) -> tuple[float, int | None]:
    """The run's latest periodic evaluation (``eval_return``) and its env steps; (NaN, None) if none."""
    row = latest_evaluation(rows)
    return (float(row["eval_return"]), int(row["env_steps"])) if row else (math.nan, None)


def parameter_count(path: Path) -> int | None:
    try:
        return parameter_counts(model_spec(path, load_json(path / "config.json")))["total"]
    except Exception:  # noqa: BLE001 - a table cell, not worth failing the report for
        return None


def collect(out: Path, variants: list[str] | None = None, fraction: float = 0.1) -> dict:
    """{variant: {"seeds": [...], "steps": (n,), "curves": (S, n), "final": [...], "evals": [(return,
    env steps), ...], "columns": the metrics.csv columns read, "env_steps": [...], "params": int}}
    from the runs under OUT (all variants found there, or the given ones in that order). Curves
    of a variant are cut to its shortest run."""
    found = sorted(p.name for p in out.iterdir() if p.is_dir() and any(p.glob("seed_*/metrics.csv")))
    order = [v for v in (variants or []) if v in found] + [v for v in found if v not in (variants or [])]
    result = {}
    for variant in order:
        runs = sorted((out / variant).glob("seed_*/metrics.csv"), key=lambda p: int(p.parent.name[5:]))
        seeds, curves, finals, evals, columns, steps, ends = [], [], [], [], set(), None, []
        for csv_path in runs:
            header, rows = read_csv(csv_path)
            if not rows:
                continue
            column = reference_column(header)
            columns.add(column)
            seeds.append(int(csv_path.parent.name[5:]))
            curves.append(np.array([r.get(column, math.nan) for r in rows], float))
            finals.append(final_return(rows, fraction, column))
            evals.append(last_evaluation(rows))
            run_steps = np.array([r["env_steps"] for r in rows], float)
            ends.append(int(run_steps[-1]))
            steps = run_steps if steps is None or len(run_steps) < len(steps) else steps
        if not seeds:
            continue
        n = min(len(c) for c in curves)
        result[variant] = {
            "seeds": seeds,
            "steps": steps[:n],
            "curves": np.stack([c[:n] for c in curves]),
            "final": finals,
            "evals": evals,
            "columns": sorted(columns),
            "env_steps": ends,
            "params": parameter_count(runs[0].parent),
        }
    return result


def _mean_std(values) -> tuple[float, float]:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not len(v):
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def write_tables(results: dict, out: Path) -> tuple[Path, Path]:
    md, csv_path = out / "final_returns.md", out / "final_returns.csv"
    lines = ["| variant | flags | final return (mean ± std) | seeds | per seed | last eval_return per seed (at env steps) "
             "| env steps per seed | parameters |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for variant, r in results.items():
        mean, std = _mean_std(r["final"])
        flags = " ".join(VARIANTS.get(variant, ())) or "(default)"
        per_seed = ", ".join(table_cell(x, "{:.2f}") for x in r["final"])
        evals = ", ".join(f"{v:.2f} ({n:,})" if n is not None else "-" for v, n in r["evals"])
        params = f"{r['params']:,}" if r["params"] is not None else "?"
        steps = ", ".join(f"{n:,}" for n in r["env_steps"])
        final = f"{mean:.2f} ± {std:.2f}" if math.isfinite(mean) else "-"  # not every robot has an episode yet
        lines.append(f"| {variant} | `{flags}` | {final} | {len(r['seeds'])} | {per_seed} "
                     f"| {evals} | {steps} | {params} |")
    md.write_text("\n".join(lines) + "\n")
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["variant", "seed", "final_return", "eval_return", "eval_env_steps", "env_steps", "parameters"])
        for variant, r in results.items():
            for seed, value, (ev, ev_steps), n in zip(r["seeds"], r["final"], r["evals"], r["env_steps"]):
                w.writerow([variant, seed, value, ev, "" if ev_steps is None else ev_steps, n, r["params"]])
    return md, csv_path


def plot(results: dict, out: Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = out / "baselines.png"
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for variant, r in results.items():
        with warnings.catch_warnings():  # NaN until every robot has finished an episode
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(r["curves"], axis=0)
            std = np.nanstd(r["curves"], axis=0)
        line, = ax.plot(r["steps"], mean, label=f"{variant} ({len(r['seeds'])} seed{'s' if len(r['seeds']) != 1 else ''})")
        ax.fill_between(r["steps"], mean - std, mean + std, color=line.get_color(), alpha=0.2, linewidth=0)
    ax.set_xlabel("env steps")
    read = sorted({c for r in results.values() for c in r["columns"]})
    ax.set_ylabel(" / ".join(read) + " (last 10 episodes per robot)")
    ax.set_title(title or out.name)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def report(out: Path, variants: list[str] | None = None, fraction: float = 0.1, log=print,
           title: str = "") -> dict:
    results = collect(out, variants, fraction)
    if not results:
        raise SystemExit(f"no runs with metrics.csv under {out}")
    md, csv_path = write_tables(results, out)
    figure = plot(results, out, title)
    log(md.read_text().rstrip())
    ends = {n for r in results.values() for n in r["env_steps"]}
    if len(ends) > 1:
        log(f"[sweep] the runs end at different env steps ({min(ends):,} to {max(ends):,}): not an equal "
            "budget yet, so the final returns are not comparable (run the sweep again to go on)")
    log(f"[sweep] wrote {figure}, {md}, {csv_path}")
    return results


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    common: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, common = argv[:i], argv[i + 1:]
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", nargs="+", default=["metamorph", "mlp"],
                        help=f"names of mmjax.config.VARIANTS: {', '.join(VARIANTS)}")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--out", required=True, help="sweep folder: OUT/VARIANT/seed_S per run, figure and tables")
    parser.add_argument("--subprocess", action="store_true", help="each run in its own process")
    parser.add_argument("--parallel", type=int, default=1,
                        help="runs at once, each in its own process (one GPU: overlapping compiles)")
    parser.add_argument("--plot-only", action="store_true", help="only aggregate the runs under OUT")
    parser.add_argument("--title", default="", help="the figure's title (default: the sweep folder's name)")
    parser.add_argument("--final-fraction", type=float, default=0.1,
                        help="final return = mean over this last fraction of iterations")
    parser.add_argument("--time-limit-min", type=float, default=0.0,
                        help="stop the whole sweep after this many minutes (every run checkpoints; "
                             "run the sweep again to resume); 0 = none")
    args = parser.parse_args(argv)
    out = Path(args.out)
    given = functools.partial(train.flag_given, common)
    if given("--out") or given("--seed"):
        parser.error("--out and --seed are set per run by the sweep; do not give them after --")
    if given("--time-limit-min"):
        parser.error("give --time-limit-min before -- (it bounds the whole sweep, resumed runs included)")
    if not args.plot_only:
        run_sweep(args.variants, args.seeds, out, common, args.subprocess, parallel=args.parallel,
                  time_limit_min=args.time_limit_min)
    report(out, args.variants, args.final_fraction, title=args.title)
    return 0


if __name__ == "__main__":
    sys.exit(main())
