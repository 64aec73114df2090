"""sim_node over real DDS: it publishes exactly bag_replay's robot topics (and /clock), and its palm follows an EE target."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

import msg_adapters as ma  # noqa: E402
from dextacwam_ros.bringup import replay_topics  # noqa: E402
from dextacwam_ros.layout import load_layout, params_dir  # noqa: E402
from dextacwam_ros.nodes.runner import PARENT_PID_ENV  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LAY = load_layout()
N_MIN = 10
pytestmark = pytest.mark.timeout(240)  # liveness bound only: a loaded machine starts nodes slowly


def test_sim_node_publishes_the_robot_topics_and_follows_an_ee_target() -> None:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image, JointState

    from dextacwam_ros.nodes.common import COMMAND_QOS, SENSOR_QOS, STATE_QOS
    from dextacwam_ros.sim.world import home_pose

    robot = replay_topics(ROOT / "bags" / "demo", params_dir() / "stack.yaml", {})  # what bag_replay publishes
    types = {t: Image for t in robot}
    types[LAY.topic("joint_states")] = JointState
    for h in LAY.hands:
        types[LAY.topic("ee_pose", hand=h)] = PoseStamped
    types["/clock"] = Clock

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("sim_test_listener", context=ctx)
    lock = threading.Lock()
    got: dict[str, list] = defaultdict(list)
    bad: list[str] = []

    def on_msg(topic: str, msg) -> None:
        try:
            if isinstance(msg, Image):
                arr = ma.image_to_array(msg, topic)
                assert arr.size > 0 and msg.header.stamp.sec > 0
                value = (ma.stamp_ns(msg), int(arr.astype(np.int64).sum()))
            elif isinstance(msg, JointState):
                q = ma.joint_state_to_vector(msg, LAY.all_joint_names, source=topic)  # finite, every joint
                value = (ma.stamp_ns(msg), q)
            elif isinstance(msg, PoseStamped):
                value = (ma.stamp_ns(msg), ma.pose_to_matrix(msg, topic))
            else:
                value = (ma.time_to_ns(msg.clock), None)
        except (AssertionError, ValueError) as exc:
            bad.append(f"{topic}: {exc}")
            return
        with lock:
            got[topic].append(value)

    for topic, cls in types.items():
        qos = SENSOR_QOS if cls is Image else STATE_QOS
        node.create_subscription(cls, topic, lambda m, t=topic: on_msg(t, m), qos)
    target_pub = node.create_publisher(PoseStamped, LAY.topic("ee_target", hand=LAY.hands[0]), COMMAND_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)])
    spinner.start()
    cmd = [sys.executable, "-m", "dextacwam_ros.nodes.sim_node", "--ros-args", "-p", "seed:=4",
           "-p", "camera_height:=96", "-p", "camera_width:=128"]
    env = dict(os.environ, **{PARENT_PID_ENV: str(os.getpid())})
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    out = ""
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not all(len(got[t]) >= N_MIN for t in types):
            assert proc.poll() is None, proc.communicate()[0]
            time.sleep(0.1)
        with lock:
            counts = {t: len(v) for t, v in got.items()}
        assert all(counts.get(t, 0) >= N_MIN for t in types), counts
        assert not bad, bad[:5]
        # exactly bag_replay's robot topics (plus /clock and the stack's own diagnostics) come from sim_node
        published = {t for t, _ in node.get_publisher_names_and_types_by_node("sim_node", "/")}
        assert published - {"/rosout", "/parameter_events", "/diagnostics", LAY.topic("latency")} == set(robot) | {"/clock"}
        with lock:
            clocks = [c for c, _ in got["/clock"]]
            js = [s for s, _ in got[LAY.topic("joint_states")]]
            tac = got[LAY.tactile_topics()[(LAY.hands[0], LAY.fingers[0])]]
        assert all(b > a for a, b in zip(clocks, clocks[1:], strict=False))
        assert all(b > a for a, b in zip(js, js[1:], strict=False))
        assert abs(js[-1] - time.time_ns()) < 30e9  # stamped on the node's clock
        assert len({s for _, s in tac}) > 1  # a live sensor: the LED flicker changes the free-space image

        # an EE target: the palm moves to it; a non-finite one is refused and does not move it
        topic_pose = LAY.topic("ee_pose", hand=LAY.hands[0])
        T = home_pose(0)
        T[:3, 3] += np.array([0.06, -0.05, -0.08])
        nan_T = ma.matrix_to_pose_stamped(T, time.time_ns(), LAY.base_frame)
        nan_T.pose.position.x = float("nan")
        t_sent = time.monotonic()
        while time.monotonic() - t_sent < 60:
            target_pub.publish(ma.matrix_to_pose_stamped(T, time.time_ns(), LAY.base_frame))
            target_pub.publish(nan_T)
            with lock:
                last = got[topic_pose][-1][1]
            if np.linalg.norm(last[:3, 3] - T[:3, 3]) < 0.01:
                break
            time.sleep(0.1)
        with lock:
            last = got[topic_pose][-1][1]
        assert np.linalg.norm(last[:3, 3] - T[:3, 3]) < 0.01, (last[:3, 3], T[:3, 3])
        assert np.all(np.isfinite(last))
    finally:
        stop.set()  # this process's node goes before sim_node leaves (stack_harness.teardown)
        spinner.join(timeout=5)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            out = proc.communicate(timeout=30)[0]
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out = proc.communicate()[0]
    assert proc.returncode == 0, out[-3000:]
    assert "Traceback" not in out and "terminate called" not in out, out[-3000:]
    stopped = [ln for ln in out.splitlines() if "stopped after" in ln]
    print(f"\nreceived {counts}\n{stopped}")
    assert stopped and "'refused_nonfinite': 0" not in stopped[0], out[-3000:]  # the NaN targets were counted
