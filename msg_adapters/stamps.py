"""builtin_interfaces Time/Duration <-> integer nanoseconds."""

from __future__ import annotations

from typing import Any

from msg_adapters._factory import get_factory
from msg_adapters.errors import StampError

# The window around the receiver's clock a sensor stamp must fall into (the stack compares every stamp
# with its own clock: a replayed bag is restamped onto it, a robot's clock is synchronised with it).
STAMP_MAX_FUTURE_NS = 500_000_000  # clock offset between machines, with margin
STAMP_MAX_AGE_NS = 10_000_000_000  # far older than any stage waits for an input (0.8 s observation age)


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


def check_stamp(stamp: Any, now_ns: int, source: str, max_future_ns: int = STAMP_MAX_FUTURE_NS,
                max_age_ns: int = STAMP_MAX_AGE_NS) -> int:
    """A header stamp -> ns; StampError naming `source` when it is zero, negative, has nanosec >= 1e9,
    is more than max_future_ns ahead of now_ns or more than max_age_ns behind it."""
    sec, nsec = int(stamp.sec), int(stamp.nanosec)
    if nsec >= 1_000_000_000:
        raise StampError(f"{source!r}: stamp nanosec {nsec} is not below 1e9")
    t = sec * 1_000_000_000 + nsec
    if t <= 0:
        raise StampError(f"{source!r}: stamp {sec}.{nsec:09d} is {'zero' if t == 0 else 'negative'}")
    if t - now_ns > max_future_ns:
        raise StampError(f"{source!r}: stamp {(t - now_ns) / 1e9:.3f} s in the future (limit {max_future_ns / 1e9:g} s)")
    if now_ns - t > max_age_ns:
        raise StampError(f"{source!r}: stamp {(now_ns - t) / 1e9:.1f} s in the past (limit {max_age_ns / 1e9:g} s)")
    return t
