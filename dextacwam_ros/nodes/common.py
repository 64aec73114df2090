"""What every stack node shares: declared parameters, QoS, latency + health publishing, clocks."""

from __future__ import annotations

import threading
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

import msg_adapters as ma
from dextacwam_ros.core.timing import LatencyMonitor
from dextacwam_ros.layout import Layout, load_layout

# Sensor streams: reliable keep-last. With Fast DDS's LARGE_DATA transport this is the low-latency
# choice; BEST_EFFORT over the default UDP transport lost most large messages (REFERENCE.md D).
SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Chunks: keep the last two so a late-joining executor still gets the newest one.
CHUNK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE)
DIAG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

LEVEL_NAMES = ma.LEVEL_NAMES


stamp_ns = ma.time_to_ns  # header.stamp -> int ns


class StackNode(Node):
    """A node of the stack: layout, declared parameters, /dextacwam/latency and /diagnostics."""

    def __init__(self, name: str, diag_period_s: float = 0.5) -> None:
        super().__init__(name)
        layout_file = self.declare("layout_file", "", "layout YAML (empty: the package's params/layout.yaml)")
        self.layout: Layout = load_layout(layout_file or None)
        window = self.declare("latency_window", 300, "samples per sliding latency window")
        self.latency = LatencyMonitor(window)
        self._health_lock = threading.Lock()
        self._health: dict[str, tuple[int, str, dict[str, Any]]] = {}
        lay = self.layout
        self.pub_latency = self.create_publisher(DiagnosticArray, lay.topic("latency"), DIAG_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, lay.topic("diagnostics"), DIAG_QOS)
        self.create_timer(diag_period_s, self._publish_diagnostics)
        self.finished = False

    # -- parameters ---------------------------------------------------------------------------
    def declare(self, name: str, default: Any, description: str) -> Any:
        """Declare a ROS parameter with a description and return its value."""
        self.declare_parameter(name, default, ParameterDescriptor(description=description))
        return self.get_parameter(name).value

    # -- time -----------------------------------------------------------------------------------
    def now_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    # -- health ---------------------------------------------------------------------------------
    def set_health(self, component: str, level: int, message: str, **values: Any) -> None:
        """Set the status of one component (e.g. a camera, a hand); published on /diagnostics."""
        with self._health_lock:
            prev = self._health.get(component)
            self._health[component] = (level, message, values)
        if prev is None or prev[0] != level or prev[1] != message:
            text = f"{component}: {LEVEL_NAMES.get(level, level)} {message}"
            # rclpy forbids one call site logging at different severities: two call sites
            if level == ma.OK:
                self.get_logger().info(text)
            else:
                self.get_logger().warning(text)

    def extra_latency_values(self) -> dict[str, Any]:
        """Node-specific values added to this node's /dextacwam/latency status."""
        return {}

    def _publish_diagnostics(self) -> None:
        now = self.now_ns()
        name = self.get_name()
        values = {k: f"{v:.3f}" if isinstance(v, float) else str(v) for k, v in self.latency.snapshot().items()}
        values.update({k: str(v) for k, v in self.extra_latency_values().items()})
        lat = ma.make_status(f"dextacwam/{name}", ma.OK, "latency", values, hardware_id=name)
        self.pub_latency.publish(ma.make_diagnostic_array([lat], now))
        with self._health_lock:
            items = list(self._health.items())
        statuses = [
            ma.make_status(f"dextacwam/{name}/{comp}", level, msg, {k: str(v) for k, v in vals.items()}, hardware_id=name)
            for comp, (level, msg, vals) in items
        ]
        if statuses:
            self.pub_diag.publish(ma.make_diagnostic_array(statuses, now))
