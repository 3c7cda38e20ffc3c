"""``python -m mmjax.eval``: zero-shot evaluation of a trained policy on a robot folder.

    python -m mmjax.eval --run runs/ft --robots unimals/data/test --task ft [--trials 10]
        [--stochastic] [--json] [--out results.csv] [--step N] [--episode-length N]

The run's checkpoint (latest, or ``--step``) is read without its training state
(`mmjax.policy.load_policy`), so any robot folder whose robots fit the model's token count
(``model.max_limbs``) can be evaluated, on any task the model's inputs allow. Each robot is run
for ``--trials`` episodes (default 10, the paper's protocol), all of them in one batch on
device: env i is pinned to robot i // R at reset, one jitted ``lax.scan`` runs the episode
length, and only each env's first episode is recorded (the auto-reset after it, with whatever
robot it draws, never counts). Trials differ in their reset noise (and terrain). Actions are
the policy's mean (deterministic, dropout off) unless ``--stochastic``; the observation
statistics are frozen; rewards are the env's raw rewards.

Reported: per robot the mean (and std) return and episode length over its trials; over the
folder the mean of the per-robot means with a 95% bootstrap confidence interval over robots
(percentile bootstrap, numpy, seeded). ``--out`` writes the per-robot table as CSV (or
everything as JSON for a .json name); ``--json`` prints everything as JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.config import TASKS
from mmjax.envs import make_env
from mmjax.errors import UserError, reports_user_errors
from mmjax.files import write_json, write_records
from mmjax.policy import LoadedPolicy, load_policy
from mmjax.ppo import normalize
from mmjax.rollout import make_episode_fn
from unimals.robot import BUNDLED_TRAIN, Robot, load_robot_dir, robot_files

DEFAULT_TRIALS = 10


class EvalError(UserError):
    """A robot folder, task or option the policy cannot be evaluated on; the message says why."""


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------


def bootstrap_ci(values, confidence: float = 0.95, n_boot: int = 10_000, seed: int = 0):
    """(mean, low, high): the sample mean and its percentile-bootstrap confidence interval,
    resampling the values with replacement `n_boot` times (numpy's seeded generator). A single
    value gives a zero-width interval; no values gives NaNs."""
    x = np.asarray(values, np.float64).reshape(-1)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(x.mean()), float(lo), float(hi)


@dataclasses.dataclass(frozen=True)
class EvalResult:
    """Returns and lengths (K robots, R trials) of the first episode of every trial."""

    robots: tuple[str, ...]
    returns: np.ndarray  # (K, R) raw episode returns
    lengths: np.ndarray  # (K, R) episode lengths in control steps
    task: str
    deterministic: bool
    seed: int
    policy: str  # RUN@STEP
    episode_length: int
    eval_s: float = math.nan  # device time of the episodes run (not those read back from chunks_dir)
    compile_s: float = math.nan  # of the evaluator's program (once per env)

    @property
    def trials(self) -> int:
        return int(self.returns.shape[1])

    def per_robot(self) -> list[dict]:
        return [
            {"robot": name, "trials": self.trials, "return_mean": float(r.mean()), "return_std": float(r.std()),
             "return_min": float(r.min()), "return_max": float(r.max()), "length_mean": float(n.mean())}
            for name, r, n in zip(self.robots, self.returns, self.lengths)
        ]

    def summary(self, confidence: float = 0.95, n_boot: int = 10_000, seed: int = 0) -> dict:
        robot_means = self.returns.mean(axis=1)
        mean, lo, hi = bootstrap_ci(robot_means, confidence, n_boot, seed)
        return {
            "policy": self.policy, "task": self.task, "robots": len(self.robots), "trials": self.trials,
            "deterministic": self.deterministic, "seed": self.seed, "episode_length": self.episode_length,
            "return_mean": mean, "return_ci_low": lo, "return_ci_high": hi, "confidence": confidence,
            "length_mean": float(self.lengths.mean()), "eval_s": self.eval_s, "compile_s": self.compile_s,
        }

    def to_dict(self) -> dict:
        return {"summary": self.summary(), "robots": self.per_robot()}


# --------------------------------------------------------------------------------------------
# Env for a policy
# --------------------------------------------------------------------------------------------


def named_path(text: str) -> tuple[str, Path]:
    """An argparse ``type`` for ``NAME=PATH`` (a robot set, a results file): (NAME, PATH)."""
    name, _, path = text.partition("=")
    if not path:
        raise argparse.ArgumentTypeError(f"{text!r}: give NAME=PATH")
    return name, Path(path)


def load_robots_for(policy, robots_dir: str | Path, limit: int | None = None) -> list:
    """The robots of a folder, refusing (EvalError) any with more limbs than the model has tokens."""
    max_limbs = policy.config.model.max_limbs
    files = robot_files(robots_dir)[:limit] if limit else robot_files(robots_dir)
    robots = load_robot_dir(robots_dir, limit=limit, max_limbs=10**6)
    too_big = [(f.stem, len(r.limbs)) for f, r in zip(files, robots) if len(r.limbs) > max_limbs]
    if too_big:
        listed = ", ".join(f"{n} ({k})" for n, k in too_big[:5]) + (" ..." if len(too_big) > 5 else "")
        raise EvalError(
            f"{robots_dir}: {len(too_big)} robot(s) have more limbs (torso included) than the model's "
            f"max_limbs = {max_limbs} tokens of {policy.name}: {listed}"
        )
    return robots


def policy_and_robots(run: str | Path, step: int | None = None, robots: str | Path | None = None,
                      limit: int | None = None) -> tuple[LoadedPolicy, Path, list[Robot]]:
    """(policy, robot folder, its robots) for the command lines: the checkpoint of `run` and the
    robots of `robots`, by default the run's own training robots (its folder and
    ``--num-robots``). Refuses robots the model cannot take (`load_robots_for`)."""
    policy = load_policy(run, step)
    train = policy.config.train
    folder = Path(robots or train.robots or BUNDLED_TRAIN)
    limit = limit or (None if robots else train.num_robots or None)
    return policy, folder, load_robots_for(policy, folder, limit)


def robots_named(robots: Sequence[Robot], names: Sequence[str], folder) -> list[Robot]:
    """The robots called `names`, in that order; EvalError naming the missing ones."""
    by_name = {r.name: r for r in robots}
    missing = [n for n in names if n not in by_name]
    if missing:
        raise EvalError(f"{folder}: no robot named {', '.join(missing)}")
    return [by_name[n] for n in names]


def make_eval_env(policy, robots, task: str | None = None, num_envs: int = 1, episode_length: int | None = None):
    """An env of `robots` for `task` (default: the run's) with the run's env settings, its
    token count = the model's; refuses a task whose inputs the model cannot take."""
    cfg = policy.config
    task = task or cfg.train.task
    if task not in TASKS:
        raise EvalError(f"--task {task!r}: choose one of {', '.join(TASKS)}")
    env_cfg = dataclasses.replace(cfg.env, episode_length=int(episode_length)) if episode_length else cfg.env
    m = policy.spec
    if (m.arch == "per_robot_mlp" or m.context_token != "none") and len(robots) != m.num_robots:
        raise EvalError(f"{policy.name} ({m.arch}, context {m.context_token}) knows its {m.num_robots} training "
                        f"robots by index; it cannot be evaluated on {len(robots)} other robots")
    has_hfield = task != "ft"
    if m.uses_hfield and not has_hfield:
        raise EvalError(f"{policy.name} was trained with a heightmap input (task {cfg.train.task}); task ft has none")
    env = make_env(list(robots), env_cfg, task, int(num_envs), max_limbs=m.max_limbs)
    if env.token_dim != m.token_dim or (m.uses_hfield and env.hfield_dim != m.hfield_dim):
        raise EvalError(f"env observations ({env.token_dim} token features, heightmap {env.hfield_dim}) do not "
                        f"match the model's ({m.token_dim}, {m.hfield_dim})")
    return env


# --------------------------------------------------------------------------------------------
# Episodes on device
# --------------------------------------------------------------------------------------------


def _chunk_path(chunks_dir, c: int) -> Path:
    return Path(chunks_dir) / f"chunk_{c:05d}.json"


def _stored_chunk(chunks_dir, c: int, settings: dict):
    """(returns, lengths) of batch c kept in chunks_dir by an evaluation of the same settings, or None."""
    if chunks_dir is None:
        return None
    path = _chunk_path(chunks_dir, c)
    if not path.is_file():
        return None
    try:
        kept = json.loads(path.read_text())
    except (OSError, ValueError):
        return None  # unreadable: run the batch again
    if kept.get("settings") != settings:
        return None
    ret_dtype, len_dtype = kept["dtypes"]
    return np.asarray(kept["returns"], ret_dtype), np.asarray(kept["lengths"], len_dtype)


class Evaluator:
    """Evaluates a policy on an env's robots, R trials each, in batches of env.num_envs envs.
    One compile, reused by every call: other trials and seeds, other checkpoints of the same
    architecture (``policy=``; the parameters are arguments of the program) and either action
    mode (``deterministic=``, by default the constructor's: an argument of the program too, so a
    protocol of mean and sampled actions compiles its episodes once).

    ``chunks_dir=`` keeps each finished batch there, so that an evaluation cut off (a device
    call's time limit) goes on where it stopped. A batch is stored with the checkpoint's name,
    the robots, task, episode length, batch size, trials, seed and action mode, and read back only
    where all of them agree: its episodes are then the ones the evaluation would run (the env's
    other settings come from the checkpoint; an env built with others needs its own folder)."""

    def __init__(self, policy, env, deterministic: bool = True, device_lock=None):
        self.policy, self.env, self.deterministic = policy, env, deterministic
        # a context manager around each device run (not the compile), e.g. a file lock that keeps
        # the evaluation from overlapping another process's timed benchmark on the same device
        self._device_lock = device_lock or contextlib.nullcontext
        act = policy.act_fn

        def act_in_mode(params_and_mode, s, obs, k):
            params, mean = params_and_mode
            return jax.lax.cond(mean, lambda: act(params, s, obs, k, True), lambda: act(params, s, obs, k, False))

        self._jit = jax.jit(make_episode_fn(act_in_mode, env))
        self._run = None
        self.compile_s = math.nan

    def _compiled(self, *args):
        if self._run is None:
            t0 = time.perf_counter()
            self._run = self._jit.lower(*args).compile()
            self.compile_s = time.perf_counter() - t0
        return self._run

    def compatible(self, policy) -> bool:
        a, b = self.policy.config, policy.config
        return self.policy.spec == policy.spec and a.ppo.obs_clip == b.ppo.obs_clip and a.ppo.norm_eps == b.ppo.norm_eps

    def __call__(self, trials: int = DEFAULT_TRIALS, seed: int = 0, policy=None,
                 deterministic: bool | None = None, chunks_dir: str | Path | None = None) -> EvalResult:
        policy = policy or self.policy
        deterministic = self.deterministic if deterministic is None else bool(deterministic)
        if not self.compatible(policy):
            raise EvalError(f"{policy.name}: another architecture than {self.policy.name}; build its own Evaluator")
        if trials < 1:
            raise EvalError(f"--trials must be >= 1 (got {trials})")
        env, K, N = self.env, self.env.num_robots, self.env.num_envs
        jobs = np.repeat(np.arange(K, dtype=np.int32), trials)  # robot of each (robot, trial)
        chunks = -(-jobs.size // N)
        padded = np.concatenate([jobs, np.zeros(chunks * N - jobs.size, np.int32)])
        key = jax.random.key(seed)
        settings = dict(policy=policy.name, robots=[r.name for r in env.template.robots], task=env.task,
                        episode_length=env.config.episode_length, num_envs=N, trials=trials, seed=seed,
                        deterministic=deterministic)
        t0 = None
        rets, lens = [], []
        for c in range(chunks):
            stored = _stored_chunk(chunks_dir, c, settings)
            if stored is not None:
                rets.append(stored[0])
                lens.append(stored[1])
                continue
            args = ((policy.params, jnp.asarray(deterministic)), policy.obs_stats, jnp.asarray(padded[c * N:(c + 1) * N]),
                    jax.random.fold_in(key, c))
            run = self._compiled(*args)
            t0 = t0 or time.perf_counter()  # the compile is not evaluation time
            with self._device_lock():
                ret, length, done = jax.device_get(run(*args))
            if not np.all(done):  # every env reaches the time limit at the latest
                raise RuntimeError("an evaluation episode did not end within the episode length")
            rets.append(ret)
            lens.append(length)
            if chunks_dir is not None:
                write_json(_chunk_path(chunks_dir, c),
                           dict(settings=settings, returns=ret.tolist(), lengths=length.tolist(),
                                dtypes=[str(ret.dtype), str(length.dtype)]))
        eval_s = time.perf_counter() - t0 if t0 else 0.0
        returns = np.concatenate(rets)[: jobs.size].reshape(K, trials)
        lengths = np.concatenate(lens)[: jobs.size].reshape(K, trials)
        return EvalResult(
            robots=tuple(r.name for r in env.template.robots), returns=returns, lengths=lengths,
            task=env.task, deterministic=deterministic, seed=seed, policy=policy.name,
            episode_length=env.config.episode_length, eval_s=eval_s, compile_s=self.compile_s,
        )


def evaluate(policy, robots: str | Path | Sequence[Robot], task: str | None = None, *,
             trials: int = DEFAULT_TRIALS, seed: int = 0, deterministic: bool = True,
             episode_length: int | None = None, limit: int | None = None, max_envs: int = 4096) -> EvalResult:
    """Evaluate on `robots` (a folder, loaded with `load_robots_for`, or the robots): build the
    env (min(K * trials, max_envs) envs) and run the trials."""
    if isinstance(robots, (str, Path)):
        robots = load_robots_for(policy, robots, limit)
    env = make_eval_env(policy, robots, task, min(len(robots) * trials, max_envs), episode_length)
    return Evaluator(policy, env, deterministic)(trials, seed)


def split_result(result: EvalResult, sizes: Sequence[int]) -> list[EvalResult]:
    """An EvalResult of concatenated robot sets cut back into one result per set (`sizes` robots
    each, in order)."""
    if sum(sizes) != len(result.robots):
        raise ValueError(f"set sizes {list(sizes)} do not add up to the {len(result.robots)} robots")
    out, start = [], 0
    for n in sizes:
        part = slice(start, start + n)
        out.append(dataclasses.replace(result, robots=result.robots[part], returns=result.returns[part],
                                       lengths=result.lengths[part]))
        start += n
    return out


def evaluate_sets(policy, sets: dict[str, str | Path], task: str | None = None, *, trials: int = DEFAULT_TRIALS,
                  seed: int = 0, deterministic: bool = True, episode_length: int | None = None,
                  limit: int | None = None, max_envs: int = 4096, device_lock=None) -> dict[str, EvalResult]:
    """Evaluate on several robot folders with one compile: the robots of all sets go into one
    padded env (switching an env's robot is a gather, so the sets share the program), are run
    as by `evaluate`, and the result is split back per set (its summary's bootstrap CI is over
    that set's robots). The env is padded to the union of the sets, so its steps cost what the
    union's template costs; each robot's dynamics are its own (the template is exact), but the
    reset noise is drawn in another layout, so trial-by-trial numbers differ from an `evaluate`
    of the set alone."""
    env, sizes = sets_env(policy, sets, task, trials=trials, episode_length=episode_length, limit=limit,
                          max_envs=max_envs)
    result = Evaluator(policy, env, deterministic, device_lock)(trials, seed)
    return dict(zip(sets, split_result(result, sizes)))


def sets_env(policy, sets: dict[str, str | Path], task: str | None = None, *, trials: int = DEFAULT_TRIALS,
             episode_length: int | None = None, limit: int | None = None, max_envs: int = 4096):
    """(env, robots per set) of `evaluate_sets`: one eval env over the robots of all the sets,
    in order, for an `Evaluator` whose results `split_result` cuts back per set."""
    robots, sizes = [], []
    for folder in sets.values():
        found = load_robots_for(policy, folder, limit)
        robots += found
        sizes.append(len(found))
    return make_eval_env(policy, robots, task, min(len(robots) * trials, max_envs), episode_length), sizes


# --------------------------------------------------------------------------------------------
# Trajectories (videos, attention analysis)
# --------------------------------------------------------------------------------------------


def rollout_trajectory(policy, env, robot_idx, steps: int, seed: int = 0, deterministic: bool = True) -> dict:
    """One episode per env (env i on robot robot_idx[i]) of up to `steps` control steps, every
    step recorded, as numpy: qpos (T+1, N, nq) (the state before each step and after the last),
    tokens (T+1, N, L, F) normalised as the policy saw them, obs_padding_mask (N, L), hfield
    (T+1, N, H) raw, reward (T, N), alive (T+1, N) (False from the step after the episode's
    end: auto-reset states are not part of it), terrain (N, ...) the physics elevation data,
    limb_parent (N, L) and robot_idx (N,) (the model's `RobotStructure`)."""
    act = policy.act_fn
    ppo = policy.config.ppo
    probs = jnp.full((env.num_robots,), 1.0 / env.num_robots)
    robot_idx = jnp.asarray(robot_idx, jnp.int32)

    def run(params, obs_stats, key):
        reset_key, loop_key = jax.random.split(key)
        state = env.reset(reset_key, probs, robot_idx=robot_idx)

        def record(state):
            return dict(qpos=state.data.qpos, tokens=normalize(obs_stats, state.obs.tokens, ppo.obs_clip, ppo.norm_eps),
                        hfield=state.obs.hfield)

        def step(carry, k):
            state, alive = carry
            actions = act(params, obs_stats, state.obs, k, deterministic)
            before = record(state)
            state = env.step(state, actions, probs)
            out = dict(before, reward=jnp.where(alive, state.reward, 0.0), alive=alive)
            return (state, alive & ~(state.terminated | state.truncated)), out

        alive0 = jnp.ones((env.num_envs,), bool)
        (last, alive), tr = jax.lax.scan(step, (state, alive0), jax.random.split(loop_key, steps))
        end = record(last)
        out = {k: jnp.concatenate([tr[k], end[k][None]]) for k in end}
        out["alive"] = jnp.concatenate([tr["alive"], alive[None]])
        out["reward"] = tr["reward"]
        out["obs_padding_mask"] = state.obs.obs_padding_mask
        out["limb_parent"] = state.obs.limb_parent
        out["terrain"] = state.terrain
        return out

    out = jax.device_get(jax.jit(run)(policy.params, policy.obs_stats, jax.random.key(seed)))
    out = {k: np.asarray(v) for k, v in out.items()}
    out["robot_idx"] = np.asarray(robot_idx)
    return out


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def _print_table(result: EvalResult, summary: dict, out=print) -> None:
    rows = result.per_robot()
    width = max(12, *(len(r["robot"]) for r in rows))
    out(f"{'robot':<{width}}  {'return':>10}  {'± std':>8}  {'length':>7}")
    for r in rows:
        out(f"{r['robot']:<{width}}  {r['return_mean']:>10.2f}  {r['return_std']:>8.2f}  {r['length_mean']:>7.1f}")
    out(f"{summary['policy']} on {summary['robots']} robots x {summary['trials']} trials, task {summary['task']}, "
        f"{'deterministic' if summary['deterministic'] else 'stochastic'}: mean return {summary['return_mean']:.2f} "
        f"(95% CI {summary['return_ci_low']:.2f} .. {summary['return_ci_high']:.2f}), mean episode length "
        f"{summary['length_mean']:.1f}; {summary['eval_s']:.1f} s on device (+ {summary['compile_s']:.1f} s compile)")


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mmjax.eval", description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="training run folder, or one checkpoint RUN/checkpoints/STEP")
    p.add_argument("--step", type=int, default=None, help="checkpoint (iterations done); default: the latest")
    p.add_argument("--robots", default=None, help="robot folder; default: the run's training robots")
    p.add_argument("--task", default=None, help="ft, vt, obstacles, cylinders, escape; default: the run's")
    p.add_argument("--trials", type=int, default=DEFAULT_TRIALS, help="episodes per robot")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stochastic", action="store_true", help="sample actions (dropout on) instead of the mean")
    p.add_argument("--episode-length", type=int, default=None, help="default: the run's (1000)")
    p.add_argument("--limit", type=int, default=None, help="only the first N robots of the folder")
    p.add_argument("--max-envs", type=int, default=4096, help="envs per batch (more trials run in several)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--out", default=None, help="write per-robot results to FILE.csv (or everything to FILE.json)")
    args = p.parse_args(argv)
    for name in ("trials", "max_envs", "episode_length", "limit"):
        v = getattr(args, name)
        if v is not None and v < 1:
            print(f"error: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2

    policy, _, robots = policy_and_robots(args.run, args.step, args.robots, args.limit)
    result = evaluate(policy, robots, args.task, trials=args.trials, seed=args.seed, deterministic=not args.stochastic,
                      episode_length=args.episode_length, max_envs=args.max_envs)
    summary = result.summary(seed=args.seed)
    if args.out:
        if args.out.endswith(".json"):
            write_json(args.out, result.to_dict())
        else:
            write_records(args.out, result.per_robot())
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        _print_table(result, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
