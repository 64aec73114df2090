"""Which tactile capture answers a compressor request (ROS-free).

A capture is the newest left/right stack pair within `pair_tol_s` of each other, with a joint state
near its stamp (the hand pose). A request means "the next fresh capture": a pair already compressed,
older than `max_age_s` or without its joint state is retried (ingestion may still be catching up
after the model workers had the CPU) until the request has waited `request_wait_s`; then it is
refused with the reason named and counted.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from dextacwam_ros.core.observation import ObservationIncomplete, newest_pair
from dextacwam_ros.core.params import param
from dextacwam_ros.core.stamp_order import Verdict
from dextacwam_ros.core.sync import StampBuffer


@dataclass
class CaptureParams:
    """compressor_node: which capture a request is answered with."""

    mode: str = param("on_request", "'on_request' (compress when the inference node asks) or 'continuous' "
                      "(every new capture, up to max_rate_hz)", choices=("on_request", "continuous"))
    max_rate_hz: float = param(10.0, "continuous mode: at most this many captures compressed per second")
    max_age_s: float = param(0.3, "a tactile capture older than this is not compressed (STALE)")
    joint_tol_s: float = param(0.05, "max |joint_state - tactile| stamp difference for the hand pose")
    request_wait_s: float = param(0.3, "a request waits this long for a fresh capture and its joint state "
                                  "(ingestion catching up after a chunk)")
    pair_tol_s: float = param(0.016, "max stamp difference of the left and right stacks compressed together")


@dataclass
class Capture:
    """Both hands' stacks of one capture and the hands' joints at its stamp."""

    t_ns: int                  # the capture stamp (newest of the pair): the latents' stamp, t_obs
    stacks: list[np.ndarray]   # per hand [5, H, W] uint8
    q_hands: np.ndarray        # hand joints of every hand, layout order


class CaptureRefused(Exception):
    """No capture can answer the request: `counter` is the count's name, `component` the health entry."""

    def __init__(self, counter: str, component: str, message: str) -> None:
        super().__init__(message)
        self.counter, self.component = counter, component


class CaptureSelector:
    """The compressor's buffered stacks and joint states; pick() chooses the capture for a request."""

    def __init__(self, hands: list[str], params: CaptureParams, stack_capacity: int = 8, joint_capacity: int = 60) -> None:
        self.hands = list(hands)
        self.p = params
        self._lock = threading.Lock()
        self.stacks = {h: StampBuffer[np.ndarray](stack_capacity) for h in self.hands}
        self.joints = StampBuffer[np.ndarray](joint_capacity)
        self._done_ns = -1

    def push_stack(self, hand: str, t_ns: int, stack: np.ndarray) -> Verdict:
        with self._lock:
            return self.stacks[hand].push(t_ns, stack)

    def push_joints(self, t_ns: int, q: np.ndarray) -> Verdict:
        with self._lock:
            return self.joints.push(t_ns, q)

    def done(self, t_ns: int) -> None:
        """The capture at t_ns was compressed: a later request needs a newer one."""
        with self._lock:
            self._done_ns = max(self._done_ns, int(t_ns))

    def pick(self, now_ns: int, final: bool) -> Capture | None:
        """The capture to compress now; None: retry (not final, it may still be in flight);
        CaptureRefused when final and none qualifies."""
        with self._lock:
            try:
                t, matched = newest_pair([self.stacks[h] for h in self.hands], self.hands, int(self.p.pair_tol_s * 1e9))
            except ObservationIncomplete as exc:
                return self._retry_or(final, f"{exc.stream}.{exc.reason.lower()}", exc.stream, f"cannot compress: {exc}")
            jt = self.joints.nearest(t, int(self.p.joint_tol_s * 1e9))
            fresh = t > self._done_ns
        if not fresh:
            return self._retry_or(final, "no_new_stacks", "tactile", "no new tactile capture since the last latents")
        age = now_ns - t
        if age > self.p.max_age_s * 1e9:
            return self._retry_or(final, "stale", "tactile", f"newest tactile stacks are {age / 1e6:.0f} ms old")
        if jt is None:
            return self._retry_or(final, "no_hand_pose", "tactile", "no joint state near the tactile stamp (hand pose unknown)")
        return Capture(t, [m.item for m in matched], jt[1])

    @staticmethod
    def _retry_or(final: bool, counter: str, component: str, message: str) -> None:
        if final:
            raise CaptureRefused(counter, component, message)
        return None
