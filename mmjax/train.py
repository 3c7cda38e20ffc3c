"""``python -m mmjax.train``: train one MetaMorph Transformer policy on many UNIMAL robots.

    python -m mmjax.train                                # CPU: smoke preset, 4 bundled robots;
                                                         # GPU: the full default configuration
    python -m mmjax.train --preset paper --task vt --robots DIR --envs 4096 --out runs/vt
    python -m mmjax.train --resume runs/vt               # continue from the last checkpoint
    python -m mmjax.train --init-from runs/vt --task escape --out runs/vt2escape   # fine-tune
    python -m mmjax.train --help                         # every field of every preset

Presets (`mmjax.config`): ``default`` (the reference's hyperparameters, bug fixes on),
``reference`` (fixes off, 32 envs x 2560 steps), ``paper`` (the paper's table), ``smoke`` (a
tiny model and batch, minutes on a 2-core CPU); ``auto`` (the default) is ``default`` on a GPU
and ``smoke`` elsewhere. Any field can be overridden (``--ppo.epochs 4``,
``--model.num-heads 1``, ``--fidelity.bootstrap-time-limit False``); the run's own fields have
short names: ``--task --robots --num-robots --out --seed --envs --total-steps``.

The output folder (``--out``, default ``runs/<timestamp>``) holds ``config.json`` (the
configuration as chosen), ``run.json`` (what the trainer derived from it: robots, device split,
the network's input sizes), ``metrics.csv`` (one row per iteration), ``tb/`` (TensorBoard),
``checkpoints/`` (Orbax, the last few), ``summary.json`` (device, compile time and throughput
of each session) and ``curve.png``. ``--resume DIR`` reads DIR/config.json, restores the last
complete checkpoint and continues exactly where it left off (the same metrics as an
uninterrupted run, on CPU); it survives a kill at any moment. With ``--resume`` only
``--total-steps`` and the logging/checkpoint options may be changed. ``--stop-after N`` and
``--time-limit-min M`` end a session early, with a checkpoint, for budgeted machines.

``--init-from RUN_OR_CHECKPOINT`` fine-tunes (`mmjax.finetune`): the new run starts from that
checkpoint's parameters and observation normaliser with a fresh optimiser, on any robots and
task; its model architecture and (without ``--task``) task default to the source's. Parameters
the source lacks (a heightmap encoder) start fresh and are listed; ``--finetune.trainable`` /
``--finetune.frozen`` (parameter-path substrings) freeze parts of the network.

Every iteration is one jitted function (`mmjax.rollout.make_iteration`): rollout, PPO update
and balancing all on device; the host loop (`mmjax.loop`) only dispatches it, writes the
metrics and saves checkpoints. This module is the command line: parsing, validation, the
resume policy; `mmjax.run.build_run` derives the rest of the run from the config.

Several devices: ``--devices D`` (default 0 = every device JAX sees) trains data-parallel
(`mmjax.parallel`): the N envs are split into D shards of N / D, one per device, each with its
own rollout; gradients are averaged across devices inside every minibatch step, and the
observation normaliser, reward-scale statistics and balancing statistics are combined across
them, so all devices hold the same parameters and draw robots from the same probabilities.
``--envs`` and ``--ppo.minibatch-size`` are totals and must be divisible by D. ``--devices 1``
is the single-device trainer; a run keeps its D (``--resume`` needs as many devices).

Multi-host (one process per host, every host running the same command, ``--out`` on a shared
file system): set ``JAX_COORDINATOR_ADDRESS=host0:1234`` (process 0's address and a free port),
``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID`` (0 .. P-1) on every host, e.g.

    JAX_COORDINATOR_ADDRESS=10.0.0.1:1234 JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=0 python -m mmjax.train ...
    JAX_COORDINATOR_ADDRESS=10.0.0.1:1234 JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=1 python -m mmjax.train ...

and the trainer calls ``jax.distributed.initialize`` with them before anything else (under
SLURM or Open MPI the last two may be left out; JAX detects them). ``--devices 0`` then means
all devices of all hosts. Process 0 writes config.json, metrics, TensorBoard and the curve;
checkpoints are Orbax's multi-process saves (each array written once). Untested here: the CI
runs the multi-device path on virtual CPU devices of one process only.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import jax
import tyro

from mmjax import parallel
from mmjax.checkpoint import checkpoint_meta, complete_steps
from mmjax.config import (
    PRESETS,
    RUN_RECORD,
    TASK_MODEL_HEADS,
    Config,
    TrainTask,
    load_json,
    model_for_task,
    read_record,
    save_json,
)
from mmjax.errors import UserError, reports_user_errors
from mmjax.ffn import size_problems as ffn_size_problems
from mmjax.files import write_json
from mmjax.finetune import freeze_problems, source_config
from mmjax.loop import sync, train
from mmjax.model import ActorCritic, ModelSpec, init_params, mlp_hidden_dims, parameter_counts
from mmjax.policy import resolve_checkpoint
from mmjax.run import Run, RunError, build_run, device_layout

PresetName = Literal["auto", "default", "reference", "paper", "smoke"]

# A run started under a time limit it shares with other runs (a sweep, a fine-tuning study) is
# not started with fewer minutes left: it would spend them compiling.
MIN_START_MIN = 1.0


def minutes_left(deadline: float | None) -> tuple[float, bool]:
    """Under a time limit shared by several runs (`deadline`, a `time.monotonic()` value; None =
    no limit): the minutes to start the next run with (0.0 when there is no limit, the trainer's
    "none") and whether to start it at all (not with fewer than `MIN_START_MIN` left)."""
    if deadline is None:
        return 0.0, True
    left = (deadline - time.monotonic()) / 60.0
    return left, left >= MIN_START_MIN

# Fields that may differ from the saved config on --resume (they do not change what is computed
# per iteration; total_env_steps changes the length of the cosine schedule from then on).
RESUME_MUTABLE = {
    "ppo.total_env_steps",
    "train.checkpoint_every",
    "train.keep_checkpoints",
    "train.tensorboard",
    "train.progress",
    "train.eval_every",
    "train.eval_trials",
}

DISTRIBUTED_ENV = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")


class ConfigError(UserError):
    """A bad configuration value; main() prints it and exits with status 2."""


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Cli:
    """Train a MetaMorph Transformer policy with PPO on UNIMAL robots (MuJoCo MJX)."""

    config: Annotated[Config, tyro.conf.arg(name="")]
    preset: PresetName = "auto"
    """Starting configuration: auto = default on a GPU, smoke otherwise."""
    resume: str = ""
    """Continue the run in this output folder from its last complete checkpoint."""
    stop_after: int = 0
    """End this session (with a checkpoint) once this many iterations are done in total; 0 = run
    to the end. The schedule still spans the whole run."""
    time_limit_min: float = 0.0
    """End this session (with a checkpoint) once this many minutes have passed since it started
    (setup and compile included; the iteration running then finishes first); 0 = no limit."""


def has_gpu() -> bool:
    return jax.default_backend() in ("gpu", "cuda", "rocm")


def preset_config(name: str) -> Config:
    if name == "auto":
        name = "default" if has_gpu() else "smoke"
    return PRESETS[name]()


def for_task(cfg: Config, task: str) -> Config:
    """cfg for `task`: train.task set and the model heads the original uses for it (heightmap
    encoder, decoder widths). Flags given after this still override the heads."""
    model = model_for_task(cfg.model, task) if task in TASK_MODEL_HEADS else cfg.model
    return dataclasses.replace(cfg, model=model, train=dataclasses.replace(cfg.train, task=task))


def flag_given(argv: list[str], flag: str) -> bool:
    """Whether `flag` is in `argv`, as `--flag value` or `--flag=value`."""
    return any(a == flag or a.startswith(flag + "=") for a in argv)


def _pre_parse(argv: list[str]) -> tuple[str, str, str | None, str]:
    """--preset, --resume, --task and --init-from, which decide the defaults the full parse
    starts from."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--preset", default="auto")
    parser.add_argument("--resume", default="")
    parser.add_argument("--task", default=None)
    parser.add_argument("--init-from", "--finetune.init-from", dest="init_from", default="")
    known, _ = parser.parse_known_args(argv)
    return known.preset, known.resume, known.task, known.init_from


def _flat(obj, prefix="") -> dict:
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out.update(_flat(v, f"{prefix}{f.name}."))
        else:
            out[f"{prefix}{f.name}"] = v
    return out


def parse_args(argv: list[str]) -> Cli:
    """The full CLI: the preset (or, with --resume, the saved config) overridden by the flags."""
    preset, resume, task, init_from = _pre_parse(argv)
    if preset not in ("auto", *PRESETS):
        raise ConfigError(f"--preset {preset!r}: choose one of auto, {', '.join(PRESETS)}")
    if resume:
        if flag_given(argv, "--preset"):
            raise ConfigError("--resume continues a run with its saved config.json; --preset cannot be given")
        saved_path = Path(resume) / "config.json"
        if not saved_path.exists():
            raise ConfigError(f"--resume {resume}: no config.json there (not a training output folder)")
        base = load_json(saved_path)
        # The folder is the run: one copied or moved elsewhere (another machine) resumes where it is.
        base = dataclasses.replace(base, train=dataclasses.replace(base.train, out=str(resume)))
    else:
        base = preset_config(preset)
        if init_from:  # fine-tuning: the source's architecture, and its task unless --task
            try:
                source = source_config(init_from)
            except UserError as e:
                raise ConfigError(f"--init-from: {e}") from None
            base = dataclasses.replace(base, model=source.model)
            task = task or source.train.task
        task = task or base.train.task
        if task in typing.get_args(TrainTask):  # else the parse below refuses it
            base = for_task(base, task)
    cli = tyro.cli(Cli, default=Cli(config=base, preset=preset, resume=resume), args=argv,
                   config=(tyro.conf.FlagConversionOff,))
    if resume:
        if cli.config.train.out and Path(cli.config.train.out).resolve() != Path(resume).resolve():
            raise ConfigError("--resume DIR writes to DIR; do not give another --out")
        cli = dataclasses.replace(cli, config=dataclasses.replace(
            cli.config, train=dataclasses.replace(cli.config.train, out=str(resume))))
    return cli


def validate(cfg: Config) -> None:
    """Semantic checks the types cannot express; raises ConfigError with the fields named."""
    p, t, m = cfg.ppo, cfg.train, cfg.model
    problems = []
    if t.task not in typing.get_args(TrainTask):
        problems.append(f"--task {t.task!r}: choose one of {', '.join(typing.get_args(TrainTask))}")
    for name, value in [("--envs/--ppo.num-envs", p.num_envs), ("--ppo.rollout-steps", p.rollout_steps),
                        ("--ppo.epochs", p.epochs), ("--ppo.minibatch-size", p.minibatch_size),
                        ("--checkpoint-every", t.checkpoint_every), ("--keep-checkpoints", t.keep_checkpoints),
                        ("--model.d-model", m.d_model), ("--model.num-heads", m.num_heads),
                        ("--model.max-limbs", m.max_limbs)]:
        if value < 1:
            problems.append(f"{name} must be >= 1 (got {value})")
    if p.num_envs >= 1 and p.rollout_steps >= 1:
        if p.minibatch_size > p.batch_size:
            problems.append(
                f"--ppo.minibatch-size {p.minibatch_size} is larger than the {p.batch_size} samples of an "
                f"iteration (--envs {p.num_envs} x --ppo.rollout-steps {p.rollout_steps})"
            )
        if p.total_env_steps < p.batch_size:
            problems.append(
                f"--total-steps {p.total_env_steps} is less than one iteration ({p.batch_size} samples)"
            )
    if m.num_heads >= 1 and m.d_model % m.num_heads:
        problems.append(f"--model.d-model {m.d_model} is not divisible by --model.num-heads {m.num_heads}")
    if t.num_robots < 0:
        problems.append(f"--num-robots must be >= 0 (got {t.num_robots})")
    if t.eval_every < 0:
        problems.append(f"--eval-every must be >= 0 (got {t.eval_every})")
    if t.eval_trials < 1:
        problems.append(f"--eval-trials must be >= 1 (got {t.eval_trials})")
    if p.num_envs >= 1 and p.minibatch_size >= 1:
        try:
            device_layout(cfg)
        except RunError as e:
            problems.append(str(e))
    if t.robots and not Path(t.robots).is_dir():
        problems.append(f"--robots {t.robots}: no such folder")
    if not 0 < cfg.balance.ema_alpha <= 1:
        problems.append(f"--balance.ema-alpha must be in (0, 1] (got {cfg.balance.ema_alpha})")
    if m.ffn_impl == "fused":
        if m.encoder_dropout > 0:
            problems.append("--model.ffn-impl fused has no dropout inside the block: it needs --model.encoder-dropout 0")
        problems += [f"--model.ffn-impl fused: {msg}" for msg in ffn_size_problems(m.d_model, m.ffn_dim)]
    if any(w < 1 for w in m.mlp_dims):
        problems.append(f"--model.mlp-dims must be positive widths (got {m.mlp_dims})")
    problems += cfg.env.problems()
    problems += _finetune_problems(cfg)
    if problems:
        raise ConfigError("bad configuration:\n  " + "\n  ".join(problems))


def _finetune_problems(cfg: Config) -> list[str]:
    ft = cfg.finetune
    problems = []
    if ft.init_from:
        try:
            resolve_checkpoint(ft.init_from)
        except UserError as e:
            problems.append(f"--init-from: {e}")
    if ft.freezes:
        try:  # parameter names do not depend on the input widths
            shapes = jax.eval_shape(lambda k: init_params(ActorCritic(ModelSpec.of(cfg.model)), k), jax.random.key(0))
        except Exception:  # a bad model config is reported by the checks above
            return problems
        problems += freeze_problems(shapes, ft)
    return problems


def model_variant_summary(run: Run) -> str:
    """One line naming a non-default model / observation variant, with the MetaMorph
    Transformer's parameter count on the same inputs for comparison; empty for the default."""
    m = run.model
    parts = []
    if m.arch != "metamorph":
        widths = f" {list(mlp_hidden_dims(m))}" if m.arch in ("mlp", "per_robot_mlp") else ""
        parts.append(f"arch {m.arch}{widths}")
    if m.obs != "full":
        parts.append(f"obs {m.obs}")
    if m.pos_embedding != "learnt":
        parts.append(f"pos-embedding {m.pos_embedding}")
    if m.context_token != "none":
        parts.append(f"context token {m.context_token}")
    if run.cfg.env.dfs_augmentation:
        parts.append("DFS-order augmentation")
    if not parts:
        return ""
    ref = parameter_counts(dataclasses.replace(m, arch="metamorph"))
    return (f"variant: {', '.join(parts)}; the MetaMorph Transformer on these inputs has "
            f"{ref['actor']:,} + {ref['critic']:,} parameters")


# --------------------------------------------------------------------------------------------
# Resume policy
# --------------------------------------------------------------------------------------------


def default_out_dir() -> Path:
    return Path("runs") / time.strftime("%Y%m%d-%H%M%S")


def check_output_folder(out_dir: Path, resume: bool) -> None:
    """A new run needs a folder without a run; a resumed one a run with a training state."""
    if not resume:
        if (out_dir / "config.json").exists() or (out_dir / "metrics.csv").exists():
            raise ConfigError(f"{out_dir} already holds a run: continue it with --resume {out_dir}, or give another --out")
        return
    steps = complete_steps(out_dir / "checkpoints")
    if steps and checkpoint_meta(out_dir / "checkpoints", steps[-1]).get("policy_only"):
        raise ConfigError(f"--resume {out_dir}: it holds an exported policy (parameters and observation "
                          "statistics only), not a training state; resume the run it was exported from, "
                          f"or fine-tune from it with --init-from {out_dir}")


def resume_problems(cfg: Config, run: Run, out_dir: Path) -> list[str]:
    """Why `cfg` (built into `run`) cannot continue the run saved in `out_dir`: a changed
    field other than `RESUME_MUTABLE`, or derived values (robots, device split, network input
    sizes) other than those the run recorded."""
    saved = load_json(out_dir / "config.json")
    # a run records the devices it resolved (0 = all); compare like with like
    saved = dataclasses.replace(saved, train=dataclasses.replace(
        saved.train, devices=parallel.resolve_devices(saved.train.devices)))
    before, after = _flat(saved), _flat(cfg)
    frozen = sorted(k for k in before if before[k] != after[k] and k not in RESUME_MUTABLE and k != "train.out")
    problems = ([f"cannot change {', '.join(frozen)} of a run (only {', '.join(sorted(RESUME_MUTABLE))})"]
                if frozen else [])
    recorded, now = read_record(out_dir), run.record
    for key in sorted(set(recorded) & set(now)):
        if key == "model":
            diff = {k: (v, now["model"].get(k)) for k, v in recorded["model"].items() if now["model"].get(k) != v}
            problems += [f"model.{k} was {a}, is {b} now" for k, (a, b) in diff.items()]
        elif recorded[key] != now[key]:
            problems.append(f"{key} was {recorded[key]}, is {now[key]} now")
    return problems


def run(cfg: Config, *, resume: bool = False, stop_after: int = 0, time_limit_min: float = 0.0,
        out=print) -> dict:
    """Train (or, with resume, continue) the run configured by `cfg` in cfg.train.out.
    Returns this session's summary (also appended to OUT/summary.json)."""
    t_start = time.time()
    out_dir = Path(cfg.train.out) if cfg.train.out else default_out_dir()
    validate(cfg)
    # The run records the device count it uses (0 = all is resolved now), so a resume keeps it.
    devices = device_layout(cfg).num_devices
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, out=str(out_dir), devices=devices))
    main_process = jax.process_index() == 0
    if not main_process:
        out = lambda *args, **kwargs: None  # noqa: E731  (process 0 reports)
    check_output_folder(out_dir, resume)
    sync("mmjax.train: output folder checked")  # before process 0 writes into it
    the_run = build_run(cfg)
    if resume and (out_dir / "config.json").exists():
        problems = resume_problems(cfg, the_run, out_dir)
        if problems:
            raise ConfigError(f"--resume {out_dir}: " + "; ".join(problems))
    if main_process:
        save_json(cfg, out_dir / "config.json")
        write_json(out_dir / RUN_RECORD, the_run.record)
    ppo, counts = cfg.ppo, parameter_counts(the_run.model)
    out(f"mmjax.train: task {cfg.train.task}, {the_run.env.num_robots} robots, {ppo.num_envs} envs x "
        f"{ppo.rollout_steps} steps = {ppo.batch_size} samples/iteration, {ppo.num_iterations} iterations "
        f"({ppo.num_iterations * ppo.batch_size:,} env steps); {_device_text(devices)}; "
        f"model {counts['actor']:,} + {counts['critic']:,} parameters; out {out_dir} "
        f"(setup {time.time() - t_start:.1f} s)")
    variant = model_variant_summary(the_run)
    if variant:
        out(variant)
    return train(the_run, out_dir, resume=resume, stop_after=stop_after, time_limit_min=time_limit_min, out=out,
                 t_start=t_start)


def _device_text(num_devices: int) -> str:
    kind = f"{jax.devices()[0].device_kind} ({jax.default_backend()})"
    if num_devices == 1:
        return f"device {kind}"
    hosts = f" on {jax.process_count()} processes" if jax.process_count() > 1 else ""
    return f"{num_devices} devices{hosts}, data parallel: {kind}"


def initialize_distributed() -> bool:
    """`jax.distributed.initialize` from JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES /
    JAX_PROCESS_ID when any is set (a multi-host run; missing ones are auto-detected by JAX
    under SLURM, Open MPI, ...). Must run before JAX touches a device. Returns whether it did."""
    if not any(os.environ.get(name) for name in DISTRIBUTED_ENV):
        return False
    number = lambda name: int(os.environ[name]) if os.environ.get(name) else None  # noqa: E731
    jax.distributed.initialize(coordinator_address=os.environ.get("JAX_COORDINATOR_ADDRESS") or None,
                               num_processes=number("JAX_NUM_PROCESSES"), process_id=number("JAX_PROCESS_ID"))
    return True


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    initialize_distributed()
    cli = parse_args(argv)
    try:
        summary = run(cli.config, resume=bool(cli.resume), stop_after=cli.stop_after,
                      time_limit_min=cli.time_limit_min)
    except KeyboardInterrupt:  # before the first iteration, or a second Ctrl-C: nothing new to keep
        print("interrupted (Ctrl-C); --resume continues from the run's last complete checkpoint, if any",
              file=sys.stderr)
        return 130
    return 130 if summary.get("interrupted") else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
