"""Fine-tuning vs training from scratch on the same robots and task (the paper's transfer study).

    python experiments/finetune_vs_scratch.py --source runs/vt --out runs/vt2escape \
        -- --task escape --robots unimals/data/test --total-steps 20000000 [other train flags]

Two runs with the same configuration, made by `python -m mmjax.train`'s own parser from the
flags after ``--`` plus ``--init-from SOURCE``: OUT/finetune starts from the source's
checkpoint (`mmjax.finetune`), OUT/scratch is the same config without it (the source's
architecture, fresh weights). A run folder that already exists is resumed (so the script can be
re-run after an interruption, or with a larger ``--total-steps``). ``--time-limit-min M`` bounds
the two runs together: each is started with the minutes left, its trainer checkpoints and stops
there, a run is not started with less than `mmjax.train.MIN_START_MIN` left, and running the
script again goes on where it stopped (how the study fits device calls of a few minutes each).

Then both learning curves (the reference's training figure, ``reference_mean_return``: per robot
the mean of its last 10 episode returns, averaged over all robots, defined once every robot has
finished an episode; ``mean_return`` for runs written before that column; against env steps,
smoothed over ``--smooth`` iterations) go into OUT/finetune_vs_scratch.png, with the
sample-efficiency ratio: env steps scratch needs to first reach a return level / env steps the
fine-tuned run needs. The level is ``--level``, or by default ``--fraction`` (0.8) of the way
from scratch's first to its best smoothed return. Numbers also in OUT/finetune_vs_scratch.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import shutil
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def smooth(x: np.ndarray, k: int) -> np.ndarray:
    """Trailing moving average over k points, NaN-aware (NaN until a robot finishes episodes)."""
    out = np.full(len(x), np.nan)
    for i in range(len(x)):
        w = x[max(0, i - k + 1): i + 1]
        w = w[np.isfinite(w)]
        if w.size:
            out[i] = w.mean()
    return out


def steps_to_level(steps: np.ndarray, curve: np.ndarray, level: float) -> float:
    """Env steps at the first point of the curve at or above `level`; inf if never."""
    hit = np.nonzero(np.isfinite(curve) & (curve >= level))[0]
    return float(steps[hit[0]]) if hit.size else math.inf


def compare(scratch_dir: Path, finetune_dir: Path, out_dir: Path, *, smooth_k: int = 5, level: float | None = None,
            fraction: float = 0.8) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mmjax.metrics import read_csv, reference_column

    curves, read = {}, set()
    for name, d in (("scratch", scratch_dir), ("fine-tune", finetune_dir)):
        header, rows = read_csv(d / "metrics.csv")
        steps = np.array([r["env_steps"] for r in rows], float)
        column = reference_column(header)
        read.add(column)
        curves[name] = (steps, smooth(np.array([r.get(column, np.nan) for r in rows], float), smooth_k))
    s_steps, s_curve = curves["scratch"]
    finite = s_curve[np.isfinite(s_curve)]
    if level is None:
        level = float(finite[0] + fraction * (finite.max() - finite[0])) if finite.size else math.nan
    reach = {name: steps_to_level(st, c, level) for name, (st, c) in curves.items()}
    ratio = reach["scratch"] / reach["fine-tune"] if math.isfinite(reach["fine-tune"]) else math.nan
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for name, (st, c) in curves.items():
        line, = ax.plot(st, c, label=name)
        if math.isfinite(reach[name]):
            ax.axvline(reach[name], color=line.get_color(), ls=":", lw=1)
    ax.axhline(level, color="grey", ls="--", lw=0.8, label=f"level {level:.1f}")
    ax.set_xlabel("env steps")
    ax.set_ylabel(f"{' / '.join(sorted(read))} (smoothed {smooth_k})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ratio_text = f"{ratio:.2f}x" if math.isfinite(ratio) else ("n/a: fine-tune never reached it" if not
                                                              math.isfinite(reach["fine-tune"]) else "inf")
    ax.set_title(f"fine-tune vs scratch: sample efficiency to the level = {ratio_text}", fontsize=10)
    fig.tight_layout()
    path = out_dir / "finetune_vs_scratch.png"
    fig.savefig(path, dpi=130)
    plt.close(fig)
    result = {"level": level, "steps_to_level": reach, "sample_efficiency_ratio": ratio,
              "final": {name: float(c[-1]) for name, (_, c) in curves.items()}, "plot": str(path)}
    (out_dir / "finetune_vs_scratch.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def take_kept(kept: Path, runs: dict[str, Path], total_steps: int) -> None:
    """Moves each run of the archive `kept` (runs of this study that finished on another machine,
    their records without checkpoints) into its folder of `runs` where that folder does not exist
    yet. Only a run trained to `total_steps` is taken: without a checkpoint, a run of another
    budget cannot be gone on with, so it is left out, with a line saying so, and trained anew."""
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(kept) as tar:
            tar.extractall(tmp, filter="data")
        for name, run in runs.items():
            stored = Path(tmp) / name
            if run.exists() or not (stored / "config.json").is_file():
                continue
            steps = json.loads((stored / "config.json").read_text())["ppo"]["total_env_steps"]
            if steps != total_steps:
                print(f"--- {name}: the run kept in {kept} was trained to {steps} env steps, not {total_steps}; "
                      "not used", flush=True)
                continue
            run.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(stored, run)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ours, train_args = (argv[: argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--source", required=True, help="run folder or checkpoint to fine-tune from")
    p.add_argument("--out", required=True)
    p.add_argument("--smooth", type=int, default=5)
    p.add_argument("--level", type=float, default=None)
    p.add_argument("--fraction", type=float, default=0.8)
    p.add_argument("--plot-only", action="store_true", help="only redraw from existing runs")
    p.add_argument("--kept", type=Path, default=None,
                   help="a .tgz of this study's runs (OUT's run folders, without checkpoints) that finished "
                        "elsewhere: each one OUT lacks is taken if it was trained to the same --total-steps")
    p.add_argument("--time-limit-min", type=float, default=0.0,
                   help="minutes for both runs together (each stops with a checkpoint; run the script again "
                        "to go on); 0 = none")
    args = p.parse_args(ours)
    deadline = time.monotonic() + 60.0 * args.time_limit_min if args.time_limit_min > 0 else None
    out = Path(args.out)
    runs = {"finetune": out / "finetune", "scratch": out / "scratch"}
    if not args.plot_only:
        from mmjax import train
        from mmjax.config import FinetuneConfig
        from mmjax.metrics import run_state

        given = functools.partial(train.flag_given, train_args)
        for flag in ("--out", "--resume", "--init-from", "--finetune.init-from"):
            if given(flag):
                p.error(f"{flag} is set by this script")
        # The trainer's session flags are not part of a run's config, so they would be dropped.
        if given("--time-limit-min"):
            p.error("give --time-limit-min before -- (it bounds both runs together)")
        if given("--stop-after"):
            p.error("--stop-after is not supported here: bound the runs with --total-steps or --time-limit-min")
        try:
            cfg = train.parse_args(["--init-from", args.source, *train_args]).config
        except train.ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        configs = {
            "finetune": cfg,
            "scratch": dataclasses.replace(cfg, finetune=FinetuneConfig()),
        }
        if args.kept is not None:
            if not args.kept.is_file():
                p.error(f"--kept {args.kept}: no such file")
            take_kept(args.kept, runs, cfg.ppo.total_env_steps)
        for name, c in configs.items():
            c = dataclasses.replace(c, train=dataclasses.replace(c.train, out=str(runs[name])))
            state = run_state(runs[name], c.ppo.num_iterations)
            if state == "finished":
                print(f"--- {name}: {runs[name]} finished", flush=True)
                continue
            left, start = train.minutes_left(deadline)
            if not start:
                print(f"--- {name}: not started, {max(left, 0.0):.1f} min of the time limit left "
                      "(run the script again to go on)", flush=True)
                continue
            print(f"--- {name}: {runs[name]}", flush=True)
            train.run(c, resume=state == "partial", time_limit_min=left)
    missing = [name for name, d in runs.items() if not (d / "metrics.csv").exists()]
    if missing:
        if args.plot_only:
            print(f"error: no metrics.csv in {', '.join(str(runs[m]) for m in missing)}", file=sys.stderr)
            return 2
        print(f"no comparison yet: {' and '.join(missing)} not started (run the script again to go on)")
        return 0
    result = compare(runs["scratch"], runs["finetune"], out, smooth_k=args.smooth, level=args.level,
                     fraction=args.fraction)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
