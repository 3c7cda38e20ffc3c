"""Data-parallel training over several devices (one host or many) with JAX's own sharding.

`make_parallel_iteration` maps the trainer's per-shard iteration (`mmjax.rollout.make_iteration`
with an axis name) over D shards: with a `jax.sharding.Mesh` of D devices through
`jax.shard_map` (one shard per device, inside the same single jit per iteration), or without a
mesh through `jax.vmap(axis_name=...)` on one device, which runs the very same program, so a
D-device run can be reproduced (to float rounding) on one device. What a shard does:

* Envs: the run's N envs are split into D blocks of N / D, each stepped by its own device with
  its own PRNG stream (the env key and the carry key are folded with the shard index; the
  parameters are initialised from the same key everywhere).
* Observation normaliser: every step's batch statistics are combined over all shards (counts,
  means, M2 summed: Chan's parallel formula, `ppo.combine_moments`), so the normaliser is that
  of all N envs and identical on every device. The reward scaler keeps each env's running
  return on its shard and combines the variance of the returns over all shards, like one
  VecNormalize over all envs.
* PPO: GAE per env (local); advantages standardised with the global mean and std; every
  shard permutes its own T*N/D samples with its own key, and minibatch j is the union of the
  shards' j-th blocks of minibatch_size / D samples; gradients, losses and the approx-KL (the
  early stop) are averaged with `pmean` before the clipped Adam step, so all shards apply the
  same step and the parameters stay identical (`ppo.make_update_fn`).
* Balancing and logging: the (T, N) episode arrays are gathered in global env order, so the
  per-robot episode-length EMA, the robot probabilities every shard's auto-reset draws from and
  the per-robot episode windows are the same on every shard, and equal those of one device
  that saw the same episodes.

Semantics: D = 1 is the single-device trainer, unchanged. A D-device run is exactly the
D-shard program; it differs from a 1-device run of the same N envs only in which PRNG stream
each env sees and in how minibatches are drawn (within shards), i.e. it is a different sample
of the same algorithm. `make_parallel_iteration(..., mesh=None)` is its 1-device equivalent.

Layout of the carry (a `TrainCarry` of global arrays): the per-shard parts (the env state, the
reward scaler's per-env returns, the PRNG key) get a leading axis of size D sharded over the
mesh axis ``data`` (P('data')); everything else (parameters, optimiser state, normaliser,
balancing, episode windows) is replicated (P()) and has the single-device shapes, so a
checkpoint's parameters and normaliser read the same whatever D was (`mmjax.policy`).
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec as P

from mmjax.config import Config
from mmjax.model import ActorCritic
from mmjax.ppo import RewardScaler
from mmjax.rollout import TrainCarry, make_iteration

AXIS = "data"


def carry_layout(per_shard, replicated) -> TrainCarry:
    """A prefix tree of `TrainCarry` with `per_shard` at the parts each shard owns and
    `replicated` at the rest (PartitionSpecs for shard_map, axes for vmap, bools)."""
    return TrainCarry(
        train=replicated,
        env=per_shard,
        obs_stats=replicated,
        reward_scaler=RewardScaler(returns=per_shard, stats=replicated),
        balance=replicated,
        episodes=replicated,
        key=per_shard,
    )


def resolve_devices(requested: int) -> int:
    """The number of devices a run uses: `requested`, or all of them for 0 (after
    `jax.distributed.initialize`, all devices of all processes)."""
    return jax.device_count() if requested <= 0 else requested


def make_mesh(num_devices: int) -> Mesh:
    """A 1-D mesh (axis ``data``) over the first `num_devices` devices (of all processes)."""
    devices = jax.devices()
    if num_devices > len(devices):
        raise ValueError(f"{num_devices} devices asked for, {len(devices)} present")
    # Auto axis type spelled out: jit reshards inputs to the shard_map's specs (a default that
    # `jax.make_mesh` no longer has).
    return Mesh(np.array(devices[:num_devices]), (AXIS,), axis_types=(AxisType.Auto,))


def _map_shards(tree, layout, fn):
    """fn applied to every leaf of the per-shard parts of a carry-shaped tree."""
    return jax.tree_util.tree_map(lambda own, sub: jax.tree_util.tree_map(fn, sub) if own else sub,
                                  layout, tree)


def make_parallel_iteration(cfg: Config, env, model: ActorCritic, num_shards: int, mesh: Mesh | None = None):
    """Returns (optimizer, policy, init, iteration) like `make_iteration`, over `num_shards`
    shards: init(key) -> TrainCarry in the layout above, iteration(carry) -> (carry, metrics)
    with replicated metrics; pure, jit them. `env` holds one shard's N / D envs. `mesh` (D
    devices, axis ``data``): one shard per device via `jax.shard_map`; None: all shards on the
    default device via `jax.vmap` (the same program, for tests and reference runs)."""
    optimizer, policy, shard_init, shard_iteration = make_iteration(cfg, env, model, AXIS, num_shards)
    own = carry_layout(True, False)
    if mesh is None:
        axes = carry_layout(0, None)
        init = jax.vmap(shard_init, in_axes=None, out_axes=axes, axis_name=AXIS, axis_size=num_shards)
        iteration = jax.vmap(shard_iteration, in_axes=(axes,), out_axes=(axes, None), axis_name=AXIS)
        return optimizer, policy, init, iteration

    if mesh.devices.size != num_shards:
        raise ValueError(f"a mesh of {mesh.devices.size} devices for {num_shards} shards")
    specs = carry_layout(P(AXIS), P())
    # Inside shard_map each device sees a (1, ...) block of the per-shard parts.
    squeeze = lambda c: _map_shards(c, own, lambda x: x[0])  # noqa: E731
    expand = lambda c: _map_shards(c, own, lambda x: x[None])  # noqa: E731

    # check_vma=False: the env and MJX build scan carries from constants, which the replication
    # type system would reject; the replicated parts are replicated by construction (they are
    # computed from pmean/psum/all_gather results only), which the tests check on devices.
    shard_map = lambda f, i, o: jax.shard_map(f, mesh=mesh, in_specs=i, out_specs=o, check_vma=False)  # noqa: E731
    init = shard_map(lambda key: expand(shard_init(key)), P(), specs)

    def step(carry):
        carry, metrics = shard_iteration(squeeze(carry))
        return expand(carry), metrics

    iteration = shard_map(step, (specs,), (specs, P()))
    return optimizer, policy, init, iteration


def carry_shardings(carry: TrainCarry, mesh: Mesh):
    """NamedShardings of the layout for every leaf of `carry`."""
    sharded, replicated = NamedSharding(mesh, P(AXIS)), NamedSharding(mesh, P())
    return jax.tree_util.tree_map(
        lambda own, sub: jax.tree_util.tree_map(lambda _: sharded if own else replicated, sub),
        carry_layout(True, False), carry)


def jit_iteration(iteration, carry: TrainCarry, mesh: Mesh):
    """`jax.jit` of a mesh `iteration` with the layout's shardings pinned on its input and
    output carry, so the carry it returns is accepted by its next call. (Left to propagation,
    zero-size leaves, e.g. the (D, N/D, 0) heightmap of flat terrain, come out replicated and
    a compiled iteration refuses them as the next input.)"""
    shardings = carry_shardings(carry, mesh)
    return jax.jit(iteration, in_shardings=(shardings,), out_shardings=(shardings, NamedSharding(mesh, P())))


def place(carry: TrainCarry, mesh: Mesh) -> TrainCarry:
    """The carry moved onto the mesh in the layout (after a restore or a fine-tuning start
    that built some leaves on one device), so the compiled iteration accepts it."""
    return jax.device_put(carry, carry_shardings(carry, mesh))


def shard_env_config(env_cfg, num_shards: int):
    """The EnvConfig of one of `num_shards` shards (each steps N / D envs): an explicit per-step
    terrain budget (max_terrain_resets) divided among the shards (rounded up). The default
    budget is then each shard's own, min(N/D, max(8, N/D // 16)): the run's N // 16 for
    N/D >= 128, more below."""
    budget = env_cfg.max_terrain_resets
    if budget is None or num_shards == 1:
        return env_cfg
    return dataclasses.replace(env_cfg, max_terrain_resets=-(-budget // num_shards))
