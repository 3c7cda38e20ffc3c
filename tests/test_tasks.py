"""The obstacle and escape-bowl tasks stepped through `mmjax.envs` (`Env.reset` / `Env.step`):
terrain per env and per episode (regenerated at every auto-reset, kept where the per-step budget
of new terrains is spent), the edge termination, and the escape reward (distance from the origin,
not divided by dt, a bonus at the escape radius). One compile of reset and step per task, shared
by the module; VT and FT are in test_envs.py, the drop tests against MuJoCo C in
test_terrain_check.py, the cylinder task is stepped by the resume test of test_train.py."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax.config import EnvConfig
from mmjax.envs import make_env
from mmjax.envs import terrain as T
from side_by_side import compile_together
from unimals.robot import load_robot

HERE = Path(__file__).parent
HALF = jnp.asarray([0.5, 0.5])
UPSIDE_DOWN = jnp.asarray([0.0, 1.0, 0.0, 0.0])  # limbs up: only the torso sphere is low


@pytest.fixture(scope="module")
def robots():
    return [load_robot(HERE / "robots" / "xml" / "biped.xml"), load_robot(HERE / "robots" / "xml" / "chain.xml")]


@pytest.fixture(scope="module")
def envs(robots):
    """The obstacle task's env (2 envs with a budget of one new terrain per step, so two envs
    ending at once share it) and the escape bowl's (4 envs), with their reset and step compiled
    side by side."""
    made = {"obstacles": make_env(robots, EnvConfig(max_terrain_resets=1), "obstacles", 2),
            "escape": make_env(robots, EnvConfig(), "escape", 4)}
    calls = []
    for env in made.values():
        reset, step = jax.jit(env.reset), jax.jit(env.step)
        state = jax.eval_shape(reset, jax.random.PRNGKey(0), HALF)
        calls += [(reset, jax.random.PRNGKey(0), HALF), (step, state, jnp.zeros((env.num_envs, 24)), HALF)]
    compile_together(*calls)
    return {task: (env, calls[2 * i][0], calls[2 * i + 1][0]) for i, (task, env) in enumerate(made.items())}


@pytest.fixture(scope="module")
def obstacles(envs):
    return envs["obstacles"]


@pytest.fixture(scope="module")
def escape(envs):
    return envs["escape"]


def _heights(spec, data) -> np.ndarray:
    """The (nrow, ncol) absolute heights an env's terrain data holds, as the heightmap reads them."""
    r, c = np.meshgrid(np.arange(spec.nrow), np.arange(spec.ncol), indexing="ij")
    return np.asarray(jax.jit(spec.lookup)(data, jnp.asarray(r), jnp.asarray(c)))


def _valid_obstacle_course(spec, H) -> None:
    """Floor 1 and 2 m blocks (top 3) only, 1 m boundary walls, and blocks inside."""
    w = spec.wall
    assert set(np.unique(H).tolist()) == {1.0, T.OBS_TOP}
    assert (H[:w] == T.OBS_TOP).all() and (H[-w:] == T.OBS_TOP).all()
    assert (H[:, :w] == T.OBS_TOP).all() and (H[:, -w:] == T.OBS_TOP).all()
    assert 0.005 < (H[w:-w, w:-w] == T.OBS_TOP).mean() < 0.2


def _with_torso(state, xy=None, z=None, qvel=None):
    qpos = state.data.qpos
    if xy is not None:
        qpos = qpos.at[:, 0:2].set(jnp.asarray(xy, jnp.float32))
    if z is not None:
        qpos = qpos.at[:, 2].set(jnp.asarray(z, jnp.float32)).at[:, 3:7].set(UPSIDE_DOWN)
    data = state.data.replace(qpos=qpos)
    if qvel is not None:
        data = data.replace(qvel=jnp.asarray(qvel, jnp.float32))
    return state.replace(data=data)


@pytest.mark.slow
def test_obstacle_terrain_is_regenerated_per_episode_within_the_budget(obstacles):
    """Every env starts on its own obstacle course, keeps it while its episode runs (random
    actions at the start, which is clear of obstacles) and gets a new one when its episode ends;
    when more envs end in one step than the budget of new terrains (1 here), the rest keep their
    course and are counted in info['terrain_reused']. Leaving the corridor (|y| >= 19) ends an
    episode."""
    env, reset, step = obstacles
    spec = env.spec
    s = reset(jax.random.PRNGKey(0), HALF)
    first = [_heights(spec, s.terrain[e]) for e in range(2)]
    for H in first:
        _valid_obstacle_course(spec, H)
    assert not np.array_equal(first[0], first[1])
    terrain = np.asarray(s.terrain)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (3, 2, 24), minval=-1, maxval=1)
    for a in actions:
        s = step(s, a, HALF)
        assert not np.asarray(s.terminated | s.truncated).any()
        assert np.isfinite(np.asarray(s.obs.tokens)).all() and np.isfinite(np.asarray(s.reward)).all()
        assert np.isfinite(np.asarray(s.obs.hfield)).all() and s.obs.hfield.shape == (2, 1410)
    np.testing.assert_array_equal(np.asarray(s.terrain), terrain)

    # both envs leave the corridor at once: one new terrain, for the first of them
    both = step(_with_torso(s, xy=[[0.0, 19.5], [0.0, -19.5]]), jnp.zeros((2, 24)), HALF)
    assert np.asarray(both.info["edge"]).tolist() == [True, True]
    assert np.asarray(both.info["terrain_reused"]).tolist() == [False, True]
    renewed = _heights(spec, both.terrain[0])
    _valid_obstacle_course(spec, renewed)
    assert not np.array_equal(renewed, first[0])
    np.testing.assert_array_equal(_heights(spec, both.terrain[1]), first[1])
    # then the second env alone: its new terrain
    one = step(_with_torso(both, xy=[[0.0, 0.0], [0.0, 19.5]]), jnp.zeros((2, 24)), HALF)
    assert np.asarray(one.info["edge"]).tolist() == [False, True]
    assert np.asarray(one.info["terrain_reused"]).tolist() == [False, False]
    np.testing.assert_array_equal(np.asarray(one.terrain[0]), np.asarray(both.terrain[0]))
    second = _heights(spec, one.terrain[1])
    _valid_obstacle_course(spec, second)
    assert not np.array_equal(second, first[1]) and not np.array_equal(second, renewed)


@pytest.mark.slow
def test_escape_reward_is_distance_gained_plus_bonus_at_the_radius(escape):
    """The escape bowl's reward (reference): the gain in the torso's distance from the origin,
    |xy_after| - |xy_before|, not divided by dt, plus 100 on the step it reaches the escape
    radius S - 8 = 42 m, which ends the episode. Four torsos fly 3 m above the bowl moving
    outwards at 1 m/s (0.02 m per control step): two well inside (along x and along -y, so the
    distance, not x, is rewarded), one that stays 1 cm short of 42 m and one that crosses it.
    The first step only places them (its 'before' is the reset's position); the second is
    checked."""
    env, reset, step = escape
    s = reset(jax.random.PRNGKey(2), jnp.asarray([0.5, 0.5]))
    # torso positions after the first step are 0.015 m further (the observed position is one
    # substep stale: 3 of the 4 substeps), after the second 0.035 m
    xy = np.array([[30.0, 0.0], [0.0, -30.0], [41.955, 0.0], [41.975, 0.0]])
    direction = xy / np.linalg.norm(xy, axis=1, keepdims=True)
    qvel = np.zeros(s.data.qvel.shape, np.float32)
    qvel[:, 0:2] = direction  # 1 m/s outwards
    s1 = step(_with_torso(s, xy=xy, z=np.full(4, 4.0), qvel=qvel), jnp.zeros((4, 24)), HALF)
    assert not np.asarray(s1.terminated | s1.truncated).any()
    r1 = np.linalg.norm(np.asarray(s1.data.xpos[:, 1, :2], np.float64), axis=1)
    np.testing.assert_allclose(r1, np.linalg.norm(xy, axis=1) + 0.015, atol=1e-4)
    s2 = step(s1, jnp.zeros((4, 24)), HALF)
    assert np.asarray(s2.info["success"]).tolist() == [False, False, False, True]
    assert np.asarray(s2.terminated).tolist() == [False, False, False, True]
    assert not np.asarray(s2.info["fell"]).any()
    reward = np.asarray(s2.reward, np.float64)
    gained = np.linalg.norm(np.asarray(s2.data.xpos[:3, 1, :2], np.float64), axis=1) - r1[:3]
    np.testing.assert_allclose(reward[:3], gained, atol=2e-5)
    np.testing.assert_allclose(reward, [0.02, 0.02, 0.02, 100.02], atol=1e-4)
