"""The MuJoCo robot (dextacwam_ros.sim, ROS-free): scene from the layout, fingertip images, determinism, refusals."""

from __future__ import annotations

import copy

import numpy as np
import pytest

import dextacwam_ros.sim  # noqa: F401 - sets MUJOCO_GL before mujoco is imported

pytest.importorskip("mujoco")

from dextacwam_ros.core import se3  # noqa: E402
from dextacwam_ros.layout import layout_from_dict, load_layout  # noqa: E402
from dextacwam_ros.sim.config import SimParams  # noqa: E402
from dextacwam_ros.sim.scene import FINGER_RADIUS_M, GEL_M  # noqa: E402
from dextacwam_ros.sim.world import SimRobot, home_pose  # noqa: E402

# pads facing down (palm normal -z), fingers pointing +x, tilted so that the fingertips are lowest
R_PADS_DOWN = np.stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]], axis=-1) @ se3.so3_exp(np.array([-0.08, 0.0, 0.0]))


def _sim(**kw) -> SimRobot:
    kw.setdefault("camera_height", 48)
    kw.setdefault("camera_width", 64)
    return SimRobot(SimParams(**kw))


def _press(sim: SimRobot, hand: str, z_end: float = 0.030) -> None:
    """Bring one hand's finger pads down onto the table (above it first, then down to z_end)."""
    for z in (0.06, 0.04, z_end):
        assert sim.set_ee_target(hand, se3.make_pose(R_PADS_DOWN, np.array([0.30, 0.25 if hand == "left" else -0.25, z])))
        for _ in range(25):
            assert sim.step()


def test_the_scene_is_generated_from_the_layout_names() -> None:
    import mujoco

    raw = copy.deepcopy(load_layout().raw)
    raw["cameras"] = ["top", "l_cam", "r_cam"]
    raw["fingers"] = ["f1", "f2", "f3", "f4", "f5"]
    raw["joints"]["left_hand"] = {"names": [f"lh{i}" for i in range(22)]}
    lay = layout_from_dict(raw)
    sim = SimRobot(SimParams(camera_height=32, camera_width=32, cameras=["top", "r_cam"]), layout=lay)
    m = sim.model
    for cam in lay.cameras:
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, cam) >= 0, cam
    for j in lay.hand_joint_names:
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) >= 0, j
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, j) >= 0, j
    for h in lay.hands:
        for f in lay.fingers:
            assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"{h}_{f}_tactile") >= 0
    assert m.nu == len(lay.hand_joint_names) and m.nsensor == lay.n_fingers_total
    assert m.opt.timestep == pytest.approx(0.001)
    obs = sim.observe()
    assert set(obs.cameras) == {"top", "r_cam"} and obs.cameras["top"].shape == (32, 32, 3)
    assert obs.joint_names == lay.all_joint_names and obs.position.shape == (len(lay.all_joint_names),)
    assert set(obs.tactile) == {(h, f) for h in lay.hands for f in lay.fingers}
    assert all(img.shape == lay.tactile_native_hw and img.dtype == np.uint8 for img in obs.tactile.values())
    # the taxels lie on each pad, GEL_M outside its rigid face
    g = sim._pad[sim.fingers[0]]
    verts = m.mesh_vert[m.mesh_vertadr[0]:m.mesh_vertadr[0] + m.mesh_vertnum[0]]
    R = se3.quat_to_matrix(np.roll(m.geom_quat[g], -1))
    body = verts @ R.T + m.geom_pos[g]
    np.testing.assert_allclose(body[:, 1], FINGER_RADIUS_M + GEL_M, atol=1e-6)
    with pytest.raises(ValueError, match="not layout cameras"):
        SimRobot(SimParams(cameras=["nope"]), layout=lay)


def test_fingertip_images_are_undeformed_in_free_space_and_deform_at_a_contact() -> None:
    sim = _sim(seed=2)
    for _ in range(10):
        assert sim.step()
    obs = sim.observe(images=True)
    for k, img in obs.tactile.items():
        ref = sim.tactile_renderers[k].reference
        assert not obs.contacts[k].active, k
        assert np.abs(img.astype(int) - ref).max() <= 1, k  # the reference, up to the LED flicker
        assert np.all(obs.wrenches[k] == 0.0), k
    _press(sim, "left")
    obs = sim.observe()
    pressed = [k for k in sim.fingers if k[0] == "left" and obs.contacts[k].active]
    assert len(pressed) >= 3, {k: obs.contacts[k] for k in sim.fingers}
    for k in pressed:
        diff = np.abs(obs.tactile[k].astype(int) - sim.tactile_renderers[k].reference)
        assert diff.max() > 60 and (diff > 10).sum() > 500, (k, diff.max(), (diff > 10).sum())
        assert obs.wrenches[k][2] < -0.1, (k, obs.wrenches[k])  # pushed into the pad
        assert obs.taxel_depth[k].max() > 0.0
    for k in sim.fingers:
        if k[0] == "right":
            assert not obs.contacts[k].active
            assert np.abs(obs.tactile[k].astype(int) - sim.tactile_renderers[k].reference).max() <= 1
    assert sim.counters["blowup_resets"] == 0


def _episode(seed: int, frames: int = 12) -> list:
    sim = _sim(seed=seed, cameras=["head", "left_wrist"])
    out = []
    names = list(sim.names.hand_joints)
    for k in range(frames):
        T = home_pose(0)
        T[:3, 3] += np.array([0.01 * k, -0.005 * k, -0.01 * k])
        sim.set_ee_target("left", T)
        sim.set_hand_targets(names, np.full(len(names), 0.05 * k))
        sim.step()
        out.append(sim.observe())
    sim.close()
    return out


def test_the_same_seed_gives_the_same_observations_and_another_seed_does_not() -> None:
    a, b, c = _episode(5), _episode(5), _episode(6)
    for oa, ob in zip(a, b, strict=True):
        assert oa.t_ns == ob.t_ns
        for v in oa.cameras:
            np.testing.assert_array_equal(oa.cameras[v], ob.cameras[v])
        for k in oa.tactile:
            np.testing.assert_array_equal(oa.tactile[k], ob.tactile[k])
        np.testing.assert_array_equal(oa.position, ob.position)
        np.testing.assert_array_equal(oa.velocity, ob.velocity)
        np.testing.assert_array_equal(oa.cube, ob.cube)
        for h in oa.ee:
            np.testing.assert_array_equal(oa.ee[h], ob.ee[h])
    assert not np.array_equal(a[-1].cube, c[-1].cube)  # the seed places the cube
    assert not np.array_equal(a[-1].cameras["head"], c[-1].cameras["head"])
    k = next(iter(a[0].tactile))
    assert not np.array_equal(a[0].tactile[k], c[0].tactile[k])  # and gives each sensor its own look
    assert a[-1].position[0] != a[0].position[0]  # the commands moved the arm


def test_bad_commands_are_refused_counted_and_not_applied() -> None:
    sim = _sim()
    names = list(sim.names.hand_joints)
    T0 = sim.cmd_T["left"].copy()
    bad_nan = T0.copy()
    bad_nan[0, 3] = np.nan
    bad_inf = T0.copy()
    bad_inf[:3, :3] = np.inf
    skew = T0.copy()
    skew[:3, :3] *= 2.0  # not a rotation
    far = T0.copy()
    far[2, 3] = 5.0
    below = T0.copy()
    below[2, 3] = -0.5
    assert not sim.set_ee_target("left", bad_nan)
    assert not sim.set_ee_target("left", bad_inf)
    assert not sim.set_ee_target("left", skew)
    assert not sim.set_ee_target("left", far)
    assert not sim.set_ee_target("left", below)
    assert not sim.set_ee_target("nobody", T0)
    ctrl0 = sim.data.ctrl.copy()
    assert not sim.set_hand_targets(names, np.r_[np.full(len(names) - 1, 0.3), np.nan])
    assert not sim.set_hand_targets(["no_such_joint"], np.array([0.3]))
    assert sim.counters["refused_nonfinite"] == 4 and sim.counters["refused_workspace"] == 2
    assert sim.counters["refused_unknown"] == 2
    np.testing.assert_array_equal(sim.data.ctrl, ctrl0)
    np.testing.assert_array_equal(sim.cmd_T["left"], T0)
    for _ in range(15):
        assert sim.step()
    np.testing.assert_allclose(sim.ee_pose("left")[:3, 3], T0[:3, 3], atol=0.005)  # the palm stayed home
    assert np.all(np.isfinite(sim.data.qpos))
    # beyond a joint's range: taken, clamped to the range, counted
    assert sim.set_hand_targets(names[:1], np.array([10.0]))
    assert sim.counters["hand_clamped"] == 1 and sim.data.ctrl[sim._act[0]] == sim._ctrl_hi[0] < 10.0
    # a valid target is taken
    T1 = T0.copy()
    T1[2, 3] -= 0.05
    assert sim.set_ee_target("left", T1)
    for _ in range(15):
        sim.step()
    assert sim.ee_pose("left")[2, 3] == pytest.approx(T1[2, 3], abs=0.005)


def test_a_physics_blow_up_resets_the_episode_and_is_counted() -> None:
    sim = _sim(seed=1)
    T = sim.cmd_T["left"].copy()
    T[2, 3] -= 0.05
    sim.set_ee_target("left", T)
    for _ in range(5):
        assert sim.step()
    sim.data.qvel[:] = np.nan  # diverged state
    assert not sim.step()
    assert sim.counters["blowup_resets"] == 1 and sim.frame == 0
    assert np.all(np.isfinite(sim.data.qpos)) and np.all(np.isfinite(sim.data.qvel))
    np.testing.assert_allclose(sim.ee_pose("left"), home_pose(0), atol=1e-9)
    np.testing.assert_allclose(sim.cmd_T["left"], home_pose(0))  # the reset drops the old command
    for _ in range(3):
        assert sim.step()
    assert sim.counters["blowup_resets"] == 1


@pytest.mark.parametrize("task", ["push_hidden", "handover"])
def test_arm_joint_states_stay_continuous_through_an_expert_episode(task: str) -> None:
    """The wrist roll of a palm facing down sits at pi, where atan2 flips between +pi and -pi with the smallest
    motion; the sim reports every arm angle on the branch around its home-pose value, so a demonstration has no
    2 pi jumps in a joint that hardly moved (they made q01..q99 normalisation blow up to |z| ~ 1e4)."""
    from dextacwam_ros.recorder import kinematics as kin
    from dextacwam_ros.sim.tasks import make_expert

    sim = SimRobot(SimParams(seed=3, task=task), render_cameras=False)
    expert, arm = make_expert(task, sim), []
    for _ in range(400):
        for hand, T in expert.targets(sim.lay.period_s).items():
            sim.set_ee_target(hand, T)
        sim.step()
        arm.append(sim.observe(images=False).position[:14])
        if expert.done:
            break
    q = np.asarray(arm)
    assert expert.done and np.abs(np.diff(q, axis=0)).max() < 0.5  # rad per frame: the palms move smoothly
    # the raw atan2 angles of the same poses do flip (what the branch removes), and agree modulo 2 pi
    raw = np.concatenate([kin.arm_joint_angles(home_pose(i), i) for i in range(2)])
    centred = np.concatenate([kin.arm_joint_angles(home_pose(i), i, raw[7 * i:7 * i + 7]) for i in range(2)])
    np.testing.assert_allclose(centred, raw)
    T = home_pose(0) @ se3.make_pose(se3.so3_exp(np.array([0.0, 0.0, 0.01])), np.zeros(3))
    a, b = (kin.arm_joint_angles(T @ se3.make_pose(se3.so3_exp(np.array([s * 0.02, 0.0, 0.0])), np.zeros(3)), 0)
            for s in (1.0, -1.0))
    assert np.abs(a - b).max() > 6.0  # raw: a 2 pi flip between two poses 0.04 rad apart
    a, b = (kin.arm_joint_angles(T @ se3.make_pose(se3.so3_exp(np.array([s * 0.02, 0.0, 0.0])), np.zeros(3)), 0, raw[:7])
            for s in (1.0, -1.0))
    assert np.abs(a - b).max() < 0.1
