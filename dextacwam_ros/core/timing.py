"""Drift-free periodic schedules, rolling latency statistics and the latency monitor."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence

import numpy as np

from dextacwam_ros.core.errors import InputError, ParamError
from dextacwam_ros.core.stamp_order import RestartWatch


class PeriodicSchedule:
    """Ticks at start_ns + k * period_ns; a late wake-up skips ticks instead of shifting the grid.

    `advance(now_ns)` consumes the newest tick whose time is <= now (a wake-up up to
    `early_tolerance_ns`, default period/10, before a tick counts as that tick, with negative
    jitter). A clock jump
    backwards by more than `restart_jump_ns` (bag restart, sim time reset) re-anchors the grid at
    now and is counted in `restarts`.
    """

    def __init__(
        self,
        period_ns: int,
        start_ns: int,
        early_tolerance_ns: int | None = None,
        restart_jump_ns: int = 1_000_000_000,
    ) -> None:
        if int(period_ns) <= 0:
            raise ParamError(f"PeriodicSchedule: period_ns must be > 0, got {period_ns}")
        self.period_ns = int(period_ns)
        self.start_ns = int(start_ns)
        self.early_tolerance_ns = self.period_ns // 10 if early_tolerance_ns is None else int(early_tolerance_ns)
        if not 0 <= self.early_tolerance_ns < self.period_ns:
            raise ParamError(f"PeriodicSchedule: early_tolerance_ns must be in [0, period), got {early_tolerance_ns}")
        self._clock = RestartWatch(restart_jump_ns)
        self.tick_index = -1  # index of the last consumed tick; -1 before the first
        self.ticks = 0
        self.missed_total = 0

    def tick_time_ns(self, k: int) -> int:
        """Time of tick k on the grid."""
        return self.start_ns + k * self.period_ns

    def current_tick_ns(self) -> int:
        """Time of the last consumed tick (the tick being served)."""
        if self.tick_index < 0:
            raise InputError("PeriodicSchedule: no tick consumed yet (call advance first)")
        return self.tick_time_ns(self.tick_index)

    def next_deadline_ns(self) -> int:
        """Time of the next tick not yet consumed."""
        return self.tick_time_ns(self.tick_index + 1)

    def is_due(self, now_ns: int) -> bool:
        """True when advance(now_ns) would consume a tick (or restart the grid)."""
        return self._clock.is_restart(now_ns) or now_ns + self.early_tolerance_ns >= self.next_deadline_ns()

    @property
    def restarts(self) -> int:
        return self._clock.restarts

    def advance(self, now_ns: int) -> int:
        """Consume the tick for now; return how many ticks were skipped (0 on time, -1 if none due)."""
        now_ns = int(now_ns)
        if self._clock.observe(now_ns):
            self.start_ns = now_ns
            self.tick_index = 0
            self.ticks += 1
            return 0
        k = (now_ns + self.early_tolerance_ns - self.start_ns) // self.period_ns
        if k <= self.tick_index:
            return -1
        missed = int(k - self.tick_index - 1) if self.tick_index >= 0 else max(0, int(k))
        self.tick_index = int(k)
        self.ticks += 1
        self.missed_total += missed
        return missed

    def jitter_ns(self, now_ns: int) -> int:
        """now - time of the current tick (positive = late)."""
        return int(now_ns) - self.current_tick_ns()

    def sleep_ns(self, now_ns: int) -> int:
        """How long to wait from now until the next tick (0 if it is already due)."""
        return max(0, self.next_deadline_ns() - int(now_ns))


def summarize(values: Iterable[float] | np.ndarray, percentiles: Sequence[float] = (50.0, 95.0, 99.0)) -> dict[str, float]:
    """{count, mean, max, p<q> for each q} of the values (`p50`, `p99.9`); the statistics are NaN when there
    are none. The one percentile summary of the project's timing figures (nodes, replay, benchmarks)."""
    a = np.asarray(values if isinstance(values, np.ndarray) else np.fromiter(values, dtype=np.float64), dtype=np.float64).ravel()
    names = [f"p{q:g}" for q in percentiles]
    if a.size == 0:
        return {"count": 0.0, "mean": math.nan, "max": math.nan, **{n: math.nan for n in names}}
    ps = np.percentile(a, list(percentiles)) if names else []
    return {"count": float(a.size), "mean": float(a.mean()), "max": float(a.max()), **{n: float(v) for n, v in zip(names, ps, strict=True)}}


class RollingStats:
    """Percentiles, max and mean over the last `window` samples; non-finite samples are counted, not kept."""

    def __init__(self, window: int) -> None:
        if int(window) <= 0:
            raise ParamError(f"RollingStats: window must be > 0, got {window}")
        self.window = int(window)
        self._values: deque[float] = deque(maxlen=self.window)
        self.count = 0  # samples accepted over the lifetime
        self.nonfinite = 0

    def add(self, value: float) -> None:
        v = float(value)
        if not math.isfinite(v):
            self.nonfinite += 1
            return
        self._values.append(v)
        self.count += 1

    def extend(self, values: Iterable[float]) -> None:
        for v in values:
            self.add(v)

    def __len__(self) -> int:
        return len(self._values)

    def _pct(self, q: float) -> float:
        return summarize(self._values, (q,))[f"p{q:g}"]

    @property
    def p50(self) -> float:
        return self._pct(50.0)

    @property
    def p95(self) -> float:
        return self._pct(95.0)

    @property
    def p99(self) -> float:
        return self._pct(99.0)

    def percentile(self, q: float) -> float:
        """Percentile q (0..100) over the window; NaN when empty."""
        return self._pct(q)

    @property
    def max(self) -> float:
        return max(self._values) if self._values else math.nan

    @property
    def mean(self) -> float:
        return float(sum(self._values) / len(self._values)) if self._values else math.nan

    def summary(self, prefix: str) -> dict[str, float]:
        """{prefix.p50, .p95, .p99, .max, .mean, .count}; statistics are NaN while empty."""
        s = summarize(self._values)
        s["count"] = float(self.count)  # lifetime, not the window
        return {f"{prefix}.{k}": s[k] for k in ("p50", "p95", "p99", "max", "mean", "count")}


class LatencyMonitor:
    """Named latency stages (RollingStats, in ms) and named counters, flattened for /dextacwam/latency."""

    def __init__(self, window: int = 300, stages: Iterable[str] = (), counters: Iterable[str] = ()) -> None:
        self.window = int(window)
        self._stages: dict[str, RollingStats] = {}
        self._counters: dict[str, int] = {}
        self._gauges: dict[str, float] = {}
        for s in stages:
            self.stage(s)
        for c in counters:
            self._counters.setdefault(c, 0)

    def stage(self, name: str) -> RollingStats:
        """The stats of a stage, created empty on first use (so its keys appear in snapshots)."""
        if not name:
            raise InputError("LatencyMonitor: stage name must be non-empty")
        st = self._stages.get(name)
        if st is None:
            st = self._stages[name] = RollingStats(self.window)
        return st

    def record(self, stage: str, value_ms: float) -> None:
        self.stage(stage).add(value_ms)

    def count(self, name: str, n: int = 1) -> None:
        self._counters[name] = self._counters.get(name, 0) + int(n)

    def set_gauge(self, name: str, value: float) -> None:
        """A last-value field (e.g. a state, a queue depth)."""
        self._gauges[name] = float(value)

    def counter(self, name: str) -> int:
        return self._counters.get(name, 0)

    def snapshot(self) -> dict[str, float]:
        """Flat dict: `<stage>.p50/.p95/.p99/.max/.mean/.count`, counters and gauges by name."""
        out: dict[str, float] = {}
        for name, st in self._stages.items():
            out.update(st.summary(name))
        for name, n in self._counters.items():
            out[name] = float(n)
        out.update(self._gauges)
        return out
