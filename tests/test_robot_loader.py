"""The robot loader: the limb tree read from MetaMorph-format MJCF, and a clear error for each
kind of bad input."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mujoco

from unimals.robot import RobotError, load_robot, load_robot_dir, native_mjcf, with_old_capsule_inertia

from benchmark_robots import BENCHMARK, REASON as BENCHMARK_REASON

HERE = Path(__file__).parent
ROBOTS = HERE / "robots"
BIPED = (ROBOTS / "xml" / "biped.xml").read_text()


def test_biped_tree_by_hand():
    r = load_robot(ROBOTS / "xml" / "biped.xml")
    assert [limb.name for limb in r.limbs] == ["torso/0", "limb/0", "limb/1", "limb/2"]
    assert [limb.parent for limb in r.limbs] == [-1, 0, 0, 0]
    assert [[j.axis_letter for j in limb.joints] for limb in r.limbs] == [[], ["y"], ["y"], ["x", "y"]]
    tail_x = r.limbs[3].joints[0]
    assert tail_x.axis == (0.0, 0.0, -1.0)
    np.testing.assert_allclose(tail_x.range, np.deg2rad([-30, 30]))
    assert tail_x.gear == 200 and tail_x.damping == 1 and tail_x.stiffness == 1 and tail_x.armature == 1
    assert r.dof == 4 and r.num_limbs == 3 and r.torso_height == 0.6
    assert r.exclusions == ((1, 2),)
    # parent-child pairs and the excluded sibling pair never collide; the rest do
    assert r.self_collision_pairs() == ((1, 3), (2, 3))
    assert r.self_collision_pairs(keep_exclusions=False) == ((1, 2), (1, 3), (2, 3))
    # mass from MuJoCo's compile: capsule of radius 0.05, segment 0.35, density 1000
    vol = np.pi * 0.05**2 * 0.35 + 4 / 3 * np.pi * 0.05**3
    assert r.limbs[1].mass == pytest.approx(1000 * vol)


def test_native_mjcf_adds_floor_and_filters_parents():
    import mujoco

    r = load_robot(ROBOTS / "xml" / "biped.xml")
    m = mujoco.MjModel.from_xml_string(native_mjcf(r, ground_z=1.0))
    assert m.body_pos[1][2] == pytest.approx(1.6)
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT == 0
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor") >= 0
    assert m.nexclude == 1
    m2 = mujoco.MjModel.from_xml_string(native_mjcf(r, keep_exclusions=False))
    assert m2.nexclude == 0


def _write(tmp_path, text, name="bad"):
    path = tmp_path / "xml" / f"{name}.xml"
    path.parent.mkdir(exist_ok=True)
    path.write_text(text)
    return path


BAD_CASES = {
    "unparsable": (BIPED.replace("</worldbody>", "", 1), "unparsable XML"),
    "no_torso": (BIPED.replace('"torso/0"', '"torso/9"'), "no body named 'torso/0'"),
    "slide_joint": (
        BIPED.replace('<joint name="limby/0" type="hinge"', '<joint name="limby/0" type="slide"'),
        "is not a hinge",
    ),
    "three_joints": (
        BIPED.replace(
            '<geom name="limb/2"',
            '<joint name="limby/9" type="hinge" class="normal_joint" range="-1 1" axis="0 1 0"/>'
            '<geom name="limb/2"',
        ),
        "has 3 joints",
    ),
    "motor_without_joint": (
        BIPED.replace('<motor joint="limby/0" gear="150" name="limby/0"/>', '<motor gear="150" name="limby/0"/>'),
        "has no joint",
    ),
    "motor_unknown_joint": (BIPED.replace('<motor joint="limby/0"', '<motor joint="limby/7"'), "unknown joint"),
    "joint_without_motor": (BIPED.replace('<motor joint="limby/0" gear="150" name="limby/0"/>', ""), "0 motors"),
    "box_limb": (BIPED.replace('type="capsule" fromto="0.0 0.0 0.0 -0.25 0.0 0.0" size="0.05"', 'type="box" size="0.1 0.1 0.1"'), "expected a capsule"),
    "bad_joint_name": (BIPED.replace('"limbx/2"', '"elbow"'), "not named limbx/K"),
    "y_before_x": (
        BIPED.replace('<joint name="limbx/2"', '<joint name="limbQ/2"')
        .replace('<joint name="limby/2"', '<joint name="limbx/2"')
        .replace('<joint name="limbQ/2"', '<joint name="limby/2"'),
        "expected x, y, or x then y",
    ),
}


def test_old_capsule_inertia_is_the_extended_cylinder():
    """MuJoCo 2.0's capsule mass and inertia: a cylinder of the capsule's radius and density, as
    long as its middle section plus one radius, about the capsule's axis; the torso's sphere and
    the collision shapes unchanged; the native model compiles the same values; and a second
    application changes nothing (the inertials are the XML's own then)."""
    robot = load_robot(HERE / "robots" / "xml" / "biped.xml")
    old = with_old_capsule_inertia(robot)
    native = mujoco.MjModel.from_xml_string(native_mjcf(old))
    assert old.limbs[0] == robot.limbs[0]
    for new, limb in zip(old.limbs[1:], robot.limbs[1:]):
        r, half = limb.geom_size[0], limb.geom_size[1]
        rho = limb.mass / (np.pi * r**2 * (2 * half + 4 * r / 3))  # MuJoCo's own: the capsule
        mass = rho * np.pi * r**2 * (2 * half + r)
        np.testing.assert_allclose(new.mass, mass, rtol=1e-12)
        axial, transverse = mass * r**2 / 2, mass * (3 * r**2 + (2 * half + r) ** 2) / 12
        np.testing.assert_allclose(sorted(new.inertia), [axial, transverse, transverse], rtol=1e-12)
        np.testing.assert_allclose(new.ipos, limb.geom_pos, atol=1e-15)
        assert (new.geom_type, new.geom_size, new.geom_pos) == (limb.geom_type, limb.geom_size, limb.geom_pos)
        b = mujoco.mj_name2id(native, mujoco.mjtObj.mjOBJ_BODY, limb.name)
        np.testing.assert_allclose(native.body_mass[b], new.mass, rtol=1e-15)
        np.testing.assert_allclose(native.body_inertia[b], new.inertia, rtol=1e-15)
    assert with_old_capsule_inertia(old) == old


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_input_names_file_and_problem(tmp_path, case):
    text, message = BAD_CASES[case]
    path = _write(tmp_path, text)
    with pytest.raises(RobotError) as err:
        load_robot(path)
    assert message in str(err.value)
    assert str(path) in str(err.value)


def test_too_many_limbs(tmp_path):
    path = _write(tmp_path, BIPED)
    with pytest.raises(RobotError, match="exceed MAX_LIMBS = 3"):
        load_robot(path, max_limbs=3)
    assert len(load_robot(path, max_limbs=4).limbs) == 4


def test_metadata_mismatch(tmp_path):
    path = _write(tmp_path, BIPED, "biped")
    meta = tmp_path / "metadata"
    meta.mkdir()
    (meta / "biped.json").write_text('{"dof": 5, "num_limbs": 3}')
    with pytest.raises(RobotError, match="metadata says dof = 5 but the XML has 4"):
        load_robot(path)


def test_missing_folder_and_empty_folder(tmp_path):
    with pytest.raises(RobotError, match="does not exist"):
        load_robot_dir(tmp_path / "nope")
    with pytest.raises(RobotError, match="no robot XML files"):
        load_robot_dir(tmp_path)


@pytest.mark.skipif(not BENCHMARK.exists(), reason=BENCHMARK_REASON)
def test_benchmark_statistics():
    robots = load_robot_dir(BENCHMARK)
    assert len(robots) == 100
    bodies = np.array([len(r.limbs) for r in robots])
    dofs = np.array([r.dof for r in robots])
    assert bodies.min() == 5 and bodies.max() == 11 and dofs.min() == 5 and dofs.max() == 15
    assert dofs.mean() == pytest.approx(10.70)
    # the benchmark files: gears {150..300}, all damping/armature/stiffness 1
    joints = [j for r in robots for j in r.joints]
    assert {j.gear for j in joints} == {150, 200, 250, 300}
    assert {(j.damping, j.armature, j.stiffness) for j in joints} == {(1.0, 1.0, 1.0)}
    assert sum(len(r.exclusions) > 0 for r in robots) == 24


def test_benchmark_folder_is_read_from_the_environment(tmp_path):
    """MMJAX_BENCH_ROBOTS points the benchmark-robot tests at their folder when ../shared is
    elsewhere; without it they look beside the repository."""
    code = "import benchmark_robots as b; print(b.BENCHMARK)"
    env = dict(os.environ, MMJAX_BENCH_ROBOTS=str(tmp_path / "robots100"))
    run = lambda env: subprocess.run([sys.executable, "-c", code], cwd=HERE, env=env, capture_output=True,  # noqa: E731
                                     text=True, check=True).stdout.strip()
    assert run(env) == str(tmp_path / "robots100")
    del env["MMJAX_BENCH_ROBOTS"]
    assert run(env) == str(HERE.resolve().parents[1] / "shared" / "unimals_100" / "train")
