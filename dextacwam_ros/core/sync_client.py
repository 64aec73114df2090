"""Idle-time simulation: the authors' synchronous client vs the asynchronous scheduler + executor.

Both run on the same executor tick grid and the same latency series; the asynchronous variant
drives the real InferenceScheduler and ChunkExecutor with "perfect" chunks cut from a smooth
reference trajectory, so its tracking error measures the latency matching itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dextacwam_ros.core import se3
from dextacwam_ros.core.chunk import Chunk
from dextacwam_ros.core.errors import InputError
from dextacwam_ros.core.executor import Accepted, ChunkExecutor, ExecStatus, ExecutorParams
from dextacwam_ros.core.pose_history import PoseHistory
from dextacwam_ros.core.scheduler import InferenceScheduler, SchedulerParams
from dextacwam_ros.layout import Layout

Array = NDArray[np.float64]

_NEVER_NS = 2**62


@dataclass
class SimResult:
    """Outcome of one simulated run."""

    ticks: int
    idle_ticks: int  # ticks with no chunk step to play (after the first chunk)
    chunks: int  # chunks played (sync) / accepted (async)
    rejected: int = 0
    skipped_steps: int = 0
    max_track_err_m: float = 0.0  # async only: max |t_cmd - t_ref(now)| once playing
    max_step_m: float = 0.0  # async only: max per-tick translation change
    latencies_ms: list[float] = field(default_factory=list)

    @property
    def idle_fraction(self) -> float:
        return self.idle_ticks / self.ticks if self.ticks else 0.0


def _check_latencies(latencies_s: Sequence[float]) -> list[float]:
    lat = [float(x) for x in latencies_s]
    if not lat or not all(math.isfinite(x) and x >= 0 for x in lat):
        raise InputError("latencies_s: expected a non-empty sequence of finite values >= 0 s")
    return lat


def simulate_sync(latencies_s: Sequence[float], layout: Layout) -> SimResult:
    """Authors' client: observe, wait for the chunk, play all L steps, repeat (one latency per cycle)."""
    lat = _check_latencies(latencies_s)
    P = layout.period_ns
    ticks = idle = 0
    for l_s in lat:
        idle_here = math.ceil(l_s * 1e9 / P)  # ticks during the inference hold the last command
        idle += idle_here
        ticks += idle_here + layout.chunk_len
    # the first inference is warm-up (nothing played yet) in both variants: not counted as idle
    first = math.ceil(lat[0] * 1e9 / P)
    return SimResult(ticks=ticks - first, idle_ticks=idle - first, chunks=len(lat))


def reference_pose(t_s: float, hand_i: int) -> Array:
    """A smooth bimanual EE reference trajectory (m, rad) used by the simulation."""
    s = 1.0 if hand_i == 0 else -1.0
    xyz = np.array([0.4 + 0.05 * math.sin(1.3 * t_s),
                    s * (0.25 + 0.04 * math.sin(0.9 * t_s + 0.5)),
                    0.3 + 0.03 * math.cos(1.1 * t_s)])
    rotvec = np.array([0.2 * math.sin(0.7 * t_s), 0.15 * math.cos(0.8 * t_s), s * 0.3 * math.sin(0.5 * t_s)])
    return se3.make_pose(se3.so3_exp(rotvec), xyz)


def reference_hand_q(t_s: float, n_q: int) -> Array:
    return 0.6 + 0.4 * np.sin(1.1 * t_s + np.linspace(0.0, 2.0, n_q))


def simulate_async(
    latencies_s: Sequence[float],
    layout: Layout,
    duration_s: float,
    exec_params: ExecutorParams | None = None,
    sched_params: SchedulerParams | None = None,
    camera_phase_ns: int | None = None,
    on_tick: Callable[[int, object], None] | None = None,
) -> SimResult:
    """Scheduler + executor on the tick grid; camera frames every period offset by camera_phase_ns.

    The scheduler is polled at every camera frame; an inference started there uses that frame's
    stamp as t_obs and lands latencies_s[i] later (cycled). on_tick(now_ns, Command) sees every tick.
    """
    lat = _check_latencies(latencies_s)
    P = layout.period_ns
    n_h = len(layout.hands)
    n_q = len(layout.hand_joint_names)
    L = layout.chunk_len
    ex = ChunkExecutor(layout, exec_params or ExecutorParams())
    sch = InferenceScheduler(layout, sched_params or SchedulerParams())
    hist = [PoseHistory(max_age_ns=3_000_000_000) for _ in range(n_h)]
    phase = P // 3 if camera_phase_ns is None else int(camera_phase_ns)
    end_ns = int(duration_s * 1e9)

    next_tick, next_frame = 0, phase
    in_flight: tuple[int, int] | None = None  # (t_obs_ns, lands_ns)
    i_lat = 0
    newest_t0: int | None = None
    res = SimResult(ticks=0, idle_ticks=0, chunks=0)
    prev_t: Array | None = None
    chunk_id = 0

    while next_tick <= end_ns:
        lands = in_flight[1] if in_flight else _NEVER_NS
        t = min(next_tick, next_frame, lands)
        if t == lands and in_flight is not None:
            t_obs = in_flight[0]
            in_flight = None
            anchors = {h: hist[i].at(t_obs, max_gap_ns=2 * P) for i, h in enumerate(layout.hands)}
            steps_s = (t_obs + np.arange(L) * P) / 1e9
            rel = np.stack([np.stack([se3.relative(anchors[h], reference_pose(ts, i)) for i, h in enumerate(layout.hands)])
                            for ts in steps_s])
            q = np.stack([reference_hand_q(ts, n_q) for ts in steps_s])
            chunk_id += 1
            r = ex.offer(Chunk(t_obs, rel, q, chunk_id, int(t)), anchors, int(t))
            sch.record_latency((t - t_obs) / 1e6)
            res.latencies_ms.append((t - t_obs) / 1e6)
            if isinstance(r, Accepted):
                newest_t0 = t_obs
        elif t == next_frame:
            for i, h in enumerate(layout.hands):
                T_meas = reference_pose(t / 1e9, i)
                hist[i].add(t, T_meas)
                ex.set_measured(h, T_meas, t)  # the robot is live for the whole simulation
            if sch.should_start(t, newest_t0, busy=in_flight is not None):
                in_flight = (t, t + int(lat[i_lat % len(lat)] * 1e9))
                i_lat += 1
            next_frame += P
        else:
            cmd = ex.tick(t)
            if on_tick is not None:
                on_tick(t, cmd)
            if cmd.status in (ExecStatus.PLAYING, ExecStatus.BLENDING, ExecStatus.HOLDING_EXHAUSTED) and cmd.T_ee is not None:
                t_cmd = cmd.T_ee[layout.hands[0]][:3, 3]
                err = float(np.linalg.norm(t_cmd - reference_pose(t / 1e9, 0)[:3, 3]))
                res.max_track_err_m = max(res.max_track_err_m, err)
                if prev_t is not None:
                    res.max_step_m = max(res.max_step_m, float(np.linalg.norm(t_cmd - prev_t)))
                prev_t = t_cmd
            next_tick += P
    c = ex.counters
    res.ticks = c["ticks"] - c["ticks_before_first_chunk"]
    res.idle_ticks = c["idle_ticks"]
    res.chunks = c["accepted"]
    res.rejected = c["rejected"]
    res.skipped_steps = c["skipped_steps"]
    return res
