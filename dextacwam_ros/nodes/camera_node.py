"""camera_node: raw or compressed camera streams -> RGB 192x256 on /dextacwam/vision/{view}."""

from __future__ import annotations

import threading
import time

from sensor_msgs.msg import CompressedImage, Image

import msg_adapters as ma
from dextacwam_ros.core.mailbox import Mailbox
from dextacwam_ros.core.preprocess import CameraIngestParams, to_model_image
from dextacwam_ros.core.stamp_order import StampOrder
from dextacwam_ros.nodes.common import SENSOR_QOS, StackNode, stamp_ns
from dextacwam_ros.nodes.runner import run_node


class CameraNode(StackNode):
    def __init__(self) -> None:
        super().__init__("camera_node")
        lay = self.layout
        p = self.declare_configs()[CameraIngestParams]
        self.cameras, self.transport, self.stale_after_s = list(p.cameras), p.transport, p.stale_after_s
        self.slots = Mailbox(self.cameras)  # newest frame per camera: a frame superseded before decoding is a drop
        self.order = {v: StampOrder(int(p.restart_jump_s * 1e9)) for v in self.cameras}
        self.last_ok_ns: dict[str, int | None] = {v: None for v in self.cameras}
        self.rejected: dict[str, int] = {v: 0 for v in self.cameras}
        self.pubs = {v: self.create_publisher(Image, lay.topic("vision", view=v), SENSOR_QOS) for v in self.cameras}
        kinds = [(Image, "camera_raw"), (CompressedImage, "camera_compressed")]
        kinds = [k for k in kinds if self.transport == "auto" or (self.transport == "raw") == (k[0] is Image)]
        for v in self.cameras:
            for msg_type, key in kinds:
                topic = lay.topic(key, view=v)
                self.create_subscription(msg_type, topic, lambda m, v=v, t=topic: self._on_image(v, m, t), SENSOR_QOS)
            self.set_health(v, ma.STALE, "no frame yet")
        self.create_timer(0.25, self._check_stale)
        self._worker = threading.Thread(target=self._work, name="camera_worker", daemon=False)
        self._worker.start()
        self.get_logger().info(f"ingesting {self.cameras} ({self.transport}) -> {lay.image_hw[0]}x{lay.image_hw[1]} rgb8")

    def _on_image(self, view: str, msg: Image | CompressedImage, topic: str) -> None:
        # the stamp check is cheap and runs on every message, so a duplicate or out-of-order stamp
        # is counted even when the frame would have been superseded in the slot before decoding
        if not self.stamp_ok(msg.header.stamp, topic, view, view):
            self.rejected[view] += 1
            return
        t_ns = stamp_ns(msg.header.stamp)
        verdict = self.order[view].check(t_ns)
        if verdict == "restart":
            self.latency.count(f"{view}.source_restarts")
            self.set_health(view, ma.WARN, "stamps jumped backwards: source restarted, history reset")
        elif verdict != "ok":  # duplicate or out of order
            self.latency.count(f"{view}.rejected_{verdict}")
            self.rejected[view] += 1
            return
        if isinstance(msg, Image):  # header and size checks, no decode: a bad frame is diagnosed even if superseded
            try:
                ma.check_rgb_image(msg, topic)
            except ma.ImageFormatError as exc:
                self._bad_image(view, exc)
                return
        self.slots.put(view, (msg, self.now_ns(), topic))

    def _bad_image(self, view: str, exc: Exception) -> None:
        self.rejected[view] += 1
        self.latency.count(f"{view}.rejected_bad_image")
        self.set_health(view, ma.ERROR, f"bad image: {exc}", sticky=True)

    def _work(self) -> None:
        while not self.slots.closed:
            for view, (msg, recv_ns, topic) in self.slots.take():
                self._process(view, msg, recv_ns, topic)

    def _process(self, view: str, msg: Image | CompressedImage, recv_ns: int, topic: str) -> None:
        t0 = time.perf_counter()
        t_ns = stamp_ns(msg.header.stamp)
        try:
            rgb = ma.compressed_to_rgb(msg, topic) if isinstance(msg, CompressedImage) else ma.image_to_rgb(msg, topic)
            out = to_model_image(rgb, self.layout.image_hw)
        except (ma.ImageFormatError, ValueError) as exc:
            self._bad_image(view, exc)
            return
        self.pubs[view].publish(ma.array_to_image(out, "rgb8", t_ns, frame_id=msg.header.frame_id))
        now = self.now_ns()
        self.last_ok_ns[view] = now
        self.latency.record("camera_to_ingest_ms", (now - t_ns) / 1e6)
        self.latency.record("ingest_compute_ms", (time.perf_counter() - t0) * 1e3)
        self.latency.count(f"{view}.published")
        self.set_health(view, ma.OK, "streaming")

    def _check_stale(self) -> None:
        now = self.now_ns()
        for v, last in self.last_ok_ns.items():
            if last is not None and now - last > self.stale_after_s * 1e9:
                self.set_health(v, ma.STALE, f"no valid frame for {(now - last) / 1e9:.2f} s")

    def extra_latency_values(self) -> dict[str, int]:
        vals = {f"{v}.dropped": self.slots.pushed_out[v] for v in self.cameras}
        vals.update({f"{v}.received": self.slots.received[v] for v in self.cameras})
        vals["dropped_messages"] = sum(self.slots.pushed_out.values()) + sum(self.rejected.values())
        return vals

    def on_shutdown(self) -> None:
        self.slots.close()
        self._worker.join(timeout=2.0)


def main(args: list[str] | None = None) -> int:
    return run_node(CameraNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
