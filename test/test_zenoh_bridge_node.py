"""The Zenoh bridge as it runs: two bridge processes (robot side on this test's ROS domain, GPU side
on another) joined only by Zenoh on localhost, plus plain Zenoh sessions with no ROS behind them."""

from __future__ import annotations

import time

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from stack_harness import DEMO_BAG
from zenoh_harness import RosSide, free_port, other_domain, ros_domain, start_bridge, wait_for, zenoh_peer

import msg_adapters as ma
from dextacwam_ros.bagio import open_bag
from dextacwam_ros.layout import load_layout

pytestmark = pytest.mark.timeout(120)

IMAGE = "sensor_msgs/msg/Image"
EXTRA = ["robot /test/fingertip sensor_msgs/msg/Image image png",   # compressed routes next to the stack's raw ones
         "robot /test/camera sensor_msgs/msg/Image image jpeg",
         "gpu /test/back sensor_msgs/msg/Image image png"]


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("zenoh")
    port = free_port()
    d_robot, d_gpu = ros_domain(), other_domain(ros_domain())
    routes = "routes:=[stack, " + ", ".join(f"'{r}'" for r in EXTRA) + "]"
    robot = start_bridge(tmp, d_robot, "robot", "gpu", routes, listen=f"tcp/127.0.0.1:{port}")
    gpu = start_bridge(tmp, d_gpu, "gpu", "robot", routes, connect=f"tcp/127.0.0.1:{port}")
    r, g = RosSide(d_robot, "test_robot_side"), RosSide(d_gpu, "test_gpu_side")
    try:
        wait_for(lambda: any(d[1].endswith("zenoh_bridge_robot/peer") and d[2] == ma.OK for d in r.diag_since(0, "peer")),
                 30, "robot bridge sees the GPU bridge")
        yield {"robot": robot, "gpu": gpu, "r": r, "g": g, "endpoint": f"tcp/127.0.0.1:{port}", "tmp": tmp}
    finally:
        r.close()
        g.close()
        for b in (robot, gpu):
            b.stop()


def demo_raw(topic: str, n: int) -> list[bytes]:
    out = []
    with open_bag(DEMO_BAG) as bag:
        for m in bag.messages():
            if m.topic == topic:
                out.append(bytes(m.rawdata))
                if len(out) == n:
                    return out
    raise AssertionError(f"{topic}: fewer than {n} messages in the demo bag")


def send_until(pub, payloads, done, what, timeout_s=20.0):
    i = [0]

    def again():
        pub.publish(payloads[i[0] % len(payloads)])
        i[0] += 1

    wait_for(done, timeout_s, what, every=again)


def test_raw_cdr_round_trip_is_byte_identical_both_ways(pair):
    r, g, lay = pair["r"], pair["g"], load_layout()
    vision, joints, chunk = lay.topic("vision", view="head"), lay.topic("joint_states"), lay.topic("chunk_hands")
    g.listen(vision, IMAGE)
    g.listen(joints, "sensor_msgs/msg/JointState")
    r.listen(chunk, "trajectory_msgs/msg/JointTrajectory")
    frames = demo_raw(lay.topic("camera_raw", view="head"), 3)  # real camera frames, as CDR from the bag
    states = demo_raw(joints, 20)
    send_until(r.publisher(vision, IMAGE), frames, lambda: len(g.received(vision)) >= 3, "images robot -> gpu")
    send_until(r.publisher(joints, "sensor_msgs/msg/JointState"), states, lambda: len(g.received(joints)) >= 5, "joint states")
    assert all(b in frames for b in g.received(vision))
    assert all(b in states for b in g.received(joints))
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory(joint_names=list(lay.all_joint_names[14:58]))
    msg.points = [JointTrajectoryPoint(positions=[0.01 * k] * 44) for k in range(54)]
    raw = serialize_message(msg)
    send_until(g.publisher(chunk, "trajectory_msgs/msg/JointTrajectory"), [raw], lambda: len(r.received(chunk)) >= 1, "chunk gpu -> robot")
    assert r.received(chunk)[0] == raw


def test_a_burst_of_predicted_fingertip_images_crosses_whole(pair):
    """The inference node publishes 9 predicted frames per chunk back to back on one topic: all 9 reach the
    robot side (a newest-only route would keep the last)."""
    from sensor_msgs.msg import Image

    r, g, lay = pair["r"], pair["g"], load_layout()
    topic = lay.topic("predicted_tactile", hand="right")
    r.listen(topic, IMAGE)
    h, w = lay.image_hw
    burst = [serialize_message(Image(height=h, width=w, encoding="mono8", step=w, data=bytes([k]) * (h * w)))
             for k in range(9)]
    pub = g.publisher(topic, IMAGE)
    first = serialize_message(Image(height=h, width=w, encoding="mono8", step=w, data=bytes([255]) * (h * w)))
    send_until(pub, [first], lambda: len(r.received(topic)) >= 1, "the link for predicted images")
    time.sleep(0.5)  # the warm-up frames still under way have arrived
    n0 = len(r.received(topic))
    for raw in burst:  # once, back to back
        pub.publish(raw)
    wait_for(lambda: set(burst) <= set(r.received(topic)[n0:]), 20, "all 9 predicted frames of one burst gpu -> robot")
    assert r.received(topic)[n0:] == burst  # in order, each once


def test_a_plain_zenoh_session_sees_and_feeds_the_ros2dds_keys(pair):
    import zenoh

    r, lay = pair["r"], load_layout()
    z = zenoh_peer(pair["endpoint"])
    got: dict[str, list[bytes]] = {}
    sub = z.declare_subscriber("**", lambda s: got.setdefault(str(s.key_expr), []).append(s.payload.to_bytes()))
    try:
        pose = lay.topic("ee_pose", hand="left")
        poses = demo_raw(pose, 10)
        send_until(r.publisher(pose, "geometry_msgs/msg/PoseStamped"), poses, lambda: "left_arm/ee_pose" in got, "pose on Zenoh")
        assert all(p in poses for p in got["left_arm/ee_pose"])
        arms = lay.topic("chunk_arms")
        r.listen(arms, "trajectory_msgs/msg/MultiDOFJointTrajectory")
        from trajectory_msgs.msg import MultiDOFJointTrajectory

        raw = serialize_message(MultiDOFJointTrajectory(joint_names=["left_ee", "right_ee"]))
        wait_for(lambda: len(r.received(arms)) >= 1, 20, "chunk from plain Zenoh", every=lambda: z.put("dextacwam/action_chunk", raw))
        assert r.received(arms)[0] == raw
    finally:
        sub.undeclare()
        z.close()
    del zenoh


def test_unexpected_keys_and_bad_payloads_are_dropped_counted_diagnosed_never_republished(pair):
    r, lay = pair["r"], load_layout()
    forces = lay.topic("chunk_forces")
    r.listen(forces, "std_msgs/msg/Float32MultiArray")
    r.listen("/test/back", IMAGE)
    z = zenoh_peer(pair["endpoint"])
    t0 = time.monotonic()
    counts0 = {k: r.counter("zenoh_bridge_robot", k) for k in ("dropped_unexpected_key", "dropped_bad_payload")}
    try:
        def diag(kind, text):
            return any(d[2] == ma.ERROR and text in d[3] for d in r.diag_since(t0, f"zenoh_bridge_robot/zenoh_input/{kind}"))

        junk = ma.array_to_compressed(np.zeros((4, 4), np.uint8), "png", 0)
        junk.format, junk.data = "mono8; png compressed mono8", b"\x89PNG\r\n\x1a\n not a png"
        bad_png = serialize_message(junk)  # a CompressedImage whose data is no PNG
        for key, payload, kind, text in [
            ("dextacwam/not_configured", b"\x00\x01\x00\x00hello", "unexpected_key", "'dextacwam/not_configured'"),
            ("dextacwam/vision/head", b"\x00\x01\x00\x00x", "unexpected_key", "'dextacwam/vision/head'"),  # robot-side topic
            ("dextacwam/action_chunk/forces", b"\x00\x01\x00\x00\xff\xff\xff\x7f", "bad_payload",  # claims 2^31 floats
             "do not deserialize as std_msgs/msg/Float32MultiArray"),
            ("test/back/compressed", bad_png[:-6], "bad_payload", "do not deserialize as sensor_msgs/msg/CompressedImage"),
            ("test/back/compressed", bad_png, "bad_payload", "do not decode as png"),
        ]:
            wait_for(lambda k=kind, t=text: diag(k, t), 15, f"diagnostic for {key}",
                     every=lambda k=key, p=payload: z.put(k, p))
        wait_for(lambda: all(r.counter("zenoh_bridge_robot", k) - n0 >= 2 for k, n0 in counts0.items()),
                 10, "drop counters")
        assert r.received(forces) == [] and r.received("/test/back") == []
        assert r.node.get_publishers_info_by_topic("/dextacwam/not_configured") == []
    finally:
        z.close()


def test_a_flood_on_one_key_is_cut_to_the_rate_counted_and_the_bridge_keeps_forwarding(pair):
    from std_msgs.msg import Float32MultiArray

    r, lay = pair["r"], load_layout()
    forces = lay.topic("chunk_forces")
    r.listen(forces, "std_msgs/msg/Float32MultiArray")
    raw = serialize_message(Float32MultiArray(data=[1.0, 2.0]))
    z = zenoh_peer(pair["endpoint"])
    rate = 200.0  # BridgeParams.max_rate_hz as the pair runs it (the default)
    try:
        wait_for(lambda: len(r.received(forces)) >= 1, 20, "one sample through", every=lambda: z.put("dextacwam/action_chunk/forces", raw))
        time.sleep(1.5)  # the key's bucket refills
        before = len(r.received(forces))
        flood0 = r.counter("zenoh_bridge_robot", "dropped_flood")  # a rerun shares the pair: count from here
        n, t0 = 3000, time.monotonic()
        for _ in range(n):
            z.put("dextacwam/action_chunk/forces", raw)
        burst_s = time.monotonic() - t0
        allowed = rate + rate * burst_s + 1  # a full bucket plus what refilled while the flood ran
        wait_for(lambda: r.counter("zenoh_bridge_robot", "dropped_flood") - flood0 >= n - allowed - 50, 20, "flood counted")
        # /dextacwam/latency and /diagnostics go out one after the other: the counter may arrive first
        wait_for(lambda: any(d[2] == ma.ERROR and "'dextacwam/action_chunk/forces'" in d[3]
                             for d in r.diag_since(t0, "zenoh_bridge_robot/zenoh_input/flood")), 5, "flood diagnostic")
        time.sleep(1.0)
        assert len(r.received(forces)) - before <= allowed, (len(r.received(forces)) - before, allowed)
        # a peer that vanishes in the middle of a large message: the bridge lives and forwards the next one
        z.put("dextacwam/tactile/left", b"\x00\x01\x00\x00" + bytes(8 << 20))
        z.close()
        z = zenoh_peer(pair["endpoint"])
        time.sleep(1.5)
        after = len(r.received(forces))
        wait_for(lambda: len(r.received(forces)) > after, 20, "forwarding goes on",
                 every=lambda: z.put("dextacwam/action_chunk/forces", raw))
        assert not pair["robot"].dead()
    finally:
        z.close()


def test_compressed_images_arrive_as_raw_images_png_exact_jpeg_within_tolerance(pair):
    r, g = pair["r"], pair["g"]
    fingertip = demo_raw("/tactile/left/index/image_raw", 3)
    camera = demo_raw("/cameras/head/image_raw", 3)
    g.listen("/test/fingertip", IMAGE)
    g.listen("/test/camera", IMAGE)
    send_until(r.publisher("/test/fingertip", IMAGE), fingertip, lambda: len(g.received("/test/fingertip")) >= 2, "png images")
    send_until(r.publisher("/test/camera", IMAGE), camera, lambda: len(g.received("/test/camera")) >= 2, "jpeg images")
    from sensor_msgs.msg import Image

    for topic, frames in (("/test/fingertip", fingertip), ("/test/camera", camera)):
        sent = {ma.time_to_ns(m.header.stamp): m for m in (deserialize_message(b, Image) for b in frames)}
        for raw in g.received(topic):
            out = deserialize_message(raw, Image)
            src = sent[ma.time_to_ns(out.header.stamp)]
            assert (out.encoding, out.height, out.width, out.header.frame_id) == (src.encoding, src.height, src.width, src.header.frame_id)
            a, b = ma.image_to_array(out), ma.image_to_array(src)
            if topic == "/test/fingertip":
                assert np.array_equal(a, b)
            else:
                assert np.abs(a.astype(np.int16) - b).mean() <= 2.0
    wait_for(lambda: r.counter("zenoh_bridge_robot", "encode_ms.count") > 0 and g.counter("zenoh_bridge_gpu", "decode_ms.count") > 0,
             10, "codec cost on /dextacwam/latency")


def test_each_side_reports_the_other_disappearing(pair):
    r, g = pair["r"], pair["g"]
    wait_for(lambda: any(d[1].endswith("zenoh_bridge_gpu/peer") and d[2] == ma.OK for d in g.diag_since(0, "peer")),
             10, "GPU bridge sees the robot bridge")
    t0 = time.monotonic()
    codes = pair["gpu"].stop(names=["zenoh_bridge"])
    assert codes["zenoh_bridge"] in (0, -2), codes
    wait_for(lambda: any(d[2] == ma.ERROR and "gone" in d[3] for d in r.diag_since(t0, "zenoh_bridge_robot/peer")),
             15, "robot bridge reports the GPU side gone")
