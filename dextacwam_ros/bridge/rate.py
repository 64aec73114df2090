"""Per-key rate limit of what the bridge accepts from Zenoh: a token bucket per key (ROS-free).

A key may burst up to `max_rate_hz` samples at once and then sustain `max_rate_hz`; a sample beyond that is
refused (the caller drops, counts and reports it). The stack's own streams run at the layout's 30 Hz or
less, so the default leaves them a wide margin while a flood costs no more than a dictionary lookup.
"""

from __future__ import annotations

import threading


class RateGate:
    def __init__(self, max_rate_hz: float) -> None:
        """max_rate_hz <= 0: no limit."""
        self.rate = float(max_rate_hz)
        self._lock = threading.Lock()  # Zenoh delivers samples on several threads
        self._tokens: dict[str, tuple[float, float]] = {}  # key -> (tokens, time of the last update)

    def allow(self, key: str, now_s: float) -> bool:
        if self.rate <= 0:
            return True
        with self._lock:
            tokens, last = self._tokens.get(key, (self.rate, now_s))
            tokens = min(self.rate, tokens + max(0.0, now_s - last) * self.rate)
            ok = tokens >= 1.0
            self._tokens[key] = (tokens - 1.0 if ok else tokens, now_s)
            return ok
