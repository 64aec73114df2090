"""compressor_node: per-hand 5-finger tactile stacks -> one compressed hand latent window.

gray->RGB adapter + frozen LTX VAE per finger, then the finger- and pose-aware compressor. The
memory slots follow the deployment memory rule (core.memory.MemoryWindow, the same rule the
inference node applies to the cameras) and keep their per-finger VAE encodings, so a memory
frame is encoded once, not at every update. Publishes `/dextacwam/tactile_latent/{hand}`
(sensor_msgs/Image, 32FC{C}, height T_lat*h) with the tactile stamp, and the compute time of each
latent on `.../timing`.

Modes: `on_request` (default; compress the newest stacks when the inference node asks — the CPU
is not spent on latents nobody uses) or `continuous` (every new stack, up to max_rate_hz).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Header

import msg_adapters as ma
from dextacwam_ros.core.memory import MemoryWindow
from dextacwam_ros.core.norm_table import load_norm_table
from dextacwam_ros.core.observation import ObservationIncomplete, newest_pair
from dextacwam_ros.core.sync import StampBuffer
from dextacwam_ros.layout import params_dir
from dextacwam_ros.nodes.common import SENSOR_QOS, STATE_QOS, StackNode, stamp_ns
from dextacwam_ros.nodes.runner import run_node


class CompressorNode(StackNode):
    def __init__(self) -> None:
        super().__init__("compressor_node")
        lay = self.layout
        p = self.declare
        self.declare_model_params()
        self.mode = p("mode", "on_request", "'on_request' (when the inference node asks) or 'continuous'")
        self.max_rate_hz = p("max_rate_hz", 10.0, "continuous mode: at most this many updates per second")
        self.max_age_s = p("max_age_s", 0.3, "a tactile stack older than this is not compressed (STALE)")
        self.joint_tol_s = p("joint_tol_s", 0.05, "max |joint_state - tactile| stamp difference for the hand pose")
        self.request_wait_s = p("request_wait_s", 0.2, "on a request, wait this long for a fresh capture and its joint state")
        if self.mode not in ("on_request", "continuous"):
            raise ValueError(f"compressor_node: mode must be 'on_request' or 'continuous', got {self.mode!r}")
        self.hands = list(lay.hands)
        self._lock = threading.Lock()
        self.stacks = {h: StampBuffer[np.ndarray](8) for h in self.hands}
        self._done_stamp = -1
        self.pair_tol_ns = int(p("pair_tol_s", 0.016, "max stamp difference of the left and right stacks compressed together") * 1e9)
        self.joints = StampBuffer[np.ndarray](60)
        self.memory = {h: MemoryWindow(slots=4, commit_period_ns=lay.chunk_len * lay.period_ns) for h in self.hands}
        self._requested = threading.Event()
        self._stop = threading.Event()
        self.ready = False
        self.pubs = {h: self.create_publisher(Image, lay.topic("tactile_latent", hand=h), SENSOR_QOS) for h in self.hands}
        self.pub_timing = {h: self.create_publisher(DiagnosticArray, lay.topic("tactile_latent_timing", hand=h), 10) for h in self.hands}
        for h in self.hands:
            self.create_subscription(Image, lay.topic("tactile", hand=h), lambda m, h=h: self._on_stack(h, m), SENSOR_QOS)
        self.create_subscription(JointState, lay.topic("joint_states"), self._on_joints, STATE_QOS)
        self.create_subscription(Header, lay.topic("tactile_latent_request"), self._on_request, 10)
        self.set_health("model", ma.WARN, "loading")
        self._worker = threading.Thread(target=self._work, name="compressor", daemon=False)
        self._worker.start()

    def _load(self) -> None:
        self.model, stats, src = self.load_model()
        self.t_lat = int(self.model.cfg.t_lat)
        table = load_norm_table(self.norm_stats or params_dir() / "norm_stats_default.yaml", self.layout)
        if stats is not None and getattr(stats, "hand_pose_mean", None) is not None:
            self.pose_mean, self.pose_std = float(stats.hand_pose_mean), float(stats.hand_pose_std)
        else:
            self.pose_mean, self.pose_std = table.hand_pose_mean, table.hand_pose_std
        self.source = src
        self.future_from_frame = self._check_future_shortcut()
        # warm up once (first calls allocate)
        h, w = self.layout.image_hw
        zeros = np.zeros((len(self.layout.fingers), h, w), dtype=np.uint8)
        z0 = self._encode_fingers([zeros] * len(self.hands))
        self._compress_hand(0, z0[0], np.zeros(len(self.layout.joints[f"{self.hands[0]}_hand"])), None, zeros)

    # -- subscriptions --------------------------------------------------------------------------
    def _on_stack(self, hand: str, msg: Image) -> None:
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
        with self._lock:
            v = self.stacks[hand].push(t, stack)
            if v == "restart":
                self.memory[hand].reset()
        if v == "restart":
            self.latency.count(f"{hand}.source_restarts")
        elif v != "ok":
            self.latency.count(f"{hand}.rejected_{v}")
            return
        if self.mode == "continuous":
            self._requested.set()

    def _on_joints(self, msg: JointState) -> None:
        names = self.layout.hand_joint_names
        try:
            q = ma.joint_state_to_vector(msg, names)
        except ma.MsgAdapterError as exc:
            self.latency.count("joint_states.rejected")
            self.set_health("input/joint_states", ma.ERROR, str(exc), sticky=True)
            return
        t = stamp_ns(msg.header.stamp)
        self.latency.record("joint_state_lag_ms", (self.now_ns() - t) / 1e6)
        with self._lock:
            self.joints.push(t, q)

    def _on_request(self, _msg: Header) -> None:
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
        min_period = 1.0 / max(1e-3, float(self.max_rate_hz))
        while not self._stop.is_set():
            if not self._requested.wait(0.1):
                continue
            self._requested.clear()
            t0 = time.perf_counter()
            # A request means "the next fresh capture": if it (or its joint state) is not here yet,
            # wait for it up to request_wait_s instead of leaving the request unanswered.
            while not self._update_all(final=time.perf_counter() - t0 >= self.request_wait_s) and not self._stop.is_set():
                time.sleep(0.005)
            if self.mode == "continuous":
                time.sleep(max(0.0, min_period - (time.perf_counter() - t0)))

    def _update_all(self, final: bool = True) -> bool:
        """Compress the newest left/right stacks of one capture (stamps within pair_tol).

        Returns False when it should be retried (not final and the capture or hand pose may still be
        in flight); True when done, published or refused (refusals are counted and reported)."""
        now = self.now_ns()
        n_h = len(self.layout.joints[f"{self.hands[0]}_hand"])
        with self._lock:
            try:
                t_pair, matched = newest_pair([self.stacks[h] for h in self.hands], self.hands, self.pair_tol_ns)
            except ObservationIncomplete as exc:
                if not final:
                    return False
                self.latency.count(f"{exc.stream}.{exc.reason.lower()}")
                self.set_health(exc.stream, ma.STALE, f"cannot compress: {exc}")
                return True
            jt = self.joints.nearest(t_pair, int(self.joint_tol_s * 1e9))
            fresh = t_pair > self._done_stamp
        if not fresh:
            if not final:
                return False
            self.latency.count("no_new_stacks")
            self.set_health("tactile", ma.STALE, "no new tactile capture since the last latents")
            return True
        age = now - t_pair
        if age > self.max_age_s * 1e9:
            if not final:
                # ingestion may still be catching up (e.g. the tactile node was preempted by the
                # model workers during the previous chunk): wait for a fresh capture first
                return False
            self.latency.count("stale")
            self.set_health("tactile", ma.STALE, f"newest tactile stacks are {age / 1e6:.0f} ms old")
            return True
        if jt is None:
            if not final:
                return False
            self.latency.count("no_hand_pose")
            self.set_health("tactile", ma.STALE, "no joint state near the tactile stamp (hand pose unknown)")
            return True
        t_c = time.perf_counter()
        z_now = self._encode_fingers([m.item for m in matched])   # one VAE call for both hands
        enc_ms = (time.perf_counter() - t_c) * 1e3
        for i, (hand, m) in enumerate(zip(self.hands, matched)):
            t_c = time.perf_counter()
            z = self._compress_hand(i, z_now[i], jt[1][i * n_h:(i + 1) * n_h], m.t_ns, m.item)
            compute_ms = enc_ms / len(self.hands) + (time.perf_counter() - t_c) * 1e3
            self.pubs[hand].publish(ma.latent_to_image(z, m.t_ns, frame_id=f"tactile_latent_{hand}"))
            timing = ma.make_status(f"dextacwam/compressor_node/{hand}", ma.OK, "latent timing",
                                    {"compute_ms": f"{compute_ms:.3f}"})
            self.pub_timing[hand].publish(ma.make_diagnostic_array([timing], m.t_ns))
            self.latency.record("compress_compute_ms", compute_ms)
            self.latency.record("tactile_to_latent_ms", (self.now_ns() - m.t_ns) / 1e6)
        with self._lock:
            self._done_stamp = t_pair
        self.set_health("tactile", ma.OK, "compressing")
        return True

    def _check_future_shortcut(self) -> bool:
        """At deployment the future clip is the current frame repeated 9 times. Through a causal VAE
        (replicate time padding, time-local ops) a constant clip encodes to the single-frame latent
        in every slot, so the 9-frame encode can be replaced by a copy. Verified here, on the loaded
        weights, against the real 9-frame encode; used only if it matches."""
        import torch

        h, w = self.layout.image_hw
        g = torch.Generator().manual_seed(0)
        frames = torch.randint(0, 256, (len(self.layout.fingers), h, w), dtype=torch.uint8, generator=g)
        with torch.inference_mode():
            clip = self.model.encode_tactile_future(frames)
            one = self.model.encode_tactile_frames(frames[None])[0]
        err = float((clip - one.expand_as(clip)).abs().max())
        scale = float(clip.abs().max()) + 1e-12
        ok = err <= 1e-4 * max(1.0, scale)
        self.get_logger().info(f"future tactile clip = repeated frame encoding: max error {err:.2e} "
                               f"({'using the shortcut' if ok else 'NOT equal: encoding the 9-frame clip'})")
        return ok

    def _encode_fingers(self, stacks: list[np.ndarray]) -> Any:
        """gray->RGB + frozen VAE of the current frame of each hand: [hands, 5, C, 1, h, w]."""
        import torch

        with torch.inference_mode():
            frames = torch.from_numpy(np.ascontiguousarray(np.stack(stacks)))
            return self.model.encode_tactile_frames(frames)

    def _compress_hand(self, hand_index: int, z_now: Any, q_hand: np.ndarray, t_ns: int | None,
                       stack: np.ndarray) -> np.ndarray:
        """Memory window of the hand's finger encodings + the future slots -> compressed hand latent."""
        import torch

        with torch.inference_mode():
            if t_ns is None:
                mem = [z_now] * 4
            else:
                mem = self.memory[self.hands[hand_index]].update(t_ns, z_now)
            if self.future_from_frame:
                future = z_now.expand(-1, -1, self.t_lat - len(mem), -1, -1)     # [5, C, 2, h, w], exact (checked)
            else:
                future = self.model.encode_tactile_future(torch.from_numpy(np.ascontiguousarray(stack)))
            fingers = torch.cat(list(mem) + [future], dim=2)                     # [5, C, T_lat, h, w]
            pose = torch.from_numpy(((q_hand - self.pose_mean) / self.pose_std).astype(np.float32))
            z = self.model.compress(hand_index, fingers, pose)                   # [C, T_lat, h, w]
        return z.float().cpu().numpy()

    def extra_latency_values(self) -> dict[str, Any]:
        return {"ready": self.ready, "mode": self.mode}

    def on_shutdown(self) -> None:
        self._stop.set()
        self._requested.set()
        self._worker.join(timeout=1.0)  # runner leaves anyway if it is inside a long model call


def main(args: list[str] | None = None) -> int:
    return run_node(CompressorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
