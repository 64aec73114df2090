"""The split deployment end to end: `dextacwam-stack --split gpu` and `--split robot --bag bags/demo`
on two ROS domains, joined only by their two zenoh_bridge processes over Zenoh on localhost. The
robot side's report must show chunks arriving from the GPU side and commands executed (counts only)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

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


def test_split_halves_linked_only_by_zenoh_run_the_demo(tmp_path):
    port = free_port()
    base = [sys.executable, "-m", "dextacwam_ros.bringup"]
    gpu_cmd = base + ["--split", "gpu", "--domain-id", str(other_domain(ros_domain())), "--log-dir", str(tmp_path / "gpu"),
                      "--zenoh-connect", f"tcp/127.0.0.1:{port}"]
    robot_cmd = base + ["--split", "robot", "--domain-id", str(ros_domain()), "--log-dir", str(tmp_path / "robot"),
                        "--zenoh-listen", f"tcp/127.0.0.1:{port}", "--bag", str(DEMO_BAG), "--report", str(tmp_path / "report.json"),
                 # 30 s of looped replay: the first chunks through two bridges take seconds on a loaded machine
                 "--loop", "--duration", "30"]
    gpu = subprocess.Popen(gpu_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        robot = subprocess.run(robot_cmd, check=False, capture_output=True, text=True, timeout=300)
        gpu.send_signal(signal.SIGINT)
        gpu_out, _ = gpu.communicate(timeout=20)
    finally:
        if gpu.poll() is None:
            _kill_tree(gpu)
    assert robot.returncode == 0, robot.stdout[-3000:] + robot.stderr[-2000:]
    assert gpu.returncode == 0 and "unclean exits" not in gpu_out, gpu_out[-3000:]
    assert "inference node ready" in robot.stdout  # seen on the robot side's /diagnostics, through the bridges
    report = json.loads((tmp_path / "report.json").read_text())
    run, nodes = report["run"], report["nodes"]
    assert run["chunks_received"] >= 3, run
    assert run["commands"] >= 30 and run["non_finite_commands"] == 0, run
    robot_bridge, gpu_bridge = nodes["zenoh_bridge_robot"], nodes["zenoh_bridge_gpu"]  # the GPU side's, forwarded
    assert float(robot_bridge["/dextacwam/action_chunk.received"]) >= 3
    assert float(gpu_bridge["/dextacwam/action_chunk.sent"]) >= float(robot_bridge["/dextacwam/action_chunk.received"])
    assert float(gpu_bridge["/dextacwam/tactile/left.received"]) > 0 and float(gpu_bridge["/joint_states.received"]) > 0
    assert robot_bridge["dropped_messages"] == "0" and gpu_bridge["dropped_messages"] == "0"
    assert set(report["processes"]) >= {"zenoh_bridge", "executor_node", "camera_node", "tactile_node"}
    assert "inference_node" not in report["processes"]  # it ran on the other side
