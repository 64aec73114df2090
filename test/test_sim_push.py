"""The push task in the MuJoCo robot: success is computed in the sim, the scripted expert reaches it."""

from __future__ import annotations

import numpy as np
import pytest

import dextacwam_ros.sim  # noqa: F401 - sets MUJOCO_GL before mujoco is imported

pytest.importorskip("mujoco")

from dextacwam_ros.core import se3  # noqa: E402
from dextacwam_ros.sim.config import SimParams  # noqa: E402
from dextacwam_ros.sim.tasks import PushTask, run_task  # noqa: E402
from dextacwam_ros.sim.world import SimRobot  # noqa: E402


def test_the_scripted_expert_pushes_the_cube_to_the_goal_and_an_idle_robot_does_not() -> None:
    task = PushTask()
    sim = SimRobot(SimParams(seed=7), render_cameras=False)
    start = sim.cube_pose()
    ok, info = run_task(sim, task)
    assert ok, info
    assert np.linalg.norm(sim.cube_pose()[:2, 3] - task.goal(start)[:2]) <= task.tolerance_m
    assert sim.counters["blowup_resets"] == 0 and sim.counters["refused_workspace"] == 0
    idle = SimRobot(SimParams(seed=7), render_cameras=False)
    ok_idle, info_idle = run_task(idle, task, act=False)
    assert not ok_idle, info_idle
    np.testing.assert_allclose(info_idle["cube_end"], info["cube_start"], atol=1e-3)  # same seeded start, untouched


def test_push_success_needs_the_cube_at_the_goal_on_the_table_and_upright() -> None:
    task = PushTask(push_m=0.08, tolerance_m=0.02)
    start = se3.make_pose(np.eye(3), np.array([0.45, 0.16, 0.025]))
    at_goal = start.copy()
    at_goal[0, 3] += 0.08
    assert task.success(start, at_goal)
    yawed = at_goal.copy()
    yawed[:3, :3] = se3.so3_exp(np.array([0.0, 0.0, 1.2]))  # turned about z: still upright
    assert task.success(start, yawed)
    short = start.copy()
    short[0, 3] += 0.05
    assert not task.success(start, short)
    lifted = at_goal.copy()
    lifted[2, 3] += 0.05
    assert not task.success(start, lifted)
    tipped = at_goal.copy()
    tipped[:3, :3] = se3.so3_exp(np.array([0.6, 0.0, 0.0]))
    assert not task.success(start, tipped)
