"""The tasks (mmjax.envs): token layout by hand and against native MuJoCo, reward sign and scale,
fall / edge termination, truncation at the limit, NaN reset, auto-reset with a new robot,
terrain statistics, heightmap grid and orientation (and physics = heightmap via MuJoCo ray casts),
what a checkpoint keeps of the env state, and the rollout command's argument errors. Compiled
functions are shared per module."""

from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mmjax import physics
from mmjax.envs import TOKEN_SLICES, EnvConfig, EnvError, make_env
from mmjax.envs import observations as O
from mmjax.envs import terrain as T
from experiment_scripts import load_script
from side_by_side import compile_together
from unimals.robot import load_robot, native_mjcf

HERE = Path(__file__).parent


@pytest.fixture(scope="module")
def robots():
    return [load_robot(HERE / "robots" / "xml" / "biped.xml"), load_robot(HERE / "robots" / "xml" / "chain.xml")]


HALF = jnp.asarray([0.5, 0.5])


@pytest.fixture(scope="module")
def envs(robots):
    """(env, jitted reset, jitted step) of FT (4 envs) and VT (2 envs), the four programs
    compiled side by side."""
    made = {"ft": make_env(robots, EnvConfig(), "ft", num_envs=4), "vt": make_env(robots, EnvConfig(), "vt", num_envs=2)}
    out, calls = {}, []
    for task, env in made.items():
        reset, step = jax.jit(env.reset), jax.jit(env.step)
        state = jax.eval_shape(reset, jax.random.PRNGKey(0), HALF)
        calls += [(reset, jax.random.PRNGKey(0), HALF), (step, state, jnp.zeros((env.num_envs, 24)), HALF)]
        out[task] = (env, reset, step)
    compile_together(*calls)
    return out


@pytest.fixture(scope="module")
def ft(envs):
    return envs["ft"]


@pytest.fixture(scope="module")
def vt(envs):
    return envs["vt"]


def _replace_data(state, **fields):
    return state.replace(data=state.data.replace(**fields))


# ----------------------------------------------------------------------------- layout


def test_token_layout_table():
    sizes = {k: s.stop - s.start for k, s in TOKEN_SLICES.items()}
    assert O.TOKEN_DIM == 52 and O.LIMB_DIM == 30 and O.JOINT_DIM == 11
    assert TOKEN_SLICES["body_xpos"] == slice(0, 3) and TOKEN_SLICES["body_xquat"] == slice(9, 13)
    assert TOKEN_SLICES["body_shape"] == slice(28, 30)
    assert TOKEN_SLICES["x/qpos"] == slice(30, 31) and TOKEN_SLICES["x/gear"] == slice(40, 41)
    assert TOKEN_SLICES["y/qpos"] == slice(41, 42) and TOKEN_SLICES["y/gear"] == slice(51, 52)
    assert sum(sizes.values()) == 52


def test_heightmap_grid_matches_spec():
    cols = [-10, -6, -5, -3, -2, -1, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 15, 16, 17, 18, 20, 22, 24, 28, 32, 40]
    rows = [-40, -32, -28, -24, -22, -20, -18, -17, -16, -15, -13, -12, -11, -10, -9, -8, -7, -6, -5, -4, -3, -2, -1,
            0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 15, 16, 17, 18, 20, 22, 24, 28, 32, 40]
    assert O.COL_OFFSETS.tolist() == cols and O.ROW_OFFSETS.tolist() == rows and O.HFIELD_DIM == 1410


@pytest.mark.slow
def test_tokens_by_hand_and_against_native(robots, ft):
    """Static features of the biped by hand from its XML; dynamic features (positions,
    quaternions, Jacobian velocities, normalised joint angles) against native MuJoCo stepped
    from the same state with the same controls."""
    env, reset, step = ft
    s = reset(jax.random.PRNGKey(0), HALF)
    k = np.asarray(s.robot_idx)
    n = int(np.nonzero(k == 0)[0][0])  # an env with the biped
    tok = np.asarray(s.obs.tokens[n])
    sl = TOKEN_SLICES
    # torso: spawn position incl. the 1 m base, sphere r = 0.1 of density 800
    np.testing.assert_allclose(tok[0, sl["body_pos"]], [0, 0, 1.6], atol=1e-6)
    np.testing.assert_allclose(tok[0, sl["body_mass"]], 800 * 4 / 3 * np.pi * 0.1**3, rtol=1e-5)
    np.testing.assert_allclose(tok[0, sl["body_shape"]], [0.1, 0.0], atol=1e-7)
    assert not tok[0, 30:].any()  # the torso has no joints
    # limb/0: capsule fromto 0 0 0 -> 0 0 -0.35 r 0.05, y hinge (-45, 45) deg, gear 150
    np.testing.assert_allclose(tok[1, sl["body_pos"]], [0, 0.07, -0.07], atol=1e-6)
    np.testing.assert_allclose(tok[1, sl["body_shape"]], [0.05, 0.175], atol=1e-6)
    np.testing.assert_allclose(tok[1, sl["body_mass"]], 1000 * (np.pi * 0.05**2 * 0.35 + 4 / 3 * np.pi * 0.05**3), rtol=1e-5)
    assert not tok[1, 30:41].any()  # no x hinge
    np.testing.assert_allclose(tok[1, sl["y/jnt_pos"]], [0, -0.035, 0.035], atol=1e-6)
    np.testing.assert_allclose(tok[1, sl["y/joint_range"]], np.deg2rad([-45, 45]), atol=1e-6)
    np.testing.assert_allclose(tok[1, sl["y/joint_axis"]], [0, 1, 0], atol=1e-6)
    assert tok[1, sl["y/gear"]][0] == 150
    # limb/2: x hinge (-30, 30), axis (0, 0, -1), gear 200, and a y hinge (-60, 0), gear 250
    np.testing.assert_allclose(tok[3, sl["x/joint_axis"]], [0, 0, -1], atol=1e-6)
    assert tok[3, sl["x/gear"]][0] == 200 and tok[3, sl["y/gear"]][0] == 250
    assert not tok[4:].any() and s.obs.obs_padding_mask[n].tolist() == [False] * 4 + [True] * 8
    assert s.obs.act_padding_mask[n].tolist()[:8] == [True, True, True, False, True, False, False, False]
    assert all(s.obs.act_padding_mask[n].tolist()[8:])
    assert s.obs.hfield.shape == (4, 0)

    # dynamics against native MuJoCo, every env
    actions = jax.random.uniform(jax.random.PRNGKey(1), (4, 24), minval=-1, maxval=1)
    s2 = step(s, actions, HALF)
    maps = env.template.maps
    for n in range(4):
        r = int(k[n])
        native = mujoco.MjModel.from_xml_string(native_mjcf(robots[r], ground_z=1.0))
        d = mujoco.MjData(native)
        qa, va = maps.native_qposadr[r, : native.nq], maps.native_dofadr[r, : native.nv]
        d.qpos[:] = np.asarray(s.data.qpos[n], np.float64)[qa]
        d.qvel[:] = np.asarray(s.data.qvel[n], np.float64)[va]
        a = np.asarray(actions[n])
        for j, limb in enumerate(robots[r].limbs):  # native motor order = joint order
            for jt in limb.joints:
                u = mujoco.mj_name2id(native, mujoco.mjtObj.mjOBJ_ACTUATOR, jt.name)
                d.ctrl[u] = a[2 * j + "xy".index(jt.axis_letter)]
        for _ in range(4):
            mujoco.mj_step(native, d)
        tok = np.asarray(s2.final_obs.tokens[n])
        for t, limb in enumerate(robots[r].limbs):
            b = t + 1  # native body id (world 0, then DFS)
            jp, jr = np.zeros((3, native.nv)), np.zeros((3, native.nv))
            mujoco.mj_jacBody(native, d, jp, jr, b)
            xpos = d.xpos[b].copy()
            xpos[0] -= d.xpos[1, 0]
            np.testing.assert_allclose(tok[t, sl["body_xpos"]], xpos, atol=2e-4)
            np.testing.assert_allclose(tok[t, sl["body_xquat"]], d.xquat[b], atol=2e-4)
            np.testing.assert_allclose(tok[t, sl["body_xvelp"]], jp @ d.qvel, atol=5e-3, rtol=1e-3)
            np.testing.assert_allclose(tok[t, sl["body_xvelr"]], jr @ d.qvel, atol=5e-3, rtol=1e-3)
            for jt in limb.joints:
                jid = mujoco.mj_name2id(native, mujoco.mjtObj.mjOBJ_JOINT, jt.name)
                lo, hi = native.jnt_range[jid]
                q = d.qpos[native.jnt_qposadr[jid]]
                np.testing.assert_allclose(tok[t, sl[f"{jt.axis_letter}/qpos"]], (q - lo) / (hi - lo), atol=2e-4)
                np.testing.assert_allclose(tok[t, sl[f"{jt.axis_letter}/qvel"]], d.qvel[native.jnt_dofadr[jid]], atol=5e-3, rtol=1e-3)


# ----------------------------------------------------------------------------- rewards, termination


@pytest.mark.slow
def test_reward_sign_and_scale_when_pushed_forward(ft):
    env, reset, step = ft
    s = reset(jax.random.PRNGKey(2), HALF)
    s = _replace_data(s, qvel=s.data.qvel.at[:, 0].set(1.0))  # push the torso forward at 1 m/s
    s2 = step(s, jnp.zeros((4, 24)), HALF)
    dx = np.asarray(s2.data.xpos[:, 1, 0] - s.data.xpos[:, 1, 0])
    np.testing.assert_allclose(np.asarray(s2.reward), dx / 0.02, rtol=1e-4, atol=1e-4)
    assert (np.asarray(s2.reward) > 0.6).all() and (np.asarray(s2.reward) < 1.1).all()
    # pushed backwards: negative
    s3 = step(_replace_data(s, qvel=s.data.qvel.at[:, 0].set(-1.0)), jnp.zeros((4, 24)), HALF)
    assert (np.asarray(s3.reward) < -0.6).all()


@pytest.mark.slow
def test_fall_terminates_and_resets_with_new_robot(robots, ft):
    env, reset, step = ft
    s = reset(jax.random.PRNGKey(3), HALF)
    h0 = np.array([r.torso_height - 0.2 for r in robots])[np.asarray(s.robot_idx)]
    z = 1.0 + 0.5 * 0.5 * h0  # well below the fall threshold 0.5 h0 above the floor
    s = _replace_data(s, qpos=s.data.qpos.at[:, 2].set(jnp.asarray(z, jnp.float32)))
    s = s.replace(step_count=s.step_count.at[:].set(7))
    probs = jnp.asarray([0.0, 1.0])
    s2 = step(s, jnp.zeros((4, 24)), probs)
    assert np.asarray(s2.terminated).all() and not np.asarray(s2.truncated).any()
    assert np.asarray(s2.info["fell"]).all()
    assert np.asarray(s2.info["episode_length"]).tolist() == [8] * 4
    assert np.asarray(s2.info["episode_robot"]).tolist() == np.asarray(s.robot_idx).tolist()
    assert np.asarray(s2.robot_idx).tolist() == [1] * 4 and np.asarray(s2.step_count).tolist() == [0] * 4
    # the next observation is the new episode's: chain robot at its spawn pose
    assert s2.obs.obs_padding_mask.tolist() == [[False] * 5 + [True] * 7] * 4
    np.testing.assert_allclose(np.asarray(s2.data.qpos[:, 2]), 1.0 + robots[1].torso_height, atol=0.006)
    assert not np.allclose(np.asarray(s2.final_obs.tokens), np.asarray(s2.obs.tokens))


@pytest.mark.slow
def test_truncation_at_time_limit(ft):
    env, reset, step = ft
    s = reset(jax.random.PRNGKey(4), HALF)
    s = s.replace(step_count=s.step_count.at[:].set(998))
    s2 = step(s, jnp.zeros((4, 24)), HALF)
    assert not np.asarray(s2.truncated).any() and np.asarray(s2.step_count).tolist() == [999] * 4
    s3 = step(s2, jnp.zeros((4, 24)), HALF)
    assert np.asarray(s3.truncated).all() and not np.asarray(s3.terminated).any()
    assert np.asarray(s3.info["timeout"]).all() and np.asarray(s3.info["episode_length"]).tolist() == [1000] * 4
    assert np.asarray(s3.step_count).tolist() == [0] * 4
    np.testing.assert_allclose(np.asarray(s3.info["episode_return"]), np.asarray(s2.reward + s3.reward), rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_nan_env_is_reset_and_counted(ft):
    env, reset, step = ft
    s = reset(jax.random.PRNGKey(5), HALF)
    s = _replace_data(s, qvel=s.data.qvel.at[0, 3].set(jnp.nan).at[1, 7].set(1e6))
    s2 = step(s, jnp.zeros((4, 24)), HALF)
    assert np.asarray(s2.info["nan_reset"]).tolist() == [True, True, False, False]
    assert np.asarray(s2.truncated[:2]).all() and not np.asarray(s2.terminated[:2]).any()
    assert np.asarray(s2.reward[:2]).tolist() == [0.0, 0.0]
    for x in (s2.obs.tokens, s2.final_obs.tokens, s2.reward, s2.data.qpos, s2.data.qvel):
        assert np.isfinite(np.asarray(x)).all()
    assert np.asarray(s2.step_count[:2]).tolist() == [0, 0]


@pytest.mark.slow
def test_checkpointed_state_steps_as_the_whole_state(ft):
    """What a checkpoint keeps of the env state (`mmjax.checkpoint.to_saveable`: of the MJX data,
    the integration state and what the step reads of it) restored into a fresh state steps as the
    whole state does, bit for bit: after one step every field but the leftover physics of the
    rolled-back envs, after two every field. The state is in contact (constraint forces on), and
    envs 0 (a NaN velocity) and 1 (a velocity past the limit) are rolled back after their step,
    which makes the step observe the previous state's kinematics."""
    from mmjax.checkpoint import _leaves, from_saveable, to_saveable

    env, reset, step = ft
    rng = np.random.default_rng(3)
    actions = [jnp.asarray(rng.uniform(-1, 1, (4, 24)), jnp.float32) for _ in range(12)]
    s = reset(jax.random.PRNGKey(11), HALF)
    for a in actions[:10]:
        s = step(s, a, HALF)
    assert np.abs(np.asarray(s.data._impl.efc_force)).max() > 0 and np.abs(np.asarray(s.data.qacc_warmstart)).max() > 0
    s = _replace_data(s, qvel=s.data.qvel.at[0, 3].set(jnp.nan).at[1, 7].set(1e6))
    fresh = reset(jax.random.PRNGKey(99), HALF)
    restored = from_saveable(jax.device_get(to_saveable({"env": s})), {"env": fresh})["env"]
    left_out = {"/".join(p) for p, _, recomputed in _leaves(s) if recomputed}
    assert "data/_impl/efc_J" in left_out and not {"data/qpos", "data/qacc_warmstart", "data/xpos"} & left_out

    def differing(a, b, skip=()):
        flat = lambda t: {"/".join(p): np.asarray(x) for p, x, _ in _leaves(t)}  # noqa: E731
        fa, fb = flat(a), flat(b)
        assert fa.keys() == fb.keys()
        return [k for k in fa if k not in skip and not np.array_equal(fa[k], fb[k], equal_nan=True)]

    assert not differing(s, restored, skip=left_out)
    assert "data/_impl/efc_J" in differing(s, restored)  # the fresh state's physics, not the saved one

    a1, b1 = step(s, actions[10], HALF), step(restored, actions[10], HALF)
    assert np.asarray(a1.info["nan_reset"]).tolist() == [True, True, False, False]
    assert not differing(a1, b1, skip=left_out), differing(a1, b1, skip=left_out)
    a2, b2 = step(a1, actions[11], HALF), step(b1, actions[11], HALF)
    assert not differing(a2, b2), differing(a2, b2)


FALL_RATIO = {"ft": 0.5, "vt": 0.3}  # the reference's ENV.STAND_HEIGHT_RATIO per task
UPSIDE_DOWN = jnp.asarray([0.0, 1.0, 0.0, 0.0])  # 180 degrees about x: limbs up, the torso sphere lowest


def _in_flight(state, x, y, z):
    """Every env's robot upside down with its torso at (x, y, z) (arrays of N), hinges as reset,
    at rest: in free flight above the ground, so a control step moves the torso by the same dz
    whatever its height (no contact: the dynamics do not depend on z)."""
    qpos = state.data.qpos.at[:, 0].set(x).at[:, 1].set(y).at[:, 2].set(z).at[:, 3:7].set(UPSIDE_DOWN)
    return _replace_data(state, qpos=qpos, qvel=jnp.zeros_like(state.data.qvel))


@pytest.mark.slow
@pytest.mark.parametrize("task", ["ft", "vt"])
def test_fall_rule_on_both_sides_of_its_threshold(task, robots, request):
    """The fall rule of the reference: an episode ends when the torso height above the ground
    under it, rounded to 3 decimals, is at most ratio x h0 (non-strict), where h0 = z_xml - 0.2
    (the depth of the robot's lowest point below its torso at rest) and the ratio is 0.5, on
    variable terrain 0.3. The ground is the floor (z = 1) on flat terrain and the terrain cell
    under the torso otherwise: here a VT terrain raised to a flat 1.5. Each robot flies
    upside down (nothing touches) so that after the step its torso is at threshold + d:
    d = +0.6 mm rounds above (no fall), +0.4 mm rounds to the threshold (a fall, by the rounding
    and the non-strict comparison), -0.4 mm is below (a fall). Edge termination on VT: |y| >= 19
    on both sides of both edges."""
    env, reset, step = request.getfixturevalue(task)
    n = env.num_envs
    s = reset(jax.random.PRNGKey(11), HALF)
    ground = 1.0
    if task == "vt":
        ground = 1.5
        # float32, not a weakly typed Python float: the compiled step is reused, not compiled again
        flat = env.spec.to_data(jnp.full((env.spec.nrow, env.spec.ncol), ground, jnp.float32))
        s = s.replace(terrain=jnp.broadcast_to(flat, s.terrain.shape))
    k = np.asarray(s.robot_idx)
    h0 = np.array([r.torso_height - 0.2 for r in robots])[k]
    threshold = FALL_RATIO[task] * h0
    zeros, actions = jnp.zeros(n), jnp.zeros((n, 24))
    # the step's dz in flight, measured once (the same at every height)
    z0 = ground + threshold + 0.05
    dz = np.asarray(step(_in_flight(s, zeros, zeros, jnp.asarray(z0, jnp.float32)), actions, HALF).data.xpos[:, 1, 2]) - z0
    assert np.all(np.abs(dz) < 0.01), dz
    for d in (6e-4, 4e-4, -4e-4):
        target = ground + threshold + d
        s2 = step(_in_flight(s, zeros, zeros, jnp.asarray(target - dz, jnp.float32)), actions, HALF)
        expected = [round(t + d, 3) <= t + 1e-9 for t in threshold]
        assert np.asarray(s2.info["fell"]).tolist() == expected == [d < 5e-4] * n, (d, threshold)
        assert np.asarray(s2.terminated).tolist() == expected
        if d > 5e-4:  # not reset: the torso is where the rule was applied
            np.testing.assert_allclose(np.asarray(s2.data.xpos[:, 1, 2]), target, atol=2e-5)
    if task == "vt":
        high = jnp.full((n,), ground + 1.0, jnp.float32)
        for y, edge in (([19.001, -18.999], [True, False]), ([18.999, -19.001], [False, True])):
            s2 = step(_in_flight(s, zeros, jnp.asarray(y), high), actions, HALF)
            assert np.asarray(s2.info["edge"]).tolist() == edge and np.asarray(s2.terminated).tolist() == edge, y


@pytest.mark.slow
def test_heightmap_reads_gap_depth_outside_the_terrain(vt):
    """Heightmap cells that fall outside the terrain read the reference's gap depth (-10, the
    padding of its height array), relative to the ground under the torso (1): -11. A torso in
    the air near the corridor's back-left corner (x = -3, y = 20) sees the flat start (0) and,
    behind and to its left, the gap."""
    env, reset, step = vt
    s = reset(jax.random.PRNGKey(12), HALF)
    x, y = -2.55, 19.65
    s2 = step(_in_flight(s, jnp.full(2, x), jnp.full(2, y), jnp.full(2, 2.0)), jnp.zeros((2, 24)), HALF)
    hf = np.asarray(s2.final_obs.hfield).reshape(2, len(O.ROW_OFFSETS), len(O.COL_OFFSETS))
    r0, c0 = (int(v) for v in env.spec.cell(jnp.asarray(x), jnp.asarray(y)))
    rows = r0 + O.ROW_OFFSETS[:, None]
    cols = c0 + O.COL_OFFSETS[None, :]
    outside = (rows < 0) | (rows >= env.spec.nrow) | (cols < 0) | (cols >= env.spec.ncol)
    assert outside[:, O.COL_OFFSETS < 0].any() and outside[O.ROW_OFFSETS < 0].any()  # behind and to the left
    assert (~outside).sum() > 500
    expected = np.where(outside, O.GAP_DEPTH - 1.0, 0.0)
    for e in range(2):
        np.testing.assert_array_equal(hf[e], expected)


def test_static_token_features_against_native(robots, ft):
    """The static token features of every limb of every robot (body_pos, body_ipos, body_iquat,
    geom_quat, body_mass, body_shape = geom size) equal the robot's own MJCF compiled by MuJoCo
    (body b = token b - 1's limb, geom b its geom): inertial frames and capsule orientations
    included, which the hand-checked biped tokens do not cover."""
    env, reset, _ = ft
    s = reset(jax.random.PRNGKey(0), HALF)
    tokens, k = np.asarray(s.obs.tokens), np.asarray(s.robot_idx)
    sl = TOKEN_SLICES
    for r, robot in enumerate(robots):
        native = mujoco.MjModel.from_xml_string(native_mjcf(robot, ground_z=1.0))
        n = int(np.nonzero(k == r)[0][0])
        for t in range(len(robot.limbs)):
            b = g = t + 1  # native ids: world body and floor geom first, then the limbs in order
            got = lambda name: tokens[n, t, sl[name]]  # noqa: E731
            np.testing.assert_allclose(got("body_pos"), native.body_pos[b], atol=1e-6)
            np.testing.assert_allclose(got("body_ipos"), native.body_ipos[b], atol=1e-6)
            np.testing.assert_allclose(got("body_iquat"), native.body_iquat[b], atol=1e-6)
            np.testing.assert_allclose(got("geom_quat"), native.geom_quat[g], atol=1e-6)
            np.testing.assert_allclose(got("body_mass"), native.body_mass[b:b + 1], rtol=1e-6)
            np.testing.assert_allclose(got("body_shape"), native.geom_size[g, :2], atol=1e-6)
        capsules = native.geom_type[1:] == mujoco.mjtGeom.mjGEOM_CAPSULE
        assert np.abs(native.geom_quat[1:][capsules] - [1, 0, 0, 0]).max() > 0.1  # rotated capsules seen
        assert np.abs(native.body_ipos[2:]).max() > 0.05  # inertial frames off the body origins


# ----------------------------------------------------------------------------- VT


@pytest.mark.slow
def test_vt_edge_termination_and_heightmap(vt):
    env, reset, step = vt
    s = reset(jax.random.PRNGKey(6), HALF)
    assert s.obs.hfield.shape == (2, 1410) and np.isfinite(np.asarray(s.obs.hfield)).all()
    # the start is flat for >= 5 m ahead: the heightmap is 0 within 4 m ahead and 1 m behind
    assert np.abs(np.asarray(s.obs.hfield)).max() < 1e-6
    y = jnp.asarray([19.2, 5.0])
    s2 = step(_replace_data(s, qpos=s.data.qpos.at[:, 1].set(y)), jnp.zeros((2, 24)), HALF)
    assert np.asarray(s2.info["edge"]).tolist() == [True, False]
    assert np.asarray(s2.terminated).tolist() == [True, False]


@pytest.mark.slow
def test_heightmap_orientation_and_physics_agree(vt):
    """A step ahead (+x) shows at positive column offsets, a ridge on the left (+y) at negative
    row offsets; turned by 90 degrees the ridge is ahead. MuJoCo ray casts on the physics height
    field give the heights the heightmap reports (not mirrored, 0.1 m spacing)."""
    env, reset, step = vt
    spec = env.spec
    s = reset(jax.random.PRNGKey(7), HALF)
    xs, ys = spec.cell_center(np.arange(spec.nrow)[:, None], np.arange(spec.ncol)[None, :])
    H = np.full((spec.nrow, spec.ncol), 1.0, np.float32)
    H[:, (xs[0] > 1.0)] += 0.5  # a step 1 m ahead
    H[(ys[:, 0] > 1.0) & (ys[:, 0] < 2.0), :] += 0.3  # a ridge 1-2 m to the left
    data = jnp.asarray(spec.to_data(jnp.asarray(H)))
    terrain = jnp.stack([data, data])
    obs = jax.jit(env.observe)(s.data, s.robot_idx, terrain)
    hf = np.asarray(obs.hfield[0]).reshape(47, 30)
    rows, cols = O.ROW_OFFSETS, O.COL_OFFSETS
    r0 = rows.tolist().index(0)
    assert np.allclose(hf[r0, cols >= 11], 0.5) and np.allclose(hf[r0, cols <= 9], 0.0)
    left = (rows <= -11) & (rows >= -19)
    c0 = cols.tolist().index(0)
    assert np.allclose(hf[left, c0], 0.3) and np.allclose(hf[rows > 0, c0], 0.0)
    # turn the torso by +90 degrees (facing +y): the ridge is now ahead
    yaw = np.pi / 2
    quat = jnp.asarray([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)], jnp.float32)
    qpos = s.data.qpos.at[:, 3:7].set(quat)
    d = jax.jit(physics.kinematics)(env.stacked, s.robot_idx, s.data.replace(qpos=qpos), terrain)
    hf = np.asarray(jax.jit(env.observe)(d, s.robot_idx, terrain).hfield[0]).reshape(47, 30)
    assert np.allclose(hf[r0, (cols >= 11) & (cols <= 18)], 0.3) and np.allclose(hf[r0, cols >= 22], 0.0)
    assert np.allclose(hf[rows >= 11, c0], 0.5)  # the step (+x) is now on the right

    # physics: ray casts on the MuJoCo model with this terrain, on a random VT terrain too
    m = env.template.mj_models[0]
    for H_ in (H, np.asarray(T.vt_heights(jax.random.PRNGKey(8), spec))):
        m.hfield_data[:] = np.asarray(spec.to_data(jnp.asarray(H_)))
        dd = mujoco.MjData(m)
        mujoco.mj_forward(m, dd)
        rng = np.random.default_rng(0)
        for _ in range(40):
            r, c = int(rng.integers(1, spec.nrow - 1)), int(rng.integers(1, spec.ncol - 1))
            x, y = spec.cell_center(r, c)
            geomid = np.zeros(1, np.int32)
            dist = mujoco.mj_ray(m, dd, np.array([x, y, 10.0]), np.array([0, 0, -1.0]), None, 1, -1, geomid)
            assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, geomid[0]) == "terrain"
            np.testing.assert_allclose(10.0 - dist, H_[r, c], atol=2e-3)
            rr, cc = spec.cell(jnp.asarray(x), jnp.asarray(y))
            assert (int(rr), int(cc)) == (r, c)


# ----------------------------------------------------------------------------- terrain statistics


def test_vt_terrain_statistics():
    spec = T.spec_for("vt")
    Hs = np.asarray(jax.jit(jax.vmap(lambda k: T.vt_heights(k, spec)))(jax.random.split(jax.random.PRNGKey(0), 12)))
    xs, _ = spec.cell_center(0, np.arange(spec.ncol))
    kinds = {"hill": 0, "steps": 0, "rubble": 0}
    for H in Hs:
        assert H.min() >= 1.0 - 1e-6 and H.max() <= 2.2 + 1e-6
        assert (H[:, xs < 3] == 1.0).all()  # start flat, and the next flat segment is >= 2 m
        assert (H[:, (xs > 3) & (xs < 5)] == 1.0).all()
        across_y = (H != H[:1]).any(0)  # only rubble varies across y
        rub = H[:, across_y]
        if rub.size:
            kinds["rubble"] += 1
            assert rub.max() <= 1.3 + 1e-6
            plateau = np.isclose(rub, 1.2, atol=1e-4) | np.isclose(rub, 1.3, atol=1e-4)
            assert plateau.mean() > 0.5  # plateaus of height c with narrow grooves
        const = H[0, ~across_y]
        if all(np.isclose(const, v, atol=1e-4).sum() >= 60 for v in (1.2, 1.4, 1.6)):  # >= 6 m per level
            kinds["steps"] += 1
        if const.max() > 1.6 + 1e-3:
            kinds["hill"] += 1
            assert round(float(const.max()), 1) in {1.7, 1.8, 1.9, 2.0, 2.1, 2.2}
    assert all(v > 0 for v in kinds.values()), kinds


@pytest.mark.parametrize("cylinders", [False, True])
def test_obstacle_terrain_statistics(cylinders):
    spec = T.spec_for("cylinders" if cylinders else "obstacles")
    keys = jax.random.split(jax.random.PRNGKey(1), 8)
    lay = [np.asarray(x) for x in jax.vmap(lambda k: T.obstacle_layout(k, cylinders))(keys)]
    Hs = np.asarray(jax.vmap(lambda k: T.obstacle_heights(k, spec, cylinders))(keys))
    for e in range(8):
        pr, pc, pw, pl, rad, ok = (x[e] for x in lay)
        assert ok.sum() >= 40  # 50 attempts, 10 tries each, on a sparse 40 x 100 m corridor
        for i in np.nonzero(ok)[0]:
            for j in np.nonzero(ok)[0]:
                if i < j:  # footprints never overlap
                    assert not (abs(pr[i] - pr[j]) < pw[i] + pw[j] and abs(pc[i] - pc[j]) < pl[i] + pl[j])
        H = Hs[e]
        assert set(np.unique(H)) == {1.0, 3.0}
        w = spec.wall
        assert (H[:w] == 3).all() and (H[:, -w:] == 3).all()
        area = (H[w:-w, w:-w] == 3).sum()
        if cylinders:
            assert np.isclose(rad[ok][:, None] / 10, np.asarray(T.CYL_RADII)[None], atol=1e-5).any(1).all()
            expect = (np.pi * rad[ok] ** 2).sum()
        else:
            assert set(pw[ok]) <= set(T.OBS_BOX_HALF) and set(pl[ok]) <= set(T.OBS_BOX_HALF)
            expect = (4 * pw[ok] * pl[ok]).sum()
        assert abs(area - expect) / expect < 0.05
    # Centre columns in [10 l + 60, 1000 - 10 l - 60) of the occupancy grid (l the half-length in
    # m), x = col / 10 - 3: every obstacle lies in x in [3, 90.9], 3 m clear of the flat start and
    # 6 m of the far wall. From both sides: ~3200 obstacles of 64 courses reach both bounds.
    _, pc, _, pl, _, ok = (np.asarray(x) for x in jax.vmap(lambda k: T.obstacle_layout(k, cylinders))(
        jax.random.split(jax.random.PRNGKey(2), 64)))
    x, half = pc[ok] / 10 - 3, pl[ok] / 10
    assert 3 - 1e-6 <= (x - half).min() < 3.25 and 90.65 < (x + half).max() <= 90.9 + 1e-6


def test_bowl_terrain_statistics():
    spec = T.spec_for("escape")
    H = np.asarray(T.bowl_heights(jax.random.PRNGKey(2), spec))
    xs, ys = spec.cell_center(np.arange(spec.nrow)[:, None], np.arange(spec.ncol)[None, :])
    rho = np.sqrt(xs**2 + ys**2)
    ring = H[(rho > 22) & (rho < 28)].mean() - 1
    centre = H[rho < 3].mean() - 1
    edge = H[(rho > 48) & (rho < 50)].mean() - 1
    assert ring > 0.4 and centre < 0.05 and edge < 0.05
    # the separable zoom matrix reproduces scipy's 2-D cubic zoom
    from scipy import ndimage

    B = np.random.default_rng(0).uniform(0.15, 1, (6, 6))
    M = T._zoom_matrix(6, 4)
    np.testing.assert_allclose(M @ B @ M.T, ndimage.zoom(B, 4, order=3), atol=1e-5)


def test_terrain_batch_that_cannot_fit_is_refused_with_the_largest_that_does():
    """Seen on an H100 (80 GB): 16384 escape envs asked XLA for 61 GiB of terrain in reset."""
    spec = T.spec_for("escape")
    with pytest.raises(ValueError, match=r"16384 envs need 61\.0 GiB, more than 25% .* use at most 5368 envs"):
        T.check_terrain_memory(spec, 16384, bytes_limit=80 * 2**30)
    T.check_terrain_memory(spec, 5368, bytes_limit=80 * 2**30)  # fits
    T.check_terrain_memory(spec, 16384, bytes_limit=None)  # CPU: not checked
    T.check_terrain_memory(T.spec_for("ft"), 10**6, bytes_limit=2**30)  # flat: no terrain array
    with pytest.raises(ValueError, match="'vt' keeps a 400 x 1100"):
        T.check_terrain_memory(T.spec_for("vt"), 65536, bytes_limit=80 * 2**30)


def test_env_steps_with_the_line_search_cap(ft, robots):
    assert ft[0].stacked.opt.ls_iterations == EnvConfig().ls_iterations
    assert EnvConfig(ls_iterations=0).problems() == ["--env.ls-iterations must be >= 1 (got 0)"]
    with pytest.raises(EnvError, match="ls-iterations must be >= 1"):
        make_env(ft[0].template, EnvConfig(ls_iterations=0), "ft", 4)



def test_solver_iterations_cap_reaches_the_physics(ft):
    """--env.solver-iterations N: the env's model runs at most N solver iterations (MJX reads
    the static field as its loop bound), and None keeps the template's (MuJoCo's 100)."""
    env = ft[0]
    assert env.stacked.opt.iterations == env.template.mj_model.opt.iterations == 100
    capped = make_env(env.template, EnvConfig(solver_iterations=1), "ft", 4)
    assert capped.stacked.opt.iterations == 1 and capped.stacked.opt.ls_iterations == EnvConfig().ls_iterations
    assert EnvConfig(solver_iterations=0).problems() == ["--env.solver-iterations must be >= 1 (got 0)"]
    with pytest.raises(EnvError, match="solver-iterations must be >= 1"):
        make_env(env.template, EnvConfig(solver_iterations=0), "ft", 4)

def test_warp_backend_without_warp_is_a_one_line_error(ft, monkeypatch):
    """--env.physics-backend warp where warp-lang is missing: a user error naming the extra
    (tests/test_warp.py runs the backend itself where it is installed)."""
    from mmjax.errors import UserError

    monkeypatch.setattr(physics.mjx_warp, "WARP_INSTALLED", False)
    with pytest.raises(UserError, match=r"^physics backend 'warp' needs warp-lang: pip install 'mmjax\[warp\]'$"):
        make_env(ft[0].template, EnvConfig(physics_backend="warp"), "ft", 4)



def test_warp_backend_on_a_gpu_needs_command_buffers_off(monkeypatch):
    """On a GPU with XLA's command buffers on, Warp's first step fails deep in CUDA; the backend
    check says so first, in one line, with the flag that makes it run."""
    from mmjax.errors import UserError

    monkeypatch.setattr(physics.mjx_warp, "WARP_INSTALLED", True)
    monkeypatch.setattr(physics.jax, "default_backend", lambda: "gpu")
    for flags in ["", "--xla_gpu_enable_command_buffer=FUSION", "--xla_gpu_enable_command_buffer= --xla_gpu_enable_command_buffer=CUSTOM_CALL"]:
        monkeypatch.setenv("XLA_FLAGS", flags)
        with pytest.raises(UserError, match=r"^physics backend 'warp' on a GPU needs XLA's command buffers off: "
                                            r"start the process with XLA_FLAGS=--xla_gpu_enable_command_buffer= "):
            physics.check_backend("warp")
    for flags in ["--xla_gpu_enable_command_buffer=", "--xla_foo=1 --xla_gpu_enable_command_buffer= --xla_bar=2"]:
        monkeypatch.setenv("XLA_FLAGS", flags)
        physics.check_backend("warp")
    physics.check_backend("jax")  # the JAX backend keeps XLA's command buffers

def test_rollout_command_bad_arguments(tmp_path):
    from mmjax.envs.__main__ import main

    assert main(["rollout", "--task", "ft", "--robots", str(tmp_path / "missing"), "--envs", "2", "--steps", "2"]) == 2
    assert main(["rollout", "--task", "ft", "--robots", str(HERE / "robots"), "--envs", "0", "--steps", "2"]) == 2
    with pytest.raises(SystemExit):
        main(["rollout", "--task", "moon", "--robots", str(HERE / "robots"), "--envs", "2", "--steps", "2"])


def test_profile_terrain_counts_the_hfield_collision_work(ft, vt):
    """experiments/profile_terrain.py's count of MJX's height-field work: one pair per geom that
    can touch the field, and per pair 2 prisms per cell of a (ceil(2 r / 0.1) + 1)^2 sub-grid
    (0.1 m cells, r the largest bounding radius any robot has in that slot: MJX's rule)."""
    import math

    mod = load_script("profile_terrain")
    assert mod.hfield_work(ft[0]) == (0, 0)

    env = vt[0]
    m = env.template.mj_model
    hf = int(np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_HFIELD)[0])
    # the template collides the robots with the ground through explicit <pair>s
    touching = sorted({int(b) for a, b in zip(m.pair_geom1, m.pair_geom2) if a == hf}
                      | {int(a) for a, b in zip(m.pair_geom1, m.pair_geom2) if b == hf})
    assert not any(m.geom_contype[g] & m.geom_conaffinity[hf] or m.geom_contype[hf] & m.geom_conaffinity[g]
                   for g in range(m.ngeom) if g != hf)
    rbound = np.atleast_2d(np.asarray(env.stacked._impl.geom_rbound_hfield)).max(axis=0)
    h = int(m.geom_dataid[hf])
    nrow, ncol = int(m.hfield_nrow[h]), int(m.hfield_ncol[h])
    xtick, ytick = 2 * m.hfield_size[h][0] / (ncol - 1), 2 * m.hfield_size[h][1] / (nrow - 1)
    assert abs(xtick - 0.1) < 1e-9 and abs(ytick - 0.1) < 1e-9  # the exact heightmap's vertex spacing
    side = lambda r, tick, n: min(math.ceil(2 * r / tick) + 1, n)  # noqa: E731
    expected = sum(2 * side(rbound[g], xtick, ncol) * side(rbound[g], ytick, nrow) for g in touching)
    pairs, prisms = mod.hfield_work(env)
    assert pairs == len(touching) > 0
    assert prisms == expected


def test_line_search_cap_covers_what_mujoco_c_needs(robots):
    """experiments/solver_stats.py: on random-action episodes MuJoCo C (which stops its line
    search when done) never needs more evaluations than the env's cap (EnvConfig.ls_iterations)."""
    mod = load_script("solver_stats")
    for robot in robots:
        niter, neval, ncon = mod.robot_counts(robot, episodes=1, steps=100, rng=np.random.default_rng(0))
        assert len(niter) == len(ncon) == 100 * mod.FRAME_SKIP and niter.max() >= 1  # contacts: the solver ran
        assert 1 <= neval.max() <= EnvConfig().ls_iterations
        assert ncon.max() >= 1


def test_mujoco_versions_compares_one_version_with_itself(tmp_path):
    """experiments/mujoco_versions.py end to end on the bundled robots: measured twice with the
    same MuJoCo, every difference is 0; the old capsule inertia makes the robots lighter."""
    mod = load_script("mujoco_versions")
    mod.export(str(HERE / "robots"), tmp_path, states=4, seed=0)
    first = mod.measure(tmp_path)
    second = first.rename(tmp_path / "again.npz")
    first = mod.measure(tmp_path)
    table = mod.compare(str(second), str(first))
    rows = [line for line in table.splitlines() if line.startswith("| ") and "quantity" not in line
            and not line.startswith("| ---")]
    assert len(rows) == len(mod.MODEL_FIELDS) + 7
    assert all(row.split(" | ")[1] == "0.00e+00" and row.endswith("| 0 |") for row in rows)
    b = np.load(first)
    assert all(b[f"{n}/old_body_mass"].sum() < b[f"{n}/body_mass"].sum() for n in ("biped", "chain"))


def test_compaction_work_counts_env_iterations_on_a_hand_case():
    """experiments/solver_stats.py's bound for a solver loop that stops per env: 4 envs needing
    1, 5, 2 and 8 iterations, which the batched loop runs 8 times each (32 env-iterations)."""
    mod = load_script("solver_stats")
    counts = np.array([[1, 5, 2, 8]])
    # all 4 for 2 iterations (8), then the two still running (3 and 6 more) as one chunk of 2: 2 x 6
    assert mod.compaction_work(counts, first=2, chunk=2) == (8 + 12) / 32
    assert mod.compaction_work(counts, first=2, chunk=1) == (8 + 3 + 6) / 32  # each alone
    assert mod.compaction_work(counts, first=2, chunk=3) == (8 + 3 * 6) / 32  # a chunk is counted full
    assert mod.compaction_work(counts, first=8, chunk=2) == 1.0  # nothing left after the first phase
    # a second substep where every env needs 1: the batched loop runs 1 (4 env-iterations)
    assert mod.compaction_work(np.array([[1, 5, 2, 8], [1, 1, 1, 1]]), first=2, chunk=2) == (8 + 12 + 4) / 36
