"""Assemble one model observation from the streams the inference node buffers (ROS-free).

The observation time t_obs is the stamp of the tactile latents (both hands, within sync_tol of
each other). Every camera must have a frame within sync_tol (one frame period, 33 ms) of t_obs,
the joint state must be within sync_tol, and the EE poses are interpolated at t_obs. Anything
missing or too old raises ObservationIncomplete naming the stream, so the node reports it (STALE)
instead of running the model on a mismatched observation.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

T = TypeVar("T")


class ObservationIncomplete(Exception):
    """An observation cannot be assembled: `stream` names what is missing/stale, `reason` a code."""

    def __init__(self, stream: str, reason: str, detail: str) -> None:
        super().__init__(f"{stream}: {reason}: {detail}")
        self.stream = stream
        self.reason = reason
        self.detail = detail


class TimedBuffer(Generic[T]):
    """Items by stamp (ascending), bounded by count; nearest-stamp lookup."""

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self._t: list[int] = []
        self._items: list[T] = []

    def __len__(self) -> int:
        return len(self._t)

    def clear(self) -> None:
        self._t.clear()
        self._items.clear()

    def add(self, t_ns: int, item: T) -> None:
        """Insert in stamp order (callers reject duplicates/out-of-order upstream)."""
        i = bisect.bisect_right(self._t, t_ns)
        self._t.insert(i, t_ns)
        self._items.insert(i, item)
        if len(self._t) > self.capacity:
            del self._t[0]
            del self._items[0]

    def newest(self) -> tuple[int, T] | None:
        return (self._t[-1], self._items[-1]) if self._t else None

    def nearest(self, t_ns: int) -> tuple[int, T] | None:
        if not self._t:
            return None
        i = bisect.bisect_left(self._t, t_ns)
        cands = [j for j in (i - 1, i) if 0 <= j < len(self._t)]
        j = min(cands, key=lambda k: abs(self._t[k] - t_ns))
        return self._t[j], self._items[j]

    def items(self) -> list[tuple[int, T]]:
        return list(zip(self._t, self._items))


@dataclass
class Matched(Generic[T]):
    t_ns: int
    item: T


def match_within(buf: TimedBuffer[T], t_ns: int, tol_ns: int, stream: str) -> Matched[T]:
    """The item nearest t_ns, or ObservationIncomplete if none within tol_ns."""
    hit = buf.nearest(t_ns)
    if hit is None:
        raise ObservationIncomplete(stream, "NO_DATA", "nothing received yet")
    dt = abs(hit[0] - t_ns)
    if dt > tol_ns:
        raise ObservationIncomplete(stream, "NOT_SYNCHRONISED",
                                    f"nearest message is {dt / 1e6:.1f} ms from t_obs (tolerance {tol_ns / 1e6:.1f} ms)")
    return Matched(hit[0], hit[1])


def newest_pair(bufs: Sequence[TimedBuffer[T]], names: Sequence[str], tol_ns: int) -> tuple[int, list[Matched[T]]]:
    """Newest stamp t such that every buffer has an item within tol_ns of it; t = max of those stamps.

    Tries the newest item of each buffer as the reference, newest first.
    """
    for b, n in zip(bufs, names):
        if len(b) == 0:
            raise ObservationIncomplete(n, "NO_DATA", "nothing received yet")
    refs = sorted({b.newest()[0] for b in bufs if b.newest() is not None}, reverse=True)  # type: ignore[index]
    last_err: ObservationIncomplete | None = None
    for t_ref in refs:
        try:
            matched = [match_within(b, t_ref, tol_ns, n) for b, n in zip(bufs, names)]
        except ObservationIncomplete as exc:
            last_err = exc
            continue
        return max(m.t_ns for m in matched), matched
    assert last_err is not None
    raise last_err


def check_fresh(t_obs_ns: int, now_ns: int, max_age_ns: int, stream: str = "observation") -> None:
    age = now_ns - t_obs_ns
    if age > max_age_ns:
        raise ObservationIncomplete(stream, "STALE", f"t_obs is {age / 1e6:.0f} ms old (limit {max_age_ns / 1e6:.0f} ms)")
    if age < -max_age_ns:
        raise ObservationIncomplete(stream, "FROM_FUTURE", f"t_obs is {-age / 1e6:.0f} ms in the future")


def require_finite(name: str, x: NDArray[np.floating]) -> None:
    if not np.all(np.isfinite(x)):
        idx = np.argwhere(~np.isfinite(x))[0].tolist()
        raise ObservationIncomplete(name, "NON_FINITE", f"value at index {idx} is not finite")
