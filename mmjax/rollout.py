"""The trainer's on-device PPO iteration over the env interface of `mmjax.envs`.

One jitted function per iteration, `(carry) -> (carry, metrics)`, that does everything on device,
in the original's order: a `lax.scan` rollout of T steps over the N envs (normalise
tokens with the running statistics, `act`, `env.step` with auto-reset drawing the next robot
from the balancing probabilities, critic value of the final in-episode observation for
time-limit bootstrapping, statistics update), return-based reward scaling, the PPO update
(GAE, epochs x minibatches), the balancing update with the iteration's completed episodes, and
the iteration's metrics. Every env of the trainer has this interface (the tasks of
`mmjax.envs.core`, the stand-in `mmjax.envs.toy`, either wrapped by `mmjax.envs.augment`):

    env.reset(key, robot_probs) -> state
    env.step(state, actions, robot_probs) -> state      # auto-reset where done
    state.obs / state.final_obs: tokens (N, L, F), obs_padding_mask (N, L),
                                 act_padding_mask (N, 2L), hfield (N, H),
                                 robot_idx (N,), limb_parent (N, L)
    state.reward (raw), terminated, truncated, robot_idx, key,
    state.info['episode_return' | 'episode_length' | 'episode_robot'] valid on done steps

`TrainCarry` is the whole training state; checkpointing it (`mmjax.checkpoint`) and running the
same compiled iteration again continues a run exactly.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from mmjax.config import Config
from mmjax.finetune import trainable_fn
from mmjax.model import ActorCritic, RobotStructure
from mmjax.ppo import (
    learn_from_rollout,
    rank_by_robot,
    BalanceState,
    PolicyFns,
    RewardScaler,
    Rollout,
    RunningStats,
    TrainState,
    gather_shards,
    init_balance_state,
    init_obs_stats,
    init_reward_scaler,
    init_train_state,
    make_optimizer,
    make_policy_fns,
    make_update_fn,
    normalize,
    update_obs_stats,
)

# info entries of the env read where an episode ended; its other boolean entries (fell, edge,
# timeout, nan_reset, terrain_reused, ...) are counted per iteration as metrics info_<name>.
EPISODE_KEYS = ("episode_return", "episode_length", "episode_robot")
EPISODE_WINDOW = 10  # per-robot statistics over the last 10 episodes, as the original logs them

# --------------------------------------------------------------------------------------------
# Per-robot windows of the last W completed episodes (logging only)
# --------------------------------------------------------------------------------------------


@struct.dataclass
class EpisodeStats:
    returns: jax.Array  # (K, W) raw returns of each robot's last W completed episodes
    lengths: jax.Array  # (K, W)
    count: jax.Array  # (K,) int32 episodes completed so far (all iterations)


def init_episode_stats(num_robots: int, window: int = EPISODE_WINDOW) -> EpisodeStats:
    return EpisodeStats(
        returns=jnp.zeros((num_robots, window), jnp.float32),
        lengths=jnp.zeros((num_robots, window), jnp.float32),
        count=jnp.zeros((num_robots,), jnp.int32),
    )


def update_episode_stats(stats: EpisodeStats, robot_ids, returns, lengths, done) -> EpisodeStats:
    """Write the completed episodes (any shape, read where `done`) into each robot's ring
    buffer in (step, env) order: of a robot's n new episodes only the last W are written, so
    the scatter positions are distinct."""
    num_robots, window = stats.returns.shape
    order, segment, rank, real = rank_by_robot(robot_ids, done, num_robots)
    returns = returns.reshape(-1)[order].astype(jnp.float32)
    lengths = lengths.reshape(-1)[order].astype(jnp.float32)
    new = jax.ops.segment_sum(real.astype(jnp.int32), segment, num_segments=num_robots + 1)[:num_robots]
    new_of = jnp.append(new, 0)[segment]
    count_of = jnp.append(stats.count, 0)[segment]
    write = real & (rank >= new_of - window)
    slot = (count_of + rank) % window
    row = jnp.where(write, segment, num_robots)  # out of bounds -> dropped
    return EpisodeStats(
        returns=stats.returns.at[row, slot].set(returns, mode="drop"),
        lengths=stats.lengths.at[row, slot].set(lengths, mode="drop"),
        count=stats.count + new,
    )


def window_means(stats: EpisodeStats):
    """(K,) mean return and length over each robot's window; NaN for robots without episodes."""
    window = stats.returns.shape[1]
    filled = jnp.minimum(stats.count, window)
    valid = jnp.arange(window)[None, :] < filled[:, None]
    denom = jnp.where(filled > 0, filled, 1).astype(jnp.float32)
    mean = lambda x: jnp.where(filled > 0, jnp.sum(jnp.where(valid, x, 0.0), 1) / denom, jnp.nan)
    return mean(stats.returns), mean(stats.lengths)


# --------------------------------------------------------------------------------------------
# Carry, rollout, iteration
# --------------------------------------------------------------------------------------------


@struct.dataclass
class TrainCarry:
    """Everything one training iteration reads and writes (and a checkpoint holds)."""

    train: TrainState
    env: Any  # the env's EnvState
    obs_stats: RunningStats
    reward_scaler: RewardScaler
    balance: BalanceState
    episodes: EpisodeStats
    key: jax.Array


def _hfield(model_cfg, obs):
    return obs.hfield if model_cfg.uses_hfield else None


def init_carry(cfg: Config, env, model: ActorCritic, optimizer, key, axis_name=None) -> TrainCarry:
    """Parameters, optimiser, first env reset (robots drawn uniformly) and the statistics, which
    also see the initial reset observation (as the original's do). Pure; jit it.

    Data parallel (`axis_name`; `env` holds this shard's N / D envs): the parameters come from
    the same key on every shard; the env and the carry's key are folded with the shard index,
    so each shard's envs and rollout draws are its own; the statistics see all shards' resets."""
    param_key, env_key, key = jax.random.split(key, 3)
    if axis_name is not None:
        shard = jax.lax.axis_index(axis_name)
        env_key, key = jax.random.fold_in(env_key, shard), jax.random.fold_in(key, shard)
    balance = init_balance_state(env.num_robots)
    env_state = env.reset(env_key, balance.probs)
    obs_stats = update_obs_stats(
        init_obs_stats(model.cfg),
        env_state.obs.tokens,
        env_state.obs.obs_padding_mask,
        cfg.fidelity.obs_norm_ignores_padding,
        axis_name,
    )
    return TrainCarry(
        train=init_train_state(model, optimizer, param_key),
        env=env_state,
        obs_stats=obs_stats,
        reward_scaler=init_reward_scaler(env.num_envs),
        balance=balance,
        episodes=init_episode_stats(env.num_robots),
        key=key,
    )


def collect_rollout(cfg: Config, env, policy: PolicyFns, carry: TrainCarry, axis_name=None):
    """T steps over N envs with auto-reset. Returns (carry, rollout with raw rewards, episodes)
    where episodes = dict of (T, N) arrays robot, ret, length, done, terminated, and counters
    (the iteration's count of each boolean info entry of the env). With `axis_name` the envs
    are this shard's and every step's observation statistics merge all shards' observations
    (one small all-reduce per step), so the normaliser stays the same on every shard."""
    ppo, fidelity, mcfg = cfg.ppo, cfg.fidelity, cfg.model
    params = carry.train.params
    robot_probs = carry.balance.probs
    norm = lambda s, x: normalize(s, x, ppo.obs_clip, ppo.norm_eps)

    def step_fn(c, _):
        env_state, obs_stats, key = c
        key, act_key, value_key = jax.random.split(key, 3)
        obs = env_state.obs
        tokens = norm(obs_stats, obs.tokens)
        with jax.named_scope("policy"):
            out = policy.act(params, tokens, obs.obs_padding_mask, obs.act_padding_mask, _hfield(mcfg, obs), act_key,
                             structure=RobotStructure.of(obs))
        with jax.named_scope("env"):
            env_state = env.step(env_state, out.actions, robot_probs)
        if fidelity.bootstrap_time_limit:
            final = env_state.final_obs
            truncation_values = policy.value(
                params, norm(obs_stats, final.tokens), final.obs_padding_mask, _hfield(mcfg, final), value_key,
                structure=RobotStructure.of(final),
            )
        else:
            truncation_values = None
        nxt = env_state.obs
        obs_stats = update_obs_stats(
            obs_stats, nxt.tokens, nxt.obs_padding_mask, fidelity.obs_norm_ignores_padding, axis_name
        )
        info = env_state.info
        counters = {
            name: jnp.sum(v.astype(jnp.int32))
            for name, v in info.items()
            if name not in EPISODE_KEYS and jnp.asarray(v).dtype == jnp.bool_
        }
        transition = dict(
            tokens=tokens,
            obs_padding_mask=obs.obs_padding_mask,
            act_padding_mask=obs.act_padding_mask,
            hfield=_hfield(mcfg, obs),
            actions=out.actions,
            log_probs=out.log_probs,
            values=out.values,
            rewards=env_state.reward,
            terminated=env_state.terminated,
            truncated=env_state.truncated,
            truncation_values=truncation_values,
            dropout_keys=out.dropout_keys,
            structure=RobotStructure.of(obs),
            episode_robot=info["episode_robot"],
            episode_return=info["episode_return"],
            episode_length=info["episode_length"],
            # a spread-phase first episode cut at its shortened limit is not a complete episode
            phase_cut=info.get("phase_cut", jnp.zeros_like(env_state.truncated)),
            counters=counters,
        )
        return (env_state, obs_stats, key), transition

    key, last_key, loop_key = jax.random.split(carry.key, 3)
    (env_state, obs_stats, _), tr = jax.lax.scan(
        step_fn, (carry.env, carry.obs_stats, loop_key), None, length=ppo.rollout_steps
    )
    last = env_state.obs
    last_values = policy.value(params, norm(obs_stats, last.tokens), last.obs_padding_mask, _hfield(mcfg, last), last_key,
                               structure=RobotStructure.of(last))
    rollout = Rollout(
        tokens=tr["tokens"],
        obs_padding_mask=tr["obs_padding_mask"],
        act_padding_mask=tr["act_padding_mask"],
        hfield=tr["hfield"],
        actions=tr["actions"],
        log_probs=tr["log_probs"],
        values=tr["values"],
        rewards=tr["rewards"],
        terminated=tr["terminated"],
        truncated=tr["truncated"],
        truncation_values=tr["truncation_values"],
        last_values=last_values,
        dropout_keys=tr["dropout_keys"],
        structure=tr["structure"],
    )
    episodes = dict(
        robot=tr["episode_robot"],
        ret=tr["episode_return"],
        length=tr["episode_length"],
        done=(tr["terminated"] | tr["truncated"]) & ~tr["phase_cut"],
        terminated=tr["terminated"],
        counters={name: jnp.sum(v) for name, v in tr["counters"].items()},
    )
    return carry.replace(env=env_state, obs_stats=obs_stats, key=key), rollout, episodes


def _masked_mean(x, mask):
    n = jnp.sum(mask)
    return jnp.where(n > 0, jnp.sum(jnp.where(mask, x, 0.0)) / jnp.maximum(n, 1), jnp.nan)


def episode_metrics(episodes, stats: EpisodeStats):
    done = episodes["done"]
    ret = episodes["ret"].astype(jnp.float32)
    robot_return, robot_length = window_means(stats)
    return dict(
        # The reference's training figure: per robot the mean raw return of its last 10
        # completed episodes, averaged over ALL robots; undefined (NaN) until every robot has
        # completed an episode, so it is never a mean over an easier subset.
        reference_mean_return=jnp.where(jnp.all(stats.count > 0), jnp.mean(robot_return), jnp.nan),
        # The same over the robots that have episodes so far (defined from the first episode).
        mean_return=jnp.nanmean(robot_return),
        median_return=jnp.nanmedian(robot_return),
        mean_episode_length=jnp.nanmean(robot_length),
        # The episodes that finished in this iteration.
        episodes=jnp.sum(done).astype(jnp.int32),
        episode_return_mean=_masked_mean(ret, done),
        episode_return_median=jnp.nanmedian(jnp.where(done, ret, jnp.nan)),
        episode_length_mean=_masked_mean(episodes["length"].astype(jnp.float32), done),
        terminated_fraction=_masked_mean(episodes["terminated"].astype(jnp.float32), done),
        robots_with_episodes=jnp.sum(stats.count > 0).astype(jnp.int32),
        robot_return=robot_return,
        robot_length=robot_length,
        robot_episodes=stats.count,
        **{f"info_{name}": count for name, count in episodes["counters"].items()},
    )


def make_iteration(cfg: Config, env, model: ActorCritic, axis_name=None, num_shards: int = 1):
    """Returns (optimizer, policy, init, iteration): init(key) -> TrainCarry and
    iteration(carry) -> (carry, metrics), both pure; jit them. Metrics are device scalars plus
    (K,) arrays robot_probs / robot_return / robot_length / robot_episodes.

    With `axis_name` these are the per-shard functions of data-parallel training over
    `num_shards` shards (`mmjax.parallel` maps them over devices): `env` holds one shard's
    N / D envs, the episodes of all shards are gathered in global env order before the
    balancing and episode statistics, and every metric is the run's (all envs), the same on
    every shard."""
    optimizer = make_optimizer(cfg.ppo, trainable_fn(cfg.finetune))
    policy = make_policy_fns(model)
    update = make_update_fn(model, optimizer, cfg.ppo, cfg.fidelity, axis_name, num_shards)

    def init(key):
        return init_carry(cfg, env, model, optimizer, key, axis_name)

    def iteration(carry: TrainCarry):
        # The named scopes label the two phases in profiles (experiments/profile_trace.py).
        with jax.named_scope("rollout"):
            carry, rollout, episodes = collect_rollout(cfg, env, policy, carry, axis_name)
        if axis_name is not None:
            counters = jax.lax.psum(episodes.pop("counters"), axis_name)
            episodes = dict(gather_shards(episodes, axis_name, axis=1), counters=counters)
        with jax.named_scope("update"):
            train, scaler, balance, key, metrics = learn_from_rollout(
                cfg, update, carry.train, carry.reward_scaler, carry.balance, rollout,
                episodes["robot"], episodes["length"], episodes["done"], carry.key, env.episode_length, axis_name,
            )
        raw_reward = metrics.pop("raw_reward")
        stats = update_episode_stats(
            carry.episodes, episodes["robot"], episodes["ret"], episodes["length"], episodes["done"]
        )
        metrics = dict(
            metrics,
            **episode_metrics(episodes, stats),
            step_reward_mean=raw_reward,
            robot_probs=balance.probs,
        )
        carry = carry.replace(train=train, reward_scaler=scaler, balance=balance, episodes=stats, key=key)
        return carry, metrics

    return optimizer, policy, init, iteration


# --------------------------------------------------------------------------------------------
# Whole episodes of a policy (evaluation during training and `mmjax.eval`)
# --------------------------------------------------------------------------------------------


def make_episode_fn(act, env):
    """run(params, obs_stats, robot_idx (N,), key) -> (returns, lengths, done), each (N,): reset
    env i on robot robot_idx[i], step all envs for the env's episode length in one lax.scan, and
    keep each env's first episode (whatever the auto-reset after it draws never counts), so every
    episode runs to its fall or to the full time limit. ``act(params, obs_stats, obs, key) ->
    actions`` reads the statistics without updating them; rewards are the env's raw rewards.
    Pure; jit it."""
    steps = env.episode_length
    probs = jnp.full((env.num_robots,), 1.0 / env.num_robots)

    def run(params, obs_stats, robot_idx, key):
        reset_key, loop_key = jax.random.split(key)
        state = env.reset(reset_key, probs, robot_idx=robot_idx)
        zeros = jnp.zeros((env.num_envs,), jnp.float32)

        def step(carry, k):
            state, done, ret, length = carry
            actions = act(params, obs_stats, state.obs, k)
            state = env.step(state, actions, probs)
            now = (state.terminated | state.truncated) & ~done
            ret = jnp.where(now, state.info["episode_return"], ret)
            length = jnp.where(now, state.info["episode_length"].astype(jnp.float32), length)
            return (state, done | now, ret, length), None

        init = (state, jnp.zeros((env.num_envs,), bool), zeros, zeros)
        (_, done, ret, length), _ = jax.lax.scan(step, init, jax.random.split(loop_key, steps))
        return ret, length, done

    return run
