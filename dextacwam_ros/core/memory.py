"""The deployment memory window (REFERENCE §A): 4 slots, committed once per chunk period."""

from __future__ import annotations

from typing import Generic, TypeVar

from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.stamp_order import RestartWatch

ItemT = TypeVar("ItemT")


class MemoryWindow(Generic[ItemT]):
    """slots-1 committed slots + 1 live slot, oldest first.

    The first update fills every slot with the current item. Afterwards, if commit_period_ns has
    elapsed since the last commit, the current item is committed (the oldest committed slot drops
    out) and is also the live slot; otherwise only the live slot is overwritten. The result depends
    only on the sequence of stamps, so two nodes fed the same stamps hold the same slots. Time going
    backwards by restart_jump_ns or more resets the window (counted); a smaller backward step or a
    repeated stamp leaves it unchanged (counted).
    """

    def __init__(self, slots: int = 4, commit_period_ns: int = 54 * 33_333_333, restart_jump_ns: int = 1_000_000_000) -> None:
        if int(slots) < 1:
            raise ParamError(f"MemoryWindow: slots must be >= 1, got {slots}")
        if int(commit_period_ns) <= 0:
            raise ParamError(f"MemoryWindow: commit_period_ns must be > 0, got {commit_period_ns}")
        self.slots = int(slots)
        self.commit_period_ns = int(commit_period_ns)
        self._clock = RestartWatch(restart_jump_ns)
        self._committed: list[tuple[int, ItemT]] = []
        self._live: tuple[int, ItemT] | None = None
        self._last_commit_ns: int | None = None
        self.counts: dict[str, int] = {"updates": 0, "commits": 0, "resets": 0, "ignored_backwards": 0}

    def _fill(self, t_ns: int, item: ItemT) -> None:
        self._committed = [(t_ns, item)] * (self.slots - 1)
        self._live = (t_ns, item)
        self._last_commit_ns = t_ns

    def update(self, t_ns: int, item: ItemT) -> list[ItemT]:
        """Feed the current item at t_ns; return the slot items, oldest..newest."""
        t_ns = int(t_ns)
        self.counts["updates"] += 1
        restart = self._clock.observe(t_ns)
        if self._live is None or self._last_commit_ns is None:
            self._fill(t_ns, item)
        elif restart:
            self.counts["resets"] += 1
            self._fill(t_ns, item)
        elif t_ns <= self._live[0]:
            self.counts["ignored_backwards"] += 1
        elif t_ns - self._last_commit_ns >= self.commit_period_ns:
            if self.slots > 1:
                self._committed = self._committed[1:] + [(t_ns, item)]
            self._live = (t_ns, item)
            self._last_commit_ns = t_ns
            self.counts["commits"] += 1
        else:
            self._live = (t_ns, item)
        return self.items()

    def _entries(self) -> list[tuple[int, ItemT]]:
        return [] if self._live is None else self._committed + [self._live]

    def items(self) -> list[ItemT]:
        """Current slot items, oldest..newest (empty before the first update)."""
        return [it for _, it in self._entries()]

    def stamps_ns(self) -> list[int]:
        """Stamps of the current slots, oldest..newest."""
        return [t for t, _ in self._entries()]

    def reset(self) -> None:
        self._committed, self._live, self._last_commit_ns = [], None, None
        self._clock.clear()
