"""Round trips and error paths of msg_adapters, on rclpy messages and rosbags dataclasses alike."""

from __future__ import annotations

import numpy as np
import pytest

import msg_adapters as ma
from dextacwam_ros.core import se3
from dextacwam_ros.layout import load_layout

TS = ma.default_typestore()
BACKENDS = [None, TS]  # rclpy classes, rosbags dataclasses
IDS = ["rclpy", "rosbags"]
RNG = np.random.default_rng(0)


def _rand(shape, dtype):
    if np.dtype(dtype).kind == "f":
        return RNG.standard_normal(shape).astype(dtype)
    info = np.iinfo(dtype)
    return RNG.integers(info.min, info.max, size=shape, endpoint=True).astype(dtype)


@pytest.mark.parametrize("types", BACKENDS, ids=IDS)
@pytest.mark.parametrize(
    "encoding,dtype,shape",
    [
        ("rgb8", np.uint8, (5, 7, 3)), ("bgr8", np.uint8, (5, 7, 3)), ("rgba8", np.uint8, (4, 3, 4)),
        ("bgra8", np.uint8, (4, 3, 4)), ("mono8", np.uint8, (6, 5)), ("mono16", np.uint16, (6, 5)),
        ("8UC5", np.uint8, (4, 6, 5)), ("32FC1", np.float32, (3, 4)), ("32FC128", np.float32, (2, 3, 128)),
        ("16SC2", np.int16, (3, 3, 2)), ("64FC1", np.float64, (2, 2)),
    ],
)
def test_image_round_trip_every_encoding(types, encoding, dtype, shape):
    arr = _rand(shape, dtype)
    msg = ma.array_to_image(arr, encoding, 1_500_000_123, "cam", types=types)
    assert (msg.height, msg.width, msg.encoding) == (shape[0], shape[1], encoding)
    assert ma.stamp_ns(msg) == 1_500_000_123
    np.testing.assert_array_equal(ma.image_to_array(msg), arr)


def _padded_image(arr: np.ndarray, encoding: str, pad: int, big: bool):
    """Build a rosbags Image with `pad` bytes of row padding and the given wire byte order."""
    h, w = arr.shape[:2]
    wire = arr.astype(arr.dtype.newbyteorder(">" if big else "<"))
    rows = wire.reshape(h, -1).view(np.uint8)
    padded = np.concatenate([rows, np.full((h, pad), 0xAB, np.uint8)], axis=1)
    Img = TS.types["sensor_msgs/msg/Image"]
    hdr = ma.make_header(0, "x", types=TS)
    return Img(header=hdr, height=h, width=w, encoding=encoding, is_bigendian=int(big),
               step=padded.shape[1], data=padded.reshape(-1))


@pytest.mark.parametrize("big", [False, True])
def test_image_honours_row_padding_and_big_endian(big):
    arr16 = _rand((4, 5), np.uint16)
    np.testing.assert_array_equal(ma.image_to_array(_padded_image(arr16, "mono16", 6, big)), arr16)
    arr_f = _rand((3, 4, 2), np.float32)
    np.testing.assert_array_equal(ma.image_to_array(_padded_image(arr_f, "32FC2", 8, big)), arr_f)
    rgb = _rand((3, 5, 3), np.uint8)
    np.testing.assert_array_equal(ma.image_to_rgb(_padded_image(rgb, "rgb8", 1, big)), rgb)


def test_image_to_rgb_converts_channel_orders():
    rgb = _rand((4, 6, 3), np.uint8)
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    alpha = np.full((4, 6, 1), 7, np.uint8)
    cases = {"rgb8": rgb, "bgr8": bgr, "rgba8": np.concatenate([rgb, alpha], 2), "bgra8": np.concatenate([bgr, alpha], 2)}
    for enc, a in cases.items():
        np.testing.assert_array_equal(ma.image_to_rgb(ma.array_to_image(a, enc, 0)), rgb, err_msg=enc)
    mono = rgb[:, :, 0].copy()
    np.testing.assert_array_equal(ma.image_to_rgb(ma.array_to_image(mono, "mono8", 0)), np.repeat(mono[:, :, None], 3, 2))


def test_image_errors_are_specific():
    msg = ma.array_to_image(np.zeros((4, 640, 3), np.uint8), "rgb8", 0, types=TS)
    msg.step = 1000
    with pytest.raises(ma.ImageFormatError, match=r"'/cameras/head/image_raw': step 1000 < width\*3 \(1920\)"):
        ma.image_to_array(msg, "/cameras/head/image_raw")
    msg.step = 1920
    ma.check_rgb_image(msg, "/cam")  # a good frame passes the callback-side check
    msg.data = msg.data[:-1]
    with pytest.raises(ma.ImageFormatError, match="data has 7679 bytes, expected step\\*height = 7680"):
        ma.image_to_array(msg, "/cam")
    with pytest.raises(ma.ImageFormatError, match="'/cam': data has 7679 bytes"):
        ma.check_rgb_image(msg, "/cam")
    msg.encoding = "yuv422_weird"
    with pytest.raises(ma.ImageFormatError, match="unsupported encoding 'yuv422_weird'"):
        ma.image_to_array(msg, "/cam")
    msg.encoding = "32FC1"
    with pytest.raises(ma.ImageFormatError, match="not a colour/mono image"):
        ma.image_to_rgb(msg, "/cam")
    with pytest.raises(ma.ImageFormatError, match="not a colour/mono image"):
        ma.check_rgb_image(msg, "/cam")
    msg.height = 0
    with pytest.raises(ma.ImageFormatError, match="empty image"):
        ma.image_to_array(msg, "/cam")
    with pytest.raises(ma.ImageFormatError, match=r"needs shape \(H, W, 3\)"):
        ma.array_to_image(np.zeros((4, 4), np.uint8), "rgb8", 0)
    with pytest.raises(ma.ImageFormatError, match="needs dtype uint8"):
        ma.array_to_image(np.zeros((4, 4, 3), np.float32), "rgb8", 0)


@pytest.mark.parametrize("types", BACKENDS, ids=IDS)
def test_compressed_round_trip_png_exact_and_jpeg_close(types):
    y, x = np.mgrid[0:48, 0:64]
    rgb = np.stack([x * 4, y * 5, (x + y) * 2], axis=-1).astype(np.uint8)
    png = ma.array_to_compressed(rgb, "png", 42, "cam", types=types)
    np.testing.assert_array_equal(ma.compressed_to_rgb(png), rgb)
    np.testing.assert_array_equal(ma.compressed_to_array(png), rgb[:, :, ::-1])
    jpg = ma.array_to_compressed(rgb, "jpeg", 42, "cam", quality=95, types=types)
    assert "jpeg" in jpg.format and ma.stamp_ns(jpg) == 42
    assert np.abs(ma.compressed_to_rgb(jpg).astype(int) - rgb).mean() < 3.0
    gray = rgb[:, :, 1].copy()
    np.testing.assert_array_equal(ma.compressed_to_gray(ma.array_to_compressed(gray, "png", 0, types=types)), gray)


def test_compressed_errors():
    msg = ma.array_to_compressed(np.zeros((8, 8), np.uint8), "png", 0, types=TS)
    msg.format = "tiff"
    with pytest.raises(ma.ImageFormatError, match="unsupported compressed format 'tiff'"):
        ma.compressed_to_array(msg, "/t")
    msg.format = "png"
    msg.data = np.frombuffer(b"not an image at all", np.uint8)
    with pytest.raises(ma.ImageFormatError, match="'/t': could not decode 19 bytes"):
        ma.compressed_to_array(msg, "/t")
    msg.data = np.zeros(0, np.uint8)
    with pytest.raises(ma.ImageFormatError, match="no data"):
        ma.compressed_to_array(msg, "/t")


@pytest.mark.parametrize("types", BACKENDS, ids=IDS)
def test_latent_and_finger_stack_round_trip(types):
    lat = _rand((128, 6, 6, 8), np.float32)
    msg = ma.latent_to_image(lat, 7, "left", types=types)
    assert (msg.height, msg.width, msg.encoding) == (36, 8, "32FC128")
    np.testing.assert_array_equal(ma.image_to_latent(msg, 6), lat)
    with pytest.raises(ma.ImageFormatError, match="height 36 is not a multiple of t_lat=5"):
        ma.image_to_latent(msg, 5)
    fingers = _rand((5, 24, 32), np.uint8)
    fmsg = ma.fingers_to_image(fingers, 9, types=types)
    assert fmsg.encoding == "8UC5" and (fmsg.height, fmsg.width) == (24, 32)
    np.testing.assert_array_equal(ma.image_to_fingers(fmsg), fingers)
    with pytest.raises(ma.ImageFormatError, match="5 channels, expected 4"):
        ma.image_to_fingers(fmsg, n_fingers=4)
    with pytest.raises(ma.ImageFormatError, match="needs encoding 32FC"):
        ma.image_to_latent(fmsg, 1)
    bad = lat.copy()
    bad[0, 0, 0, 0] = np.nan
    with pytest.raises(ma.ImageFormatError, match="non-finite"):
        ma.latent_to_image(bad, 0)


@pytest.mark.parametrize("types", BACKENDS, ids=IDS)
def test_joint_state_orders_by_name_and_reports_problems(types):
    lay = load_layout()
    names = list(lay.all_joint_names)
    q = np.arange(len(names), dtype=np.float64) * 0.01
    perm = RNG.permutation(len(names))
    msg = ma.vector_to_joint_state([names[i] for i in perm], q[perm], 5, types=types)
    np.testing.assert_array_equal(ma.joint_state_to_vector(msg, names), q)
    np.testing.assert_array_equal(ma.joint_state_to_vector(msg, names[:3]), q[:3])
    with pytest.raises(ma.JointStateError, match=r"missing 2 joints: \['nope_a', 'nope_b'\]"):
        ma.joint_state_to_vector(msg, names[:2] + ["nope_a", "nope_b"], source="/joint_states")
    dup = ma.vector_to_joint_state(["a", "b"], [1.0, 2.0], 0, types=TS)
    dup.name = ["a", "a"]
    with pytest.raises(ma.JointStateError, match=r"duplicated joint names \['a'\]"):
        ma.joint_state_to_vector(dup, ["a"])
    nan = ma.vector_to_joint_state(["a", "b", "c"], [1.0, np.nan, np.inf], 0, types=types)
    with pytest.raises(ma.JointStateError, match=r"non-finite position for joints \['b', 'c'\]"):
        ma.joint_state_to_vector(nan, ["a", "b", "c"])
    short = ma.vector_to_joint_state(["a", "b"], [1.0, 2.0], 0, types=TS)
    short.position = short.position[:1]
    with pytest.raises(ma.JointStateError, match="2 names but 1 position values"):
        ma.joint_state_to_vector(short, ["a"])
    with pytest.raises(ma.JointStateError, match="velocity has 1 values for 2 names"):
        ma.vector_to_joint_state(["a", "b"], [1.0, 2.0], 0, velocity=[0.0])


def _random_pose(rng) -> np.ndarray:
    return se3.make_pose(se3.so3_exp(rng.standard_normal(3)), rng.standard_normal(3))


@pytest.mark.parametrize("types", BACKENDS, ids=IDS)
def test_pose_and_transform_round_trip(types):
    rng = np.random.default_rng(3)
    for _ in range(5):
        T = _random_pose(rng)
        ps = ma.matrix_to_pose_stamped(T, 11, "base_link", types=types)
        assert ps.header.frame_id == "base_link" and ma.stamp_ns(ps) == 11
        np.testing.assert_allclose(ma.pose_to_matrix(ps), T, atol=1e-12)
        np.testing.assert_allclose(ma.pose_to_matrix(ps.pose), T, atol=1e-12)
        ts = ma.matrix_to_transform_stamped(T, 11, "base_link", "ee", types=types)
        np.testing.assert_allclose(ma.pose_to_matrix(ts), T, atol=1e-12)
        np.testing.assert_allclose(ma.pose_to_matrix(ts.transform), T, atol=1e-12)
        np.testing.assert_allclose(ma.rel9_to_matrix(ma.matrix_to_rel9(T)), T, atol=1e-12)


def test_pose_errors():
    ps = ma.matrix_to_pose_stamped(np.eye(4), 0, "base", types=TS)
    ps.pose.orientation.w = 2.0
    with pytest.raises(ma.PoseFormatError, match="'/left_arm/ee_pose': quaternion norm 2.000000 is not 1"):
        ma.pose_to_matrix(ps, "/left_arm/ee_pose")
    ps.pose.orientation.w = 1.0
    ps.pose.position.x = float("nan")
    with pytest.raises(ma.PoseFormatError, match="position has non-finite"):
        ma.pose_to_matrix(ps)
    with pytest.raises(ma.PoseFormatError, match="not a rigid transform"):
        ma.matrix_to_pose_stamped(np.diag([2.0, 1.0, 1.0, 1.0]), 0, "base")
    with pytest.raises(ma.PoseFormatError, match="is not a Pose"):
        ma.pose_to_matrix(ma.make_header(0))


def _chunk(lay, rng):
    n, n_h = lay.chunk_len, len(lay.hands)
    rel = np.stack([np.stack([_random_pose(rng) for _ in range(n_h)]) for _ in range(n)])
    hands = rng.standard_normal((n, len(lay.hand_joint_names)))
    return rel, hands


@pytest.mark.parametrize("types", BACKENDS, ids=IDS)
def test_chunk_round_trip(types):
    lay = load_layout()
    rel, hands = _chunk(lay, np.random.default_rng(5))
    arms_msg, hands_msg = ma.chunk_to_msgs(1_000_000_007, rel, hands, lay, types=types)
    assert list(arms_msg.joint_names) == [lay.ee_frames[h] for h in lay.hands]
    assert arms_msg.header.frame_id == lay.base_frame
    assert ma.time_to_ns(arms_msg.points[30].time_from_start) == round(30 * 1e9 / lay.rate_hz)
    ch = ma.msgs_to_chunk(arms_msg, hands_msg, lay)
    assert ch.t0_ns == 1_000_000_007
    np.testing.assert_allclose(ch.rel_T, rel, atol=1e-12)
    np.testing.assert_array_equal(ch.hand_targets, hands)
    np.testing.assert_array_equal(ch.time_from_start_ns, ma.step_offsets_ns(lay.chunk_len, lay.rate_hz))


def test_chunk_validation_errors():
    lay = load_layout()
    rel, hands = _chunk(lay, np.random.default_rng(6))

    def fresh():
        return ma.chunk_to_msgs(5, rel, hands, lay, types=TS)

    a, h = fresh()
    h.header.stamp.nanosec = 6
    with pytest.raises(ma.ChunkFormatError, match="arms stamp 5 != hands stamp 6"):
        ma.msgs_to_chunk(a, h, lay)
    a, h = fresh()
    a.points = a.points[:-1]
    with pytest.raises(ma.ChunkFormatError, match=f"{lay.chunk_len - 1} arm / {lay.chunk_len} hand points"):
        ma.msgs_to_chunk(a, h, lay)
    a, h = fresh()
    a.joint_names = ["right_ee", "left_ee"]
    with pytest.raises(ma.ChunkFormatError, match="joint_names"):
        ma.msgs_to_chunk(a, h, lay)
    a, h = fresh()
    h.joint_names = h.joint_names[:-1] + ["bogus"]
    with pytest.raises(ma.ChunkFormatError, match="bogus"):
        ma.msgs_to_chunk(a, h, lay)
    a, h = fresh()
    a.points[3].transforms[1].rotation.w += 0.5
    with pytest.raises(ma.ChunkFormatError, match="point 3 right_ee: quaternion norm"):
        ma.msgs_to_chunk(a, h, lay)
    a, h = fresh()
    a.points[2].transforms[0].translation.y = float("inf")
    with pytest.raises(ma.ChunkFormatError, match="point 2 left_ee: non-finite"):
        ma.msgs_to_chunk(a, h, lay)
    a, h = fresh()
    h.points[4].positions[7] = np.nan
    with pytest.raises(ma.ChunkFormatError, match="point 4: non-finite targets"):
        ma.msgs_to_chunk(a, h, lay)
    a, h = fresh()
    a.points[10].time_from_start = a.points[9].time_from_start
    with pytest.raises(ma.ChunkFormatError, match="not strictly increasing"):
        ma.msgs_to_chunk(a, h, lay)
    a, h = fresh()
    h.points[10].time_from_start = ma.ns_to_duration(ma.time_to_ns(h.points[10].time_from_start) + 1, TS)
    with pytest.raises(ma.ChunkFormatError, match="time_from_start differ"):
        ma.msgs_to_chunk(a, h, lay)
    with pytest.raises(ma.ChunkFormatError, match="rel_T must be"):
        ma.chunk_to_msgs(0, rel[:-1], hands, lay)


@pytest.mark.parametrize("types", BACKENDS, ids=IDS)
def test_float_array_and_diagnostics(types):
    forces = _rand((54, 10, 6), np.float32)
    msg = ma.float_array_to_msg(forces, ["step", "finger", "wrench"], types=types)
    np.testing.assert_array_equal(ma.msg_to_float_array(msg), forces)
    assert ma.float_array_labels(msg) == ["step", "finger", "wrench"]
    with pytest.raises(ma.ArrayFormatError, match="2 labels for an array of shape"):
        ma.float_array_to_msg(forces, ["a", "b"])
    st = ma.make_status("latency/camera", ma.WARN, "slow", {"p50_ms": 1.23456789, "n": 3}, "cam0", types=types)
    assert ma.status_level(st) == ma.WARN
    assert ma.status_values(st) == {"p50_ms": "1.23457", "n": "3"}
    arr = ma.make_diagnostic_array([st], 77, types=types)
    assert ma.stamp_ns(arr) == 77 and len(arr.status) == 1
    with pytest.raises(ma.DiagnosticFormatError, match="level 9"):
        ma.make_status("x", 9, "")


def test_float_array_layout_errors():
    msg = ma.float_array_to_msg(np.zeros((3, 4), np.float32), ["r", "c"], types=TS)
    msg.layout.dim[0].stride = 5
    with pytest.raises(ma.ArrayFormatError, match="dim 0 \\('r'\\) stride 5, expected 12"):
        ma.msg_to_float_array(msg, "/forces")
    msg.layout.dim[0].stride = 12
    msg.data = msg.data[:-2]
    with pytest.raises(ma.ArrayFormatError, match="needs 12 values, data has 10"):
        ma.msg_to_float_array(msg, "/forces")


def test_import_needs_no_ros_graph():
    import subprocess
    import sys

    code = "import sys, msg_adapters; assert 'rclpy' not in sys.modules, 'rclpy imported'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(__import__("pathlib").Path(__file__).parents[1]))
