"""Seeded bag fuzzer (ROS-free test tooling): damaged copies of real bags and the checks every reading path must pass.

    bases = make_bases(workdir)                  # small real bags (recorder, demo-derived, rosbags) + bags/demo
    for case in plan(bases, n=300, seed=0):      # deterministic for a seed
        result = run_case(case, bases, workdir)  # outcome of each path, seconds, peak traced memory

Damage: truncation at every record boundary and at random offsets, flipped bits, wrong record lengths,
huge declared sizes, corrupt chunk CRCs, chunk data that does not decompress, metadata.yaml that lies
about counts, files, types or compression, embedded schemas that do not parse, damaged sqlite3 and
zstd-compressed storage. Paths: open_bag (every message read and decoded), open_bag(recover=True)
(its messages must be a prefix of the undamaged read), the replay Player, and the dataset builder.
"""

from __future__ import annotations

import random
import shutil
import signal
import struct
import time
import warnings
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from mcap.opcode import Opcode
from mcap.writer import CompressionType, Writer

from dextacwam_ros.bagio.errors import BagCorruptError, BagError
from dextacwam_ros.bagio.reader import open_bag

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "bags" / "demo"
CASE_TIMEOUT_S = 30  # per path; a path still running then counts as a hang
Digest = tuple[str, int, int, int]  # (topic, log time, len, crc32) of one message


class _Hang(Exception):
    pass


@dataclass
class Base:
    """An undamaged bag, its MCAP record layout and its messages (as digests)."""

    name: str
    path: Path  # what open_bag gets: a rosbag2 directory or a bare file
    storage: Path  # the storage file the byte-level damage goes into
    messages: list[Digest]
    records: list[tuple[int, int, int]] = field(default_factory=list)  # (offset, opcode, length) of top-level MCAP records
    dataset: bool = False  # also run through the dataset builder
    replay: bool = True
    unchecked: bool = False  # storage without checksums over message bytes: a flipped bit there reads as data


@dataclass(frozen=True)
class Case:
    base: str
    kind: str
    args: tuple[Any, ...]

    @property
    def name(self) -> str:
        return f"{self.base}:{self.kind}:{','.join(str(a) for a in self.args)}"


# -- bases ----------------------------------------------------------------------------------------
def digests(path: Path) -> list[Digest]:
    with open_bag(path) as bag:
        return [(m.topic, m.log_time_ns, len(m.rawdata), zlib.crc32(m.rawdata)) for m in bag.messages()]


def mcap_records(path: Path) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of every top-level record of an intact MCAP file."""
    out = []
    with open(path, "rb") as f:
        f.seek(8)
        while True:
            head = f.read(9)
            if len(head) < 9:
                break
            op, n = struct.unpack("<BQ", head)
            out.append((f.tell() - 9, op, n))
            f.seek(n, 1)
            if op == Opcode.FOOTER:
                break
    return out


def tiny_layout() -> Any:
    """The stack's layout with 6-step chunks, so a 0.4 s recording holds a training window."""
    from dextacwam_ros.layout import layout_from_dict, params_dir

    d = yaml.safe_load((params_dir() / "layout.yaml").read_text(encoding="utf-8"))
    d["chunk_len"] = 6
    return layout_from_dict(d)


def make_bases(workdir: Path, demo: bool = True) -> dict[str, Base]:
    """Write the base bags under workdir (recorder, demo-derived, rosbags-written) and describe them."""
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as RosbagsWriter
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    from dextacwam_ros.bagio.typestore import default_typestore
    from dextacwam_ros.bagio.writer import BagWriter
    from dextacwam_ros.recorder import make_test_bag

    workdir.mkdir(parents=True, exist_ok=True)
    bases: dict[str, Base] = {}
    tiny = workdir / "tiny"
    make_test_bag(tiny, duration_s=0.4, camera_hw=(24, 32), overwrite=True)
    bases["tiny"] = Base("tiny", tiny, next(tiny.glob("*.mcap")), digests(tiny), dataset=True)
    # small messages of the demo recording in many small chunks: many record boundaries
    small = workdir / "demo_small"
    with open_bag(DEMO) as bag, BagWriter(small, custom_data=bag.custom_data, overwrite=True, chunk_bytes=2048) as w:
        keep = [t for t, i in bag.topics().items() if not i.msgtype.endswith("Image")]
        for k, m in enumerate(bag.messages(keep)):
            if k >= 240:
                break
            w.write(m.topic, m.rawdata, m.log_time_ns, m.msgtype)
    bases["demo_small"] = Base("demo_small", small, next(small.glob("*.mcap")), digests(small))
    # lz4 chunks, bare file
    lz4_file = workdir / "lz4.mcap"
    with open_bag(small) as bag, open(lz4_file, "wb") as fh:
        w = Writer(fh, chunk_size=4096, compression=CompressionType.LZ4)
        w.start("ros2", "fuzz")
        ts, ids = default_typestore(), {}
        for m in bag.messages():
            if m.topic not in ids:
                sid = w.register_schema(m.msgtype, "ros2msg", ts.generate_msgdef(m.msgtype, ros_version=2)[0].encode())
                ids[m.topic] = w.register_channel(m.topic, "cdr", sid)
            w.add_message(ids[m.topic], m.log_time_ns, m.rawdata, m.log_time_ns)
        w.finish()
    bases["lz4"] = Base("lz4", lz4_file, lz4_file, digests(lz4_file))
    # rosbags-written sqlite3 and file-compressed MCAP bags of the same messages
    for name, plugin, compress in (("db3", StoragePlugin.SQLITE3, False), ("zstd_file", StoragePlugin.MCAP, True)):
        path = workdir / name
        if path.exists():
            shutil.rmtree(path)
        rw = RosbagsWriter(path, version=9, storage_plugin=plugin)
        if compress:
            rw.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
        with open_bag(small) as bag, rw:
            conns = {t: rw.add_connection(t, i.msgtype, typestore=default_typestore()) for t, i in bag.topics().items()}
            for m in bag.messages():
                rw.write(conns[m.topic], m.log_time_ns, m.rawdata)
        storage = next(p for p in path.iterdir() if p.name != "metadata.yaml")
        bases[name] = Base(name, path, storage, digests(path), unchecked=True)  # sqlite3; rosbags writes no chunk CRCs
    if demo:
        bases["demo"] = Base("demo", DEMO, next(DEMO.glob("*.mcap")), digests(DEMO), replay=False)
    for b in bases.values():
        if b.storage.suffix == ".mcap":
            b.records = mcap_records(b.storage)
    return bases


# -- the plan -------------------------------------------------------------------------------------
WEIGHTS = {"truncate": 4, "flip": 6, "record_length": 3, "chunk_size": 3, "chunk_crc": 1, "chunk_data": 2, "chunk_data_nocrc": 1,
           "u32_huge": 2, "meta_count": 1, "meta_files": 1, "meta_type": 1, "meta_compression": 1, "meta_yaml": 1,
           "schema": 2}


def plan(bases: dict[str, Base], n: int, seed: int = 0) -> list[Case]:
    """n cases: truncation at every record boundary of the small MCAP bases (at most n / 2 of them, spread over
    the files), then seeded random damage."""
    rng = random.Random(seed)
    cases = [Case(b.name, "truncate_at", (off,)) for b in bases.values() if b.name in ("tiny", "demo_small")
             for off, _, _ in b.records]
    if n // 2 < len(cases):
        cases = [cases[i * len(cases) // (n // 2)] for i in range(n // 2)]
    names = [b for b in bases if b != "demo"]
    while len(cases) < n:
        base = bases[rng.choice(names)] if "demo" not in bases or rng.random() > 0.03 else bases["demo"]
        kinds = [k for k in WEIGHTS if _applies(k, base)]
        kind = rng.choices(kinds, [WEIGHTS[k] for k in kinds])[0]
        cases.append(Case(base.name, kind, (rng.getrandbits(32),)))
    return cases


def _applies(kind: str, base: Base) -> bool:
    if kind.startswith("meta_"):
        return base.path.is_dir() and base.name != "demo"
    if kind == "schema":
        return base.storage.suffix == ".mcap" and base.name != "demo"
    if kind in ("chunk_size", "chunk_crc", "chunk_data", "chunk_data_nocrc", "record_length", "u32_huge"):
        return base.storage.suffix == ".mcap"
    return True


# -- damage ---------------------------------------------------------------------------------------
def apply(case: Case, base: Base, out: Path) -> Path:
    """Write the damaged copy of the base under `out`; returns the path to open."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    target = out / base.path.name
    if base.path.is_dir():
        shutil.copytree(base.path, target)
        storage = target / base.storage.name
    else:
        shutil.copy(base.path, target)
        storage = target
    rng = random.Random(case.args[-1])
    if case.kind == "truncate_at":
        with open(storage, "r+b") as f:
            f.truncate(case.args[0])
    elif case.kind.startswith("meta_"):
        _damage_metadata(case.kind, target / "metadata.yaml", rng)
    elif case.kind == "schema":
        _damage_schema(storage, rng)
    else:
        data = bytearray(storage.read_bytes())
        _damage_bytes(case.kind, data, base.records, rng)
        storage.write_bytes(bytes(data))
    return target


def _damage_bytes(kind: str, data: bytearray, records: list[tuple[int, int, int]], rng: random.Random) -> None:
    chunks = [r for r in records if r[1] == Opcode.CHUNK]
    if kind == "truncate":
        del data[rng.randrange(len(data)):]
    elif kind == "flip":
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(data))
            data[i] ^= 1 << rng.randrange(8)
    elif kind == "record_length":
        off, _, n = rng.choice(records)
        new = rng.choice([0, 1, n - 1, n + 1, n + rng.randint(2, 4096), 2**63, 2**64 - 1, len(data), rng.getrandbits(64)])
        struct.pack_into("<Q", data, off + 1, new % 2**64)
    elif kind == "chunk_size":  # the chunk's uncompressed size, compression-name length or records length
        # Chunk record: opcode, length, start, end, uncompressed size @25, crc @33, name length @37, name, records length
        off = rng.choice(chunks)[0]
        records_len_at = 41 + struct.unpack_from("<I", data, off + 37)[0]
        at, size = rng.choice([(25, 8), (37, 4), (records_len_at, 8)])
        value = rng.choice([2**(8 * size) - 1, 2**(8 * size - 1), 2**31, 2**30, rng.getrandbits(8 * size)])
        if at == 25 and rng.random() < 0.5:  # off by a little
            value = struct.unpack_from("<Q", data, off + 25)[0] + rng.choice([-1, 1, 4096])
        struct.pack_into("<Q" if size == 8 else "<I", data, off + at, value % 2**(8 * size))
    elif kind == "chunk_crc":
        off = rng.choice(chunks)[0]
        crc = struct.unpack_from("<I", data, off + 33)[0]
        struct.pack_into("<I", data, off + 33, crc ^ (rng.getrandbits(32) | 1))
    elif kind in ("chunk_data", "chunk_data_nocrc"):  # compressed bytes that do not decompress (or, without CRC, may)
        off, _, n = rng.choice(chunks)
        clen = struct.unpack_from("<I", data, off + 37)[0]
        start = off + 49 + clen
        end = off + 9 + n
        a = rng.randrange(start, end)
        for i in range(a, min(end, a + rng.randint(1, 64))):
            data[i] = rng.getrandbits(8)
        if kind == "chunk_data_nocrc":  # CRC 0 means "not computed": garbage that decompresses reads as data
            struct.pack_into("<I", data, off + 33, 0)
    elif kind == "u32_huge":  # a huge string/array length prefix inside a record
        off, _, n = rng.choice([r for r in records if r[2] >= 4] or records)
        i = off + 9 + rng.randrange(max(1, n - 3))
        struct.pack_into("<I", data, min(i, len(data) - 4), rng.choice([2**32 - 1, 2**31, 2**24 + rng.randrange(2**24)]))


def _damage_metadata(kind: str, path: Path, rng: random.Random) -> None:
    text = path.read_text(encoding="utf-8")
    if kind == "meta_yaml":
        b = bytearray(text.encode())
        if rng.random() < 0.5:
            del b[rng.randrange(len(b)):]
        else:
            for _ in range(rng.randint(1, 6)):
                b[rng.randrange(len(b))] = rng.choice(b"{}[]:,'\"\t\n-&*!|>%@`\x00\xff")
        path.write_bytes(bytes(b))
        return
    doc = yaml.safe_load(text)
    info = doc["rosbag2_bagfile_information"]
    topics = info["topics_with_message_count"]
    if kind == "meta_count":
        t = rng.choice(topics)
        t["message_count"] = rng.choice([0, -1, t["message_count"] + 1, 10**12, "many"])
        info["message_count"] = rng.choice([0, info["message_count"] * 3, -5])
    elif kind == "meta_files":
        files = info["relative_file_paths"]
        info["relative_file_paths"] = rng.choice([
            files + ["missing_1.mcap"], files * 2, ["../" + files[0]], [], "not a list", [files[0] + ".mcap"],
            [f.replace(".mcap", ".db3") if ".mcap" in f else f.replace(".db3", ".mcap") for f in files], None,
        ])
    elif kind == "meta_type":
        t = rng.choice(topics)
        t["topic_metadata"]["type"] = rng.choice(["std_msgs/msg/Header", "acme/msg/Nope", "", 7])
        if rng.random() < 0.3:
            topics.append({"topic_metadata": {"name": "/ghost", "type": "std_msgs/msg/Header"}, "message_count": 3})
    elif kind == "meta_compression":
        info["compression_mode"], info["compression_format"] = rng.choice(
            [("file", "zstd"), ("message", "zstd"), ("message", "lz4"), ("file", ""), ("", "zstd"), ("none", "")])
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")


def _damage_schema(path: Path, rng: random.Random) -> None:
    """Rewrite the MCAP file with one topic's embedded schema damaged (truncated, garbled, emptied or renamed)."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        r = make_reader(fh)
        s = r.get_summary()
        assert s is not None
        victim = rng.choice(sorted(s.schemas))
        schemas = {}
        for sid, sc in s.schemas.items():
            text = sc.data
            name = sc.name
            if sid == victim:
                how = rng.choice(["truncate", "garble", "empty", "rename", "nested"])
                if how == "truncate":
                    text = text[: rng.randrange(len(text))]
                elif how == "garble":
                    b = bytearray(text)
                    for _ in range(rng.randint(1, 5)):
                        b[rng.randrange(len(b))] = rng.choice(b"[]<>=# \n\x00\xff")
                    text = bytes(b)
                elif how == "empty":
                    text = b""
                elif how == "rename":
                    name = rng.choice(["acme/msg/Unknown", "sensor_msgs/msg/Imagee", ""])
                else:
                    text = text.split(b"\n====")[0]  # the nested definitions gone
            schemas[sid] = (name, sc.encoding, text)
        channels = dict(s.channels)
        rows = [(m.channel_id, m.log_time, m.data, m.publish_time) for _, _, m in r.iter_messages(log_time_order=False)]
        metadata = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=4096)
        w.start("ros2", "fuzz")
        sid_map = {sid: w.register_schema(*schemas[sid]) for sid in sorted(schemas)}
        cid_map = {cid: w.register_channel(c.topic, c.message_encoding, sid_map.get(c.schema_id, 0), dict(c.metadata))
                   for cid, c in sorted(channels.items())}
        for cid, t, data, pt in rows:
            w.add_message(cid_map[cid], t, data, pt)
        for name, meta in metadata:
            w.add_metadata(name, meta)
        w.finish()


# -- running --------------------------------------------------------------------------------------
@dataclass
class Result:
    case: Case
    outcomes: dict[str, str]  # path -> "ok" / error class name / "uncaught:<class>" / "hang" / "bad:<why>"
    seconds: float
    problems: list[str]


def _timed(fn: Callable[[], Any], timeout_s: int) -> Any:
    def on_alarm(signum: int, frame: Any) -> None:
        raise _Hang()

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(timeout_s)
    try:
        return fn()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _read(path: Path, recover: bool) -> tuple[list[Digest], Any]:
    from dextacwam_ros.bagio.errors import BagDecodeError

    with open_bag(path, recover=recover) as bag:
        out = []
        for m in bag.messages():
            out.append((m.topic, m.log_time_ns, len(m.rawdata), zlib.crc32(m.rawdata)))
            try:
                m.decode()
            except BagDecodeError as exc:
                if str(bag.path) not in str(exc):
                    raise AssertionError(f"decode error does not name the file: {exc}") from exc
        return out, {**bag.stats, "unknown_topics": set(bag.unknown_topics)}


def _replay(path: Path) -> int:
    from dextacwam_ros.replay import Player, ReplayConfig

    n = [0]
    player = Player(path, ReplayConfig(rate=1000.0), 33_333_333, lambda t, d: n.__setitem__(0, n[0] + 1), prefetch=500)
    try:
        player.run(lead_s=0.0)
    finally:
        player.close()
    return n[0]


def _dataset(path: Path, out: Path) -> None:
    from dextacwam_ros.dataset import BuildParams, build_dataset
    from dextacwam_ros.dataset.config import WindowSpec

    params = BuildParams(image_hw=(24, 32), flow=False, val_fraction=0.0,
                         window=WindowSpec(memory_frames=1, video_chunk_frames=3, chunk_len=6))
    build_dataset([path], out, params, layout=tiny_layout(), overwrite=True, progress=False)




def run_case(case: Case, bases: dict[str, Base], workdir: Path, dataset: bool = True,
             timeout_s: int = CASE_TIMEOUT_S) -> Result:
    """Damage a copy of the base, run it through every path; problems lists each violated rule."""
    from dextacwam_ros.dataset.errors import DatasetError
    from dextacwam_ros.replay.errors import ReplayError

    base = bases[case.base]
    target = apply(case, base, workdir / "case")
    outcomes: dict[str, str] = {}
    problems: list[str] = []
    normal: list[Digest] | None = None
    paths: list[tuple[str, Callable[[], Any], tuple[type[BaseException], ...]]] = [
        ("open", lambda: _read(target, False), (BagError,)),
        ("recover", lambda: _read(target, True), (BagError,)),
    ]
    if base.replay:
        paths.append(("replay", lambda: _replay(target), (BagError, ReplayError)))
    if dataset and base.dataset:
        paths.append(("dataset", lambda: _dataset(target, workdir / "case_ds"), (DatasetError,)))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # BagSchemaWarning is expected here; the readers' stats say the same
        for name, fn, allowed in paths:
            try:
                res = _timed(fn, timeout_s)
                outcomes[name] = "ok"
                if name == "open":
                    normal = res[0]
                if name == "recover":
                    got, stats = res
                    want = [d for d in base.messages if d[0] not in stats["unknown_topics"]]
                    unchecked = case.kind == "chunk_data_nocrc" or (base.unchecked and case.kind == "flip")
                    if got != want[: len(got)] and not unchecked:
                        problems.append(f"recover: {len(got)} messages are not a prefix of the undamaged read")
                    if normal is not None and got != normal:
                        problems.append("recover: differs from the successful normal read")
            except _Hang:
                outcomes[name] = "hang"
                problems.append(f"{name}: no result in {timeout_s} s")
            except allowed as exc:
                outcomes[name] = type(exc).__name__
                if str(target) not in str(exc):
                    problems.append(f"{name}: {type(exc).__name__} does not name the file: {exc}")
                if "MemoryError" in str(exc):  # reported as damage, but an allocation hit the memory cap first
                    problems.append(f"{name}: unbounded allocation: {str(exc)[:300]}")
                cause = exc if isinstance(exc, BagCorruptError) else exc.__cause__
                if isinstance(cause, BagCorruptError) and cause.offset is None and Path(cause.path).suffix != ".db3":
                    problems.append(f"{name}: BagCorruptError without a byte offset: {cause}")
            except Exception as exc:  # noqa: BLE001 - the point: anything else (MemoryError included) is a finding
                outcomes[name] = f"uncaught:{type(exc).__name__}"
                problems.append(f"{name}: uncaught {type(exc).__name__}: {str(exc)[:300]}")
    return Result(case, outcomes, time.perf_counter() - t0, problems)


@contextmanager
def memory_cap(headroom_bytes: int = 1 << 30) -> Iterator[int]:
    """Cap this process's address space at its present size + headroom: an unbounded allocation fails (MemoryError)."""
    import resource

    used = int(Path("/proc/self/statm").read_text().split()[0]) * resource.getpagesize()
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = used + headroom_bytes if hard == resource.RLIM_INFINITY else min(hard, used + headroom_bytes)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield cap
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def run_all(bases: dict[str, Base], cases: list[Case], workdir: Path, dataset_every: int = 1) -> Iterator[Result]:
    """Every case in order; the dataset builder runs on every `dataset_every`-th case of a dataset base."""
    for i, c in enumerate(cases):
        yield run_case(c, bases, workdir, dataset=i % dataset_every == 0)
