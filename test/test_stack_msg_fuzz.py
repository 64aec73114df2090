"""Seeded malformed messages into every node of the running stack (real processes, real DDS).

The demo bag plays until commands flow, then stops: from then on only fuzzed messages arrive, on every
topic a node subscribes to (camera, tactile, compressor, inference, executor, monitor). Each message
must be counted by each node that reads it and reported on /diagnostics; no node dies; while only bad
input arrives the executor holds (no chunk is computed, every command repeats the last one); when the
bag plays again the stack produces chunks and commands from it.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from msg_fuzz_driver import HEALTH_HOLD, NODES, FuzzDriver, FuzzProbe, fuzz_stopped_stack, resume_bag
from stack_harness import start_stack

from benchmarks.msg_fuzz import KIND_CLASSES, LatentGeometry, MsgFuzzer, subscriptions
from dextacwam_ros.core.executor import ExecutorParams
from dextacwam_ros.model.config import load_model_config

pytestmark = pytest.mark.timeout(600)

SEED = 20240611
# two of the ten fingertips per transport (all ten: benchmarks/bench_msg_fuzz.py)
FINGERS = {"tactile_raw": ("left/thumb", "right/pinky"), "tactile_compressed": ("left/index", "right/ring")}


def ci_targets(lay):
    cfg = load_model_config("tiny_head")
    latent = LatentGeometry(cfg.latent_channels, cfg.t_lat, *cfg.latent_hw)
    targets = [t for t in subscriptions(lay, ("head",), latent)
               if t.kind not in FINGERS or t.name.split("/", 1)[1] in FINGERS[t.kind]]
    return targets, latent


def _commands_sane(probe, since, p, lay):
    with probe.lock:
        q = [c for t, c in probe.commands if t > since]
        poses = {h: [(s, T) for (t, T), s in zip(probe.targets[h], probe.target_stamps[h], strict=True) if t > since] for h in lay.hands}
    lo, hi = np.broadcast_to(p.hand_q_min, (len(lay.hand_joint_names),)), np.broadcast_to(p.hand_q_max, (len(lay.hand_joint_names),))
    for c in q:
        assert c.shape == (len(lay.hand_joint_names),) and np.all(np.isfinite(c)), c
        assert np.all(c >= lo - 1e-9) and np.all(c <= hi + 1e-9), "hand command outside the joint limits"
    for h in lay.hands:
        for (s0, a), (s1, b) in zip(poses[h], poses[h][1:], strict=False):
            assert np.all(np.isfinite(b))
            ticks = round((s1 - s0) / lay.period_ns)
            assert ticks >= 1 and np.linalg.norm(b[:3, 3] - a[:3, 3]) <= ticks * p.max_trans_m_per_tick + 1e-6
    return q


def test_fuzzed_messages_into_every_node_are_counted_diagnosed_and_never_commanded(tmp_path):
    b = start_stack(tmp_path, overrides=HEALTH_HOLD)
    b.start("monitor_node")
    probe = FuzzProbe()
    lay = probe.lay
    p = ExecutorParams()
    targets, latent = ci_targets(lay)
    driver = FuzzDriver(probe, targets, MsgFuzzer(lay, latent, seed=SEED))
    try:
        fz = fuzz_stopped_stack(b, probe, driver, targets, rounds=1)
        tally = fz.tally
        print(f"\nmsg fuzz: {len(KIND_CLASSES)} kinds, {len(tally.by_class)} classes, {tally.cases} cases, "
              f"{tally.messages} messages into {len(targets)} inputs; per node: {dict(tally.by_node)}")

        # every message counted by every node that reads it, and reported on /diagnostics
        assert not tally.failures, f"{len(tally.failures)} failures:\n" + "\n".join(tally.failures[:40])
        assert not fz.miscounted(), f"(node, counter): (counted, sent) {fz.miscounted()}"
        assert set(tally.by_class) == {c for t in targets for c in t.classes}
        assert set(tally.by_node) == set(NODES)
        assert tally.messages >= 300
        # stamps are refused as stamps, malformed content as malformed content
        for (node, cls), moved in tally.counted.items():
            assert moved, (node, cls)
            if cls.startswith("stamp.") and node != "executor_node":
                assert all(k.endswith(".rejected_stamp") for k in moved), (node, cls, moved)

        # nothing was computed from the bad input: no chunk after the bag stopped, and every command the
        # executor ticked during the fuzz repeats the held one
        assert not fz.chunks_during, f"{len(fz.chunks_during)} chunks published while only fuzzed input arrived"
        assert len(fz.held) >= 30, "the executor stopped publishing its hold"
        changed = fz.changed()
        assert not changed, (f"a command changed while only fuzzed input arrived: {len(changed)} of {len(fz.held)} "
                             f"(index, ms after the hold was seen) {changed[:5]}; executor {probe.latency.get('executor_node')}")
        assert not fz.dead, fz.dead

        # -- good input again: chunks and commands from it; every node still alive and reporting --
        t_resume = resume_bag(b, probe)
        # the five real-time nodes report while the stack runs again (the monitor reported after the fuzz,
        # above; at normal priority it may be starved while the stack and other load take both cores)
        driver.settle(time.monotonic(), nodes=[n for n in NODES if n != "monitor_node"])
        # the executor's OK and the chunks can reach this subscriber before the commands played from them do
        probe.wait_for(lambda: len({q.tobytes() for t, q in probe.commands if t > t_resume}) > 1, 60,
                       "commands changing after good input returned")
        _commands_sane(probe, t_resume, p, lay)
        _commands_sane(probe, 0.0, p, lay)
        assert not b.dead(), [c.name for c in b.dead()]
    finally:
        probe.close()  # before the stack leaves (stack_harness.teardown)
        b.stop(grace_s=5.0)
