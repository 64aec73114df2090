"""builtin_interfaces Time/Duration <-> integer nanoseconds."""

from __future__ import annotations

from typing import Any

from msg_adapters._factory import get_factory


def time_to_ns(stamp: Any) -> int:
    """Time or Duration message -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamp_ns(msg: Any) -> int:
    """header.stamp of a message in integer nanoseconds."""
    return time_to_ns(msg.header.stamp)


def ns_to_time(t_ns: int, types: Any = None) -> Any:
    """Integer nanoseconds -> builtin_interfaces/Time (sec floors, nanosec in [0, 1e9))."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return get_factory(types).new("builtin_interfaces/msg/Time", sec=sec, nanosec=nsec)


def ns_to_duration(d_ns: int, types: Any = None) -> Any:
    """Integer nanoseconds -> builtin_interfaces/Duration."""
    sec, nsec = divmod(int(d_ns), 1_000_000_000)
    return get_factory(types).new("builtin_interfaces/msg/Duration", sec=sec, nanosec=nsec)


def make_header(t_ns: int, frame_id: str = "", types: Any = None) -> Any:
    """std_msgs/Header with the stamp in nanoseconds."""
    return get_factory(types).new("std_msgs/msg/Header", stamp=ns_to_time(t_ns, types), frame_id=frame_id)
