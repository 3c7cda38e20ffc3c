"""The known CPU hazard, as a program to run under a given JAX: a jitted ``lax.scan`` of control
steps over a vmapped ``lax.scan`` of ``mjx.step`` (batch 64, a 10-limb robot with self-collision
off), called several times. Under jax 0.10.2 it was once seen to hang on the second call with
the CPU idle; a faulthandler dump after --hang-s seconds makes a hang end with a traceback.

    python experiments/jax_cpu_hang.py [--calls 3] [--hang-s 240]

Prints the JAX version, XLA_FLAGS and the seconds of every call; exits 0 when all calls return.
"""

from __future__ import annotations

import argparse
import faulthandler
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import mmjax  # noqa: E402, F401  (sets mmjax's XLA flags before JAX starts)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
from mujoco import mjx  # noqa: E402

from unimals.robot import load_robot_dir, native_mjcf  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robots", default=str(Path(__file__).resolve().parents[1] / "unimals" / "data" / "train"))
    p.add_argument("--limbs", type=int, default=10)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--control-steps", type=int, default=10)
    p.add_argument("--calls", type=int, default=3)
    p.add_argument("--hang-s", type=int, default=240, help="dump tracebacks and exit after this long")
    args = p.parse_args()
    faulthandler.dump_traceback_later(args.hang_s, exit=True)

    robot = next(r for r in load_robot_dir(args.robots) if len(r.limbs) == args.limbs)
    m = mujoco.MjModel.from_xml_string(native_mjcf(robot, ground_z=1.0))
    floor = m.geom_bodyid == 0  # robot geoms collide with the floor only
    m.geom_contype[:], m.geom_conaffinity[:] = 1, 0
    m.geom_contype[floor], m.geom_conaffinity[floor] = 0, 1
    model, n = mjx.put_model(m), args.envs
    data = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), mjx.make_data(m))

    @jax.jit
    def run(data, key):
        def control_step(d, k):
            def one(d, u):
                return jax.lax.scan(lambda x, _: (mjx.step(model, x), None), d.replace(ctrl=u), None, length=4)[0]

            return jax.vmap(one)(d, jax.random.uniform(k, (n, m.nu), minval=-1, maxval=1)), None

        return jax.lax.scan(control_step, data, jax.random.split(key, args.control_steps))[0]

    print(f"jax {jax.__version__}, XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}, robot {robot.name} "
          f"({len(robot.limbs)} limbs), {n} envs", flush=True)
    for i in range(args.calls):
        t = time.perf_counter()
        data = jax.block_until_ready(run(data, jax.random.PRNGKey(i)))
        print(f"call {i}: {time.perf_counter() - t:.2f} s", flush=True)
    print("all calls returned")


if __name__ == "__main__":
    main()
