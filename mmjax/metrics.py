"""Per-iteration metrics of a training run: `metrics.csv`, TensorBoard events, `curve.png`.

`MetricsLogger.log(row)` appends one row per iteration (flat dict of numbers; per-robot arrays
become columns `robot_return/K`, ...) to OUT/metrics.csv, flushed at once, and writes the
scalars to OUT/tb. On resume `truncate_after(iteration)` drops the rows a killed run wrote after
its last checkpoint, and TensorBoard is told to purge them too, so a resumed run's files read as
one uninterrupted run.

    python -m mmjax.metrics plot OUT      # (re)draws OUT/curve.png from OUT/metrics.csv
    python -m mmjax.metrics sessions OUT  # a table of the run's sessions (OUT/summary.json)
    python -m mmjax.metrics compare A B --labels a b --out ab.png   # curves, and ab.md: a table
                                                                   # of the runs at equal env steps
    python -m mmjax.metrics robots OUT --at 500 1000 --out robots.png   # the spread over robots
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from mmjax.config import load_json
from mmjax.files import write_csv, write_text

# Columns that depend on wall-clock time: everything else is reproducible exactly on CPU.
TIMING_COLUMNS = ("time_s", "steps_per_s", "iteration_s")

# Per-robot arrays of the iteration's metrics and their CSV column prefixes.
PER_ROBOT = {
    "robot_return": "return",
    "robot_length": "length",
    "robot_episodes": "episodes",
    "robot_probs": "prob",
}

# The scalars sent to TensorBoard, grouped by tag prefix.
TB_GROUPS = {
    "return": ("reference_mean_return", "eval_return", "mean_return", "median_return", "episode_return_mean",
               "episode_return_median"),
    "episode": ("mean_episode_length", "episode_length_mean", "episodes", "terminated_fraction"),
    "loss": ("loss", "policy_loss", "value_loss", "entropy"),
    "ppo": ("approx_kl", "clip_fraction", "learning_rate", "explained_variance", "gradient_steps",
            "early_stopped", "first_step_approx_kl", "value_mean", "step_reward_mean"),
    "perf": ("steps_per_s", "iteration_s"),
}


# Leading CSV columns, in this order; the other scalars follow alphabetically, then per robot.
FIRST_COLUMNS = (
    "reference_mean_return", "eval_return", "eval_length", "mean_return", "median_return", "mean_episode_length", "episode_return_mean",
    "episode_return_median", "episode_length_mean", "episodes", "terminated_fraction",
    "robots_with_episodes", "step_reward_mean", "loss", "policy_loss", "value_loss", "entropy",
    "approx_kl", "clip_fraction", "learning_rate", "explained_variance", "gradient_steps",
    "early_stopped",
)


def flatten_metrics(metrics: Mapping[str, Any], robot_names: list[str] | None = None) -> dict[str, float]:
    """Device-fetched metrics (numpy scalars and (K,) arrays) as one flat row of floats."""
    row: dict[str, float] = {}
    names = [n for n in FIRST_COLUMNS if n in metrics]
    names += sorted(n for n in metrics if n not in FIRST_COLUMNS and n not in PER_ROBOT)
    names += [n for n in PER_ROBOT if n in metrics]
    for name in names:
        value = metrics[name]
        value = np.asarray(value)
        if name in PER_ROBOT:
            prefix = PER_ROBOT[name]
            for k, v in enumerate(value.reshape(-1)):
                label = robot_names[k] if robot_names else str(k)
                row[f"{prefix}/{label}"] = float(v)
        elif value.ndim == 0:
            row[name] = value.item() if value.dtype.kind in "iub" else float(value)
        # other arrays are not logged
    return row


def _format(v) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)  # empty = not measured (read back as NaN)
    return str(int(v)) if isinstance(v, (bool, np.bool_)) else str(v)


def read_csv(path: str | Path) -> tuple[list[str], list[dict[str, float]]]:
    """Header and rows (as floats) of a metrics CSV; incomplete or unparsable lines (a killed
    writer's last line) are skipped."""
    path = Path(path)
    if not path.exists():
        return [], []
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            header = next(reader)
        except StopIteration:
            return [], []
        rows = []
        for line in reader:
            if len(line) != len(header):
                continue
            try:
                rows.append({h: float(v) if v != "" else math.nan for h, v in zip(header, line)})
            except ValueError:
                continue
    return header, rows


def _write_rows(path: Path, header: list[str], rows: list[dict[str, float]]) -> None:
    """Rewrite a metrics CSV atomically; cells a row lacks are left empty."""
    write_csv(path, header, ([_format(_intify(h, r.get(h, math.nan))) for h in header] for r in rows))


class MetricsLogger:
    """Appends rows to OUT/metrics.csv and scalars to OUT/tb (tensorboardX, optional)."""

    def __init__(self, out_dir: str | Path, tensorboard: bool = True, purge_step: int | None = None):
        self.out_dir = Path(out_dir)
        self.csv_path = self.out_dir / "metrics.csv"
        self.header: list[str] | None = None
        existing, _ = read_csv(self.csv_path)
        if existing:
            self.header = existing
        self._file = None
        self.tb = None
        if tensorboard:
            try:  # optional: TensorBoard events only where it is installed
                from tensorboardX import SummaryWriter
            except ImportError:
                warnings.warn("tensorboardX is not installed: no TensorBoard events (pip install tensorboardX)")
            else:
                self.tb = SummaryWriter(str(self.out_dir / "tb"), purge_step=purge_step, flush_secs=30)

    def truncate_after(self, iteration: int) -> None:
        """Keep only the rows of iterations <= `iteration` (rewritten atomically)."""
        header, rows = read_csv(self.csv_path)
        if not header:
            return
        _write_rows(self.csv_path, header, [r for r in rows if r["iteration"] <= iteration])
        self.header = header

    def log(self, row: dict[str, float]) -> None:
        if self._file is None:
            new = self.header is None
            if new:
                self.header = list(row)
            self._file = open(self.csv_path, "a", newline="")
            self._writer = csv.writer(self._file)
            if new:
                self._writer.writerow(self.header)
        missing = [h for h in row if h not in self.header]
        if missing:  # a run resumed by a newer version: the new columns, empty in the old rows
            self._extend_header(missing)
        self._writer.writerow([_format(row.get(h, float("nan"))) for h in self.header])
        self._file.flush()
        if self.tb is not None:
            step = int(row["iteration"])
            for group, names in TB_GROUPS.items():
                for name in names:
                    v = row.get(name)
                    if v is not None and not (isinstance(v, float) and math.isnan(v)):
                        self.tb.add_scalar(f"{group}/{name}", v, step)

    def _extend_header(self, names: list[str]) -> None:
        self.close_csv()
        _, rows = read_csv(self.csv_path)
        self.header = [*self.header, *names]
        _write_rows(self.csv_path, self.header, rows)
        self._file = open(self.csv_path, "a", newline="")
        self._writer = csv.writer(self._file)

    def close_csv(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()
        if self.tb is not None:
            self.tb.flush()

    def close(self) -> None:
        self.close_csv()
        if self.tb is not None:
            self.tb.close()
            self.tb = None


_INT_COLUMNS = ("iteration", "env_steps", "episodes", "gradient_steps", "early_stopped", "robots_with_episodes")


def _intify(name: str, v: float):
    if (name in _INT_COLUMNS or name.startswith("episodes/")) and not math.isnan(v):
        return int(v)
    return v


def pyplot():
    """matplotlib.pyplot with the file-only Agg backend. Imported when a figure is drawn: it is
    slow to import, and the backend must be chosen before pyplot is."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curve(out_dir: str | Path, path: str | Path | None = None) -> Path:
    """Learning curve from OUT/metrics.csv: mean return over robots (each robot's last 10
    episodes) and this iteration's episode returns against env steps; mean episode length."""
    plt = pyplot()
    out_dir = Path(out_dir)
    path = Path(path) if path else out_dir / "curve.png"
    _, rows = read_csv(out_dir / "metrics.csv")
    col = lambda name: np.array([r.get(name, np.nan) for r in rows], float)
    steps = col("env_steps")
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    ax1.plot(steps, col("reference_mean_return"), label="all robots, last 10 episodes each (the reference's figure)")
    ax1.plot(steps, col("mean_return"), label="robots with episodes so far", alpha=0.6, ls="--")
    ax1.plot(steps, col("episode_return_mean"), label="episodes finished this iteration", alpha=0.3)
    ev = col("eval_return")
    if np.isfinite(ev).any():
        keep = np.isfinite(ev)
        ax1.plot(steps[keep], ev[keep], "o-", ms=3, label="periodic evaluation (full episodes, current policy)")
    ax1.set_xlabel("env steps")
    ax1.set_ylabel("episode return")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.plot(steps, col("mean_episode_length"), label="mean over robots (last 10 episodes each)")
    el = col("eval_length")
    if np.isfinite(el).any():
        ax2.plot(steps[np.isfinite(el)], el[np.isfinite(el)], "o-", ms=3, label="periodic evaluation")
    ax2.set_xlabel("env steps")
    ax2.set_ylabel("episode length")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.suptitle(out_dir.name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


COMPARABLE = ("reference_mean_return", "eval_return")


def reference_column(header: Sequence[str]) -> str:
    """The column of a metrics.csv holding the reference's training figure:
    ``reference_mean_return``, or ``mean_return`` in runs written before that column existed."""
    return "reference_mean_return" if "reference_mean_return" in header else "mean_return"


def latest_evaluation(rows: Sequence[Mapping[str, float]]) -> Mapping[str, float] | None:
    """The last row with a periodic evaluation (a finite ``eval_return``), or None."""
    return next((row for row in reversed(rows) if math.isfinite(row.get("eval_return", math.nan))), None)


def _read_runs(runs: Sequence[str | Path], labels: Sequence[str] | None) -> tuple[list[str], list]:
    """The runs' labels (default: their folder names) and their (header, rows) of metrics.csv."""
    labels = list(labels) if labels else [Path(r).name for r in runs]
    if len(labels) != len(runs):
        raise ValueError(f"{len(runs)} runs but {len(labels)} labels")
    return labels, [read_csv(Path(r) / "metrics.csv") for r in runs]


def plot_comparison(runs: Sequence[str | Path], path: str | Path, labels: Sequence[str] | None = None,
                    title: str = "", metrics: Sequence[str] = COMPARABLE,
                    endpoint: tuple[float, float] | None = None) -> Path:
    """`metrics` of several runs against env steps and against wall time (the runs' own
    ``time_s``: setup and compile excluded, sessions of a resumed run summed): by default the
    reference's training figure (solid) and the periodic evaluation (markers), one colour per run.
    Runs written before a column existed fall back to ``mean_return`` for the reference figure.
    ``endpoint`` = (env steps, return) marks a published figure on the env-steps panel."""
    plt = pyplot()
    labels, tables = _read_runs(runs, labels)
    styles = {"reference_mean_return": dict(ls="-"), "eval_return": dict(ls=":", marker="o", ms=3),
              "mean_return": dict(ls="--")}
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for i, (label, (header, rows)) in enumerate(zip(labels, tables)):
        col = lambda name: np.array([r.get(name, np.nan) for r in rows], float)  # noqa: E731
        for name in metrics:
            source = reference_column(header) if name == "reference_mean_return" else name
            y = col(source)
            keep = np.isfinite(y)
            if not keep.any():
                continue
            kw = dict(color=f"C{i}", label=f"{label}: {source}", **styles.get(source, {}))
            ax1.plot(col("env_steps")[keep], y[keep], **kw)
            ax2.plot(col("time_s")[keep] / 60.0, y[keep], **kw)
    if endpoint is not None:
        ax1.plot([endpoint[0]], [endpoint[1]], "k*", ms=10, label=f"published: {endpoint[1]:g} at {endpoint[0]:.3g} steps")
    ax1.set_xlabel("env steps")
    ax2.set_xlabel("training minutes (iterations only)")
    for ax in (ax1, ax2):
        ax.set_ylabel("mean return over robots")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def table_cell(v, spec: str = "{:.1f}") -> str:
    """A table cell: ``v`` formatted, "-" where it is not defined (None or not finite)."""
    return "-" if v is None or not math.isfinite(v) else spec.format(v)


def comparison_table(runs: Sequence[str | Path], labels: Sequence[str] | None = None) -> str:
    """A Markdown table of several runs at equal env steps: the largest ``env_steps`` every run
    has reached, each run read at its last row up to it. Columns: the reference's training figure
    at that row, the latest periodic evaluation up to it (and its env steps), NaN resets per
    iteration (``info_nan_reset``, mean over the rows up to it) and the median of ``steps_per_s``
    over those rows. A column a run does not have reads ``n/a``; a figure not yet defined at that
    row (the reference's before every robot has an episode) reads ``-``."""
    labels, tables = _read_runs(runs, labels)
    empty = [str(r) for r, (_, rows) in zip(runs, tables) if not rows]
    if empty:
        raise ValueError(f"no iterations in {', '.join(empty)}")
    at = min(max(row["env_steps"] for row in rows) for _, rows in tables)
    lines = [f"At {int(at):,} env steps (the furthest all runs reached):", "",
             "| run | iteration | reference_mean_return | eval_return (at env steps) | NaN resets per iteration "
             "| env steps/s (median) |", "| --- | --- | --- | --- | --- | --- |"]
    for label, (header, rows) in zip(labels, tables):
        upto = [row for row in rows if row["env_steps"] <= at]
        last = upto[-1]
        ref = table_cell(last.get("reference_mean_return", math.nan)) if "reference_mean_return" in header else "n/a"
        evaluated = latest_evaluation(upto)
        ev = (f"{evaluated['eval_return']:.1f} ({int(evaluated['env_steps']):,})" if evaluated
              else ("-" if "eval_return" in header else "n/a"))
        nan = table_cell(float(np.mean([row["info_nan_reset"] for row in upto])), "{:.2f}") \
            if "info_nan_reset" in header else "n/a"
        speed = table_cell(float(np.nanmedian([row.get("steps_per_s", math.nan) for row in upto])), "{:,.0f}") \
            if "steps_per_s" in header else "n/a"
        lines.append(f"| {label} | {int(last['iteration'])} | {ref} | {ev} | {nan} | {speed} |")
    return "\n".join(lines)


def run_state(run: str | Path, iterations: int | None = None) -> str:
    """'new' (no config.json), 'finished' (its last session reached the run's last iteration, or
    with `iterations`, that many: a larger budget makes a finished run partial again) or
    'partial' (started, not finished: `--resume` goes on with it)."""
    run = Path(run)
    if not (run / "config.json").exists():
        return "new"
    summary = run / "summary.json"
    sessions = json.loads(summary.read_text()) if summary.exists() else []
    if not sessions:
        return "partial"
    last = sessions[-1]
    done = last["iterations"][1] >= iterations if iterations is not None else last.get("finished")
    return "finished" if done else "partial"


def sessions_table(run: str | Path) -> str:
    """A Markdown table of a run's sessions, one row per entry of OUT/summary.json (a first
    session and each --resume): iterations and env steps at its end, the device, its compile
    seconds and its seconds after the compile, its median env steps/s and the reference's figure
    at its end; then a row of totals. What a long run spanning machines records of every resume."""
    path = Path(run) / "summary.json"
    if not path.is_file():
        raise ValueError(f"no summary.json in {run} (it is written when a session ends)")
    sessions = json.loads(path.read_text())
    if not sessions:
        raise ValueError(f"no sessions in {path}")
    _, rows = read_csv(Path(run) / "metrics.csv")
    batch = rows[0]["env_steps"] / rows[0]["iteration"] if rows else math.nan
    lines = ["| session | iterations | env steps at its end | device | compile s | training s | env steps/s (median) "
             "| reference_mean_return at its end |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for i, sess in enumerate(sessions, 1):
        start, done = sess["iterations"]
        lines.append(f"| {i} | {start}-{done} | {table_cell(done * batch, '{:,.0f}')} | {sess['device']} "
                     f"| {table_cell(sess['compile_s'])} | {table_cell(sess['session_s'])} "
                     f"| {table_cell(sess['steps_per_s_median'], '{:,.0f}')} | {table_cell(sess['reference_mean_return'])} |")
    total = lambda key: sum(s[key] for s in sessions if s[key] is not None and math.isfinite(s[key]))  # noqa: E731
    lines.append(f"| all {len(sessions)} | {sessions[0]['iterations'][0]}-{sessions[-1]['iterations'][1]} | | "
                 f"| {total('compile_s'):.1f} | {total('session_s'):.1f} | | |")
    return "\n".join(lines)


def per_robot(run: str | Path, at: Sequence[int] | None = None) -> list[tuple[dict[str, float], dict[str, float], dict[str, float]]]:
    """For each iteration of `at` (default the run's last row): (the metrics row, return per robot,
    mean episode length per robot), each robot's ``return/NAME`` and ``length/NAME`` columns, the
    means of its last 10 episodes, NaN for a robot without one yet. Reads metrics.csv once."""
    header, rows = read_csv(Path(run) / "metrics.csv")
    names = [h.split("/", 1)[1] for h in header if h.startswith("return/")]
    if not rows or not names:
        raise ValueError(f"{run}: no per-robot returns in metrics.csv")
    by_iteration = {int(r["iteration"]): r for r in rows}  # the last row of an iteration
    chosen = []
    for iteration in at or [int(rows[-1]["iteration"])]:
        if iteration not in by_iteration:
            raise ValueError(f"{run}: no iteration {iteration} in metrics.csv "
                             f"(it holds {int(rows[0]['iteration'])}-{int(rows[-1]['iteration'])})")
        row = by_iteration[iteration]
        chosen.append((row, {n: row[f"return/{n}"] for n in names}, {n: row.get(f"length/{n}", math.nan) for n in names}))
    return chosen


DECILES = tuple(range(10, 100, 10))


def robots_table(run: str | Path, at: Sequence[int] | None = None, tables: list | None = None) -> str:
    """A Markdown table of how a run's return spreads over its robots, one row per iteration of
    `at` (default the last): the mean over robots (the reference's figure, once every robot has an
    episode), the deciles, the lowest and highest robot, the robots whose episodes reach the time
    limit (mean length at least 99 % of the run's episode length) with their mean return, and the
    robots whose episodes end before half of it on average. `tables`: `per_robot(run, at)` when
    the caller has it already."""
    tables = per_robot(run, at) if tables is None else tables
    limit = load_json(Path(run) / "config.json").env.episode_length
    lines = ["| iteration | env steps | robots with episodes | mean | deciles (10 % ... 90 %) | lowest | highest "
             f"| at the time limit ({limit} steps): robots, their mean | ending before step {limit // 2} |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for row, returns, lengths in tables:
        r = np.array(list(returns.values()))
        n = np.array(list(lengths.values()))
        seen = np.isfinite(r)
        if not seen.any():
            raise ValueError(f"{run}: no robot has an episode at iteration {int(row['iteration'])}")
        walk = seen & (n >= 0.99 * limit)
        deciles = " / ".join(f"{v:.0f}" for v in np.percentile(r[seen], DECILES))
        lines.append(f"| {int(row['iteration'])} | {int(row['env_steps']):,} | {int(seen.sum())} of {len(r)} "
                     f"| {r[seen].mean():.1f} | {deciles} | {r[seen].min():.1f} | {r[seen].max():.1f} "
                     f"| {int(walk.sum())}, {table_cell(float(r[walk].mean()) if walk.any() else math.nan)} "
                     f"| {int((seen & (n < limit / 2)).sum())} |")
    return "\n".join(lines)


def plot_robots(run: str | Path, path: str | Path, at: Sequence[int] | None = None, title: str = "",
                reference: float | None = None, tables: list | None = None) -> Path:
    """Each robot's return (top) and mean episode length (bottom) at the iterations of `at`
    (default the last), the robots in the order of their return at the last of them; a published
    mean return, if given, as a dashed line. `tables` as in `robots_table`."""
    plt = pyplot()
    tables = per_robot(run, at) if tables is None else tables
    order = sorted(tables[-1][1], key=lambda name: tables[-1][1][name])
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    x = np.arange(len(order))
    for i, (row, returns, lengths) in enumerate(tables):
        label = f"iteration {int(row['iteration'])} ({row['env_steps'] / 1e6:.1f} M env steps)"
        ax1.plot(x, [returns[n] for n in order], "o", ms=3, color=f"C{i}", label=label)
        ax2.plot(x, [lengths[n] for n in order], "o", ms=3, color=f"C{i}", label=label)
    if reference is not None:
        ax1.axhline(reference, color="k", ls="--", lw=1, label=f"published mean: {reference:g}")
    ax1.set_ylabel("return (last 10 episodes)")
    ax2.set_ylabel("episode length (last 10 episodes)")
    ax2.set_xlabel(f"robots, by return at iteration {int(tables[-1][0]['iteration'])}")
    for ax in (ax1, ax2):
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(title or Path(run).name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(prog="python -m mmjax.metrics", description="Plots of training runs.")
    sub = p.add_subparsers(dest="command", required=True)
    one = sub.add_parser("plot", help="redraw OUT_DIR/curve.png")
    one.add_argument("out_dir")
    sess = sub.add_parser("sessions", help="a table of a run's sessions (the first and every --resume)")
    sess.add_argument("out_dir")
    many = sub.add_parser("compare", help="mean return of several runs against env steps and time, and a table "
                          "of them at equal env steps (printed and written beside the PNG as .md)")
    many.add_argument("runs", nargs="+", help="training output folders")
    many.add_argument("--out", required=True, help="PNG to write")
    many.add_argument("--labels", nargs="+", default=None)
    many.add_argument("--title", default="")
    many.add_argument("--metrics", nargs="+", default=list(COMPARABLE),
                      help="columns to draw (default: the reference's figure and the periodic evaluation)")
    many.add_argument("--endpoint", nargs=2, type=float, metavar=("STEPS", "RETURN"), default=None,
                      help="mark a published figure, e.g. 1e8 3550")
    spread = sub.add_parser("robots", help="how a run's return spreads over its robots: a table (printed, and "
                            "written beside the PNG as .md) and each robot's return and episode length")
    spread.add_argument("out_dir")
    spread.add_argument("--at", nargs="+", type=int, default=None, help="iterations (default the last)")
    spread.add_argument("--out", default=None, help="PNG to write")
    spread.add_argument("--title", default="")
    spread.add_argument("--reference", type=float, default=None, help="a published mean return to draw, e.g. 3550")
    args = p.parse_args(argv)
    runs = [args.out_dir] if args.command in ("plot", "sessions", "robots") else args.runs
    missing = [r for r in runs if not (Path(r) / "metrics.csv").is_file()]
    if missing:
        print(f"error: no metrics.csv in {', '.join(map(str, missing))}", file=sys.stderr)
        return 2
    if args.command == "plot":
        print(plot_curve(args.out_dir))
        return 0
    if args.command == "sessions":
        try:
            print(sessions_table(args.out_dir))
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        return 0
    if args.command == "robots":
        try:
            tables = per_robot(args.out_dir, args.at)
            table = robots_table(args.out_dir, tables=tables)
            if args.out:
                print(plot_robots(args.out_dir, args.out, title=args.title, reference=args.reference, tables=tables))
                print(write_text(Path(args.out).with_suffix(".md"), table + "\n"))
        except (ValueError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(table)
        return 0
    try:
        table = comparison_table(args.runs, args.labels)
        print(plot_comparison(args.runs, args.out, args.labels, args.title, args.metrics,
                              tuple(args.endpoint) if args.endpoint else None))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(write_text(Path(args.out).with_suffix(".md"), table + "\n"))
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
