"""Per-key keep-last mailboxes between message callbacks and a worker thread: the one latest-value mailbox.

A key with depth 1 keeps only its newest item (a camera frame, an image from the bridge): an older item
is superseded, never queued behind a newer one, and every superseded item is counted. A deeper key keeps
up to `depth` in order, the oldest pushed out (counted) when full, as a ROS keep-last queue. A worker
takes everything queued at once. Queues are bounded by construction.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any


class Mailbox:
    def __init__(self, keys: Mapping[Any, int] | Iterable[Any]) -> None:
        """keys: {key: depth} or an iterable of keys (depth 1: latest value only)."""
        depth = dict(keys) if isinstance(keys, Mapping) else {k: 1 for k in keys}
        self._cv = threading.Condition()
        self._q: dict[Any, deque[Any]] = {k: deque(maxlen=max(1, int(n))) for k, n in depth.items()}
        self.received: dict[Any, int] = {k: 0 for k in depth}
        self.pushed_out: dict[Any, int] = {k: 0 for k in depth}
        self._closed = False

    def put(self, key: Any, item: Any) -> bool:
        """Queue an item; False when that pushed an older item of the key out (counted)."""
        with self._cv:
            q = self._q[key]
            full = len(q) == q.maxlen
            if full:
                self.pushed_out[key] += 1
            q.append(item)
            self.received[key] += 1
            self._cv.notify()
            return not full

    def take(self, timeout_s: float = 0.2) -> list[tuple[Any, Any]]:
        """Wait up to timeout_s for an item; return every queued (key, item), in order per key, and clear."""
        with self._cv:
            if not self._closed and not any(self._q.values()):
                self._cv.wait(timeout_s)
            out = [(k, item) for k, q in self._q.items() for item in q]
            for q in self._q.values():
                q.clear()
            return out

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed
