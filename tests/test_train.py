"""The trainer (`python -m mmjax.train`): CLI and presets, output layout, exact resume, a killed
run resuming. CPU, on the stand-in env (`--task toy`, no physics); the real env's run is
tests/test_regression.py."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from mmjax import config as C
from mmjax import physics, train
from mmjax.checkpoint import Checkpointer, complete_steps, restore_subtrees
from mmjax.checkpoint import main as checkpoint_main
from mmjax.envs.core import CHECKPOINTED_DATA
from mmjax.metrics import TIMING_COLUMNS, MetricsLogger, read_csv
from mmjax.rollout import episode_metrics, init_episode_stats, update_episode_stats, window_means
from mmjax.template import build_template
from unimals.robot import load_robot_dir

from experiment_scripts import load_script
from side_by_side import Started, selected

REPO = Path(__file__).resolve().parents[1]


def tiny(out: Path, iterations: int = 6, **train_fields) -> C.Config:
    """A toy-task config that compiles and runs in seconds; with a (small, all-zero) heightmap
    input, so the terrain tasks' model path runs too."""
    ppo = C.PPOConfig(num_envs=8, rollout_steps=8, total_env_steps=64 * iterations, epochs=2, minibatch_size=32)
    model = C.ModelConfig(d_model=16, num_layers=1, num_heads=2, ffn_dim=32, max_limbs=5, ext_mix="late",
                          ext_hidden_dims=(8,), decoder_dims=(8,))
    return C.Config(
        model=model,
        ppo=ppo,
        balance=C.BalanceConfig(warmup_iters=2, seed_episodes=2),
        train=C.TrainConfig(task="toy", out=str(out), checkpoint_every=2, progress=False, **train_fields),
    )


def tiny_args(out: Path, iterations: int) -> list[str]:
    return [
        "--task", "toy", "--out", str(out), "--envs", "8", "--ppo.rollout-steps", "8",
        "--total-steps", str(64 * iterations), "--ppo.epochs", "2", "--ppo.minibatch-size", "32",
        "--model.d-model", "16", "--model.num-layers", "1", "--model.ffn-dim", "32",
        "--model.max-limbs", "5", "--balance.warmup-iters", "2", "--balance.seed-episodes", "2",
        "--checkpoint-every", "2", "--progress", "False",
    ]


def leaves_by_path(tree) -> dict:
    """A pytree's leaves as numpy arrays keyed by their path (typed PRNG keys as their raw data)."""
    def plain(x):
        return np.asarray(jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x)
    return {jax.tree_util.keystr(p, simple=True, separator="/"): plain(x)
            for p, x in jax.tree_util.tree_leaves_with_path(tree)}


def reproducible(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def same_rows(a, b):
    a, b = reproducible(a), reproducible(b)
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            assert ra[k] == rb[k] or (np.isnan(ra[k]) and np.isnan(rb[k])), (ra["iteration"], k, ra[k], rb[k])


# ------------------------------------------------------------------------------ CLI and presets


def test_cli_presets_and_overrides():
    cli = train.parse_args([])
    assert cli.preset == "auto" and cli.resume == ""
    # No GPU here: auto = smoke (a few bundled robots, tiny model); on a GPU it is the default.
    assert cli.config == (C.default() if train.has_gpu() else C.smoke())
    cli = train.parse_args(["--preset", "paper", "--task", "vt", "--envs", "64", "--total-steps", "1000000",
                            "--seed", "3", "--ppo.epochs", "4", "--fidelity.bootstrap-time-limit", "False",
                            "--robots", str(REPO / "tests" / "robots"), "--num-robots", "2", "--out", "x"])
    cfg = cli.config
    assert cfg.model.num_heads == 1 and cfg.ppo.entropy_coef == 0.01  # paper preset kept
    assert (cfg.train.task, cfg.ppo.num_envs, cfg.ppo.total_env_steps, cfg.seed) == ("vt", 64, 1_000_000, 3)
    assert cfg.ppo.epochs == 4 and not cfg.fidelity.bootstrap_time_limit
    assert (cfg.train.num_robots, cfg.train.out) == (2, "x")
    # --task picks the reference's heads for the task (heightmap encoder, decoder [64] on VT);
    # explicit model flags still win.
    assert (cfg.model.ext_mix, cfg.model.decoder_dims) == ("late", (64,))
    assert train.parse_args(["--task", "vt", "--model.ext-mix", "none"]).config.model.ext_mix == "none"
    assert train.parse_args(["--task", "obstacles"]).config.model.decoder_dims == (64, 64)
    assert train.parse_args(["--preset", "reference"]).config.fidelity == C.FidelityConfig.reference()
    assert train.parse_args(["--preset", "default", "--ppo.num-envs", "7"]).config.ppo.num_envs == 7
    for name, preset in C.PRESETS.items():
        cfg = preset()
        assert C.from_dict(C.Config, json.loads(json.dumps(C.to_dict(cfg)))) == cfg, name
        train.validate(cfg)


def test_help_lists_the_options(capsys):
    with pytest.raises(SystemExit) as e:
        train.parse_args(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--preset", "--resume", "--task", "--robots", "--total-steps", "--envs", "--seed", "--out",
                 "--ppo.minibatch-size", "--model.num-heads"):
        assert flag in text, flag


@pytest.mark.parametrize(
    "args, message",
    [
        (["--ppo.minibatch-size", "100000"], "--ppo.minibatch-size 100000 is larger than"),
        (["--envs", "0"], "--envs/--ppo.num-envs must be >= 1"),
        (["--total-steps", "10"], "--total-steps 10 is less than one iteration"),
        (["--model.d-model", "33"], "not divisible"),
        (["--robots", "/no/such/folder"], "no such folder"),
        (["--preset", "huge"], "--preset 'huge'"),
        (["--resume", "/no/such/run"], "no config.json"),
        (["--env.frame-skip", "0"], "--env.frame-skip must be >= 1 (got 0)"),
        (["--model.ffn-impl", "fused", "--model.encoder-dropout", "0.1"], "it needs --model.encoder-dropout 0"),
        (["--model.ffn-impl", "fused", "--model.ffn-dim", "1000"], "ffn_dim a power of two >= 16 (got 1000)"),
    ],
)
def test_bad_config_value_gives_clear_error(args, message, capsys):
    assert train.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err, err


TORSO_ONLY = """<mujoco><worldbody><body name="torso/0" pos="0 0 0.5"><joint name="root" type="free"/>
<geom name="torso/0" type="sphere" size="0.1"/></body></worldbody></mujoco>"""


@pytest.mark.parametrize("case, message", [
    ("malformed", "biped.xml: unparsable XML"),
    ("empty metadata", "biped.json: metadata lacks num_limbs, dof"),
    ("torso only", "biped.xml: no limbs"),
])
def test_robots_that_cannot_be_trained_are_refused_in_one_line(case, message, tmp_path, capsys):
    """A robot folder the trainer cannot use ends the command with one line naming the file and
    the problem, before anything is compiled: a file that is not XML, metadata without the
    robot's counts (it used to be accepted), a torso without limbs (nothing to actuate)."""
    folder = tmp_path / "robots"
    for sub in ("xml", "metadata"):
        (folder / sub).mkdir(parents=True)
    xml, meta = REPO / "tests" / "robots" / "xml" / "biped.xml", REPO / "tests" / "robots" / "metadata" / "biped.json"
    (folder / "xml" / "biped.xml").write_text(
        {"malformed": xml.read_text()[:-40], "torso only": TORSO_ONLY}.get(case, xml.read_text()))
    (folder / "metadata" / "biped.json").write_text("{}" if case == "empty metadata" else meta.read_text())
    assert train.main(["--robots", str(folder), "--out", str(tmp_path / "run"), "--progress", "False"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "run" / "config.json").exists()


@pytest.mark.parametrize("args, flag", [(["--envs", "many"], "--envs"), (["--task", "swim"], "--task"),
                                        (["--model.matmul-dtype", "float16"], "--model.matmul-dtype"),
                                        (["--env.task", "vt"], "--env.task")])
def test_unparsable_value_is_refused_by_the_parser(args, flag, capsys):
    """Types and closed choices (Literal fields) are the CLI library's to check; derived values
    (the env's task and number of envs) are not flags at all."""
    with pytest.raises(SystemExit) as e:
        train.parse_args(args)
    assert e.value.code == 2
    assert flag in capsys.readouterr().err


# ------------------------------------------------------------------------------ logging pieces


def test_episode_windows_equal_per_episode_processing():
    rng = np.random.default_rng(0)
    k, window = 4, 3
    stats = init_episode_stats(k, window)
    ref = [[] for _ in range(k)]
    for _ in range(3):
        robots = rng.integers(0, k, (6, 5))
        returns = rng.normal(size=(6, 5)).astype(np.float32)
        lengths = rng.integers(1, 9, (6, 5))
        done = rng.random((6, 5)) < 0.4
        stats = update_episode_stats(stats, jnp.asarray(robots), jnp.asarray(returns), jnp.asarray(lengths),
                                     jnp.asarray(done))
        for t in range(6):
            for n in range(5):
                if done[t, n]:
                    ref[robots[t, n]].append((returns[t, n], lengths[t, n]))
    mean_return, mean_length = map(np.asarray, window_means(stats))
    for r in range(k):
        last = ref[r][-window:]
        assert int(stats.count[r]) == len(ref[r])
        if last:
            np.testing.assert_allclose(mean_return[r], np.mean([x[0] for x in last]), rtol=1e-6)
            np.testing.assert_allclose(mean_length[r], np.mean([x[1] for x in last]), rtol=1e-6)
        else:
            assert np.isnan(mean_return[r])


def test_reference_mean_return_by_hand():
    """The reference's training figure: per robot the mean raw return of its last 10 completed
    episodes, averaged over all K robots, and empty (NaN) while any robot has no episode; the
    figure over the robots that have episodes (`mean_return`) is defined from the first one."""
    stats = init_episode_stats(3)  # the trainer's window: 10 episodes
    one = lambda stats, robot, ret: update_episode_stats(  # noqa: E731
        stats, jnp.asarray([robot]), jnp.asarray([ret], jnp.float32), jnp.asarray([5]), jnp.asarray([True]))
    for r in range(1, 13):  # robot 0: returns 1 .. 12; its window holds 3 .. 12
        stats = one(stats, 0, float(r))
    for r in (10.0, 20.0, 30.0):  # robot 1: three episodes
        stats = one(stats, 1, r)
    no_episode = {"done": jnp.zeros((1, 1), bool), "ret": jnp.zeros((1, 1)), "length": jnp.zeros((1, 1)),
                  "terminated": jnp.zeros((1, 1), bool), "counters": {}}
    m = episode_metrics(no_episode, stats)
    assert np.isnan(float(m["reference_mean_return"]))  # robot 2 has no episode yet
    np.testing.assert_allclose(float(m["mean_return"]), (7.5 + 20.0) / 2)
    stats = one(stats, 2, 5.0)
    m = episode_metrics(no_episode, stats)
    np.testing.assert_allclose(float(m["reference_mean_return"]), (7.5 + 20.0 + 5.0) / 3, rtol=1e-6)
    np.testing.assert_allclose(float(m["mean_return"]), float(m["reference_mean_return"]))


def test_comparison_table_reads_every_run_at_equal_env_steps(tmp_path):
    """`compare`'s table: every run read at the furthest env steps all reached (run a went on to
    iteration 4, b stopped at 3), the latest evaluation up to there (a's evaluation at iteration 4
    is past it), NaN resets averaged over those iterations; a figure not yet defined reads '-' and
    a column a run lacks 'n/a'; and the table is written beside the PNG."""
    nan = float("nan")
    runs = {"a": [(1, nan, 5.0, 0, 1000.0), (2, 3.0, nan, 2, 2000.0), (3, 4.0, nan, 1, 3000.0), (4, 9.0, 99.0, 0, 10.0)],
            "b": [(1, nan, nan, 3, 500.0), (2, nan, 7.0, 0, 700.0), (3, nan, nan, 0, 600.0)]}
    for name, rows in runs.items():
        (tmp_path / name).mkdir()
        logger = MetricsLogger(tmp_path / name, tensorboard=False)
        for it, ref, ev, bad, speed in rows:
            logger.log({"iteration": it, "env_steps": 100 * it, "reference_mean_return": ref, "eval_return": ev,
                        "info_nan_reset": bad, "steps_per_s": speed})
        logger.close()
    old = tmp_path / "old"  # a run written before the columns existed
    old.mkdir()
    (old / "metrics.csv").write_text("iteration,env_steps,mean_return\n1,100,1.0\n2,200,2.0\n3,300,3.0\n")
    from mmjax.metrics import comparison_table, main as metrics_main

    lines = comparison_table([tmp_path / "a", tmp_path / "b", old], ["A", "B", "O"]).splitlines()
    assert lines[0].startswith("At 300 env steps")
    assert lines[-3:] == ["| A | 3 | 4.0 | 5.0 (100) | 1.00 | 2,000 |",
                          "| B | 3 | - | 7.0 (200) | 1.00 | 600 |",
                          "| O | 3 | n/a | n/a | n/a | n/a |"]
    png = tmp_path / "ab.png"
    assert metrics_main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(png)]) == 0
    assert (tmp_path / "ab.md").read_text().splitlines()[-1] == "| b | 3 | - | 7.0 (200) | 1.00 | 600 |"


def test_robots_table_spreads_the_return_over_robots(tmp_path, capsys):
    """`robots`' table of a run: at each asked iteration the mean of the robots' returns (robot
    d without an episode yet at iteration 1 is left out, and counted), the deciles by linear
    interpolation, the lowest and highest, the robots at the time limit (episode length 10:
    lengths >= 9.9) with their mean return, and those ending before step 5; an iteration the run
    lacks, or a run without per-robot columns, is a one-line error; the figure and the table are
    written."""
    C.save_json(C.Config(env=C.EnvConfig(episode_length=10)), tmp_path / "config.json")
    logger = MetricsLogger(tmp_path, tensorboard=False)
    names = ["a", "b", "c", "d"]
    at = {1: ([1.0, 2.0, 3.0, float("nan")], [10.0, 4.0, 6.0, float("nan")]),
          2: ([8.0, 0.0, 4.0, 2.0], [10.0, 9.95, 3.0, 4.9])}
    for it, (ret, length) in at.items():
        logger.log({"iteration": it, "env_steps": 100 * it,
                    **{f"return/{n}": v for n, v in zip(names, ret)}, **{f"length/{n}": v for n, v in zip(names, length)}})
    logger.close()
    from mmjax.metrics import main as metrics_main, robots_table

    rows = robots_table(tmp_path, [1, 2]).splitlines()
    assert "time limit (10 steps)" in rows[0] and "before step 5" in rows[0]
    deciles = lambda v: " / ".join(f"{x:.0f}" for x in np.percentile(v, range(10, 100, 10)))  # noqa: E731
    assert rows[2] == f"| 1 | 100 | 3 of 4 | 2.0 | {deciles([1, 2, 3])} | 1.0 | 3.0 | 1, 1.0 | 1 |"
    assert rows[3] == f"| 2 | 200 | 4 of 4 | 3.5 | {deciles([8, 0, 4, 2])} | 0.0 | 8.0 | 2, 4.0 | 2 |"
    assert robots_table(tmp_path) == "\n".join(rows[:2] + rows[3:])  # the last iteration by default
    with pytest.raises(ValueError, match="no iteration 7 in metrics.csv \\(it holds 1-2\\)"):
        robots_table(tmp_path, [7])
    png = tmp_path / "spread.png"
    assert metrics_main(["robots", str(tmp_path), "--at", "1", "2", "--out", str(png), "--reference", "5"]) == 0
    assert png.stat().st_size > 0 and (tmp_path / "spread.md").read_text().splitlines()[-1] == rows[3]
    (tmp_path / "none").mkdir()
    (tmp_path / "none" / "metrics.csv").write_text("iteration,env_steps\n1,100\n")
    assert metrics_main(["robots", str(tmp_path / "none")]) == 2
    assert capsys.readouterr().err == f"error: {tmp_path / 'none'}: no per-robot returns in metrics.csv\n"


def test_background_compile_returns_its_result_and_raises_its_error():
    """The loop's helper for the evaluation's compile: the result and its seconds, or the error
    raised in the waiting thread."""
    from mmjax.loop import _in_background

    wait = _in_background(lambda: (time.sleep(0.2), "compiled")[1])
    result, seconds = wait()
    assert result == "compiled" and seconds >= 0.2
    wait = _in_background(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        wait()


def test_checkpoint_size_parts_sum_the_leaves_by_subtree():
    """experiments/checkpoint_size.py's breakdown: bytes per subtree two levels deep, per leaf
    below the expanded one, typed PRNG keys as their raw uint32 words; the parts add up. What a
    checkpoint stores of MJX data: its kept fields only."""
    script = load_script("checkpoint_size")
    tree = {"env": {"data": {"qpos": jnp.zeros((4, 3)), "_impl": {"efc_J": jnp.zeros((4, 5, 3)), "M": jnp.zeros(6)}},
                    "obs": jnp.zeros(2, jnp.int8)},
            "train": {"params": {"w": jnp.zeros((2, 2)), "b": jnp.zeros(2)}}, "key": jax.random.key(0)}
    parts = script.parts(tree)
    assert parts == {"env/data": 48, "env/data/_impl/efc_J": 240, "env/data/_impl/M": 24, "env/obs": 2,
                     "train/params": 24, "key": 8}
    data = physics.batch_data(build_template(load_robot_dir(REPO / "tests" / "robots")), 2)
    memory, stored = script.parts({"env": {"data": data}}), script.parts({"env": {"data": data}}, stored=True)
    assert "env/data/_impl/efc_J" in memory and "env/data" in memory
    kept = sum(np.asarray(getattr(data, f)).nbytes for f in CHECKPOINTED_DATA)
    assert stored == {"env/data": kept} and kept < sum(memory.values()) / 3


def test_metrics_csv_leaves_unmeasured_cells_empty_and_grows_its_header(tmp_path):
    """NaN (not measured) is written as an empty cell and read back as NaN; a resumed run whose
    rows carry new columns extends the old file's header, the old rows empty there."""
    logger = MetricsLogger(tmp_path, tensorboard=False)
    logger.log({"iteration": 1, "mean_return": 2.5, "eval_return": float("nan")})
    logger.close()
    text = (tmp_path / "metrics.csv").read_text().splitlines()
    assert text == ["iteration,mean_return,eval_return", "1,2.5,"]
    logger = MetricsLogger(tmp_path, tensorboard=False)
    logger.log({"iteration": 2, "mean_return": 3.0, "eval_return": 4.0, "reference_mean_return": 3.5})
    logger.close()
    header, rows = read_csv(tmp_path / "metrics.csv")
    assert header == ["iteration", "mean_return", "eval_return", "reference_mean_return"]
    assert np.isnan(rows[0]["eval_return"]) and np.isnan(rows[0]["reference_mean_return"])
    assert (rows[1]["eval_return"], rows[1]["reference_mean_return"]) == (4.0, 3.5)


def test_checkpoint_restores_every_leaf_of_an_mjx_carry(tmp_path):
    """Checkpointer.save then restore into a template whose every leaf differs (as a resume
    restores into a fresh carry): each leaf comes back as saved, the MJX data's integration state
    (the solver warm start included) and what the env's step reads of it, the per-env terrain and
    a typed PRNG key included; the physics fields the next step recomputes are not stored and,
    like empty leaves, come from the template (`test_checkpointed_state_steps_as_the_whole_state`
    in test_envs.py shows that the env steps the same from it)."""
    template = build_template(load_robot_dir(REPO / "tests" / "robots"))
    data = physics.batch_data(template, 2)
    rng = np.random.default_rng(0)

    def filled(x, offset):
        x = np.asarray(x)
        if x.dtype == bool:
            return jnp.asarray(np.full(x.shape, offset == 0))
        if x.dtype.kind in "iu":
            return jnp.asarray(np.full(x.shape, offset, x.dtype))
        return jnp.asarray(rng.normal(size=x.shape).astype(x.dtype) + offset)

    def carry(offset, seed):
        return {"env": {"data": jax.tree.map(lambda x: filled(x, offset), data),
                        "terrain": filled(np.zeros((2, 12), np.float32), offset),
                        "hfield": jnp.zeros((2, 0), jnp.float32), "key": jax.random.key(seed)}}

    saved, fresh = carry(1, 1), carry(0, 2)
    assert isinstance(saved["env"]["data"], mjx.Data)
    ckpt = Checkpointer(tmp_path / "checkpoints", keep=1)
    ckpt.save(1, saved, {"iteration": 1})
    ckpt.wait()
    restored, meta = ckpt.restore(fresh)
    ckpt.close()
    assert meta["iteration"] == 1
    assert jax.dtypes.issubdtype(restored["env"]["key"].dtype, jax.dtypes.prng_key)
    a, b, f = leaves_by_path(restored), leaves_by_path(saved), leaves_by_path(fresh)
    assert a.keys() == b.keys()
    assert any("qacc_warmstart" in n for n in a) and any("terrain" in n for n in a)
    kept = ["env/data/" + n for n in CHECKPOINTED_DATA]
    recomputed = [k for k in a if k.startswith("env/data/") and k not in kept]
    assert "env/data/_impl/efc_J" in recomputed and "env/data/xpos" not in recomputed
    for k in a:
        assert np.size(b[k]) == 0 or not np.array_equal(b[k], f[k]), k  # the template differed
        assert a[k].dtype == b[k].dtype and np.array_equal(a[k], f[k] if k in recomputed else b[k]), k
    stored = restore_subtrees(tmp_path / "checkpoints", 1, ["env"])[0]["env"]["data"]
    assert "qpos" in stored and "efc_J" not in stored.get("_impl", {})


def test_metrics_csv_truncation_drops_rows_after_checkpoint_and_partial_lines(tmp_path):
    log = MetricsLogger(tmp_path, tensorboard=False)
    for i in range(1, 6):
        log.log({"iteration": i, "env_steps": 10 * i, "mean_return": 0.1 * i, "episodes": 2})
    log.close()
    with open(tmp_path / "metrics.csv", "a") as f:
        f.write("6,60,0.")  # a killed writer's last line
    MetricsLogger(tmp_path, tensorboard=False).truncate_after(3)
    header, rows = read_csv(tmp_path / "metrics.csv")
    assert header == ["iteration", "env_steps", "mean_return", "episodes"]
    assert [r["iteration"] for r in rows] == [1, 2, 3] and rows[2]["mean_return"] == 0.1 * 3


# ------------------------------------------------------------------------------ runs


def test_output_layout_and_resume_equals_uninterrupted(tmp_path):
    n, m = 3, 3
    full = tmp_path / "full"
    train.run(tiny(full, n + m))
    assert (full / "config.json").is_file() and (full / "curve.png").stat().st_size > 0
    saved = C.load_json(full / "config.json")
    record = C.read_record(full)
    assert saved.train.task == "toy" and record["model"] == {"token_dim": 52, "hfield_dim": 6, "num_robots": 3}
    assert record["robots"] == ["toy0", "toy1", "toy2"] and record["envs_per_device"] == 8
    assert list((full / "tb").glob("events.out.tfevents.*"))
    assert json.loads((full / "summary.json").read_text())[-1]["finished"]
    ckpt = Checkpointer(full / "checkpoints")
    assert ckpt.all_steps() == [2, 4, 6]  # every 2 iterations and the last; keep 3
    ckpt.close()
    _, rows = read_csv(full / "metrics.csv")
    assert [r["iteration"] for r in rows] == list(range(1, n + m + 1))
    for col in ("mean_return", "median_return", "episode_length_mean", "prob/toy0", "return/toy2", "loss",
                "approx_kl", "clip_fraction", "entropy", "steps_per_s", "learning_rate"):
        assert col in rows[0], col

    split = tmp_path / "split"
    summary = train.run(tiny(split, n + m), stop_after=n)
    assert summary["iterations"] == [0, n] and not summary["finished"]
    # Moved to another machine as pieces of a bounded size (`python -m mmjax.checkpoint pack`,
    # then unpack there): a run folder resumes where it is, not where it was written.
    packed, moved = tmp_path / "packed", tmp_path / "moved"
    assert checkpoint_main(["pack", str(split), str(packed), "--piece-mib", "0.05"]) == 0
    manifest = json.loads((packed / "manifest.json").read_text())
    assert manifest["checkpoint"] == n and manifest["meta"]["iteration"] == n and len(manifest["pieces"]) > 1
    assert all(p["bytes"] <= 0.05 * 2**20 for p in manifest["pieces"])
    assert sorted(x.name for x in packed.iterdir()) == ["manifest.json"] + [p["name"] for p in manifest["pieces"]]
    assert checkpoint_main(["unpack", str(packed), str(moved)]) == 0
    assert complete_steps(moved / "checkpoints") == [n] and complete_steps(split / "checkpoints") == [2, n]
    assert (moved / "metrics.csv").read_bytes() == (split / "metrics.csv").read_bytes()
    assert checkpoint_main(["unpack", str(packed), str(moved)]) == 2  # never over a run
    last = packed / manifest["pieces"][-1]["name"]
    last.write_bytes(last.read_bytes()[:-1] + b"?")
    assert checkpoint_main(["unpack", str(packed), str(tmp_path / "other")]) == 2  # a damaged piece
    as_old_version(moved)  # and one written by an older version resumes the same
    assert train.main(["--resume", str(moved)]) == 0
    split = moved
    _, split_rows = read_csv(split / "metrics.csv")
    same_rows(rows, split_rows)
    assert [s["iterations"] for s in json.loads((split / "summary.json").read_text())] == [[0, n], [n, n + m]]

    from mmjax.metrics import main as metrics_main, sessions_table

    table = [[c.strip() for c in line.strip("|").split("|")] for line in sessions_table(split).splitlines()[2:]]
    assert [row[:3] for row in table] == [["1", f"0-{n}", f"{64 * n:,}"], ["2", f"{n}-{n + m}", f"{64 * (n + m):,}"],
                                          ["all 2", f"0-{n + m}", ""]]
    assert metrics_main(["sessions", str(split)]) == 0

    png = tmp_path / "compare.png"
    assert metrics_main(["compare", str(full), str(split), "--labels", "full", "split", "--out", str(png)]) == 0
    assert png.stat().st_size > 0
    assert metrics_main(["compare", str(full), str(split), "--labels", "one", "--out", str(png)]) == 2
    assert metrics_main(["compare", str(tmp_path / "nothing"), "--out", str(png)]) == 2


def as_old_version(run: Path, **model_fields) -> None:
    """The run folder as an older version wrote it: no run.json, and config.json with the values
    now derived (the env's task and number of envs, the balancing scale, the model's widths)."""
    record = json.loads((run / "run.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    cfg["env"].update(task=record["task"], num_envs=cfg["ppo"]["num_envs"])
    cfg["balance"]["max_episode_length"] = record["episode_length"]
    cfg["model"].update(record["model"], **model_fields)
    (run / "config.json").write_text(json.dumps(cfg))
    (run / "run.json").unlink()


def _complete_checkpoints(out: Path) -> list[int]:
    d = out / "checkpoints"
    if not d.is_dir():
        return []
    return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit() and (p / "commit_success.txt").exists())


KILLED_ITERATIONS = 30


def _running_after_first_checkpoint(out: Path, args: list[str], cwd: Path) -> tuple[subprocess.Popen, dict]:
    """`python -m mmjax.train ARGS` (writing to `out`) started in its own process and returned,
    with its environment, once its first checkpoint is complete; it is still running then."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "mmjax.train", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while not _complete_checkpoints(out) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, proc.communicate()[1][-2000:]
    return proc, env


@pytest.fixture(scope="module", autouse=True)
def uninterrupted_run(tmp_path_factory, request):
    """The uninterrupted run that `test_killed_run_resumes` compares with, started with the
    module as a process of its own (`python -m mmjax.train`): it compiles the run's programs
    beside the module's first tests and leaves them in the suite's compilation cache, from which
    the run to be killed and its resume load them."""
    if not selected(request, "test_killed_run_resumes"):
        yield None
        return
    tmp = tmp_path_factory.mktemp("uninterrupted")
    out = tmp / "run"
    started = Started(["-m", "mmjax.train", *tiny_args(out, KILLED_ITERATIONS), "--tensorboard", "False"],
                      tmp / "log", cwd=tmp)
    yield out, started
    started.stop()


def test_killed_run_resumes(tmp_path, uninterrupted_run):
    """SIGKILL a run at a random moment after its first checkpoint, plant an unfinished
    checkpoint (a save that never completed), then --resume: the run completes and its metrics
    are those of an uninterrupted run."""
    iterations = KILLED_ITERATIONS
    out = tmp_path / "run"
    proc, env = _running_after_first_checkpoint(out, tiny_args(out, iterations), tmp_path)
    time.sleep(np.random.default_rng().uniform(0.0, 1.0))
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    done = _complete_checkpoints(out)
    assert done and done[-1] < iterations, done
    # A save killed midway leaves an Orbax temporary folder; it must be ignored.
    fake = out / "checkpoints" / f"{done[-1] + 2}.orbax-checkpoint-tmp"
    (fake / "state").mkdir(parents=True, exist_ok=True)
    (fake / "state" / "manifest.ocdbt").write_bytes(b"\0" * 7)

    resumed = subprocess.run([sys.executable, "-m", "mmjax.train", "--resume", str(out)], cwd=tmp_path,
                             env=env, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"resumed from checkpoint {done[-1]}" in resumed.stdout
    _, rows = read_csv(out / "metrics.csv")
    assert [r["iteration"] for r in rows] == list(range(1, iterations + 1))
    assert _complete_checkpoints(out)[-1] == iterations

    reference, started = uninterrupted_run
    straight = started.wait(timeout=600)
    assert straight.returncode == 0, straight.stderr[-2000:]
    _, ref_rows = read_csv(reference / "metrics.csv")
    same_rows(ref_rows, rows)


def test_ctrl_c_stops_the_run_with_a_checkpoint(tmp_path):
    """The first Ctrl-C (SIGINT) stops training as a time limit does: the running iteration is
    written and checkpointed, one line says how to continue, no traceback, exit status 130. The
    checkpoints come every 4 iterations here, so the stop's own checkpoint is the last one."""
    out = tmp_path / "run"
    args = tiny_args(out, KILLED_ITERATIONS)
    args[args.index("--checkpoint-every") + 1] = "4"
    proc, _ = _running_after_first_checkpoint(out, args, tmp_path)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-2000:]
    _, rows = read_csv(out / "metrics.csv")
    last = int(rows[-1]["iteration"])
    assert [r["iteration"] for r in rows] == list(range(1, last + 1))
    assert 4 <= last < KILLED_ITERATIONS
    assert _complete_checkpoints(out)[-1] == last
    assert f"interrupted (Ctrl-C): checkpoint of iteration {last} saved; continue with" in stdout
    assert json.loads((out / "summary.json").read_text())[-1]["interrupted"]


def test_resume_refuses_changed_run_fields_and_out_reuse(tmp_path, capsys):
    out = tmp_path / "run"
    (out).mkdir()
    C.save_json(tiny(out), out / "config.json")
    assert train.main(["--resume", str(out), "--ppo.epochs", "3"]) == 2
    assert "cannot change ppo.epochs" in capsys.readouterr().err
    assert train.main(["--task", "toy", "--out", str(out)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    # run.json: the derived values must still be those the run was built with (here: an old
    # version's config.json recording another heightmap width than this version derives)
    from mmjax.files import write_json
    from mmjax.run import build_run

    write_json(out / "run.json", build_run(tiny(out)).record)
    as_old_version(out, hfield_dim=4)
    assert train.main(["--resume", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: --resume {out}: model.hfield_dim was 4, is 6 now") and err.count("\n") == 1, err


# ------------------------------------------------------------------------------ the real env


@pytest.mark.slow
def test_real_env_smoke_with_spread_phases_and_periodic_evaluation(tmp_path):
    """The trainer on the real env, with 6-step episodes that cannot end by a fall (fall ratio
    -1): with spread phases most first episodes hit a shortened limit (``info_phase_cut``) and are
    not counted as episodes, every other timeout is; the periodic evaluation runs on its own env
    without spread phases, so its episodes are the full 6 steps at every evaluation. The run is
    tests/test_regression.py's smoke_ft (3 iterations of 4 envs x 16 steps) with the evaluation
    after every iteration: its training programs come from the suite's compilation cache when
    that test (or the notebooks', the same run) ran first."""
    from test_regression import RUNS

    out = tmp_path / "real"
    args = list(RUNS["smoke_ft"])
    args[args.index("--robots") + 1] = str(REPO / "tests" / "robots")
    value = lambda flag: args[args.index(flag) + 1]  # noqa: E731
    assert (value("--env.episode-length"), value("--env.fall-ratio"), value("--env.spread-phases")) == (
        "6", "-1", "True"), args  # what the checks below assume
    assert train.main(args + ["--eval-every", "1", "--out", str(out), "--progress", "False"]) == 0
    header, rows = read_csv(out / "metrics.csv")
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    assert np.isfinite(rows[-1]["loss"])
    assert {"reference_mean_return", "eval_return", "eval_length"} <= set(header)
    assert rows[0]["info_phase_cut"] >= 1  # 4 first episodes, each cut with probability 5/6
    for r in rows:
        assert r["episodes"] == r["info_timeout"] - r["info_phase_cut"] and r["info_fell"] == 0
        assert r["eval_length"] == 6.0 and np.isfinite(r["eval_return"])
    assert rows[1]["info_phase_cut"] == rows[2]["info_phase_cut"] == 0  # only first episodes are cut
    # 16 steps of 4 envs: every env completes at least one full 6-step episode, so both robots have
    # episodes and the reference's figure is defined
    assert np.isfinite(rows[1]["reference_mean_return"])


TERRAIN_ITERATIONS, TERRAIN_RESUME = 4, 2


@pytest.fixture(scope="module", autouse=True)
def terrain_first_session(tmp_path_factory, request):
    """The first session of `test_run_on_terrain_resumes_exactly`, started with the module: its
    compile of the real env's iteration runs in a subprocess beside the module's toy tests."""
    if not selected(request, "test_run_on_terrain_resumes_exactly"):
        yield None
        return
    tmp = tmp_path_factory.mktemp("terrain")
    out, env = tmp / "run", dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(tmp / "jax_cache"))
    args = ["--preset", "smoke", "--task", "cylinders", "--robots", str(REPO / "tests" / "robots"), "--envs", "2",
            "--ppo.rollout-steps", "4", "--total-steps", str(2 * 4 * TERRAIN_ITERATIONS), "--ppo.epochs", "1",
            "--ppo.minibatch-size", "8", "--env.episode-length", "6", "--checkpoint-every", "1", "--out", str(out),
            "--progress", "False", "--tensorboard", "False"]
    first = Started(["-m", "mmjax.train", *args], tmp / "first", env, cwd=tmp)
    yield tmp, out, env, first
    first.stop()


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_run_on_terrain_resumes_exactly(terrain_first_session):
    """The real env with terrain (the cylinder task: MJX state with contacts and solver warm
    start, one terrain array per env, episodes mid-way and the env's PRNG key in the checkpoint):
    a run that loses everything after its second checkpoint (its later checkpoints deleted, as
    a kill before they were written would) resumes from it and computes the iterations again
    exactly as the uninterrupted run did, metric by metric and then its whole final state bit for
    bit. The episodes (6 steps, 4 per iteration) end before that checkpoint, with a new robot and
    terrain drawn, and their second episodes are cut by it and end after the resume. (A restore
    that takes the warm start or the terrain from the fresh carry still resumes identically here:
    `test_checkpoint_restores_every_leaf_of_an_mjx_carry` checks every leaf.) Both sessions are
    processes of `python -m mmjax.train` sharing a JAX compilation cache, so the second loads the
    compiled iteration instead of compiling it again."""
    tmp, out, env, first = terrain_first_session
    done = first.wait(timeout=1200)
    assert done.returncode == 0, done.stderr[-3000:]
    _, rows = read_csv(out / "metrics.csv")
    assert [r["iteration"] for r in rows] == list(range(1, TERRAIN_ITERATIONS + 1))
    assert all(np.isfinite(r["loss"]) for r in rows)
    assert sum(r["episodes"] for r in rows[:TERRAIN_RESUME]) >= 2  # both envs' first episodes (limit at step 6)
    last = TERRAIN_ITERATIONS
    (tmp / "uninterrupted").mkdir()
    shutil.move(out / "checkpoints" / str(last), tmp / "uninterrupted" / str(last))
    for step in range(TERRAIN_RESUME + 1, last):
        shutil.rmtree(out / "checkpoints" / str(step))
    resumed = Started(["-m", "mmjax.train", "--resume", str(out)], tmp / "second", env, cwd=tmp).wait(timeout=1200)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"resumed from checkpoint {TERRAIN_RESUME}" in resumed.stdout
    _, again = read_csv(out / "metrics.csv")
    same_rows(rows, again)
    # Not only the metrics: the whole final state (env with its MJX data, parameters, statistics),
    # bit for bit; and the state the run resumed from was in contact (a solver warm start).
    parts = ["env", "train/params", "obs_stats", "reward_scaler"]
    resumed_state, _ = restore_subtrees(out / "checkpoints", last, parts)
    straight, _ = restore_subtrees(tmp / "uninterrupted", last, parts)
    a, b = leaves_by_path(resumed_state), leaves_by_path(straight)
    assert a.keys() == b.keys() and len(a) > 10
    differ = [k for k in a if not np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f")]
    assert not differ, differ
    start, _ = restore_subtrees(out / "checkpoints", TERRAIN_RESUME, ["env/data/qacc_warmstart"])
    assert np.abs(start["env"]["data"]["qacc_warmstart"]).max() > 0
    sessions = json.loads((out / "summary.json").read_text())
    assert [s["iterations"] for s in sessions] == [[0, TERRAIN_ITERATIONS], [TERRAIN_RESUME, TERRAIN_ITERATIONS]]
    assert sessions[1]["compile_s"] < sessions[0]["compile_s"]  # loaded from the cache


def test_runs_saved_before_a_field_resume_with_what_they_used(tmp_path):
    """A config.json of an older version: fields added later take the values the run used (one
    device, MuJoCo's 50 line-search iterations, JAX's matmul precision, MJX's JAX backend, no
    contact cap), and the values that are derived now (the env's
    task and number of envs, the balancing scale, the network's input widths) are read as the
    run's record, not as settings."""
    cfg = C.Config()
    old = C.to_dict(cfg)
    del old["train"]["devices"], old["env"]["ls_iterations"], old["env"]["physics_precision"]
    del old["env"]["physics_backend"], old["env"]["max_contacts"]
    old["env"].update(task="ft", num_envs=cfg.ppo.num_envs)
    old["balance"]["max_episode_length"] = 1000
    old["model"].update(token_dim=52, hfield_dim=0, num_robots=4)
    path = tmp_path / "config.json"
    path.write_text(json.dumps(old))
    loaded = C.load_json(path)
    assert loaded.env.ls_iterations == 50 and loaded.train.devices == 1
    assert loaded.env.physics_precision == "default" != cfg.env.physics_precision
    assert loaded.env.physics_backend == "jax"
    assert loaded.env.max_contacts is None and cfg.env.max_contacts == "exact"
    assert loaded == dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, ls_iterations=50,
                                                                      physics_precision="default", max_contacts=None),
                                         train=dataclasses.replace(cfg.train, devices=1))
    assert C.read_record(tmp_path) == {"model": {"token_dim": 52, "hfield_dim": 0, "num_robots": 4}}
    C.save_json(cfg, path)  # a current one: as saved
    assert C.load_json(path) == cfg and C.read_record(tmp_path) == {}
    path.write_text("{\"model\": {\"pos_embedding\": \"rope\"}}")
    with pytest.raises(C.ConfigFileError, match="config.json: not a readable mmjax config .*pos_embedding"):
        C.load_json(path)
