"""What every stack node shares: declared parameters, QoS, latency + health publishing, clocks."""

from __future__ import annotations

import sys
import threading
import time
from typing import Any, TypeVar

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

import msg_adapters as ma
from dextacwam_ros.core.params import build, fields_of
from dextacwam_ros.core.shm_prefault import ShmPrefault
from dextacwam_ros.core.stack_params import ShmPrefaultParams, StackNodeParams
from dextacwam_ros.core.timing import LatencyMonitor
from dextacwam_ros.layout import Layout, load_layout

STEADY = Clock(clock_type=ClockType.STEADY_TIME)  # wall-clock timers that sim time does not stop

C = TypeVar("C")

# Sensor streams: reliable keep-last, over the shared-memory profile in params/fastdds.xml
# (BEST_EFFORT over the default UDP transport lost most large messages, measured).
SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE)
# Fingertip frames into the tactile node: every frame counts there (a blank run is judged frame by
# frame, a hand stack needs all five fingers of a capture), and frames are small (about 1 s here).
FINGER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=30, reliability=ReliabilityPolicy.RELIABLE)
# Joint states and EE poses: a deep queue. They are small, and a gap in them breaks the anchor /
# state interpolation, while a process busy with the model may not take messages for a while.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
# Commands into a controller (sim_node, a robot driver): 3.3 s at 30 Hz.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
# Commands as the executor publishes them and the monitor records them: 33 s at 30 Hz. The monitor runs at the
# lowest real-time priority and falls seconds behind on a busy machine (its receive lag p50 1.5 s, p99 4.4 s
# measured in a 120 s soak beside training): at depth 100 it lost every command older than 3.3 s, 35 % of
# them, from its report and the output bag. Small messages: 1000 of them are well under a megabyte.
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
# Chunks: keep the last two so a late-joining executor still gets the newest one.
CHUNK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE)
# Lock-step grants (core.lockstep): every one counts, and a participant's newest is what matters.
LOCKSTEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
DIAG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

LEVEL_NAMES = ma.LEVEL_NAMES


stamp_ns = ma.time_to_ns  # header.stamp -> int ns


def declare_config(node: Node, cls: type[C], prefix: str = "") -> C:
    """Declare every field of a config dataclass (core.params) as a parameter of the node, with its doc as
    the description, and build the config from the values; a bad value raises ParamError naming the
    parameter (the node does not start)."""
    values = {}
    for name, default, doc in fields_of(cls, prefix):
        node.declare_parameter(name, default, ParameterDescriptor(description=doc))
        values[name] = node.get_parameter(name).value
    return build(cls, values, prefix)


def declare_configs(node: Node, key: str, done: dict[type, Any] | None = None) -> dict[type, Any]:
    """Declare the node's parameters, node_configs.NODE_CONFIGS[key] (key: the name the node gives itself in
    code, which a launch file may change), less the classes in `done` (declared already): {class: config}."""
    from dextacwam_ros.node_configs import NODE_CONFIGS

    out = dict(done or {})
    for cls, prefix in NODE_CONFIGS[key]:
        if cls not in out:
            out[cls] = declare_config(node, cls, prefix)
    return out


class SharedLatency:
    """LatencyMonitor shared by a node's callback, worker and timer threads (one lock)."""

    def __init__(self, window: int) -> None:
        self._m = LatencyMonitor(window)
        self._lock = threading.Lock()

    def record(self, stage: str, value_ms: float) -> None:
        with self._lock:
            self._m.record(stage, value_ms)

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._m.count(name, n)

    def counter(self, name: str) -> int:
        with self._lock:
            return self._m.counter(name)

    def snapshot(self) -> dict[str, float]:
        with self._lock:
            return self._m.snapshot()


def start_shm_prefault(node: Node, p: ShmPrefaultParams, count: Any = None) -> ShmPrefault | None:
    """A steady-clock timer that populates the Fast DDS segments the node's process maps (core.shm_prefault), every
    p.prefault_shm_period_s (None when 0). count(name, n): where populated segments and failures are counted."""
    if p.prefault_shm_period_s <= 0:
        return None
    pf = ShmPrefault()
    if pf.why_not:
        node.get_logger().info(f"shared-memory prefault off: {pf.why_not}")

    def poll() -> None:
        seen, failures = len(pf.seen), pf.failures
        pf.poll()
        if count is not None and len(pf.seen) - seen > pf.failures - failures:
            count("shm_segments_populated", len(pf.seen) - seen - (pf.failures - failures))
        if pf.failures > failures:
            if count is not None:
                count("shm_populate_failures", pf.failures - failures)
            node.get_logger().warn(f"shared-memory prefault: {pf.why_not}")

    node.create_timer(p.prefault_shm_period_s, poll, clock=STEADY)
    return pf


class StackNode(Node):
    """A node of the stack: layout, declared parameters, /dextacwam/latency and /diagnostics."""

    def __init__(self, name: str, diag_period_s: float = 0.5) -> None:
        super().__init__(name)
        self.config_key = name  # its NODE_CONFIGS entry, whatever a launch file renames the node to
        from dextacwam_ros.node_configs import COMMON

        self._configs = {cls: declare_config(self, cls, prefix) for cls, prefix in COMMON}
        common: StackNodeParams = self._configs[StackNodeParams]
        sys.setswitchinterval(common.gil_switch_interval_s)
        self.layout: Layout = load_layout(common.layout_file or None)
        self.latency = SharedLatency(common.latency_window)
        self._health_lock = threading.Lock()
        self._health: dict[str, tuple[int, str, dict[str, Any], float, bool]] = {}
        self.health_hold_s = common.health_hold_s
        lay = self.layout
        self.pub_latency = self.create_publisher(DiagnosticArray, lay.topic("latency"), DIAG_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, lay.topic("diagnostics"), DIAG_QOS)
        # on the steady clock: health and latency are reported with use_sim_time too, before the first /clock
        self.create_timer(diag_period_s, self._publish_diagnostics, clock=STEADY)
        self.shm_prefault = start_shm_prefault(self, self._configs[ShmPrefaultParams], self.latency.count)
        self.finished = False

    # -- callbacks never kill the node ------------------------------------------------------------
    def _guard(self, fn: Any, what: str) -> Any:
        """Wrap a callback: an unexpected exception is counted and reported, the node keeps running."""

        def guarded(*args: Any) -> Any:
            try:
                return fn(*args)
            except Exception as exc:  # noqa: BLE001 - the point: report, count, stay alive
                self.latency.count("callback_errors")
                self.set_health("internal", ma.ERROR, f"{what}: {type(exc).__name__}: {exc}")
                return None

        return guarded

    def create_subscription(self, msg_type: Any, topic: str, callback: Any, qos: Any, **kw: Any) -> Any:  # type: ignore[override]
        return super().create_subscription(msg_type, topic, self._guard(callback, f"callback on {topic}"), qos, **kw)

    def create_timer(self, period_s: float, callback: Any, **kw: Any) -> Any:  # type: ignore[override]
        return super().create_timer(period_s, self._guard(callback, f"timer {getattr(callback, '__name__', '')}"), **kw)

    # -- parameters ---------------------------------------------------------------------------
    # Every parameter comes from node_configs.NODE_CONFIGS (test_stack_table checks no node declares one by hand).
    def declare_configs(self) -> dict[type, Any]:
        """Declare the rest of this node's parameters (NODE_CONFIGS[config_key]): {class: config}, COMMON's too."""
        self._configs = declare_configs(self, self.config_key, self._configs)
        return self._configs

    def now_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def stamp_ok(self, stamp: Any, source: str, stream: str, component: str) -> bool:
        """The header stamp of an input is inside the window around this node's clock (ma.check_stamp);
        otherwise the message is refused: counted as `<stream>.rejected_stamp`, ERROR on `component`."""
        try:
            ma.check_stamp(stamp, self.now_ns(), source)
        except ma.StampError as exc:
            self.latency.count(f"{stream}.rejected_stamp")
            self.set_health(component, ma.ERROR, str(exc), sticky=True)
            return False
        return True

    # -- lock-step (core.lockstep) ----------------------------------------------------------------
    def lockstep_publisher(self) -> Any:
        from std_msgs.msg import Header

        return self.create_publisher(Header, self.layout.topic("lockstep"), LOCKSTEP_QOS)

    def publish_grant(self, pub: Any, t_ns: int, chunks: int | None = None) -> None:
        """Grant the world the frame time t_ns: this node has done everything it does up to t_ns."""
        from std_msgs.msg import Header

        from dextacwam_ros.core.lockstep import encode_grant

        pub.publish(Header(stamp=ma.ns_to_time(int(t_ns)), frame_id=encode_grant(self.config_key, chunks)))

    def lockstep_stall(self, stall_s: float, what: str) -> None:
        """A lock-step wait that went on after stall_s of wall time without what it waited for: counted as
        `lockstep.stalls`, WARN on component lockstep (the episode is no longer exact)."""
        self.latency.count("lockstep.stalls")
        self.set_health("lockstep", ma.WARN, f"went on after {stall_s:g} s waiting for {what}", sticky=True)

    def lockstep_subscription(self, on_grant: Any) -> Any:
        """on_grant(node, t_ns, chunks) for every readable grant; an unreadable one is counted and reported."""
        from std_msgs.msg import Header

        from dextacwam_ros.core.lockstep import LockstepError, parse_grant

        def cb(msg: Header) -> None:
            try:
                node, chunks = parse_grant(msg.frame_id)
                on_grant(node, stamp_ns(msg.stamp), chunks)
            except LockstepError as exc:
                self.latency.count("lockstep.rejected_grants")
                self.set_health("lockstep", ma.ERROR, str(exc), sticky=True)

        return self.create_subscription(Header, self.layout.topic("lockstep"), cb, LOCKSTEP_QOS)

    # -- health ---------------------------------------------------------------------------------
    def set_health(self, component: str, level: int, message: str, sticky: bool = False, **values: Any) -> None:
        """Set the status of one component (e.g. a camera, a hand); published on /diagnostics.

        sticky=True (a bad message, an event rather than a state): the status is held for
        `health_hold_s` before a milder one may replace it, so a single bad message is still visible on
        /diagnostics (published at 2 Hz) after the next good one. State statuses are reported as they are.
        """
        now = time.monotonic()
        with self._health_lock:
            prev = self._health.get(component)
            if prev is not None and prev[4] and level < prev[0] and now - prev[3] < self.health_hold_s:
                return
            self._health[component] = (level, message, values, now, sticky)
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
            mono = time.monotonic()
            for comp, (level, msg, _vals, t_set, sticky) in list(self._health.items()):
                if sticky and level > ma.OK and mono - t_set >= self.health_hold_s:  # an event, not repeated
                    self._health[comp] = (ma.OK, f"no problem in the last {self.health_hold_s:g} s (last: {msg})",
                                          {}, mono, False)
            items = list(self._health.items())
        statuses = [
            ma.make_status(f"dextacwam/{name}/{comp}", level, msg, {k: str(v) for k, v in vals.items()}, hardware_id=name)
            for comp, (level, msg, vals, _t, _sticky) in items
        ]
        if statuses:
            self.pub_diag.publish(ma.make_diagnostic_array(statuses, now))
