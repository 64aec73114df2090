"""Publish lateness (actual - due) statistics of a replay, bounded whatever its length."""

from __future__ import annotations

from collections import Counter, deque

import numpy as np

from dextacwam_ros.core.timing import summarize


class LatenessStats:
    """Per-message publish lateness: the lifetime count, maximum and count later than `threshold_ms`, per
    topic counts, and the percentiles over the last `window` messages (a looping replay keeps only those)."""

    def __init__(self, window: int = 100_000, threshold_ms: float = 5.0) -> None:
        self.threshold_ms = float(threshold_ms)
        self._late_ms: deque[float] = deque(maxlen=int(window))
        self.per_topic: Counter[str] = Counter()
        self.count = 0
        self.max_ms = 0.0
        self.over_threshold = 0

    def add(self, topic: str, late_ns: int) -> None:
        ms = int(late_ns) / 1e6
        self._late_ms.append(ms)
        self.per_topic[topic] += 1
        self.count += 1
        self.max_ms = ms if self.count == 1 else max(self.max_ms, ms)
        self.over_threshold += ms > self.threshold_ms

    def __len__(self) -> int:
        """Lateness values held (at most the window)."""
        return len(self._late_ms)

    def summary(self) -> dict[str, float]:
        """count, p50/p99 lateness (ms, over the window), max (ms, lifetime), median of the window's last
        10 % (it grows when the replay falls behind) and how many were later than threshold_ms."""
        base = {"count": self.count, "max_ms": self.max_ms if self.count else 0.0, "over_threshold": self.over_threshold,
                "threshold_ms": self.threshold_ms}
        if not self._late_ms:
            return {**base, "p50_ms": 0.0, "p99_ms": 0.0, "tail_p50_ms": 0.0}
        a = np.fromiter(self._late_ms, dtype=np.float64)
        s = summarize(a, (50.0, 99.0))
        tail = summarize(a[-max(1, a.size // 10):], (50.0,))
        return {**base, "p50_ms": s["p50"], "p99_ms": s["p99"], "tail_p50_ms": tail["p50"]}

    def format(self) -> str:
        s = self.summary()
        return (f"{s['count']} messages, publish lateness p50 {s['p50_ms']:.2f} ms, p99 {s['p99_ms']:.2f} ms, "
                f"max {s['max_ms']:.2f} ms, {s['over_threshold']} later than {self.threshold_ms:g} ms")
