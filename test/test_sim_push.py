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


def _pushed(start: np.ndarray, dx: float) -> np.ndarray:
    cube = start.copy()
    cube[0, 3] += dx
    return cube


def test_a_push_through_the_goal_is_no_success_and_a_push_that_stops_there_is() -> None:
    from dextacwam_ros.sim.tasks import SettledSuccess

    task, dt = PushTask(push_m=0.08, tolerance_m=0.02), 1.0 / 3.0  # sim_node judges every 10 frames at 30 Hz
    start = se3.make_pose(np.eye(3), np.array([0.45, 0.16, 0.025]))
    # 5 cm/s from the start to 16 cm, through the whole 2 cm window: inside at several judgements, never settled
    through = SettledSuccess(task, settle_s=0.5)
    xs = np.arange(0.0, 0.16, 0.05 * dt)
    inside = [task.success(start, _pushed(start, x)) for x in xs]
    assert sum(inside) >= 2
    assert not any(through.update(k * dt, start, _pushed(start, x)) for k, x in enumerate(xs))
    # the old rule, settle_s 0: the first judgement inside the window
    first = SettledSuccess(task, settle_s=0.0)
    assert [first.update(k * dt, start, _pushed(start, x)) for k, x in enumerate(xs)] == inside
    # pushed to 8 cm, then at rest: at rest from the judgement after it stopped, a success 0.5 s (two judgements) later
    stops = SettledSuccess(task, settle_s=0.5)
    path = [min(x, 0.08) for x in np.arange(0.0, 0.16, 0.05 * dt)]
    results = [stops.update(k * dt, start, _pushed(start, x)) for k, x in enumerate(path)]
    k_stop = next(k for k, x in enumerate(path) if x == 0.08)
    assert not any(results[:k_stop + 3]) and all(results[k_stop + 3:]) and len(results) > k_stop + 3
    # moved out of the window again: no longer a success, and the hold starts over
    assert not stops.update(len(path) * dt, start, _pushed(start, 0.12))
    assert not stops.update((len(path) + 1) * dt, start, _pushed(start, 0.08))
    with pytest.raises(ValueError, match="settle_s"):
        SettledSuccess(task, settle_s=-1.0)
