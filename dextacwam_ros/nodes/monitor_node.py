"""monitor_node: the run report (latency, health, command checks) and the output bag of commands.

Subscribes what the stack emits — EE targets, hand commands, chunks, /dextacwam/latency,
/diagnostics — checks the command stream independently of the executor (rate, finiteness,
largest per-tick change), and writes the JSON report (`report_file`, refreshed every 2 s and at
shutdown) and, when `record_bag` is set, every received message to a rosbag2 MCAP bag.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float32MultiArray
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

import msg_adapters as ma
from dextacwam_ros.core import se3
from dextacwam_ros.core.run_report import MonitorParams, RunReport
from dextacwam_ros.nodes.common import CHUNK_QOS, DIAG_QOS, RECORD_QOS, STEADY, StackNode, stamp_ns
from dextacwam_ros.nodes.runner import run_node


class MonitorNode(StackNode):
    def __init__(self) -> None:
        super().__init__("monitor_node", diag_period_s=1.0)
        lay = self.layout
        p = self.declare_configs()[MonitorParams]
        self.record_path, self.report_path, self.record_chunk_bytes = p.record_bag, p.report_file, p.record_chunk_bytes
        self.drain_s, self.drain_quiet_s = p.drain_s, p.drain_quiet_s
        self._last_take = time.monotonic()
        self._lock = threading.Lock()
        self.run = RunReport(lay.period_ns)
        self.t_first: int | None = None
        self._writer: Any = None
        self._writer_lock = threading.Lock()
        self._closing = False
        topics: dict[str, type] = {lay.topic("ee_target", hand=h): PoseStamped for h in lay.hands}
        topics[lay.topic("hand_joint_command")] = JointState
        topics[lay.topic("chunk_arms")] = MultiDOFJointTrajectory
        topics[lay.topic("chunk_hands")] = JointTrajectory
        topics[lay.topic("chunk_forces")] = Float32MultiArray
        topics[lay.topic("latency")] = DiagnosticArray
        topics[lay.topic("diagnostics")] = DiagnosticArray
        self.types = {t: f"{c.__module__.split('.')[0]}/msg/{c.__name__}" for t, c in topics.items()}
        if self.record_path:
            self._open_writer()
        for topic, cls in topics.items():
            qos = DIAG_QOS if cls is DiagnosticArray else (CHUNK_QOS if "action_chunk" in topic else RECORD_QOS)
            self.create_subscription(cls, topic, lambda raw, topic=topic, cls=cls: self._on_raw(topic, cls, raw), qos, raw=True)
        self.create_timer(p.report_period_s, self.write_report, clock=STEADY)  # a report also before any /clock
        self.get_logger().info(f"monitoring {len(topics)} topics; report: {self.report_path or '-'}; "
                               f"recording: {self.record_path or '-'}")

    def _open_writer(self) -> None:
        from dextacwam_ros.bagio import BagWriter

        self._writer = BagWriter(Path(self.record_path), overwrite=True, chunk_bytes=self.record_chunk_bytes)
        for topic, msgtype in self.types.items():
            self._writer.add_topic(topic, msgtype)

    def _on_raw(self, topic: str, cls: type, raw: bytes) -> None:
        # one lock over recording and counting, so the bag and the report hold the same messages
        # (on_shutdown closes both under it)
        with self._writer_lock:
            if self._closing:
                return
            self._take(topic, cls, raw)

    def _take(self, topic: str, cls: type, raw: bytes) -> None:
        self._last_take = time.monotonic()
        now = self.now_ns()
        if self._writer is not None:
            self._writer.write(topic, raw, now, msgtype=self.types[topic])
            self.run.recorded += 1
        msg = deserialize_message(raw, cls)
        with self._lock:
            if self.t_first is None:
                self.t_first = now
            if cls is DiagnosticArray:
                self._on_diag(topic, msg, now)
            elif cls is PoseStamped:
                self._on_target(topic, msg)
            elif cls is JointState:
                self._on_hand(msg)
            elif cls is MultiDOFJointTrajectory:
                self.run.chunk(stamp_ns(msg.header.stamp))

    def _on_diag(self, topic: str, msg: DiagnosticArray, now: int) -> None:
        latency = topic == self.layout.topic("latency")
        for st in msg.status:
            if latency:
                self.run.latency_values(st.hardware_id or st.name, ma.status_values(st))
            else:
                level = ma.LEVEL_NAMES[ma.status_level(st)]
                self.run.status(st.name, level, st.message, (now - (self.t_first or now)) / 1e9)

    def _on_target(self, topic: str, msg: PoseStamped) -> None:
        try:
            T = ma.pose_to_matrix(msg)
        except (ma.MsgAdapterError, se3.PoseError) as exc:
            self._bad_command(topic, str(exc))
            return
        # the executor stamps each command with its tick time: rate, period and per-tick change are the
        # executor's, not this subscriber's, whose arrivals bunch up when it is preempted
        self.run.target(topic, stamp_ns(msg.header.stamp), T)

    def _on_hand(self, msg: JointState) -> None:
        q = np.asarray(msg.position, dtype=np.float64)
        if not np.all(np.isfinite(q)):
            self._bad_command(self.layout.topic("hand_joint_command"), f"non-finite hand command {q.tolist()[:4]}...")
            return
        self.run.hand_command(stamp_ns(msg.header.stamp), q)

    def _bad_command(self, topic: str, detail: str) -> None:
        """A command that no executor may send (non-finite, not a rotation): counted per topic, ERROR."""
        self.run.bad_command()
        self.latency.count(f"{topic}.rejected")
        self.set_health("commands", ma.ERROR, f"bad command on {topic}: {detail}", sticky=True)

    def report(self) -> dict[str, Any]:
        with self._lock:
            return self.run.report()

    def write_report(self) -> None:
        rep = self.report()
        self._check_received(rep["run"].get("commands_not_received"))
        if not self.report_path:
            return
        path = Path(self.report_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(rep, indent=1, sort_keys=False))
        os.replace(tmp, path)

    def _check_received(self, lost: int | None) -> None:
        """WARN while the command stamps show commands the executor published that this monitor did not receive
        (it fell behind its queues: RECORD_QOS); counted in the report as run.commands_not_received."""
        if lost:
            self.set_health("received", ma.WARN, f"{lost} hand commands the executor published were not received "
                            "(not recorded either): this monitor fell behind", commands_not_received=lost)
        else:
            self.set_health("received", ma.OK, "every hand command the executor published was received")

    def drain(self) -> float:
        """Wait (the spin thread still taking messages) until nothing came for drain_quiet_s, at most drain_s: a
        monitor that fell behind records what is still queued for it. The bring-up stops it after the rest of
        the stack, so that is everything they published. Returns the seconds waited."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.drain_s and time.monotonic() - self._last_take < self.drain_quiet_s:
            time.sleep(0.05)
        return time.monotonic() - t0

    def on_shutdown(self) -> None:
        waited = self.drain()
        if waited >= self.drain_s > 0:
            self.get_logger().warn(f"still receiving after {waited:.1f} s at shutdown: the bag and the report end here")
        with self._writer_lock:
            self._closing = True  # nothing recorded or counted after this: bag and report agree
            if self._writer is not None:
                self._writer.close()
                self._writer = None
        self.write_report()


def main(args: list[str] | None = None) -> int:
    return run_node(MonitorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
