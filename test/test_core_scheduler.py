"""InferenceScheduler start rule, cold start, and the async-vs-sync idle simulation."""

from __future__ import annotations

import numpy as np
import pytest

from dextacwam_ros.core.errors import InputError, ParamError
from dextacwam_ros.core.executor import ExecutorParams
from dextacwam_ros.core.scheduler import InferenceScheduler, SchedulerParams
from dextacwam_ros.core.sync_client import simulate_async, simulate_sync
from dextacwam_ros.layout import load_layout

LAY = load_layout()
P = LAY.period_ns
L = LAY.chunk_len


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scheduler_keeps_the_executor_fed_for_random_latency_traces(seed: int) -> None:
    """Zero idle ticks whenever two consecutive latencies fit in the chunk minus the margin."""
    rng = np.random.default_rng(seed)
    lat = rng.uniform(0.05, 0.45, size=300)
    spikes = rng.random(300) < 0.1
    lat[spikes] = rng.uniform(0.5, 0.75, size=int(spikes.sum()))  # occasional slow inferences
    res = simulate_async(lat, LAY, duration_s=25.0)
    assert res.chunks > 20 and res.rejected == 0
    assert res.idle_ticks == 0
    assert res.skipped_steps > 0  # latency matching is active
    assert res.max_track_err_m < 2e-3  # plays the step for "now" (camera phase P/3 -> < 1 step)


def test_latency_beyond_half_a_chunk_does_starve_and_is_counted() -> None:
    res = simulate_async([0.97], LAY, duration_s=12.0, exec_params=ExecutorParams(max_chunk_age_s=1.2))
    assert res.idle_ticks > 0  # 2 x 0.97 s > 1.8 s chunk: unavoidable with one model in flight


def test_async_removes_the_idle_time_of_the_synchronous_client() -> None:
    lat = [0.3] * 40
    sync = simulate_sync(lat, LAY)
    asyn = simulate_async(lat, LAY, duration_s=sync.ticks * P / 1e9)
    per_cycle = int(np.ceil(0.3 * 1e9 / P))
    assert sync.idle_ticks == per_cycle * 39  # the first inference is warm-up in both
    assert sync.idle_fraction > 0.1
    assert asyn.idle_ticks == 0


def test_cold_start_uses_the_configured_estimate_until_measured() -> None:
    s = InferenceScheduler(LAY, SchedulerParams(cold_start_latency_s=0.8, min_samples=3, percentile=95.0, safety_factor=1.25))
    assert not s.calibrated and s.latency_estimate_ns() == 800_000_000
    s.record_latency(20.0)  # a fast first sample must not make the scheduler start too late
    s.record_latency(25.0)
    assert s.latency_estimate_ns() == 800_000_000
    s.record_latency(30.0)
    assert s.calibrated
    assert s.latency_estimate_ns() == pytest.approx(np.percentile([20, 25, 30], 95) * 1.25 * 1e6, rel=1e-6)
    assert s.expected_skip_steps() == 1
    with pytest.raises(InputError):
        s.record_latency(float("nan"))


def test_should_start_rules_no_chunk_deadline_cadence_busy_min_period() -> None:
    p = SchedulerParams(cold_start_latency_s=0.5, margin_steps=6, min_replan_period_s=0.3, max_replan_period_s=0.9)
    s = InferenceScheduler(LAY, p)
    assert not s.should_start(0, None, busy=True)
    assert s.should_start(0, None, busy=False) and s.last_reason == "no_chunk"  # recorded as a start
    assert s.counters["starts"] == 1 and s.counters["starts_no_chunk"] == 1
    assert not s.should_start(int(0.2e9), None, busy=False)  # min replan period
    t0 = int(0.1e9)
    deadline = t0 + (L - 6) * P - int(0.5e9)
    assert s.start_deadline_ns(t0) == deadline
    assert not s.should_start(int(0.5e9), t0, busy=False)
    assert s.should_start(int(0.9e9), t0, busy=False) and s.last_reason == "cadence"
    assert not s.should_start(int(1.0e9), t0, busy=False)  # the cadence start was recorded
    # a large latency estimate moves the deadline before the cadence time
    s2 = InferenceScheduler(LAY, SchedulerParams(cold_start_latency_s=1.2, max_replan_period_s=0.0))
    s2.started(0)
    t = s2.start_deadline_ns(t0)
    assert not s2.should_start(t - 1, t0, busy=False)
    assert s2.should_start(t, t0, busy=False, record=False) and s2.last_reason == "deadline"
    assert s2.should_start(t, t0, busy=False, record=False)  # a pure query changes nothing
    s2.started(t)
    assert s2.counters["starts_deadline"] == 1 and s2.counters["starts"] == 2
    assert not s2.should_start(t + 1, t0, busy=False)


def test_scheduler_params_from_dict_validates() -> None:
    assert SchedulerParams.from_dict({"margin_steps": 4}).margin_steps == 4
    with pytest.raises(ParamError, match="unknown"):
        SchedulerParams.from_dict({"margin": 4})
    with pytest.raises(ParamError, match="safety_factor"):
        SchedulerParams.from_dict({"safety_factor": 0.5})
