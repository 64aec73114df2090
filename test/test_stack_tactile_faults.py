"""Tactile sensor faults, recorded into a bag and replayed through the whole stack:
a long blank run makes the hand unavailable (ERROR) -> no chunk from it, the executor holds; live
frames again -> recovery; a short blank run is filled (WARN) and chunks keep coming."""

from __future__ import annotations

import re
import time

import pytest

import msg_adapters as ma
from stack_harness import DEMO_BAG, Probe, model_ready, replay_args, rewrite_bag, start_stack

pytestmark = pytest.mark.timeout(400)

LONG = (3.5, 6.0)   # left index blank for 75 frames: the left hand becomes unavailable
SHORT = (7.5, 7.6)  # right thumb blank for 3 frames: filled with the last good frame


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
        probe.wait_for(model_ready(probe), 150, "inference node ready")
        t_start = time.monotonic()
        b.start("bag_replay", replay_args(bag))
        left, right = "dextacwam/tactile_node/left", "dextacwam/tactile_node/right"
        probe.wait_for(lambda: any(d.name == left and d.level == ma.ERROR and "index" in str(d.values)
                                   for d in probe.diag if d.t > t_start), 20, "left hand unavailable (long gap)")
        t_err = next(d.t for d in probe.diag if d.name == left and d.level == ma.ERROR and d.t > t_start)
        # withheld hand -> no new chunk while it lasts -> executor holds (ERROR) once its chunk runs out
        probe.wait_for(lambda: any(d.name == "dextacwam/executor_node/executor" and d.level == ma.ERROR and d.t > t_err
                                   for d in probe.diag), 6, "executor holding after the tactile fault")
        probe.wait_for(lambda: any(d.name == left and d.level == ma.OK and d.t > t_err for d in probe.diag), 15,
                       "left hand recovered after live frames")
        t_ok = next(d.t for d in probe.diag if d.name == left and d.level == ma.OK and d.t > t_err)
        probe.wait_for(lambda: any(t > t_ok for t in probe.chunks), 10, "chunks again after recovery")
        # The left hand is withheld from at most 0.5 s after its blank run starts (5 frames may be
        # filled) until at least its end (recovery needs live frames): in capture time, from the
        # replay's restamp rule (its log), not from what this process happened to receive.
        m = re.search(r"loop 0: header\.stamp = (\d+) \+ \(original - (\d+)", (tmp_path / "logs" / "bag_replay.log").read_text())
        assert m, "bag_replay did not log its restamp rule"
        start_ns = int(m.group(1))
        lo, hi = start_ns + int((LONG[0] + 0.5) * 1e9), start_ns + int(LONG[1] * 1e9)
        with probe.lock:
            chunk_t0 = list(probe.chunk_stamps)
        assert any(t < lo for t in chunk_t0) and any(t > hi for t in chunk_t0), "chunks on both sides of the fault"
        # no chunk was computed from an observation inside it (chunk stamp = its observation time)
        during = [t for t in chunk_t0 if lo < t < hi]
        assert not during, f"{len(during)} chunks were computed while the left hand was unavailable: {[(t - lo) / 1e6 for t in during]}"
        probe.wait_for(lambda: any(d.name == right and d.level == ma.WARN and "degraded" in d.message
                                   for d in probe.diag if d.t > t_ok), 10, "right hand DEGRADED (short gap filled)")
        t_deg = next(d.t for d in probe.diag if d.name == right and d.level == ma.WARN and d.t > t_ok)
        probe.wait_for(lambda: any(t > t_deg + 0.2 for t in probe.chunks), 5, "chunks go on through a filled short gap")
        assert not b.dead(), [c.name for c in b.dead()]
    finally:
        b.stop(grace_s=5.0)
        probe.close()
