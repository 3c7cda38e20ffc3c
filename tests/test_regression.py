"""Fixed-seed training runs against their recorded metrics: the trainer's numbers may only change
when what it computes is meant to change.

Each run goes through the command line (`python -m mmjax.train`, the runs side by side), so the
test does not depend on the trainer's internal API, and compares every recorded column of
metrics.csv (all but the wall-clock ones) iteration by iteration. The recordings (tests/regression/NAME.json, with the
JAX and MJX versions that made them) were taken on the CPU; XLA of another version may round
differently, so with other versions the comparison is skipped. To re-record after an
intended change: ``python tests/test_regression.py`` (and say why in the commit).
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import os
import sys
import tempfile
from pathlib import Path

import pytest

from side_by_side import Started

HERE = Path(__file__).resolve().parent
RECORDED = HERE / "regression"
TIMING = ("time_s", "steps_per_s", "iteration_s")
RTOL, ATOL = 1e-5, 1e-7
# explained_variance is 1 - Var(ret - v) / Var(ret): float32 rounds it in units of 1's ulp (1.2e-7)
# whatever its value, so near 0 a relative tolerance would demand more than float32 holds. The
# policy loss likewise: a mean of terms of order 1 (normalised advantages times ratios) that
# nearly cancel, so its rounding is of their size, not of the mean's (seen: 1.1e-7 at -8.5e-5
# with the same JAX and MJX, on another day's install).
ATOL_OF = {"explained_variance": 1e-6, "policy_loss": 1e-6}

RUNS = {
    # The real env: the two hand robots on flat terrain (a small template, quicker to compile
    # than bundled robots'; the path is the repository's, where the runs start), a 6-step time
    # limit so that truncation, its bootstrap and the auto-reset all run, with spread phases
    # (first episodes cut short) and no falls (fall ratio -1), balancing from iteration 3
    # (smoke: warm-up 2). The notebooks' CI-sized run is this run, and test_train's real-env
    # smoke test this run with the periodic evaluation: one compile of its training programs
    # serves all three (the suite's compilation cache, tests/conftest.py).
    "smoke_ft": (
        "--preset", "smoke", "--task", "ft", "--robots", "tests/robots", "--envs", "4", "--ppo.rollout-steps", "16",
        "--total-steps", str(4 * 16 * 3), "--ppo.minibatch-size", "32", "--env.episode-length", "6",
        "--env.fall-ratio", "-1", "--env.spread-phases", "True", "--seed", "7",
    ),
    # The stand-in env without physics (`--task toy`): terminations and time limits, balancing.
    "smoke_toy": (
        "--task", "toy", "--envs", "8", "--ppo.rollout-steps", "8", "--total-steps", str(64 * 6),
        "--ppo.epochs", "2", "--ppo.minibatch-size", "32", "--model.d-model", "16", "--model.num-layers", "1",
        "--model.ffn-dim", "32", "--model.max-limbs", "5", "--balance.warmup-iters", "2",
        "--balance.seed-episodes", "2", "--seed", "3",
    ),
}


def _args(name: str, out: Path) -> list[str]:
    return [*RUNS[name], "--out", str(out / name), "--progress", "False", "--tensorboard", "False",
            "--checkpoint-every", "100"]


def _metrics(run_dir: Path) -> list[dict]:
    from mmjax.metrics import read_csv

    _, rows = read_csv(run_dir / "metrics.csv")
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def run_metrics(name: str, out: Path) -> list[dict]:
    from mmjax import train

    assert train.main(_args(name, out)) == 0
    return _metrics(out / name)


def _versions() -> dict:
    return {name: importlib.metadata.version(dist)
            for name, dist in (("jax", "jax"), ("jaxlib", "jaxlib"), ("mujoco_mjx", "mujoco-mjx"))}


def _close(a, b, atol: float = ATOL) -> bool:
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return abs(a - b) <= atol + RTOL * abs(b)


@pytest.fixture(scope="module")
def runs(tmp_path_factory, request):
    """The selected runs, started at once as `python -m mmjax.train` processes: each compiles one
    program at a time, so side by side they take both cores of the CI machine."""
    out = tmp_path_factory.mktemp("regression")
    names = {item.callspec.params["name"] for item in request.session.items
             if item.originalname == "test_recorded_metrics"}
    started = {name: Started(["-m", "mmjax.train", *_args(name, out)], out / f"{name}.log", cwd=HERE.parent)
               for name in sorted(names)}
    yield out, started
    for s in started.values():
        s.stop()


@pytest.mark.slow
@pytest.mark.parametrize("name", list(RUNS))
def test_recorded_metrics(name, runs):
    recorded = json.loads((RECORDED / f"{name}.json").read_text())
    versions = _versions()
    if any(recorded[k] != v for k, v in versions.items()):
        pytest.skip(f"recorded under {', '.join(f'{k} {recorded[k]}' for k in versions)}; here {versions}")
    assert recorded["args"] == list(RUNS[name]), "the run's arguments changed: re-record"
    out, started = runs
    done = started[name].wait(timeout=850)
    assert done.returncode == 0, done.stderr[-3000:]
    rows = _metrics(out / name)
    assert len(rows) == len(recorded["rows"])
    for got, want in zip(rows, recorded["rows"]):
        missing = sorted(set(want) - set(got))
        assert not missing, f"iteration {want['iteration']}: columns gone: {missing}"
        wrong = {k: (got[k], v) for k, v in want.items() if not _close(got[k], v, ATOL_OF.get(k, ATOL))}
        assert not wrong, f"iteration {want['iteration']}: (now, recorded) {wrong}"


if __name__ == "__main__":  # re-record
    sys.path.insert(0, str(HERE.parent))
    os.chdir(HERE.parent)  # the runs' relative paths are the repository's
    RECORDED.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name, args in RUNS.items():
            rows = run_metrics(name, Path(tmp))
            data = {"args": list(args), **_versions(), "rows": rows}
            (RECORDED / f"{name}.json").write_text(json.dumps(data, indent=1) + "\n")
            print(f"recorded {RECORDED / name}.json: {len(rows)} iterations")
