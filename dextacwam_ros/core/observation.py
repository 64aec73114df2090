"""Assemble one model observation from the streams the inference node buffers (ROS-free).

The observation time t_obs is the stamp of the tactile latents (both hands, within sync_tol of
each other). Every camera must have a frame within sync_tol (one frame period, 33 ms) of t_obs,
the joint state must be within sync_tol, and the EE poses are interpolated at t_obs. Anything
missing or too old raises ObservationIncomplete naming the stream, so the node reports it (STALE)
instead of running the model on a mismatched observation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from dextacwam_ros.core.sync import StampBuffer

T = TypeVar("T")


class ObservationIncomplete(Exception):
    """An observation cannot be assembled: `stream` names what is missing/stale, `reason` a code."""

    def __init__(self, stream: str, reason: str, detail: str) -> None:
        super().__init__(f"{stream}: {reason}: {detail}")
        self.stream = stream
        self.reason = reason
        self.detail = detail


@dataclass
class Matched(Generic[T]):
    t_ns: int
    item: T


_ANY = 1 << 62


def match_within(buf: StampBuffer[T], t_ns: int, tol_ns: int, stream: str) -> Matched[T]:
    """The item nearest t_ns, or ObservationIncomplete if none within tol_ns."""
    hit = buf.nearest(t_ns, _ANY)
    if hit is None:
        raise ObservationIncomplete(stream, "NO_DATA", "nothing received yet")
    dt = abs(hit[0] - t_ns)
    if dt > tol_ns:
        raise ObservationIncomplete(stream, "NOT_SYNCHRONISED",
                                    f"nearest message is {dt / 1e6:.1f} ms from t_obs (tolerance {tol_ns / 1e6:.1f} ms)")
    return Matched(hit[0], hit[1])


def newest_pair(bufs: Sequence[StampBuffer[T]], names: Sequence[str], tol_ns: int) -> tuple[int, list[Matched[T]]]:
    """Newest stamp t such that every buffer has an item within tol_ns of it; t = max of those stamps.

    Tries the newest item of each buffer as the reference, newest first.
    """
    for b, n in zip(bufs, names, strict=False):
        if len(b) == 0:
            raise ObservationIncomplete(n, "NO_DATA", "nothing received yet")
    refs = sorted({b.latest()[0] for b in bufs if b.latest() is not None}, reverse=True)  # type: ignore[index]
    last_err: ObservationIncomplete | None = None
    for t_ref in refs:
        try:
            matched = [match_within(b, t_ref, tol_ns, n) for b, n in zip(bufs, names, strict=False)]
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
