"""The bridge's ROS-free logic: key mapping, routes, image codecs (on the demo bag's frames), inbox,
parameters and Zenoh configuration files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import msg_adapters as ma
from dextacwam_ros.bridge import codecs
from dextacwam_ros.bridge.config import BridgeParams, zenoh_config
from dextacwam_ros.bridge.errors import BridgeConfigError, BridgeWireError
from dextacwam_ros.bridge.inbox import Inbox
from dextacwam_ros.bridge.keys import key_to_topic, liveliness_key, namespace_scope, topic_to_key
from dextacwam_ros.bridge.rate import RateGate
from dextacwam_ros.bridge.routes import RouteTable, build_routes, parse_route, stack_routes
from dextacwam_ros.core.params import build
from dextacwam_ros.layout import load_layout, params_dir

ROOT = Path(__file__).resolve().parent.parent
JPEG_MEAN_ABS_TOL = 2.0   # grey levels, quality 90, on the demo bag's camera frames
JPEG_P99_ABS_TOL = 12


# -- keys: zenoh-bridge-ros2dds's convention ----------------------------------------------------
@pytest.mark.parametrize("topic, ns, key", [
    ("/dextacwam/action_chunk", "/", "dextacwam/action_chunk"),
    ("/joint_states", "/", "joint_states"),
    ("/joint_states", "/lab1", "lab1/joint_states"),
    ("/dextacwam/vision/head", "/lab1/cell2/", "lab1/cell2/dextacwam/vision/head"),
    ("/diagnostics", "", "diagnostics"),
])
def test_topic_key_mapping_both_ways(topic, ns, key):
    assert topic_to_key(topic, ns) == key
    assert key_to_topic(key, ns) == topic


def test_keys_outside_the_namespace_or_not_topic_names_map_to_nothing():
    assert key_to_topic("other/joint_states", "/lab1") is None
    assert key_to_topic("lab1", "/lab1") is None
    assert key_to_topic("lab1/9bad", "/lab1") is None
    assert key_to_topic("lab1/@ros2/x", "/lab1") is None
    assert namespace_scope("/") == "**" and namespace_scope("/lab1") == "lab1/**"
    assert liveliness_key("/lab1", "gpu") == "lab1/dextacwam_bridge/gpu"


@pytest.mark.parametrize("bad", ["joint_states", "/a//b", "/a/*", "/a/**", "/a/$x", "/a/b?", "/1abc", "/"])
def test_names_that_are_not_ros_names_are_refused(bad):
    with pytest.raises(BridgeConfigError):
        topic_to_key(bad)


# -- routes -------------------------------------------------------------------------------------
def test_stack_routes_come_from_the_layout_and_go_one_way_each():
    lay = load_layout()
    routes = stack_routes(lay)
    by_topic = {r.topic: r for r in routes}
    assert len(by_topic) == len(routes)
    for v in lay.cameras:
        assert by_topic[lay.topic("vision", view=v)].source == "robot"
    assert by_topic[lay.topic("chunk_arms")].source == "gpu"
    assert by_topic[lay.topic("diagnostics")].source == "gpu"
    assert by_topic[lay.topic("tactile", hand="left")].qos.latest_only
    assert by_topic[lay.topic("chunk_hands")].qos.reliable and by_topic[lay.topic("chunk_hands")].qos.block
    robot = RouteTable(routes, "robot", "gpu")
    gpu = RouteTable(routes, "gpu", "robot")
    assert {r.topic for r in robot.outgoing} == {r.topic for r in gpu.incoming.values()}
    assert {r.topic for r in gpu.outgoing} == {r.topic for r in robot.incoming.values()}
    assert "dextacwam/action_chunk" in robot.incoming
    # predicted fingertip images come back to the robot side, every frame of a chunk's burst queued
    for h in lay.hands:
        pred = [by_topic[lay.topic("predicted_tactile", hand=h)]] + [
            by_topic[lay.topic("predicted_fingertip", hand=h, finger=f)] for f in lay.fingers]
        assert all(r.source == "gpu" and not r.qos.latest_only and r.qos.depth >= 9 for r in pred)
    comp = {x.topic: x for x in stack_routes(lay, "compressed")}
    assert comp[lay.topic("predicted_tactile", hand="left")].codec == "auto"


def test_compressed_images_travel_on_the_image_transport_key():
    lay = load_layout()
    r = {x.topic: x for x in stack_routes(lay, "compressed")}[lay.topic("vision", view="head")]
    assert r.codec == "auto" and r.key("/lab1") == "lab1/dextacwam/vision/head/compressed"
    assert r.wire_type == "sensor_msgs/msg/CompressedImage"


def test_route_specs_and_their_errors():
    r = parse_route("robot /my/cmd std_msgs/msg/String command")
    assert (r.source, r.topic, r.msg_type, r.qos.name, r.codec) == ("robot", "/my/cmd", "std_msgs/msg/String", "command", "raw")
    for bad, text in [("robot /x std_msgs/msg/String", "expected"), ("robot /x std_msgs/msg/String fast", "qos class"),
                      ("robot /x std_msgs/msg/String image png", "needs type sensor_msgs/msg/Image"),
                      ("robot /x std_msgs/String image", "pkg/msg/Type"), ("robot x std_msgs/msg/String image", "fully qualified")]:
        with pytest.raises(BridgeConfigError, match=text):
            parse_route(bad)
    routes = build_routes(["stack", "robot /my/cmd std_msgs/msg/String command"], load_layout())
    with pytest.raises(BridgeConfigError, match="routed twice"):
        RouteTable(routes + [parse_route("gpu /my/cmd std_msgs/msg/String command")], "robot", "gpu")
    with pytest.raises(BridgeConfigError, match="neither"):
        RouteTable(routes, "robot", "server")


# -- codecs on real frames ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def demo_frames():
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image

    from dextacwam_ros.bagio import open_bag
    from dextacwam_ros.core.preprocess import tactile_to_model

    lay = load_layout()
    cams, tactile = [], {}
    with open_bag(ROOT / "bags" / "demo") as bag:
        for m in bag.messages():
            if m.topic == lay.topic("camera_raw", view="head") and len(cams) < 3:
                cams.append(deserialize_message(m.rawdata, Image))
            if m.topic.startswith("/tactile/left/") and m.topic.endswith("image_raw") and m.topic not in tactile:
                tactile[m.topic] = deserialize_message(m.rawdata, Image)
            if len(cams) == 3 and len(tactile) == 5:
                break
    fingers = [ma.image_to_array(t) for t in tactile.values()]
    stack = np.stack([tactile_to_model(f, lay.image_hw) for f in fingers], axis=2)
    return cams, fingers, stack


def test_png_is_exact_for_fingertips_and_the_8uc5_hand_stack(demo_frames):
    _, fingers, stack = demo_frames
    for arr, enc in [(fingers[0], "mono8"), (stack, "8UC5")]:
        data, fmt = codecs.encode(arr, enc, "auto")
        assert fmt.split(";")[1].strip().startswith("png")
        back, back_enc = codecs.decode(data, fmt)
        assert back_enc == enc and back.dtype == arr.dtype and back.shape == arr.shape and np.array_equal(back, arr)
    assert codecs.encode(stack, "8UC5", "png")[1] == "8UC5; png compressed planar8"
    deep = (np.arange(48, dtype=np.uint16) * 1000).reshape(4, 4, 3)
    data, fmt = codecs.encode(deep, "rgb16", "png")
    assert np.array_equal(codecs.decode(data, fmt)[0], deep)


def test_jpeg_for_cameras_within_the_stated_tolerance(demo_frames):
    cams, _, _ = demo_frames
    for msg in cams:
        rgb = ma.image_to_array(msg)
        data, fmt = codecs.encode(rgb, msg.encoding, "auto", jpeg_quality=90)
        assert fmt == f"{msg.encoding}; jpeg compressed bgr8" and len(data) < rgb.nbytes / 4
        back, _ = codecs.decode(data, fmt)
        err = np.abs(back.astype(np.int16) - rgb.astype(np.int16))
        assert back.shape == rgb.shape
        assert err.mean() <= JPEG_MEAN_ABS_TOL and np.percentile(err, 99) <= JPEG_P99_ABS_TOL, (err.mean(), np.percentile(err, 99))
        # channel order survives: swapping R and B would be far outside the tolerance
        assert np.abs(back[..., ::-1].astype(np.int16) - rgb).mean() > np.abs(back.astype(np.int16) - rgb).mean()


def test_undecodable_or_inconsistent_compressed_data_is_a_wire_error(demo_frames):
    _, fingers, stack = demo_frames
    data, fmt = codecs.encode(stack, "8UC5", "png")
    with pytest.raises(BridgeWireError, match="do not decode"):
        codecs.decode(b"\x89PNG garbage", fmt)
    with pytest.raises(BridgeWireError, match="no compressed data"):
        codecs.decode(b"", fmt)
    with pytest.raises(BridgeWireError, match="planar packing of 7"):
        codecs.decode(data, "8UC7; png compressed planar8")  # 5 x 192 rows do not split into 7 planes
    with pytest.raises(BridgeWireError, match="16-bit"):
        codecs.decode(data, "16UC5; png compressed planar16")
    with pytest.raises(BridgeWireError, match="unsupported encoding"):
        codecs.decode(data, "yuv422; png compressed planar8")
    with pytest.raises(BridgeWireError, match="is not"):
        codecs.decode(data, "8UC5; webp")
    mono, _ = codecs.encode(fingers[0], "mono8", "png")
    with pytest.raises(BridgeWireError, match="mono packing"):
        codecs.decode(mono, "rgb8; png compressed mono8")
    with pytest.raises(BridgeConfigError, match="jpeg carries"):
        codecs.encode(stack, "8UC5", "jpeg")


# -- inbox ----------------------------------------------------------------------------------------
def test_inbox_keeps_only_the_newest_image_and_every_reliable_sample_in_order():
    box = Inbox({"img": 1, "chunk": 3})
    for i in range(4):
        box.put("img", i)
    for i in range(5):
        box.put("chunk", i)
    got = box.take(0.0)
    assert [v for k, v in got if k == "img"] == [3]
    assert [v for k, v in got if k == "chunk"] == [2, 3, 4]
    assert box.pushed_out == {"img": 3, "chunk": 2}
    assert box.take(0.01) == []
    box.close()
    assert box.closed


# -- parameters and Zenoh configuration -----------------------------------------------------------
def test_params_file_matches_the_dataclass_and_bad_values_are_refused():
    data = yaml.safe_load((params_dir() / "zenoh_bridge.yaml").read_text())["/**"]["ros__parameters"]
    p = build(BridgeParams, data)
    assert p.routes == ["stack"] and p.side == "robot" and p.peer == "gpu"
    assert p == BridgeParams(), "params/zenoh_bridge.yaml shows the defaults: it and the dataclass must agree"
    for bad in ({"image_codec": "webp"}, {"jpeg_quality": 0}, {"namespace": "lab 1"}, {"side": "robot-1"}, {"nope": 1}):
        with pytest.raises(ValueError):
            build(BridgeParams, bad)


@pytest.mark.parametrize("name", ["zenoh_robot.yaml", "zenoh_gpu.yaml", "zenoh_gpu_client.yaml",
                                  "zenoh_robot_tls.yaml", "zenoh_gpu_tls.yaml"])
def test_example_zenoh_configs_load_and_take_endpoint_overrides(name):
    p = BridgeParams(zenoh_config=str(params_dir() / name), zenoh_connect="tcp/10.1.2.3:7447, tcp/10.1.2.4:7447")
    cfg = zenoh_config(p)
    assert yaml.safe_load(cfg.get_json("connect/endpoints")) == ["tcp/10.1.2.3:7447", "tcp/10.1.2.4:7447"]
    assert yaml.safe_load(cfg.get_json("scouting/multicast/enabled")) is False


def test_bad_zenoh_config_names_the_file(tmp_path):
    with pytest.raises(BridgeConfigError, match="no such file"):
        zenoh_config(BridgeParams(zenoh_config=str(tmp_path / "missing.yaml")))
    bad = tmp_path / "bad.yaml"
    bad.write_text("mode: peer\nlisten: {endpoints: [tcp/0.0.0.0:7447]}\nbogus: 1\n")
    with pytest.raises(BridgeConfigError, match="bad.yaml.*bogus"):
        zenoh_config(BridgeParams(zenoh_config=str(bad)))
    with pytest.raises(BridgeConfigError, match="Endpoints must be"):
        zenoh_config(BridgeParams(zenoh_config=str(params_dir() / "zenoh_robot.yaml"), zenoh_listen="nonsense"))


def _make_certs(d: Path) -> None:
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl CLI not found (needed to make a test CA)")
    run = lambda *a: subprocess.run(["openssl", *a], check=True, capture_output=True, cwd=d)
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "1", "-subj", "/CN=test-ca")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "robot.key", "-out", "robot.csr", "-subj", "/CN=localhost")
    (d / "ext.cnf").write_text("subjectAltName=DNS:localhost\n")
    run("x509", "-req", "-in", "robot.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out", "robot.pem",
        "-days", "1", "-extfile", "ext.cnf")


def test_tls_with_user_password_from_the_example_configs(tmp_path):
    """The TLS example files as shipped, with this test's certificate paths and port: the right
    password connects and data flows, a wrong one gets no session to the robot side."""
    import time

    import zenoh
    from zenoh_harness import free_port

    _make_certs(tmp_path)
    (tmp_path / "credentials.txt").write_text("gpu:s3cret\n")
    port = free_port()
    robot = yaml.safe_load((params_dir() / "zenoh_robot_tls.yaml").read_text())
    robot["listen"]["endpoints"] = [f"tls/localhost:{port}"]
    robot["transport"]["link"]["tls"].update(listen_private_key=str(tmp_path / "robot.key"),
                                             listen_certificate=str(tmp_path / "robot.pem"))
    robot["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(tmp_path / "credentials.txt")
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(robot))
    got: list[bytes] = []
    server = zenoh.open(zenoh.Config.from_file(str(tmp_path / "robot.yaml")))
    sub = server.declare_subscriber("dextacwam/action_chunk", lambda s: got.append(s.payload.to_bytes()))
    try:
        for password, ok in (("s3cret", True), ("wrong", False)):
            gpu = yaml.safe_load((params_dir() / "zenoh_gpu_tls.yaml").read_text())
            gpu["connect"]["endpoints"] = [f"tls/localhost:{port}"]
            gpu["transport"]["link"]["tls"]["root_ca_certificate"] = str(tmp_path / "ca.pem")
            gpu["transport"]["auth"]["usrpwd"]["password"] = password
            (tmp_path / "gpu.yaml").write_text(yaml.safe_dump(gpu))
            client = zenoh.open(zenoh.Config.from_file(str(tmp_path / "gpu.yaml")))
            try:
                t0 = time.monotonic()
                while ok and not got and time.monotonic() - t0 < 10:
                    client.put("dextacwam/action_chunk", password.encode())
                    time.sleep(0.2)
                if not ok:
                    time.sleep(1.0)
                    client.put("dextacwam/action_chunk", password.encode())
                    time.sleep(0.5)
                    assert list(client.info.peers_zid()) == []
                assert got and all(g == b"s3cret" for g in got)  # the wrong password's put never arrives
            finally:
                client.close()
    finally:
        sub.undeclare()
        server.close()


def test_rate_gate_bursts_to_the_rate_then_sustains_it_per_key():
    g = RateGate(10.0)
    assert sum(g.allow("a", 0.0) for _ in range(25)) == 10  # a full bucket: 10 at once, then refused
    assert g.allow("b", 0.0)  # keys are independent
    assert not g.allow("a", 0.05) and g.allow("a", 0.1)  # refills at 10/s: one more after 0.1 s
    assert sum(g.allow("a", 0.1 + i / 100) for i in range(1, 101)) == 10  # 100/s offered for 1 s: 10/s kept
    assert sum(g.allow("a", 100.0) for _ in range(25)) == 10  # an idle key refills to the burst, no more
    assert all(RateGate(0).allow("a", 0.0) for _ in range(1000))  # 0: no limit
    with pytest.raises(BridgeConfigError, match="max_rate_hz"):
        build(BridgeParams, {"max_rate_hz": -1.0})
