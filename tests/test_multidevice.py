"""Data-parallel training (`mmjax.parallel`, `--devices`) on 4 virtual CPU devices.

XLA_FLAGS=--xla_force_host_platform_device_count=4 only takes effect before JAX starts, so the
multi-device checks run in subprocesses that print their findings as JSON, and the tests below
read them: `CHECKS` on the toy task (no physics; compiled programs shared by all its checks) and
`MJX_CHECKS` on the real env, started side by side.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from side_by_side import Started, selected

REPO = Path(__file__).resolve().parents[1]

CHECKS = r'''
import json, sys, dataclasses
from pathlib import Path
import jax, jax.numpy as jnp, numpy as np, optax
from jax.sharding import PartitionSpec as P
from mmjax import config as C, parallel, train
from mmjax.metrics import read_csv
from mmjax.model import ActorCritic, ModelSpec
from mmjax.run import build_run
from mmjax.parallel import AXIS
from mmjax import ppo
from mmjax.rollout import init_episode_stats, update_episode_stats

out = Path(sys.argv[1])
D = 4
assert jax.device_count() == D, jax.devices()
mesh = parallel.make_mesh(D)
rng = np.random.default_rng(0)
res = {}
shard_map = lambda f, i, o: jax.shard_map(f, mesh=mesh, in_specs=i, out_specs=o, check_vma=False)
close = lambda a, b: float(max(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)), initial=0.0)
                              for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b))))
import time
t0 = time.time()
lap = lambda name: print(f"{name}: {time.time() - t0:.1f} s", file=sys.stderr, flush=True)

# 1. Statistics merged across devices = statistics of the concatenated data. Token slot 3 is
#    padding on the first two devices' envs only; slot 4 everywhere (keeps its statistics).
L, F, T, N = 5, 3, 6, 8
tokens = rng.normal(size=(T, N, L, F)).astype(np.float32) * 3 + 1
pad = np.zeros((T, N, L), bool)
pad[:, : N // 2, 3] = True
pad[:, :, 4] = True
stats0 = ppo.update_obs_stats(ppo.init_running_stats((L, F), (L, 1)), jnp.asarray(rng.normal(size=(7, L, F)), jnp.float32),
                              jnp.zeros((7, L), bool), True)
one = stats0
for t in range(T):
    one = ppo.update_obs_stats(one, tokens[t], pad[t], True)
def sharded_obs(tok, mask):
    s = stats0
    for t in range(T):
        s = ppo.update_obs_stats(s, tok[t], mask[t], True, AXIS)
    return s
many = jax.jit(shard_map(sharded_obs, (P(None, AXIS), P(None, AXIS)), P()))(tokens, pad)
res["obs_stats_diff"] = close(one, many)
res["obs_stats_padding_kept"] = close((one.mean[4], one.var[4]), (stats0.mean[4], stats0.var[4]))
rewards = rng.normal(size=(T, N)).astype(np.float32)
dones = rng.random((T, N)) < 0.2
scaler = ppo.init_reward_scaler(N)
one_s, one_r = ppo.scale_rewards(scaler, rewards, dones, 0.99, 10.0)
def sharded_scale(returns, r, d):
    s, scaled = ppo.scale_rewards(ppo.RewardScaler(returns=returns, stats=scaler.stats), r, d, 0.99, 10.0, 1e-8, AXIS)
    return s.returns, s.stats, scaled
ret, st, scaled = jax.jit(shard_map(sharded_scale, (P(AXIS), P(None, AXIS), P(None, AXIS)), (P(AXIS), P(), P(None, AXIS))))(
    scaler.returns, rewards, dones)
res["reward_scaler_diff"] = close((one_s.returns, one_s.stats, one_r), (ret, st, scaled))

lap('statistics')
# 2. Balancing and episode windows from the gathered episodes = from the concatenated ones.
K = 3
bcfg = C.BalanceConfig(seed_episodes=2, warmup_iters=0)
robot = rng.integers(0, K, (T, N)).astype(np.int32)
length = rng.integers(1, 9, (T, N)).astype(np.int32)
ep_ret = rng.normal(size=(T, N)).astype(np.float32)
done = rng.random((T, N)) < 0.5
bal0, eps0 = ppo.init_balance_state(K), init_episode_stats(K, 3)
one_b = ppo.update_balance(bal0, robot, length, done, 0, bcfg, 8)
one_e = update_episode_stats(eps0, robot, ep_ret, length, done)
def sharded_balance(robot, length, ep_ret, done):
    robot, length, ep_ret, done = ppo.gather_shards((robot, length, ep_ret, done), AXIS, axis=1)
    return ppo.update_balance(bal0, robot, length, done, 0, bcfg, 8), update_episode_stats(eps0, robot, ep_ret, length, done)
spec = P(None, AXIS)
many_b, many_e = jax.jit(shard_map(sharded_balance, (spec,) * 4, P()))(robot, length, ep_ret, done)
res["balance_diff"] = close(one_b, many_b)
res["episode_stats_diff"] = close(one_e, many_e)
res["balance_probs_moved"] = float(np.ptp(np.asarray(one_b.probs)))

lap('balancing')
# 3. One PPO update with the whole batch as the minibatch (so the permutation only reorders):
#    4 devices = 1 device on the concatenated rollout. Plain SGD, so a gradient summed instead
#    of averaged over devices would show; parameters identical on every device afterwards.
mcfg = ModelSpec(d_model=8, num_layers=1, num_heads=1, ffn_dim=16, max_limbs=L, token_dim=F, ext_mix="none",
                     embed_dropout=0.0)
pcfg = C.PPOConfig(num_envs=N, rollout_steps=T, minibatch_size=T * N, epochs=2, total_env_steps=T * N * 4,
                   warmup_iters=0, kl_early_stop=None, learning_rate=0.05, min_learning_rate=0.05)
model = ActorCritic(mcfg)
sgd = optax.inject_hyperparams(optax.sgd)(learning_rate=pcfg.learning_rate)
state = ppo.init_train_state(model, sgd, jax.random.key(0))
act_pad = np.zeros((T, N, 2 * L), bool)
act_pad[..., :2] = True
rollout = ppo.Rollout(
    tokens=jnp.asarray(tokens), obs_padding_mask=jnp.asarray(pad), act_padding_mask=jnp.asarray(act_pad), hfield=None,
    actions=jnp.asarray(rng.normal(size=(T, N, 2 * L)), jnp.float32), log_probs=jnp.asarray(rng.normal(size=(T, N)) - 5, jnp.float32),
    values=jnp.asarray(rng.normal(size=(T, N)), jnp.float32), rewards=jnp.asarray(rewards), terminated=jnp.asarray(dones),
    truncated=jnp.zeros((T, N), bool), truncation_values=jnp.zeros((T, N), jnp.float32),
    last_values=jnp.asarray(rng.normal(size=(N,)), jnp.float32), dropout_keys=None)
key = jax.random.key(1)
one_state, one_m = jax.jit(ppo.make_update_fn(model, sgd, pcfg, C.FidelityConfig()))(state, rollout, key)
update = ppo.make_update_fn(model, sgd, pcfg, C.FidelityConfig(), AXIS, D)
rollout_spec = jax.tree_util.tree_map(lambda x: P(AXIS) if x.ndim == 1 else P(None, AXIS), rollout)
many_state, many_m = jax.jit(shard_map(update, (P(), rollout_spec, P()), P()))(state, rollout, key)
res["update_params_diff"] = close(one_state.params, many_state.params)
res["update_params_moved"] = close(one_state.params, state.params)
names = ("loss", "policy_loss", "value_loss", "entropy", "approx_kl", "advantage_mean", "return_mean", "explained_variance")
res["update_metrics"] = {k: [float(one_m[k]), float(many_m[k])] for k in names}
res["update_devices_identical"] = all(
    all(np.array_equal(np.asarray(s.data), np.asarray(leaf.addressable_shards[0].data)) for s in leaf.addressable_shards)
    and len(leaf.addressable_shards) == D
    for leaf in jax.tree_util.tree_leaves(many_state))

lap('update')
# 4. The trainer on 4 devices (train.run: shard_map, a checkpoint after 2 iterations, resumed
#    onto the sharded layout for the 3rd) = its 1-device emulation (the same shard program
#    under vmap), iteration by iteration.
def toy(run_out, iterations, **kw):
    ppo_cfg = C.PPOConfig(num_envs=8, rollout_steps=4, total_env_steps=32 * iterations, epochs=2, minibatch_size=16)
    model = C.ModelConfig(d_model=8, num_layers=1, num_heads=1, ffn_dim=16, max_limbs=5)
    return C.Config(model=model, ppo=ppo_cfg, balance=C.BalanceConfig(warmup_iters=1, seed_episodes=1),
                    train=C.TrainConfig(task="toy", out=str(run_out), checkpoint_every=3, progress=False,
                                        tensorboard=False, **kw))
iterations = 3
errors = []
for bad in (dict(num_envs=6), dict(minibatch_size=18)):
    cfg = toy(out / "bad", iterations, devices=D)
    try:
        train.validate(dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, **bad)))
    except train.ConfigError as e:
        errors.append(str(e))
res["config_errors"] = errors
run_dir = out / "run4"
first = train.run(toy(run_dir, iterations), stop_after=2, out=lambda *a: None)  # --devices 0: all 4
summary = train.run(toy(run_dir, iterations), resume=True, out=lambda *a: None)
res["sessions"] = [first["iterations"], summary["iterations"]]
res["summary_devices"] = summary["devices"]
res["saved_devices"] = json.loads((run_dir / "config.json").read_text())["train"]["devices"]
_, rows = read_csv(run_dir / "metrics.csv")
lap('trainer, 2 sessions')
run = build_run(toy(out / "emu", iterations))  # --devices 0: all 4, so one device's N / 4 envs
_, _, init, iteration = parallel.make_parallel_iteration(run.cfg, run.env, ActorCritic(run.model), D, mesh=None)
cfg = run.cfg
carry = jax.jit(init)(jax.random.key(cfg.seed))
step = jax.jit(iteration)
emulated = []
for _ in range(iterations):
    carry, m = step(carry)
    emulated.append({k: float(v) for k, v in jax.device_get(m).items() if np.ndim(v) == 0})
cols = ("mean_return", "episode_return_mean", "episodes", "loss", "policy_loss", "value_loss", "approx_kl",
        "clip_fraction", "entropy", "gradient_steps", "step_reward_mean", "explained_variance")
res["run_metrics"] = [{k: [r[k], e[k]] for k in cols} for r, e in zip(rows, emulated)]
res["emulated_layout"] = [list(carry.env.obs.tokens.shape), list(jax.random.key_data(carry.key).shape)]
lap('emulation')
print("RESULTS " + json.dumps(res))
'''


# The trainer's iteration on the real MJX env, 4 devices against 1 device with the same global
# batch of N envs. A 4-device run differs from a 1-device run only in its PRNG streams (each
# shard folds the key with its index) and its minibatch draws (within shards). Both are taken
# out here, so the math says the two runs must agree: the env is the real one (biped and chain
# on flat ground) but pinned (env i of the N to robot i K / N, in blocks, so the shards see
# different robots), without reset noise or episode ends and stepped with the same control (all
# motors at half torque) whatever the policy samples, so what it observes and is rewarded depends
# on neither keys nor actions;
# each epoch is one minibatch of the whole batch (the permutation only reorders it); and only
# the critic trains (`--finetune.trainable critic`: its loss does not involve the sampled
# actions, and the gradient-norm clip sees the critic's gradients only), without dropout or the
# KL stop. Then the observation normaliser, the reward scaler, every observation and reward and
# the critic's parameters (its gradients averaged over devices, clipped, Adam) must be those of
# the 1-device run.
MJX_CHECKS = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
from mmjax import config as C, parallel
from mmjax.config import EnvConfig
from mmjax.envs import make_env
from mmjax.finetune import named_leaves
from mmjax.model import ActorCritic, ModelSpec
from mmjax.rollout import make_iteration
from unimals.robot import load_robot_dir

D, N, T, ITERATIONS = 4, 8, 4, 2
robots = load_robot_dir(sys.argv[1])
assert jax.device_count() == D


class Pinned:
    def __init__(self, env, shards):
        self.env, self.shards = env, shards
        for name in ("num_envs", "num_robots", "max_limbs", "token_dim", "hfield_dim", "episode_length"):
            setattr(self, name, getattr(env, name))

    def reset(self, key, robot_probs):
        first = 0 if self.shards == 1 else jax.lax.axis_index(parallel.AXIS) * self.num_envs
        idx = (first + jnp.arange(self.num_envs)) * self.num_robots // (self.num_envs * self.shards)
        return self.env.reset(key, robot_probs, robot_idx=idx)

    def step(self, state, actions, robot_probs):
        return self.env.step(state, jnp.full_like(actions, 0.5), robot_probs)


env_cfg = EnvConfig(reset_noise=0.0, fall_ratio=-1.0)
full = make_env(robots, env_cfg, "ft", N)
model_cfg = C.ModelConfig(d_model=16, num_layers=1, num_heads=2, ffn_dim=32, max_limbs=full.max_limbs,
                          embed_dropout=0.0)
cfg = C.Config(
    model=model_cfg,
    ppo=C.PPOConfig(num_envs=N, rollout_steps=T, total_env_steps=N * T * ITERATIONS, epochs=2, minibatch_size=N * T,
                    kl_early_stop=None, warmup_iters=0),
    balance=C.BalanceConfig(warmup_iters=1, seed_episodes=1),
    finetune=C.FinetuneConfig(trainable=("critic",)),
    env=env_cfg,
)
model = ActorCritic(ModelSpec.of(cfg.model, token_dim=full.token_dim, hfield_dim=0, num_robots=full.num_robots))
mesh = parallel.make_mesh(D)
shard = Pinned(make_env(robots, parallel.shard_env_config(env_cfg, D), "ft", N // D), D)
_, _, init4, iteration4 = parallel.make_parallel_iteration(cfg, shard, model, D, mesh)
carry4 = parallel.place(jax.jit(lambda: init4(jax.random.key(0)))(), mesh)  # as the trainer does
step4 = parallel.jit_iteration(iteration4, carry4, mesh)
_, _, init1, iteration1 = make_iteration(cfg, Pinned(full, 1), model)
carry1 = jax.jit(init1)(jax.random.key(0))  # the same parameters; the shards fold their env and rollout keys
step1 = jax.jit(iteration1)
start = named_leaves(carry1.train.params)
names = ("value_loss", "return_mean", "explained_variance", "step_reward_mean", "entropy", "episodes")
rows = []
for _ in range(ITERATIONS):
    carry4, m4 = step4(carry4)
    carry1, m1 = step1(carry1)
    rows.append({k: [float(m4[k]), float(m1[k])] for k in names})
global_order = lambda x: np.asarray(x).reshape((-1,) + np.shape(x)[2:])  # (D, N / D, ...) -> (N, ...)
diff = lambda a, b: float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)), initial=0.0))
res = {"rows": rows}
res["tokens"] = diff(global_order(carry4.env.obs.tokens), carry1.env.obs.tokens)
res["tokens_scale"] = float(np.abs(np.asarray(carry1.env.obs.tokens)).max())
res["robots"] = [global_order(carry4.env.robot_idx).tolist(), np.asarray(carry1.env.robot_idx).tolist()]
res["returns"] = diff(global_order(carry4.reward_scaler.returns), carry1.reward_scaler.returns)
res["obs_stats"] = {f: diff(getattr(carry4.obs_stats, f), getattr(carry1.obs_stats, f)) for f in ("mean", "var", "count")}
res["reward_stats"] = diff(jax.tree_util.tree_leaves(carry4.reward_scaler.stats), jax.tree_util.tree_leaves(carry1.reward_scaler.stats))
p4, p1 = named_leaves(carry4.train.params), named_leaves(carry1.train.params)
critic = [k for k in p1 if "/critic/" in k]
res["critic_moved"] = max(diff(p1[k], start[k]) for k in critic)
norm = lambda pairs: float(np.sqrt(sum(np.sum((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2) for a, b in pairs)))
# the two runs' critic updates: their difference relative to the update (all critic parameters)
res["critic_update_gap"] = norm((p4[k], p1[k]) for k in critic) / norm((p1[k], start[k]) for k in critic)
res["actor_moved"] = max(diff(p1[k], start[k]) for k in p1 if "/actor/" in k)
res["actor_diff"] = max(diff(p4[k], p1[k]) for k in p1 if "/actor/" in k)
print("RESULTS " + json.dumps(res))
"""


FOUR_DEVICES = {"XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu"}


@pytest.fixture(scope="module")
def processes(tmp_path_factory, request):
    """The check scripts of the selected tests, started at once on 4 virtual CPU devices: each
    compiles one program at a time, so side by side they take both cores of the CI machine."""
    env = dict(os.environ, **FOUR_DEVICES)
    # A 4-device CPU program loaded from a persistent compilation cache crashed its process
    # (jaxlib 0.9.2, signal 11): these compile their own.
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    toy = tmp_path_factory.mktemp("multidevice")
    procs = {"toy": Started(["-c", CHECKS, str(toy)], toy, env)}
    if selected(request, "test_four_device_mjx_run_equals_one_device_run_of_the_same_batch"):
        procs["mjx"] = Started(["-c", MJX_CHECKS, str(REPO / "tests" / "robots")],
                               tmp_path_factory.mktemp("multidevice_mjx"), env)
    yield procs
    for p in procs.values():
        p.stop()


def _results(started: Started, timeout: int) -> dict:
    proc = started.wait(timeout)
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULTS ")][-1]
    return json.loads(line[len("RESULTS "):])


@pytest.fixture(scope="module")
def results(processes):
    return _results(processes["toy"], 900)


def test_statistics_merged_across_devices_equal_concatenated_data(results):
    assert results["obs_stats_diff"] < 1e-4, results["obs_stats_diff"]
    assert results["obs_stats_padding_kept"] == 0.0  # a slot that is padding everywhere is untouched
    assert results["reward_scaler_diff"] < 1e-5, results["reward_scaler_diff"]


def test_balancing_from_gathered_episodes_equals_concatenated(results):
    assert results["balance_probs_moved"] > 0  # the check is not vacuous
    assert results["balance_diff"] < 1e-6 and results["episode_stats_diff"] < 1e-6, results


def test_update_averages_gradients_and_keeps_devices_identical(results):
    assert results["update_params_moved"] > 1e-4  # SGD moved the parameters
    assert results["update_params_diff"] < 1e-5 * max(1.0, results["update_params_moved"]), results
    for name, (one, many) in results["update_metrics"].items():
        np.testing.assert_allclose(many, one, rtol=1e-4, atol=1e-6, err_msg=name)
    assert results["update_devices_identical"]


def test_four_device_run_equals_its_one_device_emulation(results):
    assert results["summary_devices"] == 4 and results["saved_devices"] == 4
    rows = results["run_metrics"]
    assert len(rows) == 3
    for i, row in enumerate(rows):
        for name, (run, emulated) in row.items():
            if np.isnan(run) and np.isnan(emulated):
                continue
            np.testing.assert_allclose(run, emulated, rtol=1e-4, atol=1e-6, err_msg=f"iteration {i + 1}: {name}")
    assert rows[-1]["gradient_steps"][0] > 0 and rows[-1]["episodes"][0] > 0


def test_resumed_four_device_run_continues_exactly(results):
    # Session 2 restored the checkpoint of iteration 2 onto the sharded layout; its 3rd
    # iteration matched the emulation above. Per-shard state has a leading device axis.
    assert results["sessions"] == [[0, 2], [2, 3]]
    assert results["emulated_layout"] == [[4, 2, 5, 52], [4, 2]]


def test_bad_device_counts_are_refused(results, capsys):
    first, second = results["config_errors"]
    assert "--envs 6 is not divisible by the 4 devices" in first
    assert "--ppo.minibatch-size 18 is not divisible by the 4 devices" in second
    from mmjax import train

    assert train.main(["--task", "toy", "--devices", "64"]) == 2
    assert "--devices 64: only" in capsys.readouterr().err


@pytest.fixture(scope="module")
def mjx_results(processes):
    return _results(processes["mjx"], 900)


@pytest.mark.slow
@pytest.mark.timeout(1000)
def test_four_device_mjx_run_equals_one_device_run_of_the_same_batch(mjx_results):
    """See MJX_CHECKS: with keys and actions taken out, 4 devices and 1 device hold the same
    envs (robots in blocks, so the shards differ), statistics and critic after 2 iterations."""
    r = mjx_results
    assert r["robots"][0] == r["robots"][1] == [0, 0, 0, 0, 1, 1, 1, 1]
    assert r["tokens"] <= 1e-5 * r["tokens_scale"], r
    assert r["returns"] < 1e-5 and r["reward_stats"] < 1e-5, r
    assert all(abs(row["step_reward_mean"][1]) > 1e-3 for row in r["rows"]), r  # the robots move
    assert r["obs_stats"]["count"] == 0.0 and r["obs_stats"]["mean"] < 1e-5 and r["obs_stats"]["var"] < 1e-4, r
    # The update of all critic parameters, 4 devices against 1, relative to its size: float
    # rounding in another summation order gives 5e-5 (Adam normalises each parameter's step, so a
    # near-zero gradient's rounding shows); a gradient of other data, O(1)
    assert r["critic_moved"] > 1e-4 and r["critic_update_gap"] < 1e-2, r
    assert r["actor_moved"] == 0.0 and r["actor_diff"] == 0.0, r  # frozen, initialised from the same key
    for i, row in enumerate(r["rows"]):
        for name, (four, one) in row.items():
            np.testing.assert_allclose(four, one, rtol=1e-4, atol=1e-6, err_msg=f"iteration {i + 1}: {name}")
