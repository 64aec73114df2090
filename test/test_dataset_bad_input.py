"""dextacwam-dataset on damaged recorder bags: alignment counts, gaps (refuse / split), and one error per bad input.

Every damaged bag is a real rosbag2 bag: the recorder's bag read and rewritten through dextacwam_ros.bagio with
messages dropped, repeated, reordered or altered.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import msg_adapters as ma
from dextacwam_ros.bagio import BagMessage, BagWriter, open_bag
from dextacwam_ros.dataset import (
    BagInputError,
    BuildParams,
    DatasetStore,
    EpisodeTooShortError,
    ImageSizeError,
    JointNameError,
    MissingStreamError,
    NonFiniteError,
    StreamGapError,
    build_dataset,
)
from dextacwam_ros.dataset.__main__ import main as cli_main
from dextacwam_ros.dataset.errors import BadMessageError, DatasetError, format_stamp
from dextacwam_ros.layout import load_layout
from dextacwam_ros.recorder import make_test_bag
from dextacwam_ros.replay.stamps import read_stamp_ns

LAY = load_layout()
N = 120  # 4 s at 30 Hz
FAST = BuildParams(image_hw=(24, 32), cameras=("head",), flow=False)
JS = LAY.topic("joint_states")
HEAD = LAY.topic("camera_raw", view="head")
pytestmark = pytest.mark.timeout(180)

Edit = Callable[[BagMessage, int], "list[tuple[str, Any, int]] | None"]


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> tuple[Path, int]:
    """A 4 s handover bag and its first header stamp."""
    path = tmp_path_factory.mktemp("bad") / "base"
    make_test_bag(path, duration_s=N / LAY.rate_hz, seed=11, camera_hw=(32, 48))
    with open_bag(path) as b:
        t0 = ma.stamp_ns(next(b.messages([JS])).decode())
    return path, t0


def rewrite(src: Path, dst: Path, edit: Edit) -> Path:
    """Copy a bag message by message; edit(msg, frame) returns None (keep) or the (topic, payload, log_ns) to write."""
    with open_bag(src) as r, BagWriter(dst, custom_data=r.custom_data) as w:
        t0 = None
        for m in r.messages():
            stamp = read_stamp_ns(m.rawdata)
            t0 = stamp if t0 is None else t0
            frame = round((stamp - t0) / LAY.period_ns)
            out = edit(m, frame)
            for topic, payload, log_ns in [(m.topic, m.rawdata, m.log_time_ns)] if out is None else out:
                w.write(topic, payload, log_ns, msgtype=m.msgtype if isinstance(payload, bytes) else None)
    return dst


def altered(m: BagMessage, change: Callable[[Any], None]) -> list[tuple[str, Any, int]]:
    msg = copy.deepcopy(m.decode())
    change(msg)
    return [(m.topic, msg, m.log_time_ns)]


def stamp_of(t0: int, frame: int) -> int:
    return t0 + frame * LAY.period_ns


def test_alignment_counts_duplicates_out_of_order_dropped_and_late_start(base, tmp_path):
    src, t0 = base
    ee = LAY.topic("ee_pose", hand="left")
    wrench = LAY.topic("fingertip_wrench", hand="right", finger="pinky")
    held: dict[int, BagMessage] = {}

    def edit(m: BagMessage, k: int):
        if m.topic == JS and k in (10, 20):  # duplicates: the same message logged twice
            return [(m.topic, m.rawdata, m.log_time_ns), (m.topic, m.rawdata, m.log_time_ns + 1000)]
        if m.topic == ee and k == 30:  # out of order: frame 30 arrives after frame 31
            held[30] = m
            return []
        if m.topic == ee and k == 31:
            return [(m.topic, m.rawdata, m.log_time_ns), (ee, held[30].rawdata, m.log_time_ns + 1000)]
        if m.topic == HEAD and k in (40, 41, 50):  # dropped (runs of 2 and 1 <= max_gap_frames 3)
            return []
        if m.topic == wrench and k < 2:  # this stream starts 2 frames late: the clock starts there
            return []
        return None

    bag = rewrite(src, tmp_path / "counts", edit)
    out = build_dataset([bag], tmp_path / "ds", FAST, progress=False)
    ep = DatasetStore(out).episode(0)
    topics = ep.entry["topics"]
    assert ep.n_frames == N - 2 and ep["stamp_ns"][0] == stamp_of(t0, 2)
    assert {k: topics[JS][k] for k in ("messages", "duplicate", "out_of_order", "dropped", "unused")} == {
        "messages": N + 2,
        "duplicate": 2,
        "out_of_order": 0,
        "dropped": 0,
        "unused": 2,
    }
    assert {k: topics[ee][k] for k in ("messages", "duplicate", "out_of_order", "dropped")} == {
        "messages": N,
        "duplicate": 0,
        "out_of_order": 1,
        "dropped": 0,
    }
    assert {k: topics[HEAD][k] for k in ("messages", "duplicate", "out_of_order", "dropped", "longest_gap_frames")} == {
        "messages": N - 3,
        "duplicate": 0,
        "out_of_order": 0,
        "dropped": 3,
        "longest_gap_frames": 2,
    }
    assert topics[wrench]["unused"] == 0 and topics[wrench]["messages"] == N - 2
    assert ep.entry["counts"] == {"dropped": 3, "duplicate": 2, "out_of_order": 1, "unused": 2 + 2 * (len(topics) - 2)}
    col = ep.entry["streams"].index("camera/head")
    filled = ep["filled"][:, col]
    assert np.flatnonzero(filled).tolist() == [38, 39, 48]  # frames 40, 41, 50 of the bag (clock starts at frame 2)
    assert ep["filled"][:].sum() == 3
    # a dropped frame holds the stream's previous message; the out-of-order pose is used at its own stamp
    cam = ep["camera.head"]
    np.testing.assert_array_equal(cam[38], cam[37])
    np.testing.assert_array_equal(cam[39], cam[37])
    assert ep["source_stamp_ns"][38, col] == stamp_of(t0, 39)
    ref = DatasetStore(build_dataset([src], tmp_path / "ref", FAST, progress=False)).episode(0)
    np.testing.assert_array_equal(ep.state(slice(None)), ref.state(slice(2, None)))


def test_gap_is_refused_naming_topic_and_stamp_or_split(base, tmp_path):
    src, t0 = base
    topic = LAY.topic("fingertip_wrench", hand="right", finger="ring")
    bag = rewrite(src, tmp_path / "gap", lambda m, k: [] if m.topic == topic and 58 <= k < 64 else None)
    with pytest.raises(StreamGapError) as ei:
        build_dataset([bag], tmp_path / "ds", FAST, progress=False)
    e = ei.value
    assert e.topic == topic and e.stamp_ns == stamp_of(t0, 58) and e.bag == str(bag)
    assert topic in str(e) and format_stamp(stamp_of(t0, 58)) in str(e) and "6 consecutive frames" in str(e)
    assert not (tmp_path / "ds").exists() and not (tmp_path / "ds.partial").exists()
    # --split-on-gap: two episodes (58 and 56 frames), both from this bag, on the same side of the split
    split = BuildParams(image_hw=(24, 32), cameras=("head",), flow=False, split_on_gap=True)
    st = DatasetStore(build_dataset([bag], tmp_path / "split", split, progress=False))
    assert [e.n_frames for e in st.episodes] == [58, 56]
    assert st.episode(1)["stamp_ns"][0] == stamp_of(t0, 64)
    assert [e.entry["segment"]["index"] for e in st.episodes] == [0, 1] and {e.split for e in st.episodes} == {"train"}
    # a segment shorter than one window is left out and recorded, never silently
    short = rewrite(src, tmp_path / "gap_early", lambda m, k: [] if m.topic == topic and 8 <= k < 14 else None)
    st2 = DatasetStore(build_dataset([short], tmp_path / "split2", split, progress=False))
    assert [e.n_frames for e in st2.episodes] == [N - 14]
    (skip,) = st2.manifest["skipped"]
    assert skip["frames"] == 8 and skip["first_stamp_ns"] == t0 and "shorter than one training window" in skip["reason"]


def test_missing_stream_names_the_topic(base, tmp_path):
    src, _ = base
    topic = LAY.topic("hand_command_recorded")
    bag = rewrite(src, tmp_path / "nohand", lambda m, k: [] if m.topic == topic else None)
    with pytest.raises(MissingStreamError) as ei:
        build_dataset([bag], tmp_path / "ds", FAST, progress=False)
    assert ei.value.topic == topic and str(bag) in str(ei.value) and "hand_command" in str(ei.value)


def test_joint_names_that_do_not_match_the_layout(base, tmp_path):
    src, t0 = base

    def rename(msg: Any) -> None:
        msg.name = ["r_hand_j7" if n == "right_hand_joint_7" else n for n in msg.name]

    bag = rewrite(src, tmp_path / "names", lambda m, k: altered(m, rename) if m.topic == JS and k >= 33 else None)
    with pytest.raises(JointNameError) as ei:
        build_dataset([bag], tmp_path / "ds", FAST, progress=False)
    e = ei.value
    assert e.topic == JS and e.stamp_ns == stamp_of(t0, 33) and "right_hand_joint_7" in str(e)


@pytest.mark.parametrize(
    "topic, frame, field",
    [
        (JS, 20, "state"),
        (LAY.topic("ee_pose", hand="right"), 44, "state"),
        (LAY.topic("ee_command", hand="left"), 25, "action"),
        (LAY.topic("hand_command_recorded"), 70, "action"),
        (LAY.topic("fingertip_wrench", hand="left", finger="index"), 90, "action"),
    ],
)
def test_nan_or_inf_in_state_or_actions(base, tmp_path, topic, frame, field):
    src, t0 = base

    def poison(msg: Any) -> None:
        if hasattr(msg, "position") and not hasattr(msg, "pose"):
            pos = np.array(msg.position)
            pos[3] = np.nan
            msg.position = pos
        elif hasattr(msg, "pose"):
            msg.pose.position.x = float("inf")
        else:
            msg.wrench.force.z = float("nan")

    bag = rewrite(src, tmp_path / "nan", lambda m, k: altered(m, poison) if m.topic == topic and k == frame else None)
    with pytest.raises(NonFiniteError) as ei:
        build_dataset([bag], tmp_path / "ds", FAST, progress=False)
    assert ei.value.topic == topic and ei.value.stamp_ns == stamp_of(t0, frame), field
    assert "non-finite" in str(ei.value)


def test_episode_shorter_than_one_window(base, tmp_path):
    src, t0 = base
    bag = rewrite(src, tmp_path / "short", lambda m, k: [] if k >= 50 else None)
    with pytest.raises(EpisodeTooShortError) as ei:
        build_dataset([bag], tmp_path / "ds", FAST, progress=False)
    assert "50 frames" in str(ei.value) and "needs 55" in str(ei.value) and ei.value.stamp_ns == t0


def test_image_size_change_within_a_stream(base, tmp_path):
    src, t0 = base

    def resize(m: BagMessage, k: int):
        if m.topic == HEAD and k == 30:
            img = np.zeros((40, 56, 3), dtype=np.uint8)
            return [
                (
                    m.topic,
                    ma.array_to_image(img, "rgb8", stamp_of(t0, k), "head", types=ma.default_typestore()),
                    m.log_time_ns,
                )
            ]
        return None

    bag = rewrite(src, tmp_path / "size", resize)
    with pytest.raises(ImageSizeError) as ei:
        build_dataset([bag], tmp_path / "ds", FAST, progress=False)
    assert ei.value.topic == HEAD and ei.value.stamp_ns == stamp_of(t0, 30) and "56x40" in str(ei.value)


def test_bad_quaternion_and_unreadable_bag(base, tmp_path):
    src, t0 = base
    topic = LAY.topic("ee_command", hand="right")

    def scale(msg: Any) -> None:  # quaternion norm 3
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = 3 * o.x, 3 * o.y, 3 * o.z, 3 * o.w

    bag = rewrite(src, tmp_path / "quat", lambda m, k: altered(m, scale) if m.topic == topic and k == 5 else None)
    with pytest.raises(BadMessageError) as ei:
        build_dataset([bag], tmp_path / "ds", FAST, progress=False)
    assert ei.value.topic == topic and ei.value.stamp_ns == stamp_of(t0, 5) and "quaternion" in str(ei.value)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    with pytest.raises(BagInputError, match="junk.mcap"):
        build_dataset([junk], tmp_path / "ds2", FAST, progress=False)


def test_skip_bad_records_the_bag_and_the_cli_reports_errors(base, tmp_path, capsys):
    src, _ = base
    topic = LAY.topic("hand_command_recorded")
    bad = rewrite(src, tmp_path / "nohand", lambda m, k: [] if m.topic == topic else None)
    st = DatasetStore(build_dataset([src, bad], tmp_path / "ds", FAST, skip_bad=True, progress=False))
    assert len(st) == 1 and st.episode(0).entry["bag"]["path"] == str(src)
    (rec,) = st.manifest["skipped"]
    assert rec["bag"] == str(bad) and rec["error"] == "MissingStreamError" and topic in rec["message"]
    assert cli_main(["build", str(bad), "-o", str(tmp_path / "cli"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "MissingStream" not in err and topic in err and str(bad) in err
    assert issubclass(MissingStreamError, DatasetError) and issubclass(BagInputError, DatasetError)
