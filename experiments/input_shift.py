"""Why a policy fails on a robot set: its inputs, or its bodies? Under a checkpoint's observation
statistics, per set and per robot:

    python experiments/input_shift.py --run RUN --sets train=DIR test=DIR [--settle-steps 60] \
        [--returns test=zero_shot/per_robot/LABEL_test_deterministic.csv] [--task T] [--limit N]

* the reset observation's tokens normalised as the policy sees them, ``(x - mean) / sqrt(var +
  eps)`` per token slot: how many feature values lie 5 or more running standard deviations off
  the training robots' and how many at the clip (``ppo.obs_clip``), and the features they are in.
  The statistics are kept per token slot, so a feature constant over the training robots in a
  slot (variance ~0) puts any other value of a new robot at the clip.
* with ``--settle-steps T``, the torso's height above the ground after T zero-action env steps
  over its fall reference (the env's initial torso height; the episode ends at the task's fall
  ratio of it): whether the bodies stand by themselves as the training robots do.
* with ``--returns NAME=CSV`` (a ``zero_shot.py`` per-robot file), each robot's return and
  episode length beside its counts.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from mmjax.envs.observations import TOKEN_SLICES  # noqa: E402
from mmjax.eval import load_robots_for, make_eval_env, named_path  # noqa: E402
from mmjax.policy import load_policy  # noqa: E402
from mmjax.ppo import normalize  # noqa: E402

FEATURE_OF = {i: name for name, sl in TOKEN_SLICES.items() for i in range(sl.start, sl.stop)}


def normalised_tokens(policy, env):
    """(|z| of every token feature (K, L, 52), valid-token mask (K, L)) at a reset, env k on robot k."""
    k = env.num_robots
    state = env.reset(jax.random.key(0), jnp.full((k,), 1.0 / k), robot_idx=np.arange(k))
    z = normalize(policy.obs_stats, state.obs.tokens, np.inf, policy.config.ppo.norm_eps)  # as the policy, unclipped
    return np.abs(np.asarray(z)), ~np.asarray(state.obs.obs_padding_mask), state


def settle_ratios(env, state, steps: int):
    """(torso height above the ground over the fall reference after `steps` zero-action steps,
    whether the episode ended before) per env; an ended env's ratio is NaN (it restarted, maybe
    on another robot)."""
    k = env.num_robots
    probs, zeros = jnp.full((k,), 1.0 / k), jnp.zeros(state.obs.act_padding_mask.shape, jnp.float32)
    step = jax.jit(lambda s: env.step(s, zeros, probs))
    ended = np.zeros(k, bool)
    for _ in range(steps):
        state = step(state)
        ended |= np.asarray(state.terminated | state.truncated)
    ratio = np.asarray(env.torso_height(state.data, state.terrain) / env.fall_reference[state.robot_idx])
    return np.where(ended, np.nan, ratio), ended


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="run folder or checkpoint RUN/checkpoints/STEP")
    p.add_argument("--sets", nargs="+", required=True, type=named_path, help="robot folders as NAME=DIR")
    p.add_argument("--settle-steps", type=int, default=0, help="zero-action env steps (0: skip)")
    p.add_argument("--returns", nargs="*", default=[], type=named_path, help="zero_shot.py per-robot files as NAME=CSV")
    p.add_argument("--task", default=None, help="default: the run's own task")
    p.add_argument("--limit", type=int, default=None, help="only the first N robots of every set")
    p.add_argument("--per-robot", action="store_true", help="a line per robot too")
    args = p.parse_args(argv)

    sets, returns = dict(args.sets), dict(args.returns)
    policy = load_policy(args.run)
    clip = policy.config.ppo.obs_clip
    print(f"{policy.name}: token features normalised by its running statistics (clip {clip:g})")
    for name, folder in sets.items():
        robots = load_robots_for(policy, folder, args.limit)
        env = make_eval_env(policy, robots, args.task, len(robots))
        z, valid, state = normalised_tokens(policy, env)
        far, clipped = (z >= 5) & valid[..., None], (z >= clip) & valid[..., None]  # (K, L, 52)
        far_k, clipped_k = far.sum((1, 2)), clipped.sum((1, 2))  # per robot
        worst = sorted({FEATURE_OF[i] for i in np.nonzero(clipped.any((0, 1)))[0]})
        settled, fell = settle_ratios(env, state, args.settle_steps) if args.settle_steps else (None, None)
        line = (f"{name}: {len(robots)} robots, {int(valid.sum())} limb tokens; values >= 5 sd {int(far.sum())}, at the "
                f"clip {int(clipped.sum())} ({clipped.any(-1).sum() / valid.sum():.1%} of tokens, robots with any: "
                f"{int((clipped_k > 0).sum())})")
        if settled is not None:
            line += (f"; with zero actions {int(fell.sum())} fell within {args.settle_steps} steps, the others' torso "
                     f"height / fall reference then: mean {np.nanmean(settled):.2f}, min {np.nanmin(settled):.2f} "
                     f"(fall at {env.fall_ratio:g})")
        print(line)
        if worst:
            print(f"   features at the clip: {', '.join(worst)}")
        per = {r["robot"]: r for r in csv.DictReader(returns[name].read_text().splitlines())} if name in returns else {}
        if args.per_robot or per:
            for k, robot in enumerate(robots):
                text = f"   {robot.name:>28}: >= 5 sd {int(far_k[k]):3d}, at the clip {int(clipped_k[k]):3d}"
                if settled is not None:
                    text += ", fell with zero actions" if fell[k] else f", settled {settled[k]:.2f}"
                if robot.name in per:
                    text += f"; return {float(per[robot.name]['return_mean']):8.1f}, length {float(per[robot.name]['length_mean']):5.0f}"
                print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
