"""BagWriter: rosbag2 bags (MCAP storage through `mcap`'s writer, metadata.yaml version 9) from rclpy, rosbags or raw CDR."""

from __future__ import annotations

import shutil
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from mcap.writer import CompressionType, Writer

from dextacwam_ros.bagio.errors import BagWriteError
from dextacwam_ros.bagio.typestore import default_typestore, rclpy_msgtype

METADATA_VERSION = 9


class BagWriter:
    """Write a rosbag2 bag directory: one zstd-chunked MCAP file plus metadata.yaml (custom_data included)."""

    def __init__(
        self,
        path: str | Path,
        custom_data: Mapping[str, Any] | None = None,
        typestore: Any = None,
        overwrite: bool = False,
        chunk_bytes: int = 16 << 20,
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            if not overwrite:
                raise BagWriteError(f"{self.path}: already exists (pass overwrite=True to replace it)")
            shutil.rmtree(self.path)
        self.path.mkdir(parents=True)
        self.typestore = typestore or default_typestore()
        self.file_name = f"{self.path.name}_0.mcap"
        self._file = open(self.path / self.file_name, "xb")  # noqa: SIM115 - closed in close()
        self._mcap = Writer(self._file, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._mcap.start(profile="ros2", library="dextacwam_ros.bagio")
        self.start_ns: int | None = None
        self.end_ns = 0
        self.custom_data: dict[str, str] = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._topics: dict[str, tuple[int, str, str]] = {}  # topic -> (channel id, msgtype, rihs01)
        self._schema_ids: dict[str, int] = {}
        self.counts: Counter[str] = Counter()
        self._closed = False

    def set_custom_data(self, key: str, value: Any) -> None:
        """Add a key/value to metadata.yaml custom_data (stored as strings)."""
        self.custom_data[str(key)] = str(value)

    def add_topic(self, topic: str, msgtype: str, msgdef: str | None = None, rihs01: str = "") -> None:
        """Register a topic; its schema comes from the typestore unless msgdef (ros2msg text) is given."""
        if topic in self._topics:
            if self._topics[topic][1] != msgtype:
                raise BagWriteError(f"{self.path}: topic {topic!r} already has type {self._topics[topic][1]}, not {msgtype}")
            return
        if msgtype not in self._schema_ids:
            if msgdef is None:
                try:
                    msgdef = self.typestore.generate_msgdef(msgtype, ros_version=2)[0]
                    rihs01 = rihs01 or self.typestore.hash_rihs01(msgtype)
                except Exception as exc:  # noqa: BLE001 - rosbags TypesysError
                    raise BagWriteError(f"{self.path}: unknown message type {msgtype!r} for {topic!r} (pass msgdef)") from exc
            self._schema_ids[msgtype] = self._mcap.register_schema(msgtype, "ros2msg", msgdef.encode())
        elif not rihs01:
            rihs01 = next((h for _, t, h in self._topics.values() if t == msgtype), "")
        cid = self._mcap.register_channel(topic, "cdr", self._schema_ids[msgtype], {"offered_qos_profiles": ""})
        self._topics[topic] = (cid, msgtype, rihs01)

    def serialize(self, msg: Any) -> tuple[str, bytes]:
        """(msgtype, CDR bytes) of an rclpy message or a rosbags dataclass."""
        if hasattr(msg, "__msgtype__"):
            mt = str(msg.__msgtype__)
            return mt, bytes(self.typestore.serialize_cdr(msg, mt))
        mt = rclpy_msgtype(msg)
        if mt is None:
            raise BagWriteError(f"{self.path}: cannot serialize a {type(msg).__name__} (not an rclpy or rosbags message)")
        from rclpy.serialization import serialize_message

        return mt, serialize_message(msg)

    def write(self, topic: str, msg: Any, log_time_ns: int, msgtype: str | None = None) -> None:
        """Write an rclpy message, a rosbags dataclass, or raw CDR bytes (msgtype needed for a new topic)."""
        if self._closed:
            raise BagWriteError(f"{self.path}: writer is closed")
        if int(log_time_ns) < 0:
            raise BagWriteError(f"{self.path}: {topic!r}: negative log time {log_time_ns}")
        if isinstance(msg, (bytes, bytearray, memoryview)):
            data = bytes(msg)
            mt = msgtype or (self._topics[topic][1] if topic in self._topics else None)
            if mt is None:
                raise BagWriteError(f"{self.path}: raw bytes for new topic {topic!r} need msgtype")
            if len(data) < 4 or data[:2] not in (b"\x00\x00", b"\x00\x01"):
                raise BagWriteError(f"{self.path}: {topic!r}: bytes are not CDR (header {data[:4].hex()!r})")
        else:
            mt, data = self.serialize(msg)
            if msgtype is not None and msgtype != mt:
                raise BagWriteError(f"{self.path}: {topic!r}: message is {mt}, msgtype says {msgtype}")
        self.add_topic(topic, mt)
        t = int(log_time_ns)
        self._mcap.add_message(self._topics[topic][0], t, data, publish_time=t, sequence=self.counts[topic])
        self.counts[topic] += 1
        self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
        self.end_ns = max(self.end_ns, t)

    def flush(self) -> None:
        """Write out the pending chunk; until close() the bag is readable with open_bag(path / file, recover=True)."""
        self._mcap.flush()

    def bag_info(self) -> dict[str, Any]:
        """The rosbag2_bagfile_information block of metadata.yaml."""
        start = self.start_ns or 0
        duration = max(0, self.end_ns - start) if self.start_ns is not None else 0
        total = sum(self.counts.values())
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t, "type": mt, "serialization_format": "cdr",
                        "offered_qos_profiles": [], "type_description_hash": h,
                    },
                    "message_count": self.counts[t],
                }
                for t, (_, mt, h) in self._topics.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [{"path": self.file_name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": total}],
            "custom_data": dict(self.custom_data),
            "ros_distro": "kilted",
        }

    def close(self) -> None:
        """Finish the MCAP file and write metadata.yaml."""
        if self._closed:
            return
        self._closed = True
        info = self.bag_info()
        text = yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(info, sort_keys=False)})
        if self.custom_data:
            self._mcap.add_metadata("custom_data", self.custom_data)
        self._mcap.finish()
        self._file.close()
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(self.path / "metadata.yaml")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
