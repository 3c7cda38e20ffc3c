"""Where one training iteration's time goes: env only, rollout (env + policy), PPO update, whole
iteration, for several batch shapes and matmul dtypes, plus env-only steps/s per task.

    python experiments/profile_iteration.py --robots DIR [--shapes 2048x40 8192x10] \
        [--dtypes float32 bfloat16] [--tasks ft vt obstacles cylinders escape] [--task-envs 4096]

Every timed piece is its own jitted program over the trainer's real carry
(`mmjax.rollout.make_iteration`): ``env`` = T env steps with random actions; ``rollout`` =
`collect_rollout` (policy forward, env step, truncation values, observation statistics);
``update`` = `learn_from_rollout` on a collected rollout (reward scaling, GAE, PPO epochs,
balancing); ``iteration`` = the trainer's iteration; ``eval`` (not in the defaults) = the
trainer's periodic evaluation (`mmjax.run.periodic_eval`: one whole episode per robot and
``--eval-trials``), whose samples are its env steps, robots x trials x the episode length. All programs are compiled in threads
(XLA compiles release the GIL, so on a many-core host they overlap); each is timed, one at a
time on the device, as soon as its compile finishes: median of ``--repeats`` calls after one warm-up call. Samples per iteration
= N x T; steps/s = N x T / seconds.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import datetime
import json
import os
import statistics
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from mmjax import config as C  # noqa: E402
from mmjax.equivalence import max_contacts_arg  # noqa: E402
from mmjax.model import ActorCritic  # noqa: E402
from mmjax.ppo import learn_from_rollout, make_update_fn  # noqa: E402
from mmjax.rollout import collect_rollout, make_iteration  # noqa: E402
from mmjax.run import build_run, periodic_eval  # noqa: E402
from mmjax.train import for_task  # noqa: E402
from bench_env import timing_lock  # noqa: E402


def _dtypes(dtype: str) -> dict:
    """The model's fields of a `--dtypes` name: float32, bfloat16 (matmul operands), bfloat16act
    (operands and the encoder blocks' activations, `ModelConfig.activation_dtype`) or
    bfloat16act_fusedffn (that with the fused feed-forward kernels, `ModelConfig.ffn_impl`)."""
    if dtype == "bfloat16act_fusedffn":
        return {**_dtypes("bfloat16act"), "ffn_impl": "fused"}
    if dtype == "bfloat16act":
        return {"matmul_dtype": "bfloat16", "activation_dtype": "bfloat16"}
    return {"matmul_dtype": dtype}


def _config(robots: str, task: str, n: int, t: int, dtype: str, env_kw: tuple = ()) -> C.Config:
    """The default preset at this shape and dtype; ``env_kw``: (field, value) pairs of EnvConfig."""
    cfg = for_task(C.default(), task)
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, **dict(env_kw)))
    cfg = dataclasses.replace(
        cfg,
        model=dataclasses.replace(cfg.model, **_dtypes(dtype)),
        # the reference's 5120-sample minibatches (16 per 81 920-sample iteration); tiny test
        # shapes get 2 per epoch
        ppo=dataclasses.replace(cfg.ppo, num_envs=n, rollout_steps=t, minibatch_size=min(5120, n * t // 2)),
        train=dataclasses.replace(cfg.train, robots=robots, task=task),
    )
    return cfg


def _env_only(env, n, t, A, probs):
    def env_only(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (n, A), minval=-1.0, maxval=1.0)
            return env.step(s, a, probs), None

        return jax.lax.scan(body, state, jax.random.split(key, t))[0]

    return env_only


def median_call_s(compiled, args, repeats: int) -> float:
    """Median seconds of ``compiled(*args)`` over ``repeats`` calls after a warm-up, under the
    bench lock (one timed program at a time on the device)."""
    with timing_lock():
        jax.block_until_ready(compiled(*args))
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            times.append(time.perf_counter() - t)
    return statistics.median(times)


_ENVS: dict = {}
_ENVS_LOCK = threading.Lock()


def _env_for(robots: str, task: str, n: int, t: int, dtype: str, env_kw: tuple = ()):
    """(env, config, network) of the config: the run's env is shared by the configs that differ
    only in the model's dtype (building the template is host work that threads do not overlap)."""
    with _ENVS_LOCK:
        if (task, n, t, env_kw) not in _ENVS:
            _ENVS[(task, n, t, env_kw)] = build_run(_config(robots, task, n, t, dtype, env_kw))
    run = _ENVS[(task, n, t, env_kw)]
    cfg = dataclasses.replace(run.cfg, model=dataclasses.replace(run.cfg.model, **_dtypes(dtype)))
    return run.env, cfg, dataclasses.replace(run.model, **_dtypes(dtype))


@dataclasses.dataclass(frozen=True)
class Compiled:
    """A program compiled while its inputs were built, with the seconds that took."""

    executable: object
    compile_s: float


def programs_for(robots: str, task: str, n: int, t: int, dtype: str, pieces, env_kw: tuple = (),
                 eval_trials: int = 1):
    """[(name, fn, args, samples)] of the pieces for one shape; fn is jitted, args its inputs."""
    env, cfg, spec = _env_for(robots, task, n, t, dtype, env_kw)
    A = 2 * env.max_limbs
    tag = f"{task} {n}x{t} {dtype}"
    if cfg.env.max_contacts is not None:
        tag += f" cap {cfg.env.max_contacts}"
    if cfg.env.solver_iterations is not None:
        tag += f" solver {cfg.env.solver_iterations}"
    if pieces == ["env"]:  # env only: no model or optimiser needed
        probs = jnp.ones(env.num_robots) / env.num_robots
        state = jax.jit(env.reset)(jax.random.key(0), probs)
        return [(f"{tag} env", jax.jit(_env_only(env, n, t, A, probs)), (state, jax.random.key(1)), n * t)]
    model = ActorCritic(spec)
    optimizer, policy, init, iteration = make_iteration(cfg, env, model)
    carry = jax.jit(init)(jax.random.key(0))
    update = make_update_fn(model, optimizer, cfg.ppo, cfg.fidelity)
    out = []
    if "env" in pieces:
        fn = _env_only(env, n, t, A, carry.balance.probs)
        out.append((f"{tag} env", jax.jit(fn), (carry.env, jax.random.key(1)), n * t))
    if "rollout" in pieces or "update" in pieces:
        # compiled once, here: the update's input comes from it, and the rollout piece times it
        # (a jitted call and a later lower().compile() would compile the same program twice)
        t0 = time.perf_counter()
        roll = jax.jit(lambda c: collect_rollout(cfg, env, policy, c)).lower(carry).compile()
        roll_s = time.perf_counter() - t0
        if "rollout" in pieces:
            out.append((f"{tag} rollout", Compiled(roll, roll_s), (carry,), n * t))
        if "update" in pieces:
            _, rollout, episodes = roll(carry)

            def learn(c, rollout, episodes):
                return learn_from_rollout(cfg, update, c.train, c.reward_scaler, c.balance, rollout,
                                          episodes["robot"], episodes["length"], episodes["done"], c.key,
                                          env.episode_length)

            out.append((f"{tag} update", jax.jit(learn), (carry, rollout, episodes), n * t))
    if "iteration" in pieces:
        out.append((f"{tag} iteration", jax.jit(iteration), (carry,), n * t))
    if "eval" in pieces:
        ecfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, eval_every=1, eval_trials=eval_trials))
        run = dataclasses.replace(_ENVS[(task, n, t)], cfg=ecfg, model=spec)
        samples = env.num_robots * eval_trials * env.episode_length
        out.append((f"{tag} eval x{eval_trials}", jax.jit(periodic_eval(run)),
                    (carry.train.params, carry.obs_stats), samples))
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robots", required=True)
    p.add_argument("--shapes", nargs="*", default=["2048x40"],
                   help="NxT: envs x rollout steps of the flat-terrain pieces (none: only --tasks)")
    p.add_argument("--dtypes", nargs="+", default=["float32", "bfloat16"],
                   choices=["float32", "bfloat16", "bfloat16act", "bfloat16act_fusedffn"])
    p.add_argument("--pieces", nargs="+", default=["env", "rollout", "update", "iteration"])
    p.add_argument("--tasks", nargs="*", default=[], help="env-only figure of each task at --task-envs")
    p.add_argument("--task-envs", type=int, default=2048,
                   help="envs of the per-task figures (terrains are per env: escape 3.8 MiB each)")
    p.add_argument("--task-steps", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--eval-trials", type=int, default=1, help="episodes per robot of the eval piece")
    p.add_argument("--physics-precision", choices=("default", "high", "highest"), default="highest",
                   help="the env's physics matmul precision (EnvConfig.physics_precision)")
    p.add_argument("--max-contacts", nargs="+", type=max_contacts_arg, default=["exact"],
                   help="the env's contact caps, each its own programs: none, exact (the env's default) or N "
                        "(EnvConfig.max_contacts)")
    p.add_argument("--solver-iterations", type=int, default=None,
                   help="the env's solver cap (EnvConfig.solver_iterations; default: the template's)")
    p.add_argument("--threads", type=int, default=8)
    p.add_argument("--json", default=None)
    args = p.parse_args()

    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}, "
          f"{datetime.date.today()}", flush=True)
    t0 = time.perf_counter()
    jobs = []
    for cap in args.max_contacts:
        env_kw = (("physics_precision", args.physics_precision), ("max_contacts", cap),
                  ("solver_iterations", args.solver_iterations))
        for shape in args.shapes:
            n, t = (int(v) for v in shape.split("x"))
            for i, dtype in enumerate(args.dtypes):
                # the env does not depend on the model's dtype, and the rollout's model cost is small
                # beside its physics: both once per shape, with the first dtype
                pieces = args.pieces if i == 0 else [x for x in args.pieces if x not in ("env", "rollout")]
                jobs.append(("ft", n, t, dtype, pieces, env_kw))
        jobs += [(task, args.task_envs, args.task_steps, "float32", ["env"], env_kw) for task in args.tasks]
    with cf.ThreadPoolExecutor(args.threads) as ex:  # the init/reset compiles overlap too
        progs = [p for ps in ex.map(lambda j: programs_for(args.robots, *j, eval_trials=args.eval_trials), jobs)
                 for p in ps]
    print(f"built {len(progs)} programs in {time.perf_counter() - t0:.1f} s; compiling in {args.threads} threads",
          flush=True)

    def compile_one(item):
        name, fn, a, samples = item
        if isinstance(fn, Compiled):
            return name, fn.executable, a, samples, fn.compile_s
        t = time.perf_counter()
        c = fn.lower(*a).compile()
        return name, c, a, samples, time.perf_counter() - t

    # time each program as soon as its compile finishes (one at a time on the device, under the
    # bench lock), so a call cut short still reports what it measured
    t0 = time.perf_counter()
    rows = []
    with cf.ThreadPoolExecutor(args.threads) as ex:
        for fut in cf.as_completed([ex.submit(compile_one, p) for p in progs]):
            name, c, a, samples, compile_s = fut.result()
            s = median_call_s(c, a, args.repeats)
            rows.append(dict(name=name, seconds=s, steps_per_s=samples / s, compile_s=compile_s))
            print(f"  {name:>34}: {s:8.3f} s  {samples / s:12,.0f} steps/s  (compile {compile_s:6.1f} s, "
                  f"at {time.perf_counter() - t0:6.1f} s)", flush=True)
            if args.json:
                Path(args.json).write_text(json.dumps(rows, indent=2))
            del c
    print("\n| program | s per call | steps/s | compile s (concurrent) |")
    print("| --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['name']} | {r['seconds']:.3f} | {r['steps_per_s']:,.0f} | {r['compile_s']:.1f} |")


if __name__ == "__main__":
    main()
