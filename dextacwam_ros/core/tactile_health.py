"""Fingertip tactile health (REFERENCE §A): blank fill, unavailable, recovery, frozen, stale."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dextacwam_ros.core.errors import InputError, ParamError
from dextacwam_ros.core.params import param
from dextacwam_ros.core.stamp_order import RestartWatch


class HealthState(IntEnum):
    """Finger/hand state; a larger value is worse (the worst finger decides the hand)."""

    OK = 0
    DEGRADED = 1  # short blank run filled with the last good frame
    WAITING = 2  # no live frame yet (up to max_blank_before_first blanks, or nothing received)
    FROZEN = 3  # identical frames for more than frozen_frames frames
    STALE = 4  # no message for more than stale_timeout_ns
    UNAVAILABLE = 5  # long blank run, or too many blanks before the first live frame


USABLE = (HealthState.OK, HealthState.DEGRADED)

# diagnostic_msgs/DiagnosticStatus levels: OK=0, WARN=1, ERROR=2, STALE=3
_DIAG_LEVEL = {HealthState.OK: 0, HealthState.DEGRADED: 1, HealthState.WAITING: 1, HealthState.FROZEN: 2,
               HealthState.STALE: 3, HealthState.UNAVAILABLE: 2}


def diagnostic_level(state: HealthState) -> int:
    """DiagnosticStatus level byte for a health state."""
    return _DIAG_LEVEL[HealthState(state)]


@dataclass(frozen=True)
class FingerHealthParams:
    """Per-finger health thresholds (in frames at the sensor rate, and ns)."""

    max_fill: int = 5  # blanks inside a live stream filled with the last good frame
    max_blank_before_first: int = 15
    recover_frames: int = 3  # consecutive live frames to leave UNAVAILABLE / FROZEN / STALE
    frozen_frames: int = 30  # identical consecutive live frames beyond this -> FROZEN (0 = off)
    stale_timeout_ns: int = 500_000_000  # longer than ingestion may wait behind the model worker
    restart_jump_ns: int = 1_000_000_000

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FingerHealthParams:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ParamError(f"FingerHealthParams: unknown parameter(s) {unknown}; known: {sorted(names)}")
        kw = {}
        for k, v in d.items():
            if isinstance(v, bool) or not float(v).is_integer() or int(v) < 0:
                raise ParamError(f"FingerHealthParams.{k}: expected an integer >= 0, got {v!r}")
            kw[k] = int(v)
        p = cls(**kw)
        if p.recover_frames < 1 or p.stale_timeout_ns <= 0:
            raise ParamError("FingerHealthParams: recover_frames must be >= 1 and stale_timeout_ns > 0")
        return p


class FingerHealth:
    """State machine of one fingertip stream, updated at the sensor rate."""

    def __init__(self, params: FingerHealthParams | None = None) -> None:
        self.params = params or FingerHealthParams()
        self.counts: dict[str, int] = {"frames": 0, "blank": 0, "filled": 0, "frozen": 0, "resets": 0, "stale_events": 0}
        self._first_query_ns: int | None = None
        self._clock = RestartWatch(self.params.restart_jump_ns)
        self._reset()

    def _reset(self) -> None:
        self._state = HealthState.WAITING
        self._ever_live = False
        self._blank_run = 0
        self._blanks_before_first = 0
        self._live_run = 0
        self._identical_run = 0
        self._prev_live: NDArray[Any] | None = None
        self._last_good: NDArray[Any] | None = None
        self._last_msg_ns: int | None = None
        self._last_rx_ns: int | None = None

    @property
    def blank_run(self) -> int:
        return self._blank_run

    @property
    def last_msg_ns(self) -> int | None:
        return self._last_msg_ns

    def update(self, t_ns: int, frame: NDArray[Any], rx_ns: int | None = None) -> tuple[NDArray[Any] | None, HealthState]:
        """Feed one frame stamped t_ns; return (frame to use or None, state). A blank frame is all zeros.

        rx_ns: arrival time on the clock later passed to state_at (defaults to t_ns); give it when
        message stamps and the node clock can differ (bag stamps replayed on wall time).
        """
        a = np.asarray(frame)
        if a.ndim not in (2, 3) or a.size == 0:
            raise InputError(f"tactile frame: expected a non-empty HxW (or HxWx1) image, got shape {a.shape}")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise InputError("tactile frame: contains non-finite values")
        p = self.params
        t_ns = int(t_ns)
        if self._clock.observe(t_ns):
            self.counts["resets"] += 1
            self._reset()
        if self._last_msg_ns is not None and t_ns - self._last_msg_ns > p.stale_timeout_ns:
            self.counts["stale_events"] += 1
            self._state = HealthState.STALE  # resuming after silence: recover like an outage
            self._live_run = 0
        self._last_msg_ns = t_ns if self._last_msg_ns is None else max(self._last_msg_ns, t_ns)
        self._last_rx_ns = t_ns if rx_ns is None else int(rx_ns)
        self.counts["frames"] += 1

        if not a.any():
            self.counts["blank"] += 1
            self._live_run = 0
            self._blank_run += 1
            if not self._ever_live:
                self._blanks_before_first += 1
                if self._blanks_before_first > p.max_blank_before_first:
                    self._state = HealthState.UNAVAILABLE
                elif self._state != HealthState.UNAVAILABLE:
                    self._state = HealthState.WAITING
                return None, self._state
            if self._state in (HealthState.UNAVAILABLE, HealthState.FROZEN, HealthState.STALE):
                return None, self._state
            if self._blank_run <= p.max_fill:
                self._state = HealthState.DEGRADED
                self.counts["filled"] += 1
                return self._last_good, self._state
            self._state = HealthState.UNAVAILABLE
            return None, self._state

        self._blank_run = 0
        self._live_run += 1
        if self._prev_live is not None and self._prev_live.shape == a.shape and np.array_equal(self._prev_live, a):
            self._identical_run += 1
        else:
            self._identical_run = 0
        self._prev_live = a.copy()
        if p.frozen_frames and self._identical_run >= p.frozen_frames:
            if self._state != HealthState.FROZEN:
                self.counts["frozen"] += 1
            self._state = HealthState.FROZEN
            self._live_run = 0
            return None, self._state
        if self._state in (HealthState.UNAVAILABLE, HealthState.FROZEN, HealthState.STALE) and self._live_run < p.recover_frames:
            return None, self._state
        self._state = HealthState.OK
        self._ever_live = True
        self._last_good = self._prev_live
        return self._last_good, self._state

    def state_at(self, now_ns: int) -> HealthState:
        """State including the message timeout at now_ns."""
        now_ns = int(now_ns)
        if self._first_query_ns is None:
            self._first_query_ns = now_ns
        last = self._last_rx_ns if self._last_rx_ns is not None else self._first_query_ns
        if now_ns - last > self.params.stale_timeout_ns:
            return max(HealthState.STALE, self._state)
        return self._state

    def detail(self, now_ns: int) -> dict[str, str]:
        return {
            "state": self.state_at(now_ns).name,
            "blank_run": str(self._blank_run),
            "identical_run": str(self._identical_run),
            "age_ms": "none" if self._last_rx_ns is None else f"{(int(now_ns) - self._last_rx_ns) / 1e6:.1f}",
            **{k: str(v) for k, v in self.counts.items()},
        }


class HandHealth:
    """The fingers of one hand; the worst finger decides the hand state."""

    def __init__(
        self,
        fingers: Sequence[str],
        params: FingerHealthParams | Mapping[str, FingerHealthParams] | None = None,
    ) -> None:
        self.fingers = tuple(fingers)
        if not self.fingers or len(set(self.fingers)) != len(self.fingers):
            raise ParamError(f"HandHealth: fingers must be non-empty and unique, got {list(fingers)}")
        if isinstance(params, Mapping):
            unknown = sorted(set(params) - set(self.fingers))
            if unknown:
                raise ParamError(f"HandHealth: params for unknown finger(s) {unknown}; fingers are {self.fingers}")
            per = {f: params.get(f, FingerHealthParams()) for f in self.fingers}
        else:
            per = {f: params or FingerHealthParams() for f in self.fingers}
        self.finger: dict[str, FingerHealth] = {f: FingerHealth(per[f]) for f in self.fingers}

    def update(
        self, finger: str, t_ns: int, frame: NDArray[Any], rx_ns: int | None = None
    ) -> tuple[NDArray[Any] | None, HealthState]:
        try:
            fh = self.finger[finger]
        except KeyError:
            raise InputError(f"HandHealth.update: unknown finger {finger!r}; expected one of {self.fingers}") from None
        return fh.update(t_ns, frame, rx_ns)

    def state(self, now_ns: int) -> HealthState:
        return max(fh.state_at(now_ns) for fh in self.finger.values())

    def worst_finger(self, now_ns: int) -> str:
        return max(self.fingers, key=lambda f: int(self.finger[f].state_at(now_ns)))

    def usable(self, now_ns: int) -> bool:
        return self.state(now_ns) in USABLE

    def detail(self, now_ns: int) -> dict[str, str]:
        """Flat key/value detail for a DiagnosticStatus: `<finger>.<field>`."""
        out = {"state": self.state(now_ns).name, "worst_finger": self.worst_finger(now_ns)}
        for f, fh in self.finger.items():
            out.update({f"{f}.{k}": v for k, v in fh.detail(now_ns).items()})
        return out


@dataclass
class TactileIngestParams:
    """tactile_node parameters (`health.*` configure every fingertip's FingerHealth)."""

    transport: str = param("auto", "'raw' (mono8 Image), 'compressed' (CompressedImage) or 'auto' (both)",
                           choices=("raw", "compressed", "auto"))
    finger_sync_tol_s: float = param(0.016, "max stamp spread of the five fingers of one published stack")


@dataclass
class HealthParamsS:
    """tactile_node `health.<field>`: FingerHealthParams with the timeout in seconds."""

    max_fill: int = param(FingerHealthParams.max_fill, "blank frames inside a live stream filled with the last good frame")
    max_blank_before_first: int = param(FingerHealthParams.max_blank_before_first, "blanks before the first good frame -> unavailable")
    recover_frames: int = param(FingerHealthParams.recover_frames, "consecutive live frames needed to recover")
    frozen_frames: int = param(FingerHealthParams.frozen_frames, "identical consecutive frames -> FROZEN (0: off)")
    stale_timeout_s: float = param(FingerHealthParams.stale_timeout_ns / 1e9, "no frame for this long -> STALE (longer than "
                                   "ingestion may wait behind the model worker)")

    def to_params(self) -> FingerHealthParams:
        return FingerHealthParams(max_fill=self.max_fill, max_blank_before_first=self.max_blank_before_first,
                                  recover_frames=self.recover_frames, frozen_frames=self.frozen_frames,
                                  stale_timeout_ns=int(self.stale_timeout_s * 1e9))
