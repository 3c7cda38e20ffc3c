"""MJX's Warp backend (`EnvConfig.physics_backend = "warp"`, `mmjax.physics`): the env on Warp
steps like the env on JAX, the template on Warp passes the equivalence check against MuJoCo C,
and what Warp cannot do is refused. Skipped without warp-lang (``pip install -e ".[warp]"``).

Tolerances: both backends compute in float32 and differ in summation order and in where their
solvers stop, so states agree to float32 rounding grown over a few steps (1e-7 to 1e-6 in
qpos); a model field gathered wrongly (another robot's masses or gears) moves them by 1e-2 or
more, far beyond the bounds used here."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax import physics
from mmjax.envs import EnvConfig, make_env
from mmjax.template import build_template
from unimals.robot import load_robot, load_robot_dir

pytest.importorskip("warp")

HERE = Path(__file__).parent
ROOT = HERE.parent
BENCHMARK = ROOT.parent / "shared" / "unimals_100" / "train"
BUNDLED = ROOT / "unimals" / "data" / "train"


@pytest.fixture(scope="module")
def robots():
    return [load_robot(HERE / "robots" / "xml" / "biped.xml"), load_robot(HERE / "robots" / "xml" / "chain.xml"),
            *load_robot_dir(BUNDLED, limit=2)]


def _episode(env, steps: int):
    """Observations, rewards and done flags of a reset and ``steps`` random control steps."""
    probs = jnp.full((env.num_robots,), 1.0 / env.num_robots)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    s = reset(jax.random.PRNGKey(0), probs)
    out = [(s.obs.tokens, s.reward, s.terminated, s.truncated, s.robot_idx, s.data.qpos)]
    for i in range(steps):
        actions = jax.random.uniform(jax.random.PRNGKey(10 + i), (env.num_envs, 2 * env.max_limbs), minval=-1,
                                     maxval=1)
        s = step(s, actions, probs)
        out.append((s.obs.tokens, s.reward, s.terminated, s.truncated, s.robot_idx, s.data.qpos))
    return [np.stack([np.asarray(o[j]) for o in out]) for j in range(6)]


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_env_on_warp_steps_like_env_on_jax(robots):
    """The real Env, 8 envs of 4 robots, reset and 6 control steps with auto-resets (a 3-step
    time limit), on each backend: the same robots, the same done flags, states and tokens
    within float32 rounding."""
    cfg = EnvConfig(episode_length=3)
    jax_run = _episode(make_env(robots, cfg, "ft", 8), 6)
    warp_env = make_env(robots, EnvConfig(episode_length=3, physics_backend="warp"), "ft", 8)
    assert warp_env.stacked.impl.value == "warp"
    warp_run = _episode(warp_env, 6)
    (tok_j, rew_j, term_j, trunc_j, idx_j, qpos_j), (tok_w, rew_w, term_w, trunc_w, idx_w, qpos_w) = jax_run, warp_run
    np.testing.assert_array_equal(idx_w, idx_j)
    np.testing.assert_array_equal(term_w, term_j)
    np.testing.assert_array_equal(trunc_w, trunc_j)
    assert trunc_j[3].all() and not trunc_j[4:6].any()  # every env was auto-reset after step 3
    np.testing.assert_allclose(qpos_w, qpos_j, atol=1e-5, rtol=0)
    dt = warp_env.template.mj_model.opt.timestep * cfg.frame_skip
    np.testing.assert_allclose(rew_w, rew_j, atol=1e-5 / dt, rtol=0)  # the reward is torso x over dt
    np.testing.assert_allclose(tok_w, tok_j, atol=1e-4, rtol=1e-3)  # velocities are in the tokens too


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_physics_on_warp_steps_like_jax_on_benchmark_robots():
    """`physics.step` of 5 benchmark robots (10 envs, 5 control steps from a reset, random
    controls) on Warp against the same on JAX."""
    if not BENCHMARK.exists():
        pytest.skip(f"no benchmark robots at {BENCHMARK}")
    t = build_template(load_robot_dir(BENCHMARK, limit=5))
    idx = jnp.arange(10, dtype=jnp.int32) % t.num_robots
    masks = jnp.asarray(t.maps.qpos_mask), jnp.asarray(t.maps.qvel_mask)
    runs = []
    for backend in physics.BACKENDS:
        stacked = physics.prepare(t, ls_iterations=EnvConfig().ls_iterations, backend=backend)

        def rollout(data, stacked=stacked):
            def control_step(d, key):
                d = physics.step(stacked, idx, d, jax.random.uniform(key, (10, t.mj_model.nu), minval=-1, maxval=1))
                return d, d.qpos

            data = physics.reset(stacked, *masks, data, idx, jax.random.PRNGKey(0))
            data, qpos = jax.lax.scan(control_step, data, jax.random.split(jax.random.PRNGKey(1), 5))
            return qpos, data.qvel

        runs.append([np.asarray(x) for x in jax.jit(rollout)(physics.batch_data(t, 10, backend))])
    (qpos_j, qvel_j), (qpos_w, qvel_w) = runs
    np.testing.assert_allclose(qpos_w, qpos_j, atol=1e-5, rtol=0)
    np.testing.assert_allclose(qvel_w, qvel_j, atol=1e-4, rtol=1e-3)


def test_warp_model_stacks_what_differs(robots):
    """On Warp the fields that differ between robots get the robot axis (Warp's per-world
    fields), the others are stored once; a robot's model is its row of the former."""
    t = build_template(robots)
    stacked = physics.prepare(t, backend="warp")
    K = t.num_robots
    assert stacked.body_mass.shape == (K, t.mj_model.nbody) and stacked.actuator_gear.shape[0] == K
    assert stacked.qpos0.shape == (K, t.mj_model.nq) and stacked.pair_margin.shape == (K, t.mj_model.npair)
    assert stacked.geom_type.shape == (t.mj_model.ngeom,) and stacked.opt.timestep.shape == ()
    m = physics.robot_model(stacked, 2)
    np.testing.assert_array_equal(m.body_mass, t.mj_models[2].body_mass.astype(np.float32))
    assert m.geom_type is stacked.geom_type
    ncon, nefc = physics._warp_capacity(t)
    data = physics.batch_data(t, 3, "warp")
    assert data.qpos.shape == (3, t.mj_model.nq) and data._impl.contact__dist.shape == (3 * ncon,)
    assert data._impl.efc__pos.shape == (3, nefc)


def test_warp_refuses_terrain_tasks(robots):
    """Warp shares hfield_data among all worlds (one env's terrain would be every env's)."""
    with pytest.raises(physics.BackendError, match="cannot step terrain tasks"):
        make_env(robots[:2], EnvConfig(physics_backend="warp"), "vt", 2)


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_check_command_passes_on_warp(tmp_path):
    """``python -m mmjax.template check --backend warp`` on the hand-written robots and two
    bundled ones: float32 results against C within ``TOL_F32``, the same contacts, ghosts still."""
    from mmjax.equivalence import TOL_F32

    folder = tmp_path / "robots"
    for sub in ("xml", "metadata"):
        (folder / sub).mkdir(parents=True)
    for src in (HERE / "robots", BUNDLED):
        for name in sorted(p.stem for p in (src / "xml").glob("*.xml"))[:2]:
            shutil.copy(src / "xml" / f"{name}.xml", folder / "xml")
            if (src / "metadata" / f"{name}.json").exists():
                shutil.copy(src / "metadata" / f"{name}.json", folder / "metadata")
    proc = subprocess.run(
        [sys.executable, "-m", "mmjax.template", "check", str(folder), "--states", "20", "--json", "--backend", "warp",
         "--rollout-steps", "0", "--ls-iterations", str(EnvConfig().ls_iterations)],
        capture_output=True, text=True, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads(proc.stdout)
    assert report["passed"] and report["backend"] == "warp" and report["tolerance"] == TOL_F32
    assert len(report["results"]) == 4
    for r in report["results"]:
        assert max(r["qacc_err"], r["qpos_err"], r["qvel_err"]) <= TOL_F32
        assert r["ghost_qacc"] == 0.0 and r["same_contacts"]
    assert any(r["contact_fraction"] > 0 for r in report["results"])
