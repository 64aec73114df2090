"""Synthetic recorder: determinism, topics/types/rates/stamps, tactile physics, occlusion, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

import msg_adapters as ma
from dextacwam_ros.bagio import open_bag
from dextacwam_ros.layout import load_layout
from dextacwam_ros.recorder import cli, draw_params, episode_topics, make_test_bag
from dextacwam_ros.recorder.render_camera import SceneRenderer, head_camera
from dextacwam_ros.recorder.render_tactile import TactileRenderer
from dextacwam_ros.recorder.scenario import Episode

LAY = load_layout()
pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def handover_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "handover"
    make_test_bag(path, duration_s=2.0, seed=5, camera_hw=(32, 48))
    return path


def test_same_seed_gives_byte_identical_payloads(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for p, seed in ((a, 3), (b, 3), (c, 4)):
        make_test_bag(p, duration_s=0.4, seed=seed, camera_hw=(32, 48))
    with open_bag(a) as ra, open_bag(b) as rb, open_bag(c) as rc:
        ma_, mb, mc = list(ra.messages()), list(rb.messages()), list(rc.messages())
    assert len(ma_) == len(mb) == len(mc) > 0
    assert all(x.topic == y.topic and x.log_time_ns == y.log_time_ns and x.rawdata == y.rawdata for x, y in zip(ma_, mb, strict=True))
    assert sum(x.rawdata != z.rawdata for x, z in zip(ma_, mc, strict=True)) > len(ma_) // 4  # another seed, another episode


def test_topics_types_rates_and_one_stamp_per_frame(handover_bag):
    n = round(2.0 * LAY.rate_hz)
    with open_bag(handover_bag) as bag:
        want = {t: mt for t, (mt, _) in episode_topics(LAY, compressed=False, tactile_compressed=False).items()}
        assert {t: i.msgtype for t, i in bag.topics().items()} == want
        assert {i.count for i in bag.topics().values()} == {n}
        params = json.loads(bag.custom_data["episode_params"])
        assert params["task"] == "handover" and params["seed"] == 5
        by_stamp: dict[int, int] = {}
        for m in bag.messages():
            msg = m.decode()
            s = ma.stamp_ns(msg)
            by_stamp[s] = by_stamp.get(s, 0) + 1
            assert s < m.log_time_ns < s + LAY.period_ns  # logged after the stamp, within the frame
            if m.topic == LAY.topic("joint_states"):
                assert list(msg.name) == list(LAY.all_joint_names)
                assert np.all(np.isfinite(ma.joint_state_to_vector(msg, LAY.all_joint_names)))
            elif m.topic == LAY.topic("hand_command_recorded"):
                assert list(msg.name) == list(LAY.hand_joint_names)
            elif m.msgtype == "sensor_msgs/msg/Image" and m.topic.startswith("/tactile"):
                assert (msg.encoding, msg.height, msg.width) == ("mono8", *LAY.tactile_native_hw)
            elif m.topic == LAY.topic("ee_pose", hand="left"):
                assert msg.header.frame_id == LAY.base_frame
                ma.pose_to_matrix(msg)
    stamps = sorted(by_stamp)
    assert len(stamps) == n and set(by_stamp.values()) == {len(want)}
    assert set(np.diff(stamps)) <= {LAY.period_ns}


def test_tactile_is_undeformed_in_free_space_and_deformed_at_the_contact(handover_bag):
    with open_bag(handover_bag) as bag:
        params = json.loads(bag.custom_data["episode_params"])
        for hand in LAY.hands:
            for finger in params["grasp_fingers"]:
                imgs = [ma.image_to_array(m.decode()) for m in bag.messages([LAY.topic("tactile_raw", hand=hand, finger=finger)])]
                wr = [m.decode().wrench.force for m in bag.messages([LAY.topic("fingertip_wrench", hand=hand, finger=finger)])]
                touching = np.array([abs(f.z) > 0 for f in wr])
                assert 0 < touching.sum() < len(touching), (hand, finger)
                free = [im for im, t in zip(imgs, touching, strict=False) if not t]
                # undeformed: every free-space frame is the reference up to the +-1 LED flicker ...
                assert all(np.abs(im.astype(int) - free[0]).max() <= 2 for im in free)
                # ... and the sensor is live: never more than 3 bit-identical frames in a row
                run = longest = 1
                for a, b in zip(free, free[1:], strict=False):
                    run = run + 1 if np.array_equal(a, b) else 1
                    longest = max(longest, run)
                assert longest <= 3, longest
                u, v = params["contact_uv"][LAY.finger_index(hand, finger)]
                for im, t in zip(imgs, touching, strict=False):
                    if t:
                        diff = np.abs(im.astype(int) - free[0]).astype(float)
                        assert diff.mean() > 0.5
                        ys, xs = np.nonzero(diff > 20)
                        assert np.hypot(xs.mean() - u, ys.mean() - v) < 60  # deformation centred on the contact


def test_contact_onset_shows_in_touch_not_in_the_head_camera():
    p = draw_params("handover", 0, 4.0, LAY)
    ep = Episode(p, LAY)
    cam = head_camera((120, 160))
    red = SceneRenderer((120, 160), p.table_rgb, (255, 0, 0), LAY.hands)
    blue = SceneRenderer((120, 160), p.table_rgb, (0, 0, 255), LAY.hands)
    tac = TactileRenderer(LAY.tactile_native_hw, 0)
    key = (LAY.hands[0], p.grasp_fingers[1])
    prev, visible, onset = None, [], None
    for k in range(int(0.5 * 4.0 * LAY.rate_hz)):
        st = ep.frame(k, LAY.rate_hz)
        head = red.render(st, cam).astype(int)
        touch = tac.render(st.contacts[key]).astype(int)
        cube_px = int((np.abs(head - blue.render(st, cam)).sum(-1) > 0).sum())
        visible.append((cube_px, st.contacts[key].active))
        if onset is None and st.contacts[key].active:
            onset = (np.abs(head - prev[0]).mean(), np.abs(touch - prev[1]).mean())
        prev = (head, touch)
    assert onset is not None
    head_change, touch_change = onset
    assert head_change < 0.1 and touch_change > 1.0  # the head camera barely changes when contact starts
    free_px = visible[0][0]
    in_contact = [px for px, c in visible if c]
    assert np.mean(in_contact) < 0.9 * free_px  # the hand hides part of the cube while grasping


def test_wipe_keeps_sustained_contact(tmp_path):
    p = draw_params("wipe", 1, 3.0, LAY)
    ep = Episode(p, LAY)
    key = (LAY.hands[1], LAY.fingers[2])
    active = [ep.frame(k, LAY.rate_hz).contacts[key].active for k in range(int(3.0 * LAY.rate_hz))]
    assert 0.4 < np.mean(active) < 0.9
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, active, 0])))[::2]
    assert runs.max() > 0.3 * len(active)  # one long stroke, not flicker


def test_cli_writes_a_bag_and_reports_errors(tmp_path, capsys):
    out = tmp_path / "cli_bag"
    assert cli.main([str(out), "--duration", "0.2", "--camera-hw", "32x48", "--no-progress", "--task", "wipe"]) == 0
    assert "wrote" in capsys.readouterr().out
    with open_bag(out) as bag:
        assert bag.custom_data["task"] == "wipe" and int(bag.custom_data["n_frames"]) == 6
    assert cli.main([str(out), "--duration", "0.2", "--no-progress"]) == 2  # exists, no --overwrite
    assert "already exists" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main([str(out), "--camera-hw", "tiny"])
    compressed = tmp_path / "jpeg_bag"
    assert cli.main([str(compressed), "--duration", "0.1", "--camera-hw", "32x48", "--no-progress", "--compressed"]) == 0
    with open_bag(compressed) as bag:
        m = next(bag.messages([LAY.topic("camera_compressed", view="head")]))
        assert ma.compressed_to_rgb(m.decode()).shape == (32, 48, 3)
        t = next(bag.messages([LAY.topic("tactile_raw", hand="left", finger="thumb") + "/compressed"]))
        assert ma.compressed_to_gray(t.decode()).shape == LAY.tactile_native_hw
