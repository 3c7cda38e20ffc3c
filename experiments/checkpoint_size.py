"""What a training run's checkpoint weighs: the carry's arrays in memory, part by part, and the
Orbax checkpoint on disk after some env steps (so contacts and solver rows are filled), which is
what a resume on another machine must move (BENCHMARKS.md, "What a resume of the default run must
move between machines").

    python experiments/checkpoint_size.py --robots ../shared/unimals_100/train [--preset default] [--steps 20]

The env steps take random actions in [-1, 1]; the training state is the fresh one (its parameters
and Adam moments have their trained sizes, not their trained values).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mmjax import train
from mmjax.checkpoint import Checkpointer, to_saveable
from mmjax.errors import reports_user_errors
from mmjax.files import folder_bytes
from mmjax.run import build_run, programs

MIB = 2**20


def parts(carry, depth: int = 2, expand: str = "env/data/_impl", stored: bool = False) -> dict[str, int]:
    """Bytes per subtree of the carry in memory (PRNG keys as their raw words, empty arrays left
    out) or, ``stored``, of what a checkpoint of it stores (`to_saveable`: without the physics
    the next step recomputes), `depth` path parts deep; below `expand`, per leaf."""
    out: dict[str, int] = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(to_saveable(carry, lean=stored))[0]:
        name = jax.tree_util.keystr(path, simple=True, separator="/")
        keep = expand.count("/") + 2 if name.startswith(expand + "/") else depth
        key = "/".join(name.split("/")[:keep])
        out[key] = out.get(key, 0) + int(np.size(leaf)) * np.dtype(leaf.dtype).itemsize
    return out


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", required=True)
    p.add_argument("--preset", default="default")
    p.add_argument("--steps", type=int, default=20, help="env steps with random actions before the save")
    p.add_argument("--top", type=int, default=12, help="largest parts listed")
    args = p.parse_args(argv)
    run = build_run(train.parse_args(["--preset", args.preset, "--robots", args.robots]).config)
    carry = programs(run).first(run.cfg.seed)
    sizes = parts(carry)
    total = sum(sizes.values())
    print(f"the {args.preset} preset's carry, {run.cfg.ppo.num_envs} envs of {run.env.num_robots} robots: "
          f"{total / MIB:.1f} MiB in memory")
    for name, n in sorted(sizes.items(), key=lambda kv: -kv[1])[: args.top]:
        print(f"  {n / MIB:9.2f} MiB  {name}")
    kept = sum(parts(carry, stored=True).values())
    print(f"of it a checkpoint stores {kept / MIB:.1f} MiB (the physics the next step recomputes left out)")

    env, state = run.env, carry.env
    probs = jnp.full((env.num_robots,), 1.0 / env.num_robots)
    step = jax.jit(env.step)
    t0 = time.time()
    for i in range(args.steps):
        actions = jax.random.uniform(jax.random.PRNGKey(i), state.obs.act_padding_mask.shape, minval=-1, maxval=1)
        state = step(state, actions, probs)
    jax.block_until_ready(state)
    print(f"{args.steps} env steps in {time.time() - t0:.0f} s (compile included)")

    folder = Path(tempfile.mkdtemp(prefix="mmjax-ckpt-size-"))
    try:
        saver = Checkpointer(folder / "checkpoints", keep=1)
        saver.save(0, carry.replace(env=state), {"iteration": 0})
        saver.close()
        on_disk = folder_bytes(folder / "checkpoints")
        print(f"Orbax checkpoint on disk: {on_disk / 1e6:.1f} MB ({on_disk / MIB:.1f} MiB), "
              f"{on_disk / total:.3f} of the carry in memory")
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
