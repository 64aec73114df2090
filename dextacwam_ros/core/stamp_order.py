"""Per-stream stamp ordering: duplicates, out-of-order frames and source restarts."""

from __future__ import annotations

from typing import Literal

Verdict = Literal["ok", "duplicate", "out_of_order", "restart"]


class StampOrder:
    """Accept strictly increasing stamps; a jump backwards of >= restart_jump_ns is a restart.

    A restart (a bag looping, a driver restarting) is accepted and resets the order, so the
    stream resumes; smaller backward steps and repeated stamps are rejected.
    """

    def __init__(self, restart_jump_ns: int = 1_000_000_000) -> None:
        self.restart_jump_ns = int(restart_jump_ns)
        self.last_ns: int | None = None
        self.counts: dict[str, int] = {"ok": 0, "duplicate": 0, "out_of_order": 0, "restart": 0}

    def check(self, t_ns: int) -> Verdict:
        verdict: Verdict
        if self.last_ns is None or t_ns > self.last_ns:
            verdict = "ok"
        elif t_ns == self.last_ns:
            verdict = "duplicate"
        elif self.last_ns - t_ns >= self.restart_jump_ns:
            verdict = "restart"
        else:
            verdict = "out_of_order"
        if verdict in ("ok", "restart"):
            self.last_ns = t_ns
        self.counts[verdict] += 1
        return verdict
