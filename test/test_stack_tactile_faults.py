"""Tactile sensor faults, recorded into a bag and replayed through the whole stack:
a short blank run is filled (WARN) and the hand stays in use; a long blank run makes the hand
unavailable (ERROR) -> no chunk from it, the executor holds; live frames again -> recovery."""

from __future__ import annotations

import time

import pytest
from stack_harness import DEMO_BAG, Probe, model_ready, replay_args, replay_start_ns, rewrite_bag, start_stack

import msg_adapters as ma

pytestmark = pytest.mark.timeout(900)

# The short gap comes first, so the chunks after the long gap's recovery are also chunks from after
# it: the test never depends on how much of the bag is left when the replay's last chunk comes.
SHORT = (1.5, 1.6)  # right thumb blank for 3 frames: filled with the last good frame
LONG = (3.5, 6.0)   # left index blank for 75 frames: the left hand becomes unavailable
SHORT_FRAMES = 3


def _blank(topic: str, t: float, msg):
    if (topic == "/tactile/right/thumb/image_raw" and SHORT[0] <= t < SHORT[1]) or (
            topic == "/tactile/left/index/image_raw" and LONG[0] <= t < LONG[1]):
        msg.data = bytes(len(msg.data))
    return msg


def test_blank_finger_short_gap_filled_long_gap_holds_then_recovers(tmp_path):
    bag = tmp_path / "blank_finger"
    rewrite_bag(DEMO_BAG, bag, _blank)
    b = start_stack(tmp_path)
    probe = Probe()
    try:
        probe.wait_for(model_ready(probe), 300, "inference node ready")
        t_start = time.monotonic()
        b.start("bag_replay", replay_args(bag))
        left, right = "dextacwam/tactile_node/left", "dextacwam/tactile_node/right"
        probe.wait_for(lambda: any(d.name == left and d.level == ma.ERROR and "index" in str(d.values)
                                   for d in probe.diag if d.t > t_start), 120, "left hand unavailable (long gap)")
        t_err = next(d.t for d in probe.diag if d.name == left and d.level == ma.ERROR and d.t > t_start)
        # withheld hand -> no new chunk while it lasts -> executor holds (ERROR) once its chunk runs out
        probe.wait_for(lambda: any(d.name == "dextacwam/executor_node/executor" and d.level == ma.ERROR and d.t > t_err
                                   for d in probe.diag), 60, "executor holding after the tactile fault")
        probe.wait_for(lambda: any(d.name == left and d.level == ma.OK and d.t > t_err for d in probe.diag), 60,
                       "left hand recovered after live frames")
        t_ok = next(d.t for d in probe.diag if d.name == left and d.level == ma.OK and d.t > t_err)
        probe.wait_for(lambda: any(t > t_ok for t in probe.chunks), 60, "chunks again after recovery")
        # The left hand is withheld from at most 0.5 s after its blank run starts (5 frames may be
        # filled) until at least its end (recovery needs live frames): in capture time, from the
        # replay's restamp rule (its log), not from what this process happened to receive.
        start_ns = replay_start_ns(tmp_path / "logs")
        lo, hi = start_ns + int((LONG[0] + 0.5) * 1e9), start_ns + int(LONG[1] * 1e9)
        with probe.lock:
            chunk_t0 = list(probe.chunk_stamps)
        assert any(t < lo for t in chunk_t0) and any(t > hi for t in chunk_t0), "chunks on both sides of the fault"
        # no chunk was computed from an observation inside it (chunk stamp = its observation time)
        during = [t for t in chunk_t0 if lo < t < hi]
        assert not during, f"{len(during)} chunks were computed while the left hand was unavailable: {[(t - lo) / 1e6 for t in during]}"
        # The short gap shows as DEGRADED on /diagnostics for only about health_hold_s, a status a loaded
        # probe can miss; the tactile node's fill counter (cumulative, on its latency status) cannot be missed.
        def filled() -> int:
            return int(float(probe.latency.get("tactile_node", {}).get("right.thumb.filled", 0)))

        probe.wait_for(lambda: filled() >= 1, 60, "right thumb's short gap filled (tactile_node right.thumb.filled)")
        assert filled() <= SHORT_FRAMES, f"{filled()} right-thumb frames filled, the short gap has {SHORT_FRAMES}"
        # a filled short gap never withholds the hand: chunks go on from observations after it (the
        # chunks after the long gap's recovery are such chunks), and the right hand is never unavailable
        short_end_ns = start_ns + int(SHORT[1] * 1e9)
        assert any(s > short_end_ns for s in chunk_t0), "no chunk from an observation after the filled short gap"
        assert not [d for d in probe.diag if d.name == right and "withheld" in d.message and "unavailable" in d.message], \
            "a filled short gap made the right hand unavailable"
        # the replay plays the 10 s bag once: on a slow machine it has ended by now, with exit 0
        assert not [c.name for c in b.dead() if c.name != "bag_replay"], [c.name for c in b.dead()]
        assert all(c.proc.returncode == 0 for c in b.dead()), [(c.name, c.proc.returncode) for c in b.dead()]
    finally:
        probe.close()  # before the stack leaves (stack_harness.teardown)
        b.stop(grace_s=5.0)
