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

HERE = Path(__file__).parent
ROOT = HERE.parent
BENCHMARK = ROOT.parent / "shared" / "unimals_100" / "train"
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


@pytest.mark.skipif(not BENCHMARK.exists(), reason="benchmark robots (../shared) not present")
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


def test_check_command_bad_folder(tmp_path):
    from mmjax.equivalence import main

    assert main(["check", str(tmp_path / "missing")]) == 2


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_mixed_batch_switches_robots_at_reset(two_robots, two_robot_template):
    """Envs of different robots step in one vmap; a reset with new robot indices switches
    robots (a gather, no recompile), and every env matches native MuJoCo for its robot."""
    t = two_robot_template
    maps = t.maps
    with jax.enable_x64(True):
        stacked = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x,
                               t.model)
        data0 = physics.batch_data(t, 4)
        qmask, vmask = jnp.asarray(maps.qpos_mask), jnp.asarray(maps.qvel_mask)
        natives = [mujoco.MjModel.from_xml_string(native_mjcf(r, ground_z=1.0)) for r in two_robots]
        rng = np.random.default_rng(0)
        for round_, idx in enumerate(([0, 1, 1, 0], [1, 0, 0, 1])):
            idx = jnp.asarray(idx)
            data = physics.reset(stacked, qmask, vmask, data0, idx, jax.random.PRNGKey(round_))
            qpos = np.asarray(data.qpos)
            for n, k in enumerate(np.asarray(idx)):
                assert qpos[n, 2] == pytest.approx(1.0 + two_robots[k].torso_height, abs=0.006)
                assert not qpos[n][~maps.qpos_mask[k]].any()  # ghost coordinates stay 0
            ctrl_actions = jnp.asarray(rng.uniform(-1, 1, (4, 24)))
            ctrl = physics.actions_to_ctrl(jnp.asarray(maps.actuator_action)[idx], jnp.asarray(maps.actuator_mask)[idx],
                                           ctrl_actions)
            stepped = physics.step(stacked, idx, data, ctrl, 4)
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
