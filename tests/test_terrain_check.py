"""Robots dropped on generated terrain collide with it in MJX as in MuJoCo C (mmjax.envs.terrain_check)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mmjax.envs.terrain_check import check
from side_by_side import in_threads
from unimals.robot import load_robot_dir

ROBOTS = Path(__file__).parent / "robots"
TASKS = ("vt", "obstacles", "cylinders", "escape")


def _drop(task: str):
    return check(load_robot_dir(ROBOTS), task, num_envs=2, steps=30, seed=3)


@pytest.fixture(scope="module")
def drops():
    """Every task's check, three threads side by side: VT, the escape bowl, and the obstacles
    then the cylinders (one template, so the cylinders reuse the obstacles' compiled program)."""
    vt, escape, (obstacles, cylinders) = in_threads(
        (_drop, "vt"), (_drop, "escape"), (lambda: (_drop("obstacles"), _drop("cylinders")),))
    return dict(vt=vt, escape=escape, obstacles=obstacles, cylinders=cylinders)


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_drop_on_terrain_matches_native(task, drops):
    """Each hand robot dropped onto relief of a fresh terrain of every terrain task (hills, steps
    and rubble; block edges; cylinder rims; bowl bumps): MJX and MuJoCo C touch it in the same
    control step at the same depth and move alike after the contact (criteria in
    `mmjax.envs.terrain_check`)."""
    results = drops[task]
    assert len(results) == 2
    for r in results:
        # both libraries touched the terrain, at the same depth, and the robot rests on it
        assert r.first_contact_step >= 0, r
        assert r.depth_gap < 5e-3, r
        assert r.torso_gap_after_contact < 2e-2, r
        assert r.rest_height_mjx > 0 and r.rest_height_c > 0, r
        assert r.passed, r


def test_check_terrain_rejects_flat_task():
    with pytest.raises(ValueError, match="terrain task"):
        check(load_robot_dir(ROBOTS), "ft", num_envs=1)
