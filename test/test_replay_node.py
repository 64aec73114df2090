"""bag_replay over real DDS: a subscriber in this process receives restamped messages, remaps and /clock."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from dextacwam_ros.layout import load_layout
from dextacwam_ros.recorder import make_test_bag

ROOT = Path(__file__).resolve().parents[1]
LAY = load_layout()
pytestmark = pytest.mark.timeout(300)  # liveness bounds only: a loaded machine starts nodes slowly


def test_bag_replay_node_publishes_restamped_remapped_with_clock(tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image, JointState

    bag = tmp_path / "bag"
    make_test_bag(bag, duration_s=1.0, camera_hw=(32, 48))
    n_frames = round(1.0 * LAY.rate_hz)
    js_topic, cam_topic = LAY.topic("joint_states"), LAY.topic("camera_raw", view="head")

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("replay_test_listener", context=ctx)
    got: dict[str, list[tuple[int, int]]] = {"js": [], "cam": [], "clock": []}
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)

    def stamp(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    node.create_subscription(JointState, js_topic, lambda m: got["js"].append((stamp(m), time.time_ns())), qos)
    node.create_subscription(Image, "/test/head", lambda m: got["cam"].append((stamp(m), time.time_ns())), qos)
    node.create_subscription(Clock, "/clock", lambda m: got["clock"].append((m.clock.sec * 10**9 + m.clock.nanosec, 0)), qos)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    cmd = [sys.executable, "-m", "dextacwam_ros.nodes.bag_replay", "--ros-args", "-p", f"bag:={bag}", "-p", "rate:=2.0",
           "-p", f"remap:=['{cam_topic}:=/test/head']", "-p", "publish_clock:=true", "-p", "start_delay_s:=0.2",
           "-p", "wait_for_subscribers_s:=20.0", "-p", f"topics:=['{js_topic}', '{cam_topic}']"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 150
        while proc.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        drain_until = time.monotonic() + 5.0  # spin_once runs one callback: take what is still queued
        while time.monotonic() < drain_until and (len(got["js"]) < n_frames or len(got["cam"]) < n_frames):
            ex.spin_once(timeout_sec=0.05)
        out = proc.communicate(timeout=60)[0]
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert proc.returncode == 0, out
    assert "replay done (1 loop(s))" in out and "publish lateness p50" in out, out
    assert len(got["js"]) == n_frames and len(got["cam"]) == n_frames, (len(got["js"]), len(got["cam"]), out)
    for s, t_rx in got["js"] + got["cam"]:
        assert abs(t_rx - s) < 60e9  # restamped onto the replay clock (the recording's own stamps are from 2025)
    js_stamps = [s for s, _ in got["js"]]
    assert all(b > a for a, b in zip(js_stamps, js_stamps[1:], strict=False))
    assert abs((js_stamps[-1] - js_stamps[0]) - (n_frames - 1) * LAY.period_ns / 2.0) < 2e6  # 2x rate
    assert {s for s, _ in got["cam"]} == set(js_stamps)  # camera and joints of a frame share one stamp
    clocks = [c for c, _ in got["clock"]]
    assert len(clocks) > 10 and all(b >= a for a, b in zip(clocks, clocks[1:], strict=False))


def test_bag_replay_node_bad_bag_is_a_clear_error(tmp_path):
    cmd = [sys.executable, "-m", "dextacwam_ros.nodes.bag_replay", "--ros-args", "-p", f"bag:={tmp_path / 'missing'}"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert f"BagNotFoundError: {tmp_path / 'missing'}: no such bag" in res.stderr
    assert "Traceback" not in res.stderr


def test_bag_replay_skips_topics_without_an_installed_message_package(tmp_path):
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    import msg_adapters as ma

    ts = get_typestore(Stores.ROS2_KILTED)
    ts.register(get_types_from_msg("std_msgs/Header header\nint32 v\n", "acme/msg/Blob"))
    path = tmp_path / "custom.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start("ros2", "test")
        c_blob = w.register_channel("/blob", "cdr", w.register_schema(
            "acme/msg/Blob", "ros2msg", ts.generate_msgdef("acme/msg/Blob", ros_version=2)[0].encode()))
        c_hdr = w.register_channel("/hdr", "cdr", w.register_schema(
            "std_msgs/msg/Header", "ros2msg", ts.generate_msgdef("std_msgs/msg/Header", ros_version=2)[0].encode()))
        for k in range(5):
            blob = ts.types["acme/msg/Blob"](header=ma.make_header(k, "f", ts), v=7)
            w.add_message(c_blob, k * 10**8, bytes(ts.serialize_cdr(blob, "acme/msg/Blob")), k * 10**8)
            w.add_message(c_hdr, k * 10**8, bytes(ts.serialize_cdr(ma.make_header(k, "f", ts), "std_msgs/msg/Header")), k * 10**8)
        w.finish()
    cmd = [sys.executable, "-m", "dextacwam_ros.nodes.bag_replay", "--ros-args", "-p", f"bag:={path}",
           "-p", "start_delay_s:=0.1", "-p", "rate:=5.0"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    log = res.stdout + res.stderr
    assert "skipping 1 topics without an installed message package: {'/blob': 'acme/msg/Blob'}" in log
    assert "replay done (1 loop(s)): 5 messages" in log
