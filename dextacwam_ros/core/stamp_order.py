"""Time going backwards: the one restart detector (RestartWatch) and per-stream stamp ordering (StampOrder).

A bag looping, a driver restarting or a simulated clock reset moves a stream's stamps (or a node's clock)
back by a large step; every class that keeps time-ordered state resets it when RestartWatch says so.
"""

from __future__ import annotations

from typing import Literal

Verdict = Literal["ok", "duplicate", "out_of_order", "restart"]


class RestartWatch:
    """Notices a time at least `restart_jump_ns` before the newest time seen (a restart), and counts them."""

    def __init__(self, restart_jump_ns: int = 1_000_000_000) -> None:
        self.restart_jump_ns = int(restart_jump_ns)
        self.newest_ns: int | None = None
        self.restarts = 0

    def is_restart(self, t_ns: int) -> bool:
        """Whether t_ns would be a restart (a query: nothing is recorded)."""
        return self.newest_ns is not None and self.newest_ns - int(t_ns) >= self.restart_jump_ns

    def observe(self, t_ns: int) -> bool:
        """Record t_ns; True (counted) when it is a restart: the newest time starts again from t_ns."""
        t = int(t_ns)
        if self.is_restart(t):
            self.restarts += 1
            self.newest_ns = t
            return True
        self.newest_ns = t if self.newest_ns is None else max(self.newest_ns, t)
        return False

    def clear(self) -> None:
        """Forget the newest time (the owner's state was reset by other means)."""
        self.newest_ns = None


class StampOrder:
    """Accept strictly increasing stamps; a jump backwards of >= restart_jump_ns is a restart.

    A restart (a bag looping, a driver restarting) is accepted and resets the order, so the
    stream resumes; smaller backward steps and repeated stamps are rejected.
    """

    def __init__(self, restart_jump_ns: int = 1_000_000_000) -> None:
        self._watch = RestartWatch(restart_jump_ns)
        self.counts: dict[str, int] = {"ok": 0, "duplicate": 0, "out_of_order": 0, "restart": 0}

    @property
    def restart_jump_ns(self) -> int:
        return self._watch.restart_jump_ns

    @property
    def last_ns(self) -> int | None:
        """The newest accepted stamp."""
        return self._watch.newest_ns

    def check(self, t_ns: int) -> Verdict:
        last = self._watch.newest_ns
        verdict: Verdict
        if self._watch.observe(t_ns):
            verdict = "restart"
        elif last is None or t_ns > last:
            verdict = "ok"
        elif t_ns == last:
            verdict = "duplicate"
        else:
            verdict = "out_of_order"
        self.counts[verdict] += 1
        return verdict
