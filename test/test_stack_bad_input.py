"""Bad input into the running stack (real processes, real DDS, demo bag looping underneath):
each bad message gets its specific diagnostic and counter, no node dies, no command comes from it."""

from __future__ import annotations

import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image, JointState
from stack_harness import DEMO_BAG, Probe, model_ready, on_tick_grid, replay_args, start_stack

import msg_adapters as ma
from dextacwam_ros.core.executor import ExecutorParams

pytestmark = pytest.mark.timeout(900)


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
        probe.wait_for(model_ready(probe), 300, "inference node ready")
        b.start("bag_replay", replay_args(DEMO_BAG, "loop:=true"))
        probe.wait_for(lambda: len(probe.commands) > 30, 180, "commands flowing")
        t_bad = time.monotonic()
        cam = probe.publisher(Image, lay.topic("camera_raw", view="head"))
        joints = probe.publisher(JointState, lay.topic("joint_states"))
        pose = probe.publisher(PoseStamped, lay.topic("ee_pose", hand="left"))
        time.sleep(1.0)  # discovery
        def diag_has(name_part, level, text):
            return any(name_part in d.name and d.level == level and text in d.message
                       for d in probe.diag_since(t_bad, name_part))

        def send_until(publish, name_part, level, text, what):
            """Publish the bad message every 0.2 s until its diagnostic shows (at most 60 s: a liveness bound)."""
            t0 = time.monotonic()
            while not diag_has(name_part, level, text):
                assert time.monotonic() - t0 < 60.0, f"{what}: no diagnostic; last:\n{probe.diag_summary()}"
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
        def counted(node, key):
            return float(_latency_value(probe, node, key) or 0)

        probe.wait_for(lambda: counted("camera_node", "head.rejected_bad_image") >= 3
                       and counted("inference_node", "joint_states.rejected") >= 2
                       and counted("executor_node", "ee_pose_left.rejected") >= 1, 60, "bad messages counted")
        # nothing died, commands kept flowing and stayed sane
        assert not b.dead(), [c.name for c in b.dead()]
        p = ExecutorParams()
        probe.wait_for(lambda: sum(t > t_bad for t, _ in probe.commands) > 2 * lay.chunk_len, 120, "commands after the bad input")
        with probe.lock:
            after = [q for t, q in probe.commands if t > t_bad]
            poses = [(s, T) for (t, T), s in zip(probe.targets["left"], probe.target_stamps["left"], strict=True) if t > t_bad]
        assert all(np.all(np.isfinite(q)) for q in after) and all(np.all(np.isfinite(T)) for _, T in poses)
        assert on_tick_grid([s for s, _ in poses], lay.period_ns)
        # the per-tick clamp, per tick of the executor (a message this probe did not get is ticks between two it did)
        for (s0, a_), (s1, b_) in zip(poses, poses[1:], strict=False):
            ticks = (s1 - s0) // lay.period_ns
            assert np.linalg.norm(b_[:3, 3] - a_[:3, 3]) <= ticks * p.max_trans_m_per_tick + 1e-6
    finally:
        probe.close()  # before the stack leaves (stack_harness.teardown)
        b.stop(grace_s=5.0)
