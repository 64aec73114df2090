"""PeriodicSchedule, RollingStats and LatencyMonitor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.timing import LatencyMonitor, PeriodicSchedule, RollingStats

P = 33_333_333


def test_schedule_is_drift_free_over_100k_ticks_with_jitter_and_late_wakeups() -> None:
    rng = np.random.default_rng(0)
    start = 123_456_789
    s = PeriodicSchedule(P, start)
    jitter = rng.integers(0, 3_000_000, size=100_000)  # 0..3 ms late
    late = rng.random(100_000) < 0.01  # 1 % of wake-ups are 2.5 periods late
    k_expected = -1
    missed_expected = 0
    wake = start
    for i in range(100_000):
        k_target = k_expected + 1
        wake = s.tick_time_ns(k_target) + int(jitter[i]) + (int(2.5 * P) if late[i] else 0)
        missed = s.advance(wake)
        k_now = k_target + (2 if late[i] else 0)
        assert missed == k_now - k_target
        missed_expected += missed
        k_expected = k_now
        assert s.current_tick_ns() == start + k_now * P  # the grid never shifts
        assert 0 <= s.jitter_ns(wake) < P
    assert s.missed_total == missed_expected and missed_expected > 500
    assert s.ticks == 100_000 and s.restarts == 0


def test_schedule_early_wakeup_and_not_due() -> None:
    s = PeriodicSchedule(P, 0)
    assert s.advance(0) == 0 and s.current_tick_ns() == 0
    assert not s.is_due(P // 2)
    assert s.advance(P // 2) == -1  # nothing due: tick 0 already served
    assert s.is_due(P - 1000)
    assert s.advance(P - 1000) == 0 and s.jitter_ns(P - 1000) == -1000
    assert s.sleep_ns(P + 10) == P - 10


def test_schedule_restarts_when_the_clock_jumps_back() -> None:
    s = PeriodicSchedule(P, 50 * 10**9)
    s.advance(50 * 10**9 + 10 * P)
    assert s.advance(5 * 10**9) == 0 and s.restarts == 1
    assert s.current_tick_ns() == 5 * 10**9
    assert s.advance(5 * 10**9 + P) == 0
    with pytest.raises(ParamError):
        PeriodicSchedule(0, 0)


def test_rolling_stats_match_numpy_over_the_window() -> None:
    rng = np.random.default_rng(1)
    vals = rng.exponential(10.0, size=500)
    st = RollingStats(200)
    st.extend(vals)
    st.add(math.nan)
    w = vals[-200:]
    assert st.p50 == pytest.approx(np.percentile(w, 50))
    assert st.p95 == pytest.approx(np.percentile(w, 95))
    assert st.p99 == pytest.approx(np.percentile(w, 99))
    assert st.max == pytest.approx(w.max()) and st.mean == pytest.approx(w.mean())
    assert st.count == 500 and st.nonfinite == 1 and len(st) == 200
    s = st.summary("x_ms")
    assert set(s) == {f"x_ms.{k}" for k in ("p50", "p95", "p99", "max", "mean", "count")}
    assert s["x_ms.p95"] == pytest.approx(np.percentile(w, 95))
    assert all(math.isnan(v) for k, v in RollingStats(3).summary("e").items() if k != "e.count")


def test_latency_monitor_snapshot_is_flat_and_has_declared_fields() -> None:
    m = LatencyMonitor(window=10, stages=["obs_to_chunk_ms", "tick_jitter_ms"], counters=["idle_ticks"])
    for v in range(20):
        m.record("obs_to_chunk_ms", float(v))
    m.count("dropped.camera", 3)
    m.count("idle_ticks")
    m.set_gauge("executor.state", 2)
    snap = m.snapshot()
    assert snap["obs_to_chunk_ms.p50"] == pytest.approx(14.5)
    assert snap["obs_to_chunk_ms.max"] == 19.0 and snap["obs_to_chunk_ms.count"] == 20.0
    assert math.isnan(snap["tick_jitter_ms.p50"])
    assert snap["dropped.camera"] == 3.0 and snap["idle_ticks"] == 1.0 and snap["executor.state"] == 2.0
