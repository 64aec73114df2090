"""The deployment memory window: the model's memory slots picked as training picks them (docs/training.md)."""

from __future__ import annotations

import bisect
from typing import Generic, TypeVar

from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.stamp_order import RestartWatch

ItemT = TypeVar("ItemT")


class MemoryWindow(Generic[ItemT]):
    """`slots` items, oldest first, `spacing_ns` apart and ending with the newest one.

    Training (`dataset.chunks.memory_indices`, uniform) gives the model, for an observation at frame t, the frames
    t - (slots - 1) * 54, ..., t - 54, t, with frames before the episode's start clamped to its first frame. At
    deployment an item (a frame's latents) exists only at the stamps the node encoded, one per request, so slot k
    holds the item whose stamp is nearest t - (slots - 1 - k) * spacing_ns (t: the newest item's stamp; a tie
    takes the older item), and a target before the first item takes the first item. That is the training's pick
    exactly when requests come at a divisor of the spacing (every 54 or 27 frames, on the frame grid) and at most
    half a request interval off otherwise. Items older than the one nearest below the oldest target are dropped, so
    the window holds about (slots - 1) * spacing / request interval + 2 items.

    The result depends only on the sequence of stamps, so two nodes fed the same stamps hold the same slots. Time
    going backwards by restart_jump_ns or more resets the window (counted); a smaller backward step or a repeated
    stamp leaves it unchanged (counted).
    """

    def __init__(self, slots: int = 4, spacing_ns: int = 54 * 33_333_333, restart_jump_ns: int = 1_000_000_000) -> None:
        if int(slots) < 1:
            raise ParamError(f"MemoryWindow: slots must be >= 1, got {slots}")
        if int(spacing_ns) <= 0:
            raise ParamError(f"MemoryWindow: spacing_ns must be > 0, got {spacing_ns}")
        self.slots = int(slots)
        self.spacing_ns = int(spacing_ns)
        self._clock = RestartWatch(restart_jump_ns)
        self._t: list[int] = []
        self._items: list[ItemT] = []
        self.counts: dict[str, int] = {"updates": 0, "resets": 0, "ignored_backwards": 0}

    def update(self, t_ns: int, item: ItemT) -> list[ItemT]:
        """Feed the current item at t_ns; return the slot items, oldest..newest."""
        t_ns = int(t_ns)
        self.counts["updates"] += 1
        restart = self._clock.observe(t_ns)
        if restart and self._t:
            self.counts["resets"] += 1
            self._t, self._items = [], []
        if self._t and t_ns <= self._t[-1]:
            self.counts["ignored_backwards"] += 1
            return self.items()
        self._t.append(t_ns)
        self._items.append(item)
        keep = bisect.bisect_right(self._t, self._targets()[0]) - 1  # the newest item at or before the oldest target
        if keep > 0:
            del self._t[:keep], self._items[:keep]
        return self.items()

    def _targets(self) -> list[int]:
        t = self._t[-1]
        return [t - (self.slots - 1 - k) * self.spacing_ns for k in range(self.slots)]

    def _picks(self) -> list[int]:
        """Index of the item of each slot: the one nearest its target, the older on a tie."""
        out = []
        for target in self._targets():
            i = bisect.bisect_left(self._t, target)  # the first item at or after the target
            if i == len(self._t) or (i > 0 and target - self._t[i - 1] <= self._t[i] - target):
                i -= 1
            out.append(max(i, 0))
        return out

    def items(self) -> list[ItemT]:
        """Current slot items, oldest..newest (empty before the first update)."""
        return [self._items[i] for i in self._picks()] if self._t else []

    def stamps_ns(self) -> list[int]:
        """Stamps of the current slots, oldest..newest."""
        return [self._t[i] for i in self._picks()] if self._t else []

    def reset(self) -> None:
        self._t, self._items = [], []
        self._clock.clear()
