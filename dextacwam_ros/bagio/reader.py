"""open_bag(): rosbag2 directories (MCAP or sqlite3 storage, split files) and bare .mcap/.db3 files."""

from __future__ import annotations

import heapq
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Protocol

import yaml

from dextacwam_ros.bagio.errors import BagCorruptError, BagDecodeError, BagFormatError, BagNotFoundError
from dextacwam_ros.bagio.mcap_source import McapSource
from dextacwam_ros.bagio.records import BagMessage, TopicInfo
from dextacwam_ros.bagio.sqlite_source import Sqlite3Source
from dextacwam_ros.bagio.typestore import default_typestore, deserialize, types_from_schema


class Source(Protocol):
    """One storage file."""

    path: Path
    start_ns: int
    end_ns: int
    metadata: dict[str, dict[str, str]]
    defect: BagCorruptError | None

    def topics(self) -> dict[str, TopicInfo]: ...

    def iter_raw(self, topics: set[str] | None = None) -> Iterator[tuple[int, int, str, bytes]]: ...

    def close(self) -> None: ...


_STORAGE = {".mcap": McapSource, ".db3": Sqlite3Source}


def _open_source(path: Path, recover: bool) -> Source:
    cls = _STORAGE.get(path.suffix)
    if cls is None:
        raise BagFormatError(f"{path}: unsupported storage file (expected .mcap or .db3)")
    if not path.is_file():
        raise BagNotFoundError(f"{path}: storage file listed by the bag does not exist")
    return cls(path, recover=recover)


class BagReader:
    """A bag opened for reading: topics, counts, duration, metadata and decoded or raw messages."""

    def __init__(self, path: str | Path, recover: bool = False) -> None:
        self.path = Path(path)
        self.info: dict[str, Any] = {}  # rosbag2_bagfile_information from metadata.yaml, if any
        self.sources: list[Source] = []
        self.skipped: Counter[str] = Counter()  # topic -> messages skipped (undecodable type)
        self.trailing_tolerated = 0  # messages decoded despite rclpy-style trailing bytes
        self._message_compression = ""
        if not self.path.exists():
            raise BagNotFoundError(f"{self.path}: no such bag")
        try:
            for f in self._storage_files(recover):
                self.sources.append(_open_source(f, recover))
        except BaseException:
            self.close()
            raise
        self._topics = self._merge_topics()
        self.unknown_topics: dict[str, str] = {}
        self._typestore, self._store_of = self._build_types()

    # -- opening --------------------------------------------------------------------------------
    def _storage_files(self, recover: bool) -> list[Path]:
        if self.path.is_file():
            return [self.path]
        meta = self.path / "metadata.yaml"
        if meta.is_file():
            try:
                doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
                self.info = dict(doc["rosbag2_bagfile_information"])
                files = [str(p) for p in self.info["relative_file_paths"]]
            except (yaml.YAMLError, KeyError, TypeError) as exc:
                raise BagFormatError(f"{meta}: not a rosbag2 metadata file ({type(exc).__name__}: {exc})") from exc
            mode = str(self.info.get("compression_mode", "") or "").lower()
            fmt = str(self.info.get("compression_format", "") or "").lower()
            if mode == "file":
                raise BagFormatError(f"{meta}: file-compressed bags ({fmt}) are not supported; decompress them first")
            if mode == "message":
                if fmt != "zstd":
                    raise BagFormatError(f"{meta}: message compression {fmt!r} is not supported (zstd only)")
                self._message_compression = fmt
            return [self.path / f for f in files]
        found = sorted(p for p in self.path.iterdir() if p.suffix in _STORAGE)
        if not found:
            raise BagNotFoundError(f"{self.path}: no metadata.yaml and no .mcap/.db3 files")
        return found

    def _merge_topics(self) -> dict[str, TopicInfo]:
        out: dict[str, TopicInfo] = {}
        for src in self.sources:
            for name, t in src.topics().items():
                prev = out.get(name)
                if prev is None:
                    out[name] = t
                else:
                    out[name] = TopicInfo(**{**prev.__dict__, "count": prev.count + t.count})
        return out

    def _build_types(self) -> tuple[Any, dict[str, Any]]:
        """One typestore holding the embedded schemas; topics without a usable schema use Kilted's."""
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.EMPTY)
        kilted = default_typestore()
        store_of: dict[str, Any] = {}
        for name, t in self._topics.items():
            if t.serialization_format and t.serialization_format != "cdr":
                self.unknown_topics[name] = f"serialization {t.serialization_format!r} (only cdr)"
                continue
            if t.schema_encoding and t.schema_text:
                try:
                    types = types_from_schema(t.schema_encoding, t.schema_text, t.msgtype)
                    try:
                        store.register(types)
                        target = store
                    except Exception:  # noqa: BLE001 - a conflicting definition: give it its own store
                        target = get_typestore(Stores.EMPTY)
                        target.register(types)
                    target.get_msgdef(t.msgtype)  # resolves nested types; raises if one is missing
                    store_of[name] = target
                    continue
                except Exception as exc:  # noqa: BLE001 - unparsable schema
                    reason = f"embedded {t.schema_encoding} schema does not parse ({exc})"
            else:
                reason = "no embedded schema"
            if t.msgtype in kilted.types:
                store_of[name] = kilted
            else:
                self.unknown_topics[name] = f"{t.msgtype or '?'}: {reason} and not a known ROS 2 Kilted type"
        return store, store_of

    # -- queries ------------------------------------------------------------------------------------
    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> TopicInfo(msgtype, count, ...), including unknown-type topics."""
        return dict(self._topics)

    @property
    def start_ns(self) -> int:
        starts = [s.start_ns for s in self.sources if s.end_ns]
        return min(starts) if starts else 0

    @property
    def end_ns(self) -> int:
        return max((s.end_ns for s in self.sources), default=0)

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    @property
    def metadata(self) -> dict[str, Any]:
        """rosbag2 bag info (metadata.yaml) plus MCAP metadata records under 'mcap_metadata'."""
        out = dict(self.info)
        mcap_meta: dict[str, dict[str, str]] = {}
        for s in self.sources:
            mcap_meta.update(s.metadata)
        out["mcap_metadata"] = mcap_meta
        return out

    @property
    def custom_data(self) -> dict[str, str]:
        """rosbag2 custom_data (metadata.yaml), else the MCAP 'custom_data' metadata record."""
        cd = self.info.get("custom_data") or {}
        if not cd:
            for s in self.sources:
                cd = {**s.metadata.get("custom_data", {}), **cd}
        return {str(k): str(v) for k, v in cd.items()}

    @property
    def defects(self) -> list[BagCorruptError]:
        """Damage found with recover=True: at open (reading stops there) and damaged chunks skipped while reading."""
        out = [s.defect for s in self.sources if s.defect is not None]
        for s in self.sources:
            out += getattr(s, "skipped_chunks", [])
        return out

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order; topics of unknown type are skipped and counted in `skipped`."""
        wanted = set(self._topics) if topics is None else set(topics)
        missing = wanted - set(self._topics)
        if missing:
            raise BagFormatError(f"{self.path}: no topics {sorted(missing)} (bag has {sorted(self._topics)})")
        decodable = {t for t in wanted if t not in self.unknown_topics}
        iters = [s.iter_raw(wanted) for s in self.sources]
        stream = iters[0] if len(iters) == 1 else heapq.merge(*iters, key=lambda x: x[0])
        for t_ns, pt_ns, topic, data in stream:
            if topic not in decodable:
                self.skipped[topic] += 1
                continue
            if self._message_compression:
                data = _zstd_decompress(data, self.path, topic, t_ns)
            yield BagMessage(topic, t_ns, self._topics[topic].msgtype, data, pt_ns, self)

    def typestore_of(self, topic: str) -> Any:
        """The rosbags typestore that decodes `topic` (None for unknown-type topics)."""
        return self._store_of.get(topic)

    def decode(self, msg: BagMessage) -> Any:
        """CDR bytes -> rosbags dataclass using the bag's schema for that topic."""
        store = self._store_of.get(msg.topic)
        if store is None:
            raise BagDecodeError(f"{self.path}: topic {msg.topic!r} has no decodable type ({self.unknown_topics.get(msg.topic)})")
        obj, trailing = deserialize(store, msg.rawdata, msg.msgtype, f"{self.path}: {msg.topic} @ {msg.log_time_ns}")
        if trailing > 3:
            self.trailing_tolerated += 1
        return obj

    def close(self) -> None:
        for s in self.sources:
            s.close()
        self.sources = []

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _zstd_decompress(data: bytes, path: Path, topic: str, t_ns: int) -> bytes:
    import zstandard

    try:
        return zstandard.ZstdDecompressor().decompressobj().decompress(data)
    except zstandard.ZstdError as exc:
        raise BagCorruptError(path, None, f"message on {topic} at {t_ns} ns does not decompress ({exc})") from exc


def open_bag(path: str | Path, recover: bool = False) -> BagReader:
    """Open a rosbag2 directory or a bare .mcap/.db3 file; recover=True reads up to the first damage."""
    return BagReader(path, recover=recover)
