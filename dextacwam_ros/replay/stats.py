"""Publish lateness (actual - due) statistics and the end-of-replay report."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np


@dataclass
class LatenessStats:
    """Collects per-message lateness in ns; summarises p50/p99/max (ms)."""

    late_ns: list[int] = field(default_factory=list)
    per_topic: Counter[str] = field(default_factory=Counter)

    def add(self, topic: str, late_ns: int) -> None:
        self.late_ns.append(int(late_ns))
        self.per_topic[topic] += 1

    @property
    def count(self) -> int:
        return len(self.late_ns)

    def summary(self, threshold_ms: float = 5.0) -> dict[str, float]:
        """count, p50/p99/max lateness (ms), median of the last 10 %, and how many were later than threshold_ms."""
        if not self.late_ns:
            return {"count": 0, "p50_ms": 0.0, "p99_ms": 0.0, "max_ms": 0.0, "tail_p50_ms": 0.0, "over_threshold": 0,
                    "threshold_ms": threshold_ms}
        a = np.asarray(self.late_ns, dtype=np.float64) / 1e6
        return {
            "tail_p50_ms": float(np.median(a[-max(1, a.size // 10):])),  # last 10 %: grows if the replay falls behind
            "count": int(a.size),
            "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()),
            "over_threshold": int(np.sum(a > threshold_ms)),
            "threshold_ms": threshold_ms,
        }

    def format(self, threshold_ms: float = 5.0) -> str:
        s = self.summary(threshold_ms)
        return (f"{s['count']} messages, publish lateness p50 {s['p50_ms']:.2f} ms, p99 {s['p99_ms']:.2f} ms, "
                f"max {s['max_ms']:.2f} ms, {s['over_threshold']} later than {threshold_ms:g} ms")
