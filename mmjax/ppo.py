"""PPO core as pure functions over pytrees, as the original trains: normalisers, GAE, losses,
the minibatch-epoch update, the learning-rate schedule, and dynamic robot balancing.

No env code here. The trainer's jitted iteration is, in order:

    rollout (lax.scan over T steps: normalise obs, `act`, env step with auto-reset drawing robots
             from `BalanceState.probs`, `value` of the final in-episode obs on truncation)
    -> `scale_rewards` (return-based reward scaling, may also run inside the rollout)
    -> `update` from `make_update_fn` (GAE, advantage standardisation, epochs x minibatches)
    -> `update_balance` with the rollout's completed episodes.

`mmjax.rollout.make_iteration` is that loop; `mmjax.envs.toy` is a stand-in env it runs on
without physics (the tests check that it learns there).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mmjax.config import BalanceConfig, FidelityConfig, PPOConfig
from mmjax.model import (
    ActorCritic,
    ModelSpec,
    apply_model,
    init_params,
    masked_gaussian_entropy,
    masked_gaussian_log_prob,
    sample_gaussian,
)

# --------------------------------------------------------------------------------------------
# Running mean / variance (parallel merge, Chan et al.), as in baselines' RunningMeanStd.
# --------------------------------------------------------------------------------------------


@struct.dataclass
class RunningStats:
    mean: jax.Array
    var: jax.Array
    count: jax.Array  # broadcastable to mean; per token slot for observations


def init_running_stats(shape, count_shape=()) -> RunningStats:
    """mean 0, var 1, count 1e-4 (the reference's initial state)."""
    return RunningStats(
        mean=jnp.zeros(shape, jnp.float32),
        var=jnp.ones(shape, jnp.float32),
        count=jnp.full(count_shape, 1e-4, jnp.float32),
    )


def combine_moments(count, mean, var, axis_name):
    """The (count, mean, biased var) of the union of the batches held by the shards of mapped
    axis `axis_name` (shard_map devices or vmapped shards), from each shard's own; Chan et al.'s
    parallel formula as sums: n = sum n_d, mean = sum n_d m_d / n,
    var = sum n_d (v_d + (m_d - mean)^2) / n. Equals the moments of the concatenated batch (up
    to float rounding) and is the same on every shard, so statistics that merge it stay
    identical across devices."""
    total = jax.lax.psum(count, axis_name)
    safe_total = jnp.maximum(total, 1e-12)
    global_mean = jax.lax.psum(count * mean, axis_name) / safe_total
    global_var = jax.lax.psum(count * (var + jnp.square(mean - global_mean)), axis_name) / safe_total
    return total, global_mean, global_var


def update_running_stats(stats: RunningStats, x, weight=None, axis_name=None) -> RunningStats:
    """Merge a batch x (B, *stats.mean.shape) into the statistics. `weight` (B, ...) broadcasts
    against x and, without its batch axis, has as many elements as `stats.count` (e.g. (B, L, 1)
    for per-token counts); 1 includes a sample, 0 skips it; an element with no included sample
    keeps its statistics. With `axis_name` (data-parallel training) the batch is the union of
    every shard's x (`combine_moments`), so all shards merge the same batch statistics."""
    if weight is None:
        weight = jnp.ones(x.shape[:1] + (1,) * (x.ndim - 1), x.dtype)
    weight = weight.astype(x.dtype)
    batch_count = jnp.sum(weight, axis=0)  # broadcastable to mean
    safe_count = jnp.maximum(batch_count, 1e-12)
    batch_mean = jnp.sum(weight * x, axis=0) / safe_count
    batch_var = jnp.sum(weight * jnp.square(x - batch_mean), axis=0) / safe_count
    if axis_name is not None:
        batch_count, batch_mean, batch_var = combine_moments(batch_count, batch_mean, batch_var, axis_name)
    delta = jnp.where(batch_count > 0, batch_mean - stats.mean, 0.0)
    total = stats.count + batch_count
    mean = stats.mean + delta * batch_count / total
    m2 = stats.var * stats.count + batch_var * batch_count + jnp.square(delta) * stats.count * batch_count / total
    count = stats.count + batch_count.reshape(stats.count.shape)
    return RunningStats(mean=mean, var=m2 / total, count=count)


def init_obs_stats(cfg: ModelSpec) -> RunningStats:
    """Per-element statistics of the (L, F) token array, one count per token slot."""
    return init_running_stats((cfg.max_limbs, cfg.token_dim), (cfg.max_limbs, 1))


def update_obs_stats(stats: RunningStats, tokens, obs_padding_mask, ignore_padding: bool,
                     axis_name=None) -> RunningStats:
    """tokens (B, L, F) raw; obs_padding_mask (B, L) True = padding. With ignore_padding the
    padding tokens are left out (the fix); otherwise every slot counts (the reference).
    axis_name: merge the union of all shards' batches (`update_running_stats`)."""
    tokens = tokens.reshape((-1,) + tokens.shape[-2:])
    mask = obs_padding_mask.reshape((-1, tokens.shape[-2]))
    weight = (~mask)[..., None] if ignore_padding else jnp.ones_like(mask)[..., None]
    return update_running_stats(stats, tokens, weight, axis_name)


def normalize(stats: RunningStats, x, clip: float, eps: float = 1e-8):
    return jnp.clip((x - stats.mean) / jnp.sqrt(stats.var + eps), -clip, clip)


# --------------------------------------------------------------------------------------------
# Return-based reward scaling: r / sqrt(var(discounted return)), no mean subtraction.
# --------------------------------------------------------------------------------------------


@struct.dataclass
class RewardScaler:
    returns: jax.Array  # (N,) running discounted return per env
    stats: RunningStats  # scalar statistics of those returns


def init_reward_scaler(num_envs: int) -> RewardScaler:
    return RewardScaler(returns=jnp.zeros((num_envs,), jnp.float32), stats=init_running_stats(()))


def scale_reward_step(state: RewardScaler, reward, done, gamma: float, clip: float, eps: float = 1e-8,
                      axis_name=None):
    """One env step of baselines' VecNormalize: g <- gamma g + r; update var(g); scale r by the
    updated std; reset g to 0 where the episode ended (termination or time limit). With
    `axis_name` each shard keeps its own envs' returns g and all shards merge the variance of
    the returns of all envs, as one VecNormalize over all of them does."""
    returns = state.returns * gamma + reward
    stats = update_running_stats(state.stats, returns, axis_name=axis_name)
    scaled = jnp.clip(reward / jnp.sqrt(stats.var + eps), -clip, clip)
    return RewardScaler(returns=jnp.where(done, 0.0, returns), stats=stats), scaled


def scale_rewards(state: RewardScaler, rewards, dones, gamma: float, clip: float, eps: float = 1e-8,
                  axis_name=None):
    """`scale_reward_step` over a (T, N) rollout. Rewards do not feed back into the dynamics, so
    scaling after the rollout equals scaling inside it."""

    def step(s, rd):
        return scale_reward_step(s, rd[0], rd[1], gamma, clip, eps, axis_name)

    return jax.lax.scan(step, state, (rewards, dones))


# --------------------------------------------------------------------------------------------
# GAE
# --------------------------------------------------------------------------------------------


def compute_gae(
    rewards,
    values,
    terminated,
    truncated,
    last_values,
    truncation_values,
    gamma: float,
    gae_lambda: float,
    bootstrap_time_limit: bool = True,
):
    """Advantages and value targets over a (T, N) rollout; returns (advantages, returns).

    `terminated[t]`: the episode ended at step t by failure (no bootstrap). `truncated[t]`: it
    reached the step limit at t (may coincide with terminated). `values[t]` = V(obs_t);
    `last_values` (N,) = V of the observation after step T-1; `truncation_values[t]` = V of the
    final in-episode observation of step t (the one auto-reset replaced), read where truncated.

    bootstrap_time_limit=True (the fix): delta_t = r_t + gamma * b_t - V_t with b_t = 0 on
    termination, truncation_values[t] on truncation, V_{t+1} otherwise.
    False (the reference): delta_t = (r_t + gamma V_{t+1} m_t - V_t) * tau_t, m = not done,
    tau = not truncated, i.e. time-limit steps get advantage 0 and lose their reward.
    Both: A_t = delta_t + gamma lambda m_t A_{t+1}, R_t = A_t + V_t.
    """
    terminated = terminated.astype(bool)
    truncated = truncated.astype(bool)
    not_done = (~(terminated | truncated)).astype(values.dtype)
    next_values = jnp.concatenate([values[1:], last_values[None]], axis=0)
    if bootstrap_time_limit:
        bootstrap = jnp.where(truncated, truncation_values, next_values)
        bootstrap = jnp.where(terminated, 0.0, bootstrap)
        deltas = rewards + gamma * bootstrap - values
    else:
        deltas = (rewards + gamma * next_values * not_done - values) * (~truncated).astype(values.dtype)

    def backward(next_advantage, x):
        delta, nd = x
        advantage = delta + gamma * gae_lambda * nd * next_advantage
        return advantage, advantage

    _, advantages = jax.lax.scan(
        backward, jnp.zeros_like(last_values), (deltas, not_done), reverse=True
    )
    return advantages, advantages + values


def standardize_advantages(advantages, eps: float = 1e-5, axis_name=None):
    """(A - mean) / (std + eps) over the whole buffer, unbiased std (torch.std). With
    `axis_name` the buffer is the union of all shards' (equal-sized) buffers: global mean and
    std, so D devices standardise as one device holding all N envs does."""
    if axis_name is None:
        return (advantages - advantages.mean()) / (jnp.std(advantages, ddof=1) + eps)
    mean = jax.lax.pmean(advantages.mean(), axis_name)
    total = jax.lax.psum(advantages.size, axis_name)
    var = jax.lax.psum(jnp.sum(jnp.square(advantages - mean)), axis_name) / (total - 1)
    return (advantages - mean) / (jnp.sqrt(var) + eps)


def global_mean(x, axis_name=None):
    """Mean of x over all shards of `axis_name` (equal-sized shards), or x.mean() without."""
    return x.mean() if axis_name is None else jax.lax.pmean(x.mean(), axis_name)


def gather_shards(tree, axis_name, axis: int):
    """Every shard's arrays concatenated along `axis` in shard order (global env order when
    `axis` is the env axis), the same on all shards (`jax.lax.all_gather`, tiled)."""
    return jax.tree_util.tree_map(lambda x: jax.lax.all_gather(x, axis_name, axis=axis, tiled=True), tree)


# --------------------------------------------------------------------------------------------
# Losses
# --------------------------------------------------------------------------------------------


def policy_loss(log_prob, old_log_prob, advantages, clip_eps: float):
    """-mean(min(rho A, clip(rho, 1-eps, 1+eps) A)); also returns the clip fraction."""
    ratio = jnp.exp(log_prob - old_log_prob)
    surrogate = jnp.minimum(ratio * advantages, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * advantages)
    clip_fraction = jnp.mean((jnp.abs(ratio - 1) > clip_eps).astype(jnp.float32))
    return -jnp.mean(surrogate), clip_fraction


def value_loss(values, old_values, returns, clip_eps: float, clip_value: bool = True):
    """0.5 mean(max((V-R)^2, (V_clip-R)^2)), V_clip = V_old + clip(V - V_old, +-eps)."""
    squared = jnp.square(values - returns)
    if clip_value:
        clipped = old_values + jnp.clip(values - old_values, -clip_eps, clip_eps)
        squared = jnp.maximum(squared, jnp.square(clipped - returns))
    return 0.5 * jnp.mean(squared)


# --------------------------------------------------------------------------------------------
# Optimiser and learning-rate schedule
# --------------------------------------------------------------------------------------------


def learning_rate_schedule(cfg: PPOConfig) -> optax.Schedule:
    """lr(it) = cosine(it) * warmup(it), indexed by PPO iteration (constant within one):
    cosine from learning_rate to min_learning_rate over num_iterations, times a linear warm-up
    factor warmup_factor -> 1 over warmup_iters (0.1, 0.28, 0.46, 0.64, 0.82, then 1)."""
    total = max(cfg.num_iterations, 1)
    alpha = cfg.min_learning_rate / cfg.learning_rate if cfg.learning_rate else 0.0
    cosine = optax.cosine_decay_schedule(cfg.learning_rate, decay_steps=total, alpha=alpha)
    warmup = optax.linear_schedule(cfg.warmup_factor, 1.0, transition_steps=max(cfg.warmup_iters, 1))
    if cfg.warmup_iters <= 0:
        return cosine
    return lambda it: cosine(it) * warmup(it)


def make_optimizer(cfg: PPOConfig, trainable: Callable[[Any], Any] | None = None) -> optax.GradientTransformation:
    """Global-norm clipping then Adam (PyTorch eps placement), one optimiser for both networks.
    The learning rate is an injected hyperparameter that `update` sets once per iteration.

    `trainable(params) -> tree of bools` (fine-tuning with frozen layers, `mmjax.finetune`):
    frozen parameters get a zero update and no Adam state (`optax.multi_transform`), and the
    global norm is that of the trainable gradients only. None: everything trains."""

    def adam_chain(learning_rate):
        return optax.chain(
            optax.clip_by_global_norm(cfg.max_grad_norm),
            optax.adam(learning_rate, b1=0.9, b2=0.999, eps=cfg.adam_eps),
        )

    if trainable is None:
        chain = adam_chain
    else:

        def labels(params):
            return jax.tree_util.tree_map(lambda t: "train" if t else "freeze", trainable(params))

        def chain(learning_rate):
            return optax.multi_transform({"train": adam_chain(learning_rate), "freeze": optax.set_to_zero()}, labels)

    return optax.inject_hyperparams(chain)(learning_rate=cfg.learning_rate)


# --------------------------------------------------------------------------------------------
# Train state, rollout layout, policy functions
# --------------------------------------------------------------------------------------------


@struct.dataclass
class TrainState:
    params: Any
    opt_state: Any
    iteration: jax.Array  # PPO iterations completed (indexes the learning-rate schedule)


def init_train_state(model: ActorCritic, optimizer: optax.GradientTransformation, key) -> TrainState:
    params = init_params(model, key)
    return TrainState(params=params, opt_state=optimizer.init(params), iteration=jnp.zeros((), jnp.int32))


@struct.dataclass
class Rollout:
    """One iteration's transitions; leading axes (T, N) = (rollout_steps, num_envs) unless noted.

    tokens            (T, N, L, F) float  normalised tokens the policy saw (obs statistics of act time)
    obs_padding_mask  (T, N, L)    bool   True = padding token
    act_padding_mask  (T, N, 2L)   bool   True = action slot without a joint
    hfield            (T, N, H)    float  raw heightmap, or None when the model has no ext input
    actions           (T, N, 2L)   float  sampled, unclipped actions
    log_probs         (T, N)       float  log pi_old(a) at act time
    values            (T, N)       float  V_old(obs) at act time
    rewards           (T, N)       float  scaled rewards (`scale_rewards`)
    terminated        (T, N)       bool   the episode failed at this step (fall, ...)
    truncated         (T, N)       bool   the episode hit the step limit at this step
    truncation_values (T, N)       float  V of the final in-episode obs (before auto-reset);
                                          read where truncated; None if bootstrap_time_limit off
    last_values       (N,)         float  V of the observation after the last step
    dropout_keys      (T, N)       key    per-transition dropout keys from `act`, or None
    structure         (T, N), (T, N, L)   `RobotStructure` (robot index, parent tokens) of each
                                          observation, or None (models that do not read it)
    """

    tokens: jax.Array
    obs_padding_mask: jax.Array
    act_padding_mask: jax.Array
    hfield: jax.Array | None
    actions: jax.Array
    log_probs: jax.Array
    values: jax.Array
    rewards: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    truncation_values: jax.Array | None
    last_values: jax.Array
    dropout_keys: jax.Array | None
    structure: Any = None


class ActOutput(NamedTuple):
    actions: jax.Array  # (B, 2L)
    log_probs: jax.Array  # (B,)
    values: jax.Array  # (B,)
    dropout_keys: jax.Array | None  # (B,) keys to store in the Rollout


class PolicyFns(NamedTuple):
    # Each also takes structure=RobotStructure | None (last, keyword): the robot index and
    # parent tokens of every sample, needed by per_robot_mlp, gnn and the context token.
    act: Callable  # (params, tokens, obs_mask, act_mask, hfield, key) -> ActOutput
    value: Callable  # (params, tokens, obs_mask, hfield, key) -> (B,)
    mean_action: Callable  # (params, tokens, obs_mask, hfield) -> (B, 2L), no dropout


def make_policy_fns(model: ActorCritic) -> PolicyFns:
    """Rollout-time functions. With dropout in the model (active at act time as in the
    original) each sample gets its own dropout key; the evaluation `mean_action` is
    deterministic (dropout off, no noise)."""
    uses_dropout = model.cfg.uses_dropout

    def per_sample_keys(key, batch):
        return jax.random.split(key, batch) if uses_dropout else None

    def act(params, tokens, obs_padding_mask, act_padding_mask, hfield, key, structure=None):
        noise_key, dropout_key = jax.random.split(key)
        dropout_keys = per_sample_keys(dropout_key, tokens.shape[0])
        mean, log_std, values = apply_model(
            model, params, tokens, obs_padding_mask, hfield, dropout_keys, structure
        )
        actions = sample_gaussian(noise_key, mean, log_std)
        log_probs = masked_gaussian_log_prob(mean, log_std, actions, act_padding_mask)
        return ActOutput(actions, log_probs, values, dropout_keys)

    def value(params, tokens, obs_padding_mask, hfield, key, structure=None):
        # Critic only (bootstrap values); dropout as at act time, with fresh keys.
        dropout_keys = per_sample_keys(key, tokens.shape[0])
        return model.apply(
            params, tokens, obs_padding_mask, hfield, dropout_keys, structure, method=ActorCritic.value
        )

    def mean_action(params, tokens, obs_padding_mask, hfield, structure=None):
        return model.apply(
            params, tokens, obs_padding_mask, hfield, None, structure, method=ActorCritic.policy_mean
        )

    return PolicyFns(act, value, mean_action)


# --------------------------------------------------------------------------------------------
# The update: GAE, then epochs x minibatches in one lax.scan, with KL early stop
# --------------------------------------------------------------------------------------------


class _Minibatch(NamedTuple):
    tokens: jax.Array
    obs_padding_mask: jax.Array
    act_padding_mask: jax.Array
    hfield: jax.Array | None
    actions: jax.Array
    log_probs: jax.Array
    values: jax.Array
    returns: jax.Array
    advantages: jax.Array
    dropout_keys: jax.Array | None
    structure: Any


def shard_sizes(cfg: PPOConfig, num_shards: int) -> tuple[int, int]:
    """(envs, minibatch samples) of one of `num_shards` data-parallel shards: the run's totals
    split evenly. Raises ValueError when they do not divide."""
    problems = [f"{name} {total} is not divisible by the {num_shards} devices ({why})"
                for name, total, why in (("--envs", cfg.num_envs, "each device steps N / D envs"),
                                         ("--ppo.minibatch-size", cfg.minibatch_size,
                                          "each device computes minibatch-size / D samples of every minibatch"))
                if total % num_shards]
    if problems:
        raise ValueError("; ".join(problems))
    return cfg.num_envs // num_shards, cfg.minibatch_size // num_shards


def make_update_fn(
    model: ActorCritic,
    optimizer: optax.GradientTransformation,
    cfg: PPOConfig,
    fidelity: FidelityConfig,
    axis_name=None,
    num_shards: int = 1,
):
    """Returns update(state: TrainState, rollout: Rollout, key) -> (TrainState, metrics), pure
    and jittable (call it inside the trainer's one jit per iteration).

    Sets the iteration's learning rate, computes GAE and standardised advantages, then runs
    `epochs` passes of `num_minibatches` minibatches of `minibatch_size` samples drawn without
    replacement from the T*N transitions (fresh permutation per epoch, remainder dropped), each a
    clipped-PPO gradient step with global-norm clipping and Adam. If a minibatch's approx-KL
    mean(logp_old - logp) exceeds `kl_early_stop` that step and all later ones are skipped
    (masked inside the scan, so shapes stay static; skipped steps cost no compute on device).

    Data parallel (`axis_name` names the mapped axis of `num_shards` shards, each holding the
    rollout of N / num_shards envs; `mmjax.parallel`): GAE is per env, so local; advantages are
    standardised with the global mean and std; every shard draws its own permutation of its own
    T*N/D samples (from its own key) and minibatch j of the run is the union over shards of
    their j-th block of minibatch_size / D samples. Each shard differentiates the loss of its
    block and the gradients (and the loss/KL metrics) are averaged with `pmean` before the
    clipped Adam step, so the step is that of the mean loss over the whole minibatch, the KL
    early stop sees the global KL, and every shard applies the same update to the same
    parameters. With one shard (axis_name None) this is the single-device update, unchanged.
    """
    schedule = learning_rate_schedule(cfg)
    uses_dropout = model.cfg.uses_dropout
    num_minibatches = cfg.num_minibatches
    if num_minibatches < 1:
        raise ValueError(f"minibatch_size {cfg.minibatch_size} > samples per iteration {cfg.batch_size}")
    _, minibatch_size = shard_sizes(cfg, num_shards)  # this shard's part of each minibatch
    num_steps = cfg.epochs * num_minibatches
    kl_limit = jnp.inf if cfg.kl_early_stop is None else cfg.kl_early_stop

    def loss_fn(params, mb: _Minibatch, dropout_keys):
        mean, log_std, values = apply_model(
            model, params, mb.tokens, mb.obs_padding_mask, mb.hfield, dropout_keys, mb.structure
        )
        log_probs = masked_gaussian_log_prob(mean, log_std, mb.actions, mb.act_padding_mask)
        pi_loss, clip_fraction = policy_loss(log_probs, mb.log_probs, mb.advantages, cfg.clip_eps)
        v_loss = value_loss(values, mb.values, mb.returns, cfg.clip_eps, cfg.clip_value)
        entropy = masked_gaussian_entropy(log_std, mb.act_padding_mask)
        loss = cfg.value_coef * v_loss + pi_loss - cfg.entropy_coef * entropy
        metrics = {
            "loss": loss,
            "policy_loss": pi_loss,
            "value_loss": v_loss,
            "entropy": entropy,
            "approx_kl": jnp.mean(mb.log_probs - log_probs),
            "clip_fraction": clip_fraction,
        }
        return loss, metrics

    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)
    metric_names = ("loss", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")

    def shard_mean(tree):
        return tree if axis_name is None else jax.lax.pmean(tree, axis_name)

    def update(state: TrainState, rollout: Rollout, key):
        lr = schedule(state.iteration)
        opt_state = state.opt_state
        opt_state = opt_state._replace(hyperparams={**opt_state.hyperparams, "learning_rate": lr})

        advantages, returns = compute_gae(
            rollout.rewards,
            rollout.values,
            rollout.terminated,
            rollout.truncated,
            rollout.last_values,
            rollout.truncation_values,
            cfg.gamma,
            cfg.gae_lambda,
            fidelity.bootstrap_time_limit,
        )
        normalized_advantages = standardize_advantages(advantages, cfg.advantage_eps, axis_name)

        reuse_keys = uses_dropout and fidelity.rollout_dropout_consistent
        if reuse_keys and rollout.dropout_keys is None:
            raise ValueError("rollout_dropout_consistent needs Rollout.dropout_keys (from `act`)")
        stored_keys = rollout.dropout_keys if reuse_keys else None
        data = _Minibatch(
            rollout.tokens,
            rollout.obs_padding_mask,
            rollout.act_padding_mask,
            rollout.hfield,
            rollout.actions,
            rollout.log_probs,
            rollout.values,
            returns,
            normalized_advantages,
            stored_keys,
            rollout.structure,
        )
        num_samples = rollout.values.size
        data = jax.tree_util.tree_map(lambda x: x.reshape((num_samples,) + x.shape[2:]), data)

        perm_key, dropout_key = jax.random.split(key)
        used = num_minibatches * minibatch_size
        perms = jax.vmap(lambda k: jax.random.permutation(k, num_samples)[:used])(
            jax.random.split(perm_key, cfg.epochs)
        )
        minibatch_indices = perms.reshape(num_steps, minibatch_size)
        step_dropout_keys = jax.random.split(dropout_key, num_steps)

        zero_metrics = {name: jnp.zeros((), jnp.float32) for name in metric_names}

        def gradient_step(carry, idx, step_key):
            params, opt_state, _ = carry
            mb = jax.tree_util.tree_map(lambda x: x[idx], data)
            if not uses_dropout:
                dropout_keys = None
            elif mb.dropout_keys is not None:
                dropout_keys = mb.dropout_keys
            else:  # the reference: a fresh mask in every forward pass
                dropout_keys = jax.random.split(step_key, minibatch_size)
            (_, metrics), grads = grad_fn(params, mb, dropout_keys)
            # This shard's gradient of its block's mean loss; the mean over shards is the
            # gradient of the minibatch's mean loss. (Local because `mmjax.parallel` runs
            # shard_map with check_vma=False, where a gradient w.r.t. replicated parameters
            # is not summed over devices implicitly; the tests check it against vmap.)
            grads, metrics = shard_mean((grads, metrics))
            exceeded = metrics["approx_kl"] > kl_limit
            updates, new_opt_state = optimizer.update(grads, opt_state, params)
            new_params = optax.apply_updates(params, updates)
            keep_old = lambda old, new: jax.tree_util.tree_map(lambda o, n: jnp.where(exceeded, o, n), old, new)
            carry = (keep_old(params, new_params), keep_old(opt_state, new_opt_state), exceeded)
            applied = ~exceeded
            raw_kl = metrics["approx_kl"]
            metrics = {k: jnp.where(applied, v, 0.0) for k, v in metrics.items()}
            return carry, (metrics, applied, raw_kl)

        def skipped_step(carry, idx, step_key):
            return carry, (zero_metrics, jnp.zeros((), bool), jnp.zeros((), jnp.float32))

        def body(carry, xs):
            idx, step_key = xs
            stopped = carry[2]
            return jax.lax.cond(stopped, skipped_step, gradient_step, carry, idx, step_key)

        init = (state.params, opt_state, jnp.zeros((), bool))
        (params, opt_state, stopped), (step_metrics, applied, raw_kl) = jax.lax.scan(
            body, init, (minibatch_indices, step_dropout_keys)
        )
        num_applied = jnp.sum(applied)
        denom = jnp.maximum(num_applied, 1)
        metrics = {k: jnp.sum(v) / denom for k, v in step_metrics.items()}
        metrics.update(
            learning_rate=lr,
            gradient_steps=num_applied,
            early_stopped=stopped,
            # KL before any step of this iteration: 0 up to rounding iff the update's network is
            # the act-time one (nonzero with the reference's fresh dropout masks).
            first_step_approx_kl=raw_kl[0],
            advantage_mean=global_mean(advantages, axis_name),
            return_mean=global_mean(returns, axis_name),
            value_mean=global_mean(rollout.values, axis_name),
            explained_variance=1.0 - _variance(returns - rollout.values, axis_name) / (
                _variance(returns, axis_name) + 1e-8),
        )
        new_state = TrainState(params=params, opt_state=opt_state, iteration=state.iteration + 1)
        return new_state, metrics

    return update


def _variance(x, axis_name=None):
    """Biased variance of x over all shards (equal-sized), or jnp.var(x) without."""
    if axis_name is None:
        return jnp.var(x)
    mean = global_mean(x, axis_name)
    return global_mean(jnp.square(x - mean), axis_name)


# --------------------------------------------------------------------------------------------
# Dynamic replay-buffer balancing, on device
# --------------------------------------------------------------------------------------------


@struct.dataclass
class BalanceState:
    episode_length_ema: jax.Array  # (K,) E_k; -1 until the robot's first seed_episodes complete
    episode_count: jax.Array  # (K,) int32 completed episodes per robot
    seed_sum: jax.Array  # (K,) sum of the first seed_episodes lengths
    probs: jax.Array  # (K,) robot probabilities the env's auto-reset draws from now
    next_probs: jax.Array  # (K,) written but not yet in use (only with the reference's lag)


def init_balance_state(num_robots: int) -> BalanceState:
    uniform = jnp.full((num_robots,), 1.0 / num_robots, jnp.float32)
    return BalanceState(
        episode_length_ema=jnp.full((num_robots,), -1.0, jnp.float32),
        episode_count=jnp.zeros((num_robots,), jnp.int32),
        seed_sum=jnp.zeros((num_robots,), jnp.float32),
        probs=uniform,
        next_probs=uniform,
    )


def rank_by_robot(robot_ids, episode_done, num_robots: int):
    """Completed episodes (any shape, read where `episode_done`) grouped by robot in (step, env)
    order: (order, segment, rank, real), flat. `order` sorts the flattened episodes by robot
    (stable; unfinished ones last, with the sentinel robot K); `segment` is the robot of each
    sorted entry, `rank` its 0-based index among its robot's new episodes, `real` whether it is
    a completed episode. Per-robot statistics fold the episodes in this order."""
    done = episode_done.reshape(-1).astype(bool)
    segment = jnp.where(done, robot_ids.reshape(-1), num_robots)  # unfinished -> sentinel K
    order = jnp.argsort(segment, stable=True)
    segment = segment[order]
    rank = jnp.arange(segment.shape[0]) - jnp.searchsorted(segment, segment, side="left")
    return order, segment, rank, segment < num_robots


def update_episode_length_ema(state: BalanceState, robot_ids, episode_lengths, episode_done, cfg: BalanceConfig):
    """Fold the completed episodes of a rollout into the per-robot EMA, exactly as if processed
    one at a time in (step, env) order: a robot's first `seed_episodes` lengths seed E_k with
    their mean; each later episode does E_k <- alpha len + (1 - alpha) E_k.

    robot_ids, episode_lengths, episode_done: (T, N) or any same shape; the robot and length of
    the episode that ended at that step, read where episode_done (termination or time limit).
    Vectorised: sort completions by robot (stable), rank each within its robot, and apply the
    EMA in closed form E_new = d^n E_base + sum_i alpha d^(n-1-i) len_i with d = 1 - alpha.
    """
    num_robots = state.episode_count.shape[0]
    order, segment, rank, real = rank_by_robot(robot_ids, episode_done, num_robots)
    lengths = episode_lengths.reshape(-1)[order].astype(jnp.float32)

    def per_robot_sum(x):
        return jax.ops.segment_sum(x, segment, num_segments=num_robots + 1)[:num_robots]

    count_before = state.episode_count
    count_after = count_before + per_robot_sum(real.astype(jnp.int32))
    with_sentinel = lambda x: jnp.append(x, jnp.zeros((1,), x.dtype))[segment]
    index = with_sentinel(count_before) + rank  # this episode's 0-based index for its robot
    last_index = with_sentinel(count_after) - 1

    n_seed = cfg.seed_episodes
    decay = 1.0 - cfg.ema_alpha
    seed_sum = state.seed_sum + per_robot_sum(jnp.where(real & (index < n_seed), lengths, 0.0))
    post_seed = real & (index >= n_seed)
    weights = jnp.where(post_seed, cfg.ema_alpha * decay ** (last_index - index).astype(jnp.float32), 0.0)
    num_post = jnp.maximum(count_after - jnp.maximum(count_before, n_seed), 0)
    base = jnp.where(count_before >= n_seed, state.episode_length_ema, seed_sum / n_seed)
    ema = decay ** num_post.astype(jnp.float32) * base + per_robot_sum(weights * lengths)
    ema = jnp.where(count_after >= n_seed, ema, -1.0)
    return state.replace(episode_length_ema=ema, episode_count=count_after, seed_sum=seed_sum)


def balance_weights(episode_length_ema, iteration, cfg: BalanceConfig, max_episode_length: int):
    """Normalised P_k ~ (max_len / E_k)^beta (max_len: the env's time limit), uniform if
    disabled or iteration < warmup_iters.

    A robot without an estimate yet (fewer than seed_episodes finished; the reference's E_k = -1
    would give a negative weight and crash) gets the largest weight among estimated robots, so it
    is drawn often until it has one; with no estimate at all the weights are uniform."""
    known = episode_length_ema > 0
    raw = (max_episode_length / jnp.where(known, episode_length_ema, 1.0)) ** cfg.prob_alpha
    fallback = jnp.where(jnp.any(known), jnp.max(jnp.where(known, raw, 0.0)), 1.0)
    weights = jnp.where(known, raw, fallback)
    uniform = jnp.ones_like(weights)
    weights = jnp.where(cfg.enabled & (iteration >= cfg.warmup_iters), weights, uniform)
    return weights / jnp.sum(weights)


def update_balance(
    state: BalanceState,
    robot_ids,
    episode_lengths,
    episode_done,
    iteration,
    cfg: BalanceConfig,
    max_episode_length: int,
    without_lag: bool = True,
) -> BalanceState:
    """After iteration `iteration` (0-based, just finished): fold in its completed episodes and
    write new probabilities. without_lag (the fix): they are used from iteration+1. Otherwise
    (the reference) the list written one iteration earlier goes into use, so episodes started in
    iteration k draw from the list written after k-2 (the initial uniform one for k <= 1)."""
    state = update_episode_length_ema(state, robot_ids, episode_lengths, episode_done, cfg)
    new_probs = balance_weights(state.episode_length_ema, iteration, cfg, max_episode_length)
    if without_lag:
        return state.replace(probs=new_probs, next_probs=new_probs)
    return state.replace(probs=state.next_probs, next_probs=new_probs)


def learn_from_rollout(cfg, update, train: TrainState, reward_scaler: RewardScaler, balance: BalanceState,
                       rollout: Rollout, episode_robot, episode_length, episode_done, key, max_episode_length: int,
                       axis_name=None):
    """What an iteration does after collecting a rollout: return-based reward scaling (if on),
    the PPO update, and the balancing update with the finished episodes (`max_episode_length`:
    the env's time limit). Returns (train, reward_scaler, balance, key, metrics); metrics
    include ``raw_reward`` (mean unscaled step reward).

    Data parallel (`axis_name`, `update` made with the same axis): `rollout` is this shard's,
    the episode arrays are those of all envs (`gather_shards`), so the balancing update, like
    the reward scaler's statistics, is the same on every shard; `key` is this shard's."""
    raw_reward = global_mean(rollout.rewards, axis_name)
    if cfg.ppo.normalize_rewards:
        reward_scaler, scaled = scale_rewards(
            reward_scaler,
            rollout.rewards,
            rollout.terminated | rollout.truncated,
            cfg.ppo.gamma,
            cfg.ppo.reward_clip,
            cfg.ppo.norm_eps,
            axis_name,
        )
        rollout = rollout.replace(rewards=scaled)
    key, update_key = jax.random.split(key)
    it = train.iteration
    train, metrics = update(train, rollout, update_key)
    balance = update_balance(
        balance, episode_robot, episode_length, episode_done, it, cfg.balance, max_episode_length,
        cfg.fidelity.balancing_without_lag,
    )
    return train, reward_scaler, balance, key, dict(metrics, raw_reward=raw_reward)
