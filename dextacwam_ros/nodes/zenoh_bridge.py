"""zenoh_bridge: forward configured ROS 2 topics between this host's DDS graph and a Zenoh session.

Serialized CDR both ways (raw subscriptions, serialized publishing; nothing decoded but what a
codec needs), on zenoh-bridge-ros2dds's keys (dextacwam_ros/bridge/keys.py). Only the configured
keys are accepted; a sample on another key under the namespace, or one that does not deserialize
as its route's type, is dropped, counted and reported on /diagnostics. A liveliness token per side
tells each bridge when the other is gone. Routes, QoS and codecs: dextacwam_ros/bridge/routes.py.
"""

from __future__ import annotations

import struct
import threading
import time
from typing import Any

import zenoh
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

import msg_adapters as ma
from dextacwam_ros.bridge import codecs
from dextacwam_ros.bridge.config import BridgeParams, zenoh_config
from dextacwam_ros.bridge.errors import BridgeWireError
from dextacwam_ros.bridge.inbox import Inbox
from dextacwam_ros.bridge.keys import liveliness_key, namespace_scope
from dextacwam_ros.bridge.rate import RateGate
from dextacwam_ros.bridge.routes import Route, RouteTable, build_routes
from dextacwam_ros.layout import resolve_package_file
from dextacwam_ros.nodes.common import StackNode
from dextacwam_ros.nodes.runner import run_node

msg_class = ma.RclpyFactory.msg_class  # 'pkg/msg/Type' -> the rclpy message class

_SENT_AT = struct.Struct("<q")  # attachment: the sender's wall clock (ns) when it put the sample


def ros_qos(route: Route) -> QoSProfile:
    """The stack's subscribers are reliable and volatile: so are the bridge's endpoints."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=route.qos.depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


class ZenohBridge(StackNode):
    def __init__(self) -> None:
        super().__init__("zenoh_bridge")
        self.p = p = self.declare_configs()[BridgeParams]
        self.table = RouteTable(build_routes(p.routes, self.layout, p.image_codec), p.side, p.peer, p.namespace)
        self.session = zenoh.open(zenoh_config(p, resolve_package_file))
        ns = p.namespace
        for r in self.table.outgoing:
            pub = self.session.declare_publisher(
                r.key(ns), priority=getattr(zenoh.Priority, r.qos.priority), express=r.qos.express,
                congestion_control=zenoh.CongestionControl.BLOCK if r.qos.block else zenoh.CongestionControl.DROP,
                reliability=zenoh.Reliability.RELIABLE if r.qos.reliable else zenoh.Reliability.BEST_EFFORT)
            self.create_subscription(msg_class(r.msg_type), r.topic, lambda raw, r=r, pub=pub: self._to_zenoh(r, pub, raw),
                                     ros_qos(r), raw=True)
        self.ros_pubs = {k: self.create_publisher(msg_class(r.msg_type), r.topic, ros_qos(r)) for k, r in self.table.incoming.items()}
        self.inbox = Inbox({k: 1 if r.qos.latest_only else r.qos.depth for k, r in self.table.incoming.items()})
        self.gate = RateGate(p.max_rate_hz)
        self._worker = threading.Thread(target=self._work, name="zenoh_to_ros", daemon=False)
        self._worker.start()
        self.sub = self.session.declare_subscriber(namespace_scope(ns), self._on_sample, allowed_origin=zenoh.Locality.REMOTE)
        self.set_health("peer", ma.ERROR, f"peer '{p.peer}' not seen yet")
        self.token = self.session.liveliness().declare_token(liveliness_key(ns, p.side))
        self.peer_sub = self.session.liveliness().declare_subscriber(liveliness_key(ns, p.peer), self._on_peer, history=True)
        self.set_health("zenoh", ma.OK, f"session {self.session.zid()} ({p.zenoh_config})")
        self.get_logger().info(f"side '{p.side}': {len(self.table.outgoing)} routes to Zenoh, "
                               f"{len(self.table.incoming)} from Zenoh, namespace {ns}, images {p.image_codec}")

    # -- ROS -> Zenoh (spin thread) --------------------------------------------------------------
    def _to_zenoh(self, r: Route, pub: Any, raw: bytes) -> None:
        t0 = time.perf_counter()
        payload = raw
        if r.codec != "raw":
            msg = deserialize_message(raw, msg_class(r.msg_type))
            try:
                arr = ma.image_to_array(msg, r.topic)
                t_enc = time.perf_counter()
                data, fmt = codecs.encode(arr, msg.encoding, r.codec, self.p.jpeg_quality, self.p.png_level)
            except (ma.ImageFormatError, BridgeWireError) as exc:
                self.latency.count("dropped_bad_local_image")
                self.set_health("ros_input", ma.ERROR, f"not forwarded: {exc}", sticky=True)
                return
            self.latency.record("encode_ms", (time.perf_counter() - t_enc) * 1e3)
            out = msg_class(r.wire_type)(header=msg.header, format=fmt)
            out.data = data
            payload = serialize_message(out)
        pub.put(payload, attachment=_SENT_AT.pack(time.time_ns()))
        self.latency.record("ros_to_zenoh_ms", (time.perf_counter() - t0) * 1e3)
        self.latency.record("sent_kb", len(payload) / 1024)
        self.latency.count("bytes_sent", len(payload))  # what crosses the link from this side, per direction
        self.latency.count(f"{r.topic}.sent")

    # -- Zenoh -> ROS (Zenoh threads queue, the worker publishes) --------------------------------
    def _reject(self, kind: str, message: str) -> None:
        self.latency.count(f"dropped_{kind}")
        self.set_health(f"zenoh_input/{kind}", ma.ERROR, f"dropped: {message}", sticky=True)

    def _on_sample(self, sample: Any) -> None:
        try:
            key = str(sample.key_expr)
            if key not in self.table.incoming or sample.kind != zenoh.SampleKind.PUT:
                self._reject("unexpected_key", f"{str(sample.kind).split('.')[-1]} on key {key!r}, not one of the "
                             f"{len(self.table.incoming)} configured keys from '{self.p.peer}'")
                return
            if not self.gate.allow(key, time.monotonic()):
                self._reject("flood", f"more than {self.p.max_rate_hz:g} samples/s on key {key!r} (max_rate_hz)")
                return
            att = sample.attachment.to_bytes() if sample.attachment is not None else b""
            self.inbox.put(key, (sample.payload.to_bytes(), att, time.perf_counter()))
        except Exception as exc:  # noqa: BLE001 - a Zenoh callback must not raise: count and report
            self.latency.count("callback_errors")
            self.set_health("internal", ma.ERROR, f"zenoh sample: {type(exc).__name__}: {exc}")

    def _work(self) -> None:
        while not self.inbox.closed:
            for key, item in self.inbox.take():
                self._guard(self._to_ros, "zenoh -> ros")(key, *item)

    def _to_ros(self, key: str, payload: bytes, att: bytes, t_rx: float) -> None:
        r = self.table.incoming[key]
        try:
            msg = deserialize_message(payload, msg_class(r.wire_type))
        except Exception as exc:  # noqa: BLE001 - rclpy raises RMWError (and others) for bad CDR
            self._reject("bad_payload", f"{len(payload)} bytes on {key!r} do not deserialize as {r.wire_type}: "
                         f"{str(exc).splitlines()[0][:120]}")
            return
        if r.codec == "raw":
            self.ros_pubs[key].publish(payload)  # the bytes as they came: nothing re-encoded
        else:
            t_dec = time.perf_counter()
            try:
                arr, enc = codecs.decode(msg.data, msg.format, key)
                img = ma.array_to_image(arr, enc, ma.time_to_ns(msg.header.stamp), frame_id=msg.header.frame_id)
            except (ma.ImageFormatError, BridgeWireError) as exc:
                self._reject("bad_payload", str(exc))
                return
            self.latency.record("decode_ms", (time.perf_counter() - t_dec) * 1e3)
            self.ros_pubs[key].publish(img)
        self.latency.record("zenoh_to_ros_ms", (time.perf_counter() - t_rx) * 1e3)
        if len(att) == _SENT_AT.size:  # a sender of this package: clocks synchronised, or the same host
            wire_ms = (time.time_ns() - _SENT_AT.unpack(att)[0]) / 1e6
            self.latency.record("wire_ms", wire_ms)
            self.latency.record(f"wire_ms.{r.qos.name}", wire_ms)  # per traffic class (image, state, chunk, ...)
        self.latency.count("bytes_received", len(payload))
        self.latency.count(f"{r.topic}.received")

    # -- liveliness ------------------------------------------------------------------------------
    def _on_peer(self, sample: Any) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.set_health("peer", ma.OK, f"peer '{self.p.peer}' connected")
        else:
            self.set_health("peer", ma.ERROR, f"peer '{self.p.peer}' gone: its liveliness token was dropped")

    def extra_latency_values(self) -> dict[str, int]:
        vals = {f"{self.table.incoming[k].topic}.superseded": n for k, n in self.inbox.pushed_out.items() if n}
        vals["dropped_messages"] = sum(self.latency.counter(f"dropped_{k}")
                                       for k in ("unexpected_key", "bad_payload", "bad_local_image", "flood"))
        return vals

    def on_shutdown(self) -> None:
        self.inbox.close()
        self._worker.join(timeout=2.0)
        self.session.close()


def main(args: list[str] | None = None) -> int:
    return run_node(ZenohBridge, args)


if __name__ == "__main__":
    raise SystemExit(main())
