"""Zero-shot generalisation as in the paper: checkpoints on unseen robots and their variants.

    python experiments/zero_shot.py --runs runs/ft runs/ft_npe --labels MetaMorph NPE --task ft \
        --out zero_shot [--trials 10] [--per-robot 4] [--limit N] [--sets name=DIR ...]

Robot sets: the bundled test robots (``unimals/data/test``) and the six variant kinds of the
bundled train robots (armature, density, damping, gear: dynamics; limb_shape, joint_angle:
kinematics), generated with ``python -m unimals.variants`` into ``--variants-dir`` (default
OUT/variants/KIND; existing folders are reused), ``--per-robot`` variants per train robot (4, as
the paper's 1600 + 800). ``--sets name=DIR`` adds folders, ``--no-defaults`` drops the default
ones, ``--with-train`` adds the training robots themselves as a reference.

Every checkpoint is evaluated on every set (`mmjax.eval`: ``--trials`` episodes per robot, mean
of per-robot means with a 95% bootstrap CI over robots) in each of ``--modes``: the policy's mean
action (``deterministic``) and sampled actions with dropout on (``stochastic``, the only way the
original code acts); both modes run the same compiled episodes. Written to OUT: ``zero_shot.csv``
(one row per checkpoint, set and mode), ``per_robot/LABEL_SET_MODE.csv``, and ``zero_shot.png``:
one group of bars per set, one bar per checkpoint (and mode, where there are two), CI error bars.

The tables are written again after every mode, so a run cut off (a device call's time limit)
keeps what it finished; run the same command with the same OUT again and it reuses the rows of
OUT/zero_shot.json that have the same checkpoint, task, trials, seed, episode length and
``--limit``, evaluating only the rest (delete that file to evaluate everything again). Within a
mode each batch of ``--max-envs`` episodes is kept in OUT/chunks until the mode is done, so a
mode cut off goes on from its last finished batch with the same figures an uncut run gives.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "experiments"))
from bench_env import timing_lock  # noqa: E402  (MMJAX_BENCH_LOCK: runs never overlap a benchmark's timing)

from mmjax.analysis import plot_zero_shot  # noqa: E402
from mmjax.eval import Evaluator, load_robots_for, make_eval_env, named_path, sets_env, split_result  # noqa: E402
from mmjax.files import write_json, write_records  # noqa: E402
from mmjax.policy import load_policy  # noqa: E402
from unimals.variants import main as variants_main  # noqa: E402

KINDS = ("armature", "density", "damping", "gear", "limb_shape", "joint_angle")
MODES = ("deterministic", "stochastic")
# What a row of the tables depends on: a rerun reuses an earlier row only where all of them agree.
ROW_KEY = ("label", "set", "mode", "policy", "task", "trials", "seed", "episode_length", "limit")


def row_key(row: dict) -> tuple:
    return tuple(row.get(k) for k in ROW_KEY)


def make_variants(train_dir: Path, out: Path, kind: str, per_robot: int, seed: int) -> Path:
    if (out / "xml").is_dir() and any((out / "xml").glob("*.xml")):
        return out
    rc = variants_main(["--robots", str(train_dir), "--out", str(out), "--kind", kind, "--per-robot",
                        str(per_robot), "--seed", str(seed), "--quiet"])
    if rc != 0:
        raise SystemExit(f"variants of kind {kind} failed (exit {rc})")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", nargs="+", required=True, help="run folders or checkpoints RUN/checkpoints/STEP")
    p.add_argument("--labels", nargs="*", default=None, help="one per run (default RUN@STEP)")
    p.add_argument("--task", default=None, help="default: each run's own task")
    p.add_argument("--out", default="zero_shot")
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episode-length", type=int, default=None)
    p.add_argument("--limit", type=int, default=None, help="only the first N robots of every set")
    p.add_argument("--max-envs", type=int, default=4096)
    p.add_argument("--train-robots", default=str(REPO / "unimals" / "data" / "train"))
    p.add_argument("--test-robots", default=str(REPO / "unimals" / "data" / "test"))
    p.add_argument("--kinds", nargs="*", default=list(KINDS), choices=KINDS)
    p.add_argument("--per-robot", type=int, default=4, help="variants per train robot and kind")
    p.add_argument("--variants-dir", default=None, help="default OUT/variants")
    p.add_argument("--sets", nargs="*", default=[], type=named_path, help="more robot folders as NAME=DIR")
    p.add_argument("--no-defaults", action="store_true", help="only the --sets folders")
    p.add_argument("--with-train", action="store_true", help="also the training robots")
    p.add_argument("--one-compile", action="store_true",
                   help="all sets in one padded env per checkpoint (`mmjax.eval.sets_env`, as `evaluate_sets`): one "
                        "compile instead of one per set, reset noise drawn in another layout")
    p.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES,
                   help="action modes: the mean action and/or sampled actions (default both)")
    args = p.parse_args(argv)
    modes = list(dict.fromkeys(args.modes))

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sets: dict[str, Path] = {}
    if args.with_train:
        sets["train"] = Path(args.train_robots)
    if not args.no_defaults:
        sets["test"] = Path(args.test_robots)
        vdir = Path(args.variants_dir) if args.variants_dir else out / "variants"
        for kind in args.kinds:
            sets[kind] = make_variants(Path(args.train_robots), vdir / kind, kind, args.per_robot, args.seed)
    sets.update(args.sets)
    if not sets:
        p.error("no robot sets")

    policies = [load_policy(r) for r in args.runs]
    labels = args.labels or [pol.name for pol in policies]
    if len(labels) != len(policies):
        p.error("give one --labels entry per --runs entry")
    earlier = {row_key(r): r for r in (json.loads((out / "zero_shot.json").read_text())
                                       if (out / "zero_shot.json").is_file() else [])}
    rows = []
    (out / "per_robot").mkdir(exist_ok=True)

    def write_tables(keep_earlier=True):
        """This run's rows; until it ends also the earlier run's rows it has not reached yet, so
        that a run cut off again loses none of them."""
        mine = {(r["label"], r["set"], r["mode"]) for r in rows}
        kept = [r for r in earlier.values() if keep_earlier and r.keys() == rows[0].keys()
                and (r["label"], r["set"], r["mode"]) not in mine]
        write_records(out / "zero_shot.csv", rows + kept)
        write_json(out / "zero_shot.json", rows + kept)

    def record(label, name, mode, res):
        s = res.summary(seed=args.seed)
        rows.append({"label": label, "set": name, "mode": mode, "policy": s["policy"], "task": s["task"],
                     "robots": s["robots"], "trials": s["trials"], "seed": args.seed, "episode_length": s["episode_length"],
                     "limit": args.limit, "return_mean": s["return_mean"],
                     "return_ci_low": s["return_ci_low"], "return_ci_high": s["return_ci_high"],
                     "length_mean": s["length_mean"], "eval_s": s["eval_s"], "compile_s": s["compile_s"]})
        write_records(out / "per_robot" / f"{label}_{name}_{mode}.csv", res.per_robot())
        print(f"{label:>16} {name:>12} {mode:>13}: {s['return_mean']:9.2f} [{s['return_ci_low']:.2f}, "
              f"{s['return_ci_high']:.2f}] over {s['robots']} robots x {s['trials']} "
              f"({s['eval_s']:.1f} s + {s['compile_s']:.1f} s compile)", flush=True)

    def done_before(pol, label, names, mode):
        """The rows of an earlier run of this command for these sets in this mode, if it wrote all of them."""
        settings = {"label": label, "mode": mode, "policy": pol.name, "task": args.task or pol.config.train.task,
                    "trials": args.trials, "seed": args.seed,
                    "episode_length": args.episode_length or pol.config.env.episode_length, "limit": args.limit}
        found = [earlier.get(row_key(dict(settings, set=name))) for name in names]
        return found if all(found) else None

    def todo(pol, label, names):
        reused = {mode: done_before(pol, label, names, mode) for mode in modes}
        for mode, found in reused.items():
            if found:
                rows.extend(found)
                print(f"{label:>16} {mode:>13}: reused {len(found)} set(s) from {out / 'zero_shot.json'}", flush=True)
        return [mode for mode, found in reused.items() if not found]

    def run_modes(evaluator, pol, label, names_and_sizes, left):
        for mode in left:
            chunks = out / "chunks" / f"{label}_{'_'.join(n for n, _ in names_and_sizes)}_{mode}"
            res = evaluator(args.trials, args.seed, policy=pol, deterministic=mode == "deterministic", chunks_dir=chunks)
            for (name, _), part in zip(names_and_sizes, split_result(res, [n for _, n in names_and_sizes])):
                record(label, name, mode, part)
            write_tables()  # after every mode: a run cut off keeps what it finished
            shutil.rmtree(chunks, ignore_errors=True)

    if args.one_compile:
        for pol, label in zip(policies, labels):
            left = todo(pol, label, list(sets))
            if left:
                env, sizes = sets_env(pol, sets, args.task, trials=args.trials, episode_length=args.episode_length,
                                      limit=args.limit, max_envs=args.max_envs)
                run_modes(Evaluator(pol, env, device_lock=timing_lock), pol, label, list(zip(sets, sizes)), left)
    else:
        for name, folder in sets.items():
            evaluators: dict = {}  # checkpoints of one architecture and env settings share one compile
            for pol, label in zip(policies, labels):
                left = todo(pol, label, [name])
                if not left:
                    continue
                key = (pol.config.env, pol.spec, pol.config.ppo.obs_clip, pol.config.ppo.norm_eps)
                if key not in evaluators:
                    robots = load_robots_for(pol, folder, args.limit)
                    env = make_eval_env(pol, robots, args.task, min(len(robots) * args.trials, args.max_envs),
                                        args.episode_length)
                    evaluators[key] = Evaluator(pol, env, device_lock=timing_lock)
                run_modes(evaluators[key], pol, label, [(name, evaluators[key].env.num_robots)], left)
    order = {(label, name, mode): i for i, (label, name, mode) in
             enumerate((lb, n, m) for lb in labels for n in sets for m in modes)}
    rows.sort(key=lambda r: order[(r["label"], r["set"], r["mode"])])
    write_tables(keep_earlier=False)
    task = args.task or "each run's task"
    bars = labels if len(modes) == 1 else [f"{label} ({mode})" for label in labels for mode in modes]
    plotted = rows if len(modes) == 1 else [dict(r, label=f"{r['label']} ({r['mode']})") for r in rows]
    fig = plot_zero_shot(plotted, bars, list(sets), out / "zero_shot.png",
                         f"zero-shot, {task}, {args.trials} trial{'s' if args.trials != 1 else ''} per robot")
    print(f"wrote {out / 'zero_shot.csv'} and {fig}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
