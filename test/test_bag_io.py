"""Bag reading and writing: the demo bag, rclpy- and rosbags-serialized bags, sqlite3, bare .mcap, damage."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

import msg_adapters as ma
from dextacwam_ros.bagio import (
    BagCorruptError,
    BagFormatError,
    BagNotFoundError,
    BagWriteError,
    BagWriter,
    open_bag,
)
from dextacwam_ros.layout import load_layout

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "bags" / "demo"
TS = ma.default_typestore()
pytestmark = pytest.mark.timeout(60)


def test_demo_bag_topics_counts_order_and_metadata():
    lay = load_layout()
    with open_bag(DEMO) as bag:
        topics = bag.topics()
        n = int(bag.custom_data["n_frames"])
        assert bag.custom_data["task"] in ("handover", "wipe")
        assert topics[lay.topic("joint_states")].msgtype == "sensor_msgs/msg/JointState"
        for (_h, _f), t in lay.tactile_topics().items():
            assert topics[t].count == n, t
        assert {topics[t].count for t in topics} == {n}
        assert abs(bag.duration_ns / 1e9 - n / lay.rate_hz) < 0.1
        assert not bag.unknown_topics
        last = -1
        seen = 0
        for m in bag.messages():
            assert m.log_time_ns >= last
            last = m.log_time_ns
            seen += 1
        assert seen == bag.message_count == sum(t.count for t in topics.values())
        js_topic = lay.topic("joint_states")
        sel = list(bag.messages([js_topic]))
        assert len(sel) == n and {m.topic for m in sel} == {js_topic}
        q = ma.joint_state_to_vector(sel[0].decode(), lay.all_joint_names)
        assert q.shape == (len(lay.all_joint_names),) and np.all(np.isfinite(q))


def test_bare_mcap_file_reads_like_the_bag():
    mcap_file = next(DEMO.glob("*.mcap"))
    with open_bag(mcap_file) as bare, open_bag(DEMO) as bag:
        assert {k: v.count for k, v in bare.topics().items()} == {k: v.count for k, v in bag.topics().items()}
        assert bare.custom_data == bag.custom_data  # from the MCAP metadata record
        assert bare.duration_ns == bag.duration_ns


def test_rclpy_serialized_bag_reads_despite_fast_cdr_padding(tmp_path):
    """rclpy adds bytes after an empty trailing float64[]; plain rosbags refuses it."""
    names = ["j1", "j2", "j3"]
    with BagWriter(tmp_path / "rclpy_bag") as w:
        for k in range(5):
            js = ma.vector_to_joint_state(names, [0.1 * k, 0.2, 0.3], k * 1000)  # rclpy object, empty effort
            w.write("/joint_states", js, 10 + k * 1000)
            img = ma.array_to_image(np.full((4, 6, 3), k, np.uint8), "rgb8", k * 1000, "cam")
            w.write("/image", img, 11 + k * 1000)
    with open_bag(tmp_path / "rclpy_bag") as bag:
        msgs = list(bag.messages(["/joint_states"]))
        with pytest.raises(Exception, match="size mismatch"):
            TS.deserialize_cdr(msgs[0].rawdata, "sensor_msgs/msg/JointState")  # the quirk is present
        for k, m in enumerate(msgs):
            np.testing.assert_allclose(ma.joint_state_to_vector(m.decode(), names), [0.1 * k, 0.2, 0.3])
            assert ma.stamp_ns(m.to_rclpy()) == k * 1000
        assert bag.trailing_tolerated == len(msgs)
        imgs = [ma.image_to_array(m.decode()) for m in bag.messages(["/image"])]
        assert [int(i[0, 0, 0]) for i in imgs] == list(range(5))


def test_rosbags_written_mcap_and_sqlite3_bags_read(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    for plugin, per_message_zstd in ((StoragePlugin.MCAP, False), (StoragePlugin.SQLITE3, False), (StoragePlugin.MCAP, True)):
        path = tmp_path / f"rb_{plugin.name.lower()}_{per_message_zstd}"
        w = Writer(path, version=9, storage_plugin=plugin)
        if per_message_zstd:  # rosbag2 "message" compression: every payload is its own zstd frame
            w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
        with w:
            c_js = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=TS)
            c_ps = w.add_connection("/left_arm/ee_pose", "geometry_msgs/msg/PoseStamped", typestore=TS)
            for k in range(4):
                js = ma.vector_to_joint_state(["a", "b"], [k, -k], k, types=TS)
                w.write(c_js, 100 + k, TS.serialize_cdr(js, js.__msgtype__))
                T = np.eye(4)
                T[0, 3] = k
                ps = ma.matrix_to_pose_stamped(T, k, "base_link", TS)
                w.write(c_ps, 50 + k, TS.serialize_cdr(ps, ps.__msgtype__))
        with open_bag(path) as bag:
            assert (bag.info.get("compression_mode") or "") == ("message" if per_message_zstd else "")
            assert {t: (i.msgtype, i.count) for t, i in bag.topics().items()} == {
                "/joint_states": ("sensor_msgs/msg/JointState", 4),
                "/left_arm/ee_pose": ("geometry_msgs/msg/PoseStamped", 4),
            }
            order = [(m.topic, m.log_time_ns) for m in bag.messages()]
            assert [t for _, t in order] == sorted(t for _, t in order)
            poses = [ma.pose_to_matrix(m.decode())[0, 3] for m in bag.messages(["/left_arm/ee_pose"])]
            assert poses == [0.0, 1.0, 2.0, 3.0], plugin
            js = [m.to_rclpy() for m in bag.messages(["/joint_states"])]  # rosbags bytes -> rclpy
            assert list(js[3].position) == [3.0, -3.0]


def test_bag_writer_output_is_readable_by_rosbags(tmp_path):
    from rosbags.rosbag2 import Reader

    with BagWriter(tmp_path / "out", custom_data={"run": "x"}) as w:
        for k in range(3):
            w.write("/forces", ma.float_array_to_msg(np.ones((2, 3)) * k, ["a", "b"], types=TS), k)
            w.write("/raw", TS.serialize_cdr(ma.make_header(k, "f", TS), "std_msgs/msg/Header"), k, "std_msgs/msg/Header")
    with Reader(tmp_path / "out") as r:
        assert r.message_count == 6
        assert {c.topic: c.msgtype for c in r.connections} == {
            "/forces": "std_msgs/msg/Float32MultiArray", "/raw": "std_msgs/msg/Header"}
        assert r.ros_distro == "kilted"
        for c, _t, raw in r.messages():
            TS.deserialize_cdr(raw, c.msgtype)


def test_writer_errors(tmp_path):
    with BagWriter(tmp_path / "w") as w:
        with pytest.raises(BagWriteError, match="need msgtype"):
            w.write("/x", b"\x00\x01\x00\x00abcd", 0)
        with pytest.raises(BagWriteError, match="unknown message type 'my_pkg/msg/Nope'"):
            w.add_topic("/y", "my_pkg/msg/Nope")
        with pytest.raises(BagWriteError, match="not CDR"):
            w.write("/z", b"junk", 0, "std_msgs/msg/Header")
        with pytest.raises(BagWriteError, match="cannot serialize a dict"):
            w.write("/z", {"a": 1}, 0)
    with pytest.raises(BagWriteError, match="already exists"):
        BagWriter(tmp_path / "w")


def test_unknown_types_are_listed_and_skipped(tmp_path):
    path = tmp_path / "mixed.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start("ros2", "test")
        cid_json = w.register_channel("/gizmo", "json", w.register_schema("acme/msg/Gizmo", "jsonschema", b'{"type": "object"}'))
        hdr_def = TS.generate_msgdef("std_msgs/msg/Header", ros_version=2)[0].encode()
        cid_hdr = w.register_channel("/header", "cdr", w.register_schema("std_msgs/msg/Header", "ros2msg", hdr_def))
        cid_bad = w.register_channel("/blob", "cdr", w.register_schema("acme/msg/Blob", "ros2msg", b"uint8[ data\n"))  # does not parse
        cid_missing = w.register_channel(  # nested type not embedded
            "/outer", "cdr", w.register_schema("acme/msg/Outer", "ros2msg", b"acme/Missing inner\n"))
        for k in range(3):
            w.add_message(cid_json, k, b'{"x": 1}', k)
            w.add_message(cid_hdr, k, TS.serialize_cdr(ma.make_header(k, "f", TS), "std_msgs/msg/Header"), k)
            w.add_message(cid_bad, k, b"\x00\x01\x00\x00", k)
            w.add_message(cid_missing, k, b"\x00\x01\x00\x00", k)
        w.finish()
    with open_bag(path) as bag:
        assert set(bag.topics()) == {"/gizmo", "/header", "/blob", "/outer"}
        assert set(bag.unknown_topics) == {"/gizmo", "/blob", "/outer"}
        assert "json" in bag.unknown_topics["/gizmo"]
        got = [m.topic for m in bag.messages()]
        assert got == ["/header"] * 3
        assert bag.skipped == {"/gizmo": 3, "/blob": 3, "/outer": 3}


def _copy_demo_mcap(tmp_path: Path) -> Path:
    src = next(DEMO.glob("*.mcap"))
    dst = tmp_path / src.name
    shutil.copy(src, dst)
    return dst


@pytest.mark.parametrize("keep,data_intact", [(0.5, False), (0.999, True), (20, False)])
def test_truncated_mcap_names_file_and_offset(tmp_path, keep, data_intact):
    path = _copy_demo_mcap(tmp_path)
    with open_bag(path) as bag:
        total = bag.message_count  # of the intact file
    data = path.read_bytes()
    n = int(len(data) * keep) if keep < 1 else keep
    path.write_bytes(data[:n])
    with pytest.raises(BagCorruptError, match=rf"{path.name}: .*at byte offset \d+") as ei:
        open_bag(path)
    assert ei.value.offset is not None and 0 <= ei.value.offset <= n
    with open_bag(path, recover=True) as bag:  # reads up to the damage
        assert bag.defects and bag.defects[0].offset == ei.value.offset
        got = sum(1 for _ in bag.messages())
        assert got == bag.message_count
        assert (got == total) == data_intact  # cut in the summary only: every chunk is still there


def test_corrupted_chunk_is_reported_with_offset(tmp_path):
    path = _copy_demo_mcap(tmp_path)
    data = bytearray(path.read_bytes())
    with open_bag(path) as bag:
        off = bag.sources[0].chunk_indexes[1].chunk_start_offset  # second chunk
        first = [(m.topic, m.log_time_ns, m.rawdata) for m in bag.messages()]
    for i in range(off + 200, off + 260):
        data[i] ^= 0x5A
    path.write_bytes(bytes(data))
    with open_bag(path) as bag:
        with pytest.raises(BagCorruptError, match=rf"corrupted Chunk record .* at byte offset {off}"):
            for _ in bag.messages():
                pass
    with open_bag(path, recover=True) as bag:  # reads what is stored before the damaged chunk
        got = [(m.topic, m.log_time_ns, m.rawdata) for m in bag.messages()]
        assert 0 < len(got) < len(first) and [d.offset for d in bag.defects] == [off]
        assert got == first[:len(got)]


def test_not_a_bag_and_bad_metadata(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(BagCorruptError, match="junk.mcap: not an MCAP file .* at byte offset 0"):
        open_bag(junk)
    db = tmp_path / "junk.db3"
    db.write_bytes(b"SQLite format 3\x00" + bytes(2000))
    with pytest.raises(BagCorruptError, match="junk.db3: damaged or not an sqlite3 database"):
        open_bag(db)
    bagdir = tmp_path / "bag"
    bagdir.mkdir()
    (bagdir / "metadata.yaml").write_text("just: [a, list\n")
    with pytest.raises(BagFormatError, match="metadata.yaml: not a rosbag2 metadata file"):
        open_bag(bagdir)
    (bagdir / "metadata.yaml").write_text("rosbag2_bagfile_information: {relative_file_paths: [gone_0.mcap]}\n")
    with pytest.raises(BagNotFoundError, match="gone_0.mcap: storage file listed by the bag does not exist"):
        open_bag(bagdir)
    with pytest.raises(BagNotFoundError, match="no such bag"):
        open_bag(tmp_path / "nothing_here")
    with open_bag(DEMO) as bag, pytest.raises(BagFormatError, match=r"no topics \['/nope'\]"):
        next(bag.messages(["/nope"]))


def test_inspect_cli_checks_a_bag_against_the_stack_inputs(tmp_path, capsys):
    from dextacwam_ros.bagio.__main__ import main

    assert main([str(DEMO)]) == 0
    out = capsys.readouterr().out
    assert "MISSING" not in out and "58/58 layout joints present" in out
    with BagWriter(tmp_path / "partial") as w:
        w.write("/joint_states", ma.vector_to_joint_state(["elbow"], [0.1], 0, types=TS), 0)
    assert main([str(tmp_path / "partial")]) == 1
    out = capsys.readouterr().out
    assert "MISSING camera head" in out and "1 layout joints" not in out and "0/58 layout joints present" in out
    assert main([str(tmp_path / "nope")]) == 2


def test_messages_come_out_in_log_time_order_across_overlapping_chunks(tmp_path):
    times = list(np.random.default_rng(1).permutation(200) * 1000 + 5)
    with BagWriter(tmp_path / "shuffled", chunk_bytes=400) as w:  # many small chunks with overlapping time ranges
        for t in times:
            w.write("/h", ma.make_header(int(t), "f", TS), int(t))
    with open_bag(tmp_path / "shuffled") as bag:
        assert len(bag.sources[0].chunk_indexes) > 10
        got = [m.log_time_ns for m in bag.messages()]
        assert got == sorted(times)
        assert [ma.time_to_ns(m.decode().stamp) for m in bag.messages()] == got


def test_flushed_but_unclosed_bag_is_recoverable(tmp_path):
    w = BagWriter(tmp_path / "crash")
    for k in range(10):
        w.write("/h", ma.make_header(k, "f", TS), k)
    w.flush()  # e.g. a recorder that is killed after this point
    w.write("/h", ma.make_header(99, "f", TS), 99)  # still in memory: lost with the process
    mcap_file = tmp_path / "crash" / "crash_0.mcap"
    with pytest.raises(BagCorruptError, match="file ends without the MCAP footer"):
        open_bag(mcap_file)
    with open_bag(mcap_file, recover=True) as bag:
        assert [m.log_time_ns for m in bag.messages()] == list(range(10))
    w.close()
    with open_bag(tmp_path / "crash") as bag:
        assert bag.message_count == 11


@pytest.mark.parametrize("plugin", ["MCAP", "SQLITE3"])
def test_file_compressed_rosbags_bag_reads(tmp_path, plugin):
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as RosbagsWriter
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    path = tmp_path / f"zstd_{plugin.lower()}"
    w = RosbagsWriter(path, version=9, storage_plugin=StoragePlugin[plugin])
    w.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)  # the whole storage file is one zstd stream
    with w:
        c = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=TS)
        for k in range(6):
            w.write(c, 100 + k, TS.serialize_cdr(ma.vector_to_joint_state(["a"], [0.5 * k], k, types=TS), "sensor_msgs/msg/JointState"))
    stored = next(path.glob("*.zstd"))
    with open_bag(path) as bag:
        assert bag.info["compression_mode"] == "file"
        assert [s.path for s in bag.sources] == [stored]  # named as stored, read from a decompressed copy
        assert {t: (i.msgtype, i.count) for t, i in bag.topics().items()} == {"/joint_states": ("sensor_msgs/msg/JointState", 6)}
        assert [ma.joint_state_to_vector(m.decode(), ["a"])[0] for m in bag.messages()] == [0.5 * k for k in range(6)]
        tmp = bag._tmp.name
    assert not Path(tmp).exists()  # the decompressed copy goes with the reader
    data = stored.read_bytes()
    stored.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagCorruptError, match=rf"{stored.name}: zstd stream ends inside a frame .* at byte offset \d+"):
        open_bag(path)


def _bag_with_schema(path: Path, msgtype: str, schema: bytes, msgs: list[bytes]) -> None:
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start("ros2", "test")
        cid = w.register_channel("/t", "cdr", w.register_schema(msgtype, "ros2msg", schema))
        for k, data in enumerate(msgs):
            w.add_message(cid, k, data, k)
        w.finish()


def test_broken_embedded_definition_of_a_known_type_falls_back_to_the_installed_one(tmp_path):
    from dextacwam_ros.bagio import BagSchemaWarning

    js = [bytes(TS.serialize_cdr(ma.vector_to_joint_state(["a", "b"], [k, 2.0 * k], k, types=TS), "sensor_msgs/msg/JointState"))
          for k in range(4)]
    full = TS.generate_msgdef("sensor_msgs/msg/JointState", ros_version=2)[0]
    # does not parse / parses but lost its last fields (decodes 'name' only, then the bytes do not match)
    unparsable = full.replace("float64[] position", "float64[ position")
    truncated = full.replace("float64[] position\nfloat64[] velocity\nfloat64[] effort\n", "")
    assert truncated != full
    for label, schema in (("unparsable", unparsable), ("truncated", truncated)):
        path = tmp_path / f"{label}.mcap"
        _bag_with_schema(path, "sensor_msgs/msg/JointState", schema.encode(), js)
        with pytest.warns(BagSchemaWarning, match=rf"{path.name}: /t \(sensor_msgs/msg/JointState\)"), open_bag(path) as bag:
            assert not bag.unknown_topics
            got = [ma.joint_state_to_vector(m.decode(), ["a", "b"]).tolist() for m in bag.messages()]
            assert got == [[k, 2.0 * k] for k in range(4)]
            assert "/t" in bag.stats["schema_fallbacks"]
            assert bag.stats["fallback_decoded"] == ({"/t": 4} if label == "truncated" else {})
    path = tmp_path / "unknown.mcap"  # the same damage on a type the stack does not know stays an error
    _bag_with_schema(path, "acme/msg/Thing", b"float64[ x\n", js)
    with open_bag(path) as bag:
        assert "/t" in bag.unknown_topics and not list(bag.messages())


def test_a_recording_at_the_monitors_chunk_size_reaches_the_disk_as_it_goes(tmp_path):
    """The writer holds one chunk in memory: at monitor_node's record_chunk_bytes (1 MiB) the file grows while
    messages come, so a long recording's memory stays bounded and a crash loses at most one chunk."""
    from dextacwam_ros.core.errors import ParamError
    from dextacwam_ros.core.run_report import MonitorParams

    chunk = MonitorParams().record_chunk_bytes
    assert chunk == 1 << 20
    with pytest.raises(ParamError, match="record_chunk_bytes"):
        MonitorParams(record_chunk_bytes=100)
    w = BagWriter(tmp_path / "rec", chunk_bytes=chunk)
    rng = np.random.default_rng(0)
    sizes = []
    for i in range(3000):  # about 6 MB of incompressible messages (CDR header + random payload)
        raw = b"\x00\x01\x00\x00" + rng.integers(0, 256, 2000, dtype=np.uint8).tobytes()
        w.write("/x", raw, 1_000_000 * (i + 1), msgtype="std_msgs/msg/ByteMultiArray")
        if i % 500 == 499:
            sizes.append((w.path / w.file_name).stat().st_size)
    w.close()
    assert np.all(np.diff(sizes) > 0), sizes  # on disk during the recording, chunk by chunk
    assert sizes[-1] > 3 * chunk // 2
    with open_bag(tmp_path / "rec") as bag:
        assert bag.topics()["/x"].count == 3000
