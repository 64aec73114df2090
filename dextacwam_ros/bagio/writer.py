"""BagWriter: rosbag2 MCAP bags (zstd chunk compression, valid metadata.yaml) from rclpy, rosbags or raw CDR."""

from __future__ import annotations

import shutil
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dextacwam_ros.bagio.errors import BagWriteError
from dextacwam_ros.bagio.typestore import default_typestore, rclpy_msgtype


class BagWriter:
    """Write a rosbag2 bag directory (MCAP storage, metadata version 9); messages in any order of topics."""

    def __init__(
        self,
        path: str | Path,
        compression: str = "zstd",
        custom_data: Mapping[str, Any] | None = None,
        typestore: Any = None,
        overwrite: bool = False,
    ) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        self.path = Path(path)
        if self.path.exists():
            if not overwrite:
                raise BagWriteError(f"{self.path}: already exists (pass overwrite=True to replace it)")
            shutil.rmtree(self.path)
        self.typestore = typestore or default_typestore()
        self._w = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":
            self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)  # MCAP chunk compression
        elif compression not in ("none", ""):
            raise BagWriteError(f"{self.path}: compression must be 'zstd' or 'none', got {compression!r}")
        for k, v in (custom_data or {}).items():
            self._w.set_custom_data(str(k), str(v))
        self._w.open()
        self._conns: dict[str, Any] = {}
        self.counts: Counter[str] = Counter()
        self._closed = False

    def set_custom_data(self, key: str, value: Any) -> None:
        """Add a key/value to metadata.yaml custom_data (strings)."""
        self._w.set_custom_data(str(key), str(value))

    def add_topic(self, topic: str, msgtype: str, msgdef: str | None = None, rihs01: str | None = None) -> None:
        """Register a topic; the schema comes from the typestore unless msgdef + rihs01 are given."""
        if topic in self._conns:
            if self._conns[topic].msgtype != msgtype:
                raise BagWriteError(f"{self.path}: topic {topic!r} already has type {self._conns[topic].msgtype}, not {msgtype}")
            return
        try:
            if msgdef is not None and rihs01 is not None:
                conn = self._w.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01)
            else:
                conn = self._w.add_connection(topic, msgtype, typestore=self.typestore)
        except Exception as exc:  # noqa: BLE001 - rosbags raises TypesysError/WriterError
            raise BagWriteError(f"{self.path}: cannot add topic {topic!r} of type {msgtype!r}: {exc}") from exc
        self._conns[topic] = conn

    def write(self, topic: str, msg: Any, log_time_ns: int, msgtype: str | None = None) -> None:
        """Write an rclpy message, a rosbags dataclass, or raw CDR bytes (then msgtype is needed once)."""
        if self._closed:
            raise BagWriteError(f"{self.path}: writer is closed")
        if isinstance(msg, (bytes, bytearray, memoryview)):
            data = bytes(msg)
            mt = msgtype or (self._conns[topic].msgtype if topic in self._conns else None)
            if mt is None:
                raise BagWriteError(f"{self.path}: raw bytes for new topic {topic!r} need msgtype")
        elif hasattr(msg, "__msgtype__"):
            mt = str(msg.__msgtype__)
            data = bytes(self.typestore.serialize_cdr(msg, mt))
        else:
            mt = rclpy_msgtype(msg)
            if mt is None:
                raise BagWriteError(f"{self.path}: cannot serialize {type(msg).__name__} for {topic!r}")
            from rclpy.serialization import serialize_message

            data = serialize_message(msg)
        if msgtype is not None and msgtype != mt:
            raise BagWriteError(f"{self.path}: {topic!r}: message is {mt}, msgtype says {msgtype}")
        self.add_topic(topic, mt)
        if int(log_time_ns) < 0:
            raise BagWriteError(f"{self.path}: {topic!r}: negative log time {log_time_ns}")
        self._w.write(self._conns[topic], int(log_time_ns), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Finish the MCAP file and write metadata.yaml."""
        if not self._closed:
            self._closed = True
            self._w.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        self.close()
