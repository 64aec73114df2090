"""Bad input into the running stack (real processes, real DDS, demo bag looping underneath):
each bad message gets its specific diagnostic and counter, no node dies, no command comes from it."""

from __future__ import annotations

import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image, JointState

import msg_adapters as ma
from dextacwam_ros.core.executor import ExecutorParams
from stack_harness import DEMO_BAG, Probe, model_ready, replay_args, start_stack

pytestmark = pytest.mark.timeout(400)


def _image(probe, encoding, h, w, data, step):
    m = Image()
    m.header.stamp = ma.ns_to_time(probe.now_ns())
    m.height, m.width, m.encoding, m.step = h, w, encoding, step
    m.data = bytes(data)
    return m


def _latency_value(probe, node, key):
    with probe.lock:
        return probe.latency.get(node, {}).get(key)


def test_bad_messages_are_diagnosed_counted_and_never_commanded(tmp_path):
    b = start_stack(tmp_path)
    probe = Probe()
    lay = probe.lay
    try:
        probe.wait_for(model_ready(probe), 150, "inference node ready")
        b.start("bag_replay", replay_args(DEMO_BAG, "loop:=true"))
        probe.wait_for(lambda: len(probe.commands) > 30, 90, "commands flowing")
        t_bad = time.monotonic()
        cam = probe.publisher(Image, lay.topic("camera_raw", view="head"))
        joints = probe.publisher(JointState, lay.topic("joint_states"))
        pose = probe.publisher(PoseStamped, lay.topic("ee_pose", hand="left"))
        time.sleep(1.0)  # discovery
        def diag_has(name_part, level, text):
            return any(name_part in d.name and d.level == level and text in d.message
                       for d in probe.diag_since(t_bad, name_part))

        def send_until(publish, name_part, level, text, what):
            """Publish the bad message every 0.2 s until its diagnostic shows (at most 10 s)."""
            t0 = time.monotonic()
            while not diag_has(name_part, level, text):
                assert time.monotonic() - t0 < 10.0, f"{what}: no diagnostic; last:\n{probe.diag_summary()}"
                publish()
                time.sleep(0.2)

        send_until(lambda: cam.publish(_image(probe, "rgb8", 480, 640, b"\x00" * 1000, 640 * 3)),
                   "camera_node/head", ma.ERROR, "/cameras/head/image_raw': data has 1000 bytes", "short image data")
        send_until(lambda: cam.publish(_image(probe, "yuv422_yuy2", 480, 640, b"\x00" * 640 * 480 * 2, 1280)),
                   "camera_node/head", ma.ERROR, "encoding 'yuv422_yuy2' is not a colour/mono image", "unsupported encoding")
        send_until(lambda: cam.publish(_image(probe, "rgb8", 480, 640, b"\x00" * 480 * 1000, 1000)),
                   "camera_node/head", ma.ERROR, "step 1000 < width*3", "row step too small")

        def nan_joint():
            q = np.zeros(len(lay.all_joint_names))
            q[17] = np.nan  # left_hand_joint_4: every consumer (inference, compressor, executor) reads it
            joints.publish(ma.vector_to_joint_state(list(lay.all_joint_names), q, probe.now_ns()))

        for node in ("inference_node", "executor_node", "compressor_node"):
            send_until(nan_joint, f"{node}/input/joint_states", ma.ERROR, lay.all_joint_names[17], f"{node}: NaN joint")
        send_until(lambda: joints.publish(ma.vector_to_joint_state(list(lay.all_joint_names[:20]), np.zeros(20),
                                                                   probe.now_ns())),
                   "inference_node/input/joint_states", ma.ERROR, "missing 38 joints", "missing joint names")

        def nan_pose():
            bad = PoseStamped()
            bad.header.stamp = ma.ns_to_time(probe.now_ns())
            bad.pose.orientation.w = float("nan")
            pose.publish(bad)

        send_until(nan_pose, "executor_node/input/ee_pose_left", ma.ERROR, "non-finite", "NaN pose")
        # counted on /dextacwam/latency
        time.sleep(1.0)
        assert float(_latency_value(probe, "camera_node", "head.rejected_bad_image") or 0) >= 3
        assert float(_latency_value(probe, "inference_node", "joint_states.rejected") or 0) >= 2
        assert float(_latency_value(probe, "executor_node", "ee_pose_left.rejected") or 0) >= 1
        # nothing died, commands kept flowing and stayed sane
        assert not b.dead(), [c.name for c in b.dead()]
        p = ExecutorParams()
        with probe.lock:
            after = [q for t, q in probe.commands if t > t_bad]
            poses = [T for t, T in probe.targets["left"] if t > t_bad]
        assert len(after) > 60
        assert all(np.all(np.isfinite(q)) for q in after)
        steps = [np.linalg.norm(b_[:3, 3] - a_[:3, 3]) for a_, b_ in zip(poses, poses[1:])]
        assert max(steps) <= p.max_trans_m_per_tick + 1e-6
    finally:
        b.stop(grace_s=5.0)
        probe.close()
