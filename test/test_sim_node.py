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


def _spin(node, ctx) -> tuple:
    """(executor, stop event, thread) spinning this test's listener node until stop is set."""
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)])
    spinner.start()
    return ex, stop, spinner


def _start_sim_node(*params: str) -> subprocess.Popen:
    """sim_node at a small camera size with the given `name:=value` parameters; output piped."""
    cmd = [sys.executable, "-m", "dextacwam_ros.nodes.sim_node", "--ros-args",
           *(a for p in ("camera_height:=96", "camera_width:=128", *params) for a in ("-p", p))]
    env = dict(os.environ, **{PARENT_PID_ENV: str(os.getpid())})
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def _teardown(node, ctx, ex, stop: threading.Event, spinner: threading.Thread, proc: subprocess.Popen) -> str:
    """This process's node goes before sim_node leaves (stack_harness.teardown); sim_node's output."""
    stop.set()
    spinner.join(timeout=5)
    ex.shutdown()
    node.destroy_node()
    import rclpy

    rclpy.try_shutdown(context=ctx)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        return proc.communicate(timeout=30)[0]
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.communicate()[0]


def test_sim_node_publishes_the_robot_topics_and_follows_an_ee_target() -> None:
    import rclpy
    from geometry_msgs.msg import PoseStamped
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
    ex, stop, spinner = _spin(node, ctx)
    proc = _start_sim_node("seed:=4")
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
        out = _teardown(node, ctx, ex, stop, spinner, proc)
    assert proc.returncode == 0, out[-3000:]
    assert "Traceback" not in out and "terminate called" not in out, out[-3000:]
    stopped = [ln for ln in out.splitlines() if "stopped after" in ln]
    print(f"\nreceived {counts}\n{stopped}")
    assert stopped and "'refused_nonfinite': 0" not in stopped[0], out[-3000:]  # the NaN targets were counted


def test_lockstep_sim_node_steps_only_on_grants_and_a_missing_grant_is_a_counted_stall() -> None:
    """lockstep:=true with this test as the one participant: the world publishes a frame only after the grant of
    the one before; without a grant it stands still, until lockstep_stall_s has passed, then steps once and
    counts the stall (never a hung world)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image, JointState
    from std_msgs.msg import Header

    from dextacwam_ros.core.lockstep import encode_grant
    from dextacwam_ros.nodes.common import DIAG_QOS, LOCKSTEP_QOS, SENSOR_QOS, STATE_QOS

    stall_s = 8.0  # far longer than the 1.5 s without a grant below, even on a loaded machine
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("lockstep_test_participant", context=ctx)
    lock = threading.Lock()
    clocks: list[int] = []
    stalls: list[float] = []

    def on_clock(msg: Clock) -> None:
        with lock:
            clocks.append(ma.time_to_ns(msg.clock))

    def on_latency(msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.hardware_id == "sim_node":
                vals = {kv.key: kv.value for kv in st.values}
                if "lockstep_stalls" in vals:
                    with lock:
                        stalls.append(float(vals["lockstep_stalls"]))

    # sim_node starts once every topic it publishes has a subscriber: stand in for the stack's
    for topic in [LAY.topic("camera_raw", view=LAY.cameras[0]), *LAY.tactile_topics().values()]:
        node.create_subscription(Image, topic, lambda m: None, SENSOR_QOS)
    node.create_subscription(JointState, LAY.topic("joint_states"), lambda m: None, STATE_QOS)
    for h in LAY.hands:
        node.create_subscription(PoseStamped, LAY.topic("ee_pose", hand=h), lambda m: None, STATE_QOS)
    node.create_subscription(Clock, "/clock", on_clock, 10)
    node.create_subscription(DiagnosticArray, LAY.topic("latency"), on_latency, DIAG_QOS)
    grants = node.create_publisher(Header, LAY.topic("lockstep"), LOCKSTEP_QOS)
    ex, stop, spinner = _spin(node, ctx)
    proc = _start_sim_node("seed:=2", "lockstep:=true", "lockstep_participants:=['executor_node']",
                           f"lockstep_stall_s:={stall_s}", "real_time_factor:=100.0")

    def frames() -> list[int]:
        with lock:
            return sorted(set(clocks))

    def wait(pred, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not pred():
            assert proc.poll() is None, proc.communicate()[0][-3000:]
            assert time.monotonic() < deadline, f"timed out waiting for {what}: clocks {frames()[-5:]}"
            time.sleep(0.02)

    def grant(t_ns: int) -> None:
        grants.publish(Header(stamp=ma.ns_to_time(t_ns), frame_id=encode_grant("executor_node", 0)))

    try:
        wait(lambda: len(frames()) >= 2, 120, "the origin and the first frame")  # origin, then frame 1 ungranted
        origin, first = frames()[0], frames()[1]
        period = LAY.period_ns
        assert first - origin == period
        for k in range(1, 6):  # each grant lets the world take exactly one step
            grant(origin + k * period)
            wait(lambda k=k: frames()[-1] >= origin + (k + 1) * period, 60, f"frame {k + 1}")
        time.sleep(1.5)  # no grant for well under lockstep_stall_s: the world stands still
        assert frames()[-1] == origin + 6 * period, [(t - origin) / period for t in frames()[-4:]]
        wait(lambda: frames()[-1] >= origin + 7 * period, stall_s + 60, "the step after a stall")
        wait(lambda: bool(stalls) and stalls[-1] >= 1, 30, "the stall on /dextacwam/latency")
    finally:
        _teardown(node, ctx, ex, stop, spinner, proc)
