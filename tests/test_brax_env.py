"""The Brax-shaped single env (mmjax.brax_env): a vmapped rollout equals the trainer's batched env
on the same robots and actions, state by state through auto-resets; robots drawn from the given
probabilities or pinned; Brax's EvalWrapper (when Brax is installed) reads the env's episode
bookkeeping as the env reports it; Brax's own PPO trains it (experiments/brax_ppo.py); the
example of docs/env.md runs."""

import csv
import importlib.util
import json
import math
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax.brax_env import UnimalEnv, flat_observation
from mmjax.config import EnvConfig
from mmjax.envs import make_env, template_for
from mmjax.model import flat_mlp_input
from experiment_scripts import load_script
from side_by_side import Started, compile_together, selected
from unimals.robot import load_robot

HERE = Path(__file__).parent
REPO = HERE.parent


PPO_ARGS = ["--robots", str(HERE / "robots"), "--episode-length", "10", "--num-timesteps", "80", "--num-envs", "4",
            "--unroll-length", "5", "--batch-size", "4", "--num-minibatches", "2", "--num-updates-per-batch", "1",
            "--num-evals", "2", "--policy-hidden", "16", "--value-hidden", "16", "--eval-trials", "2",
            "--num-brax-eval-envs", "4"]

# Runs the python block of docs/env.md as it stands from the repository root and keeps what the
# test reads of it.
DOCS_RUNNER = r"""
import re, sys
from pathlib import Path
import numpy as np
text = Path("docs/env.md").read_text()
blocks = re.findall(r"```python\n(.*?)```", text, re.S)
assert blocks, "docs/env.md has no python block"
scope = {}
exec(compile(blocks[0], "docs/env.md", "exec"), scope)
np.savez(sys.argv[1], episode_length=scope["env"].episode_length, **{k: np.asarray(scope[k]) for k in ("done", "ret", "robot")})
"""


@pytest.fixture(scope="module", autouse=True)
def scripts(tmp_path_factory, request):
    """The Brax PPO script and the docs example, started with the module as processes of their
    own: they compile their programs beside the module's other tests."""
    out = tmp_path_factory.mktemp("brax_scripts")
    started = {}
    if selected(request, "test_brax_ppo_trains_the_env_and_scores_it") and importlib.util.find_spec("brax"):
        started["ppo"] = Started([str(REPO / "experiments" / "brax_ppo.py"), *PPO_ARGS, "--out", str(out / "run")],
                                 out / "ppo")
    if selected(request, "test_docs_env_example_runs"):
        started["docs"] = Started(["-c", DOCS_RUNNER, str(out / "docs.npz")], out / "docs", cwd=REPO)
    yield out, started
    for s in started.values():
        s.stop()


@pytest.fixture(scope="module")
def robots():
    return [load_robot(HERE / "robots" / "xml" / "biped.xml"), load_robot(HERE / "robots" / "xml" / "chain.xml")]


@pytest.fixture(scope="module")
def template(robots):
    return template_for(robots, EnvConfig(), "ft")


def test_bad_robot_probs_and_obs_are_one_line_errors(template):
    with pytest.raises(ValueError, match="robot_probs must be 2 non-negative numbers"):
        UnimalEnv(template, EnvConfig(), "ft", robot_probs=[1.0, -1.0])
    with pytest.raises(ValueError, match="robot_probs must be 2"):
        UnimalEnv(template, EnvConfig(), "ft", robot_probs=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="obs must be 'dict' or 'flat'"):
        UnimalEnv(template, EnvConfig(), "ft", obs="tokens")


@pytest.mark.slow
def test_vmapped_single_env_equals_batched_env(template):
    """N single envs under vmap against the trainer's Env of N envs: same template, robots pinned
    to a mixed start [0, 1, 1, 0], the same actions; reset noise off and every new episode's robot
    drawn with probability 1 (robot 1), so both sides must do the same thing at every step,
    auto-resets (5-step time limit) included. Where Brax is installed the single envs run inside
    Brax's EvalWrapper(VmapWrapper(.)), which must pass them through and count the first episode
    as the env reports it."""
    n, steps = 4, 12
    cfg = EnvConfig(episode_length=5, reset_noise=0.0)
    start = jnp.asarray([0, 1, 1, 0], jnp.int32)
    probs = jnp.asarray([0.0, 1.0])
    single = UnimalEnv(template, cfg, "ft", robot_probs=[0.0, 3.0])  # normalised by the env
    batched = make_env(template, cfg, "ft", n)
    actions = jax.random.uniform(jax.random.PRNGKey(3), (steps, n, single.action_size), minval=-1, maxval=1)
    keys = jax.random.split(jax.random.PRNGKey(0), n)

    try:
        from brax.envs.wrappers.training import EvalWrapper, VmapWrapper
    except ImportError:
        EvalWrapper = None
    if EvalWrapper is not None:
        class PinnedVmap(VmapWrapper):  # Brax's vmap, with the test's robots at reset
            def reset(self, rng):
                return jax.vmap(self.env.reset_robot)(rng, start)

        wrapped = EvalWrapper(PinnedVmap(single))
        reset_single, step_single = wrapped.reset, wrapped.step
    else:
        reset_single = lambda rngs: jax.vmap(single.reset_robot)(rngs, start)  # noqa: E731
        step_single = jax.vmap(single.step)

    @jax.jit
    def run_single():
        def body(s, a):
            s = step_single(s, a)
            return s, s
        first = reset_single(keys)
        last, traj = jax.lax.scan(body, first, actions)
        return first, last, traj

    @jax.jit
    def run_batched():
        def body(s, a):
            s = batched.step(s, a, probs)
            return s, s
        first = batched.reset(jax.random.PRNGKey(1), probs, robot_idx=start)
        _, traj = jax.lax.scan(body, first, actions)
        return first, traj

    compile_together((run_single,), (run_batched,))
    s0, s_last, s = run_single()
    b0, b = run_batched()
    close = lambda x, y, what: np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-5,  # noqa: E731
                                                         err_msg=what)
    same = lambda x, y, what: np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=what)  # noqa: E731

    # the reset
    same(s0.pipeline_state.robot_idx, start, "pinned robots")
    close(s0.pipeline_state.data.qpos, b0.data.qpos, "reset qpos")
    close(s0.obs["tokens"], b0.obs.tokens, "reset tokens")
    same(s0.obs["obs_padding_mask"], b0.obs.obs_padding_mask, "reset obs mask")
    same(s0.obs["act_padding_mask"], b0.obs.act_padding_mask, "reset act mask")

    # every step: physics, observation, reward, ends, bookkeeping
    ps = s.pipeline_state
    close(ps.data.qpos, b.data.qpos, "qpos")
    close(ps.data.qvel, b.data.qvel, "qvel")
    close(s.obs["tokens"], b.obs.tokens, "tokens")
    flat = lambda x: x.reshape((steps * n,) + x.shape[2:])  # noqa: E731
    mlp_input = flat_mlp_input(flat(b.obs.tokens), flat(b.obs.obs_padding_mask), flat(b.obs.hfield))
    close(s.obs["state"], mlp_input.reshape(steps, n, -1), "flat view")
    close(ps.final_obs.tokens, b.final_obs.tokens, "final tokens")
    same(s.obs["obs_padding_mask"], b.obs.obs_padding_mask, "obs mask")
    same(s.obs["act_padding_mask"], b.obs.act_padding_mask, "act mask")
    same(s.obs["robot_idx"], b.obs.robot_idx, "robot of the observation")
    close(s.reward, b.reward, "reward")
    same(s.done, (b.terminated | b.truncated).astype(np.float32), "done")
    same(s.info["truncation"], b.truncated.astype(np.float32), "truncation")
    same(ps.robot_idx, b.robot_idx, "robot")
    same(ps.step_count, b.step_count, "step count")
    close(ps.episode_return, b.episode_return, "running return")
    close(s.info["episode_return"], b.info["episode_return"], "episode return")
    same(s.info["steps"], b.info["episode_length"].astype(np.float32), "steps")
    done = np.asarray(s.done) > 0
    # every env reset at least twice, time limits among the ends, and the new episodes are robot 1's
    assert done.sum() >= 2 * n and np.asarray(s.info["truncation"]).sum() > 0, done.astype(int)
    assert (np.asarray(ps.robot_idx)[done] == 1).all()
    # Brax's EpisodeWrapper semantics: sum_reward / length are the running sums, restarting after a done
    ret, length = np.zeros(n), np.zeros(n)
    for t in range(steps):
        ret, length = ret + np.asarray(s.reward[t]), length + 1
        close(s.info["episode_metrics"]["sum_reward"][t], ret, f"sum_reward at step {t}")
        same(s.info["episode_metrics"]["length"][t], length, f"length at step {t}")
        ret, length = np.where(done[t], 0.0, ret), np.where(done[t], 0, length)

    if EvalWrapper is not None:  # the first episode of every env, as Brax's evaluator sums it
        ev = s_last.info["eval_metrics"]
        first_end = done.argmax(0)
        close(ev.episode_metrics["reward"], np.asarray(s.info["episode_return"])[first_end, np.arange(n)],
              "EvalWrapper return")
        same(ev.episode_steps, first_end + 1, "EvalWrapper length")
        same(ev.active_episodes, np.zeros(n), "EvalWrapper active")


@pytest.mark.slow
def test_reset_draws_robots_from_probs(template):
    """reset(rng) draws each env's robot from robot_probs (1:3), with reset noise of its own; the
    observation's masks are its robot's rows of the template (reset_robot is checked above)."""
    env = UnimalEnv(template, EnvConfig(episode_length=10), "ft", robot_probs=[1.0, 3.0])
    reset = jax.jit(jax.vmap(env.reset))
    keys = jax.random.split(jax.random.PRNGKey(7), 400)
    s = reset(keys)
    robot = np.asarray(s.pipeline_state.robot_idx)
    assert abs((robot == 1).mean() - 0.75) < 0.07, (robot == 1).mean()
    qpos = np.asarray(s.pipeline_state.data.qpos)
    assert len(np.unique(qpos[:, 0])) > 300  # reset noise of its own in every env
    assert jax.tree.map(lambda x: x.shape[1:], s.obs) == env.observation_size
    assert env.action_size == 2 * env.env.max_limbs == s.obs["act_padding_mask"].shape[-1]
    maps = env.template.maps
    np.testing.assert_array_equal(np.asarray(s.obs["obs_padding_mask"]), ~maps.token_mask[robot])
    np.testing.assert_array_equal(np.asarray(s.obs["act_padding_mask"]), ~maps.joint_mask.reshape(env.num_robots, -1)[robot])
    np.testing.assert_allclose(np.asarray(s.obs["state"]), np.asarray(flat_observation(s.pipeline_state.obs)))


def test_device_put_replicated_stand_in_matches_jax():
    """The stand-in the script installs where JAX no longer has jax.device_put_replicated (Brax
    0.14.2 calls it) gives what JAX 0.9's gives, and pmap takes it."""
    script = load_script("brax_ppo")
    tree = {"a": jnp.arange(6.0).reshape(2, 3), "b": (jnp.int32(7), jnp.ones((4,), bool))}
    devices = jax.local_devices()
    mine = script.device_put_replicated(tree, devices)
    wanted = [np.stack([np.asarray(x)] * len(devices)) for x in jax.tree.leaves(tree)]
    with warnings.catch_warnings():  # JAX < 0.11 warns already on the attribute's lookup
        warnings.simplefilter("ignore", DeprecationWarning)
        if hasattr(jax, "device_put_replicated"):  # JAX < 0.11: the original, to compare with
            wanted = jax.tree.leaves(jax.device_put_replicated(tree, devices))
    for x, y in zip(jax.tree.leaves(mine), wanted, strict=True):
        assert x.shape == y.shape and x.dtype == y.dtype and (np.asarray(x) == np.asarray(y)).all()
    np.testing.assert_array_equal(jax.pmap(lambda t: t["a"] * 2)(mine), 2 * np.asarray(wanted[0]))


@pytest.mark.slow
def test_brax_ppo_trains_the_env_and_scores_it(scripts):
    """experiments/brax_ppo.py, a few tiny iterations of Brax's own PPO: 4 envs x 20 steps of
    10-step episodes between the two rows of metrics.csv, scored as the trainer scores."""
    pytest.importorskip("brax")
    tmp, started = scripts
    done = started["ppo"].wait(timeout=850)
    assert done.returncode == 0, done.stderr[-3000:]
    out = tmp / "run"
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    val = lambda row, k: float(row[k]) if row[k] != "" else math.nan  # noqa: E731
    assert [int(r["env_steps"]) for r in rows] == [0, 80]
    assert math.isnan(val(rows[0], "reference_mean_return")) and int(rows[0]["episodes"]) == 0
    # every env ran 20 steps: at least two 10-step episodes each, reported per robot
    assert int(rows[1]["episodes"]) >= 8 and int(rows[1]["robots_with_episodes"]) == 2
    per_robot = [val(rows[1], "return/biped"), val(rows[1], "return/chain")]
    assert math.isclose(val(rows[1], "reference_mean_return"), np.mean(per_robot), rel_tol=1e-5)
    for r in rows:
        assert math.isfinite(val(r, "eval_return")) and 0 < val(r, "eval_length") <= 10
    with open(out / "eval_per_robot.csv") as f:
        ev = list(csv.DictReader(f))
    assert [e["robot"] for e in ev] == ["biped", "chain"]
    assert math.isclose(np.mean([float(e["eval_return"]) for e in ev]), val(rows[1], "eval_return"), rel_tol=1e-5)
    brax_rows = [json.loads(line) for line in (out / "brax_metrics.jsonl").read_text().splitlines()]
    assert brax_rows[-1]["env_steps"] == 80 and math.isfinite(brax_rows[-1]["training/policy_loss"])


@pytest.mark.slow
def test_docs_env_example_runs(scripts):
    """The code block of docs/env.md, executed as it stands from the repository root."""
    tmp, started = scripts
    done = started["docs"].wait(timeout=850)
    assert done.returncode == 0, done.stderr[-3000:]
    found = np.load(tmp / "docs.npz")
    done, ret, robot = (found[k] for k in ("done", "ret", "robot"))
    steps, n = done.shape
    assert (done > 0).sum() >= n * (steps // int(found["episode_length"]))  # every time limit at least
    assert np.isfinite(ret[done > 0]).all() and set(np.unique(robot[done > 0])) <= {0, 1}
