"""Evaluation, fine-tuning, analysis and rendering: `mmjax.policy` (a checkpoint read without
its training state), `mmjax.eval` (pinned robots, first episodes, bootstrap CI), `mmjax.finetune`
(weights transferred, new heads fresh, frozen parameters unchanged by an iteration),
`mmjax.analysis` (stable rank, position similarity, attention over an episode) and
`mmjax.render` (a frame that is not blank, grid tiles that show their robots). CPU and tiny: one
source checkpoint per module from a one-iteration toy-task run whose model has the real env's
token layout (12 x 52), so its policy also drives the MJX env of the hand robots, and one
fine-tuning of it; MJX compiles: two evaluators (with and without reset noise; each acts in
both modes) and one trajectory recorder, side by side, and the zero-shot script's own
evaluator."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import jax
import numpy as np
import pytest

from mmjax import analysis, train
from mmjax import eval as ev
from mmjax.eval import EvalError, EvalResult, Evaluator, bootstrap_ci, load_robots_for, make_eval_env, rollout_trajectory
from mmjax.files import folder_bytes
from mmjax.finetune import init_from_checkpoint, named_leaves
from mmjax.policy import PolicyError, load_policy, resolve_checkpoint
from mmjax.render import tile
from experiment_scripts import load_script
from side_by_side import in_threads

HERE = Path(__file__).parent
REPO = HERE.parent
HAND_ROBOTS = HERE / "robots"


def toy_args(out: Path, iterations: int = 1) -> list[str]:
    return [
        "--task", "toy", "--out", str(out), "--envs", "8", "--ppo.rollout-steps", "8",
        "--total-steps", str(64 * iterations), "--ppo.epochs", "2", "--ppo.minibatch-size", "32",
        "--model.d-model", "16", "--model.num-layers", "1", "--model.num-heads", "2", "--model.ffn-dim", "32",
        "--model.max-limbs", "12", "--balance.warmup-iters", "2", "--balance.seed-episodes", "2",
        "--progress", "False", "--tensorboard", "False",
    ]


@pytest.fixture(scope="module")
def source_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("eval") / "source"
    assert train.main(toy_args(out)) == 0
    return out


@pytest.fixture(scope="module")
def policy(source_run):
    return load_policy(source_run)


# ----------------------------------------------------------------------------- numbers


def test_bootstrap_ci_of_a_known_sample():
    x = np.arange(1.0, 6.0)  # mean 3, population std sqrt(2): standard error sqrt(2 / 5) = 0.632
    mean, lo, hi = bootstrap_ci(x, seed=0)
    assert mean == 3.0 and lo < 3.0 < hi
    np.testing.assert_allclose([lo, hi], [3 - 1.96 * 0.632, 3 + 1.96 * 0.632], atol=0.25)
    assert bootstrap_ci(x, seed=0) == (mean, lo, hi)  # seeded
    assert bootstrap_ci(x, confidence=0.5, seed=0)[2] - bootstrap_ci(x, confidence=0.5, seed=0)[1] < hi - lo
    assert bootstrap_ci([4.0, 4.0, 4.0]) == (4.0, 4.0, 4.0)
    assert np.isnan(bootstrap_ci([])[0])


def test_stable_rank_of_known_matrices():
    u, v = np.array([1.0, 2.0, 3.0]), np.array([0.5, -1.0, 2.0, 1.0])
    assert analysis.stable_rank(np.outer(u, v)) == pytest.approx(1.0)
    assert analysis.stable_rank(np.eye(5)) == pytest.approx(5.0)
    assert analysis.stable_rank(np.diag([2.0, 1.0])) == pytest.approx(1.25)
    uniform = np.full((4, 4), 0.25)  # every query attends alike: one synergy
    batch = analysis.stable_rank(np.stack([uniform, np.eye(4)]))
    np.testing.assert_allclose(batch, [1.0, 4.0])
    assert np.isnan(analysis.stable_rank(np.zeros((3, 3))))


def test_split_result_and_zero_shot_plot(tmp_path):
    from mmjax.eval import EvalResult, split_result

    res = EvalResult(robots=("a", "b", "c"), returns=np.arange(6.0).reshape(3, 2), lengths=np.ones((3, 2)),
                     task="ft", deterministic=True, seed=0, policy="run@1", episode_length=5)
    first, second = split_result(res, [1, 2])
    assert first.robots == ("a",) and second.robots == ("b", "c")
    np.testing.assert_array_equal(second.returns, [[2.0, 3.0], [4.0, 5.0]])
    assert second.summary()["robots"] == 2 and second.summary()["return_mean"] == 3.5
    with pytest.raises(ValueError, match="do not add up"):
        split_result(res, [1, 1])
    rows = [{"label": "run@1", "set": name, **r.summary()} for name, r in (("train", first), ("test", second))]
    path = analysis.plot_zero_shot(rows, ["run@1"], ["train", "test"], tmp_path / "zs.png", "title")
    assert path.stat().st_size > 0


def test_headless_gl_keeps_a_chosen_backend(monkeypatch):
    from unimals.show import headless_gl

    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert headless_gl() == "osmesa"
    monkeypatch.delenv("MUJOCO_GL")
    assert headless_gl() is None  # mujoco is imported already (by mmjax): too late to choose


# ----------------------------------------------------------------------------- loading


def test_load_policy_without_the_training_state(source_run, policy):
    assert policy.step == 1 and policy.config.train.task == "toy"
    assert policy.obs_stats.mean.shape == (12, 52)
    assert resolve_checkpoint(source_run / "checkpoints" / "1") == (source_run, 1)
    assert resolve_checkpoint(source_run / "checkpoints") == (source_run, 1)
    with pytest.raises(PolicyError, match="no checkpoint 7"):
        load_policy(source_run, step=7)
    with pytest.raises(PolicyError, match="neither a training run folder"):
        load_policy(HERE)
    sim = analysis.cosine_similarity(analysis.position_embeddings(policy, "actor"))
    assert sim.shape == (12, 12)
    np.testing.assert_allclose(np.diag(sim), 1.0, rtol=1e-6)
    np.testing.assert_allclose(sim, sim.T, atol=1e-12)


def test_exported_policy_loads_as_the_run(source_run, policy, tmp_path, capsys):
    from mmjax.policy import main as policy_main

    out = tmp_path / "exported"
    assert policy_main(["export", str(source_run), str(out)]) == 0
    assert "exported" in capsys.readouterr().out
    got = load_policy(out)
    assert got.step == policy.step and got.config == policy.config
    a, b = named_leaves(got.params), named_leaves(policy.params)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(np.asarray(a[name]), np.asarray(b[name]), err_msg=name)
    for field in ("mean", "var", "count"):
        np.testing.assert_array_equal(np.asarray(getattr(got.obs_stats, field)),
                                      np.asarray(getattr(policy.obs_stats, field)))
    # smaller than the run's checkpoint (no optimiser, no env state); a second export is refused
    assert folder_bytes(out / "checkpoints") < folder_bytes(source_run / "checkpoints")
    assert policy_main(["export", str(source_run), str(out)]) == 2
    assert "already holds checkpoints" in capsys.readouterr().err
    # it is no training state: --resume says so (before building anything) instead of an Orbax tree mismatch
    from mmjax import train

    assert train.main(["--resume", str(out)]) == 2
    assert "exported policy" in capsys.readouterr().err


def test_robots_larger_than_the_model_are_refused(policy, capsys):
    small = dataclasses.replace(policy, config=dataclasses.replace(
        policy.config, model=dataclasses.replace(policy.config.model, max_limbs=3)))
    with pytest.raises(EvalError, match="more limbs .* than the model's max_limbs = 3"):
        load_robots_for(small, HAND_ROBOTS)
    assert ev.main(["--run", str(HERE / "no_such_run"), "--robots", str(HAND_ROBOTS)]) == 2
    assert "neither a training run folder" in capsys.readouterr().err


# ----------------------------------------------------------------------------- evaluation


def _with_env(policy, **env_fields):
    """The policy with its run's env settings changed."""
    cfg = policy.config
    return dataclasses.replace(policy, config=dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, **env_fields)))


@pytest.fixture(scope="module")
def evaluators(policy):
    """The evaluators of the tests below on the hand robots (4 envs), compiled side by side:
    "noisy" (6-step episodes with the run's reset noise), and on an env whose every episode
    starts at rest (no reset noise) and ends by a fall once the torso is at its standing height
    h0 (fall ratio 1: landing from the 0.2 m spawn gap ends most episodes before the 20-step
    time limit) "still", deterministic unless called with ``deterministic=False`` (one program
    for both modes). Values: (policy, env, evaluator); and under "still_trajectory" the
    trajectory `rollout_trajectory` records on the still env (envs on robots [0, 0, 1, 1], 20
    steps, seed 3), its program compiled beside the evaluators'."""
    noisy = make_eval_env(policy, load_robots_for(policy, HAND_ROBOTS), "ft", num_envs=4, episode_length=6)
    p = _with_env(policy, reset_noise=0.0, fall_ratio=1.0)
    still = make_eval_env(p, load_robots_for(p, HAND_ROBOTS), "ft", num_envs=4, episode_length=20)
    made = {"noisy": (policy, noisy, Evaluator(policy, noisy)), "still": (p, still, Evaluator(p, still))}
    *_, made["still_trajectory"] = in_threads(*((evaluator, 1) for _, _, evaluator in made.values()),
                                              (rollout_trajectory, p, still, [0, 0, 1, 1], 20, 3))
    return made


@pytest.mark.slow
def test_evaluation_is_deterministic_and_pins_robots(evaluators):
    _, _, evaluator = evaluators["noisy"]
    a = evaluator(trials=2, seed=0)
    b = evaluator(trials=2, seed=0)
    np.testing.assert_array_equal(a.returns, b.returns)
    np.testing.assert_array_equal(a.lengths, b.lengths)
    assert a.robots == ("biped", "chain") and a.returns.shape == (2, 2)
    assert np.all((a.lengths >= 1) & (a.lengths <= 6)) and np.all(np.isfinite(a.returns))
    # the two trials of each robot differ (only in their reset noise), and the robots differ
    assert np.all(a.returns[:, 0] != a.returns[:, 1]), a.returns
    assert a.returns[0].mean() != a.returns[1].mean()
    s = a.summary()
    assert s["return_ci_low"] <= s["return_mean"] <= s["return_ci_high"] and s["robots"] == 2
    # more (robot, trial) pairs than envs: several batches of the same compiled program
    c = evaluator(trials=3, seed=1)
    assert c.returns.shape == (2, 3) and np.all(np.isfinite(c.returns))
    assert [r["robot"] for r in c.per_robot()] == ["biped", "chain"]


@pytest.mark.slow
def test_evaluation_cut_off_goes_on_from_its_kept_batches(evaluators, tmp_path):
    """``chunks_dir``: 2 robots x 3 trials on 4 envs are two batches, each kept as it ends; the
    figures equal an evaluation without it. Run again, a kept batch is read back, not run (a
    marked one comes back marked), a missing one is run as before; batches kept by another seed
    are not used."""
    evaluator = evaluators["noisy"][2]
    full = evaluator(trials=3, seed=1)
    kept = tmp_path / "chunks"
    a = evaluator(trials=3, seed=1, chunks_dir=kept)
    np.testing.assert_array_equal(a.returns, full.returns)
    np.testing.assert_array_equal(a.lengths, full.lengths)
    assert sorted(p.name for p in kept.iterdir()) == ["chunk_00000.json", "chunk_00001.json"]
    first = json.loads((kept / "chunk_00000.json").read_text())
    first["returns"] = [1234.5] * 4
    (kept / "chunk_00000.json").write_text(json.dumps(first))
    (kept / "chunk_00001.json").unlink()  # the batch a cut-off call did not finish
    b = evaluator(trials=3, seed=1, chunks_dir=kept)
    # jobs in order (robot, trial): batch 0 holds robot 0's three trials and robot 1's first
    assert np.all(b.returns[0] == 1234.5) and b.returns[1, 0] == 1234.5
    np.testing.assert_array_equal(b.returns[1, 1:], full.returns[1, 1:])
    np.testing.assert_array_equal(b.lengths, full.lengths)
    assert b.returns.dtype == full.returns.dtype and b.lengths.dtype == full.lengths.dtype
    assert evaluator(trials=3, seed=1, chunks_dir=kept).eval_s == 0.0  # all read back
    other = evaluator(trials=3, seed=2, chunks_dir=kept)
    np.testing.assert_array_equal(other.returns, evaluator(trials=3, seed=2).returns)


@pytest.mark.slow
def test_reported_return_is_the_sum_of_the_first_episodes_raw_rewards(evaluators):
    """An evaluation episode's return is the sum of the env's raw rewards over that episode and
    its length the number of its steps: step by step in `rollout_trajectory` (every step's
    reward recorded until the first episode ends) against the evaluator's report (the env's
    running return at the episode's end). Without reset noise and with the mean action both
    replay the same episodes, whatever their keys; the episodes that end before the time
    limit check that nothing after the first episode counts."""
    evaluator = evaluators["still"][2]
    res = evaluator(trials=2, seed=0)
    np.testing.assert_array_equal(res.returns[:, 0], res.returns[:, 1])  # deterministic, no noise: equal trials
    traj = evaluators["still_trajectory"]  # rollout_trajectory(p, env, [0, 0, 1, 1], steps=20, seed=3)
    alive = traj["alive"][:-1]  # (T, N): step t belongs to the first episode
    assert not np.any(traj["reward"][~alive])
    np.testing.assert_allclose(res.returns.reshape(-1), traj["reward"].sum(0), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(res.lengths.reshape(-1), alive.sum(0))
    assert np.any(res.lengths < 20) and np.all(np.abs(res.returns) > 1e-3), (res.lengths, res.returns)


@pytest.mark.slow
def test_stochastic_evaluation_samples_actions(evaluators):
    """--stochastic samples actions: without reset noise the deterministic trials of a robot
    are equal (see above), the stochastic ones differ from each other and from them; the same
    seed repeats them, another seed does not. Both modes from one evaluator (one program)."""
    evaluator = evaluators["still"][2]
    det = evaluator(trials=2, seed=0)
    a, b, c = (evaluator(trials=2, seed=s, deterministic=False) for s in (0, 0, 1))
    assert not a.deterministic and not a.summary()["deterministic"] and det.deterministic
    np.testing.assert_array_equal(a.returns, b.returns)
    assert np.all(a.returns[:, 0] != a.returns[:, 1]), a.returns
    assert np.all(a.returns != det.returns) and np.all(a.returns != c.returns), (a.returns, c.returns)


@pytest.mark.slow
def test_zero_shot_script_reports_both_modes(source_run, evaluators, tmp_path, capsys):
    """experiments/zero_shot.py on a folder given as a set: one row per set and mode, the
    deterministic one the figures of an evaluator of the same env (same seed, trials), the
    stochastic one other figures; per-robot files and the bar plot written. Run again on the same
    OUT, it reuses the rows of the same settings (a run cut off goes on) and evaluates the rest:
    a stored row of another seed is not reused."""
    out = tmp_path / "zs"
    args = ["--runs", str(source_run), "--labels", "toy", "--task", "ft", "--no-defaults", "--sets",
            f"hand={HAND_ROBOTS}", "--trials", "2", "--episode-length", "6", "--max-envs", "4", "--one-compile",
            "--out", str(out)]
    script = load_script("zero_shot")
    assert script.main(args + ["--modes", "deterministic"]) == 0
    (first,) = json.loads((out / "zero_shot.json").read_text())
    other_seed = dict(first, mode="stochastic", seed=1, return_mean=-1e9)
    (out / "zero_shot.json").write_text(json.dumps([first, other_seed]))
    capsys.readouterr()
    assert script.main(args) == 0
    printed = capsys.readouterr().out
    assert "deterministic: reused 1 set(s)" in printed and "stochastic: reused" not in printed
    rows = {r["mode"]: r for r in json.loads((out / "zero_shot.json").read_text())}
    assert rows["deterministic"] == first  # the same row, its timing included: not evaluated again
    assert rows["stochastic"]["seed"] == 0 and rows["stochastic"]["return_mean"] != -1e9
    assert set(rows) == {"deterministic", "stochastic"} and all(r["set"] == "hand" for r in rows.values())
    same = evaluators["noisy"][2](trials=2, seed=0).summary(seed=0)
    assert rows["deterministic"]["return_mean"] == pytest.approx(same["return_mean"], rel=1e-6)
    assert rows["stochastic"]["return_mean"] != rows["deterministic"]["return_mean"]
    assert {p.name for p in (out / "per_robot").iterdir()} == {"toy_hand_deterministic.csv", "toy_hand_stochastic.csv"}
    assert (out / "zero_shot.png").stat().st_size > 0 and (out / "zero_shot.csv").is_file()
    assert not list((out / "chunks").rglob("*.json"))  # a finished mode's kept batches are removed


def test_confidence_interval_is_over_robot_means():
    """The summary's interval bootstraps the K per-robot mean returns (robots are the sample),
    not the K x R trials: three robots with means 0, 10, 20 and trials spread by 0.1 give a wide
    interval over robots, where one over the 120 trials would be 7x narrower."""
    rng = np.random.default_rng(0)
    returns = np.array([0.0, 10.0, 20.0])[:, None] + rng.normal(0.0, 0.1, (3, 40))
    res = EvalResult(robots=("a", "b", "c"), returns=returns, lengths=np.ones((3, 40)), task="ft",
                     deterministic=True, seed=0, policy="run@1", episode_length=1)
    s = res.summary()
    mean, lo, hi = bootstrap_ci(returns.mean(axis=1), seed=0)
    assert (s["return_mean"], s["return_ci_low"], s["return_ci_high"]) == (mean, lo, hi)
    _, lo_trials, hi_trials = bootstrap_ci(returns.reshape(-1), seed=0)
    assert hi - lo > 5 * (hi_trials - lo_trials), (lo, hi, lo_trials, hi_trials)
    assert lo < 5.0 and hi > 15.0


@pytest.fixture(scope="module")
def frozen_run(source_run, tmp_path_factory) -> tuple[Path, str]:
    """(run folder, what the command printed) of a one-iteration fine-tuning of the source run on
    the toy task whose model adds a heightmap encoder (the toy env's heightmap: 6 numbers), only
    the decoders trainable: `test_finetune_freezes_and_adds_a_heightmap_encoder` checks it, and
    the eval command's errors are checked on it as a run whose model takes a heightmap."""
    out = tmp_path_factory.mktemp("eval_frozen") / "frozen"
    args = toy_args(out) + ["--init-from", str(source_run), "--finetune.trainable", "decoder",
                            "--model.ext-mix", "late", "--model.ext-hidden-dims", "8"]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert train.main(args) == 0
    return out, printed.getvalue()


def test_eval_command_bad_inputs_end_in_one_line_errors(source_run, frozen_run, capsys):
    hfield_run = frozen_run[0]
    robots = ["--robots", str(HAND_ROBOTS)]
    cases = [
        (["--run", str(source_run), *robots, "--task", "moon"], "--task 'moon': choose one of"),
        (["--run", str(source_run), *robots, "--trials", "0"], "--trials must be >= 1"),
        (["--run", str(hfield_run), *robots, "--task", "vt"], "(52 token features, heightmap 1410) do not match the model's (52, 6)"),
        (["--run", str(hfield_run), *robots, "--task", "ft"], "was trained with a heightmap input"),
    ]
    for args, message in cases:
        assert ev.main(args) == 2, args
        out, err = capsys.readouterr()
        assert err.startswith("error: ") and message in err, err
        assert err.count("\n") == 1 and "Traceback" not in err and not out, err


# ----------------------------------------------------------------------------- fine-tuning


def _source_params(source_run):
    return named_leaves(load_policy(source_run).params)


def test_finetune_starts_from_the_source_weights(source_run, tmp_path):
    from mmjax.model import ActorCritic
    from mmjax.rollout import make_iteration
    from mmjax.run import build_run

    cfg = train.parse_args(toy_args(tmp_path / "ft") + ["--init-from", str(source_run)]).config
    assert cfg.model.d_model == 16 and cfg.finetune.init_from == str(source_run)
    run = build_run(cfg)
    optimizer, _, init, _ = make_iteration(cfg, run.env, ActorCritic(run.model))
    carry = jax.jit(init)(jax.random.key(123))
    carry, report = init_from_checkpoint(cfg, carry, optimizer)
    assert not report.fresh and not report.mismatched and report.obs_stats == "loaded"
    src = _source_params(source_run)
    got = named_leaves(carry.train.params)
    assert got.keys() == src.keys()
    for name, x in got.items():
        np.testing.assert_array_equal(np.asarray(x), np.asarray(src[name]), err_msg=name)
    source = load_policy(source_run).obs_stats
    assert np.all(np.asarray(carry.obs_stats.count) >= np.asarray(source.count))


def test_finetune_freezes_and_adds_a_heightmap_encoder(source_run, frozen_run, tmp_path, capsys):
    out, printed = frozen_run
    report = json.loads((out / "finetune.json").read_text())
    assert "params/actor/hfield_encoder_0/kernel" in report["fresh"]
    assert {m["name"] for m in report["mismatched"]} == {"params/actor/decoder_out/kernel",
                                                         "params/critic/decoder_out/kernel"}
    assert "fresh (not in the source)" in printed
    src = _source_params(source_run)
    after = named_leaves(load_policy(out).params)
    frozen = [n for n in after if "decoder" not in n and n in src]
    assert len(frozen) > 10
    for name in frozen:  # loaded, then untouched by the iteration's gradient steps
        np.testing.assert_array_equal(np.asarray(after[name]), np.asarray(src[name]), err_msg=name)
    bias = "params/actor/decoder_out/bias"  # loaded and trainable: moved
    assert not np.array_equal(np.asarray(after[bias]), np.asarray(src[bias]))
    bad = toy_args(tmp_path / "bad") + ["--init-from", str(source_run), "--finetune.trainable", "no_such_layer"]
    assert train.main(bad) == 2
    assert "'no_such_layer' matches no parameter" in capsys.readouterr().err


def test_finetune_vs_scratch_bounds_both_runs_together_and_skips_finished_ones(source_run, tmp_path, monkeypatch,
                                                                             capsys):
    """experiments/finetune_vs_scratch.py: the trainer's session flags after ``--`` (not part of a
    run's config, so they would be dropped) are refused; ``--time-limit-min`` starts each run with
    the minutes left and none with less than one; a finished run is not trained again unless a
    larger --total-steps makes it partial again; runs kept in a --kept archive are taken only at
    their own budget; the comparison waits until both runs have metrics. The training itself is `mmjax.train.run`, recorded here; the fine-tuning tests above
    train for real."""
    script = load_script("finetune_vs_scratch")
    flags = toy_args(tmp_path / "unused")
    del flags[flags.index("--out"):flags.index("--out") + 2]
    source = ["--source", str(source_run)]
    for bad, message in ((["--time-limit-min", "5"], "give --time-limit-min before --"),
                         (["--time-limit-min=5"], "give --time-limit-min before --"),
                         (["--stop-after", "1"], "--stop-after is not supported here")):
        with pytest.raises(SystemExit) as stop:
            script.main([*source, "--out", str(tmp_path / "bad"), "--", *flags, *bad])
        assert stop.value.code == 2 and message in capsys.readouterr().err
    calls = []
    monkeypatch.setattr(train, "run", lambda cfg, *, resume=False, time_limit_min=0.0: calls.append(
        (Path(cfg.train.out).name, resume, time_limit_min, cfg.finetune.init_from)))
    assert script.main([*source, "--out", str(tmp_path / "new"), "--time-limit-min", "30", "--", *flags]) == 0
    (ft, ft_resume, ft_min, ft_from), (sc, sc_resume, sc_min, sc_from) = calls
    assert (ft, sc, ft_resume, sc_resume, ft_from, sc_from) == ("finetune", "scratch", False, False, str(source_run), "")
    assert 29.0 < sc_min <= ft_min <= 30.0, (ft_min, sc_min)
    assert "no comparison yet: finetune and scratch not started" in capsys.readouterr().out
    calls.clear()
    assert script.main([*source, "--out", str(tmp_path / "late"), "--time-limit-min", "0.5", "--", *flags]) == 0
    assert calls == [] and capsys.readouterr().out.count(" min of the time limit left (run the script again") == 2
    done = tmp_path / "done"
    for name in ("finetune", "scratch"):  # the source run is a finished run
        shutil.copytree(source_run, done / name)
    assert script.main([*source, "--out", str(done), "--time-limit-min", "30", "--", *flags]) == 0
    printed = capsys.readouterr().out
    assert calls == [] and printed.count(" finished\n") == 2, printed
    final = json.loads((done / "finetune_vs_scratch.json").read_text())["final"]
    assert final["scratch"] == pytest.approx(final["fine-tune"])
    longer = [*flags[:flags.index("--total-steps") + 1], "128", *flags[flags.index("--total-steps") + 2:]]
    assert script.main([*source, "--out", str(done), "--", *longer]) == 0  # a larger budget goes on with both
    assert [(name, resume, minutes) for name, resume, minutes, _ in calls] == [("finetune", True, 0.0),
                                                                                ("scratch", True, 0.0)]
    kept = tmp_path / "kept.tgz"  # finished runs as the repository keeps them: records, no checkpoints
    with tarfile.open(kept, "w:gz") as tar:
        for name in ("finetune", "scratch"):
            tar.add(done / name, arcname=f"./{name}",
                    filter=lambda m: None if "checkpoints" in Path(m.name).parts else m)
    calls.clear()
    assert script.main([*source, "--out", str(tmp_path / "taken"), "--kept", str(kept), "--", *flags]) == 0
    printed = capsys.readouterr().out
    assert calls == [] and printed.count(" finished\n") == 2, printed
    assert not (tmp_path / "taken" / "scratch" / "checkpoints").exists()
    # another budget cannot go on from runs without checkpoints: both are trained anew
    assert script.main([*source, "--out", str(tmp_path / "other"), "--kept", str(kept), "--", *longer]) == 0
    printed = capsys.readouterr().out
    assert printed.count("; not used") == 2 and not (tmp_path / "other" / "finetune").exists(), printed
    assert [(name, resume) for name, resume, _, _ in calls] == [("finetune", False), ("scratch", False)]


# ----------------------------------------------------------------------------- analysis, rendering


def test_attention_over_an_episode(policy):
    T, L, F = 3, 12, 52
    mask = np.ones((1, L), bool)
    mask[0, :4] = False
    rng = np.random.default_rng(0)
    traj = {"tokens": rng.normal(size=(T + 1, 1, L, F)).astype(np.float32), "obs_padding_mask": mask,
            "hfield": np.zeros((T + 1, 1, 0), np.float32), "alive": np.array([[True]] * T + [[False]]),
            "robot_idx": np.zeros(1, np.int32), "limb_parent": np.array([[-1, 0, 1, 0] + [-1] * 8])}
    att = analysis.episode_attention(policy, traj)
    layers = att["actor"]
    assert len(layers) == 1 and layers[0].shape == (T, 2, 4, 4)  # alive steps, heads, real tokens
    np.testing.assert_allclose(layers[0].sum(-1), 1.0, rtol=1e-5)  # padding keys get no weight
    ranks = analysis.attention_stable_ranks(layers)
    assert ranks.shape == (T, 1) and np.all((ranks >= 1 - 1e-6) & (ranks <= 4 + 1e-6))


def test_tile_holds_the_last_frame():
    a = np.full((3, 4, 6, 3), 10, np.uint8)
    b = np.full((1, 4, 6, 3), 200, np.uint8)
    grid = tile([a, b, a])
    assert grid.shape == (3, 8, 12, 3)
    assert np.all(grid[2, :4, 6:] == 200) and np.all(grid[:, 4:, 6:] == 0)


RENDER_SCRIPT = """
import sys, numpy as np
from mmjax.render import RenderError, render_frames, write_video
from mmjax.envs import EnvConfig, template_for
from unimals.robot import load_robot
t = template_for([load_robot(sys.argv[1])], EnvConfig(), "ft")
q = np.stack([t.mj_model.qpos0, t.mj_model.qpos0])
try:
    frames = render_frames(t, 0, q, width=160, height=120)
except RenderError as e:
    print(e)
    sys.exit(3)
np.save(sys.argv[2], frames)
write_video(frames, sys.argv[3], fps=10)
"""


@functools.lru_cache(maxsize=1)
def _gl_backend() -> str | None:
    """MUJOCO_GL if set, else the first headless backend that works here (egl, then osmesa)."""
    from unimals.show import probe_backend

    return os.environ.get("MUJOCO_GL") or probe_backend()


def _run_render_script(script: str, *args) -> None:
    """Run a rendering script in a fresh interpreter (the GL backend is fixed at mujoco's import)
    with a headless backend that works here. Where none does the test is skipped, unless
    MMJAX_REQUIRE_GL is set (`.ci/run` sets it once it has a working backend, so on CI a broken
    renderer fails instead of skipping)."""

    def unavailable(why: str):
        if os.environ.get("MMJAX_REQUIRE_GL"):
            pytest.fail(f"MMJAX_REQUIRE_GL is set but rendering failed: {why}")
        pytest.skip(f"no headless OpenGL backend here: {why}")

    backend = _gl_backend()
    if backend is None:
        unavailable("neither MUJOCO_GL=egl nor osmesa can make a context (apt-get install libegl1 libgl1-mesa-dri, or libosmesa6)")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""), MUJOCO_GL=backend)
    env.setdefault("PYOPENGL_PLATFORM", backend)
    p = subprocess.run([sys.executable, "-c", script, *map(str, args)], env=env, capture_output=True, text=True,
                       timeout=300)
    if p.returncode == 3:
        unavailable((p.stdout + p.stderr).strip()[-300:])
    assert p.returncode == 0, p.stderr[-2000:]


def test_rendered_frame_is_not_blank(tmp_path):
    frames_file, gif = tmp_path / "frames.npy", tmp_path / "robot.gif"
    _run_render_script(RENDER_SCRIPT, HAND_ROBOTS / "xml" / "biped.xml", frames_file, gif)
    frames = np.load(frames_file)
    assert frames.shape == (2, 120, 160, 3) and frames.dtype == np.uint8
    f = frames[0].astype(int)
    assert f.std() > 10  # not one flat colour
    torso = (f[..., 0] > 150) & (f[..., 1] < 140) & (f[..., 2] < 100)  # the orange torso is in view
    assert torso.sum() > 20
    assert gif.stat().st_size > 0


GRID_SCRIPT = """
import sys, mujoco, numpy as np
from mmjax.render import RenderError, render_frames, render_mjcf, tile
from mmjax.envs import EnvConfig, template_for
from unimals.robot import load_robot
W, H, T = 160, 120, 40
robots = [load_robot(f) for f in sys.argv[1:3]]

def walk(t, k):  # robot k at rest, its torso carried 2 m along x and 1 m along y, then held
    q = np.repeat(mujoco.MjModel.from_xml_string(render_mjcf(t, k)).qpos0[None], T, 0)
    s = np.minimum(np.arange(T), T // 2) / (T // 2)
    q[:, 0] += 2.0 * s
    q[:, 1] += 1.0 * s
    return render_frames(t, k, q, width=W, height=H)

try:
    both = template_for(robots, EnvConfig(), "ft")  # the smaller robot gets ghost slots
    grid = tile([walk(both, k) for k in range(2)])
    alone = [walk(template_for([r], EnvConfig(), "ft"), 0)[-1] for r in robots]
except RenderError as e:
    print(e)
    sys.exit(3)
np.savez(sys.argv[3], grid=grid[-1], alone=np.stack(alone))
"""


def test_grid_tiles_show_their_robot(tmp_path):
    """Each tile of a grid video (several robots in one template, so ghost slots) shows its robot
    as that robot's own video does, framed at the tile centre after the robot has moved. The ghost
    geoms parked 100+ m up once inflated the scene extent, so MuJoCo's near clip plane (1% of it)
    sat metres from the camera and cut the robot out of its tile."""
    out = tmp_path / "grid.npz"
    _run_render_script(GRID_SCRIPT, HAND_ROBOTS / "xml" / "biped.xml", HAND_ROBOTS / "xml" / "chain.xml", out)
    data = np.load(out)
    grid, alone = data["grid"].astype(int), data["alone"].astype(int)
    H, W = alone.shape[1:3]
    assert grid.shape == (H, 2 * W, 3)
    for k in range(2):
        cell = grid[:, k * W:(k + 1) * W]
        differ = (np.abs(cell - alone[k]).max(-1) > 30).mean()
        assert differ < 0.001, f"tile {k} differs from the robot's own video in {differ:.1%} of its pixels"
        torso = (cell[..., 0] > 150) & (cell[..., 1] < 140) & (cell[..., 2] < 100)
        limbs = (cell[..., 2] > 120) & (cell[..., 0] < 100) & (cell[..., 1] < 150)
        assert torso.sum() > 5 and limbs.sum() > 50, (torso.sum(), limbs.sum())
        ys, xs = np.nonzero(torso | limbs)
        assert abs(ys.mean() / H - 0.5) < 0.25 and abs(xs.mean() / W - 0.5) < 0.25  # the camera followed
