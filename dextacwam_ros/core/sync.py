"""Per-stream stamp buffers, nearest-stamp lookup, 5-finger hand assembly."""

from __future__ import annotations

import bisect
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.stamp_order import StampOrder, Verdict

ItemT = TypeVar("ItemT")


class StampBuffer(Generic[ItemT]):
    """The last `capacity` (t_ns, item) of one stream, strictly increasing in t.

    Duplicates and out-of-order stamps are rejected and counted; a jump backwards of
    >= restart_jump_ns (a bag restarting) clears the buffer, is counted, and the item is kept.
    """

    def __init__(self, capacity: int, restart_jump_ns: int = 1_000_000_000) -> None:
        if int(capacity) < 1:
            raise ParamError(f"StampBuffer: capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._order = StampOrder(restart_jump_ns)
        self._items: deque[tuple[int, ItemT]] = deque(maxlen=self.capacity)

    @property
    def counts(self) -> dict[str, int]:
        """ok / duplicate / out_of_order / restart counts."""
        return dict(self._order.counts)

    def __len__(self) -> int:
        return len(self._items)

    def push(self, t_ns: int, item: ItemT) -> Verdict:
        """Add an item; return the verdict (only 'ok' and 'restart' keep it)."""
        verdict = self._order.check(int(t_ns))
        if verdict == "restart":
            self._items.clear()
        if verdict in ("ok", "restart"):
            self._items.append((int(t_ns), item))
        return verdict

    def latest(self) -> tuple[int, ItemT] | None:
        return self._items[-1] if self._items else None

    def nearest(self, t_ns: int, tol_ns: int) -> tuple[int, ItemT] | None:
        """The item whose stamp is closest to t_ns, if within tol_ns (inclusive); earlier wins a tie."""
        if not self._items:
            return None
        stamps = [t for t, _ in self._items]
        i = bisect.bisect_left(stamps, int(t_ns))
        best: tuple[int, ItemT] | None = None
        for j in (i - 1, i):
            if 0 <= j < len(stamps):
                d = abs(stamps[j] - int(t_ns))
                if d <= tol_ns and (best is None or d < abs(best[0] - int(t_ns))):
                    best = self._items[j]
        return best

    def clear(self) -> None:
        self._items.clear()


@dataclass(frozen=True)
class HandFrames(Generic[ItemT]):
    """Result of HandAssembler.assemble: frames in finger order, or why not."""

    ok: bool
    frames: tuple[ItemT, ...]
    stamps_ns: tuple[int, ...]
    reason: str  # "" when ok; else NO_DATA or OUT_OF_TOLERANCE
    missing: tuple[str, ...]  # fingers without a frame within tolerance

    @property
    def max_skew_ns(self) -> int:
        return max(self.stamps_ns) - min(self.stamps_ns) if self.stamps_ns else 0


class HandAssembler(Generic[ItemT]):
    """One StampBuffer per finger of a hand; assemble(t) picks each finger's frame nearest t."""

    def __init__(self, fingers: Sequence[str], capacity: int = 10, restart_jump_ns: int = 1_000_000_000) -> None:
        if not fingers or len(set(fingers)) != len(fingers):
            raise ParamError(f"HandAssembler: fingers must be non-empty and unique, got {list(fingers)}")
        self.fingers = tuple(fingers)
        self.buffers: dict[str, StampBuffer[ItemT]] = {f: StampBuffer(capacity, restart_jump_ns) for f in self.fingers}
        self.counts: dict[str, int] = {"assembled": 0, "incomplete": 0}

    def push(self, finger: str, t_ns: int, item: ItemT) -> Verdict:
        try:
            buf = self.buffers[finger]
        except KeyError:
            raise ParamError(f"HandAssembler.push: unknown finger {finger!r}; expected one of {self.fingers}") from None
        return buf.push(t_ns, item)

    def assemble(self, t_ns: int, tol_ns: int) -> HandFrames[ItemT]:
        """All fingers' frames within tol_ns of t_ns (default use: one frame period, 33 ms)."""
        frames: list[ItemT] = []
        stamps: list[int] = []
        missing: list[str] = []
        empty = True
        for f in self.fingers:
            b = self.buffers[f]
            empty &= len(b) == 0
            hit = b.nearest(t_ns, tol_ns)
            if hit is None:
                missing.append(f)
            else:
                stamps.append(hit[0])
                frames.append(hit[1])
        if missing:
            self.counts["incomplete"] += 1
            return HandFrames(False, (), (), "NO_DATA" if empty else "OUT_OF_TOLERANCE", tuple(missing))
        self.counts["assembled"] += 1
        return HandFrames(True, tuple(frames), tuple(stamps), "", ())

