"""handover_touch: the receiving hand's contact shows in touch and in no camera (nor in proprioception).

Two episodes that differ only in the hidden contact closure are rendered frame by frame: in a window from
5 frames before the first episode's contact onset to the frame before its reaction (the squeeze) shows, every
camera frame is bit-identical and every joint position and EE pose equal (to 1e-12, float rounding) between
the two, while that episode's fingertip images
and wrenches change strongly at the onset. The same check on the plain handover task (two episodes differing
only in its contact closure) finds the contact in the cameras: the check can fail.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import msg_adapters as ma
from dextacwam_ros.bagio import open_bag
from dextacwam_ros.layout import load_layout
from dextacwam_ros.recorder import cli, draw_params, make_test_bag, touch_reaction
from dextacwam_ros.recorder.episode import camera_views, joint_positions, make_episode_bag
from dextacwam_ros.recorder.render_camera import SceneRenderer
from dextacwam_ros.recorder.render_tactile import TactileRenderer
from dextacwam_ros.recorder.scenario import REACT_DELAY, Episode, EpisodeParams, fingertip_wrench

ROOT = Path(__file__).resolve().parents[1]
LAY = load_layout()
HW = (120, 160)
DURATION_S = 10.0
RECEIVER = LAY.hands[1]
pytestmark = pytest.mark.timeout(120)


def _render(p: EpisodeParams, frames: range) -> dict[int, dict]:
    """Cameras, tactile images, wrenches, joint positions and EE poses of the frames asked for."""
    ep = Episode(p, LAY)
    scene = SceneRenderer(HW, p.table_rgb, p.cube_rgb, tuple(LAY.hands))
    tac = {f: TactileRenderer(LAY.tactile_native_hw, p.seed * 100 + LAY.finger_index(RECEIVER, f)) for f in LAY.fingers}
    out: dict[int, dict] = {}
    for k in range(frames.stop):
        st = ep.frame(k, LAY.rate_hz)
        if k < frames.start:
            continue
        out[k] = {
            "cameras": {v: scene.render(st, cam, skip_hand=skip) for v, (cam, skip) in camera_views(LAY, st, HW).items()},
            "tactile": {f: tac[f].render(st.contacts[(RECEIVER, f)], k).astype(int) for f in LAY.fingers},
            "force_n": max(float(np.linalg.norm(fingertip_wrench(st.contacts[(RECEIVER, f)])[:3])) for f in LAY.fingers),
            "q": joint_positions(LAY, st),
            "ee": np.stack([st.T_meas[h] for h in LAY.hands]),
            "hand_cmd": st.closure_cmd[RECEIVER].copy(),
        }
    return out


def _onset(p: EpisodeParams) -> int:
    """First frame at which a receiving-hand fingertip feels the cube."""
    ep = Episode(p, LAY)
    for k in range(int(DURATION_S * LAY.rate_hz)):
        st = ep.frame(k, LAY.rate_hz)
        if any(st.contacts[(RECEIVER, f)].active for f in LAY.fingers):
            return k
    raise AssertionError(f"{p.task} seed {p.seed}: the receiving hand never touches the cube")


def contact_visibility(a: EpisodeParams, b: EpisodeParams) -> dict[str, float]:
    """Episode a against b (same scene, later contact) from 5 frames before a's onset to the frame before a's
    reaction shows: the largest camera / proprioception difference, and a's touch change at the onset."""
    k_on = _onset(a)
    react = int(REACT_DELAY * DURATION_S * LAY.rate_hz)  # frames from contact to the squeeze (0.3 s)
    frames = range(k_on - 5, k_on + react)
    ra, rb = _render(a, frames), _render(b, frames)
    cam = max(float(np.abs(ra[k]["cameras"][v].astype(int) - rb[k]["cameras"][v]).max()) for k in frames for v in ra[k]["cameras"])
    cam_px = max(int((np.abs(ra[k]["cameras"][v].astype(int) - rb[k]["cameras"][v]).sum(-1) > 0).sum())
                 for k in frames for v in ra[k]["cameras"])
    prop = max(max(float(np.abs(ra[k]["q"] - rb[k]["q"]).max()), float(np.abs(ra[k]["ee"] - rb[k]["ee"]).max())) for k in frames)
    touch = max(float(np.abs(ra[k_on]["tactile"][f] - ra[k_on - 1]["tactile"][f]).mean()) for f in LAY.fingers)
    return {"onset": k_on, "camera_max_diff": cam, "camera_px_changed": cam_px, "proprio_max_diff": prop,
            "touch_change": touch, "force_before_n": ra[k_on - 1]["force_n"], "force_at_n": ra[k_on]["force_n"],
            "other_touches_in_window": max(rb[k]["force_n"] for k in frames)}


def test_touch_contact_is_in_touch_and_in_no_camera():
    a = draw_params("handover_touch", 1001, DURATION_S, LAY)
    b = dataclasses.replace(a, touch_closure=a.touch_closure + 0.15)  # same scene, contact ~0.45 s later
    r = contact_visibility(a, b)
    assert r["other_touches_in_window"] == 0.0  # b's fingertips are still free throughout the window
    assert r["camera_max_diff"] == 0.0 and r["camera_px_changed"] == 0, r  # every camera: bit-identical frames
    assert r["proprio_max_diff"] < 1e-12, r  # joint states and EE poses too (float rounding of the interpolation)
    assert r["force_before_n"] == 0.0 and r["force_at_n"] > 2.0, r  # the wrench jumps at the onset
    assert r["touch_change"] > 1.0, r  # and the fingertip image changes strongly


def test_the_same_check_sees_the_contact_of_plain_handover():
    a = draw_params("handover", 1001, DURATION_S, LAY)
    b = dataclasses.replace(a, closure_contact=a.closure_contact + 0.05)
    r = contact_visibility(a, b)
    assert r["touch_change"] > 1.0, r
    assert r["camera_max_diff"] > 20.0 and r["camera_px_changed"] > 10, r  # the stopping fingers show in the cameras


def test_touch_decides_the_action():
    """After the reaction delay the demonstrator's command differs between the two contact timings."""
    a = draw_params("handover_touch", 1001, DURATION_S, LAY)
    b = dataclasses.replace(a, touch_closure=a.touch_closure + 0.15)
    k_on = _onset(a)
    frames = range(k_on, k_on + 20)
    ra, rb = _render(a, frames), _render(b, frames)
    react = int(np.ceil(REACT_DELAY * DURATION_S * LAY.rate_hz))
    assert all(np.array_equal(ra[k]["hand_cmd"], rb[k]["hand_cmd"]) for k in range(k_on, k_on + react - 1))
    assert ra[k_on + 15]["hand_cmd"].min() > rb[k_on + 15]["hand_cmd"].max() + 0.2  # a squeezes, b still feels


def test_contact_timing_varies_per_episode_and_the_same_seed_keeps_the_handover_scene():
    seeds = range(1001, 1025)
    onsets = [_onset(draw_params("handover_touch", s, DURATION_S, LAY)) for s in seeds[:8]]
    assert max(onsets) - min(onsets) >= 10, onsets  # at least a third of a second between the extremes
    for s in seeds:
        touch, plain = draw_params("handover_touch", s, DURATION_S, LAY), draw_params("handover", s, DURATION_S, LAY)
        assert dataclasses.replace(touch, task="handover", touch_closure=None) == plain
        s_contact, s_react = touch_reaction(touch)
        assert 0.6 < s_contact < s_react < 0.8
    assert "touch_closure" not in plain.as_dict()


def test_touch_bag_records_contact_then_squeeze(tmp_path):
    out = tmp_path / "touch"
    make_test_bag(out, duration_s=DURATION_S, seed=1002, task="handover_touch", camera_hw=(32, 48))
    with open_bag(out) as bag:
        assert bag.custom_data["task"] == "handover_touch"
        params = json.loads(bag.custom_data["episode_params"])
        f = params["grasp_fingers"][1]
        fz = np.array([m.decode().wrench.force.z for m in bag.messages([LAY.topic("fingertip_wrench", hand=RECEIVER, finger=f)])])
        names = list(LAY.hand_joint_names)
        cmd = np.array([ma.joint_state_to_vector(m.decode(), names) for m in bag.messages([LAY.topic("hand_command_recorded")])])
    onset = int(np.flatnonzero(fz < 0)[0])
    s_contact, s_react = touch_reaction(draw_params("handover_touch", 1002, DURATION_S, LAY))
    assert abs(onset - s_contact * DURATION_S * LAY.rate_hz) <= 1
    right = cmd[:, len(names) // 2:]
    rate = np.abs(np.diff(right, axis=0)).max(axis=1)
    k_react = int(np.ceil(s_react * DURATION_S * LAY.rate_hz))
    assert rate[onset - 10:k_react - 1].max() < 3 * rate[onset - 20:onset - 10].max() + 1e-9  # slow feel until then
    assert rate[k_react:k_react + 6].max() > 5 * rate[onset - 20:onset - 10].max()  # then the squeeze


def test_cli_takes_the_touch_task(tmp_path, capsys):
    out = tmp_path / "cli_touch"
    assert cli.main([str(out), "--task", "handover_touch", "--duration", "0.2", "--camera-hw", "32x48", "--no-progress"]) == 0
    with open_bag(out) as bag:
        assert bag.custom_data["task"] == "handover_touch"
        assert "touch_closure" in json.loads(bag.custom_data["episode_params"])
    with pytest.raises(SystemExit):
        cli.main([str(tmp_path / "x"), "--task", "juggle"])
    with pytest.raises(ValueError, match="task must be one of"):
        draw_params("juggle", 0, 1.0, LAY)


def _values(m) -> np.ndarray:
    """The numbers of a recorded message (images as int arrays)."""
    msg = m.decode()
    if m.msgtype == "sensor_msgs/msg/Image":
        return ma.image_to_array(msg).astype(int)
    if m.msgtype == "geometry_msgs/msg/PoseStamped":
        return ma.pose_to_matrix(msg)
    if m.msgtype == "sensor_msgs/msg/JointState":
        return np.concatenate([msg.position, msg.velocity, msg.effort])
    w = msg.wrench
    return np.array([w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z])


def test_the_generator_still_writes_the_bundled_demo_bag(tmp_path):
    """bags/demo (handover, seed 0, 10 s, 240x320 raw) is what the generator writes today: same topics, log times
    and metadata; every message byte-identical or, where this machine's floating point rounds differently from the
    one that wrote the bag, equal to 1e-9 (images: at most 3 gray levels on under 0.1 % of the pixels)."""
    out = tmp_path / "demo"
    make_episode_bag(out, task="handover", duration_s=10.0, seed=0)
    n = same = 0
    with open_bag(ROOT / "bags" / "demo") as shipped, open_bag(out) as fresh:
        assert fresh.custom_data == shipped.custom_data
        expected = fresh.message_count  # what the generator wrote, by the bag's own counts
        for x, y in zip(shipped.messages(), fresh.messages(), strict=True):
            n += 1
            assert (x.topic, x.log_time_ns) == (y.topic, y.log_time_ns)
            if x.rawdata == y.rawdata:
                same += 1
                continue
            d = np.abs(_values(x) - _values(y))
            if x.msgtype == "sensor_msgs/msg/Image":
                assert d.max() <= 3 and (d > 0).mean() < 1e-3, (x.topic, x.log_time_ns, d.max(), (d > 0).mean())
            else:
                assert d.max() < 1e-9, (x.topic, x.log_time_ns, d.max())
    assert n == expected and same > 0.9 * n
