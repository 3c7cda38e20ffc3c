"""DFS-order augmentation (the paper's "randomise the visiting order of nodes at the same
depth", an augmentation the paper describes; its code has only a partial version): each episode shows its robot's tokens in a random
depth-first order, the children of every limb visited in an order drawn at reset, and the
policy's actions are mapped back to the robot's own order before they reach the physics.

An order is a permutation `order` (L,) of token slots: augmented token j is the robot's token
`order[j]`. Every order drawn is a depth-first pre-order of the same tree (the torso stays token
0, every subtree stays contiguous, padding stays at the end), so the augmented observation is
one the robot could have had with its limbs declared in another order. Tokens, both padding
masks and the parent indices are permuted together (the reference's mirror augmentation leaves
the action mask unpermuted); `unpermute_actions` is the exact inverse of `permute_actions`,
so the log-probabilities the PPO update recomputes in augmented slot order are those of the
actions the env applied.

`DFSAugmentedEnv` wraps any env of the trainer's interface (`mmjax.envs.core.Env`,
`mmjax.envs.toy.ToyEnv`); the trainer applies it when `EnvConfig.dfs_augmentation` is set.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp


def subtree_sizes(limb_parent, real):
    """(…, L) number of real tokens in the subtree of every token (0 for padding), from parent
    indices (-1 = no parent); L rounds of pointer jumping, no assumption on the order."""
    length = limb_parent.shape[-1]
    node = jnp.broadcast_to(jnp.arange(length), limb_parent.shape)
    ancestor_or_self = jax.nn.one_hot(node, length, dtype=jnp.int32)  # [..., i, j]: j on i's root path
    for _ in range(length):
        node = jnp.where(node >= 0, jnp.take_along_axis(limb_parent, jnp.maximum(node, 0), axis=-1), -1)
        ancestor_or_self = ancestor_or_self | jax.nn.one_hot(node, length, dtype=jnp.int32)
    return jnp.sum(ancestor_or_self * real[..., :, None].astype(jnp.int32), axis=-2)


def random_dfs_order(key, limb_parent, obs_padding_mask):
    """A random depth-first order of one robot's tree, given in depth-first order with padding
    at the end (as the envs deliver it): (L,) int32 permutation, augmented slot j = token
    order[j]. Siblings are ranked by i.i.d. uniform keys; a token's new slot is its parent's
    + 1 + the sizes of the subtrees of its siblings ranked before it."""
    length = limb_parent.shape[-1]
    real = ~obs_padding_mask
    size = subtree_sizes(limb_parent, real)
    rank_key = jax.random.uniform(key, (length,))
    sibling = (limb_parent[:, None] == limb_parent[None, :]) & (limb_parent[:, None] >= 0)
    sibling &= real[:, None] & real[None, :] & ~jnp.eye(length, dtype=bool)
    before = sibling & (rank_key[None, :] < rank_key[:, None])  # [i, j]: sibling j goes first
    offset = jnp.sum(jnp.where(before, size[None, :], 0), axis=-1)
    has_parent = real & (limb_parent >= 0)
    position = jnp.where(real, 0, jnp.arange(length))  # padding keeps its slot at the end
    for _ in range(length):  # top-down: exact after (tree depth) rounds
        from_parent = position[jnp.maximum(limb_parent, 0)] + 1 + offset
        position = jnp.where(has_parent, from_parent, position)
    return jnp.argsort(position).astype(jnp.int32)


def inverse_order(order):
    """(…, L) inverse permutation: token i sits at augmented slot inverse[i]."""
    return jnp.argsort(order, axis=-1).astype(order.dtype)


def permute_tokens(x, order):
    """(…, L, …) per-token array in augmented order: out[j] = x[order[j]]."""
    idx = order.reshape(order.shape + (1,) * (x.ndim - order.ndim))
    return jnp.take_along_axis(x, idx, axis=order.ndim - 1)


def permute_actions(actions, order):
    """(…, 2L) token-major action slots (x, y per token) into augmented order."""
    pairs = actions.reshape(actions.shape[:-1] + (-1, 2))
    return permute_tokens(pairs, order).reshape(actions.shape)


def unpermute_actions(actions, order):
    """Inverse of `permute_actions`: augmented-order actions back to the robot's own slots.
    (A sibling reorder is in general not an involution: swapping a two-limb branch [1, 2] with
    a one-limb branch [3] gives order (0, 3, 1, 2), whose square is (0, 2, 3, 1); so the
    back-mapping applies the inverse permutation, not the order again.)"""
    return permute_actions(actions, inverse_order(order))


def permute_obs(obs, order):
    """An observation (any struct with tokens, obs_padding_mask, act_padding_mask, limb_parent)
    in augmented order; parents are renumbered to the new slots (-1 stays -1)."""
    position = inverse_order(order)
    parent = permute_tokens(obs.limb_parent, order)
    parent = jnp.where(parent >= 0, jnp.take_along_axis(position, jnp.maximum(parent, 0), axis=-1), -1)
    return obs.replace(
        tokens=permute_tokens(obs.tokens, order),
        obs_padding_mask=permute_tokens(obs.obs_padding_mask, order),
        act_padding_mask=permute_actions(obs.act_padding_mask, order),
        limb_parent=parent.astype(obs.limb_parent.dtype),
    )


def random_orders(key, obs):
    """One random depth-first order per env of a batched observation: (N, L)."""
    keys = jax.random.split(key, obs.obs_padding_mask.shape[0])
    return jax.vmap(random_dfs_order)(keys, obs.limb_parent, obs.obs_padding_mask)


@flax.struct.dataclass
class AugmentedEnvState:
    """The wrapped env's state plus each env's order for its current episode; `obs` and
    `final_obs` are in augmented order, everything else is the inner state's."""

    inner: Any
    order: jax.Array  # (N, L) the current episode's order of every env
    obs: Any  # inner.obs in `order`
    final_obs: Any  # inner.final_obs in the order of the episode that produced it
    key: jax.Array

    @property
    def reward(self):
        return self.inner.reward

    @property
    def terminated(self):
        return self.inner.terminated

    @property
    def truncated(self):
        return self.inner.truncated

    @property
    def robot_idx(self):
        return self.inner.robot_idx

    @property
    def step_count(self):
        return self.inner.step_count

    @property
    def info(self):
        return self.inner.info


class DFSAugmentedEnv:
    """`env` with DFS-order augmentation: a new random order per env at every (auto-)reset;
    actions given in augmented order. Other attributes are the wrapped env's."""

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):  # num_envs, num_robots, max_limbs, token_dim, hfield_dim, ...
        return getattr(self.env, name)

    def reset(self, key, robot_probs, **options) -> AugmentedEnvState:
        """The wrapped env's reset (with its `options`, e.g. `robot_idx` of `Env.reset`)."""
        key, inner_key, order_key = jax.random.split(key, 3)
        inner = self.env.reset(inner_key, robot_probs, **options)
        order = random_orders(order_key, inner.obs)
        obs = permute_obs(inner.obs, order)
        return AugmentedEnvState(inner=inner, order=order, obs=obs, final_obs=obs, key=key)

    def step(self, state: AugmentedEnvState, actions, robot_probs) -> AugmentedEnvState:
        inner = self.env.step(state.inner, unpermute_actions(actions, state.order), robot_probs)
        key, order_key = jax.random.split(state.key)
        done = inner.terminated | inner.truncated
        order = jnp.where(done[:, None], random_orders(order_key, inner.obs), state.order)
        return AugmentedEnvState(
            inner=inner,
            order=order,
            obs=permute_obs(inner.obs, order),
            final_obs=permute_obs(inner.final_obs, state.order),
            key=key,
        )
