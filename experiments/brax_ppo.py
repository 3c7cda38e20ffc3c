"""Brax's own PPO (MLP policy and value networks) on the multi-robot UNIMAL env: the outside
baseline, scored the way mmjax's trainer scores its runs.

    pip install -e ".[brax]"
    python experiments/brax_ppo.py --robots ../shared/unimals_100/train --task ft \\
        --num-timesteps 5242880 --num-evals 17 --out runs/brax_ppo_ft
    python -m mmjax.metrics compare runs/brax_ppo_ft runs/mlp_ft --labels "Brax PPO" "mmjax MLP" --out cmp.png

The env is `mmjax.brax_env.UnimalEnv` with the flat observation (the vector of mmjax's MLP
baselines), given to ``brax.training.agents.ppo.train`` through ``wrap_for_brax_training``: Brax's
rollout, GAE, losses, observation normaliser and networks, nothing of mmjax's PPO. Robots of new
episodes are drawn uniformly (Brax has no robot balancing). The default shape is mmjax's default
preset's: 2048 envs x 40 steps per update, 8 epochs of 16 minibatches of 5120 samples, discount
0.99, GAE 0.95, clipping 0.2, learning rate 3e-4, gradient norm 0.5. Brax rounds the budget up to
whole epochs of updates: with 81 920 steps per update, 5 242 880 steps and 17 evaluations are 16
epochs of 4 updates exactly (64 iterations of mmjax's default preset).

OUT/metrics.csv has one row per Brax epoch (``--num-evals`` of them, the first before training)
with the columns of a ``python -m mmjax.train`` run, so mmjax's plots read it:

* ``reference_mean_return``: per robot the mean raw return of its last 10 completed TRAINING
  episodes, averaged over all robots (NaN until every robot has one), computed by mmjax's own
  functions (`mmjax.rollout.update_episode_stats`, `episode_metrics`) from every episode that ends
  in Brax's rollouts (sent to the host with ``jax.debug.callback``); also ``mean_return``,
  ``robot_return`` per robot (``return/NAME``), ``episodes`` (since the last row);
* ``eval_return`` / ``eval_length``: every robot ``--eval-trials`` whole episodes from reset with
  the current policy (`mmjax.rollout.make_episode_fn` on the trainer's batched env, actions
  sampled unless ``--deterministic-eval``), the mean over robots of their mean raw return: the
  trainer's ``--eval-every`` figure;
* ``env_steps``, ``time_s`` (wall time since the first row, Brax's compile of its training
  epoch included, the evaluations excluded).

Brax's own metrics (``--brax-eval``: its Evaluator, one episode per env on random robots) go to
OUT/brax_metrics.jsonl; the last evaluation per robot to OUT/eval_per_robot.csv; the arguments to
OUT/config.json.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # runnable as a script from anywhere
    sys.path.insert(0, str(REPO))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from mmjax.brax_env import UnimalEnv, flat_observation, wrap_for_brax_training  # noqa: E402
from mmjax.config import TASKS, EnvConfig  # noqa: E402
from mmjax.envs import make_env, template_for  # noqa: E402
from mmjax.metrics import MetricsLogger, flatten_metrics  # noqa: E402
from mmjax.rollout import episode_metrics, init_episode_stats, make_episode_fn, update_episode_stats  # noqa: E402
from unimals.robot import BUNDLED_TRAIN, RobotError, load_robot_dir  # noqa: E402


def parse_args(argv):
    p = argparse.ArgumentParser(prog="experiments/brax_ppo.py", description=__doc__.split("\n\n")[0])
    a = p.add_argument
    a("--robots", default=str(BUNDLED_TRAIN), help="robot folder (xml/NAME.xml, metadata/NAME.json)")
    a("--num-robots", type=int, default=0, help="the first N robots of the folder (0: all)")
    a("--task", default="ft", choices=TASKS)
    a("--episode-length", type=int, default=1000)
    a("--out", required=True, help="output folder")
    a("--seed", type=int, default=0)
    a("--num-timesteps", type=int, default=5_242_880, help="env steps of training (the budget)")
    a("--num-envs", type=int, default=2048)
    a("--unroll-length", type=int, default=40)
    a("--batch-size", type=int, default=128, help="unrolls per minibatch (Brax's batch_size)")
    a("--num-minibatches", type=int, default=16)
    a("--num-updates-per-batch", type=int, default=8, help="epochs over each batch")
    a("--learning-rate", type=float, default=3e-4)
    a("--entropy-cost", type=float, default=0.0)
    a("--discounting", type=float, default=0.99)
    a("--gae-lambda", type=float, default=0.95)
    a("--clipping-epsilon", type=float, default=0.2)
    a("--max-grad-norm", type=float, default=0.5)
    a("--reward-scaling", type=float, default=1.0)
    a("--no-normalize-observations", action="store_true")
    a("--policy-hidden", type=int, nargs="+", default=[256, 256, 256])
    a("--value-hidden", type=int, nargs="+", default=[256, 256, 256, 256, 256])
    a("--num-evals", type=int, default=17, help="rows of metrics.csv (Brax's num_evals; the first before training)")
    a("--eval-trials", type=int, default=1, help="whole episodes per robot in each evaluation")
    a("--deterministic-eval", action="store_true", help="evaluate the policy's mean action (default: sampled)")
    a("--brax-eval", action="store_true", help="also run Brax's own Evaluator (OUT/brax_metrics.jsonl)")
    a("--num-brax-eval-envs", type=int, default=128)
    args = p.parse_args(argv)
    if (args.batch_size * args.num_minibatches) % args.num_envs:
        p.error("--batch-size x --num-minibatches must be a multiple of --num-envs (Brax's PPO requires it)")
    return args


class EpisodeLog:
    """Every training episode that ends, per robot: the host side of ``jax.debug.callback``, and
    mmjax's per-robot windows of the last 10 episodes over them."""

    def __init__(self, num_robots: int):
        self.stats = init_episode_stats(num_robots)
        self.pending: list[tuple[np.ndarray, ...]] = []

    def record(self, robot, ret, length, done, terminated):
        done = np.asarray(done, bool).reshape(-1)
        if done.any():
            self.pending.append(tuple(np.asarray(x).reshape(-1)[done] for x in (robot, ret, length, terminated)))

    def metrics(self) -> dict:
        """The trainer's episode metrics over the episodes recorded since the last call."""
        jax.effects_barrier()  # every callback of the finished epoch has run
        # one placeholder that is not an episode, so that an epoch without any is no special case
        parts = [(np.zeros(1, np.int32), np.zeros(1, np.float32), np.zeros(1, np.int32), np.zeros(1, bool))]
        robot, ret, length, terminated = (np.concatenate(x) for x in zip(*parts, *self.pending))
        self.pending = []
        done = np.arange(robot.size) > 0
        self.stats = update_episode_stats(self.stats, robot, ret, length, done)
        episodes = dict(robot=robot, ret=ret, length=length, done=done, terminated=terminated, counters={})
        return episode_metrics(episodes, self.stats)


def recording(env, log: EpisodeLog):
    """The batched env with every step's finished episodes sent to ``log`` (phase-cut first
    episodes left out, as the trainer leaves them out)."""
    from brax.envs.base import Wrapper

    class RecordEpisodes(Wrapper):
        def step(self, state, action):
            state = self.env.step(state, action)
            info = state.info
            done = (state.done > 0) & ~info["phase_cut"]
            jax.debug.callback(log.record, info["episode_robot"], info["episode_return"], info["episode_length"],
                               done, done & (info["truncation"] == 0))
            return state

    return RecordEpisodes(env)


def device_put_replicated(tree, devices):
    """What ``jax.device_put_replicated`` did: one copy of every array per device, stacked on a
    new leading axis that is sharded over ``devices`` (the layout ``jax.pmap`` takes)."""
    mesh = jax.sharding.Mesh(np.asarray(devices), ("replica",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("replica"))
    return jax.tree.map(lambda x: jax.device_put(jnp.stack([x] * len(devices)), sharding), tree)


def restore_device_put_replicated() -> None:
    """Brax 0.14.2's trainers call ``jax.device_put_replicated``, deprecated in JAX 0.9 and gone
    from JAX 0.11, the GPU image's (Brax's repository has replaced the call since its release):
    put it back where the installed JAX lacks it."""
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = device_put_replicated


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    restore_device_put_replicated()
    try:
        from brax.training.agents.ppo import networks as ppo_networks
        from brax.training.agents.ppo import train as brax_ppo
    except ImportError:
        print("error: Brax is not installed (pip install -e \".[brax]\")", file=sys.stderr)
        return 2
    try:
        robots = load_robot_dir(args.robots, limit=args.num_robots or None)
    except (RobotError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(vars(args), indent=2))

    env_cfg = EnvConfig(episode_length=args.episode_length)
    template = template_for(robots, env_cfg, args.task)
    env = UnimalEnv(template, env_cfg, args.task, obs="flat")
    names, K = env.robot_names, env.num_robots
    log = EpisodeLog(K)

    def wrap(e, **kw):  # the training env records its episodes; Brax's eval env (its own instance) does not
        batched = wrap_for_brax_training(e, **kw)
        return recording(batched, log) if e is env else batched

    # The trainer's evaluation: each robot eval_trials whole episodes on the trainer's env.
    R = args.eval_trials
    eval_env = make_env(template, env_cfg, args.task, K * R)
    robot_idx = jnp.repeat(jnp.arange(K, dtype=jnp.int32), R)
    eval_key = jax.random.fold_in(jax.random.key(args.seed), 0xE7A1)
    evaluate = {}  # the jitted episode runner, made on the first call (it needs Brax's make_policy)

    metrics_log = MetricsLogger(out, tensorboard=False)
    clock = dict(start=None, eval_s=0.0, rows=0)

    def policy_params_fn(step, make_policy, params):
        """Brax calls it before training and after every epoch: one row of metrics.csv."""
        now = time.time()
        clock["start"] = clock["start"] or now  # the first call comes right before training
        train_s = now - clock["start"] - clock["eval_s"]
        if not evaluate:
            def act(p, _stats, obs, key):
                return make_policy(p, deterministic=args.deterministic_eval)(flat_observation(obs), key)[0]

            evaluate["run"] = jax.jit(make_episode_fn(act, eval_env))
        # strong types: Brax's parameters before training are partly weak-typed, after it not,
        # and a weak/strong difference alone would compile the evaluation twice
        params = jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.asarray(x).dtype), params)
        ret, length, _ = jax.device_get(evaluate["run"](params, None, robot_idx, eval_key))
        per_robot = ret.reshape(K, R).mean(axis=1)
        m = jax.device_get(log.metrics())
        row = {"iteration": clock["rows"], "env_steps": int(step), "time_s": train_s}
        row.update(flatten_metrics(dict(m, eval_return=per_robot.mean(), eval_length=length.mean()), names))
        metrics_log.log(row)
        clock["rows"] += 1
        with open(out / "eval_per_robot.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["robot", "eval_return", "env_steps"])
            w.writerows([n, float(r), int(step)] for n, r in zip(names, per_robot))
        print(f"env steps {int(step):>10,}  reference_mean_return {row['reference_mean_return']:8.2f}  "
              f"eval_return {row['eval_return']:8.2f}  eval_length {row['eval_length']:6.1f}", flush=True)
        clock["eval_s"] += time.time() - now

    def progress_fn(step, metrics):
        with open(out / "brax_metrics.jsonl", "a") as f:
            f.write(json.dumps({"env_steps": int(step), **{k: float(v) for k, v in metrics.items()}}) + "\n")

    network_factory = lambda obs_size, act_size, **kw: ppo_networks.make_ppo_networks(  # noqa: E731
        obs_size, act_size, policy_hidden_layer_sizes=tuple(args.policy_hidden),
        value_hidden_layer_sizes=tuple(args.value_hidden), **kw)
    brax_ppo.train(
        environment=env,
        eval_env=UnimalEnv(template, env_cfg, args.task, obs="flat"),
        wrap_env_fn=wrap,
        num_timesteps=args.num_timesteps,
        episode_length=env.episode_length,
        num_envs=args.num_envs,
        unroll_length=args.unroll_length,
        batch_size=args.batch_size,
        num_minibatches=args.num_minibatches,
        num_updates_per_batch=args.num_updates_per_batch,
        learning_rate=args.learning_rate,
        entropy_cost=args.entropy_cost,
        discounting=args.discounting,
        gae_lambda=args.gae_lambda,
        clipping_epsilon=args.clipping_epsilon,
        max_grad_norm=args.max_grad_norm,
        reward_scaling=args.reward_scaling,
        normalize_observations=not args.no_normalize_observations,
        network_factory=network_factory,
        num_evals=args.num_evals,
        run_evals=args.brax_eval,
        num_eval_envs=args.num_brax_eval_envs,
        seed=args.seed,
        progress_fn=progress_fn,
        policy_params_fn=policy_params_fn,
    )
    metrics_log.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
