"""A stop request that a signal handler may set.

`threading.Event.set()` takes the event's (non-reentrant) condition lock. Called from a signal
handler while the main thread itself holds that lock (inside `Event.wait`, between waking and
returning), it deadlocks the process (a bring-up hung on SIGINT, most likely this way, leaving
its nodes running). `StopFlag.set()` only assigns an attribute; `wait()` polls.
"""

from __future__ import annotations

import time


class StopFlag:
    def __init__(self, poll_s: float = 0.1) -> None:
        # not much shorter: each wake-up takes the GIL on a normal-priority thread, which a
        # real-time thread of the same process (the executor's tick) may then have to wait for
        self._stop = False
        self._poll_s = poll_s

    def set(self) -> None:
        self._stop = True

    def is_set(self) -> bool:
        return self._stop

    def wait(self, timeout_s: float) -> bool:
        """Sleep until set or timeout_s passed; returns whether it is set."""
        end = time.monotonic() + timeout_s
        while not self._stop:
            left = end - time.monotonic()
            if left <= 0:
                break
            time.sleep(min(self._poll_s, left))
        return self._stop
