"""Fine-tuning: start a training run from another run's checkpoint (``--init-from``).

    python -m mmjax.train --init-from runs/ft --task vt --robots DIR --out runs/ft2vt
    python -m mmjax.train --init-from runs/ft --finetune.trainable decoder hfield_encoder

What is transferred (`init_from_checkpoint`), as the original does: the parameters and,
by default, the observation normaliser; the optimiser (Adam moments, step count) and the
learning-rate schedule start fresh. Parameters are matched by name and shape, so a target model
may differ from the source in its task heads: moving from flat terrain to a terrain task adds a
heightmap encoder and changes the decoder's input width; those arrays keep their fresh
initialisation and are listed (`TransferReport`, also written to OUT/finetune.json).

Freezing (`FinetuneConfig.trainable` / `frozen`, substrings of parameter paths such as
``params/actor/layer_0/self_attn/in_proj/kernel``) becomes an `optax.multi_transform` in the
optimiser (`mmjax.ppo.make_optimizer`): frozen arrays get exactly zero updates. The default
trains everything (the original's default freezes everything).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp

from mmjax.config import FinetuneConfig, load_json
from mmjax.policy import read_checkpoint, resolve_checkpoint
from mmjax.ppo import update_obs_stats


def param_name(path) -> str:
    """A parameter's path as a string, e.g. params/actor/decoder_out/kernel."""
    return jax.tree_util.keystr(tuple(path), simple=True, separator="/")


def named_leaves(tree) -> dict[str, Any]:
    return {param_name(p): x for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]}


def is_trainable(name: str, cfg: FinetuneConfig) -> bool:
    chosen = not cfg.trainable or any(s in name for s in cfg.trainable)
    return chosen and not any(s in name for s in cfg.frozen)


def trainable_fn(cfg: FinetuneConfig) -> Callable[[Any], Any] | None:
    """params -> tree of bools for `make_optimizer`, or None when nothing is frozen."""
    if not cfg.freezes:
        return None

    def trainable(params):
        return jax.tree_util.tree_map_with_path(lambda p, _: is_trainable(param_name(p), cfg), params)

    return trainable


def freeze_problems(params, cfg: FinetuneConfig) -> list[str]:
    """Substrings that match no parameter (a typo would otherwise freeze or train silently),
    and the case of nothing left to train."""
    names = list(named_leaves(params))
    problems = [f"--finetune.{field} {s!r} matches no parameter"
                for field in ("trainable", "frozen") for s in getattr(cfg, field)
                if not any(s in n for n in names)]
    if cfg.freezes and not any(is_trainable(n, cfg) for n in names):
        problems.append("--finetune.trainable / --finetune.frozen leave no parameter to train")
    return problems


@dataclasses.dataclass(frozen=True)
class TransferReport:
    """Which target arrays came from the source and which kept their fresh initialisation."""

    source: str
    loaded: tuple[str, ...]
    fresh: tuple[str, ...]  # not in the source
    mismatched: tuple[tuple[str, tuple, tuple], ...]  # (name, source shape, target shape): fresh
    unused: tuple[str, ...]  # in the source only
    obs_stats: str  # "loaded", "fresh (...)"
    frozen: tuple[str, ...] = ()

    def lines(self) -> list[str]:
        out = [f"fine-tuning from {self.source}: {len(self.loaded)} parameter arrays loaded, "
               f"{len(self.fresh) + len(self.mismatched)} fresh; observation normaliser {self.obs_stats}"]
        if self.fresh:
            out.append("  fresh (not in the source): " + ", ".join(self.fresh))
        for name, a, b in self.mismatched:
            out.append(f"  fresh (source shape {a} != {b}): {name}")
        if self.unused:
            out.append("  source arrays not used: " + ", ".join(self.unused))
        if self.frozen:
            total = len(self.loaded) + len(self.fresh) + len(self.mismatched)
            listed = ", ".join(self.frozen[:8]) + (", ..." if len(self.frozen) > 8 else "")
            out.append(f"  frozen: {len(self.frozen)} of {total} arrays ({listed}; all in finetune.json)")
        return out

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["mismatched"] = [{"name": n, "source": list(a), "target": list(b)} for n, a, b in self.mismatched]
        return d


def transfer_params(target, source, source_name: str = "source"):
    """Target params with every array whose name and shape the source shares copied from it.
    Returns (params, TransferReport)."""
    src = named_leaves(source)
    loaded, fresh, mismatched = [], [], []

    def pick(path, x):
        name = param_name(path)
        s = src.get(name)
        if s is None:
            fresh.append(name)
            return x
        if tuple(s.shape) != tuple(x.shape):
            mismatched.append((name, tuple(s.shape), tuple(x.shape)))
            return x
        loaded.append(name)
        return jnp.asarray(s, x.dtype)

    params = jax.tree_util.tree_map_with_path(pick, target)
    tgt = named_leaves(target)
    unused = tuple(n for n in src if n not in tgt)
    report = TransferReport(source=source_name, loaded=tuple(loaded), fresh=tuple(fresh),
                            mismatched=tuple(mismatched), unused=unused, obs_stats="not transferred")
    return params, report


def init_from_checkpoint(cfg, carry, optimizer):
    """The trainer's fresh `TrainCarry` started from cfg.finetune.init_from:
    parameters transferred, optimiser state re-initialised for them, and (init_obs_stats) the
    source's observation statistics, merged with this run's initial reset observation as a
    fresh run's are. Returns (carry, TransferReport)."""
    ft = cfg.finetune
    _, src_params, src_stats, _, run, step = read_checkpoint(ft.init_from)
    params, report = transfer_params(carry.train.params, src_params, f"{run}@{step}")
    train = carry.train.replace(params=params, opt_state=optimizer.init(params))
    stats = carry.obs_stats
    if not ft.init_obs_stats:
        note = "fresh (--finetune.init-obs-stats False)"
    elif src_stats.mean.shape != stats.mean.shape:
        note = f"fresh (source shape {tuple(src_stats.mean.shape)} != {tuple(stats.mean.shape)})"
    else:
        obs = carry.env.obs
        stats = update_obs_stats(src_stats, obs.tokens, obs.obs_padding_mask, cfg.fidelity.obs_norm_ignores_padding)
        note = "loaded"
    frozen = ()
    if ft.freezes:
        frozen = tuple(n for n in named_leaves(params) if not is_trainable(n, ft))
    report = dataclasses.replace(report, obs_stats=note, frozen=frozen)
    return carry.replace(train=train, obs_stats=stats), report


def source_config(path: str | Path):
    """The Config of the run a --init-from path points into."""
    run, _ = resolve_checkpoint(path)
    return load_json(run / "config.json")
