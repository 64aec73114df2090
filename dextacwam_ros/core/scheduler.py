"""When the inference node starts the next inference, from its own measured latency."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from dextacwam_ros.core.errors import InputError, ParamError
from dextacwam_ros.core.timing import RollingStats
from dextacwam_ros.layout import Layout


@dataclass
class SchedulerParams:
    """Inference scheduling parameters (ROS parameter names = field names)."""

    cold_start_latency_s: float = 1.0  # latency assumed until min_samples latencies are measured
    min_samples: int = 3
    window: int = 50  # latencies kept for the estimate
    percentile: float = 95.0
    safety_factor: float = 1.25
    margin_steps: int = 6  # the new chunk must land with at least this many steps of the current one left
    min_replan_period_s: float = 0.3  # never start two inferences closer together than this
    max_replan_period_s: float = 0.9  # start at least this often (0 = only when the deadline requires it)
    restart_jump_s: float = 1.0  # clock jump backwards that resets the scheduler (bag restart)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SchedulerParams:
        """Build from a dict (e.g. ROS parameters); unknown keys and bad values raise ParamError."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(fields))
        if unknown:
            raise ParamError(f"SchedulerParams: unknown parameter(s) {unknown}; known: {sorted(fields)}")
        kw: dict[str, Any] = {}
        for name, value in d.items():
            try:
                if name in ("min_samples", "window", "margin_steps"):
                    if isinstance(value, bool) or not float(value).is_integer():
                        raise ValueError
                    kw[name] = int(value)
                else:
                    kw[name] = float(value)
            except (TypeError, ValueError) as exc:
                raise ParamError(f"SchedulerParams.{name}: expected a number, got {value!r}") from exc
        p = cls(**kw)
        p.check()
        return p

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

    latency_estimate = safety_factor * p95 of the last `window` measured latencies (start of an
    inference -> its chunk published), or cold_start_latency_s until min_samples are measured.
    should_start() records the start when it returns True (record=False: a pure query, then call
    started(now_ns) yourself); call record_latency(ms) when the chunk is published.
    """

    def __init__(self, layout: Layout, params: SchedulerParams | None = None) -> None:
        self.params = params or SchedulerParams()
        self.params.check()
        self.period_ns = layout.period_ns
        self.chunk_len = layout.chunk_len
        self._lat = RollingStats(self.params.window)
        self._last_start_ns: int | None = None
        self.last_reason = ""
        self.counters: dict[str, int] = {"starts": 0, "starts_deadline": 0, "starts_cadence": 0,
                                         "starts_no_chunk": 0, "resets": 0}

    # --- latency -----------------------------------------------------------------------------
    def record_latency(self, ms: float) -> None:
        """One measured latency in ms: inference start (observation) -> chunk published."""
        v = float(ms)
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"record_latency: latency must be finite and >= 0 ms, got {ms!r}")
        self._lat.add(v)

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
        if self._last_start_ns is not None and self._last_start_ns - now_ns >= int(p.restart_jump_s * 1e9):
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
        out = {f"scheduler.{k}": float(v) for k, v in self.counters.items()}
        out["scheduler.latency_estimate_ms"] = self.latency_estimate_ns() / 1e6
        out["scheduler.expected_skip_steps"] = float(self.expected_skip_steps())
        out["scheduler.calibrated"] = float(self.calibrated)
        return out
