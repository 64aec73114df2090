"""Faults on the running stack (real processes, real DDS, the demo bag looping):
inference node killed and restarted, camera feed killed and restarted."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

import msg_adapters as ma
from stack_harness import DEMO_BAG, Probe, model_ready, replay_args, start_stack

pytestmark = pytest.mark.timeout(400)

EXEC = "dextacwam/executor_node/executor"
INFER = "dextacwam/inference_node/inference"


def _kill(b, name):
    for c in b.children:
        if c.name == name and c.proc.poll() is None:
            os.killpg(c.proc.pid, signal.SIGKILL)
            c.proc.wait(timeout=5)
    b.children = [c for c in b.children if c.name != name]


def _playing_since(probe, t):
    return lambda: any(d.name == EXEC and d.level == ma.OK and d.t > t for d in probe.diag)


def test_inference_and_camera_faults_hold_then_resume(tmp_path):
    b = start_stack(tmp_path)
    probe = Probe()
    try:
        probe.wait_for(model_ready(probe), 150, "inference node ready")
        b.start("bag_replay", replay_args(DEMO_BAG, "loop:=true"))
        probe.wait_for(_playing_since(probe, 0), 60, "executor playing a chunk")
        time.sleep(2.0)

        # -- inference node dies: finish the valid part of the current chunk, then hold + ERROR --
        t_kill = time.monotonic()
        kill_ns = probe.now_ns()
        _kill(b, "inference_node")
        probe.wait_for(lambda: any(d.name == EXEC and d.level == ma.ERROR and d.t > t_kill for d in probe.diag),
                       5.0, "executor ERROR after the inference node died")
        t_err = next(d.t for d in probe.diag if d.name == EXEC and d.level == ma.ERROR and d.t > t_kill)
        assert t_err - t_kill <= 1.8 + 0.8, f"ERROR came {t_err - t_kill:.2f} s after the kill"
        time.sleep(1.0)
        with probe.lock:
            poses = [(t, T) for t, T in probe.targets["left"] if t > t_kill - 0.1]
            held = [q for t, q in probe.commands if t > t_err + 0.2]
            # the executor's rate, from its tick stamps (this subscriber's arrivals bunch up under load)
            stamps = [t for t in probe.command_stamps if t >= kill_ns]
            rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
            assert (stamps[-1] - kill_ns) / 1e9 > 1.5, "commands stopped after the kill"
        changes = [t for (t0, a), (t, b_) in zip(poses, poses[1:]) if not np.array_equal(a, b_)]
        # the executor went on playing what was left of the current chunk, then held
        assert changes and changes[-1] - t_kill > 0.1, "commands froze as soon as the server died"
        assert changes[-1] <= t_err + 0.3, "commands kept changing after the executor reported the hold"
        assert len(held) >= 15, "the executor stopped publishing while holding"
        assert all(np.array_equal(held[0], q) for q in held), "hold must repeat the last command, not extrapolate"
        assert rate == pytest.approx(30.0, abs=2.0), f"command rate {rate:.1f} Hz across the fault"

        # -- restart it: commands resume --
        t_restart = time.monotonic()
        b.start("inference_node")
        probe.wait_for(_playing_since(probe, t_restart), 150, "executor playing again after the restart")

        # -- camera feed dies: inference pauses with STALE, resumes when it returns --
        t_cam = time.monotonic()
        _kill(b, "camera_node")
        probe.wait_for(lambda: any(d.name == INFER and d.level == ma.STALE and "camera" in d.message and d.t > t_cam
                                   for d in probe.diag), 10.0, "inference STALE naming the camera")
        probe.wait_for(lambda: any(d.name == EXEC and d.level == ma.ERROR and d.t > t_cam for d in probe.diag),
                       6.0, "executor holding (ERROR) without fresh chunks")
        t_cam_back = time.monotonic()
        b.start("camera_node")
        probe.wait_for(_playing_since(probe, t_cam_back), 60, "executor playing after the camera returned")
        with probe.lock:
            after = [t for t in probe.chunks if t > t_cam_back]
        assert after, "no chunk after the camera came back"
    finally:
        b.stop(grace_s=5.0)
        probe.close()
