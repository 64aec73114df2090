"""Test harness: run the real stack (one process per node, real DDS) and watch it from the test.

`Probe` is an rclpy node in the test process that records /diagnostics, /dextacwam/latency and
the command topics; it can also publish (bad) inputs onto the stack's input topics.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import msg_adapters as ma
from dextacwam_ros.bringup import Bringup
from dextacwam_ros.layout import load_layout, params_dir

ROOT = Path(__file__).resolve().parent.parent
DEMO_BAG = ROOT / "bags" / "demo"


@dataclass
class DiagEvent:
    t: float
    name: str
    level: int
    message: str
    values: dict[str, str] = field(default_factory=dict)


class Probe:
    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import MultiDOFJointTrajectory

        from dextacwam_ros.nodes.common import CHUNK_QOS, COMMAND_QOS, DIAG_QOS

        self.rclpy = rclpy
        self.lay = load_layout()
        self.closed = False
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("test_probe", context=self.ctx)
        self.lock = threading.RLock()  # wait_for() predicates may call the query helpers
        self.diag: list[DiagEvent] = []
        self.latency: dict[str, dict[str, str]] = {}
        self.commands: list[tuple[float, np.ndarray]] = []
        self.command_stamps: list[int] = []  # the executor's tick times (ns, ROS clock)
        self.targets: dict[str, list[tuple[float, np.ndarray]]] = defaultdict(list)
        self.target_stamps: dict[str, list[int]] = defaultdict(list)
        self.chunks: list[float] = []
        self.chunk_stamps: list[int] = []
        n = self.node
        n.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, DIAG_QOS)
        n.create_subscription(DiagnosticArray, self.lay.topic("latency"), self._on_latency, DIAG_QOS)
        n.create_subscription(JointState, self.lay.topic("hand_joint_command"), self._on_cmd, COMMAND_QOS)
        for h in self.lay.hands:
            n.create_subscription(PoseStamped, self.lay.topic("ee_target", hand=h),
                                  lambda m, h=h: self._on_target(h, m), COMMAND_QOS)
        n.create_subscription(MultiDOFJointTrajectory, self.lay.topic("chunk_arms"), self._on_chunk, CHUNK_QOS)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(n)
        self.thread = threading.Thread(target=self._spin, daemon=False)
        self.thread.start()

    def _spin(self) -> None:
        # the probe stands in for the robot's consumers: at the monitor's real-time priority (stack.NodeSpec),
        # above normal-priority load, so it does not lose commands from its keep-last queues
        from dextacwam_ros import stack
        from dextacwam_ros.core.realtime import set_fifo

        set_fifo(stack.node("monitor_node").process_priority)
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - context shut down at close
            pass

    def _on_diag(self, msg: Any) -> None:
        now = time.monotonic()
        with self.lock:
            for st in msg.status:
                self.diag.append(DiagEvent(now, st.name, ma.status_level(st), st.message, ma.status_values(st)))

    def _on_latency(self, msg: Any) -> None:
        with self.lock:
            for st in msg.status:
                self.latency[st.hardware_id or st.name] = ma.status_values(st)

    def _on_cmd(self, msg: Any) -> None:
        with self.lock:
            self.commands.append((time.monotonic(), np.asarray(msg.position, dtype=np.float64)))
            self.command_stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def _on_target(self, hand: str, msg: Any) -> None:
        with self.lock:
            self.targets[hand].append((time.monotonic(), ma.pose_to_matrix(msg)))
            self.target_stamps[hand].append(ma.time_to_ns(msg.header.stamp))  # the executor's tick time

    def _on_chunk(self, msg: Any) -> None:
        with self.lock:
            self.chunks.append(time.monotonic())
            self.chunk_stamps.append(ma.time_to_ns(msg.header.stamp))  # t_obs of the chunk

    # -- queries -----------------------------------------------------------------------------
    def wait_for(self, pred: Callable[[], bool], timeout_s: float, what: str) -> float:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            with self.lock:
                if pred():
                    return time.monotonic() - t0
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}; last diagnostics:\n{self.diag_summary()}"
                             f"\n{process_forensics()}")

    def counter(self, node: str, key: str) -> float:
        """A node's counter as its newest /dextacwam/latency report has it (0 before any)."""
        with self.lock:
            return float(self.latency.get(node, {}).get(key, "0") or 0)

    def diag_since(self, t: float, name_part: str) -> list[DiagEvent]:
        with self.lock:
            return [d for d in self.diag if d.t >= t and name_part in d.name]

    def latest_diag(self, name: str) -> DiagEvent | None:
        with self.lock:
            for d in reversed(self.diag):
                if d.name == name:
                    return d
        return None

    def diag_summary(self) -> str:
        """Each diagnostic's newest status and how long ago it came (a node reports a status when it changes, so
        an old one is still the node's word, while a node that went quiet shows only as old)."""
        last: dict[str, DiagEvent] = {}
        for d in list(self.diag):
            last[d.name] = d
        now = time.monotonic()
        return "\n".join(f"  {n}: {ma.LEVEL_NAMES[d.level]} {d.message} ({now - d.t:.0f} s ago)"
                         for n, d in sorted(last.items()))

    def publisher(self, msg_type: type, topic: str) -> Any:
        from dextacwam_ros.nodes.common import SENSOR_QOS

        return self.node.create_publisher(msg_type, topic, SENSOR_QOS)

    def now_ns(self) -> int:
        return int(self.node.get_clock().now().nanoseconds)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.executor.shutdown(timeout_sec=1.0)
        self.thread.join(timeout=2.0)
        teardown(self.rclpy, self.node, self.ctx, "test probe")


def process_forensics() -> str:
    """What a timed-out wait should leave behind about the processes: the load, and for each process this test
    process started (the stack's nodes, a replay), its state, CPU time, threads and the Fast DDS shared-memory
    ports it holds open (a participant that holds no port receives nothing over shared memory)."""
    import psutil

    lines = [f"  load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; /dev/shm: "
             f"{len(list(Path('/dev/shm').glob('fastdds_port*[0-9]')))} port segments, "
             f"{len(list(Path('/dev/shm').glob('fastdds_port*_el')))} port locks"]
    for p in psutil.Process().children(recursive=True):
        try:
            with p.oneshot():
                cmd = p.cmdline()
                name = next((cmd[i + 1].rsplit(".", 1)[-1] for i, a in enumerate(cmd[:-1]) if a == "-m"), p.name())
                ports = sorted(Path(f.path).name.removeprefix("fastdds_port").removesuffix("_el")
                               for f in p.open_files() if Path(f.path).name.startswith("fastdds_port"))
                t = p.cpu_times()
                lines.append(f"  pid {p.pid} {name}: {p.status()}, cpu {t.user + t.system:.1f} s, "
                             f"{p.num_threads()} threads, shm ports {','.join(ports) or 'none'}")
        except (psutil.Error, OSError) as exc:
            lines.append(f"  pid {p.pid}: {type(exc).__name__}")
    return "processes:\n" + "\n".join(lines)


def teardown(rclpy: Any, node: Any, ctx: Any, what: str, timeout_s: float = 20.0) -> None:
    """Destroy a test's node and shut its context down.

    Close a test's nodes BEFORE stopping the stack they watch. Fast DDS 3.2 can deadlock inside a participant
    while it removes remote participants that left (eProsima/Fast-DDS#6502: a discovery thread holding the PDP
    mutex waits in ResourceEvent::unregister_timer for the event thread, which waits for that mutex); a
    destroy_publisher on that participant then waits forever, and it holds the GIL while it waits, so the whole
    test process stops (seen twice in full suite runs: the probe closed just after its stack was stopped). A
    participant closed while its peers are still up has no removal in flight. The thread with a time bound
    below only helps for calls that release the GIL; a teardown that does not return is reported and left to the
    process exit."""
    def run() -> None:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)

    t = threading.Thread(target=run, name=f"teardown {what}", daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        import warnings

        warnings.warn(f"{what}: node teardown did not return in {timeout_s:.0f} s (blocked in rclpy); left to the process exit",
                      stacklevel=2)


def replay_args(bag: Path, *extra: str) -> list[str]:
    """bag_replay parameters as the bring-up gives them: the bag, and only the topics the stack
    subscribes to (dextacwam_ros.bringup.replay_topics)."""
    from dextacwam_ros.bringup import replay_topics_param

    return [f"bag:={bag}", replay_topics_param(bag, params_dir() / "stack.yaml", {}), *extra]


def start_stack(tmp: Path, nodes: list[str] | None = None, overrides: dict[str, list[str]] | None = None) -> Bringup:
    b = Bringup(params_dir() / "stack.yaml", tmp / "logs", overrides or {}, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    for name in nodes or ["executor_node", "inference_node", "compressor_node", "tactile_node", "camera_node"]:
        b.start(name)
    return b


def model_ready(probe: Probe) -> Callable[[], bool]:
    def pred() -> bool:
        for d in reversed(probe.diag):
            if d.name == "dextacwam/inference_node/model":
                return d.message.startswith("ready")
        return False

    return pred


def on_tick_grid(stamps_ns: list[int], period_ns: int) -> bool:
    """The executor stamps each command with its tick time on a drift-free grid: stamps strictly
    increase and every difference is a whole number of periods (a missed tick leaves a gap)."""
    return all(b > a and (b - a) % period_ns == 0 for a, b in zip(stamps_ns, stamps_ns[1:], strict=False))


def run_demo(tmp: Path, *extra: str) -> tuple[dict[str, Any], Path, str, str]:
    """The README's main command on the demo bag, plus `extra` bring-up flags: (report, output bag, bring-up
    stdout, node logs)."""
    report, record = tmp / "report.json", tmp / "commands"
    cmd = [sys.executable, "-m", "dextacwam_ros.bringup", "--bag", str(DEMO_BAG), "--report", str(report),
           "--record", str(record), "--log-dir", str(tmp / "logs"), "--domain-id", os.environ["ROS_DOMAIN_ID"], *extra]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted((tmp / "logs").glob("*.log")))
    assert r.returncode == 0, f"bringup failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}\n{logs}"
    return json.loads(report.read_text()), record, r.stdout, logs


def header_stamps(bag_path: Path, topic: str) -> list[int]:
    """header.stamp of every message on a topic of a bag, in log order."""
    from dextacwam_ros.bagio import open_bag

    with open_bag(bag_path) as bag:
        return [ma.stamp_ns(m.decode()) for m in bag.messages([topic])]


def replay_start_ns(log_dir: Path, timeout_s: float = 60.0) -> int:
    """The replay-clock time at which the bag's first message was due, from bag_replay's logged restamp rule
    (a recorded time t seconds into the bag is stamped start + t * 1e9 at rate 1)."""
    import re

    deadline = time.monotonic() + timeout_s
    while True:
        path = log_dir / "bag_replay.log"
        m = re.search(r"loop 0: header\.stamp = (\d+) \+ \(original - (\d+)", path.read_text() if path.exists() else "")
        if m:
            return int(m.group(1))
        if time.monotonic() > deadline:
            raise AssertionError("bag_replay did not log its restamp rule")
        time.sleep(0.2)


def record_figures(name: str, figures: dict[str, Any]) -> None:
    """Print a timing benchmark's figures and keep them in out/bench_timing/<name>.json."""
    print(f"{name}: {json.dumps(figures, sort_keys=True)}")
    out = ROOT / "out" / "bench_timing"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps({**figures, "load_avg": os.getloadavg()}, indent=1), encoding="utf-8")


def rewrite_bag(src: Path, dst: Path, edit: Callable[[str, float, Any], Any]) -> None:
    """Copy a bag, passing every message through edit(topic, t_rel_s, rclpy_msg) -> msg | None.

    A faulty recording (blank finger, frozen camera, ...) made from a good one: the faults come in
    through a bag, like every other input of these tests.
    """
    import importlib

    from rclpy.serialization import deserialize_message

    from dextacwam_ros.bagio import BagWriter, open_bag

    classes: dict[str, Any] = {}
    with open_bag(src) as bag, BagWriter(dst, overwrite=True) as out:
        t0 = None
        for m in bag.messages():
            cls = classes.get(m.msgtype)
            if cls is None:
                pkg, _, name = m.msgtype.split("/")
                cls = classes[m.msgtype] = getattr(importlib.import_module(f"{pkg}.msg"), name)
            t0 = m.log_time_ns if t0 is None else t0
            msg = edit(m.topic, (m.log_time_ns - t0) / 1e9, deserialize_message(m.rawdata, cls))
            if msg is not None:  # None drops the message (a sensor going silent)
                out.write(m.topic, msg, m.log_time_ns)
