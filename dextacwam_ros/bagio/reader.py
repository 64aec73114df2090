"""open_bag(): rosbag2 directories (MCAP or sqlite3 storage, split files, zstd file or message compression)
and bare .mcap/.db3 files."""

from __future__ import annotations

import heapq
import tempfile
import warnings
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Protocol

import yaml
import zstandard

from dextacwam_ros.bagio.errors import (
    BagCorruptError,
    BagDecodeError,
    BagFormatError,
    BagNotFoundError,
    BagSchemaWarning,
)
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

    def position(self) -> int | None: ...

    def close(self) -> None: ...


_STORAGE = {".mcap": McapSource, ".db3": Sqlite3Source}
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when PyYAML has it: ~20x faster


def _open_source(path: Path, recover: bool, tmp: Path | None = None) -> Source:
    """Open one storage file; a file-compressed one (.zstd, rosbag2 compression_mode 'file') via `tmp`."""
    inner = path.with_suffix("") if path.suffix == ".zstd" else path
    cls = _STORAGE.get(inner.suffix)
    if cls is None:
        raise BagFormatError(f"{path}: unsupported storage file (expected .mcap or .db3, optionally .zstd)")
    if not path.is_file():
        raise BagNotFoundError(f"{path}: storage file listed by the bag does not exist")
    if inner is path:
        return cls(path, recover=recover)
    if tmp is None:
        raise BagFormatError(f"{path}: a zstd-compressed storage file needs compression_mode 'file' in metadata.yaml")
    plain = tmp / inner.name
    _unzstd_file(path, plain)
    return cls(plain, recover=recover, name=path)


def _unzstd_file(src: Path, dst: Path, block: int = 1 << 20) -> None:
    """Stream-decompress a zstd file (one or more frames) to dst; damage names the compressed offset."""
    d = zstandard.ZstdDecompressor()
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        obj, fed, pos = d.decompressobj(), False, 0
        while data := fi.read(block):
            while data:
                try:
                    fo.write(obj.decompress(data))
                except zstandard.ZstdError as exc:
                    raise BagCorruptError(src, pos, f"does not decompress (zstd: {exc}) in the block starting") from exc
                fed = True
                data = obj.unused_data if obj.eof else b""
                if obj.eof:
                    obj, fed = d.decompressobj(), False
            pos = fi.tell()
        if fed or pos == 0:
            raise BagCorruptError(src, pos, "zstd stream ends inside a frame (truncated)")


class BagReader:
    """A bag opened for reading: topics, counts, duration, metadata and decoded or raw messages."""

    def __init__(self, path: str | Path, recover: bool = False) -> None:
        self.path = Path(path)
        self.info: dict[str, Any] = {}  # rosbag2_bagfile_information from metadata.yaml, if any
        self.sources: list[Source] = []
        self.skipped: Counter[str] = Counter()  # topic -> messages skipped (undecodable type)
        self.trailing_tolerated = 0  # messages decoded despite rclpy-style trailing bytes
        self.schema_fallbacks: dict[str, str] = {}  # topic -> why the installed definition replaces the embedded one
        self.fallback_decoded: Counter[str] = Counter()  # topic -> messages decoded with the installed definition
        self.metadata_mismatches: list[str] = []  # where metadata.yaml disagrees with the storage files
        self._message_compression = ""
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        if not self.path.exists():
            raise BagNotFoundError(f"{self.path}: no such bag")
        try:
            files = self._storage_files()
            if self._file_compressed:
                self._tmp = tempfile.TemporaryDirectory(prefix="dextacwam_bag_")
            for f in files:
                self.sources.append(_open_source(f, recover, Path(self._tmp.name) if self._tmp else None))
        except BaseException:
            self.close()
            raise
        self._topics = self._merge_topics()
        self._check_metadata()
        self.unknown_topics: dict[str, str] = {}
        self._typestore, self._store_of = self._build_types()

    # -- opening --------------------------------------------------------------------------------
    def _storage_files(self) -> list[Path]:
        self._file_compressed = self.path.suffix == ".zstd"
        if self.path.is_file():
            return [self.path]
        meta = self.path / "metadata.yaml"
        if meta.is_file():
            try:
                doc = yaml.load(meta.read_text(encoding="utf-8"), Loader=_YAML_LOADER)
                self.info = dict(doc["rosbag2_bagfile_information"])
                listed = self.info["relative_file_paths"]
                if not isinstance(listed, list):
                    raise TypeError(f"relative_file_paths is a {type(listed).__name__}, not a list")
                files = list(dict.fromkeys(Path(str(p)).name for p in listed))  # names inside the bag, once each
            except (yaml.YAMLError, KeyError, TypeError, ValueError, UnicodeDecodeError) as exc:
                raise BagFormatError(f"{meta}: not a rosbag2 metadata file ({type(exc).__name__}: {exc})") from exc
            mode = str(self.info.get("compression_mode", "") or "").lower()
            fmt = str(self.info.get("compression_format", "") or "").lower()
            if mode in ("file", "message") and fmt != "zstd":
                raise BagFormatError(f"{meta}: {mode} compression {fmt!r} is not supported (zstd only)")
            self._file_compressed = mode == "file"
            self._message_compression = fmt if mode == "message" else ""
            return [self.path / f for f in files]
        found = sorted(p for p in self.path.iterdir() if p.suffix in _STORAGE)
        if not found:
            raise BagNotFoundError(f"{self.path}: no metadata.yaml and no .mcap/.db3 files")
        return found

    def _check_metadata(self) -> None:
        """Note where metadata.yaml's topics and counts disagree with the storage (the storage is what is read)."""
        listed = self.info.get("topics_with_message_count") if self.info else None
        if not isinstance(listed, list):
            return
        meta = self.path / "metadata.yaml"
        for entry in listed:
            try:
                name, typ, n = entry["topic_metadata"]["name"], entry["topic_metadata"]["type"], int(entry["message_count"])
            except (KeyError, TypeError, ValueError):
                self.metadata_mismatches.append(f"{meta}: unreadable topic entry {str(entry)[:120]}")
                continue
            t = self._topics.get(name)
            if t is None:
                self.metadata_mismatches.append(f"{meta}: lists topic {name!r}, which the storage does not hold")
            elif t.msgtype != typ or t.count != n:
                self.metadata_mismatches.append(
                    f"{meta}: {name}: says {typ} x {n}, the storage holds {t.msgtype} x {t.count}")
        if self.metadata_mismatches:
            more = f" (+{len(self.metadata_mismatches) - 1} more in metadata_mismatches)" if len(self.metadata_mismatches) > 1 else ""
            warnings.warn(self.metadata_mismatches[0] + more, BagSchemaWarning, stacklevel=3)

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
                    if types and all(kilted.fielddefs.get(k) == v for k, v in types.items()):
                        store_of[name] = kilted  # the installed definitions, already compiled
                        continue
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
                    reason = f"embedded {t.schema_encoding} schema does not parse ({str(exc)[:200]})"
                    if t.msgtype in kilted.types:
                        self._fallback(name, reason)
            else:
                reason = "no embedded schema"
            if t.msgtype in kilted.types:
                store_of[name] = kilted
            else:
                self.unknown_topics[name] = f"{t.msgtype or '?'}: {reason} and not a known ROS 2 Kilted type"
        return store, store_of

    def _fallback(self, topic: str, reason: str) -> None:
        """The installed (ROS 2 Kilted) definition replaces the embedded one for `topic`: noted and warned once."""
        if topic not in self.schema_fallbacks:
            self.schema_fallbacks[topic] = reason
            msgtype = self._topics[topic].msgtype
            warnings.warn(f"{self.path}: {topic} ({msgtype}): {reason}; decoding with the installed definition",
                          BagSchemaWarning, stacklevel=3)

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
        """Damage met with recover=True: found at open, or met while reading; reading stopped there."""
        out = [s.defect for s in self.sources if s.defect is not None]
        for s in self.sources:
            out += getattr(s, "read_defects", [])
        return out

    @property
    def stats(self) -> dict[str, Any]:
        """What reading tolerated so far: damage, skipped topics, trailing bytes, installed-definition decodes."""
        return {
            "defects": [str(d) for d in self.defects],
            "skipped": dict(self.skipped),
            "trailing_tolerated": self.trailing_tolerated,
            "schema_fallbacks": dict(self.schema_fallbacks),
            "fallback_decoded": dict(self.fallback_decoded),
            "metadata_mismatches": list(self.metadata_mismatches),
        }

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
                data = self._decompress(data, topic, t_ns)
            yield BagMessage(topic, t_ns, self._topics[topic].msgtype, data, pt_ns, self)

    def _decompress(self, data: bytes, topic: str, t_ns: int) -> bytes:
        """rosbag2 message compression: every payload is a zstd frame."""
        try:
            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        except zstandard.ZstdError as exc:
            src = self.sources[0] if len(self.sources) == 1 else None
            raise BagCorruptError(src.path if src else self.path, src.position() if src else None,
                                  f"message on {topic} at {t_ns} ns does not decompress ({exc}); in the chunk") from exc

    def typestore_of(self, topic: str) -> Any:
        """The rosbags typestore that decodes `topic` (None for unknown-type topics)."""
        return self._store_of.get(topic)

    def decode(self, msg: BagMessage) -> Any:
        """CDR bytes -> rosbags dataclass using the bag's schema for that topic."""
        store = self._store_of.get(msg.topic)
        if store is None:
            raise BagDecodeError(f"{self.path}: topic {msg.topic!r} has no decodable type ({self.unknown_topics.get(msg.topic)})")
        label = f"{self.path}: {msg.topic} @ {msg.log_time_ns}"
        try:
            obj, trailing = deserialize(store, msg.rawdata, msg.msgtype, label)
        except BagDecodeError as exc:
            kilted = default_typestore()
            if store is kilted or msg.msgtype not in kilted.types:
                raise
            try:
                obj, trailing = deserialize(kilted, msg.rawdata, msg.msgtype, label)
            except BagDecodeError:
                raise exc from None
            self._fallback(msg.topic, f"the embedded definition does not decode its messages ({exc})")
            self.fallback_decoded[msg.topic] += 1
        if trailing > 3:
            self.trailing_tolerated += 1
        return obj

    def close(self) -> None:
        for s in self.sources:
            s.close()
        self.sources = []
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()




def open_bag(path: str | Path, recover: bool = False) -> BagReader:
    """Open a rosbag2 directory or a bare .mcap/.db3 file; recover=True reads up to the first damage."""
    return BagReader(path, recover=recover)
