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

The output folder (``--out``, default ``runs/<timestamp>``) holds ``config.json`` (the full,
effective configuration), ``metrics.csv`` (one row per iteration), ``tb/`` (TensorBoard),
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
and balancing all on device; the host only fetches the iteration's metrics.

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

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from mmjax.config import PRESETS, TASK_MODEL_HEADS, TASKS, Config, load_json, model_for_task, save_json

BUNDLED_ROBOTS = Path(__file__).resolve().parents[1] / "unimals" / "data" / "train"
PresetName = Literal["auto", "default", "reference", "paper", "smoke"]

# Fields that may differ from the saved config on --resume (they do not change what is computed
# per iteration; total_env_steps changes the length of the cosine schedule from then on).
RESUME_MUTABLE = {
    "ppo.total_env_steps",
    "train.checkpoint_every",
    "train.keep_checkpoints",
    "train.tensorboard",
    "train.progress",
}

DISTRIBUTED_ENV = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")


class ConfigError(ValueError):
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
    """End this session (with a checkpoint) after this many minutes; 0 = no limit."""


def has_gpu() -> bool:
    import jax

    return jax.default_backend() in ("gpu", "cuda", "rocm")


def preset_config(name: str) -> Config:
    if name == "auto":
        name = "default" if has_gpu() else "smoke"
    return PRESETS[name]()


def for_task(cfg: Config, task: str) -> Config:
    """cfg for `task`: train.task set and the model heads the reference uses for it (heightmap
    encoder, decoder widths; §8.2 table). Flags given after this still override the heads."""
    model = model_for_task(cfg.model, task) if task in TASK_MODEL_HEADS else cfg.model
    return dataclasses.replace(cfg, model=model, train=dataclasses.replace(cfg.train, task=task))


def _pre_parse(argv: list[str]) -> tuple[str, str, str | None, str]:
    """--preset, --resume, --task and --init-from, which decide the defaults the full parse
    starts from."""
    import argparse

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
    derived = (("--env.task", "--task"), ("--env.num-envs", "--envs"),
               ("--balance.max-episode-length", "--env.episode-length"))
    for flag, instead in derived:
        if any(a == flag or a.startswith(flag + "=") for a in argv):
            raise ConfigError(f"{flag} is set from {instead}; give {instead}")
    if preset not in ("auto", *PRESETS):
        raise ConfigError(f"--preset {preset!r}: choose one of auto, {', '.join(PRESETS)}")
    if resume:
        saved_path = Path(resume) / "config.json"
        if not saved_path.exists():
            raise ConfigError(f"--resume {resume}: no config.json there (not a training output folder)")
        base = load_json(saved_path)
        # The folder is the run: one copied or moved elsewhere (another machine) resumes where it is.
        base = dataclasses.replace(base, train=dataclasses.replace(base.train, out=str(resume)))
    else:
        base = preset_config(preset)
        if init_from:  # fine-tuning: the source's architecture, and its task unless --task
            from mmjax.finetune import source_config
            from mmjax.policy import PolicyError

            try:
                source = source_config(init_from)
            except PolicyError as e:
                raise ConfigError(f"--init-from: {e}") from None
            base = dataclasses.replace(base, model=source.model)
            task = task or source.train.task
        base = for_task(base, task or base.train.task)
    cli = tyro.cli(
        Cli,
        default=Cli(config=base, preset=preset, resume=resume),
        args=argv,
        config=(tyro.conf.FlagConversionOff,),
    )
    if resume:
        if any(a == "--preset" or a.startswith("--preset=") for a in argv):
            raise ConfigError("--resume continues a run with its saved config.json; --preset cannot be given")
        before, after = _flat(base), _flat(cli.config)
        changed = sorted(k for k in before if before[k] != after[k] and k != "train.out")
        frozen = [k for k in changed if k not in RESUME_MUTABLE]
        if frozen:
            raise ConfigError(
                f"--resume: cannot change {', '.join(frozen)} of a run (only {', '.join(sorted(RESUME_MUTABLE))})"
            )
        if cli.config.train.out and Path(cli.config.train.out).resolve() != Path(resume).resolve():
            raise ConfigError("--resume DIR writes to DIR; do not give another --out")
        cli = dataclasses.replace(cli, config=dataclasses.replace(
            cli.config, train=dataclasses.replace(cli.config.train, out=str(resume))))
    return cli


def validate(cfg: Config) -> None:
    """Semantic checks the types cannot express; raises ConfigError with the field named."""
    p, t, m = cfg.ppo, cfg.train, cfg.model
    problems = []
    if t.task not in TASKS:
        problems.append(f"--task {t.task!r}: choose one of {', '.join(TASKS)}")
    for name, value in [("--envs/--ppo.num-envs", p.num_envs), ("--ppo.rollout-steps", p.rollout_steps),
                        ("--ppo.epochs", p.epochs), ("--ppo.minibatch-size", p.minibatch_size),
                        ("--checkpoint-every", t.checkpoint_every), ("--keep-checkpoints", t.keep_checkpoints),
                        ("--model.d-model", m.d_model), ("--model.num-heads", m.num_heads)]:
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
    problems += _device_problems(cfg)
    if t.robots and not Path(t.robots).is_dir():
        problems.append(f"--robots {t.robots}: no such folder")
    if not 0 < cfg.balance.ema_alpha <= 1:
        problems.append(f"--balance.ema-alpha must be in (0, 1] (got {cfg.balance.ema_alpha})")
    if m.ext_mix not in ("none", "late"):
        problems.append(f"--model.ext-mix {m.ext_mix!r}: choose none or late")
    if m.matmul_dtype not in ("float32", "bfloat16"):
        problems.append(f"--model.matmul-dtype {m.matmul_dtype!r}: choose float32 or bfloat16")
    if m.pos_embedding not in ("learnt", "abs", "none", "onehot"):
        problems.append(f"--model.pos-embedding {m.pos_embedding!r}: choose learnt, abs, none or onehot")
    if m.obs != "full" and m.token_dim != 52:
        problems.append(f"--model.obs {m.obs}: selects features of the 52-number token (token_dim is {m.token_dim})")
    if any(w < 1 for w in m.mlp_dims):
        problems.append(f"--model.mlp-dims must be positive widths (got {m.mlp_dims})")
    if t.task != "toy":
        try:
            effective_env_config(cfg).validate()
        except ValueError as e:
            problems.append(f"env: {e}")
    problems += _finetune_problems(cfg)
    if problems:
        raise ConfigError("bad configuration:\n  " + "\n  ".join(problems))


def _device_problems(cfg: Config) -> list[str]:
    """--devices: present, and the totals that are split across devices divisible by it."""
    if cfg.train.devices < 0:
        return [f"--devices must be >= 0 (got {cfg.train.devices})"]
    import jax

    from mmjax.parallel import resolve_devices

    p, available = cfg.ppo, jax.device_count()
    d = resolve_devices(cfg.train.devices)
    if d > available:
        return [f"--devices {d}: only {available} device(s) present ({jax.default_backend()}); a resumed run "
                "keeps the number of devices it started with"]
    problems = []
    if d > 1 and p.num_envs >= 1 and p.num_envs % d:
        problems.append(f"--envs {p.num_envs} is not divisible by the {d} devices (each device steps N / D envs)")
    if d > 1 and p.minibatch_size >= 1 and p.minibatch_size % d:
        problems.append(f"--ppo.minibatch-size {p.minibatch_size} is not divisible by the {d} devices "
                        "(each device computes minibatch-size / D samples of every minibatch)")
    return problems


def _finetune_problems(cfg: Config) -> list[str]:
    ft = cfg.finetune
    problems = []
    if ft.init_from:
        from mmjax.policy import PolicyError, resolve_checkpoint

        try:
            resolve_checkpoint(ft.init_from)
        except PolicyError as e:
            problems.append(f"--init-from: {e}")
    if ft.freezes:
        import jax

        from mmjax.finetune import freeze_problems
        from mmjax.model import ActorCritic, init_params

        try:
            shapes = jax.eval_shape(lambda k: init_params(ActorCritic(cfg.model), k), jax.random.key(0))
        except Exception:  # a bad model config is reported by the checks above
            return problems
        problems += freeze_problems(shapes, ft)
    return problems


# --------------------------------------------------------------------------------------------
# Env
# --------------------------------------------------------------------------------------------


def effective_env_config(cfg: Config):
    """The EnvConfig the trainer builds: cfg.env with the run's task and number of envs."""
    task = cfg.env.task if cfg.train.task == "toy" else cfg.train.task
    return dataclasses.replace(cfg.env, task=task, num_envs=cfg.ppo.num_envs)


def build_env(cfg: Config, num_shards: int = 1):
    """The env for cfg.train.task and the effective config: env.task / env.num_envs from the
    run, the model's token count, token and heightmap widths from the env, and the balancing's
    episode-length scale from the env's time limit. (The model's task heads are `for_task`'s,
    applied by the CLI before the flags.) Returns (env, cfg, robot names). With num_shards > 1
    the env is one shard's, N / num_shards envs (`mmjax.parallel.shard_env_config`); the
    returned cfg keeps the run's totals."""
    t = cfg.train
    env_cfg = effective_env_config(cfg)
    if t.task == "toy":
        from mmjax.testing import ToyVecEnv

        hfield_dim = cfg.model.hfield_dim if cfg.model.uses_hfield else 0
        env = ToyVecEnv(cfg.ppo.num_envs // num_shards, max_limbs=cfg.model.max_limbs,
                        token_dim=cfg.model.token_dim, hfield_dim=hfield_dim)
        names = [f"toy{k}" for k in range(env.num_robots)]
        model = cfg.model
        episode_length = env.max_episode_length
    else:
        from mmjax.envs import make_env
        from unimals.robot import load_robot_dir

        from mmjax.parallel import shard_env_config

        robots = load_robot_dir(t.robots or BUNDLED_ROBOTS, limit=t.num_robots or None)
        env = make_env(robots, shard_env_config(env_cfg, num_shards) if num_shards > 1 else env_cfg)
        names = [r.name for r in robots]
        model = cfg.model
        episode_length = env_cfg.episode_length
    if cfg.env.dfs_augmentation:
        from mmjax.envs.augment import DFSAugmentedEnv

        env = DFSAugmentedEnv(env)
    model = dataclasses.replace(
        model, max_limbs=int(env.max_limbs), token_dim=int(env.token_dim), hfield_dim=int(env.hfield_dim),
        num_robots=int(env.num_robots),
    )
    balance = dataclasses.replace(cfg.balance, max_episode_length=int(episode_length))
    return env, dataclasses.replace(cfg, model=model, balance=balance, env=env_cfg), names


def model_variant_summary(cfg: Config) -> str:
    """One line naming a non-default model / observation variant, with the MetaMorph
    Transformer's parameter count on the same inputs for comparison; empty for the default."""
    from mmjax.model import mlp_hidden_dims, parameter_counts

    m = cfg.model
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
    if cfg.env.dfs_augmentation:
        parts.append("DFS-order augmentation")
    if not parts:
        return ""
    ref = parameter_counts(dataclasses.replace(m, arch="metamorph"))
    return (f"variant: {', '.join(parts)}; the MetaMorph Transformer on these inputs has "
            f"{ref['actor']:,} + {ref['critic']:,} parameters")


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


def default_out_dir() -> Path:
    return Path("runs") / time.strftime("%Y%m%d-%H%M%S")


def _progress(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="it", dynamic_ncols=True, disable=not enabled,
                file=sys.stderr, mininterval=1.0)


def saved_before_fields(cfg: Config, saved: dict) -> Config:
    """cfg with the values a run saved (`saved`, its config.json) before a field existed
    actually used, where they differ from the field's default: one device before --devices, and
    MuJoCo's 50 line-search iterations before env.ls_iterations."""
    if "devices" not in saved.get("train", {}):
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, devices=1))
    if "ls_iterations" not in saved.get("env", {}):
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, ls_iterations=50))
    return cfg


def run(cfg: Config, *, resume: bool = False, stop_after: int = 0, time_limit_min: float = 0.0,
        out=print) -> dict:
    """Train (or, with resume, continue) the run configured by `cfg` in cfg.train.out.
    Returns this session's summary (also appended to OUT/summary.json)."""
    import jax
    import numpy as np

    from mmjax import parallel
    from mmjax.checkpoint import Checkpointer, checkpoint_meta, complete_steps
    from mmjax.metrics import MetricsLogger, flatten_metrics, plot_curve
    from mmjax.model import ActorCritic, parameter_counts
    from mmjax.rollout import make_iteration

    out_dir = Path(cfg.train.out) if cfg.train.out else default_out_dir()
    saved_json = out_dir / "config.json"
    # read once: what the resumed run saved, before this session writes its own config.json
    saved_raw = json.loads(saved_json.read_text()) if resume and saved_json.exists() else None
    if saved_raw is not None:
        cfg = saved_before_fields(cfg, saved_raw)
    validate(cfg)
    # The run records the device count it uses (0 = all is resolved now), so a resume keeps it.
    num_devices = parallel.resolve_devices(cfg.train.devices)
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, out=str(out_dir), devices=num_devices))
    main_process = jax.process_index() == 0
    if not main_process:
        out = lambda *args, **kwargs: None  # noqa: E731  (process 0 reports)
    if not resume and ((out_dir / "config.json").exists() or (out_dir / "metrics.csv").exists()):
        raise ConfigError(f"{out_dir} already holds a run: continue it with --resume {out_dir}, or give another --out")
    steps = complete_steps(out_dir / "checkpoints") if resume else []
    if steps and checkpoint_meta(out_dir / "checkpoints", steps[-1]).get("policy_only"):
        raise ConfigError(f"--resume {out_dir}: it holds an exported policy (parameters and observation "
                          "statistics only), not a training state; resume the run it was exported from, "
                          f"or fine-tune from it with --init-from {out_dir}")
    _sync("mmjax.train: output folder checked")  # before process 0 writes into it
    t_start = time.time()
    env, cfg, robot_names = build_env(cfg, num_devices)
    out_dir.mkdir(parents=True, exist_ok=True)
    if resume:
        saved = load_json(saved_json)
        allowed = dataclasses.replace(saved, ppo=dataclasses.replace(saved.ppo, total_env_steps=cfg.ppo.total_env_steps),
                                      train=cfg.train)
        allowed = saved_before_fields(allowed, saved_raw)
        if "num_robots" not in saved_raw.get("model", {}):
            # a run saved before model.num_robots existed: the field is derived from the env
            allowed = dataclasses.replace(allowed, model=dataclasses.replace(allowed.model, num_robots=cfg.model.num_robots))
        if allowed != cfg:
            raise ConfigError(f"--resume {out_dir}: the env/config built now differs from config.json")
    if main_process:
        save_json(cfg, out_dir / "config.json")

    ppo = cfg.ppo
    num_iterations = ppo.num_iterations
    model = ActorCritic(cfg.model)
    counts = parameter_counts(cfg.model)
    out(f"mmjax.train: task {cfg.train.task}, {env.num_robots} robots, {ppo.num_envs} envs x "
        f"{ppo.rollout_steps} steps = {ppo.batch_size} samples/iteration, {num_iterations} iterations "
        f"({num_iterations * ppo.batch_size:,} env steps); {_device_text(num_devices)}; "
        f"model {counts['actor']:,} + {counts['critic']:,} parameters; out {out_dir}")
    variant = model_variant_summary(cfg)
    if variant:
        out(variant)

    if num_devices == 1:
        optimizer, _, init, iteration = make_iteration(cfg, env, model)
        # A fresh carry committed to the device as a restored one is: JAX lowers uncommitted PRNG
        # keys with sharding constraints, so the iteration of a resumed session would be another
        # program, never found in a persistent compilation cache (JAX_COMPILATION_CACHE_DIR).
        place = lambda c: jax.device_put(c, jax.devices()[0])  # noqa: E731
        carry = place(jax.jit(init)(jax.random.key(cfg.seed)))
        jit_iteration = jax.jit
    else:
        mesh = parallel.make_mesh(num_devices)
        optimizer, _, init, iteration = parallel.make_parallel_iteration(cfg, env, model, num_devices, mesh)
        place = lambda c: parallel.place(c, mesh)  # noqa: E731
        # The key is made inside the jit, so no process passes a host-local array to the mesh.
        carry = place(jax.jit(lambda: init(jax.random.key(cfg.seed)))())
        jit_iteration = lambda f: parallel.jit_iteration(f, carry, mesh)  # noqa: E731
    checkpointer = Checkpointer(out_dir / "checkpoints", keep=cfg.train.keep_checkpoints)
    start, time_before = 0, 0.0
    if resume:
        latest = checkpointer.latest_step()
        if latest is not None:
            carry, meta = checkpointer.restore(carry)
            carry = place(carry)
            start, time_before = int(meta["iteration"]), float(meta.get("time_s", 0.0))
            if int(carry.train.iteration) != start:
                raise RuntimeError(f"checkpoint {latest}: iteration {int(carry.train.iteration)} != {start}")
            out(f"resumed from checkpoint {latest} ({start} iterations done)")
        else:
            out("no complete checkpoint yet: starting from the beginning")
    if start == 0 and cfg.finetune.init_from:
        from mmjax.finetune import init_from_checkpoint

        carry, report = init_from_checkpoint(cfg, carry, optimizer)
        carry = place(carry)
        for line in report.lines():
            out(line)
        if main_process:
            (out_dir / "finetune.json").write_text(json.dumps(report.to_dict(), indent=2) + "\n")
    end = num_iterations if stop_after <= 0 else min(stop_after, num_iterations)
    if start >= end:
        checkpointer.close()
        out(f"nothing to do: {start} of {num_iterations} iterations already done")
        return {"iterations": [start, start], "finished": start >= num_iterations}
    logger = (MetricsLogger(out_dir, tensorboard=cfg.train.tensorboard, purge_step=start + 1 if resume else None)
              if main_process else _NoLogger())
    logger.truncate_after(start)

    t0 = time.time()
    step = jit_iteration(iteration).lower(carry).compile()
    compile_s = time.time() - t0
    out(f"compiled one training iteration in {compile_s:.1f} s (setup {t0 - t_start:.1f} s)")

    deadline = time.time() + 60 * time_limit_min if time_limit_min > 0 else math.inf
    bar = _progress(num_iterations, start, cfg.train.progress and main_process)
    rates: list[float] = []
    last_row: dict = {}
    session_t0 = time.time()
    last_t = session_t0

    def write(done: int, metrics) -> None:
        nonlocal last_t, last_row
        metrics = jax.device_get(metrics)
        now = time.time()
        dt = now - last_t
        last_t = now
        rate = ppo.batch_size / dt if dt > 0 else float("nan")
        rates.append(rate)
        row = {"iteration": done, "env_steps": done * ppo.batch_size,
               "time_s": time_before + now - session_t0, "iteration_s": dt, "steps_per_s": rate}
        row.update(flatten_metrics(metrics, robot_names))
        logger.log(row)
        last_row = row
        bar.update(1)
        bar.set_postfix(steps_s=f"{rate:,.0f}", mean_return=f"{row['mean_return']:.1f}", refresh=False)

    def checkpoint(done: int) -> None:
        logger.flush()
        checkpointer.save(done, carry, {"iteration": done, "env_steps": done * ppo.batch_size,
                                        "time_s": time_before + time.time() - session_t0})

    pending = None
    done = start
    try:
        for it in range(start, end):
            new_carry, metrics = step(carry)  # dispatched asynchronously
            if pending is not None:
                write(*pending)  # the previous iteration's metrics, while this one runs
            carry, done, pending = new_carry, it + 1, (it + 1, metrics)
            stop = _agree(done == end or time.time() > deadline)
            if done % cfg.train.checkpoint_every == 0 or stop:
                write(*pending)
                pending = None
                checkpoint(done)
            if stop:
                break
        if pending is not None:
            write(*pending)
    finally:
        bar.close()
        checkpointer.close()
        logger.close()

    session_s = time.time() - session_t0
    steady = rates[1:] if len(rates) > 1 else rates
    summary = {
        "iterations": [start, done],
        "device": f"{jax.devices()[0].device_kind} ({jax.default_backend()})",
        "devices": num_devices,
        "compile_s": round(compile_s, 2),
        "session_s": round(session_s, 2),
        "steps_per_s_median": float(np.median(steady)) if steady else None,
        "mean_return": last_row.get("mean_return"),
        "finished": done >= num_iterations,
    }
    if not main_process:
        return summary
    summary_path = out_dir / "summary.json"
    sessions = json.loads(summary_path.read_text()) if summary_path.exists() else []
    tmp = summary_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(sessions + [summary], indent=2) + "\n")
    tmp.replace(summary_path)
    curve = plot_curve(out_dir)
    ret = summary["mean_return"]
    ret_text = "n/a" if ret is None or (isinstance(ret, float) and math.isnan(ret)) else f"{ret:.2f}"
    out(f"{'done' if summary['finished'] else 'stopped'}: {done}/{num_iterations} iterations, "
        f"{done * ppo.batch_size:,} env steps; mean return {ret_text}; "
        f"{summary['steps_per_s_median'] or 0:,.0f} steps/s; this session {session_s:.1f} s; curve {curve}")
    return summary


def _device_text(num_devices: int) -> str:
    import jax

    kind = f"{jax.devices()[0].device_kind} ({jax.default_backend()})"
    if num_devices == 1:
        return f"device {kind}"
    hosts = f" on {jax.process_count()} processes" if jax.process_count() > 1 else ""
    return f"{num_devices} devices{hosts}, data parallel: {kind}"


def _sync(name: str) -> None:
    """A barrier across processes (multi-host runs only)."""
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def _agree(stop: bool) -> bool:
    """Process 0's decision, on every process (multi-host runs only): a time limit read from
    each host's own clock could otherwise stop one host's loop while the others wait in the
    next iteration's collectives."""
    import jax

    if jax.process_count() == 1:
        return stop
    import numpy as np
    from jax.experimental import multihost_utils

    return bool(multihost_utils.broadcast_one_to_all(np.asarray(stop)))


class _NoLogger:
    """The metrics logger of processes other than 0: writes nothing."""

    def log(self, row) -> None:
        pass

    def truncate_after(self, iteration) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def initialize_distributed() -> bool:
    """`jax.distributed.initialize` from JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES /
    JAX_PROCESS_ID when any is set (a multi-host run; missing ones are auto-detected by JAX
    under SLURM, Open MPI, ...). Must run before JAX touches a device. Returns whether it did."""
    import os

    if not any(os.environ.get(name) for name in DISTRIBUTED_ENV):
        return False
    import jax

    number = lambda name: int(os.environ[name]) if os.environ.get(name) else None  # noqa: E731
    jax.distributed.initialize(coordinator_address=os.environ.get("JAX_COORDINATOR_ADDRESS") or None,
                               num_processes=number("JAX_NUM_PROCESSES"), process_id=number("JAX_PROCESS_ID"))
    return True


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    initialize_distributed()
    try:
        cli = parse_args(argv)
        validate(cli.config)
        run(cli.config, resume=bool(cli.resume), stop_after=cli.stop_after, time_limit_min=cli.time_limit_min)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
