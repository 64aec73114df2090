"""monitor_node: the run report (latency, health, command checks) and the output bag of commands.

Subscribes what the stack emits — EE targets, hand commands, chunks, /dextacwam/latency,
/diagnostics — checks the command stream independently of the executor (rate, finiteness,
largest per-tick change), and writes the JSON report (`report_file`, refreshed every 2 s and at
shutdown) and, when `record_bag` is set, every received message to a rosbag2 MCAP bag.
"""

from __future__ import annotations

import json
import math
import os
import threading
from collections import defaultdict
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
from dextacwam_ros.core.timing import RollingStats
from dextacwam_ros.nodes.common import CHUNK_QOS, COMMAND_QOS, DIAG_QOS, StackNode, stamp_ns
from dextacwam_ros.nodes.runner import run_node

# headline figures: (report key, node, latency key)
HEADLINE = (
    ("obs_to_chunk_ms.p50", "inference_node", "obs_to_chunk_ms.p50"),
    ("obs_to_chunk_ms.p95", "inference_node", "obs_to_chunk_ms.p95"),
    ("model_compute_ms.p50", "inference_node", "model_compute_ms.p50"),
    ("obs_to_chunk_non_model_ms.p50", "inference_node", "obs_to_chunk_non_model_ms.p50"),
    ("non_model_before_latents_ms.p50", "inference_node", "non_model_before_latents_ms.p50"),
    ("non_model_after_latents_ms.p50", "inference_node", "non_model_after_latents_ms.p50"),
    ("world_model_ms.p50", "inference_node", "world_model_ms.p50"),
    ("action_steps_ms.p50", "inference_node", "action_steps_ms.p50"),
    ("visual_encode_ms.p50", "inference_node", "visual_encode_ms.p50"),
    ("compress_compute_ms.p50", "compressor_node", "compress_compute_ms.p50"),
    ("tactile_to_latent_ms.p50", "inference_node", "tactile_to_latent_ms.p50"),
    ("camera_to_ingest_ms.p50", "camera_node", "camera_to_ingest_ms.p50"),
    ("tactile_to_ingest_ms.p50", "tactile_node", "tactile_to_ingest_ms.p50"),
    ("chunk_to_first_command_ms.p50", "executor_node", "chunk_to_first_command_ms.p50"),
    ("obs_to_command_ms.p50", "executor_node", "obs_to_command_ms.p50"),
    ("tick_jitter_ms.p50", "executor_node", "tick_jitter_ms.p50"),
    ("tick_jitter_ms.p99", "executor_node", "tick_jitter_ms.p99"),
    ("tick_jitter_ms.max", "executor_node", "tick_jitter_ms.max"),
    ("idle_ticks", "executor_node", "executor.idle_ticks"),
    ("idle_ticks_warmup", "executor_node", "executor.idle_ticks_warmup"),
    ("held_inputs_stopped", "executor_node", "executor.held_inputs_stopped"),
    ("skipped_steps", "executor_node", "executor.skipped_steps"),
    ("clamped_ticks", "executor_node", "executor.clamped_ticks"),
    ("chunks_rejected", "executor_node", "executor.rejected"),
    ("chunks_published", "inference_node", "chunks"),
    ("camera_dropped", "camera_node", "dropped_messages"),
)


class MonitorNode(StackNode):
    def __init__(self) -> None:
        super().__init__("monitor_node", diag_period_s=1.0)
        lay = self.layout
        self.record_path = self.declare("record_bag", "", "rosbag2 (MCAP) directory for the received messages; empty: none")
        self.report_path = self.declare("report_file", "", "JSON report path; empty: none")
        self._lock = threading.Lock()
        self.node_values: dict[str, dict[str, str]] = {}
        self.health: dict[str, dict[str, Any]] = {}
        self.cmd_times: list[int] = []
        self.cmd_period = RollingStats(100000)
        self.chunk_period = RollingStats(10000)
        self.last_chunk_ns: int | None = None
        self.chunks = 0
        self.prev_T: dict[str, np.ndarray] = {}
        self.prev_q: np.ndarray | None = None
        self.max_step = {"trans_m": 0.0, "rot_rad": 0.0, "hand_rad": 0.0}
        self.non_finite = 0
        self.invalid_se3 = 0
        self.t_first: int | None = None
        self._writer: Any = None
        self._writer_lock = threading.Lock()
        self._closing = False
        self.recorded = 0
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
            qos = DIAG_QOS if cls is DiagnosticArray else (CHUNK_QOS if "action_chunk" in topic else COMMAND_QOS)
            self.create_subscription(cls, topic, lambda raw, topic=topic, cls=cls: self._on_raw(topic, cls, raw), qos, raw=True)
        self.create_timer(2.0, self.write_report)
        self.get_logger().info(f"monitoring {len(topics)} topics; report: {self.report_path or '-'}; "
                               f"recording: {self.record_path or '-'}")

    def _open_writer(self) -> None:
        from dextacwam_ros.bagio import BagWriter

        self._writer = BagWriter(Path(self.record_path), overwrite=True)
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
        now = self.now_ns()
        if self._writer is not None:
            self._writer.write(topic, raw, now, msgtype=self.types[topic])
            self.recorded += 1
        msg = deserialize_message(raw, cls)
        with self._lock:
            if self.t_first is None:
                self.t_first = now
            if cls is DiagnosticArray:
                self._on_diag(topic, msg, now)
            elif cls is PoseStamped:
                self._on_target(topic, msg)
            elif cls is JointState:
                self._on_hand(msg, now)
            elif cls is MultiDOFJointTrajectory:
                # period between the chunks' observation times (their stamps): this subscriber's
                # arrival times would add its own scheduling delays
                t_obs = stamp_ns(msg.header.stamp)
                self.chunks += 1
                if self.last_chunk_ns is not None:
                    self.chunk_period.add((t_obs - self.last_chunk_ns) / 1e6)
                self.last_chunk_ns = t_obs

    def _on_diag(self, topic: str, msg: DiagnosticArray, now: int) -> None:
        latency = topic == self.layout.topic("latency")
        for st in msg.status:
            level = ma.status_level(st)
            if latency:
                self.node_values[st.hardware_id or st.name] = ma.status_values(st)
                continue
            h = self.health.setdefault(st.name, {"levels": defaultdict(int), "last": None, "messages": []})
            h["levels"][ma.LEVEL_NAMES[level]] += 1
            last = (ma.LEVEL_NAMES[level], st.message)
            if h["last"] != last:
                h["messages"].append([round((now - (self.t_first or now)) / 1e9, 3), *last])
                h["messages"] = h["messages"][-20:]
            h["last"] = last

    def _on_target(self, topic: str, msg: PoseStamped) -> None:
        try:
            T = ma.pose_to_matrix(msg)
        except (ma.MsgAdapterError, se3.PoseError):
            self.non_finite += 1
            return
        if not se3.is_valid_se3(T):
            self.invalid_se3 += 1
        prev = self.prev_T.get(topic)
        if prev is not None:
            self.max_step["trans_m"] = max(self.max_step["trans_m"], float(np.linalg.norm(T[:3, 3] - prev[:3, 3])))
            self.max_step["rot_rad"] = max(self.max_step["rot_rad"], float(se3.rotation_angle(prev[:3, :3].T @ T[:3, :3])))
        self.prev_T[topic] = T

    def _on_hand(self, msg: JointState, now: int) -> None:
        q = np.asarray(msg.position, dtype=np.float64)
        if not np.all(np.isfinite(q)):
            self.non_finite += 1
            return
        if self.prev_q is not None and self.prev_q.shape == q.shape:
            self.max_step["hand_rad"] = max(self.max_step["hand_rad"], float(np.abs(q - self.prev_q).max()))
        self.prev_q = q
        # the executor stamps each command with its tick time: rate and period are the executor's,
        # not this (normal-priority) subscriber's, whose arrivals bunch up when it is preempted
        t = stamp_ns(msg.header.stamp)
        if self.cmd_times:
            self.cmd_period.add((t - self.cmd_times[-1]) / 1e6)
        self.cmd_times.append(t)

    def report(self) -> dict[str, Any]:
        with self._lock:
            n = len(self.cmd_times)
            span = (self.cmd_times[-1] - self.cmd_times[0]) / 1e9 if n > 1 else 0.0
            headline: dict[str, Any] = {}
            for key, node, field in HEADLINE:
                v = self.node_values.get(node, {}).get(field)
                headline[key] = _num(v)
            run = {
                "commands": n,
                "command_span_s": round(span, 3),
                "command_rate_hz": round((n - 1) / span, 3) if span > 0 else 0.0,
                "command_period_ms.p50": _r(self.cmd_period.p50),
                "command_period_ms.p99": _r(self.cmd_period.p99),
                "chunks_received": self.chunks,
                "chunk_period_ms.p50": _r(self.chunk_period.p50),
                "chunk_period_ms.max": _r(self.chunk_period.max),
                "max_step_trans_m": round(self.max_step["trans_m"], 6),
                "max_step_rot_rad": round(self.max_step["rot_rad"], 6),
                "max_step_hand_rad": round(self.max_step["hand_rad"], 6),
                "non_finite_commands": self.non_finite,
                "invalid_se3_commands": self.invalid_se3,
                "recorded_messages": self.recorded,
            }
            health = {
                name: {"levels": dict(h["levels"]), "last": list(h["last"]) if h["last"] else None, "changes": h["messages"]}
                for name, h in sorted(self.health.items())
            }
            nodes = {k: dict(v) for k, v in sorted(self.node_values.items())}
        return {"summary": headline, "run": run, "health": health, "nodes": nodes}

    def write_report(self) -> None:
        if not self.report_path:
            return
        path = Path(self.report_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.report(), indent=1, sort_keys=False))
        os.replace(tmp, path)

    def on_shutdown(self) -> None:
        with self._writer_lock:
            self._closing = True  # nothing recorded or counted after this: bag and report agree
            if self._writer is not None:
                self._writer.close()
                self._writer = None
        self.write_report()


def _num(v: str | None) -> float | None:
    if v is None:
        return None
    try:
        f = float(v)
    except ValueError:
        return None
    return None if math.isnan(f) else round(f, 3)


def _r(v: float) -> float | None:
    return None if (v is None or math.isnan(v)) else round(float(v), 3)


def main(args: list[str] | None = None) -> int:
    return run_node(MonitorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
