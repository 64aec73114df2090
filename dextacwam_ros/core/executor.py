"""The 30 Hz chunk player: latency matching, one anchor per chunk, blended switches, per-tick clamps, hold.

The switch policy (core.rtc.SwitchPolicy) decides how a chunk switch is played: `blend` blends over
`blend_steps` ticks; `naive` switches at the matched step; `rtc` switches at the matched step when the
previous chunk was playing (the new chunk was guided towards it) and blends otherwise (from a frozen
command: the first chunk, after a hold; or from a blend under way), where there was no guidance target.
A blend decays the offset between where the command was going and the new chunk (docs/executor.md §5); a
switch during a blend starts from that blend's output.

Pass the *scheduled* tick time as now_ns (PeriodicSchedule.current_tick_ns()): the step played is
k = round((now - t0) / period), computed in integers, so consecutive ticks advance k by exactly one
whatever the wake-up jitter (measure that separately with PeriodicSchedule.jitter_ns).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dextacwam_ros.core import se3
from dextacwam_ros.core.chunk import Chunk, ChunkLimits, RejectReason, validate_chunk
from dextacwam_ros.core.errors import ChunkRejected, InputError, ParamError
from dextacwam_ros.core.params import build, param
from dextacwam_ros.core.rtc import SwitchPolicy, parse_switch_policy
from dextacwam_ros.core.stamp_order import RestartWatch
from dextacwam_ros.layout import Layout

Array = NDArray[np.float64]


class ExecStatus(StrEnum):
    """What the executor did on a tick."""

    NOT_READY = "NOT_READY"  # nothing measured and nothing commanded yet: no command this tick
    HOLDING_NO_CHUNK = "HOLDING_NO_CHUNK"  # no chunk played yet: holding the measured pose
    PLAYING = "PLAYING"
    BLENDING = "BLENDING"  # switching chunks: interpolating from the old command to the new chunk
    HOLDING_EXHAUSTED = "HOLDING_EXHAUSTED"  # chunks were played, none covers now: holding the last command


@dataclass
class ExecutorParams:
    """Executor parameters (executor_node ROS parameters: name = field name; core.params)."""

    blend_steps: int = param(20, "ticks over which the offset at a chunk switch decays to zero (translation, rotation, "
                                 "joints; 0: no blend)")
    max_chunk_age_s: float = param(1.5, "refuse a chunk whose observation is older than this on arrival (the tiny model on 2 CPU cores: "
                                        "obs->chunk is ~0.6-1.2 s; lower it on a GPU host)")
    max_future_s: float = param(0.2, "refuse a chunk stamped this far in the future (clock mismatch)")
    max_trans_m_per_tick: float = param(0.02, "per-arm EE translation change per tick, m (0.6 m/s at 30 Hz; clamped and counted)")
    max_rot_rad_per_tick: float = param(0.1, "per-arm EE rotation change per tick, rad (3 rad/s at 30 Hz)")
    max_hand_rad_per_tick: float = param(0.15, "per hand joint change per tick, rad (4.5 rad/s at 30 Hz)")
    max_rel_trans_m: float = param(0.5, "refuse chunks with a relative translation above this, m")
    max_rel_rot_rad: float = param(math.pi, "refuse chunks with a relative rotation above this, rad")
    hand_q_min: float | list[float] = param(-math.pi, "hand joint lower limit, rad: one value or one per hand joint "
                                            "(layout order); chunks outside are refused")
    hand_q_max: float | list[float] = param(math.pi, "hand joint upper limit, rad (as hand_q_min)")
    se3_tol: float = param(1e-3, "max deviation from a rigid transform of relative and anchor poses")
    restart_jump_s: float = param(1.0, "a clock jump backwards of at least this resets the executor (bag restart)")
    state_timeout_s: float = param(0.5, "no joint state / EE pose this long: the robot's inputs stopped; holds then "
                                   "are not counted as idle ticks")
    warmup_chunks: int = param(3, "holds before this many chunks were accepted count as warm-up (idle_ticks_warmup), "
                               "not idle ticks")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ExecutorParams:
        """Build from a dict (e.g. ROS parameters); unknown keys and bad values raise ParamError."""
        return build(cls, d)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def check(self) -> None:
        """Raise ParamError for out-of-range values."""
        if self.blend_steps < 0:
            raise ParamError(f"ExecutorParams.blend_steps must be >= 0, got {self.blend_steps}")
        if self.warmup_chunks < 0:
            raise ParamError(f"ExecutorParams.warmup_chunks must be >= 0, got {self.warmup_chunks}")
        for name in ("max_chunk_age_s", "max_trans_m_per_tick", "max_rot_rad_per_tick", "max_hand_rad_per_tick",
                     "max_rel_trans_m", "max_rel_rot_rad", "se3_tol", "restart_jump_s", "state_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParamError(f"ExecutorParams.{name} must be finite and > 0, got {v}")
        if not (math.isfinite(self.max_future_s) and self.max_future_s >= 0):
            raise ParamError(f"ExecutorParams.max_future_s must be finite and >= 0, got {self.max_future_s}")

    def limits(self, layout: Layout) -> ChunkLimits:
        """The ChunkLimits these parameters imply for the layout."""
        n_q = len(layout.hand_joint_names)
        q_min = np.asarray(self.hand_q_min, dtype=np.float64)
        q_max = np.asarray(self.hand_q_max, dtype=np.float64)
        for name, q in (("hand_q_min", q_min), ("hand_q_max", q_max)):
            if q.ndim > 1 or (q.ndim == 1 and q.shape[0] != n_q):
                raise ParamError(f"ExecutorParams.{name}: expected a scalar or {n_q} values, got shape {q.shape}")
        if np.any(np.broadcast_to(q_min, (n_q,)) > np.broadcast_to(q_max, (n_q,))):
            raise ParamError("ExecutorParams: hand_q_min > hand_q_max for some joint")
        return ChunkLimits.for_layout(
            layout,
            max_age_ns=int(self.max_chunk_age_s * 1e9),
            max_future_ns=int(self.max_future_s * 1e9),
            max_rel_trans_m=self.max_rel_trans_m,
            max_rel_rot_rad=self.max_rel_rot_rad,
            hand_q_min=np.broadcast_to(q_min, (n_q,)).copy(),
            hand_q_max=np.broadcast_to(q_max, (n_q,)).copy(),
            se3_tol=self.se3_tol,
        )


@dataclass(frozen=True)
class Accepted:
    chunk_id: int
    first_step: int  # step that would play at the offer time


@dataclass(frozen=True)
class Rejected:
    chunk_id: int
    reason: str  # a RejectReason value
    detail: str


@dataclass(frozen=True)
class SwitchSize:
    """How far apart two commands are: the largest over the hands of the translation (m) and of the rotation angle
    (rad), and the largest hand-joint difference (rad)."""

    pos_m: float
    rot_rad: float
    hand_rad: float


@dataclass(frozen=True)
class SwitchReport:
    """A chunk switch on this tick. gap: where the command was going (the old chunk's step for now, or the blend
    under way) against the new chunk's matched step, i.e. how much consecutive chunks disagree (what rtc guides
    away); jump: this tick's command (after any blend, before the per-tick clamps) against the previous tick's,
    i.e. the discontinuity the robot is asked for. Either is None when there was nothing to compare (the first
    chunk from a measured pose has no gap source that a chunk planned, and no previous command)."""

    source: str  # "playing", "blend" or "frozen" (_switch_source)
    gap: SwitchSize | None
    jump: SwitchSize | None


def switch_values(report: SwitchReport | None) -> dict[str, float]:
    """The latency-topic series of a switch (none without one): switch.{gap,jump}_{pos_m,rot_rad,hand_rad}."""
    out: dict[str, float] = {}
    if report is not None:
        for name, size in (("gap", report.gap), ("jump", report.jump)):
            if size is not None:
                out |= {f"switch.{name}_pos_m": size.pos_m, f"switch.{name}_rot_rad": size.rot_rad,
                        f"switch.{name}_hand_rad": size.hand_rad}
    return out


def _offset(a_T: Array, a_q: Array, b_T: Array, b_q: Array) -> tuple[Array, Array, Array]:
    """Command a relative to command b: per hand the world-frame translation dt [n_hands, 3] and the rotation vector
    w [n_hands, 3] (R_a = exp(w)·R_b), and the hand joints' dq (the switch blend's offset, and SwitchSize's)."""
    n_h = a_T.shape[0]
    dt = np.stack([a_T[h, :3, 3] - b_T[h, :3, 3] for h in range(n_h)])
    w = np.stack([se3.so3_log(a_T[h, :3, :3] @ b_T[h, :3, :3].T) for h in range(n_h)])
    return dt, w, a_q - b_q


def switch_size(dt: Array, w: Array, dq: Array) -> SwitchSize:
    """SwitchSize of an offset (_offset)."""
    hand = float(np.max(np.abs(dq))) if dq.size else 0.0
    return SwitchSize(float(np.linalg.norm(dt, axis=1).max()), float(np.linalg.norm(w, axis=1).max()), hand)


@dataclass(frozen=True)
class Command:
    """The executor's output for one tick; poses/joints are None only when status is NOT_READY."""

    t_ns: int
    status: ExecStatus
    T_ee: dict[str, Array] | None  # hand -> T_base_ee target
    hand_q: Array | None  # [n_hand_joints], layout.hand_joint_names order
    chunk_id: int | None
    step_index: int | None
    skipped_steps: int  # steps skipped on this tick (latency matching at a switch, or late ticks)
    clamped: bool
    blend_alpha: float  # 1.0 unless BLENDING
    switch: SwitchReport | None = None  # set on the tick of a chunk switch

    @property
    def has_command(self) -> bool:
        return self.T_ee is not None and self.hand_q is not None

    @property
    def T_left(self) -> Array | None:
        return None if self.T_ee is None else self.T_ee["left"]

    @property
    def T_right(self) -> Array | None:
        return None if self.T_ee is None else self.T_ee["right"]


@dataclass
class _Out:
    T: Array  # [n_hands, 4, 4]
    q: Array  # [n_hand_joints]

    def copy(self) -> _Out:
        return _Out(self.T.copy(), self.q.copy())


@dataclass
class _Playing:
    chunk: Chunk
    T_abs: Array  # [L, n_hands, 4, 4] = T_anchor . T_rel
    q: Array  # [L, n_hand_joints], a private copy of the chunk's hand targets
    last_step: int | None = None

    def step(self, now_ns: int, period_ns: int) -> int:
        return (int(now_ns) - self.chunk.t0_ns + period_ns // 2) // period_ns

    def at(self, k: int) -> _Out:
        k = min(max(k, 0), self.T_abs.shape[0] - 1)
        return _Out(self.T_abs[k], self.q[k])


@dataclass
class _Blend:
    """The offset between where the command was going and the new chunk at the switch, decayed to zero
    over n ticks: per hand a world-frame translation dt [n_hands, 3] and rotation vector w [n_hands, 3]
    (R_src = exp(w)·R_new), and the hand joints' dq."""

    dt: Array
    w: Array
    dq: Array
    n: int
    i: int = 0

    def apply(self, new: _Out, alpha: float) -> _Out:
        f = 1.0 - alpha
        T = new.T.copy()
        for h in range(T.shape[0]):
            T[h, :3, :3] = se3.so3_exp(f * self.w[h]) @ new.T[h, :3, :3]
            T[h, :3, 3] = new.T[h, :3, 3] + f * self.dt[h]
        return _Out(T, new.q + f * self.dq)


_MAX_QUEUED = 4


def _counter_names() -> list[str]:
    base = ["ticks", "idle_ticks", "idle_ticks_warmup", "held_inputs_stopped", "ticks_before_first_chunk", "not_ready_ticks",
            "skipped_steps", "skipped_steps_latency", "skipped_steps_late", "repeated_steps", "clamp_pose", "clamp_hand",
            "clamped_ticks", "blends", "switches_in_blend", "switches_unblended", "chunk_switches", "accepted", "rejected",
            "exhausted", "time_resets", "dropped_unplayed"]
    return base + [f"rejected.{r.value}" for r in RejectReason]


class ChunkExecutor:
    """Plays validated chunks at the tick rate; see docs/executor.md for the timing model."""

    def __init__(self, layout: Layout, params: ExecutorParams | None = None,
                 switch_policy: SwitchPolicy | str = SwitchPolicy.BLEND) -> None:
        self.layout = layout
        self.params = params or ExecutorParams()
        self.params.check()
        self.switch_policy = parse_switch_policy(switch_policy)
        self.limits = self.params.limits(layout)
        self.period_ns = layout.period_ns
        self.hands = tuple(layout.hands)
        self.n_q = len(layout.hand_joint_names)
        self.counters: dict[str, int] = {k: 0 for k in _counter_names()}
        self._clock = RestartWatch(int(self.params.restart_jump_s * 1e9))
        self._measured_T: dict[str, Array] = {}
        self._measured_q: Array | None = None
        self._measured_ns: int | None = None  # when the newest measured state arrived
        self.reset()

    # --- state -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget chunks and commands (keeps counters and measured poses)."""
        self._chunks: list[_Playing] = []
        self._playing: _Playing | None = None
        self._blend: _Blend | None = None
        self._last_out: _Out | None = None
        self._ever_played = False
        self._newest_t0_ns: int | None = None

    def _check_clock(self, now_ns: int) -> None:
        if self._clock.observe(now_ns):
            last_out = self._last_out
            self.reset()
            self._last_out = last_out  # keep holding what we last commanded
            self._ever_played = last_out is not None
            self.counters["time_resets"] += 1

    def set_measured(self, hand: str, T_base_ee: Array, now_ns: int) -> None:
        """Latest measured EE pose of an arm: the hold seed until the first chunk plays."""
        if hand not in self.hands:
            raise InputError(f"set_measured: unknown hand {hand!r}; expected one of {self.hands}")
        T = np.asarray(T_base_ee, dtype=np.float64)
        if T.shape != (4, 4) or not se3.se3_error(T) <= self.params.se3_tol:
            raise InputError(f"set_measured({hand}): T_base_ee must be a valid 4x4 SE(3) pose, got shape {T.shape}")
        self._measured_T[hand] = T.copy()
        self._note_measured(now_ns)

    def _note_measured(self, now_ns: int) -> None:
        t = int(now_ns)
        self._measured_ns = t if self._measured_ns is None else max(self._measured_ns, t)

    def set_measured_hand_q(self, q: Array, now_ns: int) -> None:
        """Latest measured hand joints [n_hand_joints] (layout order): the hand hold seed."""
        a = np.asarray(q, dtype=np.float64)
        if a.shape != (self.n_q,) or not np.all(np.isfinite(a)):
            raise InputError(f"set_measured_hand_q: expected {self.n_q} finite values, got shape {a.shape}")
        self._measured_q = a.copy()
        self._note_measured(now_ns)

    def _measured_out(self) -> _Out | None:
        if self._measured_q is None or any(h not in self._measured_T for h in self.hands):
            return None
        return _Out(np.stack([self._measured_T[h] for h in self.hands]), self._measured_q.copy())

    # --- chunks ------------------------------------------------------------------------------
    def offer(self, chunk: Chunk, anchors: Mapping[str, Array], now_ns: int) -> Accepted | Rejected:
        """Validate a chunk and compose T_abs = T_anchor . T_rel (one anchor per hand per chunk)."""
        now_ns = int(now_ns)
        self._check_clock(now_ns)
        try:
            validate_chunk(chunk, now_ns, self.limits)
            if self._newest_t0_ns is not None and chunk.t0_ns <= self._newest_t0_ns:
                raise ChunkRejected(RejectReason.NOT_NEWER.value,
                                    f"t0 {chunk.t0_ns} is not newer than the newest accepted chunk's t0 {self._newest_t0_ns}")
            T_abs = np.empty_like(np.asarray(chunk.rel_T, dtype=np.float64))
            for h_i, hand in enumerate(self.hands):
                A = anchors.get(hand)
                if A is None:
                    raise ChunkRejected(RejectReason.BAD_ANCHOR.value, f"no anchor pose for hand {hand!r}")
                A = np.asarray(A, dtype=np.float64)
                if A.shape != (4, 4) or not se3.se3_error(A) <= self.params.se3_tol:
                    raise ChunkRejected(RejectReason.BAD_ANCHOR.value, f"anchor for {hand!r} is not a valid 4x4 SE(3) pose")
                T_abs[:, h_i] = A[None] @ np.asarray(chunk.rel_T, dtype=np.float64)[:, h_i]
        except ChunkRejected as rej:
            self.counters["rejected"] += 1
            self.counters[f"rejected.{rej.reason_code}"] += 1
            return Rejected(int(chunk.chunk_id), rej.reason_code, rej.detail)
        p = _Playing(chunk, T_abs, np.array(chunk.hand_targets, dtype=np.float64))
        self._chunks.append(p)
        if len(self._chunks) > _MAX_QUEUED:  # offers without ticks: keep the newest few
            self.counters["dropped_unplayed"] += len(self._chunks) - _MAX_QUEUED
            self._chunks = self._chunks[-_MAX_QUEUED:]
        self._newest_t0_ns = int(chunk.t0_ns)
        self.counters["accepted"] += 1
        return Accepted(int(chunk.chunk_id), p.step(now_ns, self.period_ns))

    def _select(self, now_ns: int) -> _Playing | None:
        """Newest accepted chunk covering now; drop chunks it supersedes and chunks that ran out."""
        L = self.layout.chunk_len
        chosen_i = None
        for i in range(len(self._chunks) - 1, -1, -1):
            k = self._chunks[i].step(now_ns, self.period_ns)
            if 0 <= k < L:
                chosen_i = i
                break
        if chosen_i is None:
            # keep only chunks not yet started (t0 ahead of now)
            self._chunks = [c for c in self._chunks if c.step(now_ns, self.period_ns) < 0]
            return None
        chosen = self._chunks[chosen_i]
        self._chunks = self._chunks[chosen_i:]
        return chosen

    # --- ticks -------------------------------------------------------------------------------
    def tick(self, now_ns: int) -> Command:
        """The command for the tick at now_ns (the scheduled tick time)."""
        now_ns = int(now_ns)
        self._check_clock(now_ns)
        c = self.counters
        c["ticks"] += 1
        chosen = self._select(now_ns)
        if chosen is None:
            return self._hold(now_ns)

        skipped = 0
        k = chosen.step(now_ns, self.period_ns)
        switched: tuple[str, SwitchSize | None] | None = None
        if chosen is not self._playing:
            c["chunk_switches"] += 1
            skipped = max(0, k)
            c["skipped_steps_latency"] += skipped
            src, kind = self._switch_source(now_ns)
            c["switches_in_blend"] += kind == "blend"
            new = chosen.at(k)
            off = _offset(src.T, src.q, new.T, new.q) if src is not None else None
            switched = (kind, switch_size(*off) if off is not None and kind != "frozen" else None)
            self._blend = _Blend(*off, self.params.blend_steps) if off is not None and self._blends_from(kind) else None
            c["blends" if self._blend is not None else "switches_unblended"] += 1
            self._playing = chosen
        else:
            last = chosen.last_step
            if last is not None and k > last + 1:
                skipped = k - last - 1
                c["skipped_steps_late"] += skipped
            elif last is not None and k <= last:
                c["repeated_steps"] += 1
        c["skipped_steps"] += skipped
        chosen.last_step = k
        want = chosen.at(k)

        alpha = 1.0
        status = ExecStatus.PLAYING
        if self._blend is not None:
            b = self._blend
            b.i += 1
            alpha = min(1.0, b.i / b.n)
            want = b.apply(want, alpha)
            if b.i >= b.n:
                self._blend = None
            else:
                status = ExecStatus.BLENDING

        report = None
        if switched is not None:
            prev = self._last_out
            jump = switch_size(*_offset(want.T, want.q, prev.T, prev.q)) if prev is not None else None
            report = SwitchReport(switched[0], switched[1], jump)
        out, clamped = self._clamp(want)
        self._last_out = out
        self._ever_played = True
        return self._command(now_ns, status, out, chosen.chunk.chunk_id, k, skipped, clamped, alpha, report)

    def _switch_source(self, now_ns: int) -> tuple[_Out | None, str]:
        """Where the command was going at a switch: ("playing") the old chunk's step for now, ("blend") the
        blend under way advanced to now, or ("frozen") the last command / the measured pose."""
        if self._playing is not None:
            old = self._playing.at(self._playing.step(now_ns, self.period_ns))
            if self._blend is None:
                return old, "playing"
            b = self._blend
            return b.apply(old, min(1.0, (b.i + 1) / b.n)), "blend"
        return (self._last_out.copy() if self._last_out is not None else self._measured_out()), "frozen"

    def _blends_from(self, kind: str) -> bool:
        """Whether a switch from a source of this kind (_switch_source) is blended."""
        if self.params.blend_steps <= 0 or self.switch_policy is SwitchPolicy.NAIVE:
            return False
        # rtc: the new chunk was guided towards the chunk that was playing; a blend or a frozen source was not
        # what the guidance targeted
        return self.switch_policy is SwitchPolicy.BLEND or kind != "playing"

    def _clamp(self, want: _Out) -> tuple[_Out, bool]:
        prev = self._last_out if self._last_out is not None else (self._measured_out() if not self._ever_played else None)
        if prev is None:
            return want.copy(), False
        p = self.params
        T = np.empty_like(want.T)
        pose_clamped = False
        for h in range(len(self.hands)):
            T[h], cl = se3.step_towards(prev.T[h], want.T[h], p.max_trans_m_per_tick, p.max_rot_rad_per_tick)
            pose_clamped |= cl
        dq = want.q - prev.q
        hand_clamped = bool(np.any(np.abs(dq) > p.max_hand_rad_per_tick))
        q = prev.q + np.clip(dq, -p.max_hand_rad_per_tick, p.max_hand_rad_per_tick)
        if pose_clamped:
            self.counters["clamp_pose"] += 1
        if hand_clamped:
            self.counters["clamp_hand"] += 1
        if pose_clamped or hand_clamped:
            self.counters["clamped_ticks"] += 1
        return _Out(T, q), pose_clamped or hand_clamped

    def _hold(self, now_ns: int) -> Command:
        c = self.counters
        if self._playing is not None:
            c["exhausted"] += 1
            self._playing = None
            self._blend = None
        if self._ever_played and self._last_out is not None:
            # idle = starved while the robot is live (a latency miss); a hold after its state
            # stream stopped (robot stopped, bag ended) is counted apart
            stopped = self._measured_ns is None or now_ns - self._measured_ns > self.params.state_timeout_s * 1e9
            if stopped:
                c["held_inputs_stopped"] += 1
            elif c["accepted"] < self.params.warmup_chunks:
                # the first chunks from live data are still slow (cold paths in every process)
                c["idle_ticks_warmup"] += 1
            else:
                c["idle_ticks"] += 1
            return self._command(now_ns, ExecStatus.HOLDING_EXHAUSTED, self._last_out, None, None, 0, False, 1.0)
        c["ticks_before_first_chunk"] += 1
        seed = self._measured_out()
        if seed is None:
            c["not_ready_ticks"] += 1
            return Command(now_ns, ExecStatus.NOT_READY, None, None, None, None, 0, False, 1.0)
        return self._command(now_ns, ExecStatus.HOLDING_NO_CHUNK, seed, None, None, 0, False, 1.0)

    def _command(self, now_ns: int, status: ExecStatus, out: _Out, chunk_id: int | None, step: int | None,
                 skipped: int, clamped: bool, alpha: float, switch: SwitchReport | None = None) -> Command:
        return Command(
            t_ns=now_ns,
            status=status,
            T_ee={h: out.T[i].copy() for i, h in enumerate(self.hands)},
            hand_q=out.q.copy(),
            chunk_id=None if chunk_id is None else int(chunk_id),
            step_index=step,
            skipped_steps=int(skipped),
            clamped=bool(clamped),
            blend_alpha=float(alpha),
            switch=switch,
        )

    # --- reporting ---------------------------------------------------------------------------
    @property
    def playing_chunk_id(self) -> int | None:
        return None if self._playing is None else int(self._playing.chunk.chunk_id)

    @property
    def newest_t0_ns(self) -> int | None:
        return self._newest_t0_ns

    def steps_left(self, now_ns: int) -> int:
        """Steps of the newest accepted chunk still ahead of now (0 when none)."""
        if not self._chunks:
            return 0
        newest = self._chunks[-1]
        return max(0, self.layout.chunk_len - max(0, newest.step(int(now_ns), self.period_ns)))

    def snapshot(self) -> dict[str, float]:
        return {f"executor.{k}": float(v) for k, v in self.counters.items()}
