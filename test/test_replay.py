"""ROS-free replay logic: timeline and loop continuity, CDR restamping, config validation, the player loop."""

from __future__ import annotations

import numpy as np
import pytest

import msg_adapters as ma
from dextacwam_ros.bagio import open_bag
from dextacwam_ros.layout import load_layout
from dextacwam_ros.recorder import make_test_bag
from dextacwam_ros.replay import (
    Player,
    ReplayConfig,
    ReplayConfigError,
    ReplayMessageError,
    has_leading_header,
    make_timeline,
    parse_remap,
    qos_for,
    read_stamp_ns,
    with_stamp_ns,
)

TS = ma.default_typestore()
LAY = load_layout()
pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def short_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "short"
    make_test_bag(path, duration_s=0.5, camera_hw=(32, 48))
    return path


def test_timeline_maps_rate_offset_and_loops_forward():
    tl = make_timeline(bag_start_ns=1_000, bag_end_ns=1_000 + 9_000_000_000, start_offset_s=1.0, rate=2.0,
                       period_ns=LAY.period_ns, start_ns=5_000_000_000)
    t0 = 1_000 + 1_000_000_000
    assert tl.replay_ns(t0) == 5_000_000_000
    assert tl.replay_ns(t0 + 2_000_000_000) == 6_000_000_000  # 2 s of bag at 2x = 1 s
    last = 1_000 + 9_000_000_000
    assert tl.replay_ns(t0, loop_index=1) > tl.replay_ns(last, loop_index=0)  # loop restarts later, not earlier
    assert tl.replay_ns(t0, 1) - tl.replay_ns(last, 0) == round(LAY.period_ns / 2)
    for loop in (0, 3):
        s = t0 + 123_456_789
        assert abs(tl.original_stamp_ns(tl.replay_ns(s, loop), loop) - s) <= 1  # integer ns rounding at 2x
    assert tl.bag_ns(tl.replay_ns(t0 + 500_000_000, 2)) == (t0 + 500_000_000, 2)


@pytest.mark.parametrize("little_endian", [True, False])
def test_restamp_rewrites_only_the_header_stamp(little_endian):
    img = ma.array_to_image(np.arange(24, dtype=np.uint8).reshape(2, 4, 3), "rgb8", 1_234_567_890_123, "cam", types=TS)
    raw = bytes(TS.serialize_cdr(img, img.__msgtype__, little_endian=little_endian))
    assert read_stamp_ns(raw) == 1_234_567_890_123
    new = with_stamp_ns(raw, 9_876_543_210_987)
    assert len(new) == len(raw) and read_stamp_ns(new) == 9_876_543_210_987
    back = TS.deserialize_cdr(new, img.__msgtype__)
    assert ma.stamp_ns(back) == 9_876_543_210_987 and back.header.frame_id == "cam"
    np.testing.assert_array_equal(ma.image_to_array(back), ma.image_to_array(img))
    assert has_leading_header(TS, "sensor_msgs/msg/Image")
    assert not has_leading_header(TS, "std_msgs/msg/Float32MultiArray")
    assert not has_leading_header(TS, "acme/msg/Unknown")


def test_config_validation_and_qos():
    assert parse_remap(["/a:=/b", "", "/c:/d"]) == {"/a": "/b", "/c": "/d"}
    with pytest.raises(ReplayConfigError, match="expected '/from:=/to'"):
        parse_remap(["a:=b"])
    with pytest.raises(ReplayConfigError, match="remapped twice"):
        parse_remap(["/a:=/b", "/a:=/c"])
    with pytest.raises(ReplayConfigError, match="rate must be in"):
        ReplayConfig(rate=0.0)
    with pytest.raises(ReplayConfigError, match="start_offset_s must be >= 0"):
        ReplayConfig(start_offset_s=-1.0)
    bag = {"/x": "std_msgs/msg/Header", "/y": "std_msgs/msg/Header"}
    assert ReplayConfig(remap={"/x": "/z"}).select(bag) == {"/x": "/z", "/y": "/y"}
    with pytest.raises(ReplayConfigError, match=r"topics \['/nope'\] are not in the bag"):
        ReplayConfig(topics=("/nope",)).select(bag)
    with pytest.raises(ReplayConfigError, match="remap sources"):
        ReplayConfig(topics=("/x",), remap={"/y": "/q"}).select(bag)
    with pytest.raises(ReplayConfigError, match="sends several topics to"):
        ReplayConfig(remap={"/x": "/y"}).select(bag)
    assert qos_for("/cameras/head/image_raw", "sensor_msgs/msg/Image").depth == 30
    assert qos_for("/tf_static", "tf2_msgs/msg/TFMessage").durability == "transient_local"
    assert qos_for("/joint_states", "sensor_msgs/msg/JointState").reliability == "reliable"


def _play(bag, cfg, limit=None):
    out = []
    player = Player(bag, cfg, LAY.period_ns, lambda t, d: None)

    def publish(topic, data):
        out.append((topic, data))
        if limit is not None and len(out) >= limit:
            player.stop()

    player.publish = publish
    stats = player.run(lead_s=0.01)
    player.close()
    return out, stats, player


def test_player_publishes_everything_in_order_with_shared_frame_stamps(short_bag):
    out, stats, player = _play(short_bag, ReplayConfig(rate=10.0))
    with open_bag(short_bag) as bag:
        recorded = list(bag.messages())
    assert [t for t, _ in out] == [m.topic for m in recorded]
    assert stats.count == len(recorded) and player.loops_done == 1
    tl = player.timeline
    by_frame: dict[int, set[int]] = {}
    for (_topic, data), m in zip(out, recorded, strict=True):
        orig = ma.stamp_ns(m.decode())
        assert read_stamp_ns(data) == tl.replay_ns(orig, 0)
        by_frame.setdefault(orig, set()).add(read_stamp_ns(data))
    assert all(len(v) == 1 for v in by_frame.values())  # one stamp per recorded frame after restamping
    assert len(by_frame) == round(0.5 * LAY.rate_hz)
    assert stats.summary()["count"] == len(recorded)


def test_loops_stops_after_that_many_passes_without_a_stop_call(short_bag):
    js = LAY.topic("joint_states")
    n_frames = round(0.5 * LAY.rate_hz)
    out, stats, player = _play(short_bag, ReplayConfig(rate=10.0, loop=True, loops=3, topics=(js,)))
    assert len(out) == 3 * n_frames and stats.count == 3 * n_frames and player.loops_done == 3
    stamps = [read_stamp_ns(d) for _, d in out]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    with pytest.raises(ReplayConfigError, match="loops"):
        ReplayConfig(loop=True, loops=-1)


def test_loop_keeps_restamped_time_moving_forward_and_raw_mode_goes_back(short_bag):
    js = LAY.topic("joint_states")
    n_frames = round(0.5 * LAY.rate_hz)
    out, _, player = _play(short_bag, ReplayConfig(rate=10.0, loop=True, topics=(js,)), limit=2 * n_frames + 3)
    stamps = [read_stamp_ns(d) for _, d in out]
    assert len(stamps) == 2 * n_frames + 3
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))  # across both loop boundaries
    gap = stamps[n_frames] - stamps[n_frames - 1]
    assert abs(gap - LAY.period_ns / 10.0) < 1e6  # the next loop starts one period later
    raw, _, _ = _play(short_bag, ReplayConfig(rate=10.0, loop=True, topics=(js,), restamp=False), limit=n_frames + 2)
    raw_stamps = [read_stamp_ns(d) for _, d in raw]
    assert raw_stamps[n_frames] < raw_stamps[n_frames - 1]  # original stamps restart
    with open_bag(short_bag) as bag:
        assert [d for _, d in raw[:n_frames]] == [m.rawdata for m in bag.messages([js])]


def test_clock_follows_bag_time_and_stays_at_the_end_once_played_out(short_bag):
    """/clock without restamping is the bag time being played; a replay that does not loop leaves it at the bag's
    end (a clock that wrapped to the start would make every use_sim_time node see time go back)."""
    js = LAY.topic("joint_states")
    _, _, player = _play(short_bag, ReplayConfig(rate=10.0, topics=(js,), restamp=False))
    with open_bag(short_bag) as bag:
        start, end = bag.start_ns, bag.end_ns
    t_end = player.clock_ns()
    assert t_end == end
    import time

    time.sleep(0.1)  # 1 s of bag time at 10x: past the end, where the timeline would wrap
    assert player.clock_ns() == end
    _, _, looping = _play(short_bag, ReplayConfig(rate=10.0, loop=True, topics=(js,), restamp=False), limit=3)
    time.sleep(0.1)
    assert start <= looping.clock_ns() < end  # a looping replay's clock does go round
    _, _, counted = _play(short_bag, ReplayConfig(rate=10.0, loop=True, loops=2, topics=(js,), restamp=False))
    assert counted.loops_done == 2
    time.sleep(0.1)
    assert counted.clock_ns() == end  # after its last pass a counted loop's clock stays at the end too


def test_topic_selection_remap_and_start_offset(short_bag):
    js, cam = LAY.topic("joint_states"), LAY.topic("camera_raw", view="head")
    cfg = ReplayConfig(rate=10.0, topics=(js, cam), remap={cam: "/replayed/head"}, start_offset_s=0.2)
    out, _, player = _play(short_bag, cfg)
    assert {t for t, _ in out} == {js, "/replayed/head"}
    with open_bag(short_bag) as bag:
        t_cut = bag.start_ns + 200_000_000
        expect = [m for m in bag.messages([js, cam]) if m.log_time_ns >= t_cut]
    assert len(out) == len(expect) < 2 * round(0.5 * LAY.rate_hz)
    with pytest.raises(ReplayConfigError, match="past the bag's end"):
        Player(short_bag, ReplayConfig(start_offset_s=5.0), LAY.period_ns, lambda t, d: None)


def test_stop_publishes_nothing_more_even_when_the_next_message_is_already_due(short_bag):
    js = LAY.topic("joint_states")
    for limit in (1, 5, 17):  # at 1000x every following message is already due when stop() is called
        out, _, player = _play(short_bag, ReplayConfig(rate=1000.0, loop=True, topics=(js,)), limit=limit)
        assert len(out) == limit and player.stats.count == limit


POSE = "geometry_msgs/msg/PoseStamped"


def _pose_cdr(t_ns):
    T = TS.types
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                       orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
    return bytes(TS.serialize_cdr(T[POSE](header=ma.make_header(t_ns, "f", TS), pose=pose), POSE))


def _header_bag(path, payloads):
    """A bare MCAP with PoseStamped messages on /hdr (raw CDR payloads as given)."""
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start("ros2", "test")
        ch = w.register_channel("/hdr", "cdr", w.register_schema(
            POSE, "ros2msg", TS.generate_msgdef(POSE, ros_version=2)[0].encode()))
        for k, raw in enumerate(payloads):
            w.add_message(ch, k * 10**7, raw, k * 10**7)
        w.finish()
    return path


def test_a_message_too_short_for_its_header_is_named_counted_and_skipped(tmp_path):
    good = [_pose_cdr(k * 10**7) for k in range(4)]
    bag = _header_bag(tmp_path / "short.mcap", [good[0], good[1], b"\x00\x01\x00", good[3]])
    seen = []
    player = Player(bag, ReplayConfig(rate=100.0), LAY.period_ns, lambda t, d: None, on_bad_message=lambda t, e: seen.append(e))
    out = []
    player.publish = lambda t, d: out.append(d)
    player.run(lead_s=0.01)
    player.close()
    assert len(out) == 3 and player.bad_messages == {"/hdr": 1} and player.report()["bad_messages"] == {"/hdr": 1}
    assert len(seen) == 1 and isinstance(seen[0], ReplayMessageError)
    assert f"{bag}: /hdr message 2 (log time 20000000 ns): 3 bytes, too short for a Header" in str(seen[0])
    with pytest.raises(ReplayMessageError, match="where: 3 bytes"):
        read_stamp_ns(b"\x00\x01\x00", "where")
    with pytest.raises(ReplayMessageError, match="too short"):
        with_stamp_ns(b"", 5)


def test_a_looping_replay_keeps_its_statistics_bounded(short_bag):
    js = LAY.topic("joint_states")
    n_frames = round(0.5 * LAY.rate_hz)
    window = 20
    out = []
    player = Player(short_bag, ReplayConfig(rate=1000.0, loop=True, topics=(js,)), LAY.period_ns, lambda t, d: None,
                    stats_window=window)
    sizes = []

    def publish(topic, data):
        out.append(data)
        sizes.append(player.stored_items())
        if len(out) >= 12 * n_frames:
            player.stop()

    player.publish = publish
    stats = player.run(lead_s=0.01)
    player.close()
    assert player.loops_done >= 11 and stats.count == len(out) == 12 * n_frames
    bound = 2 * window + 1  # lateness and publish-call windows + one topic's count
    assert max(sizes) <= bound and sizes[-1] == bound, (max(sizes), bound)
    assert player.report()["count"] == 12 * n_frames  # lifetime count, not the window's
