"""Robots on generated terrain, MJX against MuJoCo C (``python -m mmjax.envs check-terrain``).

The template checker (`mmjax.equivalence`) compares flat-floor and self-contact physics exactly.
On a height field the two libraries use different collision algorithms (C: up to 50 contacts per
geom from its general convex collider on each prism; MJX: its own prism routine with a fixed
contact budget), so contact sets are not expected to be equal and exact per-state equality is
not the criterion. What must agree is the physics a robot meets: where and how deep it touches
the terrain, and where it comes to rest. Per env:

1. the robot is dropped onto a random place of a freshly generated terrain of the task (x away
   from the flat start, so it lands on hills, steps, rubble, blocks or the bowl), torso
   ``drop_height`` m above the highest cell in a 1.2 m square under it;
2. both libraries run the same model (the template compiled for that robot, with the env's
   elevation data) from the same state with zero control for ``steps`` control steps
   (x frame skip physics steps);
3. reported per env: the per-geom terrain penetration at the first state where both have
   terrain contacts (deepest contact per geom, MJX vs C), the torso position after settling in
   both, and the resting torso height above the local ground.

Pass criteria (per env): both libraries find terrain contacts; at the first state where both
touch, the deepest penetration per geom agrees within ``depth_tol`` (the collision geometry);
``after_contact`` control steps later the torso positions agree within ``pos_tol`` (the contact
response); the robot does not fall through (torso above the ground under it, in both). The
settled positions at the end are reported as a figure, not a criterion: a robot landing on the
0.1 m ramp of a block edge or the rim of a cylinder raster tips one way or the other, and float32
MJX against float64 C is enough to decide which.
"""

from __future__ import annotations

import copy
import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mmjax import physics
from mmjax.config import EnvConfig
from mmjax.envs.core import TORSO, make_env


@dataclasses.dataclass(frozen=True)
class TerrainCheck:
    task: str
    robot: str
    x: float
    y: float
    ground: float  # terrain height under the final torso (MJX)
    mjx_torso: tuple[float, float, float]
    c_torso: tuple[float, float, float]
    torso_gap: float  # |MJX - C| of the settled torso position (m), a figure
    torso_gap_after_contact: float  # |MJX - C| of the torso position after_contact steps after first contact
    rest_height_mjx: float  # torso z - ground under it
    rest_height_c: float
    first_contact_step: int  # physics step where both first had terrain contacts (-1: never)
    depth_gap: float  # largest |MJX - C| of the deepest terrain penetration per geom (m)
    mjx_contacts: int
    c_contacts: int
    passed: bool


@functools.partial(jax.jit, static_argnames=("steps", "frame_skip", "terrain_geom"))
def _settle(stacked, k, h, d, *, steps: int, frame_skip: int, terrain_geom: int):
    """The env's own physics (`mmjax.physics`) for robot k on elevation data h, a batch of one:
    `steps` control steps of zero control from `d`'s (qpos, qvel) (each step computes its
    forward dynamics first, so no forward of its own is needed); per step the deepest terrain
    penetration of every geom, the number of terrain contacts and the torso position. One jitted
    program (eager MJX compiles op by op: minutes), at module level so that tasks with the same
    template (obstacles and cylinders) share its compile."""
    idx, h = k[None], h[None]

    def body(d, _):
        d = physics.step(stacked, idx, d, d.ctrl, frame_skip, h)
        c = jax.tree.map(lambda x: x[0], d._impl.contact)
        on_terrain = (c.geom[:, 0] == terrain_geom) | (c.geom[:, 1] == terrain_geom)
        active = (c.dist < c.includemargin) & on_terrain
        other = jnp.where(c.geom[:, 0] == terrain_geom, c.geom[:, 1], c.geom[:, 0])
        depth = jnp.full((stacked.ngeom,), jnp.inf).at[other].min(jnp.where(active, c.dist, jnp.inf))
        return d, (depth, active.sum(), d.xpos[0, TORSO])

    return jax.lax.scan(body, d, None, length=steps)


def check(robots, task: str, *, num_envs: int = 4, steps: int = 50, seed: int = 0, drop_height: float = 0.1,
          after_contact: int = 5, pos_tol: float = 0.02, depth_tol: float = 0.005) -> list[TerrainCheck]:
    if task == "ft":
        raise ValueError("check-terrain needs a terrain task (vt, obstacles, cylinders, escape)")
    env = make_env(robots, EnvConfig(), task, num_envs)
    tpl, spec = env.template, env.spec
    rng = np.random.default_rng(seed)
    key = jax.random.PRNGKey(seed)
    terrains = np.asarray(jax.jit(env._new_terrain, static_argnums=1)(key, num_envs))
    robot_idx = (np.arange(num_envs) * env.num_robots) // num_envs if num_envs <= env.num_robots else np.arange(num_envs) % env.num_robots
    frame_skip = env.config.frame_skip
    terrain_geom = mujoco.mj_name2id(tpl.mj_model, mujoco.mjtObj.mjOBJ_GEOM, "terrain")

    lookup = jax.jit(lambda h, r, c: spec.lookup(h, r, c))
    grid = np.linspace(-0.6, 0.6, 7)
    square = np.stack(np.meshgrid(grid, grid, indexing="ij"), -1).reshape(-1, 2)  # 49 offsets

    def cell_height(h, x, y):
        r, c = spec.cell(jnp.asarray(x), jnp.asarray(y))
        return float(lookup(h, r, c))

    def heights(h, x, y):
        """Ground height at (x, y) and at the 7 x 7 points of the 1.2 m square around it, in one
        device call (one compile: the 50 points have a fixed shape)."""
        pts = np.concatenate([[[0.0, 0.0]], square]) + (x, y)
        r, c = spec.cell(jnp.asarray(pts[:, 0]), jnp.asarray(pts[:, 1]))
        z = np.asarray(lookup(h, r, c))
        return float(z[0]), z[1:]

    def drop_pose(h):
        """A place away from the flat start where the ground under the robot is not flat (a
        hill, step, rubble, block edge or bump), so the drop lands on the terrain's relief."""
        for _ in range(200):
            if task == "escape":
                radius, phi = rng.uniform(3.0, 20.0), rng.uniform(0, 2 * np.pi)
                x, y = radius * np.cos(phi), radius * np.sin(phi)
            else:
                x, y = rng.uniform(5.0, 40.0), rng.uniform(-10.0, 10.0)
            centre, around = heights(h, x, y)
            # the torso over the highest ground of the square, so no part falls far (a 2 m fall
            # off a block edge is an impact at 6 m/s, where the trajectories part at once)
            if around.max() - around.min() > 0.05 and centre >= around.max() - 0.05:
                break
        return x, y, float(around.max())

    results = []
    for i in range(num_envs):
        k = int(robot_idx[i])
        robot = tpl.robots[k]
        h = jnp.asarray(terrains[i])
        x, y, top = drop_pose(h)
        native = copy.deepcopy(tpl.mj_models[k])
        native.hfield_data[:] = terrains[i]
        qpos = np.array(native.qpos0)
        qpos[0], qpos[1] = x, y
        qpos[2] = top + robot.torso_height + drop_height
        d_c = mujoco.MjData(native)
        d_c.qpos[:] = qpos
        mujoco.mj_forward(native, d_c)

        d0 = physics.batch_data(tpl, 1).replace(qpos=jnp.asarray(qpos, jnp.float32)[None])
        d_m, (depth_m, ncon_m, torso_m) = _settle(env.stacked, jnp.int32(k), h, d0, steps=steps, frame_skip=frame_skip,
                                                  terrain_geom=terrain_geom)
        depth_m, ncon_m, torso_m = np.asarray(depth_m), np.asarray(ncon_m), np.asarray(torso_m, np.float64)

        c_depth = np.full((steps, native.ngeom), np.inf)
        c_ncon = np.zeros(steps, int)
        torso_c = np.zeros((steps, 3))
        for s in range(steps):
            for _ in range(frame_skip):
                mujoco.mj_step(native, d_c)
            for j in range(d_c.ncon):
                g1, g2 = d_c.contact.geom1[j], d_c.contact.geom2[j]
                if terrain_geom not in (g1, g2) or d_c.contact.dist[j] >= d_c.contact.includemargin[j]:
                    continue
                other = g2 if g1 == terrain_geom else g1
                c_depth[s, other] = min(c_depth[s, other], d_c.contact.dist[j])
                c_ncon[s] += 1
            torso_c[s] = d_c.xpos[TORSO]

        both = np.nonzero((ncon_m > 0) & (c_ncon > 0))[0]
        first = int(both[0]) if len(both) else -1
        depth_gap = 0.0
        if first >= 0:
            a, b = depth_m[first], c_depth[first]
            hit = np.isfinite(a) & np.isfinite(b)
            depth_gap = float(np.abs(a[hit] - b[hit]).max()) if hit.any() else 0.0
            # a geom touching on one side only must be barely touching on that side
            only = np.isfinite(a) ^ np.isfinite(b)
            if only.any():
                depth_gap = max(depth_gap, float(np.abs(np.where(np.isfinite(a), a, b)[only]).max()))
        p_m = np.asarray(d_m.xpos[0, TORSO], np.float64)
        p_c = np.array(d_c.xpos[TORSO])
        ground = max(0.0, cell_height(h, p_m[0], p_m[1]))
        ground_c = max(0.0, cell_height(h, p_c[0], p_c[1]))
        gap = float(np.linalg.norm(p_m - p_c))
        after = min(first + after_contact, steps - 1) if first >= 0 else steps - 1
        gap_after = float(np.linalg.norm(torso_m[after] - torso_c[after]))
        rest_m, rest_c = float(p_m[2] - ground), float(p_c[2] - ground_c)
        ok = (np.isfinite(gap_after) and gap_after <= pos_tol and depth_gap <= depth_tol and rest_m > 0 and rest_c > 0
              and first >= 0)
        results.append(TerrainCheck(
            task=task, robot=robot.name, x=float(x), y=float(y), ground=float(ground),
            mjx_torso=tuple(float(v) for v in p_m), c_torso=tuple(float(v) for v in p_c), torso_gap=gap, torso_gap_after_contact=gap_after,
            rest_height_mjx=rest_m, rest_height_c=rest_c, first_contact_step=first, depth_gap=depth_gap,
            mjx_contacts=int(ncon_m[-1]), c_contacts=int(c_ncon[-1]), passed=bool(ok),
        ))
    return results
