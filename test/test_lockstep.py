"""core.lockstep: the grant format, the world's barrier, and the whole protocol under random message delays.

The protocol test runs the three participants' logic (core.lockstep's classes, wired as the nodes wire them)
against a world that steps only through the barrier, with every message delivered after a random delay (in
order per topic and sender, as DDS delivers a reliable writer's samples, and in no order across topics). A
chunk must first play at exactly its observation time + n frames, every frame must get its tick, and the run
must never deadlock, whatever the delays.
"""

from __future__ import annotations

import heapq
import random

import pytest

from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.lockstep import (
    Barrier,
    ExecutorGate,
    InferenceGrant,
    LockstepError,
    LockstepLatencyParams,
    encode_grant,
    latency_frames,
    parse_grant,
)

P = 33_333_333  # ns, the layout's 30 Hz frame period


def test_grant_frame_ids_round_trip_and_bad_ones_are_named() -> None:
    assert parse_grant(encode_grant("executor_node")) == ("executor_node", None)
    assert parse_grant(encode_grant("inference_node", 7)) == ("inference_node", 7)
    with pytest.raises(LockstepError, match="bad chunk count 'x'"):
        parse_grant("inference_node#x")
    with pytest.raises(LockstepError, match="without a participant"):
        parse_grant("#3")
    with pytest.raises(LockstepError, match="bad participant name"):
        encode_grant("a#b")


def test_latency_is_whole_frames_and_at_least_one() -> None:
    assert latency_frames(0.3, P) == 9
    assert latency_frames(0.001, P) == 1
    with pytest.raises(ParamError, match="lockstep_latency_s"):
        LockstepLatencyParams(lockstep_latency_s=0.0).check()


def test_inputs_until_is_the_oldest_newest_stamp_and_none_while_a_stream_is_empty() -> None:
    import numpy as np

    from dextacwam_ros.core.lockstep import inputs_until, newest_pose_stamp
    from dextacwam_ros.core.pose_history import PoseHistory

    assert inputs_until([300, 100, 200]) == 100
    assert inputs_until([300, None, 200]) is None and inputs_until([]) is None
    h = PoseHistory(max_age_ns=10**9)
    assert newest_pose_stamp(h) is None
    h.add(5, np.eye(4))
    h.add(7, np.eye(4))
    assert newest_pose_stamp(h) == 7 and inputs_until([9, newest_pose_stamp(h)]) == 7


def test_barrier_waits_for_every_participant_and_only_moves_forward() -> None:
    b = Barrier(["tactile_node", "executor_node"])
    assert b.blocking(10) == ["tactile_node", "executor_node"]
    b.grant("executor_node", 10)
    assert b.blocking(10) == ["tactile_node"]
    b.grant("tactile_node", 12)
    b.grant("tactile_node", 5)  # an older grant (a late message) does not take the world back
    assert b.blocking(12) == ["executor_node"] and b.blocking(10) == []
    # the executor's grant announces its command ticks: the world waits for those commands too
    b.grant("executor_node", 13, count=2)
    b.grant("tactile_node", 13)
    assert b.blocking(13) == ["executor_node (0 of 2 messages)"]
    b.received["executor_node"] = 2
    assert b.blocking(13) == []
    with pytest.raises(LockstepError, match="'camera_node', not a participant"):
        b.grant("camera_node", 1)
    with pytest.raises(ParamError, match="distinct non-empty"):
        Barrier(["executor_node", "executor_node"])
    with pytest.raises(ParamError):
        Barrier([])


def test_inference_grant_holds_the_world_one_frame_short_of_the_playing_tick() -> None:
    g = InferenceGrant(n_frames=3, period_ns=P)
    assert not g.decide_at(5 * P, inputs_until=4 * P, tactile_until=5 * P, tactile=True)  # a camera frame missing
    assert not g.decide_at(5 * P, inputs_until=5 * P, tactile_until=4 * P, tactile=True)  # tactile_node behind
    assert g.decide_at(5 * P, inputs_until=5 * P, tactile_until=None, tactile=False)
    assert g.grant(5 * P, in_flight_req=None) == 5 * P
    # a request at 6P, to be played at 9P: the world may go on to 8P and no further until the chunk is out
    assert g.in_flight_limit(6 * P) == 7 * P
    assert g.grant(6 * P, in_flight_req=6 * P) == 6 * P
    assert g.grant(7 * P, in_flight_req=6 * P) == 7 * P
    assert g.grant(8 * P, in_flight_req=6 * P) is None  # the world stands at 8P until the chunk is out
    assert g.grant(8 * P, in_flight_req=None) == 8 * P
    # a request whose observation is not assembled yet (latents awaited) holds the world at its own frame
    g2 = InferenceGrant(n_frames=3, period_ns=P)
    assert g2.grant(4 * P, in_flight_req=None) == 4 * P
    assert g2.grant(5 * P, in_flight_req=5 * P, assembled=False) is None
    assert g2.grant(5 * P, in_flight_req=5 * P, assembled=True) == 5 * P


def test_executor_gate_plays_a_chunk_from_its_due_tick_and_waits_for_announced_chunks() -> None:
    e = ExecutorGate(n_frames=2, period_ns=P)
    assert e.may_tick(P) is None  # the first tick: the world's first frame came without grants
    e.ticked = True
    assert "measured state" in (e.may_tick(2 * P, inputs_until=P) or "")
    assert "grant" in (e.may_tick(2 * P, inputs_until=2 * P) or "")
    e.on_grant(P, chunks=1)
    assert "chunk 1 of 1" in (e.may_tick(2 * P, inputs_until=2 * P) or "")
    e.hold(P, "c1")
    assert e.may_tick(2 * P, inputs_until=2 * P) is None
    assert e.due(2 * P) == []
    assert e.due(3 * P) == ["c1"] and e.due(4 * P) == []


class World:
    """The protocol of core.lockstep with sim_node, tactile_node, inference_node and executor_node as their node
    modules wire the classes; every message is delivered after a random delay."""

    def __init__(self, seed: int, n: int, tactile: bool, frames: int) -> None:
        self.rng = random.Random(seed)
        self.n, self.tactile, self.frames_goal = n, tactile, frames
        parts = ["inference_node", "executor_node"] + (["tactile_node"] if tactile else [])
        self.barrier = Barrier(parts)
        self.q: list[tuple[float, int, str, tuple]] = []
        self.seq = 0
        self.last_delivery: dict[tuple[str, str], float] = {}  # FIFO per (topic, receiver)
        self.t = 0.0  # wall time, s
        self.frame = 0
        # inference_node
        self.ig = InferenceGrant(n, P)
        self.inf_clock = 0
        self.inf_inputs: int | None = None
        self.inf_tactile: int | None = None
        self.in_flight: int | None = None
        self.compute_done: float | None = None
        self.assembled_at = 0.0
        self.frame_at_assembly: list[tuple[int, int]] = []  # (request, world frame time when assembled)
        self.chunk_t0: int | None = None
        # executor_node
        self.eg = ExecutorGate(n, P)
        self.ex_clock = 0
        self.ex_inputs: int | None = None
        self.ex_next: int | None = None
        self.played: dict[int, int] = {}  # chunk t0 -> tick time of its first command
        self.ticks: list[int] = []
        self.world_stepped_in_flight: list[tuple[int, int]] = []

    def send(self, topic: str, to: str, payload: tuple) -> None:
        key = (topic, to)
        at = max(self.t + self.rng.expovariate(1 / 0.004), self.last_delivery.get(key, 0.0))
        self.last_delivery[key] = at
        self.seq += 1
        heapq.heappush(self.q, (at, self.seq, to, (topic, *payload)))

    def publish_frame(self) -> None:
        t = self.frame * P
        for to in ("inference_node", "executor_node") + (("tactile_node",) if self.tactile else ()):
            self.send("clock", to, (t,))
        self.send("inputs", "inference_node", (t,))
        self.send("inputs", "executor_node", (t,))
        if self.tactile:
            self.send("fingers", "tactile_node", (t,))

    def grant(self, node: str, t: int, chunks: int | None = None) -> None:
        self.send(f"grant/{node}", "sim_node", (node, t))
        if node == "tactile_node":
            self.send(f"grant/{node}", "inference_node", (node, t))
        if node == "inference_node":
            self.send(f"grant/{node}", "executor_node", (node, t, chunks))

    # -- the actors ----------------------------------------------------------------------------------------
    def sim_look(self) -> None:
        if self.frame == 0 or not self.barrier.blocking(self.frame * P):
            if self.in_flight is not None and self.frame * P > self.in_flight + (self.n - 1) * P - P:
                self.world_stepped_in_flight.append((self.in_flight, self.frame * P + P))
            self.frame += 1
            self.publish_frame()

    def inference_look(self) -> None:
        now = self.inf_clock
        if now == 0:
            return
        if self.compute_done is not None and self.t >= self.compute_done:  # the chunk is out, then counted
            assert self.in_flight is not None
            self.chunk_t0 = self.in_flight
            self.send("chunk", "executor_node", (self.in_flight,))
            self.ig.chunks += 1
            self.in_flight = self.compute_done = None
        if self.in_flight is not None and self.t >= self.assembled_at and (
                not self.frame_at_assembly or self.frame_at_assembly[-1][0] != self.in_flight):
            self.frame_at_assembly.append((self.in_flight, self.frame * P))  # the world's frame when it is made
        if not self.ig.decide_at(now, self.inf_inputs, self.inf_tactile, self.tactile):
            return
        # the scheduler: a new chunk once the current one is 20 frames old
        if self.in_flight is None and (self.chunk_t0 is None or now >= self.chunk_t0 + 20 * P):
            self.in_flight = now
            self.assembled_at = self.t + self.rng.uniform(0.0, 0.3)  # the latents come back, the observation is made
            self.compute_done = self.assembled_at + self.rng.uniform(0.01, 0.6)
        g = self.ig.grant(now, self.in_flight, assembled=self.in_flight is None or self.t >= self.assembled_at)
        if g is not None:
            self.grant("inference_node", g, self.ig.chunks)

    def executor_look(self) -> None:
        if self.ex_clock == 0:
            return
        if self.ex_next is None:
            self.ex_next = self.ex_clock
        if self.ex_clock < self.ex_next or self.eg.may_tick(self.ex_next, self.ex_inputs) is not None:
            return
        t_tick = self.ex_next
        for t0 in self.eg.due(t_tick):
            self.played.setdefault(t0, t_tick)  # type: ignore[arg-type]
        self.ticks.append(t_tick)
        self.eg.ticked = True
        self.grant("executor_node", t_tick)
        self.ex_next = t_tick + P

    def deliver(self, to: str, msg: tuple) -> None:
        kind = msg[0]
        if to == "sim_node":
            self.barrier.grant(msg[1], msg[2])
        elif to == "tactile_node" and kind == "fingers":
            self.grant("tactile_node", msg[1])
        elif to == "inference_node":
            if kind == "clock":
                self.inf_clock = max(self.inf_clock, msg[1])
            elif kind == "inputs":
                self.inf_inputs = msg[1]
            elif kind.startswith("grant/"):
                self.inf_tactile = msg[2]
        elif to == "executor_node":
            if kind == "clock":
                self.ex_clock = max(self.ex_clock, msg[1])
            elif kind == "inputs":
                self.ex_inputs = msg[1]
            elif kind == "chunk":
                self.eg.hold(msg[1], msg[1])
            elif kind.startswith("grant/"):
                self.eg.on_grant(msg[2], msg[3])

    def run(self) -> None:
        while self.frame < self.frames_goal:
            assert self.t < 600.0, f"deadlock at frame {self.frame}: blocking {self.barrier.blocking(self.frame * P)}"
            self.t += 0.001  # every actor looks each simulated millisecond of wall time
            while self.q and self.q[0][0] <= self.t:
                _, _, to, msg = heapq.heappop(self.q)
                self.deliver(to, msg)
            self.sim_look()
            self.inference_look()
            self.executor_look()


@pytest.mark.parametrize("seed,n,tactile", [(0, 9, True), (1, 1, True), (2, 2, False), (3, 5, True), (4, 9, False)])
def test_protocol_plays_every_chunk_exactly_n_frames_after_its_observation(seed: int, n: int, tactile: bool) -> None:
    w = World(seed, n, tactile, frames=240)
    w.run()
    assert len(w.played) >= 5, w.played
    assert {t_play - t0 for t0, t_play in w.played.items()} == {n * P}
    # every frame the world published got its tick, in order, none skipped
    assert w.ticks == [P * k for k in range(1, len(w.ticks) + 1)]
    assert len(w.ticks) >= 235
    assert w.world_stepped_in_flight == []
    # every observation was made while the world still stood at its request's frame
    assert len(w.frame_at_assembly) >= 5 and all(t_req == t_world for t_req, t_world in w.frame_at_assembly)
