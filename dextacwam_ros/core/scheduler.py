"""When the inference node starts the next inference, from its own measured obs -> chunk latency quantile."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from dextacwam_ros.core.errors import InputError, ParamError
from dextacwam_ros.core.params import build, param
from dextacwam_ros.core.stamp_order import RestartWatch
from dextacwam_ros.core.timing import RollingStats
from dextacwam_ros.layout import Layout


@dataclass
class SchedulerParams:
    """Inference scheduling (inference_node parameters `scheduler.<field>`)."""

    cold_start_latency_s: float = param(1.0, "latency estimate before min_samples latencies are measured")
    min_samples: int = param(3, "measured latencies needed before the estimate replaces the cold-start value")
    window: int = param(20, "recent obs -> chunk latencies kept for the estimate")
    percentile: float = param(90.0, "latency estimate = this percentile of the recent obs -> chunk latencies x safety_factor")
    safety_factor: float = param(1.0, "latency estimate = the percentile of the recent latencies x this (1: the quantile itself)")
    margin_steps: int = param(4, "the new chunk must land with at least this many steps of the current one left "
                              "(the margin added to the latency estimate)")
    min_replan_period_s: float = param(0.3, "never start two inferences closer together than this")
    max_replan_period_s: float = param(0.9, "start at least this often (0: only when the deadline requires it)")
    restart_jump_s: float = param(1.0, "a clock jump backwards of at least this resets the scheduler (bag restart)")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SchedulerParams:
        """Build from a dict (e.g. ROS parameters); unknown keys and bad values raise ParamError."""
        return build(cls, d)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def check(self) -> None:
        if not (math.isfinite(self.cold_start_latency_s) and self.cold_start_latency_s > 0):
            raise ParamError(f"SchedulerParams.cold_start_latency_s must be > 0, got {self.cold_start_latency_s}")
        if self.min_samples < 1 or self.window < self.min_samples:
            raise ParamError(f"SchedulerParams: need 1 <= min_samples <= window, got {self.min_samples}, {self.window}")
        if not 0 < self.percentile <= 100:
            raise ParamError(f"SchedulerParams.percentile must be in (0, 100], got {self.percentile}")
        if not self.safety_factor >= 1.0:
            raise ParamError(f"SchedulerParams.safety_factor must be >= 1, got {self.safety_factor}")
        if self.margin_steps < 0:
            raise ParamError(f"SchedulerParams.margin_steps must be >= 0, got {self.margin_steps}")
        if not (self.min_replan_period_s >= 0 and self.max_replan_period_s >= 0):
            raise ParamError("SchedulerParams: replan periods must be >= 0")
        if self.max_replan_period_s and self.max_replan_period_s < self.min_replan_period_s:
            raise ParamError("SchedulerParams: max_replan_period_s < min_replan_period_s")


class InferenceScheduler:
    """Start rule: not busy, >= min_replan_period since the last start, and one of
    (a) no chunk yet, (b) now >= t0 + (L - margin_steps) * period - latency_estimate (deadline),
    (c) >= max_replan_period since the last start (regular replanning, so chunks overlap).

    latency_estimate = safety_factor (1) * p90 of the last `window` (20) measured obs -> chunk latencies
    (the chunk's origin t0 -> the chunk available), or cold_start_latency_s until min_samples are
    measured: a slow phase raises the estimate within a few chunks and moves the start earlier, so it
    eats into the margin instead of starving the executor. should_start() records the start when it
    returns True (record=False: a pure query, then call started(now_ns) yourself); call
    record_chunk(t0_ns, available_ns) when the chunk is published: it records the latency and counts
    the chunk as late (`chunks_late`) when the previous chunk no longer covered its arrival, i.e. the
    executor had run out (available_ns >= t0_prev + (L - 1/2) * period).
    """

    def __init__(self, layout: Layout, params: SchedulerParams | None = None) -> None:
        self.params = params or SchedulerParams()
        self.params.check()
        self.period_ns = layout.period_ns
        self.chunk_len = layout.chunk_len
        self._lat = RollingStats(self.params.window)
        self._last_start_ns: int | None = None
        self._clock = RestartWatch(int(self.params.restart_jump_s * 1e9))
        self._prev_t0_ns: int | None = None  # origin of the newest recorded chunk (the one the executor plays)
        self.last_reason = ""
        self.counters: dict[str, int] = {"starts": 0, "starts_deadline": 0, "starts_cadence": 0,
                                         "starts_no_chunk": 0, "resets": 0, "chunks": 0, "chunks_late": 0}

    # --- latency -----------------------------------------------------------------------------
    def record_latency(self, ms: float) -> None:
        """One measured latency in ms (observation -> chunk available), without a chunk (e.g. a warm-up run)."""
        v = float(ms)
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"record_latency: latency must be finite and >= 0 ms, got {ms!r}")
        self._lat.add(v)

    def record_chunk(self, t0_ns: int, available_ns: int) -> bool:
        """A chunk with origin t0_ns became available at available_ns: record its latency; True (and counted
        in `chunks_late`) when the previous chunk no longer covered available_ns (the executor ran out)."""
        t0, avail = int(t0_ns), int(available_ns)
        if avail < t0:
            raise InputError(f"record_chunk: available_ns {avail} is before the chunk's origin t0_ns {t0}")
        self.record_latency((avail - t0) / 1e6)
        prev = self._prev_t0_ns
        if prev is not None and t0 <= prev:
            prev = None  # the clock went back (bag restart): nothing was playing on this clock
        late = prev is not None and 2 * (avail - prev) >= (2 * self.chunk_len - 1) * self.period_ns
        self._prev_t0_ns = t0
        self.counters["chunks"] += 1
        self.counters["chunks_late"] += int(late)
        return late

    @property
    def calibrated(self) -> bool:
        """True once min_samples latencies are measured (the cold-start estimate is no longer used)."""
        return len(self._lat) >= self.params.min_samples

    def latency_estimate_ns(self) -> int:
        """Conservative latency used for the start deadline."""
        if not self.calibrated:
            return int(self.params.cold_start_latency_s * 1e9)
        return int(self._lat.percentile(self.params.percentile) * self.params.safety_factor * 1e6)

    def expected_skip_steps(self) -> int:
        """Steps of a new chunk expected to have elapsed when it lands (ceil(median latency / period))."""
        lat_ns = self._lat.p50 * 1e6 if self.calibrated else self.params.cold_start_latency_s * 1e9
        return int(math.ceil(lat_ns / self.period_ns))

    def start_deadline_ns(self, chunk_t0_ns: int) -> int:
        """Latest start time for a chunk with origin chunk_t0_ns to be replaced with margin."""
        return int(chunk_t0_ns) + (self.chunk_len - self.params.margin_steps) * self.period_ns - self.latency_estimate_ns()

    # --- decision ----------------------------------------------------------------------------
    def should_start(self, now_ns: int, current_chunk_t0_ns: int | None, busy: bool, record: bool = True) -> bool:
        """Whether to start an inference now; with record=True a True answer counts as started at now_ns."""
        now_ns = int(now_ns)
        p = self.params
        if self._clock.observe(now_ns) and self._last_start_ns is not None:
            self._last_start_ns = None  # the clock went back (bag restart)
            self.counters["resets"] += 1
        self.last_reason = ""
        if busy:
            return False
        since = None if self._last_start_ns is None else now_ns - self._last_start_ns
        if since is not None and since < int(p.min_replan_period_s * 1e9):
            return False
        if current_chunk_t0_ns is None:
            self.last_reason = "no_chunk"
        elif now_ns >= self.start_deadline_ns(current_chunk_t0_ns):
            self.last_reason = "deadline"
        elif p.max_replan_period_s > 0 and (since is None or since >= int(p.max_replan_period_s * 1e9)):
            self.last_reason = "cadence"
        if self.last_reason and record:
            self.started(now_ns)
        return bool(self.last_reason)

    def started(self, now_ns: int) -> None:
        """Record that an inference started at now_ns (reason from the last should_start)."""
        self._last_start_ns = int(now_ns)
        self.counters["starts"] += 1
        if self.last_reason:
            self.counters[f"starts_{self.last_reason}"] += 1

    def snapshot(self) -> dict[str, float]:
        """Counters (`scheduler.<name>`, incl. chunks / chunks_late), the estimate and the expected skip."""
        out = {f"scheduler.{k}": float(v) for k, v in self.counters.items()}
        out["scheduler.latency_estimate_ms"] = self.latency_estimate_ns() / 1e6
        out["scheduler.expected_skip_steps"] = float(self.expected_skip_steps())
        out["scheduler.calibrated"] = float(self.calibrated)
        return out
