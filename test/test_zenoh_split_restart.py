"""The split deployment with its link broken and restored while it runs.

Robot side (this test's ROS domain): camera, tactile, executor, bag replay, the robot's bridge. GPU side
(another domain): compressor, inference, the GPU's bridge, joined to the robot only by Zenoh on localhost.
The GPU bridge is killed (SIGKILL, as a crash): the robot side says so on /diagnostics, the executor plays
out what it has and holds (ERROR), no chunk arrives while the link is down and the held command does not
move. A new bridge process restores the flow; no other process is restarted. Events and counts only."""

from __future__ import annotations

import time

import numpy as np
import pytest
from stack_harness import DEMO_BAG, Probe, model_ready, replay_args
from zenoh_harness import free_port, other_domain, ros_domain, start_bridge

import msg_adapters as ma
from dextacwam_ros.bringup import Bringup
from dextacwam_ros.layout import params_dir

pytestmark = pytest.mark.timeout(600)


def test_gpu_bridge_killed_then_restarted_holds_then_resumes_without_restarting_nodes(tmp_path):
    port = free_port()
    d_robot, d_gpu = ros_domain(), other_domain(ros_domain())
    endpoint = f"tcp/127.0.0.1:{port}"
    robot = start_bridge(tmp_path / "robot", d_robot, "robot", "gpu", listen=endpoint)
    for name in ("executor_node", "tactile_node", "camera_node"):
        robot.start(name)
    gpu = Bringup(params_dir() / "stack.yaml", tmp_path / "gpu" / "logs", {}, domain_id=d_gpu)
    for name in ("inference_node", "compressor_node"):
        gpu.start(name)
    link = start_bridge(tmp_path / "link1", d_gpu, "gpu", "robot", connect=endpoint)
    relink = None
    probe = Probe()  # on the robot's domain
    lay = probe.lay
    try:
        probe.wait_for(model_ready(probe), 300, "inference node ready (its /diagnostics through the bridges)")
        robot.start("bag_replay", replay_args(DEMO_BAG, "loop:=true"))
        probe.wait_for(lambda: len(probe.chunks) >= 2 and len(probe.commands) >= 30
                       and probe.counter("executor_node", "chunks_accepted") >= 2, 300, "chunks played through the link")
        pids = {c.name: c.proc.pid for c in robot.children + gpu.children if c.name != "bag_replay"}

        # -- the link breaks ------------------------------------------------------------------
        exhausted0 = probe.counter("executor_node", "executor.exhausted")
        t_kill = time.monotonic()
        link.children[0].proc.kill()
        probe.wait_for(lambda: any(d.level == ma.ERROR and "gone" in d.message
                                   for d in probe.diag_since(t_kill, "zenoh_bridge_robot/peer")),
                       30, "robot bridge reports the GPU side gone")
        # chunks already on their way to the robot side at the kill may still land for a moment (a loaded
        # machine); once none has come for longer than a chunk lasts (54 steps, 1.8 s), the executor holds
        chunk_s = lay.chunk_len * lay.period_ns / 1e9
        # what it held was a chunk played out (or, on a machine too slow for the chunks' age limit, one it never had),
        # waited for too: the node's latency snapshot with the new count may come after its /diagnostics ERROR
        probe.wait_for(lambda: time.monotonic() - max(probe.chunks, default=t_kill) > chunk_s + 0.7
                       and any(d.level == ma.ERROR for d in probe.diag_since(t_kill, "executor_node/executor"))
                       and (probe.counter("executor_node", "executor.exhausted") > exhausted0
                            or probe.counter("executor_node", "rejected.TOO_OLD") > 0),
                       120, "executor plays out its chunk and holds with an ERROR")
        t_hold = time.monotonic()
        time.sleep(2.0)
        with probe.lock:
            late_chunks = [t for t in probe.chunks if t > t_hold]
            held = [T for t, T in probe.targets[lay.hands[0]] if t > t_hold + 0.2]
        assert not late_chunks, f"{len(late_chunks)} chunks arrived with the link down"
        assert len(held) >= 10, f"{len(held)} commands while holding"  # the executor keeps commanding: the hold
        assert all(np.allclose(T, held[0]) for T in held), "the held command moved with no chunk to play"

        # -- a new bridge process restores it ---------------------------------------------------
        t_restart = time.monotonic()
        relink = start_bridge(tmp_path / "link2", d_gpu, "gpu", "robot", connect=endpoint)
        probe.wait_for(lambda: any(d.level == ma.OK for d in probe.diag_since(t_restart, "zenoh_bridge_robot/peer")),
                       60, "robot bridge sees the GPU side again")
        switches0 = probe.counter("executor_node", "executor.chunk_switches")
        probe.wait_for(lambda: sum(1 for t in probe.chunks if t > t_restart) >= 2
                       and probe.counter("executor_node", "executor.chunk_switches") > switches0,
                       180, "chunks reach the executor again")
        alive = {c.name: c.proc.pid for c in robot.children + gpu.children if c.name != "bag_replay" and c.proc.poll() is None}
        assert alive == pids, f"processes restarted or died: before {pids}, now {alive}"
    finally:
        probe.close()
        for b in (robot, gpu, link, relink):
            if b is not None:
                b.stop()
