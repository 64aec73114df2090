"""Types for decoding: rosbags typestores built from embedded schemas; tolerant CDR deserialization."""

from __future__ import annotations

import functools
from typing import Any

from dextacwam_ros.bagio.errors import BagDecodeError

# rclpy (Fast CDR) may append up to 4 bytes after an empty trailing sequence and pads to 8-byte
# alignment; rosbags' own check refuses more than 3 trailing bytes. Accept up to this.
MAX_TRAILING_BYTES = 12


def default_typestore() -> Any:
    """The ROS 2 Kilted typestore shared with msg_adapters."""
    from msg_adapters import default_typestore as _d

    return _d()


def types_from_schema(encoding: str, text: str, msgtype: str) -> dict[str, Any]:
    """Parse an embedded ros2msg/ros2idl schema into rosbags type definitions."""
    return dict(_parse_schema(encoding, text, msgtype))


@functools.lru_cache(maxsize=512)  # bags of one recorder embed the same schemas; parsing is most of open_bag
def _parse_schema(encoding: str, text: str, msgtype: str) -> dict[str, Any]:
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    if encoding == "ros2msg":
        return dict(get_types_from_msg(text, msgtype))
    if encoding == "ros2idl":
        sep = "=" * 80 + "\n"
        out: dict[str, Any] = {}
        for part in text.split(sep):
            if part.startswith("IDL: "):
                part = part.split("\n", 1)[1]
            if part.strip():
                out.update(get_types_from_idl(part))
        return out
    raise ValueError(f"unsupported schema encoding {encoding!r}")


def deserialize(typestore: Any, rawdata: bytes | memoryview, msgtype: str, label: str = "") -> tuple[Any, int]:
    """CDR bytes -> (rosbags dataclass, trailing bytes), tolerating rclpy's trailing padding."""
    where = label or msgtype
    if len(rawdata) < 4 or bytes(rawdata[:2]) not in (b"\x00\x00", b"\x00\x01"):
        raise BagDecodeError(f"{where}: not CDR data (encapsulation header {bytes(rawdata[:4]).hex()!r})")
    try:
        msgdef = typestore.get_msgdef(msgtype)
    except Exception as exc:  # noqa: BLE001 - rosbags raises TypesysError
        raise BagDecodeError(f"{where}: unknown message type {msgtype!r}") from exc
    func = msgdef.deserialize_cdr_le if rawdata[1] else msgdef.deserialize_cdr_be
    try:
        msg, pos = func(memoryview(rawdata)[4:], 0, msgdef.cls, typestore)
    except Exception as exc:  # noqa: BLE001 - struct.error, UnicodeDecodeError, ValueError, IndexError
        raise BagDecodeError(f"{where}: {len(rawdata)} bytes do not decode as {msgtype}: {exc}") from exc
    trailing = len(rawdata) - 4 - pos
    if trailing < 0 or trailing > MAX_TRAILING_BYTES:
        raise BagDecodeError(f"{where}: {msgtype} decoded {pos + 4} of {len(rawdata)} bytes (size mismatch)")
    return msg, trailing


def deserialize_default(rawdata: bytes, msgtype: str) -> Any:
    """Decode with the built-in Kilted types (no bag schema at hand)."""
    return deserialize(default_typestore(), rawdata, msgtype)[0]


def deserialize_rclpy(rawdata: bytes, msgtype: str) -> Any:
    """Decode to the rclpy message class via rclpy.serialization."""
    from rclpy.serialization import deserialize_message

    from msg_adapters import RclpyFactory

    try:
        cls = RclpyFactory.msg_class(msgtype)
    except (ImportError, AttributeError, ValueError) as exc:
        raise BagDecodeError(f"no rclpy message class for {msgtype!r}") from exc
    try:
        return deserialize_message(rawdata, cls)
    except Exception as exc:  # noqa: BLE001 - rclpy raises RCLError subclasses
        raise BagDecodeError(f"rclpy could not deserialize {len(rawdata)} bytes as {msgtype}: {exc}") from exc


def rclpy_msgtype(msg: Any) -> str | None:
    """'pkg/msg/Name' of an rclpy message object, else None."""
    mod = type(msg).__module__.split(".")
    if len(mod) >= 2 and mod[1] == "msg" and hasattr(type(msg), "get_fields_and_field_types"):
        return f"{mod[0]}/msg/{type(msg).__name__}"
    return None
