"""The padded template: tree merge, index maps and masks by hand, equivalence with native MuJoCo
(through the command itself), and a mixed batch whose envs switch robots at reset."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mmjax import physics
from mmjax.template import PAIR_OFF_MARGIN, build_template, merge_trees
from unimals.robot import load_robot, load_robot_dir, native_mjcf

from benchmark_robots import BENCHMARK, REASON as BENCHMARK_REASON
from side_by_side import in_threads

HERE = Path(__file__).parent
ROOT = HERE.parent
BUNDLED = ROOT / "unimals" / "data" / "train"


@pytest.fixture(scope="module")
def two_robots():
    return [load_robot(HERE / "robots" / "xml" / "biped.xml"), load_robot(HERE / "robots" / "xml" / "chain.xml")]


@pytest.fixture(scope="module")
def two_robot_template(two_robots):
    return build_template(two_robots)


def test_merge_embeds_every_tree(two_robots):
    tree = merge_trees(two_robots)
    # chain (5 bodies) is merged first; the biped's three torso children need a third torso slot
    assert tree.num_slots == 6
    assert tree.parent[0] == -1
    for s, p in enumerate(tree.parent):  # depth-first pre-order: a parent precedes its children
        assert p < s
    for robot, slots in zip(two_robots, tree.slot_of):
        assert slots[0] == 0 and len(set(slots)) == len(slots)
        for i, limb in enumerate(robot.limbs[1:], start=1):
            assert tree.parent[slots[i]] == slots[limb.parent]


@pytest.mark.skipif(not BENCHMARK.exists(), reason=BENCHMARK_REASON)
def test_benchmark_template_size():
    robots = load_robot_dir(BENCHMARK)
    t = build_template(robots)
    s = t.summary()
    # the design note's greedy merge gives 28 slots and 201 self pairs; ours must not be worse
    assert s["template_bodies"] <= 28 and s["self_pairs"] <= 201
    assert s["floor_pairs"] == s["template_bodies"]


def test_index_maps_and_masks_by_hand(two_robots, two_robot_template):
    t = two_robot_template
    maps = t.maps
    m = t.mj_model
    assert maps.token_mask.sum(axis=1).tolist() == [4, 5]
    # biped: torso none, legs y only, tail x and y; chain: x, x+y, y, x
    assert maps.joint_mask[0, :4].tolist() == [[False, False], [False, True], [False, True], [True, True]]
    assert maps.joint_mask[1, :5].tolist() == [[False, False], [True, False], [True, True], [False, True], [True, False]]
    assert not maps.joint_mask[:, 5:].any() and not maps.token_mask[:, 5:].any()
    for k, robot in enumerate(two_robots):
        slots = t.layout.tree.slot_of[k]
        mk = t.mj_models[k]
        for tok, limb in enumerate(robot.limbs):
            assert maps.token_body[k, tok] == slots[tok] + 1
            np.testing.assert_allclose(mk.body_mass[slots[tok] + 1], limb.mass)
            for j in limb.joints:
                a = "xy".index(j.axis_letter)
                jid = maps.joint_id[k, tok, a]
                assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, jid) == f"s{slots[tok]}{j.axis_letter}"
                np.testing.assert_allclose(mk.jnt_axis[jid], j.axis)
                np.testing.assert_allclose(mk.jnt_range[jid], j.range)
                u = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"s{slots[tok]}{j.axis_letter}")
                assert maps.actuator_action[k, u] == 2 * tok + a and mk.actuator_gear[u, 0] == j.gear
        # ghosts: no mass, zero axis, zero gear; coordinate masks count the robot's own dofs
        ghost_bodies = set(range(1, m.nbody)) - {s + 1 for s in slots}
        assert all(mk.body_mass[b] == 0 for b in ghost_bodies)
        real_joints = set(maps.joint_id[k][maps.joint_mask[k]].tolist())
        for jid in set(range(1, m.njnt)) - real_joints:
            assert not mk.jnt_axis[jid].any()
        assert not mk.actuator_gear[~maps.actuator_mask[k], 0].any()
        assert maps.qpos_mask[k].sum() == 7 + robot.dof and maps.qvel_mask[k].sum() == 6 + robot.dof
        # one floor pair per real slot plus the robot's own self pairs are active
        active = (mk.pair_margin > PAIR_OFF_MARGIN).sum()
        assert active == len(robot.limbs) + len(robot.self_collision_pairs())

    # actions scatter to motors by the maps: motor u gets action slot actuator_action[k, u]
    actions = jnp.arange(24.0)[None].repeat(2, 0)
    ctrl = np.asarray(physics.actions_to_ctrl(jnp.asarray(maps.actuator_action), jnp.asarray(maps.actuator_mask), actions))
    np.testing.assert_array_equal(ctrl, np.where(maps.actuator_mask, maps.actuator_action, 0))


def test_template_rejects_too_many_limbs(two_robots):
    from mmjax.template import TemplateError

    with pytest.raises(TemplateError, match="exceed max_limbs = 4"):
        build_template(two_robots, max_limbs=4)


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_check_command_passes_on_sample(tmp_path):
    """``python -m mmjax.template check`` on the hand-written robots, two bundled generated ones
    and, when present, two benchmark robots: one template, float64, 20 states per robot, with
    the env's line-search cap (EnvConfig.ls_iterations) on the template side."""
    from mmjax.envs import EnvConfig

    folder = tmp_path / "robots"
    for sub in ("xml", "metadata"):
        (folder / sub).mkdir(parents=True)
    sources = [HERE / "robots"] + [BUNDLED] + ([BENCHMARK] if BENCHMARK.exists() else [])
    for src in sources:
        names = sorted(p.stem for p in (src / "xml").glob("*.xml"))[:2]
        for name in names:
            shutil.copy(src / "xml" / f"{name}.xml", folder / "xml")
            if (src / "metadata" / f"{name}.json").exists():
                shutil.copy(src / "metadata" / f"{name}.json", folder / "metadata")
    proc = subprocess.run(
        [sys.executable, "-m", "mmjax.template", "check", str(folder), "--states", "20", "--json",
         "--rollout-steps", "0", "--no-float32", "--ls-iterations", str(EnvConfig().ls_iterations)],
        capture_output=True, text=True, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads(proc.stdout)
    assert report["passed"] and len(report["results"]) == 2 * len(sources)
    for r in report["results"]:
        assert r["qacc_err"] <= 1e-6 and r["qpos_err"] <= 1e-6 and r["qvel_err"] <= 1e-6
        assert r["ghost_qacc"] == 0.0 and r["same_contacts"]
    assert any(r["contact_fraction"] > 0 for r in report["results"])  # contacts were exercised


def test_old_capsule_inertia_template_matches_native_mujoco(two_robots):
    """``--env.exact-capsule-inertia False`` (the reference preset's): the env's template has
    MuJoCo 2.0's lighter capsule limbs, the torso as it was, and passes the equivalence check
    against native MuJoCo C built from the same robots."""
    from mmjax.envs import EnvConfig
    from mmjax.envs.core import template_for
    from mmjax.equivalence import check_template

    exact = template_for(two_robots, EnvConfig())
    old = template_for(two_robots, EnvConfig(exact_capsule_inertia=False))
    for e, o in zip(exact.mj_models, old.mj_models):
        assert o.body_mass[1] == e.body_mass[1]  # the torso's sphere
        assert 0.9 * e.body_mass[2:].sum() < o.body_mass[2:].sum() < 0.97 * e.body_mass[2:].sum()
    with jax.enable_x64(True):
        results = check_template(old, num_states=20, float32=False, rollout_steps=0)
    assert [r.passed for r in results] == [True, True], results


def test_check_command_bad_folder(tmp_path):
    from mmjax.equivalence import main

    assert main(["check", str(tmp_path / "missing")]) == 2


def test_check_command_bad_solver_and_contact_caps(capsys):
    from mmjax.equivalence import main

    for flag in ("--ls-iterations", "--solver-iterations"):
        assert main(["check", str(HERE / "robots"), "--limit", "1", flag, "0"]) == 2
        assert capsys.readouterr().err.strip().splitlines()[-1] == f"error: {flag} must be positive"
    # an integer contact cap on Warp: the env config's rule, refused before anything is built
    assert main(["check", str(HERE / "robots"), "--backend", "warp", "--max-contacts", "24"]) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("error: --max-contacts 24 ") and "JAX-backend contact cap" in last


def _c_forward_own_contacts(native, d, mjx_contacts):
    """MuJoCo C's forward dynamics with its own collision detection: which geoms touch, where,
    how deep and along which normal are C's. Only each contact's tangent axes are turned to
    those of the MJX contact of the same geom pair (the nearest one), keeping C's normal: any
    orthonormal tangent basis is a valid frame, but the pyramidal friction cone's edges lie along
    it, and MJX and C choose it differently for sphere contacts. Returns (largest |n_MJX - n_C|
    and |dist_MJX - dist_C| over the matched contacts, contacts only one side has)."""
    mujoco.mj_fwdPosition(native, d)
    used, normal_gap, dist_gap = set(), 0.0, 0.0
    for j in range(d.ncon):
        g1, g2 = int(d.contact.geom1[j]), int(d.contact.geom2[j])
        cands = [a for a, c in enumerate(mjx_contacts) if a not in used and {c[0], c[1]} == {g1, g2}]
        if not cands:
            continue
        a = min(cands, key=lambda a: np.linalg.norm(mjx_contacts[a][3] - d.contact.pos[j]))
        used.add(a)
        m1, _, dist, _, frame = mjx_contacts[a]
        n = d.contact.frame[j][:3].copy()
        normal = frame[:3] if m1 == g1 else -frame[:3]  # the normal points from geom1 to geom2
        normal_gap = max(normal_gap, float(np.linalg.norm(normal - n)))
        dist_gap = max(dist_gap, abs(float(dist - d.contact.dist[j])))
        t1 = frame[3:6] - np.dot(frame[3:6], n) * n
        t1 /= np.linalg.norm(t1)
        d.contact.frame[j][3:6], d.contact.frame[j][6:9] = t1, np.cross(n, t1)
    for stage in (mujoco.mj_makeConstraint, mujoco.mj_island, mujoco.mj_projectConstraint, mujoco.mj_fwdVelocity,
                  mujoco.mj_fwdActuation, mujoco.mj_fwdAcceleration, mujoco.mj_fwdConstraint):
        stage(native, d)
    return normal_gap, dist_gap, (d.ncon - len(used)) + (len(mjx_contacts) - len(used))


@pytest.mark.slow
def test_contact_forces_match_plain_mujoco_c(two_robots):
    """Contact physics of the template (float64) against MuJoCo C running its own collision
    detection on each robot's own MJCF, unlike the template check, which feeds MJX's contact
    geometry to C. States: a C trajectory of each robot settling from its spawn pose with zero
    control, then pushing with random controls (resting and sliding floor contacts, limbs
    touching each other as they move), and random joint angles in the air (limb-limb contacts).
    Both libraries must find the same contacts (geom pairs) at the same distances (1e-6 m), and
    qacc and the constraint forces qfrc_constraint must agree, relative ||MJX - C|| / max(||C||, 1):

    * to 1e-9 where every contact is with the floor: plane contacts have the same geometry in both,
      the rest is the two solvers' convergence (measured <= 5e-12);
    * to 1e-9 + 5 x the largest difference of the contact normals where limbs touch: MJX
      regularises the closest points of two capsule axes (by 1e-6), which tilts the normal of a
      deep capsule-capsule overlap (by up to ~1e-2 where the axes nearly cross) and the contact
      force with it; measured qacc errors are at most 2.3 x the normal difference.

    The only convention aligned is the tangent basis (see `_c_forward_own_contacts`): without it
    a sphere on the floor alone differs by 8.5e-2 in qacc, with it by 4e-12."""
    from mmjax.equivalence import native_ctrl_map, native_geom_map, sample_states

    robots = two_robots + [load_robot(BUNDLED / "xml" / f"{name}.xml") for name in ("gen-0-0", "gen-0-13")]
    with jax.enable_x64(True):  # the MJX model from MuJoCo's float64 values, not float32-rounded ones
        t = build_template(robots)
    maps, m0 = t.maps, t.mj_model
    states, owners = [], []
    for k, robot in enumerate(robots):
        native = mujoco.MjModel.from_xml_string(native_mjcf(robot, ground_z=1.0))
        d = mujoco.MjData(native)
        rng = np.random.default_rng(k)
        for step in range(800):
            if step >= 400 and step % 40 == 0:
                d.ctrl[:] = rng.uniform(-1, 1, native.nu)
            mujoco.mj_step(native, d)
            if step >= 300 and step % 20 == 0:
                states.append((d.qpos.copy(), d.qvel.copy(), d.ctrl.copy()))
                owners.append(k)
        qpos, qvel, ctrl = sample_states(native, robot, 60, rng, 1.0)
        for i in range(1, 60, 2):  # the floating half
            states.append((qpos[i], qvel[i], ctrl[i]))
            owners.append(k)
    n = len(states)
    Q, V, U = np.zeros((n, m0.nq)), np.zeros((n, m0.nv)), np.zeros((n, m0.nu))
    natives, index = [], []
    for k, robot in enumerate(robots):
        native = mujoco.MjModel.from_xml_string(native_mjcf(robot, ground_z=1.0))
        natives.append(native)
        index.append((maps.native_qposadr[k, : native.nq], maps.native_dofadr[k, : native.nv],
                      native_ctrl_map(t, k, native), native_geom_map(t, k)))
    for i, ((q, v, u), k) in enumerate(zip(states, owners)):
        qa, va, cm, _ = index[k]
        Q[i, qa], V[i, va], U[i, cm] = q, v, u
    with jax.enable_x64(True):
        f64 = lambda x: jnp.asarray(x, jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x  # noqa: E731
        stacked = jax.tree.map(f64, t.model)
        data = jax.tree.map(f64, physics.batch_data(t, n)).replace(
            qpos=jnp.asarray(Q), qvel=jnp.asarray(V), ctrl=jnp.asarray(U))
        out = jax.jit(physics.forward)(stacked, jnp.asarray(owners), data)  # the env's physics path
        c = out._impl.contact
        qacc, qfrc = np.asarray(out.qacc), np.asarray(out.qfrc_constraint)
        dist, pos, frame, geom = (np.asarray(x) for x in (c.dist, c.pos, c.frame, c.geom))
        active = dist < np.asarray(c.includemargin)
    rel = lambda a, b: np.linalg.norm(a - b) / max(np.linalg.norm(b), 1.0)  # noqa: E731
    seen = {"floor": 0, "limbs": 0}
    for i, ((q, v, u), k) in enumerate(zip(states, owners)):
        native, (qa, va, _, gmap) = natives[k], index[k]
        d = mujoco.MjData(native)
        d.qpos[:], d.qvel[:], d.ctrl[:] = q, v, u
        ours = [(gmap[int(geom[i, a, 0])], gmap[int(geom[i, a, 1])], dist[i, a], pos[i, a], frame[i, a].reshape(-1))
                for a in np.nonzero(active[i])[0]]
        normal_gap, dist_gap, unmatched = _c_forward_own_contacts(native, d, ours)
        assert unmatched == 0 and dist_gap < 1e-6, (robots[k].name, i, unmatched, dist_gap)
        if d.ncon == 0:
            continue
        limbs = any(d.contact.geom1[j] != 0 and d.contact.geom2[j] != 0 for j in range(d.ncon))
        seen["limbs" if limbs else "floor"] += 1
        tol = 1e-9 + (5 * normal_gap if limbs else 0.0)
        err_qacc, err_force = rel(qacc[i][va], d.qacc), rel(qfrc[i][va], d.qfrc_constraint)
        assert err_qacc <= tol and err_force <= tol, (robots[k].name, i, limbs, err_qacc, err_force, normal_gap)
    assert seen["floor"] >= 20 and seen["limbs"] >= 60, seen


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_mixed_batch_switches_robots_at_reset(two_robots, two_robot_template):
    """Envs of different robots step in one vmap; a reset with new robot indices switches
    robots (a gather, no recompile), and every env matches native MuJoCo for its robot. Reset
    and step are jitted, as the env runs them (eager MJX compiles op by op: minutes)."""
    t = two_robot_template
    maps = t.maps
    reset, step = jax.jit(physics.reset), jax.jit(physics.step, static_argnums=4)
    with jax.enable_x64(True):
        stacked = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x,
                               t.model)
        data0 = physics.batch_data(t, 4)
        qmask, vmask = jnp.asarray(maps.qpos_mask), jnp.asarray(maps.qvel_mask)
        natives = [mujoco.MjModel.from_xml_string(native_mjcf(r, ground_z=1.0)) for r in two_robots]
        rng = np.random.default_rng(0)
        for round_, idx in enumerate(([0, 1, 1, 0], [1, 0, 0, 1])):
            idx = jnp.asarray(idx)
            data = reset(stacked, qmask, vmask, data0, idx, jax.random.PRNGKey(round_))
            qpos = np.asarray(data.qpos)
            for n, k in enumerate(np.asarray(idx)):
                assert qpos[n, 2] == pytest.approx(1.0 + two_robots[k].torso_height, abs=0.006)
                assert not qpos[n][~maps.qpos_mask[k]].any()  # ghost coordinates stay 0
            ctrl_actions = jnp.asarray(rng.uniform(-1, 1, (4, 24)))
            ctrl = physics.actions_to_ctrl(jnp.asarray(maps.actuator_action)[idx], jnp.asarray(maps.actuator_mask)[idx],
                                           ctrl_actions)
            stepped = step(stacked, idx, data, ctrl, 4)
            for n, k in enumerate(np.asarray(idx)):
                native = natives[k]
                d = mujoco.MjData(native)
                qa, va = maps.native_qposadr[k, : native.nq], maps.native_dofadr[k, : native.nv]
                d.qpos[:], d.qvel[:] = qpos[n][qa], np.asarray(data.qvel)[n][va]
                for u in np.nonzero(maps.actuator_mask[k])[0]:
                    jname = mujoco.mj_id2name(t.mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, u)
                    slot, letter = int(jname[1:-1]), jname[-1]
                    limb = t.layout.tree.slot_of[k].index(slot)
                    a = mujoco.mj_name2id(native, mujoco.mjtObj.mjOBJ_ACTUATOR, f"limb{letter}/{two_robots[k].limbs[limb].name.split('/')[1]}")
                    d.ctrl[a] = float(ctrl[n, u])
                for _ in range(4):
                    mujoco.mj_step(native, d)
                np.testing.assert_allclose(np.asarray(stepped.qpos)[n][qa], d.qpos, atol=1e-9)
                np.testing.assert_allclose(np.asarray(stepped.qvel)[n][va], d.qvel, atol=1e-7)


@pytest.mark.slow
def test_contact_caps_drop_only_ghost_contacts_or_say_when_full(two_robots):
    """``max_contacts="exact"`` (``--env.max-contacts exact``): the cap is the most contacts among
    one robot's own geoms, counted here from the uncapped template itself (its contacts nearer
    than 5 m: a robot's own geoms are nearer than that to each other and to the floor, ghosts far
    farther), and the forward dynamics (float64) of states with floor and limb contacts are the
    uncapped template's. An integer cap keeps that many, the nearest: with 1, the cap is full
    (`contact_cap_reached`) exactly where the uncapped template has an active contact."""
    from mmjax.equivalence import sample_states

    robots = two_robots
    with jax.enable_x64(True):
        full, capped, one = (build_template(robots, max_contacts=c) for c in (None, "exact", 1))
    assert full.layout.max_contact_points is None and one.layout.max_contact_points == 1
    assert full.layout.self_pairs == capped.layout.self_pairs and capped.summary()["max_contact_points"] is not None
    maps, m0 = full.maps, full.mj_model
    rng = np.random.default_rng(0)
    rows, owners = [], []
    for k, robot in enumerate(robots):
        native = mujoco.MjModel.from_xml_string(native_mjcf(robot, ground_z=1.0))
        qpos, qvel, ctrl = sample_states(native, robot, 40, rng, 1.0)
        for i in range(40):
            q, v = np.zeros(m0.nq), np.zeros(m0.nv)
            q[maps.native_qposadr[k, : native.nq]], v[maps.native_dofadr[k, : native.nv]] = qpos[i], qvel[i]
            rows.append((q, v))
            owners.append(k)
    with jax.enable_x64(True):
        Q, V = (jnp.asarray(np.stack(x)) for x in zip(*rows))

    def forward(t):  # float64, in a thread of its own (the x64 setting is per thread)
        with jax.enable_x64(True):
            f64 = lambda x: jnp.asarray(x, jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x  # noqa: E731
            data = jax.tree.map(f64, physics.batch_data(t, len(rows))).replace(qpos=Q, qvel=V)
            return jax.jit(physics.forward)(jax.tree.map(f64, t.model), jnp.asarray(owners), data)

    outs = in_threads(*[(forward, t) for t in (full, capped, one)])
    assert all(o.qacc.dtype == jnp.float64 for o in outs)
    near = np.asarray(outs[0]._impl.contact.dist) < 5.0
    own = [int(near[np.asarray(owners) == k].sum(-1).max()) for k in range(len(robots))]
    assert max(own) == capped.layout.max_contact_points == outs[1]._impl.contact.dist.shape[-1]
    assert outs[0]._impl.contact.dist.shape[-1] > capped.layout.max_contact_points  # the cap drops some
    active = [np.asarray(o._impl.contact.dist < o._impl.contact.includemargin).sum(-1) for o in outs]
    assert (active[0] >= 2).sum() >= 10 and (active[0] == 0).sum() >= 10  # several contacts at once, and none
    np.testing.assert_array_equal(active[0], active[1])
    np.testing.assert_allclose(np.asarray(outs[1].qacc), np.asarray(outs[0].qacc), rtol=1e-9, atol=1e-9)
    assert not np.asarray(physics.contact_cap_reached(capped, outs[1])).any()
    assert outs[2]._impl.contact.dist.shape[-1] == 1
    np.testing.assert_array_equal(np.asarray(physics.contact_cap_reached(one, outs[2])), active[0] >= 1)


def test_env_reports_a_full_contact_cap_and_refuses_another_templates(two_robots):
    """The env's info carries ``contact_cap_reached`` (per env, bool); a template built with
    another cap than the env's config is refused; bad caps are one-line config problems."""
    from mmjax.envs import EnvConfig, EnvError, make_env

    env = make_env(two_robots, EnvConfig(max_contacts=1), num_envs=3)
    probs = jnp.ones(2) / 2
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0), probs)
    actions = jax.ShapeDtypeStruct((3, env.template.maps.joint_mask.shape[1] * 2), jnp.float32)
    info = jax.eval_shape(env.step, state, actions, probs).info
    assert info["contact_cap_reached"].shape == (3,) and info["contact_cap_reached"].dtype == bool
    assert state.data._impl.contact.dist.shape == (3, 1)
    with pytest.raises(EnvError, match="contact cap"):
        make_env(env.template, EnvConfig(), num_envs=2)
    assert EnvConfig(max_contacts=0).problems() and EnvConfig(max_contacts=24, physics_backend="warp").problems()
    assert not EnvConfig(max_contacts="exact").problems() and not EnvConfig(max_contacts=24).problems()
    # the default is the exact cap, which Warp keeps anyway (only contacts within margin)
    assert EnvConfig().max_contacts == "exact" and not EnvConfig(physics_backend="warp").problems()
    assert make_env(two_robots, EnvConfig(), num_envs=2).template.layout.max_contact_points is not None
