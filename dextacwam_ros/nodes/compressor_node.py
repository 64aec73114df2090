"""compressor_node: per-hand 5-finger tactile stacks -> the compressed hand latents of one capture.

Runs only the tactile model (gray->RGB adapter, the frozen VAE's encoder, the compressor;
policy.tactile) — the world model and the action expert are never loaded here. Contract with the
inference node: a `std_msgs/Header` on `/dextacwam/tactile_latent/request` asks for the next fresh
capture; the answer is ONE `sensor_msgs/Image` on `/dextacwam/tactile_latent` (32FC{C}, height
hands*T_lat*h) holding both hands' latents, stamped with the capture time. `mode: continuous`
publishes the same message for every new capture (up to max_rate_hz) without requests.
"""

from __future__ import annotations

import threading
import time

from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Header

import msg_adapters as ma
from dextacwam_ros.nodes.common import SENSOR_QOS, STATE_QOS, StackNode, stamp_ns
from dextacwam_ros.nodes.runner import run_node
from dextacwam_ros.policy.capture import CaptureParams, CaptureRefused, CaptureSelector
from dextacwam_ros.policy.loading import ModelSource


class CompressorNode(StackNode):
    def __init__(self) -> None:
        super().__init__("compressor_node")
        lay = self.layout
        cfg = self.declare_configs()
        self.src, self.p = cfg[ModelSource], cfg[CaptureParams]
        self.hands = list(lay.hands)
        self.captures = CaptureSelector(self.hands, self.p)
        self.compression = None
        self._requested = threading.Event()
        self._stop = threading.Event()
        self.ready = False
        self.pub = self.create_publisher(Image, lay.topic("tactile_latent"), SENSOR_QOS)
        for h in self.hands:
            self.create_subscription(Image, lay.topic("tactile", hand=h), lambda m, h=h: self._on_stack(h, m), SENSOR_QOS)
        self.create_subscription(JointState, lay.topic("joint_states"), self._on_joints, STATE_QOS)
        self.create_subscription(Header, lay.topic("tactile_latent_request"), self._on_request, 10)
        self.set_health("model", ma.WARN, "loading")
        self._worker = threading.Thread(target=self._work, name="compressor", daemon=False)
        self._worker.start()

    def _load(self) -> None:
        from dextacwam_ros.policy.tactile import load_compression

        comp, self.source = load_compression(self.src, self.layout)
        self.get_logger().info(f"future tactile clip = repeated frame encoding: max error {comp.future_error:.2e} "
                               f"({'using the shortcut' if comp.future_from_frame else 'NOT equal: encoding the 9-frame clip'})")
        comp.warm_up()
        self.compression = comp

    # -- subscriptions --------------------------------------------------------------------------
    def _on_stack(self, hand: str, msg: Image) -> None:
        if not self.stamp_ok(msg.header.stamp, self.layout.topic("tactile", hand=hand), hand, f"input/{hand}"):
            return
        t = stamp_ns(msg.header.stamp)
        self.latency.record("tactile_stack_lag_ms", (self.now_ns() - t) / 1e6)
        try:
            stack = ma.image_to_fingers(msg)
            if stack.shape != (len(self.layout.fingers), *self.layout.image_hw):
                raise ma.ImageFormatError(f"tactile/{hand}: expected [5, {self.layout.image_hw}], got {stack.shape}")
        except ma.MsgAdapterError as exc:
            self.latency.count(f"{hand}.rejected_bad_image")
            self.set_health(f"input/{hand}", ma.ERROR, str(exc), sticky=True)
            return
        v = self.captures.push_stack(hand, t, stack)
        if v == "restart":
            self.latency.count(f"{hand}.source_restarts")
            if self.compression is not None:
                self.compression.reset(hand)
        elif v != "ok":
            self.latency.count(f"{hand}.rejected_{v}")
            return
        if self.p.mode == "continuous":
            self._requested.set()

    def _on_joints(self, msg: JointState) -> None:
        if not self.stamp_ok(msg.header.stamp, self.layout.topic("joint_states"), "joint_states", "input/joint_states"):
            return
        try:
            q = ma.joint_state_to_vector(msg, self.layout.hand_joint_names)
        except ma.MsgAdapterError as exc:
            self.latency.count("joint_states.rejected")
            self.set_health("input/joint_states", ma.ERROR, str(exc), sticky=True)
            return
        t = stamp_ns(msg.header.stamp)
        self.latency.record("joint_state_lag_ms", (self.now_ns() - t) / 1e6)
        self.captures.push_joints(t, q)

    def _on_request(self, msg: Header) -> None:
        if not self.stamp_ok(msg.stamp, self.layout.topic("tactile_latent_request"), "latent_request", "input/latent_request"):
            return
        self.latency.count("requests")
        self._requested.set()

    # -- work -----------------------------------------------------------------------------------
    def _work(self) -> None:
        try:
            self._load()
        except Exception as exc:  # noqa: BLE001 - reported; the node stays up and says why
            self.set_health("model", ma.ERROR, f"failed to load: {exc}")
            self.get_logger().error(f"model load failed: {exc!r}")
            return
        self.ready = True
        self.set_health("model", ma.OK, f"ready: {self.source}")
        min_period = 1.0 / max(1e-3, self.p.max_rate_hz)
        while not self._stop.is_set():
            if not self._requested.wait(0.1):
                continue
            self._requested.clear()
            t0 = time.perf_counter()
            while not self._answer(final=time.perf_counter() - t0 >= self.p.request_wait_s) and not self._stop.is_set():
                time.sleep(0.005)
            if self.p.mode == "continuous":
                time.sleep(max(0.0, min_period - (time.perf_counter() - t0)))

    def _answer(self, final: bool) -> bool:
        """Compress and publish the capture for the pending request; False: retry (still in flight)."""
        try:
            cap = self.captures.pick(self.now_ns(), final)
        except CaptureRefused as exc:
            self.latency.count(exc.counter)
            self.set_health(exc.component, ma.STALE, str(exc))
            return True
        if cap is None:
            return False
        z, compute_ms = self.compression.compress(cap.stacks, cap.q_hands, cap.t_ns)
        self.pub.publish(ma.hand_latents_to_image(z, cap.t_ns, frame_id="tactile_latent"))
        self.captures.done(cap.t_ns)
        self.latency.record("compress_compute_ms", compute_ms)
        self.latency.record("tactile_to_latent_ms", (self.now_ns() - cap.t_ns) / 1e6)
        self.set_health("tactile", ma.OK, "compressing")
        return True

    def extra_latency_values(self) -> dict[str, object]:
        return {"ready": self.ready, "mode": self.p.mode}

    def on_shutdown(self) -> None:
        self._stop.set()
        self._requested.set()
        self._worker.join(timeout=1.0)  # runner leaves anyway if it is inside a long model call


def main(args: list[str] | None = None) -> int:
    return run_node(CompressorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
