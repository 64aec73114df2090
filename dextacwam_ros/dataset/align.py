"""Align streams to the frame clock by header stamp: per-tick message choice, fill, and per-topic counts.

ROS-free and pure numpy. A stream is the sequence of header stamps of one topic in log (arrival) order.
Per topic, before alignment:

- a message whose stamp equals one already seen on the topic is a **duplicate** (the first one is kept);
- a message whose stamp is older than the newest stamp seen so far is **out of order**; it is kept and used at
  its stamp (the stamp, not the arrival, says when it was observed).

The clock: ticks t_k = t0 + k * period_ns in the phase of a reference stream (the episode's first camera): t0 is
its first stamp once every stream has begun (within the skew); the ticks run up to the earliest last stamp
(+ skew). Each tick takes, per stream, the message nearest in stamp if it is within max_skew_ns; otherwise the
tick is **dropped** for that stream and filled with the stream's latest message stamped before the tick (its
first message before any), marked in `filled`. Messages no tick takes (a faster
stream, or outside the clock's range) are counted as **unused**. Runs of dropped ticks longer than the gap limit
are reported as gaps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

I64 = NDArray[np.int64]


@dataclass
class StreamOrder:
    """One topic's messages after the duplicate / out-of-order pass: kept message sequence numbers by stamp."""

    topic: str
    seq: I64  # [m] sequence numbers (log order index) of the kept messages, sorted by stamp
    stamps: I64  # [m] their header stamps (ns), strictly increasing
    n_messages: int
    duplicate: int
    out_of_order: int
    duplicate_stamps: list[int] = field(default_factory=list)
    out_of_order_stamps: list[int] = field(default_factory=list)


def order_stream(topic: str, stamps_log_order: NDArray[np.integer]) -> StreamOrder:
    """Classify the stamps of one topic (in log order) and return the kept messages sorted by stamp."""
    s = np.asarray(stamps_log_order, dtype=np.int64)
    seen: set[int] = set()
    newest: int | None = None
    keep: list[int] = []
    dup: list[int] = []
    ooo: list[int] = []
    for i, v in enumerate(s.tolist()):
        if v in seen:
            dup.append(v)
            continue
        seen.add(v)
        if newest is not None and v < newest:
            ooo.append(v)
        else:
            newest = v
        keep.append(i)
    k = np.asarray(keep, dtype=np.int64)
    order = np.argsort(s[k], kind="stable")
    return StreamOrder(topic, k[order], s[k][order], int(s.size), len(dup), len(ooo), dup[:20], ooo[:20])


@dataclass
class StreamAlignment:
    """Per tick, which message of one topic is used, and the topic's counts."""

    topic: str
    seq: I64  # [n_ticks] sequence number (log order) of the message used at each tick
    stamp: I64  # [n_ticks] its header stamp
    filled: NDArray[np.bool_]  # [n_ticks] True where no message was within the skew (dropped, filled by hold)
    counts: dict[str, int]
    longest_gap: int  # longest run of consecutive dropped ticks
    gaps: list[tuple[int, int]]  # (first tick, length) of every run longer than the gap limit
    max_abs_skew_ns: int  # largest |stamp - tick| among the ticks that were not dropped
    first_stamp_ns: int
    last_stamp_ns: int

    def provenance(self) -> dict[str, Any]:
        return {
            **self.counts,
            "longest_gap_frames": self.longest_gap,
            "max_abs_skew_ns": self.max_abs_skew_ns,
            "first_stamp_ns": self.first_stamp_ns,
            "last_stamp_ns": self.last_stamp_ns,
        }


def frame_clock(streams: list[StreamOrder], period_ns: int, max_skew_ns: int, clock_index: int = 0) -> I64:
    """Tick stamps [n] (ns), every period_ns, in the phase of streams[clock_index] (the reference stream).

    t0 = the reference stream's first stamp at or after (latest first stamp of all streams - max_skew_ns), so that
    every stream has begun; the ticks run to the earliest last stamp (+ skew). Taking the phase from one stream
    (not from whichever stream starts last) keeps the reference stream's messages on the ticks.
    """
    if not streams or any(st.stamps.size == 0 for st in streams):
        return np.zeros(0, dtype=np.int64)
    ref = streams[clock_index].stamps
    latest_first = max(int(st.stamps[0]) for st in streams)
    t_end = min(int(st.stamps[-1]) for st in streams)
    later = ref[ref >= latest_first - max_skew_ns]
    if later.size == 0 or t_end + max_skew_ns < int(later[0]):
        return np.zeros(0, dtype=np.int64)
    t0 = int(later[0])
    n = (t_end + max_skew_ns - t0) // period_ns + 1
    return t0 + np.arange(n, dtype=np.int64) * np.int64(period_ns)


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """(start, length) of every run of True."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    return [(int(a), int(b - a)) for a, b in zip(starts, ends, strict=True)]


def align_stream(st: StreamOrder, ticks: I64, max_skew_ns: int, max_gap_frames: int) -> StreamAlignment:
    """Nearest-stamp assignment of one stream to the ticks; dropped ticks held from the previous message."""
    s = st.stamps
    n = ticks.size
    pos = np.searchsorted(s, ticks)  # first kept stamp >= tick
    lo = np.clip(pos - 1, 0, s.size - 1)
    hi = np.clip(pos, 0, s.size - 1)
    d_lo = np.abs(ticks - s[lo])
    d_hi = np.abs(s[hi] - ticks)
    near = np.where(d_hi < d_lo, hi, lo)
    skew = np.abs(s[near] - ticks)
    ok = skew <= max_skew_ns
    hold = np.clip(np.searchsorted(s, ticks, side="right") - 1, 0, s.size - 1)  # latest stamp <= tick (else first)
    idx = np.where(ok, near, hold)
    used = np.zeros(s.size, dtype=bool)
    used[idx[ok]] = True
    runs = _runs(~ok)
    longest = max((r[1] for r in runs), default=0)
    counts = {
        "messages": st.n_messages,
        "frames": int(n),
        "dropped": int((~ok).sum()),
        "duplicate": st.duplicate,
        "out_of_order": st.out_of_order,
        "unused": int(s.size - used.sum()),
    }
    return StreamAlignment(
        topic=st.topic,
        seq=st.seq[idx],
        stamp=s[idx],
        filled=~ok,
        counts=counts,
        longest_gap=longest,
        gaps=[r for r in runs if r[1] > max_gap_frames],
        max_abs_skew_ns=int(skew[ok].max()) if ok.any() else 0,
        first_stamp_ns=int(s[0]),
        last_stamp_ns=int(s[-1]),
    )


def segments_between_gaps(n_ticks: int, gaps: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """[start, stop) tick ranges left when every gap (first tick, length) of any stream is cut out."""
    cut = np.zeros(n_ticks, dtype=bool)
    for a, length in gaps:
        cut[a : a + length] = True
    return [(a, a + length) for a, length in _runs(~cut)]
