"""Model and PPO core: hand-computed cases, invariances and a small learning run (CPU, fast)."""

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax.config import (
    BalanceConfig,
    Config,
    FidelityConfig,
    ModelConfig,
    PPOConfig,
    PRESETS,
    TrainConfig,
    model_for_task,
)
from mmjax.envs.toy import FALL_STEPS, ToyEnv
from mmjax.rollout import make_iteration
from mmjax.run import build_run
from mmjax.model import (
    ActorCritic,
    ModelSpec,
    apply_model,
    attention_weights,
    init_params,
    masked_gaussian_entropy,
    masked_gaussian_log_prob,
    parameter_counts,
)
from mmjax.ppo import (
    Rollout,
    balance_weights,
    compute_gae,
    init_balance_state,
    init_obs_stats,
    init_reward_scaler,
    init_running_stats,
    init_train_state,
    learning_rate_schedule,
    normalize,
    make_optimizer,
    make_policy_fns,
    make_update_fn,
    policy_loss,
    scale_rewards,
    standardize_advantages,
    update_balance,
    update_episode_length_ema,
    update_obs_stats,
    update_running_stats,
    value_loss,
)
from experiment_scripts import load_script
from side_by_side import in_threads

SMALL = ModelSpec(d_model=32, num_layers=2, num_heads=2, ffn_dim=64, max_limbs=6)

# ------------------------------------------------------------------------------ GAE


def _gae_case():
    # Columns = envs. Env 0: terminates at t=1, hits the time limit at t=3. Env 1: no episode end.
    # Env 2: falls on the time-limit step (t=3, both flags). gamma = lambda = 0.5.
    f = lambda rows: jnp.asarray(rows, jnp.float32)
    rewards = f([[1, 0, 1], [2, 0, 1], [3, 0, 1], [4, 1, 1]])
    values = f([[10, 0, 1], [20, 0, 1], [30, 0, 1], [40, 0, 1]])
    terminated = jnp.asarray([[0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, 1]], bool)
    truncated = jnp.asarray([[0, 0, 0], [0, 0, 0], [0, 0, 0], [1, 0, 1]], bool)
    truncation_values = jnp.full((4, 3), 99.0).at[3, 0].set(60.0).at[3, 2].set(100.0)
    last_values = f([50, 2, 7])
    return rewards, values, terminated, truncated, last_values, truncation_values


def test_gae_fixed_bootstraps_truncation_not_termination():
    adv, ret = compute_gae(*_gae_case(), gamma=0.5, gae_lambda=0.5, bootstrap_time_limit=True)
    # Env 0 by hand: A3 = 4 + .5*60 - 40 = -6 (truncated: bootstrap from the final obs value);
    # A2 = 3 + .5*40 - 30 + .25*A3 = -8.5; A1 = 2 - 20 = -18 (terminated: no bootstrap);
    # A0 = 1 + .5*20 - 10 + .25*A1 = -3.5.
    # Env 1: A3 = 1 + .5*2 = 2, then x0.25 per step back. Env 2: termination wins at t=3 -> 0;
    # A2 = 1 + .5 - 1 = .5, A1 = .5 + .125, A0 = .5 + .25*.625.
    expected = np.array(
        [[-3.5, 0.03125, 0.65625], [-18.0, 0.125, 0.625], [-8.5, 0.5, 0.5], [-6.0, 2.0, 0.0]]
    )
    np.testing.assert_allclose(adv, expected, rtol=1e-6)
    np.testing.assert_allclose(ret, expected + np.asarray(_gae_case()[1]), rtol=1e-6)


def test_gae_reference_zeroes_time_limit_steps():
    adv, ret = compute_gae(*_gae_case(), gamma=0.5, gae_lambda=0.5, bootstrap_time_limit=False)
    # Env 0: A3 = 0 (tau = 0: reward dropped, target = old value 40); A2 = 3 + 20 - 30 = -7
    # (m2 = 1 but A3 = 0); A1 = -18; A0 = -3.5. Envs 1 and 2 as in the fixed case.
    expected = np.array(
        [[-3.5, 0.03125, 0.65625], [-18.0, 0.125, 0.625], [-7.0, 0.5, 0.5], [0.0, 2.0, 0.0]]
    )
    np.testing.assert_allclose(adv, expected, rtol=1e-6)
    np.testing.assert_allclose(ret[:, 0], [6.5, 2.0, 23.0, 40.0], rtol=1e-6)


def test_advantage_standardisation_unbiased():
    a = jnp.asarray([1.0, 2.0, 3.0, 6.0])
    np.testing.assert_allclose(
        standardize_advantages(a), (np.asarray(a) - 3.0) / (np.std(a, ddof=1) + 1e-5), rtol=1e-6
    )


# ------------------------------------------------------------------------------ normalisers


def test_running_stats_match_numpy():
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, size=(n, 7)).astype(np.float32) for n in (5, 40, 13)]
    stats = init_running_stats((7,))
    for b in batches:
        stats = update_running_stats(stats, jnp.asarray(b))
    data = np.concatenate(batches)
    np.testing.assert_allclose(stats.mean, data.mean(0), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(stats.var, data.var(0), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(stats.count, 58 + 1e-4, rtol=1e-6)


@pytest.mark.parametrize("ignore_padding", [True, False])
def test_obs_stats_padding(ignore_padding):
    cfg = ModelSpec(max_limbs=4, token_dim=3)
    rng = np.random.default_rng(1)
    stats = init_obs_stats(cfg)
    all_tokens, all_masks = [], []
    for _ in range(3):
        tokens = rng.normal(1.0, 2.0, size=(20, 4, 3)).astype(np.float32)
        n_real = rng.integers(1, 4, size=20)  # slot 3 always padding
        mask = np.arange(4)[None] >= n_real[:, None]
        tokens[mask] = 0.0  # padding tokens are zeros, as the env delivers them
        stats = update_obs_stats(stats, jnp.asarray(tokens), jnp.asarray(mask), ignore_padding)
        all_tokens.append(tokens)
        all_masks.append(mask)
    tokens, mask = np.concatenate(all_tokens), np.concatenate(all_masks)
    for slot in range(4):
        x = tokens[:, slot] if not ignore_padding else tokens[~mask[:, slot], slot]
        if len(x) == 0:  # never real: untouched initial statistics
            np.testing.assert_allclose(stats.mean[slot], 0.0)
            np.testing.assert_allclose(stats.var[slot], 1.0)
            continue
        np.testing.assert_allclose(stats.mean[slot], x.mean(0), rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(stats.var[slot], x.var(0), rtol=1e-4, atol=1e-4)


def test_reward_scaling_matches_vecnormalize_loop():
    rng = np.random.default_rng(2)
    rewards = rng.normal(1.0, 3.0, size=(12, 3)).astype(np.float32)
    dones = rng.random((12, 3)) < 0.2
    # Reference loop: baselines VecNormalize with RunningMeanStd(count=1e-4).
    mean, var, count = 0.0, 1.0, 1e-4
    ret = np.zeros(3)
    expected = np.zeros_like(rewards)
    for t in range(12):
        ret = ret * 0.99 + rewards[t]
        bm, bv, bc = ret.mean(), ret.var(), 3
        delta, tot = bm - mean, count + bc
        mean, var, count = mean + delta * bc / tot, (var * count + bv * bc + delta**2 * count * bc / tot) / tot, tot
        expected[t] = np.clip(rewards[t] / np.sqrt(var + 1e-8), -10, 10)
        ret[dones[t]] = 0.0
    state, scaled = scale_rewards(init_reward_scaler(3), jnp.asarray(rewards), jnp.asarray(dones), 0.99, 10.0)
    np.testing.assert_allclose(scaled, expected, rtol=1e-4)
    np.testing.assert_allclose(state.stats.var, var, rtol=1e-4)


# ------------------------------------------------------------------------------ balancing


def _sequential_ema(robots, lengths, done, num_robots, alpha=0.1, n_seed=10):
    ema, count, seed_sum = np.full(num_robots, -1.0), np.zeros(num_robots, int), np.zeros(num_robots)
    for r, l, d in zip(robots.reshape(-1), lengths.reshape(-1), done.reshape(-1)):
        if not d:
            continue
        count[r] += 1
        if count[r] <= n_seed:
            seed_sum[r] += l
            if count[r] == n_seed:
                ema[r] = seed_sum[r] / n_seed
        else:
            ema[r] = alpha * l + (1 - alpha) * ema[r]
    return ema, count


def test_episode_length_ema_equals_per_episode_processing():
    rng = np.random.default_rng(3)
    cfg = BalanceConfig()
    state = init_balance_state(5)
    chunks = []
    for _ in range(3):  # several iterations; robots cross the 10-episode seed mid-batch
        robots = rng.integers(0, 5, size=(30, 6))
        lengths = rng.integers(1, 1001, size=(30, 6))
        done = rng.random((30, 6)) < 0.3
        state = update_episode_length_ema(state, jnp.asarray(robots), jnp.asarray(lengths), jnp.asarray(done), cfg)
        chunks.append((robots, lengths, done))
    all_ = [np.concatenate([c[i] for c in chunks]) for i in range(3)]
    ema, count = _sequential_ema(*all_, num_robots=5)
    np.testing.assert_array_equal(state.episode_count, count)
    np.testing.assert_allclose(state.episode_length_ema, ema, rtol=1e-4)


def test_balance_weights_formula_and_warmup():
    cfg = BalanceConfig(warmup_iters=30)
    ema = jnp.asarray([100.0, 50.0, -1.0])  # robot 2 has no estimate yet: gets the max weight
    np.testing.assert_allclose(balance_weights(ema, 30, cfg, 1000), [10 / 50, 20 / 50, 20 / 50], rtol=1e-6)
    np.testing.assert_allclose(balance_weights(ema, 29, cfg, 1000), [1 / 3] * 3, rtol=1e-6)
    np.testing.assert_allclose(balance_weights(-jnp.ones(3), 100, cfg, 1000), [1 / 3] * 3, rtol=1e-6)
    off = dataclasses.replace(cfg, enabled=False)
    np.testing.assert_allclose(balance_weights(ema, 100, off, 1000), [1 / 3] * 3, rtol=1e-6)
    beta = dataclasses.replace(cfg, prob_alpha=2.0)
    np.testing.assert_allclose(balance_weights(ema[:2], 30, beta, 1000), [100 / 500, 400 / 500], rtol=1e-6)


@pytest.mark.parametrize("without_lag", [True, False])
def test_balance_lag(without_lag):
    cfg = BalanceConfig(warmup_iters=0, seed_episodes=1)
    state = init_balance_state(2)
    used, written = [state.probs], []
    for it, (l0, l1) in enumerate([(100, 200), (400, 100), (100, 100)]):
        robots, lengths, done = jnp.asarray([0, 1]), jnp.asarray([l0, l1]), jnp.ones(2, bool)
        # Fresh state each time so E_k equals this iteration's length exactly (seed_episodes=1).
        state = update_balance(
            state.replace(episode_count=jnp.zeros(2, jnp.int32), seed_sum=jnp.zeros(2)),
            robots, lengths, done, it, cfg, 1000, without_lag,
        )
        written.append(np.asarray(balance_weights(jnp.asarray([l0, l1], jnp.float32), it, cfg, 1000)))
        used.append(state.probs)  # in use during iteration it + 1
    if without_lag:
        for k in range(1, 4):
            np.testing.assert_allclose(used[k], written[k - 1], rtol=1e-6)
    else:  # iteration k uses the list written after k - 2; uniform for k <= 1
        np.testing.assert_allclose(used[1], [0.5, 0.5])
        for k in range(2, 4):
            np.testing.assert_allclose(used[k], written[k - 2], rtol=1e-6)


# ------------------------------------------------------------------------------ model


def _tokens_and_masks(cfg, key, real_tokens=(2, 4, 6)):
    mask = jnp.arange(cfg.max_limbs)[None] >= jnp.asarray(real_tokens)[:, None]
    tokens = jax.random.normal(key, (len(real_tokens), cfg.max_limbs, cfg.token_dim)) * ~mask[..., None]
    hfield = jax.random.normal(jax.random.fold_in(key, 1), (len(real_tokens), cfg.hfield_dim))
    return tokens, mask, hfield if cfg.uses_hfield else None


@pytest.mark.parametrize("task", ["ft", "obstacle"])
def test_padded_tokens_change_no_real_output(task):
    cfg = model_for_task(dataclasses.replace(SMALL, hfield_dim=20), task)
    model = ActorCritic(cfg)
    params = init_params(model, jax.random.key(0))
    tokens, mask, hfield = _tokens_and_masks(cfg, jax.random.key(1))
    garbage = 100.0 * jax.random.normal(jax.random.key(2), tokens.shape)
    tokens_b = jnp.where(mask[..., None], garbage, tokens)
    real_slots = jnp.repeat(~mask, 2, axis=1)
    keys = jax.random.split(jax.random.key(3), 3)
    forward = jax.jit(apply_model, static_argnums=0)
    for dropout_keys in (None, keys):
        mean_a, _, value_a = forward(model, params, tokens, mask, hfield, dropout_keys)
        mean_b, _, value_b = forward(model, params, tokens_b, mask, hfield, dropout_keys)
        np.testing.assert_allclose(jnp.where(real_slots, mean_a, 0), jnp.where(real_slots, mean_b, 0), atol=1e-6)
        np.testing.assert_allclose(value_a, value_b, rtol=1e-5, atol=1e-6)
    # Same dropout keys reproduce the network; other keys give another one.
    np.testing.assert_array_equal(forward(model, params, tokens, mask, hfield, keys)[0], mean_a)
    other = forward(model, params, tokens, mask, hfield, jax.random.split(jax.random.key(4), 3))[0]
    assert not np.allclose(other, mean_a)
    attn = jax.jit(attention_weights, static_argnums=0)(model, params, tokens, mask, hfield)
    for net in ("actor", "critic"):
        for w in attn[net]:
            assert w.shape == (3, cfg.num_heads, cfg.max_limbs, cfg.max_limbs)
            np.testing.assert_allclose(w.sum(-1), 1.0, rtol=1e-5)
            assert float(jnp.max(jnp.where(mask[:, None, None, :], w, 0.0))) == 0.0


BF16_UNIT_ROUNDOFF = 2.0**-8  # bfloat16 keeps 8 significant bits: rounding error <= 2^-8 relative


def _assert_within_bf16_rounding(bf16, f32, mask):
    """The mean actions (real slots) and values of a bf16 network's `apply_model` output against
    the float32 one's: RMS error relative to the RMS output in (u / 32, u), u = one bf16 unit
    roundoff (below u: rounding only; above u / 32: the bf16 path is really taken)."""
    real_slots = np.repeat(~np.asarray(mask), 2, axis=1)
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    for name, a, b in (("mean action", bf16[0][real_slots], f32[0][real_slots]), ("value", bf16[2], f32[2])):
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        err = rms(a - b) / rms(b)
        assert BF16_UNIT_ROUNDOFF / 32 < err < BF16_UNIT_ROUNDOFF, (name, err / BF16_UNIT_ROUNDOFF)


def test_bfloat16_matmuls_close_to_float32():
    """bf16 matmul operands (float32 accumulation and everything else float32) change the
    network's outputs by what rounding the operands to bf16's 8-bit significand does: the RMS
    error relative to the RMS output is below one bf16 unit roundoff u = 2^-8 (measured 0.10 u
    on the mean actions, 0.17 u on the values: rounding errors of the successive matmuls
    partly cancel) and above u / 32, so the bf16 path is really taken (float32 operands give 0,
    float16's 11-bit significand 8x less: 0.014 u and 0.023 u). The outputs are ~0.01-0.2
    (decoder init 0.01), so an absolute tolerance would say nothing."""
    cfg = dataclasses.replace(SMALL, num_layers=1)
    tokens, mask, _ = _tokens_and_masks(cfg, jax.random.key(1), real_tokens=tuple(range(2, 7)) * 12)
    params = init_params(ActorCritic(cfg), jax.random.key(0))
    f32 = apply_model(ActorCritic(cfg), params, tokens, mask)
    bf16 = apply_model(ActorCritic(dataclasses.replace(cfg, matmul_dtype="bfloat16")), params, tokens, mask)
    assert bf16[0].dtype == jnp.float32 and bf16[2].dtype == jnp.float32
    _assert_within_bf16_rounding(bf16, f32, mask)


def test_bfloat16_activations_halve_the_blocks_tensors_and_stay_close():
    """`activation_dtype = "bfloat16"`: every tensor of the FFN's width (the update's largest)
    is bfloat16 in the gradient program, forward and backward, where the float32 network and
    the bf16-operand one keep float32 copies of them; the parameters and their gradients, the
    actions and the values stay float32; and the outputs move by what bf16 rounding does (RMS
    error below one unit roundoff u relative to the RMS output: measured 0.18 u on the mean
    actions, 0.32 u on the values here; 0.16 u and 0.20 u on the default network)."""
    cfg = dataclasses.replace(SMALL, num_layers=2)
    tokens, mask, _ = _tokens_and_masks(cfg, jax.random.key(1), real_tokens=tuple(range(2, 7)) * 12)
    batch = tokens.shape[0]
    params = init_params(ActorCritic(cfg), jax.random.key(0))
    keys = jax.random.split(jax.random.key(3), batch)
    configs = {
        "float32": cfg,
        "bf16 operands": dataclasses.replace(cfg, matmul_dtype="bfloat16"),
        "bf16 activations": dataclasses.replace(cfg, activation_dtype="bfloat16"),
    }
    wide = lambda dt: f"{dt}[{batch},{cfg.max_limbs},{cfg.ffn_dim}]"  # noqa: E731
    outputs = {}
    for name, c in configs.items():
        model = ActorCritic(c)

        def loss(p):
            mean, _, value = apply_model(model, p, tokens, mask, None, keys)
            return jnp.sum(mean) + jnp.sum(value)

        closed = jax.make_jaxpr(jax.grad(loss))(params)
        jaxpr = str(closed)
        if name == "bf16 activations":
            assert jaxpr.count(wide("f32")) == 0 and jaxpr.count(wide("bf16")) > 0, name
        else:
            assert jaxpr.count(wide("f32")) > 0, name
        assert all(g.dtype == jnp.float32 for g in closed.out_avals), name  # the parameters' gradients
        if name != "bf16 operands":
            outputs[name] = apply_model(model, params, tokens, mask, None, keys)
    f32, bf16 = outputs["float32"], outputs["bf16 activations"]
    assert bf16[0].dtype == jnp.float32 and bf16[2].dtype == jnp.float32
    _assert_within_bf16_rounding(bf16, f32, mask)


def test_elementwise_attention_is_the_einsum_attention():
    """`attention_impl = "elementwise"` computes the same network as the einsum attention:
    outputs, attention weights and every parameter's gradient agree to float32 rounding (with
    padding tokens and dropout masks), and its attention really has no matrix products left
    (the einsum network's gradient program has 6 per block and network more: 2 forward, 4
    backward)."""
    cfg = dataclasses.replace(SMALL, num_layers=1, embed_dropout=0.1, encoder_dropout=0.1)
    tokens, mask, _ = _tokens_and_masks(cfg, jax.random.key(1), real_tokens=tuple(range(1, 7)) * 4)
    params = init_params(ActorCritic(cfg), jax.random.key(0))
    keys = jax.random.split(jax.random.key(3), tokens.shape[0])
    results = {}
    for impl in ("einsum", "elementwise"):
        model = ActorCritic(dataclasses.replace(cfg, attention_impl=impl))

        def loss(p):
            mean, _, value = apply_model(model, p, tokens, mask, None, keys)
            return jnp.sum(mean * jnp.arange(mean.shape[-1])) + jnp.sum(value)

        outputs = apply_model(model, params, tokens, mask, None, keys)
        weights = attention_weights(model, params, tokens, mask)
        grad_jaxpr = str(jax.make_jaxpr(jax.grad(loss))(params))
        results[impl] = (outputs, weights, jax.grad(loss)(params), grad_jaxpr.count("dot_general["))
    (out_e, w_e, g_e, dots_e), (out_x, w_x, g_x, dots_x) = results["einsum"], results["elementwise"]
    for a, b in zip(out_e, out_x):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-6)
    for net in w_e:
        for a, b in zip(w_e[net], w_x[net]):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-6)
    flat_e, flat_x = jax.tree_util.tree_leaves(g_e), jax.tree_util.tree_leaves(g_x)
    scale = max(float(jnp.max(jnp.abs(g))) for g in flat_e)
    for a, b in zip(flat_e, flat_x):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-4, atol=1e-5 * scale)
    # forward 2 products per block, backward 4 (2 per product): x 2 networks x num_layers
    assert dots_e - dots_x == 6 * 2 * cfg.num_layers, (dots_e, dots_x)


def test_fused_ffn_tilings_compute_the_same_block():
    """`mmjax.ffn.Tiles` changes how the kernels split the work, not the result: a tiling with
    other tile sizes, row splits and a token count that fills no whole tile gives the dense
    block's outputs and gradients (Pallas's interpreter on the CPU); bad tiles are one-line
    problems."""
    from mmjax.ffn import TILES, Tiles, default_tiles, fused_ffn, size_problems

    k = jax.random.split(jax.random.key(0), 6)
    x = jax.random.normal(k[0], (3, 7, 32))
    w1, w2 = jax.random.normal(k[1], (32, 64)) / 6, jax.random.normal(k[2], (64, 32)) / 8
    b1, b2 = jax.random.normal(k[3], (64,)) / 4, jax.random.normal(k[4], (32,))
    dy = jax.random.normal(k[5], x.shape)
    dense = lambda x, w1, b1, w2, b2: jnp.maximum(x @ w1 + b1, 0.0) @ w2 + b2  # noqa: E731
    want, vjp = jax.vjp(dense, x, w1, b1, w2, b2)
    want_grads = vjp(dy)
    for tiles in (TILES, default_tiles("bfloat16"), Tiles(rows=16, weight_rows=16, chunk=16, splits=3, warps=8)):
        got, vjp = jax.vjp(lambda *a: fused_ffn(*a, "float32", tiles), x, w1, b1, w2, b2)  # noqa: B023
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-5)
        for g, w in zip(vjp(dy), want_grads):
            np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-4, atol=1e-4)
    assert not size_problems(32, 64) and size_problems(32, 64, Tiles(chunk=24)) == [
        "the fused feed-forward block needs tiles.chunk a power of two >= 16 (got 24)"]
    assert size_problems(32, 64, Tiles(splits=0)) and size_problems(32, 64, Tiles(warps=0))


def test_bench_ffn_times_the_xla_block_and_each_tiling(tmp_path):
    """experiments/bench_ffn.py (the block's tilings on the GPU) at a tiny size: a row per
    implementation, the fused tilings' results within bf16 rounding of XLA's, a tiling the
    kernels refuse reported as a row, not a crash."""
    from mmjax.ffn import default_tiles

    bench = load_script("bench_ffn")
    out = tmp_path / "ffn.json"
    assert bench.main(["--tokens", "40", "--d-model", "32", "--ffn-dim", "64", "--repeats", "1", "--tilings",
                       "default", "r16w16c16s2n4", "r16w16c24s1n4", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [r["name"] for r in rows] == ["xla", "fused r128w128c64s8n8 (default)", "fused r16w16c16s2n4",
                                         "fused r16w16c24s1n4"]  # the default: bf16 operands' tiling
    assert all(r["seconds"] > 0 and r["max_rel_diff_vs_first"] < 2e-2 for r in rows[:3])
    assert "power of two" in rows[3]["error"]
    assert bench.parse_tiling("r64w32c32s16n4") == default_tiles("float32") and bench.parse_tiling("default") is None


def test_fused_ffn_is_the_xla_ffn():
    """`ffn_impl = "fused"` (`mmjax.ffn`'s kernels, run by Pallas's interpreter on the CPU) is
    the same network as the two dense layers: the same parameters, outputs and every
    parameter's gradient to float32 rounding (padding tokens, embedding dropout, a token count
    that is not a whole number of kernel tiles), and its gradient program really holds no
    (batch, tokens, ffn_dim) tensor where the XLA block's holds them, forward and backward.
    With bfloat16 activations both stay within bf16 rounding of the float32 network."""
    cfg = dataclasses.replace(SMALL, num_layers=1, embed_dropout=0.1)
    tokens, mask, _ = _tokens_and_masks(cfg, jax.random.key(1), real_tokens=tuple(range(1, 7)) * 4)
    batch = tokens.shape[0]
    keys = jax.random.split(jax.random.key(3), batch)
    wide = f"[{batch},{cfg.max_limbs},{cfg.ffn_dim}]"
    results = {}
    for impl in ("xla", "fused"):
        model = ActorCritic(dataclasses.replace(cfg, ffn_impl=impl))
        params = jax.jit(lambda k: init_params(model, k))(jax.random.key(0))  # noqa: B023

        def loss(p):
            mean, _, value = apply_model(model, p, tokens, mask, None, keys)
            return jnp.sum(mean * jnp.arange(mean.shape[-1])) + jnp.sum(value)

        grad_jaxpr = str(jax.make_jaxpr(jax.grad(loss))(params))
        outputs = jax.jit(lambda p: apply_model(model, p, tokens, mask, None, keys))(params)  # noqa: B023
        results[impl] = (params, outputs, jax.jit(jax.grad(loss))(params), grad_jaxpr.count(wide))
    (p_x, out_x, g_x, wide_x), (p_f, out_f, g_f, wide_f) = results["xla"], results["fused"]
    assert jax.tree_util.tree_structure(p_x) == jax.tree_util.tree_structure(p_f)
    for a, b in zip(jax.tree_util.tree_leaves(p_x), jax.tree_util.tree_leaves(p_f)):
        np.testing.assert_array_equal(np.asarray(b), np.asarray(a))
    for a, b in zip(out_x, out_f):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-6)
    flat_x, flat_f = jax.tree_util.tree_leaves(g_x), jax.tree_util.tree_leaves(g_f)
    scale = max(float(jnp.max(jnp.abs(g))) for g in flat_x)
    for a, b in zip(flat_x, flat_f):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-4, atol=1e-5 * scale)
    assert wide_x > 0 and wide_f == 0, (wide_x, wide_f)
    bf16_model = ActorCritic(dataclasses.replace(cfg, ffn_impl="fused", activation_dtype="bfloat16"))
    bf16 = jax.jit(lambda p: apply_model(bf16_model, p, tokens, mask))(p_f)
    f32 = jax.jit(lambda p: apply_model(ActorCritic(cfg), p, tokens, mask))(p_x)
    _assert_within_bf16_rounding(bf16, f32, mask)


def test_fused_ffn_lowers_to_triton_kernels(monkeypatch):
    """The fused block is within what Pallas's Triton backend can express, checked without a
    GPU: its value and gradient at the default sizes, exported for CUDA, call exactly the three
    Triton kernels (float32 and bfloat16 operands). Compiling them to PTX is the GPU's part."""
    script = load_script("lower_fused_ffn")
    script.target("H100", monkeypatch.setattr)
    for dt in ("float32", "bfloat16"):
        assert script.triton_kernels(dt) == ["_forward_kernel", "_input_grad_kernel", "_weight_grad_kernel"], dt


def _init_rule(name: str, fan_in: int | None, cfg) -> tuple[str, float]:
    """(distribution, bound / std / value) of a parameter by the reference's initialisation
    table: U(+-b), N(0, std) or a constant. `fan_in`: the input width of the parameter's layer."""
    if name.endswith("embed/kernel"):
        return "uniform", cfg.embed_init
    if name.endswith("embed/bias"):
        return "uniform", 1 / math.sqrt(cfg.token_dim)
    if name.endswith("pos_embedding"):
        return "normal", 1.0
    if name.endswith("in_proj/kernel"):  # Xavier-uniform on the stacked (d, 3d) q, k, v matrix
        return "uniform", math.sqrt(6 / (cfg.d_model + 3 * cfg.d_model))
    if name.endswith(("in_proj/bias", "out_proj/bias", "decoder_out/bias")) or ("/norm" in name and name.endswith("bias")):
        return "constant", 0.0
    if "/norm" in name and name.endswith("scale"):
        return "constant", 1.0
    if name.endswith("decoder_out/kernel"):
        return "uniform", cfg.decoder_init
    # PyTorch's Linear default, weight and bias: out-projection, FFN, heightmap encoder, hidden decoder
    if name.endswith(("kernel", "bias")):
        return "uniform", 1 / math.sqrt(fan_in)
    raise AssertionError(f"no initialisation rule for {name}")


def test_initialisation_matches_pytorch_semantics():
    """Every parameter of both networks (obstacle heads: heightmap encoder and hidden decoder
    layers included) against the reference's initialisation table, from both sides: a U(+-b)
    draw stays within b and reaches near it (the largest of n draws is above b (1 - 8/n)),
    with the uniform's standard deviation b / sqrt(3) (within 4 standard errors, 1.8 / sqrt(n)
    relative); N(0, 1) has mean 0 and std 1; constants are exact. So a bound that is too small,
    Flax's default (LeCun normal: std 1/sqrt(fan_in), sqrt(3) larger) or a missing zero fail."""
    from mmjax.finetune import named_leaves

    cfg = model_for_task(dataclasses.replace(SMALL, hfield_dim=20), "obstacle")
    leaves = named_leaves(init_params(ActorCritic(cfg), jax.random.key(0)))
    fan_in = {name.rsplit("/", 1)[0]: x.shape[0] for name, x in leaves.items() if name.endswith("kernel")}
    for name, x in leaves.items():
        x = np.asarray(x, np.float64).reshape(-1)
        n = x.size
        kind, b = _init_rule(name, fan_in.get(name.rsplit("/", 1)[0]), cfg)
        if kind == "constant":
            assert np.all(x == b), name
        elif kind == "normal":
            assert abs(x.mean()) < 4 * b / math.sqrt(n), name
            assert abs(x.std() / b - 1) < 4 / math.sqrt(2 * n), (name, x.std())
        else:
            assert np.abs(x).max() <= b, (name, np.abs(x).max(), b)
            assert np.abs(x).max() >= b * (1 - 8 / n), (name, np.abs(x).max(), b)
            assert abs(x.std() / (b / math.sqrt(3)) - 1) < 1.8 / math.sqrt(n), (name, x.std(), b / math.sqrt(3))
    assert len(leaves) > 60 and {n.split("/")[1] for n in leaves} == {"actor", "critic"}


def test_parameter_counts_equal_reference():
    expected = {
        "ft": (1_657_858, 1_657_729),
        "vt": (1_764_546, 1_764_481),
        "obstacle": (1_768_706, 1_768_641),
    }
    for task, (actor, critic) in expected.items():
        counts = parameter_counts(model_for_task(ModelSpec(), task))
        assert (counts["actor"], counts["critic"]) == (actor, critic), task
        assert counts["log_std"] == 0  # fixed std: not a parameter


def test_masked_gaussian_by_hand():
    mean = jnp.asarray([[0.0, 1.0, -1.0, 2.0]])
    log_std = jnp.full((4,), math.log(0.5))
    action = jnp.asarray([[0.5, 1.0, 0.0, 5.0]])
    mask = jnp.asarray([[False, False, True, False]])
    # z = (a - mu) / sigma = 1, 0, (masked), 6.
    expected = -0.5 * (1 + 0 + 36) - 3 * math.log(0.5) - 3 * 0.5 * math.log(2 * math.pi)
    np.testing.assert_allclose(masked_gaussian_log_prob(mean, log_std, action, mask), [expected], rtol=1e-6)
    per_slot = 0.5 + 0.5 * math.log(2 * math.pi) + math.log(0.5)
    np.testing.assert_allclose(masked_gaussian_entropy(log_std, mask), 3 * per_slot / 4, rtol=1e-6)


def test_clipped_losses_by_hand():
    ratio = jnp.asarray([1.5, 0.5, 1.1, 0.7])
    adv = jnp.asarray([1.0, 1.0, -1.0, -1.0])
    # min(rho A, clip(rho) A) = 1.2, 0.5, -1.1, -0.8 -> mean -0.05; |rho - 1| > .2 for 3 of 4.
    loss, clip_fraction = policy_loss(jnp.log(ratio), jnp.zeros(4), adv, 0.2)
    np.testing.assert_allclose(loss, 0.05, rtol=1e-5)
    np.testing.assert_allclose(clip_fraction, 0.75)
    v, v_old, ret = jnp.asarray([1.0, 0.0, 2.0, 0.5]), jnp.asarray([0.5, 0.5, 2.1, 0.5]), jnp.asarray([2.0, 0.0, 1.5, -1.0])
    # V_clip = .7, .3, 2.0, .5; max sq errors 1.69, .09, .25, 2.25 -> 0.5 * mean = 0.535.
    np.testing.assert_allclose(value_loss(v, v_old, ret, 0.2, True), 0.535, rtol=1e-5)
    np.testing.assert_allclose(value_loss(v, v_old, ret, 0.2, False), 0.4375, rtol=1e-5)


def test_learning_rate_schedule():
    cfg = PPOConfig()
    assert cfg.num_iterations == 1220
    schedule = learning_rate_schedule(cfg)
    cosine = lambda it: 3e-4 * 0.5 * (1 + math.cos(math.pi * it / 1220))
    for it, factor in enumerate([0.1, 0.28, 0.46, 0.64, 0.82, 1.0, 1.0]):
        np.testing.assert_allclose(schedule(it), factor * cosine(it), rtol=1e-5)
    np.testing.assert_allclose(schedule(1000), cosine(1000), rtol=1e-4)


def test_presets():
    for name, preset in PRESETS.items():
        cfg = preset()
        assert cfg.ppo.num_minibatches >= 1, name
    assert PRESETS["reference"]().fidelity == FidelityConfig.reference()
    assert PRESETS["reference"]().ppo.batch_size == PRESETS["default"]().ppo.batch_size == 81920
    assert PRESETS["paper"]().model.num_heads == 1


# ------------------------------------------------------------------------------ the update


def _synthetic_rollout(model, params, key, num_steps=4, num_envs=8):
    cfg = model.cfg
    policy = make_policy_fns(model)
    n_real = jax.random.randint(key, (num_steps * num_envs,), 2, cfg.max_limbs + 1)
    tokens, mask, hfield = _tokens_and_masks(cfg, jax.random.fold_in(key, 1), n_real)
    act_mask = jnp.repeat(mask, 2, axis=1).at[:, :2].set(True)
    out = policy.act(params, tokens, mask, act_mask, hfield, jax.random.fold_in(key, 2))
    shape = lambda x: x.reshape((num_steps, num_envs) + x.shape[1:])
    rewards = jax.random.normal(jax.random.fold_in(key, 3), (num_steps, num_envs))
    done = jax.random.uniform(jax.random.fold_in(key, 4), (num_steps, num_envs)) < 0.2
    return Rollout(
        tokens=shape(tokens), obs_padding_mask=shape(mask), act_padding_mask=shape(act_mask), hfield=None,
        actions=shape(out.actions), log_probs=shape(out.log_probs), values=shape(out.values), rewards=rewards,
        terminated=done, truncated=jnp.zeros_like(done), truncation_values=jnp.zeros_like(rewards),
        last_values=jnp.zeros(num_envs), dropout_keys=shape(out.dropout_keys),
    )


def test_update_reference_mode_and_kl_early_stop():
    """The reference path (fresh dropout masks, zeroed time-limit steps) with a KL limit that
    always triggers: the update must skip every step and leave the parameters unchanged."""
    model = ActorCritic(dataclasses.replace(SMALL, num_layers=1))
    ppo = PPOConfig(num_envs=8, rollout_steps=4, epochs=2, minibatch_size=16, kl_early_stop=-1.0)
    optimizer = make_optimizer(ppo)
    state = init_train_state(model, optimizer, jax.random.key(0))
    rollout = jax.jit(_synthetic_rollout, static_argnums=0)(model, state.params, jax.random.key(1))
    update = jax.jit(make_update_fn(model, optimizer, ppo, FidelityConfig.reference()))
    new_state, metrics = update(state, rollout, jax.random.key(2))
    same = jax.tree_util.tree_map(lambda a, b: bool(jnp.all(a == b)), state.params, new_state.params)
    assert all(jax.tree_util.tree_leaves(same))
    assert int(metrics["gradient_steps"]) == 0 and bool(metrics["early_stopped"])
    assert int(new_state.iteration) == 1
    # Fresh dropout masks in the update: the pre-step KL is not 0 (quirk 1 reproduced).
    assert abs(float(metrics["first_step_approx_kl"])) > 1e-6


# ------------------------------------------------------------------------------ learning


def _toy_config(matmul_dtype="float32", gamma=0.99, num_iters=20) -> Config:
    return Config(
        model=ModelConfig(d_model=32, num_layers=1, num_heads=2, ffn_dim=64, max_limbs=5, action_std=0.5,
                          matmul_dtype=matmul_dtype),
        ppo=PPOConfig(num_envs=64, rollout_steps=16, total_env_steps=64 * 16 * num_iters, epochs=4,
                      minibatch_size=256, learning_rate=1e-3, gamma=gamma),
        balance=BalanceConfig(warmup_iters=3, seed_episodes=2),
        train=TrainConfig(task="toy"),
    )


def _train_toy(cfg: Config):
    """The trainer's own iteration (`mmjax.rollout.make_iteration`, jitted) on the toy env of
    `build_run`: (env, policy functions, carry before, carry after, every iteration's metrics)."""
    run = build_run(cfg)
    optimizer, policy, init, iteration = make_iteration(cfg, run.env, ActorCritic(run.model))
    carry = first = jax.jit(init)(jax.random.key(0))
    iteration = jax.jit(iteration)
    history = []
    for _ in range(cfg.ppo.num_iterations):
        carry, metrics = iteration(carry)
        history.append(jax.device_get(metrics))
    return run.env, policy, first, carry, history


CRITIC_GAMMA = 0.9


def _critic_config() -> Config:
    """The critic test's run: gamma 0.9, 30 iterations, the actor frozen, no value clipping."""
    cfg = _toy_config(gamma=CRITIC_GAMMA, num_iters=30)
    return dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, clip_value=False),
                               finetune=dataclasses.replace(cfg.finetune, trainable=("critic",)))


@pytest.fixture(scope="module")
def trained():
    """The three toy trainings of the tests below, in threads side by side (each compiles and
    runs its own iteration): float32, bf16 matmul operands, and the critic's run. Values:
    (config, what `_train_toy` returns)."""
    configs = {"float32": _toy_config("float32"), "bfloat16": _toy_config("bfloat16"), "critic": _critic_config()}
    runs = in_threads(*((_train_toy, cfg) for cfg in configs.values()))
    return {name: (configs[name], run) for name, run in zip(configs, runs)}


def _fresh_obs(env, robot_idx, seed):
    """Observations of new episodes, env i on robot robot_idx[i]."""
    return env.reset(jax.random.key(seed), jnp.ones(env.num_robots) / env.num_robots, robot_idx=robot_idx).obs


@pytest.mark.parametrize("matmul_dtype", ["float32", "bfloat16"])
def test_ppo_learns_token_reach(matmul_dtype, trained):
    """The trainer's iteration learns the toy task: the deterministic action error on fresh
    observations falls from the untrained ~1 to near the optimum (0: every slot at its target);
    with bf16 matmul operands (the GPU speed option) as well, to the same bar."""
    cfg, (env, policy, first, carry, history) = trained[matmul_dtype]
    obs = _fresh_obs(env, jnp.arange(env.num_envs) % env.num_robots, seed=7)

    def action_error(c):
        tokens = normalize(c.obs_stats, obs.tokens, cfg.ppo.obs_clip, cfg.ppo.norm_eps)
        mean = policy.mean_action(c.train.params, tokens, obs.obs_padding_mask, None)
        return float(env.action_error(obs, mean).mean())

    m0 = history[0]
    np.testing.assert_allclose(m0["learning_rate"], 0.1 * 1e-3, rtol=1e-5)
    # Stored dropout keys: the update's first pass is the act-time network.
    assert abs(float(m0["first_step_approx_kl"])) < 1e-5
    assert int(m0["gradient_steps"]) == cfg.ppo.epochs * cfg.ppo.num_minibatches
    # Targets 1.5 f, f ~ U(-1, 1): variance 0.75 at the start; the optimum per-step reward is
    # -std^2 = -0.25 (the sampling noise of action_std 0.5).
    before, after = action_error(first), action_error(carry)
    assert before > 0.5
    assert after < 0.15, (before, after)
    rewards = [float(m["step_reward_mean"]) for m in history]
    assert np.mean(rewards[-5:]) > -0.5, rewards
    # Balancing: robot 0's 5-step episodes vs 8-step time limits -> P = (1.6, 1, 1) / 3.6.
    np.testing.assert_allclose(history[-1]["robot_probs"], [1.6 / 3.6, 1 / 3.6, 1 / 3.6], rtol=1e-5)


def test_critic_bootstraps_at_time_limits(trained):
    """A time limit is not a failure: an episode cut by it would have gone on, so the value of
    its last step is that of a state the task continues from. In the toy task the observation
    does not show the step count, so the critic learns one value per robot: with gamma = 0.9
    and a stationary reward r per step, robots 1 and 2 (never terminate, cut every 8 steps)
    have V = r / (1 - gamma) = 10 r when the truncated step bootstraps from the value of its
    final observation, but only the mean 8-step truncated return 3.6 r when it bootstraps from 0
    (as at a termination). Robot 0 terminates at step 5: V = the mean 5-step return 2.6 r
    either way. So V(robots 1, 2) / V(robot 0) is 3.8 with the bootstrap and 1.4 without; the
    trainer's iteration must learn the first (within 15 %). The actor is frozen (fine-tuning's
    freeze), so r is the untrained policy's and does not move; reward scaling rescales r
    alike for all robots, which the ratio does not see."""
    gamma, steps_cut = CRITIC_GAMMA, 8
    with_bootstrap = (1 / (1 - gamma)) / np.mean([(1 - gamma ** n) / (1 - gamma) for n in range(1, FALL_STEPS[0] + 1)])
    assert steps_cut == ToyEnv(1).episode_length and FALL_STEPS == (5, 0, 0)
    cfg, (env, policy, _, carry, _) = trained["critic"]
    robot_idx = jnp.arange(env.num_envs) % env.num_robots
    obs = _fresh_obs(env, robot_idx, seed=8)
    tokens = normalize(carry.obs_stats, obs.tokens, cfg.ppo.obs_clip, cfg.ppo.norm_eps)
    values = np.asarray(policy.value(carry.train.params, tokens, obs.obs_padding_mask, None, jax.random.key(9)))
    per_robot = [values[np.asarray(robot_idx) == k].mean() for k in range(env.num_robots)]
    assert per_robot[0] < 0 and per_robot[1] < 0 and per_robot[2] < 0, per_robot  # rewards are negative
    ratio = np.mean(per_robot[1:]) / per_robot[0]
    assert abs(ratio / with_bootstrap - 1) < 0.15, (ratio, with_bootstrap, per_robot)


def test_bench_model_flop_count_matches_the_hand_count():
    """experiments/bench_model.py's FLOPs (XLA's cost analysis of one step) against the count
    BENCHMARKS' floors use: a forward is 2 x tokens x matmul weights per network (attention's
    12 x 12 products add ~1 %), a gradient step ~3 forwards."""
    bench = load_script("bench_model")
    cfg = ModelSpec()
    d, f, L = cfg.d_model, cfg.ffn_dim, cfg.max_limbs
    per_layer = d * 3 * d + d * d + d * f + f * d  # in_proj, out_proj, FFN
    weights = cfg.num_layers * per_layer + cfg.token_dim * d + d * 2  # + embedding, decoder
    hand_forward = 2 * 2 * L * weights  # both networks, per sample
    batch = 8
    progs = bench.programs(cfg, batch=batch, rollout_batch=batch, steps=2)
    forward, forward_args, _, forward_step = progs["forward"]
    _, step_args, steps, one_step = progs["step"]
    assert steps == 2 and forward_step is None  # the forward program is one step
    compiled = in_threads((bench.compile_program, forward, forward_args), (bench.compile_program, one_step, step_args))
    forward_flops, step_flops = (bench.flops_of(c) / batch for c in compiled)
    assert 0.98 < forward_flops / hand_forward < 1.08, (forward_flops, hand_forward)
    assert 2.5 < step_flops / forward_flops < 3.5, step_flops / forward_flops
    with pytest.raises(ValueError, match="unknown variant"):
        bench.model_config("fp8", cfg)
