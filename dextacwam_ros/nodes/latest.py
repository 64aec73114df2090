"""A one-slot mailbox per stream: subscribers drop into it, a worker takes the newest.

A frame that is overwritten before the worker took it is a drop, and is counted: the ingestion
nodes never queue frames they cannot keep up with (a queue only adds latency).
"""

from __future__ import annotations

import threading
from typing import Any


class LatestSlots:
    def __init__(self, keys: list[Any]) -> None:
        self._cv = threading.Condition()
        self._slots: dict[Any, Any] = {k: None for k in keys}
        self.dropped: dict[Any, int] = {k: 0 for k in keys}
        self.received: dict[Any, int] = {k: 0 for k in keys}
        self._closed = False

    def put(self, key: Any, item: Any) -> None:
        with self._cv:
            if self._slots[key] is not None:
                self.dropped[key] += 1
            self._slots[key] = item
            self.received[key] += 1
            self._cv.notify()

    def take_all(self, timeout_s: float = 0.2) -> dict[Any, Any]:
        """Wait for at least one new item; return and clear every filled slot."""
        with self._cv:
            if not any(v is not None for v in self._slots.values()) and not self._closed:
                self._cv.wait(timeout_s)
            out = {k: v for k, v in self._slots.items() if v is not None}
            for k in out:
                self._slots[k] = None
            return out

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed
