"""The monitor's run report, ROS-free: the command stream checked independently of the executor, the
chunks, the health history and every node's latest latency values.

Commands are judged by their stamps (the executor stamps each with its tick time): the period, the
count and the largest change per tick (a change between two commands n ticks apart counts as n ticks,
so commands this subscriber missed never look like a jump). Every store is bounded whatever the run
time: running counts and maxima, RollingStats windows, the last `max_changes` health changes per status.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from dextacwam_ros.core import se3
from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.params import param
from dextacwam_ros.core.timing import RollingStats


@dataclass
class MonitorParams:
    """monitor_node parameters."""

    record_bag: str = param("", "rosbag2 (MCAP) directory for the received messages; empty: none")
    report_file: str = param("", "JSON report path; empty: none")
    report_period_s: float = param(2.0, "the report file is rewritten this often (and at shutdown)")
    record_chunk_bytes: int = param(1 << 20, "MCAP chunk size of the recording, bytes: the writer holds one chunk "
                                    "(and its message index) in memory, and a crash loses at most that")
    drain_s: float = param(2.0, "at shutdown, the most seconds spent taking what is still queued (until nothing "
                           "came for drain_quiet_s) before the bag and the report are closed")
    drain_quiet_s: float = param(0.3, "the drain ends once no message came for this long")

    def __post_init__(self) -> None:
        if self.record_chunk_bytes < 4096:
            raise ParamError(f"record_chunk_bytes must be >= 4096, got {self.record_chunk_bytes}")
        if not (self.drain_s >= 0 and self.drain_quiet_s > 0):
            raise ParamError(f"drain_s must be >= 0 and drain_quiet_s > 0, got {self.drain_s}, {self.drain_quiet_s}")


# headline figures: (report key, node, latency key)
HEADLINE = (
    ("obs_to_chunk_ms.p50", "inference_node", "obs_to_chunk_ms.p50"),
    ("obs_to_chunk_ms.p95", "inference_node", "obs_to_chunk_ms.p95"),
    ("model_compute_ms.p50", "inference_node", "model_compute_ms.p50"),
    ("request_to_latents_ms.p50", "inference_node", "request_to_latents_ms.p50"),
    ("non_model_after_latents_ms.p50", "inference_node", "non_model_after_latents_ms.p50"),
    ("world_model_ms.p50", "inference_node", "world_model_ms.p50"),
    ("action_steps_ms.p50", "inference_node", "action_steps_ms.p50"),
    ("visual_encode_ms.p50", "inference_node", "visual_encode_ms.p50"),
    ("compress_compute_ms.p50", "compressor_node", "compress_compute_ms.p50"),
    ("tactile_to_latent_ms.p50", "inference_node", "tactile_to_latent_ms.p50"),
    ("camera_to_ingest_ms.p50", "camera_node", "camera_to_ingest_ms.p50"),
    ("tactile_to_ingest_ms.p50", "tactile_node", "tactile_to_ingest_ms.p50"),
    ("chunk_to_first_command_ms.p50", "executor_node", "chunk_to_first_command_ms.p50"),
    ("obs_to_command_ms.p50", "executor_node", "obs_to_command_ms.p50"),
    ("tick_jitter_ms.p50", "executor_node", "tick_jitter_ms.p50"),
    ("tick_jitter_ms.p99", "executor_node", "tick_jitter_ms.p99"),
    ("tick_jitter_ms.max", "executor_node", "tick_jitter_ms.max"),
    ("idle_ticks", "executor_node", "executor.idle_ticks"),
    ("idle_ticks_warmup", "executor_node", "executor.idle_ticks_warmup"),
    ("held_inputs_stopped", "executor_node", "executor.held_inputs_stopped"),
    ("skipped_steps", "executor_node", "executor.skipped_steps"),
    ("clamped_ticks", "executor_node", "executor.clamped_ticks"),
    ("chunks_rejected", "executor_node", "executor.rejected"),
    ("chunks_published", "inference_node", "chunks"),
    ("camera_dropped", "camera_node", "dropped_messages"),
)


def ticks_between(prev_ns: int | None, t_ns: int, period_ns: int) -> int:
    """Whole ticks from prev_ns to t_ns (0 for none before, or a clock that went back)."""
    return 0 if prev_ns is None else max(0, round((t_ns - prev_ns) / period_ns))


def command_gap_ticks(prev_ns: int | None, t_ns: int, period_ns: int) -> int:
    """Ticks strictly between two command stamps (0 for consecutive ticks, the first command or a clock that went
    back): the executor counts them for what it published, the monitor for what it received."""
    return max(0, ticks_between(prev_ns, t_ns, period_ns) - 1)


@dataclass
class _Stream:
    """First/last stamp, count and the previous value of one command stream."""

    first_ns: int | None = None
    last_ns: int | None = None
    count: int = 0
    prev: Any = None
    gap_ticks: int = 0  # ticks between consecutive received commands that brought none (skipped or not received)

    def ticks_since_last(self, t_ns: int, period_ns: int) -> int:
        return ticks_between(self.last_ns, t_ns, period_ns)

    def note(self, t_ns: int, value: Any, period_ns: int) -> None:
        self.gap_ticks += command_gap_ticks(self.last_ns, t_ns, period_ns)
        self.first_ns = t_ns if self.first_ns is None else self.first_ns
        self.last_ns, self.prev = t_ns, value
        self.count += 1


class RunReport:
    """Everything the monitor reports; feed it from any one thread (the caller locks)."""

    def __init__(self, period_ns: int, window: int = 10_000, max_changes: int = 20) -> None:
        self.period_ns = int(period_ns)
        self.max_changes = int(max_changes)
        self.cmd_period = RollingStats(window)
        self.chunk_period = RollingStats(window)
        self.hand = _Stream()
        self.targets: dict[str, _Stream] = {}
        self.last_chunk_ns: int | None = None
        self.chunks = 0
        self.max_step = {"trans_m": 0.0, "rot_rad": 0.0, "hand_rad": 0.0}
        self.bad_commands = 0
        self.invalid_se3 = 0
        self.recorded = 0
        self.node_values: dict[str, dict[str, str]] = {}
        self.health: dict[str, dict[str, Any]] = {}

    # -- commands -----------------------------------------------------------------------------
    def bad_command(self) -> None:
        """A command that could not be read (non-finite, not a pose): counted."""
        self.bad_commands += 1

    def target(self, topic: str, t_ns: int, T: np.ndarray) -> None:
        """One EE target (4x4) stamped with its tick time."""
        if not se3.is_valid_se3(T):
            self.invalid_se3 += 1
        s = self.targets.setdefault(topic, _Stream())
        n = s.ticks_since_last(t_ns, self.period_ns)
        if s.prev is not None and n:
            self.max_step["trans_m"] = max(self.max_step["trans_m"], float(np.linalg.norm(T[:3, 3] - s.prev[:3, 3])) / n)
            self.max_step["rot_rad"] = max(self.max_step["rot_rad"], float(se3.rotation_angle(s.prev[:3, :3].T @ T[:3, :3])) / n)
        s.note(t_ns, T, self.period_ns)

    def hand_command(self, t_ns: int, q: np.ndarray) -> bool:
        """One hand joint command stamped with its tick time; False (counted) when not finite."""
        if not np.all(np.isfinite(q)):
            self.bad_command()
            return False
        s = self.hand
        n = s.ticks_since_last(t_ns, self.period_ns)
        if s.prev is not None and s.prev.shape == q.shape and n:
            self.max_step["hand_rad"] = max(self.max_step["hand_rad"], float(np.abs(q - s.prev).max()) / n)
        if s.last_ns is not None:
            self.cmd_period.add((t_ns - s.last_ns) / 1e6)
        s.note(t_ns, q, self.period_ns)
        return True

    def chunk(self, t_obs_ns: int) -> None:
        """A chunk, by its observation time (its stamp): the period is between observations, not arrivals."""
        self.chunks += 1
        if self.last_chunk_ns is not None:
            self.chunk_period.add((t_obs_ns - self.last_chunk_ns) / 1e6)
        self.last_chunk_ns = t_obs_ns

    # -- diagnostics ----------------------------------------------------------------------------
    def latency_values(self, node: str, values: dict[str, str]) -> None:
        self.node_values[node] = values

    def status(self, name: str, level: str, message: str, t_rel_s: float) -> None:
        """One /diagnostics status: counted per level; a change of level or message is kept (the last max_changes)."""
        h = self.health.setdefault(name, {"levels": {}, "last": None, "changes": []})
        h["levels"][level] = h["levels"].get(level, 0) + 1
        if h["last"] != (level, message):
            h["changes"].append([round(t_rel_s, 3), level, message])
            del h["changes"][: -self.max_changes]
        h["last"] = (level, message)

    # -- the report -----------------------------------------------------------------------------
    def stored_items(self) -> int:
        """How many values this report holds (bounded: see the module doc)."""
        return (len(self.cmd_period) + len(self.chunk_period) + sum(len(h["changes"]) for h in self.health.values())
                + sum(len(v) for v in self.node_values.values()))

    def report(self) -> dict[str, Any]:
        s = self.hand
        span = (s.last_ns - s.first_ns) / 1e9 if s.count > 1 and s.last_ns is not None and s.first_ns is not None else 0.0
        headline = {key: _num(self.node_values.get(node, {}).get(fld)) for key, node, fld in HEADLINE}
        run = {
            "commands": s.count,
            "command_span_s": round(span, 3),
            "command_rate_hz": round((s.count - 1) / span, 3) if span > 0 else 0.0,
            "command_period_ms.p50": _num(self.cmd_period.p50),
            "command_period_ms.p99": _num(self.cmd_period.p99),
            "chunks_received": self.chunks,
            "chunk_period_ms.p50": _num(self.chunk_period.p50),
            "chunk_period_ms.max": _num(self.chunk_period.max),
            "max_step_trans_m": round(self.max_step["trans_m"], 6),
            "max_step_rot_rad": round(self.max_step["rot_rad"], 6),
            "max_step_hand_rad": round(self.max_step["hand_rad"], 6),
            # commands the executor published but this monitor did not receive: the ticks inside the received stamp
            # span without a command, less the executor's own gaps there (its skipped ticks while commanding)
            "command_gap_ticks": s.gap_ticks,
            "commands_not_received": not_received(s.gap_ticks, self.node_values.get("executor_node", {})),
            # per EE target topic: received (and recorded), and published but not received, as for the hand commands
            "ee_targets": {t: st.count for t, st in sorted(self.targets.items())},
            "ee_targets_not_received": {t: not_received(st.gap_ticks, self.node_values.get("executor_node", {}))
                                        for t, st in sorted(self.targets.items())},
            "non_finite_commands": self.bad_commands,
            "invalid_se3_commands": self.invalid_se3,
            "recorded_messages": self.recorded,
        }
        health = {name: {"levels": dict(h["levels"]), "last": list(h["last"]) if h["last"] else None,
                         "changes": [list(c) for c in h["changes"]]} for name, h in sorted(self.health.items())}
        nodes = {k: dict(v) for k, v in sorted(self.node_values.items())}
        return {"summary": headline, "run": run, "health": health, "nodes": nodes}


def not_received(gap_ticks: int, executor_values: dict[str, str]) -> int | None:
    """Hand commands the executor published that a subscriber did not receive: its gap ticks (ticks inside its
    received stamp span without a command) less the executor's `command_gap_ticks` (the same gaps in what it
    published: skipped ticks, ticks without a command). None before the executor has reported. Only an estimate
    while the executor's latest report and the commands received are not from the same moment; commands lost
    after the last one received are not visible in the stamps."""
    if "executor.ticks" not in executor_values:
        return None
    return max(0, int(gap_ticks - (_num(executor_values.get("command_gap_ticks")) or 0)))


def _num(v: Any) -> float | None:
    """A reported value as a rounded number; None when absent, not a number or NaN."""
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(f) else round(f, 3)



def advice(report: dict[str, Any]) -> list[str]:
    """What the reader of a report should know first, as sentences (the bring-up prints them after the report):
    a stack that published chunks but commanded nothing, because the executor refused every chunk."""
    summary, run = report.get("summary", {}), report.get("run", {})
    published, rejected = summary.get("chunks_published") or 0, summary.get("chunks_rejected") or 0
    if run.get("commands", 0) or not published or rejected < published:
        return []
    ex = report.get("nodes", {}).get("executor_node", {})
    too_old = _num(ex.get("rejected.TOO_OLD")) or 0
    line = f"no command: the executor refused every chunk ({rejected:g} of {published:g})"
    if too_old:
        line += (f", {too_old:g} of them as older than max_chunk_age_s on arrival (obs -> chunk p50 "
                 f"{summary.get('obs_to_chunk_ms.p50')} ms): this CPU is too slow for the model at real time; run the "
                 "stack on simulated time at a lower rate (--sim-time --rate 0.5, docs/benchmarks.md \"Slower CPUs\")")
    return [line]
