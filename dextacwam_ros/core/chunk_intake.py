"""What the executor node does around ChunkExecutor, ROS-free: its own parameters, pairing a chunk's two
messages, first-command latencies and the health entry of the hold.

Everything here keeps a bounded amount of state, whatever the run time (a looping bag runs for days).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dextacwam_ros.core.executor import ExecStatus
from dextacwam_ros.core.params import param

# diagnostic_msgs/DiagnosticStatus levels
OK, WARN, ERROR, STALE = 0, 1, 2, 3


@dataclass
class ExecutorNodeParams:
    """executor_node: how the node feeds and reports the executor (the executor's own: ExecutorParams)."""

    latency_matching: bool = param(True, "true: play the step for now (skip steps elapsed during inference); false: "
                                   "play every chunk from step 0 on arrival (the authors' synchronous client, for "
                                   "comparison only)")
    pose_max_gap_s: float = param(0.1, "max gap between EE pose samples for the anchor")
    error_after_s: float = param(0.2, "holding without a valid chunk this long after playing is ERROR")
    pose_history_s: float = param(5.0, "measured EE poses kept for anchor lookup, s")


class ChunkPairer:
    """A chunk comes as two messages (arms, hands) with one stamp: offer() returns both once both arrived.

    At most `max_pending` stamps wait for their partner; beyond that the oldest is forgotten and counted
    in `unpaired` (a partner that never came).
    """

    def __init__(self, parts: tuple[str, ...] = ("arms", "hands"), max_pending: int = 4) -> None:
        self.parts = tuple(parts)
        self.max_pending = int(max_pending)
        self._pending: dict[int, dict[str, Any]] = {}
        self.unpaired = 0

    def offer(self, part: str, t0_ns: int, msg: Any) -> dict[str, Any] | None:
        """Add one part; {part: msg} of the whole chunk when it is complete, else None."""
        entry = self._pending.setdefault(int(t0_ns), {})
        entry[part] = msg
        if len(self._pending) > self.max_pending:
            oldest = min(self._pending)
            if oldest != t0_ns:
                del self._pending[oldest]
                self.unpaired += 1
        if any(p not in entry for p in self.parts):
            return None
        del self._pending[int(t0_ns)]
        return entry

    def __len__(self) -> int:
        return len(self._pending)


class FirstCommandLatency:
    """Chunk received -> first tick that plays it, and observation -> that tick, once per chunk.

    Only chunks not yet played are kept, at most `max_kept` (a chunk superseded before it played is
    forgotten with the oldest, counted in `never_played`).
    """

    def __init__(self, max_kept: int = 8) -> None:
        self.max_kept = int(max_kept)
        self._waiting: dict[int, tuple[int, int]] = {}  # chunk id -> (received_ns, t0_ns), insertion order
        self._last_played: int | None = None
        self.never_played = 0

    def accepted(self, chunk_id: int, received_ns: int, t0_ns: int) -> None:
        self._waiting[int(chunk_id)] = (int(received_ns), int(t0_ns))
        while len(self._waiting) > self.max_kept:
            del self._waiting[next(iter(self._waiting))]
            self.never_played += 1

    def played(self, chunk_id: int | None, now_ns: int) -> tuple[float, float] | None:
        """(chunk_to_first_command_ms, obs_to_command_ms) on the first tick of a chunk, else None."""
        if chunk_id is None or chunk_id == self._last_played:
            return None
        self._last_played = chunk_id
        got = self._waiting.pop(int(chunk_id), None)
        for cid in [c for c in self._waiting if c < chunk_id]:  # older chunks will never play now
            del self._waiting[cid]
            self.never_played += 1
        if got is None:
            return None
        return (now_ns - got[0]) / 1e6, (now_ns - got[1]) / 1e6

    def __len__(self) -> int:
        return len(self._waiting)


class HoldHealth:
    """The executor's /diagnostics entry for a tick's status: holding after playing turns ERROR after error_after_s."""

    def __init__(self, error_after_s: float) -> None:
        self.error_after_ns = int(error_after_s * 1e9)
        self._holding_since: int | None = None

    def status(self, status: ExecStatus, chunk_id: int | None, t_tick_ns: int) -> tuple[int, str]:
        """(level, message) for a tick."""
        if status in (ExecStatus.PLAYING, ExecStatus.BLENDING):
            self._holding_since = None
            return OK, f"playing chunk {chunk_id}"
        if status == ExecStatus.HOLDING_EXHAUSTED:
            self._holding_since = self._holding_since if self._holding_since is not None else t_tick_ns
            level = ERROR if t_tick_ns - self._holding_since >= self.error_after_ns else WARN
            return level, "no valid chunk: holding the last command"
        if status == ExecStatus.HOLDING_NO_CHUNK:
            return WARN, "waiting for the first chunk: holding the measured pose"
        return STALE, "no measured pose yet: no command"
