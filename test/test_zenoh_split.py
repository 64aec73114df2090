"""The split deployment end to end: `dextacwam-stack --split gpu` and `--split robot --bag bags/demo`
on two ROS domains, joined only by their two zenoh_bridge processes over Zenoh on localhost. The
robot side's report must show chunks arriving from the GPU side and commands executed (counts only)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from stack_harness import DEMO_BAG
from zenoh_harness import free_port, other_domain, ros_domain

pytestmark = pytest.mark.timeout(400)


def _kill_tree(p: subprocess.Popen) -> None:
    try:
        kids = psutil.Process(p.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        kids = []
    for k in kids:
        try:
            k.kill()
        except psutil.NoSuchProcess:
            pass
    p.kill()


def _report(path) -> dict:
    try:
        return json.loads(path.read_text())  # written atomically (os.replace) by the monitor
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def _count(report: dict, node: str, key: str) -> float:
    return float(report.get("nodes", {}).get(node, {}).get(key, 0))


def _played(report: dict) -> bool:
    """Chunks and commands on the robot side, and both bridges' own counters of the chunks they carried (each
    as its last /dextacwam/latency report had them; the GPU side's comes over the link, a period or so later)."""
    run = report.get("run", {})
    return (run.get("chunks_received", 0) >= 3 and run.get("commands", 0) >= 30
            and _count(report, "zenoh_bridge_robot", "/dextacwam/action_chunk.received") >= 3
            and _count(report, "zenoh_bridge_gpu", "/dextacwam/action_chunk.sent") >= 3)


def _why_not(report: dict) -> str:
    """What the report says about the path a chunk takes: the run, and the GPU side's counters."""
    nodes = report.get("nodes", {})
    gpu = {n: {k: v for k, v in nodes.get(n, {}).items() if k.split(".")[-1] not in ("p50", "p95", "p99", "mean")}
           for n in ("compressor_node", "inference_node", "zenoh_bridge_gpu", "zenoh_bridge_robot")}
    return json.dumps({"run": report.get("run", {}), **gpu})


def _alive(*procs: subprocess.Popen) -> bool:
    for p in procs:
        assert p.poll() is None, f"{p.args[3:5]} exited with {p.returncode}: {p.communicate()[0][-3000:]}"
    return True


# The freshness limits of params/stack.yaml are set for the tiny model on an idle 2-core machine. Here every
# observation and chunk also crosses two bridges, with twice the processes on the same 2 cores; on a loaded CI
# machine the compressor found no tactile capture younger than 0.3 s for 300 s and no chunk was made. This test
# is about the link, so the limits are widened on both sides; the limits themselves are tested on the single-host
# stack (test_stack_stream_faults.py, test_stack_tactile_faults.py).
LOADED_MACHINE = {
    "gpu": ["compressor_node:max_age_s:=3.0", "compressor_node:request_wait_s:=1.0",
            "inference_node:max_obs_age_s:=5.0", "inference_node:latent_timeout_s:=5.0"],
    "robot": ["executor_node:max_chunk_age_s:=5.0"],
}


def _params(side: str) -> list[str]:
    return [a for p in LOADED_MACHINE[side] for a in ("-p", p)]


def _stopped(proc: subprocess.Popen, log_dir: Path, timeout_s: float = 60.0) -> tuple[str, str]:
    """The side's output once it has stopped; a side that does not stop in timeout_s fails the test with what it
    printed and its nodes' last log lines (a stop drains three nodes on a loaded machine: seconds, not a minute)."""
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired as e:
        out = e.output.decode(errors="replace") if isinstance(e.output, bytes) else (e.output or "")
        logs = "\n".join(f"--- {f.name}:\n" + "\n".join(f.read_text(errors="replace").splitlines()[-15:])
                         for f in sorted(log_dir.glob("*.log")))
        raise AssertionError(f"{proc.args[-6:]} did not stop {timeout_s:.0f} s after SIGINT:\n{out[-3000:]}\n{logs}") from e


def test_split_halves_linked_only_by_zenoh_run_the_demo(tmp_path):
    port = free_port()
    base = [sys.executable, "-m", "dextacwam_ros.bringup"]
    gpu_cmd = base + _params("gpu") + ["--split", "gpu", "--domain-id", str(other_domain(ros_domain())), "--log-dir", str(tmp_path / "gpu"),
                      "--zenoh-connect", f"tcp/127.0.0.1:{port}"]
    robot_cmd = base + _params("robot") + ["--split", "robot", "--domain-id", str(ros_domain()), "--log-dir", str(tmp_path / "robot"),
                        "--zenoh-listen", f"tcp/127.0.0.1:{port}", "--bag", str(DEMO_BAG), "--report", str(tmp_path / "report.json"),
                        "--loop"]
    gpu = subprocess.Popen(gpu_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    robot = subprocess.Popen(robot_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    report_path = tmp_path / "report.json"
    try:
        # through two bridges on a loaded 2-core machine a chunk can arrive older than the executor's age limit
        # (refused, counted), and the monitor (the lowest real-time priority) can fall behind: the replay runs
        # until the monitor's report, rewritten every 2 s, shows chunks played, not for a fixed time
        t0 = time.monotonic()
        while not _played(_report(report_path)):
            _alive(robot, gpu)
            assert time.monotonic() - t0 < 300, f"no chunks played in 300 s: {_why_not(_report(report_path))}"
            time.sleep(0.5)
        robot.send_signal(signal.SIGINT)
        robot_out, robot_err = _stopped(robot, tmp_path / "robot")
        gpu.send_signal(signal.SIGINT)
        gpu_out, _ = _stopped(gpu, tmp_path / "gpu")
    finally:
        for p in (robot, gpu):
            if p.poll() is None:
                _kill_tree(p)
    assert robot.returncode == 0, robot_out[-3000:] + robot_err[-2000:]
    assert gpu.returncode == 0 and "unclean exits" not in gpu_out, gpu_out[-3000:]
    assert "inference node ready" in robot_out  # seen on the robot side's /diagnostics, through the bridges
    report = json.loads(report_path.read_text())
    run, nodes = report["run"], report["nodes"]
    assert run["chunks_received"] >= 3, run
    assert run["commands"] >= 30 and run["non_finite_commands"] == 0, run
    robot_bridge, gpu_bridge = nodes["zenoh_bridge_robot"], nodes["zenoh_bridge_gpu"]  # the GPU side's, forwarded
    # each side's counters as its last /dextacwam/latency report had them: the GPU side's comes over the link and
    # can be a report period older than the robot side's, so the two are not compared with each other
    assert float(robot_bridge["/dextacwam/action_chunk.received"]) >= 3
    assert float(gpu_bridge["/dextacwam/action_chunk.sent"]) >= 3
    assert float(gpu_bridge["/dextacwam/tactile/left.received"]) > 0 and float(gpu_bridge["/joint_states.received"]) > 0
    assert robot_bridge["dropped_messages"] == "0" and gpu_bridge["dropped_messages"] == "0"
    # bytes per direction, counted on both ends of the link (the split benchmark's bytes/s)
    for side in (robot_bridge, gpu_bridge):
        assert float(side["bytes_sent"]) > 0 and float(side["bytes_received"]) > 0, side
    assert float(robot_bridge["wire_ms.chunk.count"]) >= 3 and float(gpu_bridge["wire_ms.image.count"]) > 0
    assert set(report["processes"]) >= {"zenoh_bridge", "executor_node", "camera_node", "tactile_node"}
    assert "inference_node" not in report["processes"]  # it ran on the other side
