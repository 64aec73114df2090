"""diagnostic_msgs DiagnosticStatus / DiagnosticArray helpers."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from msg_adapters._factory import get_factory
from msg_adapters.errors import DiagnosticFormatError
from msg_adapters.stamps import make_header

OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def make_status(
    name: str, level: int, message: str, values: Mapping[str, Any] | None = None, hardware_id: str = "", types: Any = None
) -> Any:
    """DiagnosticStatus with key/values formatted as strings (floats to 6 significant digits)."""
    if int(level) not in LEVEL_NAMES:
        raise DiagnosticFormatError(f"make_status {name!r}: level {level} is not one of {LEVEL_NAMES}")
    f = get_factory(types)
    kvs = [f.new("diagnostic_msgs/msg/KeyValue", key=str(k), value=_fmt(v)) for k, v in (values or {}).items()]
    return f.new(
        "diagnostic_msgs/msg/DiagnosticStatus",
        level=f.byte(int(level)), name=str(name), message=str(message), hardware_id=str(hardware_id), values=kvs,
    )


def make_diagnostic_array(statuses: Sequence[Any], stamp_ns: int, types: Any = None) -> Any:
    """DiagnosticArray stamped `stamp_ns` holding the given statuses."""
    f = get_factory(types)
    return f.new("diagnostic_msgs/msg/DiagnosticArray", header=make_header(stamp_ns, "", f), status=list(statuses))


def status_level(status: Any) -> int:
    """Level of a DiagnosticStatus as an int (rclpy gives bytes, rosbags an int)."""
    lv = status.level
    lv = lv[0] if isinstance(lv, (bytes, bytearray)) else int(lv)
    if lv not in LEVEL_NAMES:
        raise DiagnosticFormatError(f"status {status.name!r}: unknown level {lv}")
    return lv


def status_values(status: Any) -> dict[str, str]:
    """key -> value of a DiagnosticStatus (duplicate keys are an error)."""
    out: dict[str, str] = {}
    for kv in status.values:
        if kv.key in out:
            raise DiagnosticFormatError(f"status {status.name!r}: duplicate key {kv.key!r}")
        out[str(kv.key)] = str(kv.value)
    return out
