"""header.stamp in raw CDR: read and rewrite it in place, without decoding the message.

For a message whose first field is std_msgs/Header, the CDR stream starts with the 4-byte
encapsulation header followed by stamp.sec (int32) and stamp.nanosec (uint32) at bytes 4..12.
"""

from __future__ import annotations

import struct
from typing import Any

from dextacwam_ros.replay.errors import ReplayMessageError

_LE = struct.Struct("<iI")
_BE = struct.Struct(">iI")
_STAMP_END = 4 + _LE.size  # encapsulation header, then stamp.sec (int32) and stamp.nanosec (uint32)


def has_leading_header(typestore: Any, msgtype: str) -> bool:
    """True when the type's first field is a std_msgs/msg/Header."""
    try:
        fields = typestore.get_msgdef(msgtype).fields
    except Exception:  # noqa: BLE001 - unknown type: never restamp it
        return False
    if not fields:
        return False
    name, (_, typ) = fields[0]
    return typ == "std_msgs/msg/Header"


def _check_len(raw: bytes | bytearray | memoryview, where: str) -> None:
    if len(raw) < _STAMP_END:
        raise ReplayMessageError(f"{where or 'message'}: {len(raw)} bytes, too short for a Header "
                                 f"(CDR encapsulation + header.stamp need {_STAMP_END})")


def read_stamp_ns(raw: bytes | memoryview, where: str = "") -> int:
    """header.stamp (ns) of a CDR message that starts with a Header; ReplayMessageError (naming `where`)
    when the bytes are too short to hold it."""
    _check_len(raw, where)
    s = _LE if raw[1] else _BE
    sec, nsec = s.unpack_from(raw, 4)
    return sec * 1_000_000_000 + nsec


def with_stamp_ns(raw: bytes, stamp_ns: int, where: str = "") -> bytes:
    """A copy of the CDR bytes with header.stamp replaced (ReplayMessageError when too short)."""
    _check_len(raw, where)
    out = bytearray(raw)
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    (_LE if out[1] else _BE).pack_into(out, 4, sec, nsec)
    return bytes(out)
