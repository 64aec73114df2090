"""push_hidden: the push with a cube no camera sees, starting at a seeded x along a fixed line. Only touch tells
where the push begins: the scripted expert feels for the cube with its fingertip contacts and succeeds; the same
motion blind to the contact, one fixed push for every start, fails where the start is far from its guess."""

from __future__ import annotations

import numpy as np
import pytest

import dextacwam_ros.sim  # noqa: F401 - sets MUJOCO_GL before mujoco is imported

pytest.importorskip("mujoco")

from dextacwam_ros.sim.config import SimParams  # noqa: E402
from dextacwam_ros.sim.scene import HIDDEN_CUBE_X_RANGE_M, HIDDEN_CUBE_Y_M, hidden_cube_xy  # noqa: E402
from dextacwam_ros.sim.tasks import HiddenPushExpert, PushTask, make_expert, run_task, seeded_cube_start  # noqa: E402
from dextacwam_ros.sim.world import SimRobot  # noqa: E402

pytestmark = pytest.mark.timeout(300)


def test_the_cube_is_not_rendered_and_starts_on_the_line_at_the_seeded_x() -> None:
    sims = {t: SimRobot(SimParams(seed=3, task=t, cameras=["head"])) for t in ("push", "push_hidden")}
    hidden = sims["push_hidden"]
    x, y = hidden_cube_xy(3)
    assert HIDDEN_CUBE_X_RANGE_M[0] <= x <= HIDDEN_CUBE_X_RANGE_M[1] and y == HIDDEN_CUBE_Y_M
    np.testing.assert_allclose(hidden.cube_pose()[:2, 3], (x, y))
    np.testing.assert_allclose(seeded_cube_start(3, hidden.lay, "push_hidden")[:2], (x, y))
    assert len({round(hidden_cube_xy(s)[0], 4) for s in range(20)}) == 20  # another seed, another start
    # the hidden scene's head image equals the same scene with its cube moved out of every camera's view
    img_hidden = hidden.observe().cameras["head"]
    hidden.data.qpos[hidden._cube_qadr:hidden._cube_qadr + 3] = (0.0, 0.0, -5.0)
    import mujoco

    mujoco.mj_forward(hidden.model, hidden.data)
    np.testing.assert_array_equal(img_hidden, hidden.observe().cameras["head"])
    # ...while in the visible push scene moving the cube changes the image
    vis = sims["push"]
    img_vis = vis.observe().cameras["head"]
    vis.data.qpos[vis._cube_qadr:vis._cube_qadr + 3] = (0.0, 0.0, -5.0)
    mujoco.mj_forward(vis.model, vis.data)
    assert np.abs(img_vis.astype(int) - vis.observe().cameras["head"]).max() > 50
    for s in sims.values():
        s.close()


@pytest.mark.parametrize("seed", [0, 4, 7])
def test_the_expert_finds_the_cube_by_touch_and_pushes_it_to_the_goal(seed: int) -> None:
    sim = SimRobot(SimParams(seed=seed, task="push_hidden"), render_cameras=False)
    ok, info = run_task(sim, task_name="push_hidden", max_s=10.0)
    assert ok and info["found"], info
    # it felt the cube before pushing it: its palm stopped feeling about a cube half and the pads' depth behind
    # the cube's centre, not after the cube had moved
    gap = info["cube_start"][0] - info["x_touch"]
    assert 0.04 <= gap <= 0.055, info
    assert sim.counters["blowup_resets"] == 0 and sim.counters["refused_workspace"] == 0


def test_without_touch_one_fixed_push_fails_the_starts_far_from_its_guess() -> None:
    """Blind to the contact, the expert's motion pushes as if it touched at the middle of the start range: the
    near and far ends of the range fail (pushed too far, or never reached)."""
    mid = 0.5 * sum(HIDDEN_CUBE_X_RANGE_M) - 0.049  # where it would touch a cube starting mid-range
    results = {}
    for seed, x in sorted(((s, hidden_cube_xy(s)[0]) for s in range(40)), key=lambda sx: sx[1])[::13]:
        sim = SimRobot(SimParams(seed=seed, task="push_hidden"), render_cameras=False)
        results[round(x, 3)], _ = run_task(sim, max_s=10.0, expert=HiddenPushExpert(sim, PushTask(), blind_touch_x=mid))
    xs = sorted(results)
    assert len(xs) >= 3 and not results[xs[0]] and not results[xs[-1]], results


def test_the_hidden_push_expert_needs_the_hidden_scene() -> None:
    with pytest.raises(ValueError, match="push_hidden"):
        make_expert("push_hidden", SimRobot(SimParams(seed=0), render_cameras=False))
    with pytest.raises(ValueError, match="no scripted expert"):
        make_expert("wipe", SimRobot(SimParams(seed=0), render_cameras=False))


def test_a_recorded_hidden_push_succeeds_and_its_fingertip_images_show_the_touch(tmp_path) -> None:
    """dextacwam-sim-record --task push_hidden: the hidden scene (not the push's) is what gets recorded, and the
    touch the expert acted on is in the bag's fingertip images (the only sensor that shows the cube)."""
    import msg_adapters as ma
    from dextacwam_ros.bagio import open_bag
    from dextacwam_ros.layout import load_layout
    from dextacwam_ros.sim import record

    ep = record.record_episode(tmp_path / "ep", task="push_hidden", seed=4, max_duration_s=6.0, camera_hw=(48, 64))
    assert ep.success and ep.expert_done and not ep.blowup, ep.info
    np.testing.assert_allclose(ep.info["cube_start"][:2], hidden_cube_xy(4), atol=1e-4)
    lay, hand = load_layout(), ep.info["expert_hand"]
    topics = {lay.topic("tactile_raw", hand=h, finger=f): h for h in lay.hands for f in lay.fingers}
    bag = open_bag(tmp_path / "ep")
    first: dict[str, np.ndarray] = {}
    deformed = dict.fromkeys(lay.hands, 0)
    for m in bag.messages():
        if m.topic in topics:
            img = ma.image_to_array(bag.decode(m)).astype(np.int16)
            ref = first.setdefault(m.topic, img)  # the free-space first frame
            deformed[topics[m.topic]] += int(np.abs(img - ref).max() > 20)  # LED flicker: 1-2 gray levels
    assert deformed[hand] > 10 and all(n == 0 for h, n in deformed.items() if h != hand), deformed
