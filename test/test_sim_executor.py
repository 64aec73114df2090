"""Closed loop through the real executor: a scripted push, sent as chunks, drives sim_node's palm; the sim judges success."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

import msg_adapters as ma  # noqa: E402
from dextacwam_ros import stack  # noqa: E402
from dextacwam_ros.core.realtime import set_fifo  # noqa: E402
from dextacwam_ros.layout import load_layout, params_dir  # noqa: E402
from dextacwam_ros.nodes.runner import PARENT_PID_ENV  # noqa: E402
from dextacwam_ros.sim.evaluate import expert_chunk  # noqa: E402
from dextacwam_ros.sim.tasks import PushPlan, seeded_cube_start  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LAY = load_layout()
SEED = 7
pytestmark = pytest.mark.timeout(240)  # liveness bound only


def _start(module: str, log: Path, *ros_args: str) -> subprocess.Popen:
    # output to a file, not a pipe: a pipe nobody reads until the end fills up (64 KiB) when a loaded machine
    # makes the nodes log more, and then blocks the node in its next write
    env = dict(os.environ, **{PARENT_PID_ENV: str(os.getpid())})
    with open(log, "wb") as fh:
        return subprocess.Popen([sys.executable, "-m", module, "--ros-args", *ros_args], cwd=ROOT, env=env,
                                stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(p: subprocess.Popen, log: Path) -> str:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGINT)
    try:
        p.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    return log.read_text(errors="replace")


def test_a_scripted_push_through_the_executor_succeeds_in_the_sim(tmp_path) -> None:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

    from dextacwam_ros.nodes.common import CHUNK_QOS, COMMAND_QOS, DIAG_QOS, STATE_QOS

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("sim_push_expert", context=ctx)
    lock = threading.Lock()
    poses: dict[str, dict[int, np.ndarray]] = {h: {} for h in LAY.hands}
    task_msgs: list[str] = []
    n_targets = [0]

    def on_pose(h: str, m: PoseStamped) -> None:
        with lock:
            poses[h][ma.stamp_ns(m)] = ma.pose_to_matrix(m)

    def on_diag(m: DiagnosticArray) -> None:
        with lock:
            task_msgs.extend(st.message for st in m.status if st.name == "dextacwam/sim_node/task")

    def on_target(_m: PoseStamped) -> None:
        with lock:
            n_targets[0] += 1

    for h in LAY.hands:
        node.create_subscription(PoseStamped, LAY.topic("ee_pose", hand=h), lambda m, h=h: on_pose(h, m), STATE_QOS)
    node.create_subscription(DiagnosticArray, LAY.topic("diagnostics"), on_diag, DIAG_QOS)
    node.create_subscription(PoseStamped, LAY.topic("ee_target", hand=LAY.hands[0]), on_target, COMMAND_QOS)
    pub_arms = node.create_publisher(MultiDOFJointTrajectory, LAY.topic("chunk_arms"), CHUNK_QOS)
    pub_hands = node.create_publisher(JointTrajectory, LAY.topic("chunk_hands"), CHUNK_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        set_fifo(stack.node("monitor_node").process_priority)  # as the stack tests' probes: ahead of normal jobs
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin)
    spinner.start()
    logs = {n: tmp_path / f"{n}.log" for n in ("executor_node", "sim_node")}
    executor = _start("dextacwam_ros.nodes.executor_node", logs["executor_node"], "--params-file", str(params_dir() / "stack.yaml"))
    sim = _start("dextacwam_ros.nodes.sim_node", logs["sim_node"], "-p", f"seed:={SEED}", "-p", "task:=push",
                 "-p", "camera_height:=48", "-p", "camera_width:=64")
    outs = {}
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (all(poses[h] for h in LAY.hands) and executor_ready(node)):
            assert sim.poll() is None and executor.poll() is None, (sim.poll(), executor.poll())
            time.sleep(0.1)
        with lock:
            t_start = max(set(poses[LAY.hands[0]]) & set(poses[LAY.hands[1]]))
            T_start = {h: poses[h][t_start] for h in LAY.hands}
        plan = PushPlan(seeded_cube_start(SEED, LAY), T_start[LAY.hands[0]][:3, 3], hand=LAY.hands[0])
        t_ready = time.monotonic()
        deadline = time.monotonic() + plan.duration_s * 4 + 30
        while time.monotonic() < deadline:
            with lock:
                t0 = max(set(poses[LAY.hands[0]]) & set(poses[LAY.hands[1]]))
                anchor = {h: poses[h][t0] for h in LAY.hands}
                done = any(msg.endswith(": success") for msg in task_msgs)
            if done:
                break
            # the first hand follows the plan, the other holds still
            rel = expert_chunk(plan, t_start, t0, anchor, T_start, LAY)
            arms, hands = ma.chunk_to_msgs(t0, rel, np.zeros((LAY.chunk_len, len(LAY.hand_joint_names))), LAY)
            pub_arms.publish(arms)
            pub_hands.publish(hands)
            time.sleep(0.2)
        with lock:
            msgs, targets = list(task_msgs), n_targets[0]
        print(f"\nplan {plan.duration_s:.1f} s; success after {time.monotonic() - t_ready:.1f} s; {targets} executor targets")
    finally:
        stop.set()  # this process's node goes before the nodes it talks to leave (stack_harness.teardown)
        spinner.join(timeout=5)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        outs["sim_node"] = _stop(sim, logs["sim_node"])
        outs["executor_node"] = _stop(executor, logs["executor_node"])
    assert targets > 30, (targets, outs["executor_node"][-2000:])
    assert msgs and msgs[0].endswith(": not yet"), msgs[:3]  # the cube started away from the goal
    assert msgs[-1] == "push: success", (msgs[-3:], outs["sim_node"][-2000:], outs["executor_node"][-3000:])
    assert sim.returncode == 0 and executor.returncode == 0, outs


def executor_ready(node) -> bool:
    """The executor subscribes to the chunk topic (it is up and discovered)."""
    return node.count_subscribers(LAY.topic("chunk_arms")) > 0
