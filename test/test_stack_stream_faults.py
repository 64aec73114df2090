"""Stream faults recorded into a bag and replayed through the whole stack: one camera stops for
two seconds (inference pauses with STALE naming it, then resumes), and duplicate / out-of-order
stamps on it later (rejected and counted, never used)."""

from __future__ import annotations

import time

import pytest
from stack_harness import DEMO_BAG, Probe, model_ready, replay_args, replay_start_ns, rewrite_bag, start_stack

import msg_adapters as ma

pytestmark = pytest.mark.timeout(900)

GAP = (3.0, 5.0)               # head camera silent
DUP_FRAMES = {190, 191, 192}   # head camera: these frames repeat the stamp of frame 189
BACK_FRAMES = {230, 231}       # head camera: these go 100 ms back in time


def _faults():
    state = {"n": 0, "last": None}

    def edit(topic: str, t: float, msg):
        if topic != "/cameras/head/image_raw":
            return msg
        n = state["n"]
        state["n"] += 1
        if GAP[0] <= t < GAP[1]:
            return None
        if n in DUP_FRAMES and state["last"] is not None:
            msg.header.stamp = state["last"]
        elif n in BACK_FRAMES:
            msg.header.stamp = ma.ns_to_time(ma.time_to_ns(msg.header.stamp) - 100_000_000)
        else:
            state["last"] = msg.header.stamp
        return msg

    return edit


def test_camera_gap_pauses_inference_and_bad_stamps_are_rejected(tmp_path):
    bag = tmp_path / "stream_faults"
    rewrite_bag(DEMO_BAG, bag, _faults())
    b = start_stack(tmp_path)
    probe = Probe()
    try:
        probe.wait_for(model_ready(probe), 300, "inference node ready")
        t0 = time.monotonic()
        b.start("bag_replay", replay_args(bag))
        infer = "dextacwam/inference_node/inference"
        probe.wait_for(lambda: any(d.name == infer and d.level == ma.STALE and "camera/head" in d.message
                                   for d in probe.diag if d.t > t0), 120, "inference STALE naming camera/head")
        probe.wait_for(lambda: any(d.name == "dextacwam/camera_node/head" and d.level == ma.STALE
                                   for d in probe.diag if d.t > t0), 60, "camera_node reporting head STALE")
        start_ns = replay_start_ns(tmp_path / "logs")
        gap_end_ns = start_ns + int(GAP[1] * 1e9)
        probe.wait_for(lambda: any(s > gap_end_ns for s in probe.chunk_stamps), 120, "a chunk from an observation after the gap")
        # no chunk from an observation inside the gap (chunk stamp = its observation time; 0.1 s margins
        # for the recorded stamp-to-log delay and the camera sync tolerance)
        with probe.lock:
            during = [t for t in probe.chunk_stamps if start_ns + (GAP[0] + 0.1) * 1e9 < t < gap_end_ns - 0.1e9]
        assert not during, f"{len(during)} chunks were computed while the head camera was silent"

        def counted(key):
            with probe.lock:
                return float(probe.latency.get("camera_node", {}).get(key, 0))

        # Every frame the camera node receives is stamp-checked; under load the middleware may
        # supersede a frame in the node's queue before it is taken, so not every bad one arrives.
        # So: at least one of each kind is rejected, and never more than were sent.
        probe.wait_for(lambda: counted("head.rejected_duplicate") >= 1, 60, "duplicates counted")
        probe.wait_for(lambda: counted("head.rejected_out_of_order") >= 1, 60, "out-of-order counted")
        time.sleep(1.0)  # the next latency report
        assert counted("head.rejected_duplicate") <= len(DUP_FRAMES)
        assert counted("head.rejected_out_of_order") <= len(BACK_FRAMES)
        dead = [c.name for c in b.dead() if c.name != "bag_replay"]  # the replay ends by itself
        assert not dead, dead
    finally:
        probe.close()  # before the stack leaves (stack_harness.teardown)
        b.stop(grace_s=5.0)
