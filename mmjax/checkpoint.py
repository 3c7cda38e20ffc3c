"""Checkpoints of the whole training state (`mmjax.rollout.TrainCarry`) with Orbax.

A checkpoint holds everything the next iteration reads: parameters, optimiser state, the
observation normaliser, the reward scaler (with each env's running return), the balancing state,
the per-robot episode windows, the env state (so episodes are not cut at a resume) and the PRNG
key, plus a small JSON record (iteration, env steps, wall time). Restoring it and running the
same compiled iteration continues the run exactly. Of the MJX physics state it keeps what the
next step reads (`mmjax.envs.core.CHECKPOINTED_DATA`: the integration state and the kinematics
the env's step reads of the previous state); the contacts, constraint rows, mass matrix and the
rest, which that step recomputes first, are left out and taken from the fresh carry on restore
(on MJX's JAX backend; Warp's data is stored whole), which makes a trained default run's
checkpoint a third smaller.

`pack` and `unpack` (``python -m mmjax.checkpoint pack RUN DEST``) move a run folder with its
last checkpoint as pieces of a bounded size, for transfers that limit a file's size.

A data-parallel run's carry is saved as the global arrays it is (Orbax writes each shard
once; in a multi-process run every process takes part in the save and restore) and restored
onto the same sharded layout. Saves are Orbax's: asynchronous (training goes on while the files are written) and atomic (a
checkpoint is written to a temporary folder and renamed when complete, so a kill at any moment,
during a save included, leaves the last complete checkpoint as the latest one; unfinished
temporary folders are ignored on restore and cleaned up). The last `keep` checkpoints are kept.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import logging
import os
import shutil
import tarfile
import tempfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from mujoco import mjx

from mmjax.envs.core import CHECKPOINTED_DATA
from mmjax.errors import UserError, reports_user_errors
from mmjax.files import write_json

# Orbax logs every save at INFO/WARNING through absl; keep the trainer's output readable.
logging.getLogger("absl").setLevel(logging.ERROR)


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _path_parts(path) -> list[str]:
    return [jax.tree_util.keystr((p,), simple=True, separator="") for p in path]


def _leaves(tree) -> list[tuple[list[str], Any, bool]]:
    """(path parts, leaf, recomputed) of every leaf of ``tree``, in the order of
    ``jax.tree.leaves``. ``recomputed``: a field of a JAX-backend ``mjx.Data`` that the next env
    step recomputes before reading it (not in `CHECKPOINTED_DATA`). Warp's data is kept whole: its
    buffers are not split into the integration state and the rest here."""
    out = []
    is_data = lambda n: isinstance(n, mjx.Data)  # noqa: E731
    for path, node in jax.tree_util.tree_flatten_with_path(tree, is_leaf=is_data)[0]:
        if not is_data(node):
            out.append((_path_parts(path), node, False))
            continue
        lean = node.impl.value == "jax"
        for sub, leaf in jax.tree_util.tree_flatten_with_path(node)[0]:
            parts = _path_parts(sub)
            out.append((_path_parts(path) + parts, leaf, lean and parts[0] not in CHECKPOINTED_DATA))
    return out


def to_saveable(tree, lean: bool = True) -> dict:
    """What a checkpoint stores of ``tree``: nested dicts of plain arrays keyed by its field
    names (e.g. train/params/..., env/obs/tokens), which Orbax stores whatever the pytree node
    types are. Typed PRNG keys become their raw uint32 data; empty arrays (e.g. a (N, 0)
    heightmap), which Orbax refuses, are left out, and (``lean``) so are the physics fields the
    next step recomputes (`_leaves`: of the MJX data, only the integration state and what the
    env's step reads of it are kept). Both are rebuilt from the template on restore."""
    out: dict = {}
    for parts, leaf, recomputed in _leaves(tree):
        if (lean and recomputed) or np.size(leaf) == 0:
            continue
        if _is_key(leaf):
            leaf = jax.random.key_data(leaf)
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = leaf
    return out


def from_saveable(saved: dict, template):
    """Inverse of `to_saveable`: the leaves of ``saved`` put back into the structure of
    ``template`` (which tells which leaves are keys, of which implementation, and which are empty).
    Leaves go onto the template's sharding (e.g. a data-parallel carry's, `mmjax.parallel`). A
    recomputed physics field is the template's unless ``saved`` has it (checkpoints written before
    they were left out hold every field)."""
    leaves = []
    for parts, t, recomputed in _leaves(template):
        if np.size(t) == 0:
            empty = jnp.zeros(t.shape, t.dtype)
            leaves.append(jax.device_put(empty, t.sharding) if isinstance(t, jax.Array) else empty)
            continue
        node = saved
        for part in parts:
            node = node.get(part) if isinstance(node, dict) else None
        if node is None:
            if not recomputed:
                raise KeyError(f"the checkpoint has no {'/'.join(parts)}")
            leaves.append(t)
            continue
        r = jnp.asarray(node)
        if _is_key(t):
            r = jax.random.wrap_key_data(r, impl=jax.random.key_impl(t))
        else:
            r = r.astype(t.dtype)
        leaves.append(r)
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template), leaves)


def _stored_tree(state_dir: Path) -> dict:
    """The nested dict of array metadata (shape, dtype) that an Orbax state folder holds."""
    tree = ocp.PyTreeCheckpointer().metadata(state_dir)
    tree = getattr(tree, "item_metadata", tree)
    return getattr(tree, "tree", tree)


def _only(tree: dict, stored: dict) -> dict:
    """``tree`` without the leaves ``stored`` lacks."""
    out = {}
    for k, v in tree.items():
        if k in stored:
            out[k] = _only(v, stored[k]) if isinstance(v, dict) else v
    return out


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
        stored = _stored_tree(self.directory / str(step) / "state")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _only(to_saveable(template, lean=False), stored))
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
    tree = _stored_tree(path / "state")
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


# --------------------------------------------------------------------------------------------
# Moving a run between machines: its files and last checkpoint in pieces of a bounded size
# --------------------------------------------------------------------------------------------

MANIFEST = "manifest.json"
PIECE = "run.tgz."


class PackError(UserError):
    """A run folder that cannot be packed, or a pack that cannot be unpacked."""


class _Pieces(io.RawIOBase):
    """A write-only stream cut into files ``folder/run.tgz.000``, ``.001``, ... of at most
    ``size`` bytes, each hashed as it is written."""

    def __init__(self, folder: Path, size: int):
        self.folder, self.size, self.done = folder, size, []
        self.file, self.file_name, self.hash, self.written = None, "", None, 0

    def writable(self) -> bool:
        return True

    def _close_piece(self) -> None:
        if self.file is not None:
            self.file.close()
            self.done.append({"name": self.file_name, "bytes": self.written, "sha256": self.hash.hexdigest()})
            self.file = None

    def write(self, b) -> int:
        view, n = memoryview(b), len(b)
        while len(view):
            if self.file is None or self.written == self.size:
                self._close_piece()
                self.file_name = f"{PIECE}{len(self.done):03d}"
                self.file, self.hash, self.written = open(self.folder / self.file_name, "wb"), hashlib.sha256(), 0
            chunk = view[: self.size - self.written]
            self.file.write(chunk)
            self.hash.update(chunk)
            self.written += len(chunk)
            view = view[len(chunk):]
        return n

    def close(self) -> None:
        self._close_piece()
        super().close()


def pack(run_dir: str | Path, dest: str | Path, piece_mib: float = 15.0) -> dict:
    """Write the run folder ``run_dir`` with only its last complete checkpoint as a gzipped tar
    cut into pieces of at most ``piece_mib`` MiB in ``dest``, with ``manifest.json`` (pieces,
    sizes, SHA-256, the checkpoint's record). A pack already in ``dest`` is replaced, not added
    to. `unpack` makes the run folder again; ``--resume`` continues it exactly."""
    run = Path(run_dir)
    if not (run / "config.json").is_file():
        raise PackError(f"{run}: not a training output folder (no config.json)")
    steps = complete_steps(run / "checkpoints")
    if not steps:
        raise PackError(f"{run}: no complete checkpoint to pack")
    step = steps[-1]
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".pack-", dir=dest))
    try:
        pieces = _Pieces(tmp, int(piece_mib * 2**20))
        with tarfile.open(fileobj=pieces, mode="w|gz") as tar:
            for path in sorted(run.rglob("*")):
                rel = path.relative_to(run)
                if path.is_dir() or (rel.parts[0] == "checkpoints" and rel.parts[1:2] != (str(step),)):
                    continue
                tar.add(path, arcname=str(rel), recursive=False)
        pieces.close()
        manifest = {"checkpoint": step, "meta": checkpoint_meta(run / "checkpoints", step), "pieces": pieces.done,
                    "bytes": sum(p["bytes"] for p in pieces.done)}
        for old in [*dest.glob(PIECE + "*"), dest / MANIFEST]:
            old.unlink(missing_ok=True)
        for p in pieces.done:
            os.replace(tmp / p["name"], dest / p["name"])
        write_json(dest / MANIFEST, manifest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return manifest


def unpack(src: str | Path, run_dir: str | Path) -> dict:
    """The run folder of the pack in ``src`` (`pack`) written to ``run_dir``, which must not
    hold a run (checked before any piece is read); every piece is checked against its SHA-256
    before anything is written."""
    src, run = Path(src), Path(run_dir)
    if not (src / MANIFEST).is_file():
        raise PackError(f"{src}: no {MANIFEST} (not a packed run)")
    if (run / "config.json").exists():
        raise PackError(f"{run} already holds a run; unpack into a new folder")
    manifest = json.loads((src / MANIFEST).read_text())
    for p in manifest["pieces"]:
        path = src / p["name"]
        if not path.is_file() or path.stat().st_size != p["bytes"]:
            raise PackError(f"{path}: missing or of the wrong size (want {p['bytes']} bytes)")
        with open(path, "rb") as f:
            digest = hashlib.file_digest(f, "sha256").hexdigest()
        if digest != p["sha256"]:
            raise PackError(f"{path}: its SHA-256 is not the manifest's (a damaged or mixed pack)")
    run.mkdir(parents=True, exist_ok=True)
    stream = io.BufferedReader(_Concatenated([src / p["name"] for p in manifest["pieces"]]))
    with tarfile.open(fileobj=stream, mode="r|gz") as tar:
        tar.extractall(run, filter="data")
    return manifest


class _Concatenated(io.RawIOBase):
    """The files ``paths`` read one after the other as one stream."""

    def __init__(self, paths: list[Path]):
        self.paths, self.file = list(paths), None

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        while True:
            if self.file is None:
                if not self.paths:
                    return 0
                self.file = open(self.paths.pop(0), "rb")
            n = self.file.readinto(b)
            if n:
                return n
            self.file.close()
            self.file = None


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mmjax.checkpoint",
                                description="Move a training run between machines whose transfers take files of a "
                                            "bounded size: its files and last checkpoint, in pieces.")
    sub = p.add_subparsers(dest="command", required=True)
    a = sub.add_parser("pack", help="write RUN (its last checkpoint only) as pieces into DEST, replacing a pack there")
    a.add_argument("run")
    a.add_argument("dest")
    a.add_argument("--piece-mib", type=float, default=15.0, help="largest piece (MiB)")
    b = sub.add_parser("unpack", help="make the run folder of the pack in SRC at RUN (then --resume RUN)")
    b.add_argument("src")
    b.add_argument("run")
    args = p.parse_args(argv)
    if args.command == "pack":
        if args.piece_mib <= 0:
            raise PackError(f"--piece-mib must be positive, got {args.piece_mib}")
        m = pack(args.run, args.dest, args.piece_mib)
        print(f"packed {args.run} (checkpoint {m['checkpoint']}, {m['meta'].get('env_steps', '?')} env steps) -> "
              f"{args.dest}: {len(m['pieces'])} pieces, {m['bytes'] / 1e6:.1f} MB")
    else:
        m = unpack(args.src, args.run)
        print(f"unpacked {args.src} -> {args.run} (checkpoint {m['checkpoint']}); continue it with "
              f"python -m mmjax.train --resume {args.run}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
