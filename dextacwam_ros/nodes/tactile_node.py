"""tactile_node: ten fingertip streams -> per hand one synchronised 5-finger stack at 192x256.

Each finger frame is decoded (mono8 Image or CompressedImage, any resolution), resized
(antialiased) and passed through the finger's health filter (core.tactile_health: blank frames,
short gaps filled with the last good frame and flagged, long gaps = unavailable, recovery after
live frames, frozen and silent sensors). A hand stack is published on /dextacwam/tactile/{hand}
(8UC5) when all five fingers have a new frame within `finger_sync_tol_s` of each other, stamped
with the newest of the five; a hand whose worst finger is not usable is not published (ERROR on
/diagnostics), so the inference node stops and the executor holds at the end of its chunk.

With `lockstep` (core.lockstep) the node grants sim_node the oldest of its fingers' newest handled frame
stamps: every hand stack of that capture is out (or withheld and counted) before the world steps on.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
from sensor_msgs.msg import CompressedImage, Image

import msg_adapters as ma
from dextacwam_ros.core.lockstep import LockstepParams
from dextacwam_ros.core.preprocess import tactile_to_model
from dextacwam_ros.core.sync import HandAssembler
from dextacwam_ros.core.tactile_health import HandHealth, HealthParamsS, HealthState, TactileIngestParams, diagnostic_level
from dextacwam_ros.nodes.common import FINGER_QOS, SENSOR_QOS, StackNode, stamp_ns
from dextacwam_ros.nodes.runner import run_node


class TactileNode(StackNode):
    def __init__(self) -> None:
        super().__init__("tactile_node")
        lay = self.layout
        cfg = self.declare_configs()
        self.transport, self.sync_tol_s = cfg[TactileIngestParams].transport, cfg[TactileIngestParams].finger_sync_tol_s
        health = cfg[HealthParamsS].to_params()
        self.hands = list(lay.hands)
        self.health = {h: HandHealth(lay.fingers, health) for h in self.hands}
        self.assembler = {h: HandAssembler[Any](lay.fingers, capacity=6) for h in self.hands}
        self.last_pub_ns: dict[str, int] = {h: -1 for h in self.hands}
        self._lock = threading.Lock()
        self.pubs = {h: self.create_publisher(Image, lay.topic("tactile", hand=h), SENSOR_QOS) for h in self.hands}
        for (h, f), topic in lay.tactile_topics().items():
            if self.transport in ("raw", "auto"):
                self.create_subscription(Image, topic, lambda m, h=h, f=f: self._on_finger(h, f, m), FINGER_QOS)
            if self.transport in ("compressed", "auto"):
                self.create_subscription(CompressedImage, lay.topic("tactile_compressed", hand=h, finger=f),
                                         lambda m, h=h, f=f: self._on_finger(h, f, m), FINGER_QOS)
        self.create_timer(0.25, self._report)
        self.lockstep = cfg[LockstepParams].lockstep
        self.pub_grant = self.lockstep_publisher() if self.lockstep else None
        self.handled = dict.fromkeys(lay.tactile_topics(), -1)  # (hand, finger) -> newest frame stamp handled
        self.granted = -1

    def _on_finger(self, hand: str, finger: str, msg: Image | CompressedImage) -> None:
        if not self.stamp_ok(msg.header.stamp, f"tactile/{hand}/{finger}", f"{hand}.{finger}", f"{hand}/{finger}"):
            return
        t = stamp_ns(msg.header.stamp)
        try:
            self._handle(hand, finger, msg, t)
        finally:
            if self.pub_grant is not None:
                self._grant(hand, finger, t)

    def _grant(self, hand: str, finger: str, t: int) -> None:
        with self._lock:
            self.handled[(hand, finger)] = max(self.handled[(hand, finger)], t)
            g = min(self.handled.values())
            if g <= self.granted:
                return
            self.granted = g
        self.publish_grant(self.pub_grant, g)

    def _handle(self, hand: str, finger: str, msg: Image | CompressedImage, t: int) -> None:
        try:
            if isinstance(msg, CompressedImage):
                gray = ma.compressed_to_gray(msg)
            else:
                if msg.encoding != "mono8":
                    raise ma.ImageFormatError(f"tactile/{hand}/{finger}: expected mono8, got {msg.encoding!r}")
                gray = ma.image_to_array(msg)
            frame = tactile_to_model(gray, self.layout.image_hw)
        except (ma.ImageFormatError, ValueError) as exc:
            self.latency.count(f"{hand}.{finger}.rejected_bad_image")
            self.set_health(f"{hand}/{finger}", ma.ERROR, f"bad tactile image: {exc}", sticky=True)
            return
        with self._lock:
            use, state = self.health[hand].update(finger, t, frame)
            if use is None:
                self.latency.count(f"{hand}.{finger}.unusable_{state.name.lower()}")
                return
            if state == HealthState.DEGRADED:
                self.latency.count(f"{hand}.{finger}.filled")
                # report at once: a short gap may be over before the next periodic report
                self.set_health(hand, diagnostic_level(state), "degraded: short gap filled", sticky=True, worst_finger=finger)
            verdict = self.assembler[hand].push(finger, t, use)
            if verdict == "restart":
                self.last_pub_ns[hand] = -1
                self.latency.count(f"{hand}.source_restarts")
            elif verdict not in ("ok",):
                self.latency.count(f"{hand}.{finger}.rejected_{verdict}")
                return
            got = self.assembler[hand].assemble(t, int(self.sync_tol_s * 1e9))
            if not got.ok or min(got.stamps_ns) <= self.last_pub_ns[hand]:
                return  # waiting for the other fingers of this capture
            now = self.now_ns()
            if not self.health[hand].usable(now):
                self.latency.count(f"{hand}.withheld_unusable")
                return
            t_pub = max(got.stamps_ns)
            self.last_pub_ns[hand] = t_pub
        stack = np.stack(got.frames)
        self.pubs[hand].publish(ma.fingers_to_image(stack, t_pub))
        self.latency.record("tactile_to_ingest_ms", (self.now_ns() - t_pub) / 1e6)
        self.latency.record("finger_skew_ms", got.max_skew_ns / 1e6)
        self.latency.count(f"{hand}.published")

    def _report(self) -> None:
        now = self.now_ns()
        for h in self.hands:
            with self._lock:
                state = self.health[h].state(now)
                detail = self.health[h].detail(now)
            msg = {HealthState.OK: "all fingers live", HealthState.DEGRADED: "degraded: short gap filled"}.get(
                state, f"{state.name.lower()} (worst finger {detail.get('worst_finger')}): hand withheld")
            self.set_health(h, diagnostic_level(state), msg, **detail)


def main(args: list[str] | None = None) -> int:
    return run_node(TactileNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
