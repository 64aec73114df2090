"""Real-time chunking (RTC, Black et al. 2025, arXiv 2506.07339): the ROS-free maths.

The guided sampler itself is `dextacwam_ros.model.rtc_sampler`; this module holds what it needs
from the executor side: the soft prefix mask W (d / s / H), the delay d from a measured latency,
the re-anchoring of the previous chunk's leftover relative poses onto the new chunk's anchor, the
guidance target in normalised action space, the parameters (`RTCParams`, `SwitchParams`, `SwitchPolicy`)
and `PrefixGuide`, which remembers the chunk being played and builds the guidance for the next one.

Symbols: H = chunk length (54), s = steps between the origins of the previous and the new chunk
(the new chunk's step 0 is the previous chunk's step s), d = inference delay in steps (the new
chunk's steps 0 … d−1 elapse while it is computed). Constraint d ≤ s ≤ H − d.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from dextacwam_ros.core import se3
from dextacwam_ros.core.errors import InputError, ParamError
from dextacwam_ros.core.params import param
from dextacwam_ros.layout import Layout

Array = NDArray[np.float64]

MASK_SCHEDULES = ("exp", "linear", "ones", "zeros")
# how a chunk is tied to the leftover prefix (docs/executor.md §14.3, §14.6): "inpaint" (default, measured better
# with the shipped model) or "guidance" (Black et al.'s vector-Jacobian guidance)
RTC_METHODS = ("inpaint", "guidance")
_CEIL_TOL = 1e-9  # latency/period = 2.0000000001 from float rounding is 2 steps, not 3


class RTCParamError(ParamError):
    """An RTC parameter (β, s, d, H, schedule, switch policy, latency) is invalid; the message names it."""


class SwitchPolicy(StrEnum):
    """How the stack goes from one chunk to the next (docs/executor.md §14.5)."""

    NAIVE = "naive"  # switch at the matched step, no blend
    BLEND = "blend"  # the executor's blend over `blend_steps` ticks (docs/executor.md §5)
    RTC = "rtc"  # guided sampling of the new chunk against the previous chunk's leftover prefix


def parse_switch_policy(value: object, name: str = "switch_policy") -> SwitchPolicy:
    """'naive' | 'blend' | 'rtc' (case and surrounding blanks ignored) -> SwitchPolicy; RTCParamError otherwise."""
    allowed = [p.value for p in SwitchPolicy]
    if isinstance(value, SwitchPolicy):
        return value
    if not isinstance(value, str):
        raise RTCParamError(f"{name}: got {type(value).__name__} {value!r}; expected one of {allowed}")
    key = value.strip().lower()
    for p in SwitchPolicy:
        if p.value == key:
            return p
    raise RTCParamError(f"{name}: {value!r} is not a switch policy; expected one of {allowed}")


@dataclass(frozen=True)
class SwitchParams:
    """The chunk switch policy: ONE parameter, read by the inference node and the executor node alike
    (params/stack.yaml sets it once, under `/**`)."""

    switch_policy: str = param(
        "blend", "chunk switch: naive (switch at the matched step), blend (executor blends over blend_steps ticks), "
        "rtc (the inference node inpaints the new chunk against the playing chunk's leftover; the executor "
        "switches without blending)", choices=tuple(p.value for p in SwitchPolicy))

    def __post_init__(self) -> None:
        object.__setattr__(self, "switch_policy", parse_switch_policy(self.switch_policy).value)

    @property
    def policy(self) -> SwitchPolicy:
        return SwitchPolicy(self.switch_policy)


def _int_param(name: str, value: object, lo: int | None = None) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise RTCParamError(f"{name}: got {type(value).__name__} {value!r}; expected an int")
    v = int(value)
    if lo is not None and v < lo:
        raise RTCParamError(f"{name} = {v}; expected >= {lo}")
    return v


def check_horizon(H: int, s: int, d: int) -> tuple[int, int, int]:
    """Validate H ≥ 1, s ≥ 1, d ≥ 0 and d ≤ s ≤ H − d; return them as ints. RTCParamError names the violation."""
    H = _int_param("H (chunk length)", H, 1)
    s = _int_param("s (execution horizon)", s, 1)
    d = _int_param("d (delay steps)", d, 0)
    if d > s:
        raise RTCParamError(f"d (delay steps) = {d} > s (execution horizon) = {s}; RTC needs d <= s <= H - d")
    if s > H - d:
        raise RTCParamError(
            f"s (execution horizon) = {s} > H - d = {H} - {d} = {H - d}; RTC needs d <= s <= H - d"
        )
    return H, s, d


def soft_mask(H: int, s: int, d: int, schedule: str = "exp") -> Array:
    """Prefix weights W [H] (float64) for guiding the new chunk towards the previous chunk's leftover.

    exp (REFERENCE F, the paper's): W_i = 1 for i < d; W_i = c_i·(e^{c_i} − 1)/(e − 1) with
    c_i = (H − s − i)/(H − s − d + 1) for d ≤ i < H − s; W_i = 0 for i ≥ H − s.
    linear: c_i on the middle band; ones: 1 for all i < H − s; zeros: 1 for i < d only (hard prefix).
    """
    H, s, d = check_horizon(H, s, d)
    if schedule not in MASK_SCHEDULES:
        raise RTCParamError(f"schedule: {schedule!r} is not a mask schedule; expected one of {list(MASK_SCHEDULES)}")
    i = np.arange(H, dtype=np.float64)
    end = H - s  # the previous chunk has no action for i >= H - s
    w = np.zeros(H, dtype=np.float64)
    w[:d] = 1.0
    band = (i >= d) & (i < end)
    if schedule in ("exp", "linear"):
        c = (end - i[band]) / (end - d + 1)
        w[band] = c * np.expm1(c) / (math.e - 1.0) if schedule == "exp" else c
    elif schedule == "ones":
        w[band] = 1.0
    return w


class DelaySteps(NamedTuple):
    """d from a measured latency: `steps` (clipped), `raw` = ceil(latency/period), `clipped` = raw was out of range."""

    steps: int
    raw: int
    clipped: bool


def delay_steps(latency_s_quantile: float, period_s: float, max_steps: int | None = None) -> DelaySteps:
    """d = ceil(latency / period) from a measured latency quantile (e.g. the scheduler's p95 estimate), clipped
    to [0, max_steps] (None: no upper bound); `clipped` flags an estimate the mask cannot honour (d > s or
    d > H − s), which a node reports as a diagnostic."""
    lat, per = float(latency_s_quantile), float(period_s)
    if not math.isfinite(per) or per <= 0:
        raise RTCParamError(f"period_s = {period_s!r}; expected a finite value > 0")
    if not math.isfinite(lat) or lat < 0:
        raise RTCParamError(f"latency_s_quantile = {latency_s_quantile!r}; expected a finite value >= 0 (measured)")
    raw = max(0, math.ceil(lat / per - _CEIL_TOL))
    if max_steps is None:
        return DelaySteps(raw, raw, False)
    hi = _int_param("max_steps", max_steps, 0)
    return DelaySteps(min(raw, hi), raw, raw > hi)


@dataclass(frozen=True)
class RTCParams:
    """RTC settings (inference_node parameters `rtc.<field>` for beta, max_delay, schedule, method). method: inpaint
    or guidance (docs/executor.md §14.3, §14.6); beta: guidance weight clip β, method guidance only (5 for the
    deployed 5 flow steps, as Kinetix; LeRobot: 10 for 10 steps); execution_horizon: nominal s
    (27 steps = the scheduler's 0.9 s cadence at 30 Hz); max_delay: the largest d used (a larger measured d is
    clipped and flagged); schedule: mask schedule; chunk_len: H."""

    beta: float = param(5.0, "RTC guidance weight clip beta, method guidance only (Kinetix: 5 for 5 flow steps, LeRobot: "
                        "10 for 10; 0: no guidance)")
    execution_horizon: int = 27
    max_delay: int = param(20, "largest RTC delay d in steps; a larger measured delay is clipped and counted "
                           "(rtc.delay_clipped)")
    schedule: str = param("exp", "RTC soft mask schedule", choices=MASK_SCHEDULES)
    method: str = param("inpaint", "how RTC ties the new chunk to the leftover prefix: inpaint (soft-mask "
                        "replacement while sampling, then the mask-weighted mix with the exact leftover; no extra "
                        "compute) or guidance (one vector-Jacobian product per flow step, clipped at beta)",
                        choices=RTC_METHODS)
    chunk_len: int = 54

    def __post_init__(self) -> None:
        b = self.beta
        if isinstance(b, bool) or not isinstance(b, (int, float, np.floating, np.integer)):
            raise RTCParamError(f"beta: got {type(b).__name__} {b!r}; expected a float >= 0")
        if not math.isfinite(float(b)) or float(b) < 0:
            raise RTCParamError(f"beta = {b!r}; expected a finite value >= 0 (0 disables guidance)")
        object.__setattr__(self, "beta", float(b))
        if self.method not in RTC_METHODS:
            raise RTCParamError(f"method: {self.method!r} is not an RTC method; expected one of {list(RTC_METHODS)}")
        if self.schedule not in MASK_SCHEDULES:
            raise RTCParamError(f"schedule: {self.schedule!r} is not a mask schedule; expected one of "
                                f"{list(MASK_SCHEDULES)}")
        H = _int_param("chunk_len", self.chunk_len, 1)
        s = _int_param("execution_horizon", self.execution_horizon, 1)
        m = _int_param("max_delay", self.max_delay, 0)
        if s > H:
            raise RTCParamError(f"execution_horizon = {s} > chunk_len = {H}")
        if m > min(s, H - s):
            raise RTCParamError(
                f"max_delay = {m} > min(execution_horizon, chunk_len - execution_horizon) = min({s}, {H - s}); "
                "RTC needs d <= s <= H - d"
            )
        object.__setattr__(self, "chunk_len", H)
        object.__setattr__(self, "execution_horizon", s)
        object.__setattr__(self, "max_delay", m)

    def delay(self, latency_s_quantile: float, period_s: float, s: int | None = None) -> DelaySteps:
        """d for the measured latency, clipped to min(max_delay, s, H − s) (s: the actual horizon, default nominal)."""
        s = self.execution_horizon if s is None else _int_param("s (execution horizon)", s, 1)
        if s > self.chunk_len:
            raise RTCParamError(f"s (execution horizon) = {s} > chunk_len = {self.chunk_len}")
        return delay_steps(latency_s_quantile, period_s, max(0, min(self.max_delay, s, self.chunk_len - s)))

    def mask(self, d: int, s: int | None = None) -> Array:
        """soft_mask(chunk_len, s, d, schedule) with s defaulting to the nominal execution horizon."""
        return soft_mask(self.chunk_len, self.execution_horizon if s is None else s, d, self.schedule)


def _check_anchor(name: str, T: Array) -> Array:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise InputError(f"{name}: shape {T.shape}; expected (4, 4)")
    if not se3.is_valid_se3(T, 1e-6):
        raise InputError(f"{name}: not a rigid transform (SE(3) error {se3.se3_error(T):.2e})")
    return T


def reanchor_prefix(prev_rel9: Array, T_prev_anchor: Array, T_new_anchor: Array) -> Array:
    """One arm's leftover rel9 poses [k, 9] (relative to the previous chunk's anchor) -> [k, 9] relative to the
    new anchor: T_abs = T_prev_anchor·T_rel, T_rel_new = inv(T_new_anchor)·T_abs. The 6D rotation is
    decoded by Gram–Schmidt (as the executor does), so the output is the rotation the executor would play."""
    rel = np.asarray(prev_rel9, dtype=np.float64)
    if rel.ndim != 2 or rel.shape[1] != 9:
        raise InputError(f"prev_rel9: shape {rel.shape}; expected [k, 9]")
    T_prev = _check_anchor("T_prev_anchor", T_prev_anchor)
    T_new = _check_anchor("T_new_anchor", T_new_anchor)
    if rel.shape[0] == 0:
        return rel.copy()
    try:
        T_rel = se3.rel9_to_matrix(rel)
    except se3.PoseError as exc:
        raise InputError(f"prev_rel9: {exc}") from exc
    T_abs = se3.compose(T_prev, T_rel)
    return se3.matrix_to_rel9(se3.compose(se3.inv(T_new), T_abs))


def _check_anchors(name: str, T: Array, n_hands: int) -> Array:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (n_hands, 4, 4):
        raise InputError(f"{name}: shape {T.shape}; expected ({n_hands}, 4, 4), hands in layout order")
    return T


def reanchor_action_prefix(prev_actions_raw: Array, T_prev: Array, T_new: Array, layout: Layout) -> Array:
    """Raw (denormalised) action rows [k, action_width] -> the same rows with each `{hand}_rel_pose` block
    re-expressed relative to the new anchor (T_prev, T_new: [n_hands, 4, 4] in layout order); every other
    block (force, arm_joints, hand_targets, state) is copied unchanged."""
    a = np.asarray(prev_actions_raw, dtype=np.float64)
    width = layout.action.width
    if a.ndim != 2 or a.shape[1] != width:
        raise InputError(f"prev_actions_raw: shape {a.shape}; expected [k, {width}]")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise InputError(f"prev_actions_raw[{bad[0]}, {bad[1]}] is not finite")
    n = len(layout.hands)
    Tp, Tn = _check_anchors("T_prev", T_prev, n), _check_anchors("T_new", T_new, n)
    out = a.copy()
    for h, hand in enumerate(layout.hands):
        sl = layout.action.slice(f"{hand}_rel_pose")
        out[:, sl] = reanchor_prefix(a[:, sl], Tp[h], Tn[h])
    return out


def rtc_target(
    prev_actions_raw: Array,
    s: int,
    T_prev: Array,
    T_new: Array,
    layout: Layout,
    normalize: Callable[[Array], Array],
    clip: float = 0.0,
) -> Array:
    """Guidance target Y [H, A] (float32, normalised action space) for a new chunk starting s steps after the
    previous one: rows 0 … H−s−1 are the previous chunk's rows s … H−1, re-anchored and normalised as rows of
    an [H, A] chunk (`normalize`, e.g. NormStats.normalize_chunk); rows H−s … H−1 are 0 (soft_mask gives them
    weight 0).

    clip > 0 bounds Y to ±clip, the range the policy clips its own outputs to. A dimension the training data
    barely moved (the stats' spread floor, 1e-3: e.g. the rotation of an arm that keeps its orientation) maps
    a re-anchoring change of 0.01 to 20 normalised units; unclipped, such a target pulls every dimension of
    the chunk through the guidance's vector-Jacobian product towards a value the policy never outputs."""
    return normalised_target(rtc_leftover(prev_actions_raw, s, T_prev, T_new, layout), layout, normalize, clip)


def rtc_leftover(prev_actions_raw: Array, s: int, T_prev: Array, T_new: Array, layout: Layout) -> Array:
    """The previous chunk's rows s … H−1 (raw, denormalised [H, A]), re-anchored onto T_new: [H − s, A] float64,
    row i what the executor plays at the new chunk's step i while the previous chunk lasts."""
    a = np.asarray(prev_actions_raw, dtype=np.float64)
    H = layout.chunk_len
    if a.ndim != 2 or a.shape[0] != H:
        raise InputError(f"prev_actions_raw: shape {a.shape}; expected [{H}, {layout.action.width}]")
    s = _int_param("s (execution horizon)", s, 1)
    if s > H:
        raise RTCParamError(f"s (execution horizon) = {s} > H = {H}")
    return reanchor_action_prefix(a[s:], T_prev, T_new, layout)


def normalised_target(left: Array, layout: Layout, normalize: Callable[[Array], Array], clip: float = 0.0) -> Array:
    """rtc_leftover's rows [k, A] as the guidance target Y [H, A] (float32, normalised; rows k … H−1 are 0),
    clipped to ±clip when clip > 0 (rtc_target)."""
    H = layout.chunk_len
    left = np.asarray(left, dtype=np.float64)
    if left.ndim != 2 or left.shape[0] > H:
        raise InputError(f"leftover: shape {left.shape}; expected [k <= {H}, A]")
    s, A = H - left.shape[0], left.shape[1]
    y = np.zeros((H, A), dtype=np.float32)
    if left.shape[0]:
        # normalised as a whole chunk, so row i gets the stats of step i (per-step stats) of the new chunk
        full = np.concatenate([left, np.broadcast_to(left[-1:], (s, A))]) if s else left
        yn = np.asarray(normalize(full), dtype=np.float32)
        if yn.shape != (H, A):
            raise InputError(f"normalize returned shape {yn.shape}; expected {(H, A)}")
        y[: left.shape[0]] = yn[: left.shape[0]]
    if clip > 0:
        np.clip(y, -clip, clip, out=y)
    return y


class Guidance(NamedTuple):
    """What the guided sampler needs for one new chunk: target rows [H − s, A] (normalised float32, row i for the
    new chunk's step i), weights W [H], the horizon s and the delay d (`delay.steps`; `delay.clipped` flags a
    measured delay the mask could not honour); leftover: the same rows raw and unclipped [H − s, A] (float64,
    re-anchored), which method inpaint mixes into the chunk (`mix_leftover`)."""

    target: NDArray[np.float32]
    weights: Array
    s: int
    delay: DelaySteps
    leftover: Array


def mix_leftover(actions_raw: Array, leftover: Array, weights: Array) -> Array:
    """Method inpaint's last step, in raw action space: rows i < k of actions_raw [H, A] become
    W_i·leftover_i + (1 − W_i)·actions_i (leftover [k, A], the re-anchored rows the executor is playing; W [H]
    with W_i = 0 for i ≥ k); rows k … H−1 are unchanged. The frozen rows (W = 1) are then exactly the commands
    the previous chunk plays at those times, whatever the policy's clip did to the model's own sample."""
    a = np.array(actions_raw, dtype=np.float64)
    left = np.asarray(leftover, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    H, k = a.shape[0], left.shape[0]
    if a.ndim != 2 or left.ndim != 2 or left.shape[1] != a.shape[1] or k > H:
        raise InputError(f"mix_leftover: actions {a.shape}, leftover {left.shape}; expected [H, A] and [k <= H, A]")
    if w.shape != (H,) or not np.all(np.isfinite(w)) or (w < 0).any() or (w > 1).any() or (w[k:] != 0).any():
        raise InputError(f"mix_leftover: weights need shape ({H},), values in [0, 1] and 0 from row {k} on")
    a[:k] = w[:k, None] * left + (1.0 - w[:k, None]) * a[:k]
    return a


class PrefixGuide:
    """The RTC bookkeeping of the inference side: the chunk the executor is playing (its raw actions, origin t0
    and per-hand anchors) and, for the next observation, the guidance against its still-to-execute prefix.

    remember(...) after each published chunk; guidance(t0, anchors, delay_s) for the next one returns None (with
    `last_reason`) when there is nothing to guide against: no previous chunk ("no_previous"), a clock that went
    back ("restart", which forgets it) or a previous chunk with no step left at t0 ("no_leftover"). `counters`
    counts each outcome and the clipped delays.
    """

    REASONS = ("guided", "no_previous", "restart", "no_leftover", "delay_clipped")

    def __init__(self, layout: Layout, params: RTCParams, normalize: Callable[[Array], Array],
                 target_clip: float = 0.0) -> None:
        if params.chunk_len != layout.chunk_len:
            raise RTCParamError(f"RTCParams.chunk_len = {params.chunk_len}; the layout's chunk is {layout.chunk_len}")
        self.layout = layout
        self.params = params
        self.normalize = normalize
        self.target_clip = float(target_clip)  # rtc_target's clip: the policy's action_clip
        self.period_ns = layout.period_ns
        self.counters: dict[str, int] = {k: 0 for k in self.REASONS}
        self.last_reason = ""
        self.reset()

    def reset(self) -> None:
        self._prev: tuple[Array, int, Array] | None = None

    def remember(self, actions_raw: Array, t0_ns: int, anchors: Array) -> None:
        """The chunk just published (raw, denormalised [H, A]; t0; anchors [n_hands, 4, 4]): the next one's target."""
        a = np.asarray(actions_raw, dtype=np.float64)
        H, A = self.layout.chunk_len, self.layout.action.width
        if a.shape != (H, A):
            raise InputError(f"actions_raw: shape {a.shape}; expected ({H}, {A})")
        T = _check_anchors("anchors", anchors, len(self.layout.hands))
        self._prev = (a.copy(), int(t0_ns), T.copy())

    def guidance(self, t0_ns: int, anchors: Array, delay_s: float) -> Guidance | None:
        """Guidance for a new chunk with origin t0_ns and anchors [n_hands, 4, 4], d from the measured delay_s."""
        if self._prev is None:
            return self._none("no_previous")
        prev, t0_prev, T_prev = self._prev
        H, P = self.layout.chunk_len, self.period_ns
        s = (int(t0_ns) - t0_prev + P // 2) // P  # the new chunk's step 0 is the previous chunk's step s
        if s < 1:
            self.reset()
            return self._none("restart")
        if s >= H:
            return self._none("no_leftover")
        d = self.params.delay(delay_s, P / 1e9, s)
        if d.clipped:
            self.counters["delay_clipped"] += 1
        left = rtc_leftover(prev, s, T_prev, anchors, self.layout)
        y = normalised_target(left, self.layout, self.normalize, self.target_clip)[: H - s]
        self.counters["guided"] += 1
        self.last_reason = "guided"
        return Guidance(y, soft_mask(H, s, d.steps, self.params.schedule), s, d, left)

    def _none(self, reason: str) -> None:
        self.counters[reason] += 1
        self.last_reason = reason
        return None


__all__ = [
    "MASK_SCHEDULES",
    "RTC_METHODS",
    "DelaySteps",
    "Guidance",
    "PrefixGuide",
    "RTCParamError",
    "RTCParams",
    "SwitchParams",
    "SwitchPolicy",
    "check_horizon",
    "delay_steps",
    "parse_switch_policy",
    "reanchor_action_prefix",
    "mix_leftover",
    "normalised_target",
    "reanchor_prefix",
    "rtc_leftover",
    "rtc_target",
    "soft_mask",
]
