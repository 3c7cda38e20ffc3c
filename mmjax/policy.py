"""A trained policy read back from a training run: ``load_policy(run_dir, step=None)``.

Evaluation, fine-tuning, analysis and videos need the actor's parameters and the observation
normaliser, not the whole training state; and they often run on other robots, another task or
another number of envs than the run was trained with. So a checkpoint is read without a
template: `mmjax.checkpoint.restore_subtrees` takes shapes from the checkpoint's own metadata
and reads only ``train/params`` and ``obs_stats``, and the model is rebuilt from the run's
``config.json``. The only thing a new robot folder must share with the run is the token layout
(``model.max_limbs`` tokens of ``model.token_dim`` features).

The policy acts exactly as in training (`mmjax.rollout.collect_rollout`): tokens normalised
with the (frozen) running statistics, clipped, the heightmap raw; deterministic = the mean
action with dropout off (the paper's evaluation; the original code only samples),
stochastic = a Gaussian sample with dropout as at rollout time.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import shutil
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp

from mmjax.checkpoint import Checkpointer, complete_steps, restore_subtrees
from mmjax.config import RUN_RECORD, Config, PPOConfig, load_json, read_record
from mmjax.errors import UserError, reports_user_errors
from mmjax.files import folder_bytes
from mmjax.model import ActorCritic, ModelSpec, RobotStructure, init_params
from mmjax.ppo import RunningStats, make_policy_fns, normalize


class PolicyError(UserError):
    """A path that is not a usable run or checkpoint; the message says why."""


def resolve_checkpoint(path: str | Path, step: int | None = None) -> tuple[Path, int]:
    """(run folder, checkpoint step) of a run folder (its latest checkpoint, or `step`), its
    ``checkpoints/`` folder, or one checkpoint ``RUN/checkpoints/STEP``."""
    p = Path(path)
    if (p / "config.json").is_file():
        run = p
    elif p.name == "checkpoints" and (p.parent / "config.json").is_file():
        run = p.parent
    elif p.name.isdigit() and p.parent.name == "checkpoints" and (p.parent.parent / "config.json").is_file():
        run = p.parent.parent
        if step is not None and step != int(p.name):
            raise PolicyError(f"{path} is checkpoint {p.name}, but step {step} was asked for")
        step = int(p.name)
    else:
        raise PolicyError(f"{path}: neither a training run folder (with config.json) nor a checkpoint "
                          "RUN/checkpoints/STEP")
    steps = complete_steps(run / "checkpoints")
    if not steps:
        raise PolicyError(f"{run}: no complete checkpoint in {run / 'checkpoints'}")
    if step is None:
        step = steps[-1]
    elif step not in steps:
        raise PolicyError(f"{run}: no checkpoint {step} (complete ones: {', '.join(map(str, steps))})")
    return run, step


def read_checkpoint(path: str | Path, step: int | None = None):
    """(config, params, obs_stats, meta, run folder, step) of a run or checkpoint; params is
    the Flax variable dict ({"params": ...}) as trained, obs_stats a `RunningStats`."""
    run, step = resolve_checkpoint(path, step)
    cfg = load_json(run / "config.json")
    saved, meta = restore_subtrees(run / "checkpoints", step, ["train/params", "obs_stats"])
    params = saved["train"]["params"]
    s = saved["obs_stats"]
    obs_stats = RunningStats(mean=jnp.asarray(s["mean"]), var=jnp.asarray(s["var"]), count=jnp.asarray(s["count"]))
    return cfg, params, obs_stats, meta, run, step


def make_act(model: ActorCritic, ppo: PPOConfig) -> Callable:
    """act(params, obs_stats, obs, key, deterministic=True) -> actions (N, 2L), pure and
    jittable (`deterministic` is static). `obs` is an env observation (`mmjax.envs.Obs`: raw
    tokens, padding masks, heightmap); the statistics are read, never updated."""
    fns = make_policy_fns(model)
    uses_hfield = model.cfg.uses_hfield

    def act(params, obs_stats, obs, key, deterministic: bool = True):
        tokens = normalize(obs_stats, obs.tokens, ppo.obs_clip, ppo.norm_eps)
        hfield = obs.hfield if uses_hfield else None
        structure = RobotStructure.of(obs)
        if deterministic:
            return fns.mean_action(params, tokens, obs.obs_padding_mask, hfield, structure=structure)
        return fns.act(params, tokens, obs.obs_padding_mask, obs.act_padding_mask, hfield, key,
                       structure=structure).actions

    return act


@dataclasses.dataclass(frozen=True)
class LoadedPolicy:
    """A run's policy at one checkpoint: `config` is the run's config.json, `model` the
    network it describes (with the input sizes of its run.json), `params` / `obs_stats` the
    checkpoint's."""

    config: Config
    model: ActorCritic
    params: Any
    obs_stats: RunningStats
    run_dir: Path
    step: int
    meta: dict

    @property
    def spec(self) -> ModelSpec:
        """The network: the run's model config with the input sizes of its run.json."""
        return self.model.cfg

    @property
    def act_fn(self) -> Callable:
        """act(params, obs_stats, obs, key, deterministic) -> actions: the parameters as
        arguments (jit this one inside longer programs, so they are not baked in as constants)."""
        return make_act(self.model, self.config.ppo)

    @property
    def act(self) -> Callable:
        """act(obs, key, deterministic=True) -> actions (N, 2L), with this checkpoint's
        parameters and statistics; jittable."""
        return functools.partial(self.act_fn, self.params, self.obs_stats)

    @property
    def name(self) -> str:
        return f"{self.run_dir.name}@{self.step}"


def model_spec(run_dir: str | Path, cfg: Config) -> ModelSpec:
    """The network of a run: its config's model with the input sizes its run.json records."""
    dims = read_record(run_dir).get("model")
    if not dims:
        raise PolicyError(f"{run_dir}: no {RUN_RECORD} (the network's input sizes); not a complete training run")
    return ModelSpec.of(cfg.model, **dims)


def load_policy(run_dir: str | Path, step: int | None = None) -> LoadedPolicy:
    """The policy of a run folder (latest checkpoint, or `step`) or of one checkpoint folder."""
    cfg, params, obs_stats, meta, run, step = read_checkpoint(run_dir, step)
    model = ActorCritic(model_spec(run, cfg))
    expected = jax.eval_shape(lambda k: init_params(model, k), jax.random.key(0))
    got = jax.tree.map(lambda x: x.shape, params)
    want = jax.tree.map(lambda x: x.shape, expected)
    if got != want:
        raise PolicyError(f"{run}: checkpoint {step} parameters do not match the model of its config.json")
    return LoadedPolicy(config=cfg, model=model, params=params, obs_stats=obs_stats, run_dir=run, step=step, meta=meta)



# --------------------------------------------------------------------------------------------
# Exporting a policy: the small part of a run that evaluation needs
# --------------------------------------------------------------------------------------------


def export_policy(run_dir: str | Path, out_dir: str | Path, step: int | None = None) -> Path:
    """Write the policy of a run (its checkpoint `step`, default the latest) as a run folder of
    its own that `load_policy` reads like the original: config.json, the metrics and curve,
    and one checkpoint holding only ``train/params`` and ``obs_stats`` (a full checkpoint also
    holds the optimiser and every env's physics state, several times the size). It cannot be
    resumed, only evaluated, rendered or fine-tuned from (``--init-from``)."""
    run, step = resolve_checkpoint(run_dir, step)
    out = Path(out_dir)
    if out.resolve() == run.resolve():
        raise PolicyError(f"export {run} into another folder than itself")
    if (out / "checkpoints").exists():
        raise PolicyError(f"{out} already holds checkpoints; choose a new folder")
    _, params, obs_stats, meta, _, _ = read_checkpoint(run, step)
    out.mkdir(parents=True, exist_ok=True)
    for name in ("config.json", RUN_RECORD, "metrics.csv", "curve.png", "summary.json"):
        if (run / name).is_file():
            shutil.copy2(run / name, out / name)
    tree = {"train": {"params": params},
            "obs_stats": {"mean": obs_stats.mean, "var": obs_stats.var, "count": obs_stats.count}}
    saver = Checkpointer(out / "checkpoints", keep=1, async_save=False)
    saver.save(step, tree, {**meta, "exported_from": str(run), "policy_only": True})
    saver.close()
    return out


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mmjax.policy",
                                description="Policy files of training runs.")
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("export", help="write a run's policy (parameters + observation statistics) "
                                      "as a small run folder for evaluation, videos and --init-from")
    e.add_argument("run", help="run folder, RUN/checkpoints or RUN/checkpoints/STEP")
    e.add_argument("out", help="new folder")
    e.add_argument("--step", type=int, default=None, help="checkpoint (default: the latest)")
    args = p.parse_args(argv)
    out = export_policy(args.run, args.out, args.step)
    size = folder_bytes(out)
    check = load_policy(out)  # the export reads back as a policy
    print(f"exported {args.run} -> {out} ({size / 2**20:.1f} MiB); check: "
          f"{check.model.cfg.arch} policy at step {check.step}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
