"""Test harness for the Zenoh bridge: bridge processes started from the node table (real rclpy, real
DDS, real Zenoh peers on localhost with explicit endpoints and no multicast scouting), a ROS side
per domain in the test process, and free TCP ports."""

from __future__ import annotations

import importlib
import os
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from stack_harness import teardown

import msg_adapters as ma
from dextacwam_ros.bridge.config import free_local_port
from dextacwam_ros.bringup import Bringup
from dextacwam_ros.layout import params_dir

free_port = free_local_port  # the tests' name for it


def other_domain(domain: int) -> int:
    """A second ROS domain for the far side of a bridge pair (1..100, never `domain`)."""
    return 1 + (domain + 49) % 100


def start_bridge(tmp: Path, domain: int, side: str, peer: str, *kv: str, listen: str = "", connect: str = "") -> Bringup:
    """One zenoh_bridge process on `domain`, started as the bring-up starts it (params/zenoh_bridge.yaml
    under the stack's params), its Zenoh session from params/zenoh_<side>.yaml with the given endpoints."""
    over = [f"side:={side}", f"peer:={peer}", f"zenoh_config:=params/zenoh_{side}.yaml"]
    over += [f"zenoh_listen:={listen}"] if listen else []
    over += [f"zenoh_connect:={connect}"] if connect else []
    b = Bringup(params_dir() / "stack.yaml", tmp / f"logs_{side}", {"zenoh_bridge": over + list(kv)}, domain_id=domain)
    b.start("zenoh_bridge", node_name=f"zenoh_bridge_{side}")
    return b


def zenoh_peer(connect: str) -> Any:
    """A plain Zenoh peer session (no ROS) connected to a bridge's endpoint."""
    import json

    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("connect/endpoints", json.dumps([connect]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(cfg)


def msg_class(msgtype: str) -> Any:
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class RosSide:
    """An rclpy context on one ROS domain in the test process: raw subscribers that keep every
    message's bytes, publishers, and the /diagnostics and /dextacwam/latency it sees."""

    def __init__(self, domain: int, name: str) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.lock = threading.Lock()
        self.raw: dict[str, list[bytes]] = defaultdict(list)
        self.diag: list[tuple[float, str, int, str]] = []
        self.latency: dict[str, dict[str, str]] = {}
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        from diagnostic_msgs.msg import DiagnosticArray

        from dextacwam_ros.nodes.common import DIAG_QOS

        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, DIAG_QOS)
        self.node.create_subscription(DiagnosticArray, "/dextacwam/latency", self._on_latency, DIAG_QOS)
        self.thread = threading.Thread(target=self._spin, daemon=False)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - context shut down at close
            pass

    def _on_diag(self, msg: Any) -> None:
        with self.lock:
            for st in msg.status:
                self.diag.append((time.monotonic(), st.name, ma.status_level(st), st.message))

    def _on_latency(self, msg: Any) -> None:
        with self.lock:
            for st in msg.status:
                self.latency[st.hardware_id or st.name] = ma.status_values(st)

    def qos(self, depth: int = 100) -> Any:
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE)

    def listen(self, topic: str, msgtype: str) -> None:
        def on(raw: bytes) -> None:
            with self.lock:
                self.raw[topic].append(bytes(raw))

        self.node.create_subscription(msg_class(msgtype), topic, on, self.qos(), raw=True)

    def publisher(self, topic: str, msgtype: str) -> Any:
        return self.node.create_publisher(msg_class(msgtype), topic, self.qos())

    def received(self, topic: str) -> list[bytes]:
        with self.lock:
            return list(self.raw[topic])

    def counter(self, node: str, key: str) -> float:
        with self.lock:
            return float(self.latency.get(node, {}).get(key, "0"))

    def diag_since(self, t: float, name_part: str) -> list[tuple[float, str, int, str]]:
        with self.lock:
            return [d for d in self.diag if d[0] >= t and name_part in d[1]]

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.thread.join(timeout=2.0)
        teardown(self.rclpy, self.node, self.ctx, f"ROS side {self.node.get_name()}")


def wait_for(pred: Callable[[], bool], timeout_s: float, what: str, every: Callable[[], None] | None = None) -> None:
    """Poll pred (calling `every` between polls, e.g. to publish again) until true or time out."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        if every is not None:
            every()
        time.sleep(0.1)


def ros_domain() -> int:
    return int(os.environ["ROS_DOMAIN_ID"])
