"""Checkpoints of the whole training state (`mmjax.rollout.TrainCarry`) with Orbax.

A checkpoint holds everything the next iteration reads: parameters, optimiser state, the
observation normaliser, the reward scaler (with each env's running return), the balancing state,
the per-robot episode windows, the env state (so episodes are not cut at a resume) and the PRNG
key, plus a small JSON record (iteration, env steps, wall time). Restoring it and running the
same compiled iteration continues the run exactly.

A data-parallel run's carry is saved as the global arrays it is (Orbax writes each shard
once; in a multi-process run every process takes part in the save and restore) and restored
onto the same sharded layout. Saves are Orbax's: asynchronous (training goes on while the files are written) and atomic (a
checkpoint is written to a temporary folder and renamed when complete, so a kill at any moment,
during a save included, leaves the last complete checkpoint as the latest one; unfinished
temporary folders are ignored on restore and cleaned up). The last `keep` checkpoints are kept.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

# Orbax logs every save at INFO/WARNING through absl; keep the trainer's output readable.
logging.getLogger("absl").setLevel(logging.ERROR)


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _path_parts(path) -> list[str]:
    return [jax.tree_util.keystr((p,), simple=True, separator="") for p in path]


def to_saveable(tree) -> dict:
    """The tree as nested dicts of plain arrays keyed by its field names (e.g.
    train/params/..., env/obs/tokens), which Orbax stores whatever the pytree node types are.
    Typed PRNG keys become their raw uint32 data; empty arrays (e.g. a (N, 0) heightmap),
    which Orbax refuses, are left out and rebuilt from the template on restore."""
    out: dict = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        if _is_key(leaf):
            leaf = jax.random.key_data(leaf)
        if np.size(leaf) == 0:
            continue
        node = out
        parts = _path_parts(path)
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = leaf
    return out


def from_saveable(saved: dict, template):
    """Inverse of `to_saveable`: the leaves of `saved` put back into the structure of
    `template` (which tells which leaves are keys, of which implementation, and which are empty).
    Leaves go onto the template's sharding (e.g. a data-parallel carry's, `mmjax.parallel`)."""
    leaves_with_paths, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = []
    for path, t in leaves_with_paths:
        if np.size(t) == 0:
            empty = jnp.zeros(t.shape, t.dtype)
            leaves.append(jax.device_put(empty, t.sharding) if isinstance(t, jax.Array) else empty)
            continue
        node = saved
        for part in _path_parts(path):
            node = node[part]
        r = jnp.asarray(node)
        if _is_key(t):
            r = jax.random.wrap_key_data(r, impl=jax.random.key_impl(t))
        else:
            r = r.astype(t.dtype)
        leaves.append(r)
    return jax.tree_util.tree_unflatten(treedef, leaves)


class Checkpointer:
    """`save(step, carry, meta)` / `restore(template) -> (carry, meta)` over a folder of
    Orbax checkpoints, one per saved iteration count."""

    def __init__(self, directory: str | Path, keep: int = 3, async_save: bool = True):
        self.directory = Path(directory).absolute()
        options = ocp.CheckpointManagerOptions(
            max_to_keep=keep,
            create=True,
            enable_async_checkpointing=async_save,
        )
        self.manager = ocp.CheckpointManager(self.directory, options=options)

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def all_steps(self) -> list[int]:
        return list(self.manager.all_steps())

    def save(self, step: int, carry, meta: dict[str, Any]) -> None:
        self.manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(to_saveable(carry)),
                meta=ocp.args.JsonSave(meta),
            ),
        )

    def restore(self, template, step: int | None = None):
        """Restores `step` (default: the latest complete one) into the structure, shapes and
        shardings of `template` (a freshly initialised carry)."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no complete checkpoint in {self.directory}")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, to_saveable(template))
        restored = self.manager.restore(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(abstract),
                meta=ocp.args.JsonRestore(),
            ),
        )
        return from_saveable(restored.state, template), dict(restored.meta)

    def wait(self) -> None:
        self.manager.wait_until_finished()

    def close(self) -> None:
        self.manager.wait_until_finished()
        self.manager.close()


# --------------------------------------------------------------------------------------------
# Reading parts of a checkpoint without a template (evaluation, fine-tuning)
# --------------------------------------------------------------------------------------------


def complete_steps(directory: str | Path) -> list[int]:
    """The saved iteration counts of a checkpoint folder, ascending. Orbax writes a checkpoint
    to a temporary folder and renames it to its step number when complete, so a folder named by
    a number is a complete checkpoint (unfinished ``N.orbax-checkpoint-tmp`` ones are skipped)."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    return sorted(int(p.name) for p in directory.iterdir() if p.is_dir() and p.name.isdigit())


def restore_subtrees(directory: str | Path, step: int, subtrees: list[str]) -> tuple[dict, dict]:
    """Only the named subtrees ("train/params", "obs_stats", ...) of checkpoint `step`, as the
    nested dicts of `to_saveable` (plain arrays on the default device), plus the checkpoint's
    JSON record.

    Needs no template: shapes and dtypes come from the checkpoint's own metadata, so a policy
    can be read by code that never builds the training run's env (another robot folder, another
    number of envs); the rest of the TrainCarry (env state, optimiser, ...) is not read."""
    path = Path(directory).absolute() / str(step)
    if not (path / "state").is_dir():
        raise FileNotFoundError(f"no checkpoint {step} in {directory}")
    checkpointer = ocp.PyTreeCheckpointer()
    tree = checkpointer.metadata(path / "state")
    tree = getattr(tree, "item_metadata", tree)
    tree = getattr(tree, "tree", tree)
    wanted: dict = {}
    for name in subtrees:
        src, dst = tree, wanted
        parts = name.split("/")
        for i, part in enumerate(parts):
            if part not in src:
                raise KeyError(f"checkpoint {path} has no {'/'.join(parts[: i + 1])}")
            src = src[part]
            dst = dst.setdefault(part, {}) if i < len(parts) - 1 else dst
        dst[parts[-1]] = src
    sharding = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    abstract = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=sharding), wanted)
    restored = checkpointer.restore(
        path / "state",
        args=ocp.args.PyTreeRestore(
            item=abstract,
            restore_args=ocp.checkpoint_utils.construct_restore_args(abstract),
            partial_restore=True,
        ),
    )
    return restored, checkpoint_meta(directory, step)


def checkpoint_meta(directory: str | Path, step: int) -> dict:
    """The JSON record saved with checkpoint `step` (iteration, env steps, wall time; an
    exported policy's says ``policy_only``); {} when it has none."""
    meta_file = Path(directory) / str(step) / "meta" / "metadata"
    return json.loads(meta_file.read_text()) if meta_file.exists() else {}
