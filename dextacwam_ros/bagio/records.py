"""Plain records the bag readers hand out: topic descriptions and raw messages."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dextacwam_ros.bagio.reader import BagReader


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: its type, message count, schema and QoS as recorded."""

    name: str
    msgtype: str
    count: int
    serialization_format: str = "cdr"
    schema_encoding: str = ""  # ros2msg / ros2idl / "" (no embedded schema)
    schema_text: str = ""
    offered_qos_profiles: Any = ""

    def __iter__(self):  # allows `msgtype, count = info`
        return iter((self.msgtype, self.count))


@dataclass(frozen=True)
class BagMessage:
    """A message as stored: topic, log time (ns), type name and the serialized CDR bytes."""

    topic: str
    log_time_ns: int
    msgtype: str
    rawdata: bytes
    publish_time_ns: int = 0
    _reader: BagReader | None = field(default=None, repr=False, compare=False)

    def decode(self) -> Any:
        """Deserialize to a rosbags dataclass with the bag's embedded schema."""
        if self._reader is None:
            from dextacwam_ros.bagio.typestore import deserialize_default

            return deserialize_default(self.rawdata, self.msgtype)
        return self._reader.decode(self)

    def to_rclpy(self) -> Any:
        """Deserialize to the rclpy message class of this type (needs the message package)."""
        from dextacwam_ros.bagio.typestore import deserialize_rclpy

        return deserialize_rclpy(self.rawdata, self.msgtype)
