"""Lock-step on /clock: the simulated world waits for the stack at every frame (ROS-free; docs/sim.md).

With `--lockstep L` (dextacwam-stack --sim, dextacwam-sim-eval) the world no longer runs on the wall clock.
Every participant publishes *grants* on the layout's `lockstep` topic (std_msgs/Header: stamp = the simulated
time up to which it has done everything it does, frame_id = its node name, with `#<count>` the messages it has
published to the grant's reader: the inference node's chunks, the executor's command ticks), and sim_node steps
the physics from frame time t to t + P (P: the frame period) only once every participant has granted t and the
executor's commands of t are in. What the stack computes at a frame then no longer depends on how fast
the machine is:

- tactile_node grants the oldest of its ten fingers' newest frame stamps it has handled (published in a
  hand stack, or withheld and counted);
- inference_node grants t once it holds every input stamped t (each camera's vision frame, the joint
  states, both EE poses and, with a tactile model, tactile_node's grant of t) and has made the request
  decision at t. While a request made at t_req waits for its observation it grants nothing past t_req - P;
  once the observation is assembled, t_req + (n - 2) P, n = the latency in frames (`latency_frames`), so the
  world stops one frame before the tick that is to play the chunk; once the chunk is out it grants again,
  with its count of published chunks;
- executor_node ticks at t only when it has the measured state of t (the EE poses and joint states its hold
  and blends start from), inference_node's grant of t - P and as many chunks as that grant announces; it
  plays a chunk from the tick at t0 + n P (t0: its observation time) and not before, and grants t after the
  tick, with its count of ticks that published a command;
- the inference node publishes a chunk when the clock reads t_req + (n - 1) P, never earlier, so that every
  time it accounts (its scheduler's latencies) is the same on any machine.

So a chunk's first command is at exactly t0 + n P, every frame of the world gets its command, and the same
seed gives the same episode on any machine. The world runs as fast as the slowest participant allows, never
faster than sim_node's real_time_factor. A participant that waits longer than `lockstep_stall_s` on the wall
clock (a node that died, a message that never came) goes on without it and counts `lockstep.stalls`: the
episode continues, no longer exact, and says so.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from dextacwam_ros.core.errors import ParamError, PoseUnavailable
from dextacwam_ros.core.params import param
from dextacwam_ros.core.pose_history import PoseHistory

GRANT_SEP = "#"


class LockstepError(ValueError):
    """A grant that cannot be read (a malformed frame_id, an unknown participant)."""


@dataclass
class LockstepParams:
    """Whether this node takes part in sim_node's lock-step (tactile_node, inference_node, executor_node)."""

    lockstep: bool = param(False, "lock-step on /clock (docs/sim.md): tactile_node, inference_node and executor_node "
                           "publish grants on the lockstep topic, sim_node steps only once its participants granted the "
                           "frame (use with use_sim_time)")
    lockstep_stall_s: float = param(10.0, "lock-step: after waiting this long on the wall clock for another node, go on "
                                    "without it (counted as lockstep.stalls: the episode is no longer exact)")

    def check(self) -> None:
        if self.lockstep_stall_s <= 0:
            raise ParamError(f"lockstep_stall_s must be > 0, got {self.lockstep_stall_s}")


@dataclass
class LockstepLatencyParams:
    """The simulated inference latency of the lock-step (one key, read by inference_node and executor_node)."""

    lockstep_latency_s: float = param(0.3, "lock-step: simulated time from an observation to the tick that plays the "
                                      "first command of its chunk, rounded to whole frames (at least 1)")

    def check(self) -> None:
        if not (0.0 < self.lockstep_latency_s <= 5.0):
            raise ParamError(f"lockstep_latency_s must be in (0, 5], got {self.lockstep_latency_s}")


def latency_frames(latency_s: float, period_ns: int) -> int:
    """The lock-step latency in whole frames, at least 1."""
    return max(1, int(round(latency_s * 1e9 / period_ns)))


def encode_grant(node: str, chunks: int | None = None) -> str:
    """The grant's frame_id: the node name, and the count of messages it announces (chunks, command ticks)."""
    if not node or GRANT_SEP in node:
        raise LockstepError(f"lockstep: bad participant name {node!r}")
    return node if chunks is None else f"{node}{GRANT_SEP}{int(chunks)}"


def parse_grant(frame_id: str) -> tuple[str, int | None]:
    """(node, chunks or None) of a grant's frame_id; LockstepError naming what is wrong."""
    node, sep, count = frame_id.partition(GRANT_SEP)
    if not node:
        raise LockstepError(f"lockstep: grant without a participant name: {frame_id!r}")
    if not sep:
        return node, None
    if not count.isdigit():
        raise LockstepError(f"lockstep: grant from {node!r} with a bad chunk count {count!r}")
    return node, int(count)


def newest_pose_stamp(history: PoseHistory) -> int | None:
    """The stamp of a pose history's newest sample; None while it has none."""
    try:
        return int(history.latest()[0])
    except PoseUnavailable:
        return None


def inputs_until(newest: Iterable[int | None]) -> int | None:
    """The newest frame time every input stream has reached, from each stream's newest stamp (None: nothing yet):
    the oldest of them, None while a stream has none. The inference node decides at t, and the executor ticks at t,
    only once this is at least t."""
    stamps = list(newest)
    return None if not stamps or any(s is None for s in stamps) else min(s for s in stamps if s is not None)


class Barrier:
    """sim_node's side: the newest grant of each participant, the messages its grants announce (the executor's
    command ticks) against those received, and who holds the world at a frame time."""

    def __init__(self, participants: list[str]) -> None:
        if not participants or any(not p for p in participants) or len(set(participants)) != len(participants):
            raise ParamError(f"lockstep participants must be distinct non-empty node names, got {participants}")
        self.granted: dict[str, int | None] = dict.fromkeys(participants)
        self.announced: dict[str, int] = dict.fromkeys(participants, 0)
        self.received: dict[str, int] = dict.fromkeys(participants, 0)

    def grant(self, node: str, t_ns: int, count: int | None = None) -> None:
        """Record a grant (grants only move forward: an older one is ignored); LockstepError for a stranger."""
        if node not in self.granted:
            raise LockstepError(f"lockstep: grant from {node!r}, not a participant ({sorted(self.granted)})")
        prev = self.granted[node]
        if prev is None or t_ns > prev:
            self.granted[node] = int(t_ns)
        if count is not None and count > self.announced[node]:
            self.announced[node] = int(count)

    def blocking(self, t_ns: int) -> list[str]:
        """The participants that have not granted t_ns yet, or whose announced messages have not all come (empty:
        the world may step from t_ns)."""
        out = [p for p, g in self.granted.items() if g is None or g < t_ns]
        return out + [f"{p} ({self.received[p]} of {n} messages)" for p, n in self.announced.items()
                      if p not in out and self.received[p] < n]


class InferenceGrant:
    """inference_node's side: what it grants at each look at the clock, and its count of published chunks."""

    def __init__(self, n_frames: int, period_ns: int) -> None:
        self.n, self.period = int(n_frames), int(period_ns)
        self.chunks = 0
        self.last: int | None = None

    def in_flight_limit(self, t_req: int) -> int:
        """While the request at t_req is in flight the world may reach t_req + (n - 1) P, one frame short of the
        tick that plays the chunk."""
        return t_req + (self.n - 2) * self.period

    def decide_at(self, now: int, inputs_until: int | None, tactile_until: int | None, tactile: bool) -> bool:
        """Whether the request decision at `now` may be made: every input stamped `now` is here."""
        if inputs_until is None or inputs_until < now:
            return False
        return not tactile or (tactile_until is not None and tactile_until >= now)

    def grant(self, now: int, in_flight_req: int | None, assembled: bool = True) -> int | None:
        """The grant after the decision at `now` (None: nothing new to grant). Until the request's observation is
        assembled (assembled=False: its latents awaited) the world stays at the request's frame, so that the
        observation is that frame's whatever the machine's speed (a vision-only model takes the newest frames)."""
        if in_flight_req is None:
            g = now
        else:
            g = min(now, self.in_flight_limit(in_flight_req) if assembled else in_flight_req - self.period)
        if self.last is not None and g <= self.last:
            return None
        self.last = g
        return g


class ExecutorGate:
    """executor_node's side: whether a tick may run, and the chunks held back until the tick that plays them."""

    def __init__(self, n_frames: int, period_ns: int) -> None:
        self.n, self.period = int(n_frames), int(period_ns)
        self.inference_granted: int | None = None
        self.announced = 0  # chunks the inference node says it published
        self.received = 0  # chunks (both parts) this node got, offered or refused
        self.ticked = False
        self._held: list[tuple[int, object]] = []  # (tick from which it plays, what to offer)

    def on_grant(self, t_ns: int, chunks: int | None) -> None:
        if self.inference_granted is None or t_ns > self.inference_granted:
            self.inference_granted = int(t_ns)
        if chunks is not None and chunks > self.announced:
            self.announced = int(chunks)

    def hold(self, t0_ns: int, item: object) -> None:
        """A received chunk, observed at t0_ns: offered at the first tick at or after t0 + n P."""
        self.received += 1
        self._held.append((t0_ns + self.n * self.period, item))

    def may_tick(self, t_tick: int, inputs_until: int | None = None) -> str | None:
        """None when the tick at t_tick may run; else what it waits for. inputs_until: the oldest of the newest
        measured-state stamps (each EE pose, the joint states), which the tick's hold and blend start from. The
        first tick waits for nothing: the world's clock came to it without a grant (its origin)."""
        if not self.ticked:
            return None
        if inputs_until is None or inputs_until < t_tick:
            return "the measured state of the frame"
        if self.inference_granted is None or self.inference_granted < t_tick - self.period:
            return "inference_node's grant of the previous frame"
        if self.received < self.announced:
            return f"chunk {self.received + 1} of {self.announced} announced"
        return None

    def due(self, t_tick: int) -> list[object]:
        """The held chunks that play from this tick on, oldest first (removed from the hold)."""
        now = [item for t, item in self._held if t <= t_tick]
        self._held = [(t, item) for t, item in self._held if t > t_tick]
        return now
