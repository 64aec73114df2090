"""Faults on the running stack (real processes, real DDS, the demo bag looping):
inference node killed and restarted, camera feed killed and restarted. Checked by events and by the
executor's tick stamps, never by wall-clock delays (those are in test_stack_timing.py, `-m bench`)."""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass

import numpy as np
import pytest
from stack_harness import DEMO_BAG, Probe, model_ready, on_tick_grid, replay_args, start_stack

import msg_adapters as ma

pytestmark = pytest.mark.timeout(900)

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


def _error_since(probe, t):
    return next((d.t for d in probe.diag if d.name == EXEC and d.level == ma.ERROR and d.t > t), None)


HELD = 30  # commands to see after the newest chunk ran out (one second of ticks)


@dataclass
class KillObservation:
    """What the probe saw around a SIGKILL of the inference node (stamps on the executor's tick clock)."""

    t_kill: float                              # monotonic, this process
    kill_ns: int                               # ROS clock at the kill
    t_err: float                               # monotonic: the executor's first ERROR after the kill
    chunk_end_ns: int                          # t0 + chunk_len * period of the newest chunk before the kill
    commands: list[tuple[int, np.ndarray]]     # (tick stamp, hand joint command) from the kill on
    poses: list[tuple[int, np.ndarray]]        # (tick stamp, left EE target) from the kill on


def kill_inference(b, probe) -> KillObservation:
    """Kill the inference node right after a chunk arrived; wait for the executor's ERROR and HELD held ticks."""
    lay = probe.lay
    n = len(probe.chunk_stamps)
    probe.wait_for(lambda: len(probe.chunk_stamps) > n, 60, "a fresh chunk")
    t_kill, kill_ns = time.monotonic(), probe.now_ns()
    _kill(b, "inference_node")
    probe.wait_for(lambda: _error_since(probe, t_kill) is not None, 60, "executor ERROR after the inference node died")
    with probe.lock:
        end_ns = probe.chunk_stamps[-1] + lay.chunk_len * lay.period_ns
    # held commands are those after the kill and after the chunk's end (on a loaded machine the chunk may have
    # run out before the kill): the same rule the caller applies to what this returns
    held_from = max(end_ns, kill_ns)
    probe.wait_for(lambda: sum(s >= held_from for s in probe.command_stamps) >= HELD
                   and sum(s >= held_from for s in probe.target_stamps["left"]) >= HELD, 60, "commands while holding")
    with probe.lock:
        commands = [(s, q) for s, (_, q) in zip(probe.command_stamps, probe.commands, strict=True) if s >= kill_ns]
        poses = [(s, T) for s, (_, T) in zip(probe.target_stamps["left"], probe.targets["left"], strict=True) if s >= kill_ns]
        t_err = _error_since(probe, t_kill)
    return KillObservation(t_kill, kill_ns, t_err, end_ns, commands, poses)


def test_inference_and_camera_faults_hold_then_resume(tmp_path):
    b = start_stack(tmp_path)
    probe = Probe()
    P = probe.lay.period_ns
    try:
        probe.wait_for(model_ready(probe), 300, "inference node ready")
        b.start("bag_replay", replay_args(DEMO_BAG, "loop:=true"))
        probe.wait_for(_playing_since(probe, 0), 120, "executor playing a chunk")

        # -- inference node dies: finish the valid part of the newest chunk, then hold + ERROR --
        k = kill_inference(b, probe)
        assert on_tick_grid([s for s, _ in k.commands], P), "command stamps left the tick grid across the fault"
        held_q = [q for s, q in k.commands if s >= k.chunk_end_ns]
        held_T = [T for s, T in k.poses if s >= k.chunk_end_ns]
        assert len(held_q) >= HELD and len(held_T) >= HELD, "the executor stopped publishing while holding"
        assert all(np.array_equal(held_q[0], q) for q in held_q), "hold must repeat the last command, not extrapolate"
        assert all(np.array_equal(held_T[0], T) for T in held_T), "hold must repeat the last EE target"
        # (whether steps of the newest chunk were left to play after the kill depends on its latency: a
        # loaded machine can deliver it too old; checked in test_stack_timing.py, -m bench)

        # -- restart it: commands resume --
        t_restart = time.monotonic()
        b.start("inference_node")
        probe.wait_for(_playing_since(probe, t_restart), 300, "executor playing again after the restart")

        # -- camera feed dies: inference pauses with STALE, resumes when it returns --
        t_cam = time.monotonic()
        _kill(b, "camera_node")
        probe.wait_for(lambda: any(d.name == INFER and d.level == ma.STALE and "camera" in d.message and d.t > t_cam
                                   for d in probe.diag), 60, "inference STALE naming the camera")
        probe.wait_for(lambda: _error_since(probe, t_cam) is not None, 60, "executor holding (ERROR) without fresh chunks")
        t_cam_back = time.monotonic()
        b.start("camera_node")
        probe.wait_for(_playing_since(probe, t_cam_back), 120, "executor playing after the camera returned")
        # the executor plays only a fresh chunk after its hold; its OK can reach this subscriber before that chunk
        probe.wait_for(lambda: any(t > t_cam_back for t in probe.chunks), 60, "a chunk after the camera came back")
        assert not [c.name for c in b.dead() if c.name != "bag_replay"]
    finally:
        probe.close()  # before the stack leaves (stack_harness.teardown)
        b.stop(grace_s=5.0)
