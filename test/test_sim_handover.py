"""The bimanual handover in the MuJoCo robot: the cube starts on the left hand's side and must end across the
midline and forward, touched by both hands. The scripted expert (feedback on the cube) and the open-loop plan
that dextacwam-sim-eval --expert sends reach it; an idle robot and a one-handed placement do not count."""

from __future__ import annotations

import numpy as np
import pytest

import dextacwam_ros.sim  # noqa: F401 - sets MUJOCO_GL before mujoco is imported

pytest.importorskip("mujoco")

from dextacwam_ros.core import se3  # noqa: E402
from dextacwam_ros.sim.config import SimParams  # noqa: E402
from dextacwam_ros.sim.scene import HANDOVER_MID_Y_M  # noqa: E402
from dextacwam_ros.sim.tasks import HandoverTask, make_expert, make_plan, make_task, run_task, seeded_cube_start  # noqa: E402
from dextacwam_ros.sim.world import SimRobot  # noqa: E402


def _sim(seed: int) -> SimRobot:
    return SimRobot(SimParams(seed=seed, task="handover"), render_cameras=False)


@pytest.mark.parametrize("seed", [0, 11])
def test_the_expert_passes_the_cube_from_the_left_hand_to_the_right_hand_and_on_to_the_goal(seed: int) -> None:
    sim = _sim(seed)
    lay = sim.lay
    start = sim.cube_pose()
    np.testing.assert_allclose(start[:3, 3], seeded_cube_start(seed, lay, "handover"), atol=1e-9)
    assert start[1, 3] > HANDOVER_MID_Y_M + 0.05  # on the left hand's side
    ok, info = run_task(sim, task_name="handover", max_s=12.0)
    assert ok, info
    assert info["cube_touched"] == sorted(lay.hands)
    assert info["cube_end"][1] < 0.0 < info["cube_start"][1]  # across the midline
    assert sim.counters["blowup_resets"] == 0 and sim.counters["refused_workspace"] == 0


def test_an_idle_robot_leaves_the_cube_untouched_and_fails() -> None:
    sim = _sim(3)
    ok, info = run_task(sim, task_name="handover", act=False, max_s=2.0)
    assert not ok
    assert info["cube_touched"] == []
    np.testing.assert_allclose(info["cube_end"], info["cube_start"], atol=1e-3)


def test_success_needs_both_hands_to_have_touched_the_cube() -> None:
    task = make_task("handover", ("left", "right"))
    assert isinstance(task, HandoverTask)
    start = se3.make_pose(np.eye(3), np.array([0.45, 0.12, 0.025]))
    at_goal = se3.make_pose(np.eye(3), task.goal(start))
    assert task.goal(start)[:2].tolist() == pytest.approx([0.53, HANDOVER_MID_Y_M])
    assert task.success(start, at_goal, {"left", "right"})
    assert not task.success(start, at_goal, {"right"})  # one hand did it all: not a handover
    assert not task.success(start, at_goal)
    near = at_goal.copy()
    near[1, 3] += 0.03  # beyond the 2 cm tolerance
    assert not task.success(start, near, {"left", "right"})


def test_the_open_loop_plan_of_sim_eval_expert_succeeds_without_feedback() -> None:
    """What dextacwam-sim-eval --expert sends (as chunks) for the handover, followed here frame by frame."""
    sim = _sim(5)
    lay = sim.lay
    start = sim.cube_pose()
    plan = make_plan("handover", seeded_cube_start(5, lay, "handover"), {h: sim.ee_pose(h)[:3, 3] for h in lay.hands},
                     tuple(lay.hands))
    names = list(sim.names.hand_joints)
    sim.set_hand_targets(names, np.zeros(len(names)))
    moved = set()
    for k in range(int(np.ceil((plan.duration_s + 0.5) * lay.rate_hz))):
        targets = plan.targets(k / lay.rate_hz)
        assert set(targets) == set(lay.hands)
        for h, T in targets.items():
            assert sim.set_ee_target(h, T)
        sim.step()
        moved |= {h for h in lay.hands if np.linalg.norm(sim.ee_pose(h)[:3, 3] - plan.targets(0.0)[h][:3, 3]) > 0.05}
    assert moved == set(lay.hands)
    assert make_task("handover", tuple(lay.hands)).success(start, sim.cube_pose(), sim.cube_touched)


def test_the_handover_expert_needs_a_handover_scene() -> None:
    with pytest.raises(ValueError, match="handover"):
        make_expert("handover", SimRobot(SimParams(seed=0), render_cameras=False))
