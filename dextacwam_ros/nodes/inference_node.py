"""inference_node: the world-model/action server — asynchronous 54-step chunk inference.

Wiring only: the streams go into an ObservationAssembler (policy.observation); a 10 ms timer asks
the RequestGate (policy.gate) whether to request latents from the compressor; the worker assembles
the observation at the latents' stamp, calls ChunkPolicy.infer (policy.chunk_policy) and publishes
the chunk: relative EE poses (MultiDOFJointTrajectory), hand targets (JointTrajectory) and
predicted fingertip forces (Float32MultiArray), all stamped with the observation time.

With a vision-only model (tactile_mode "none") the node asks the compressor for nothing: a due request is
answered from the newest camera frames (ObservationAssembler with tactile=False), and tactile latents that
arrive anyway are refused (counted as tactile_latent.rejected_no_tactile_views, health input/tactile_latent
ERROR). Camera, joint-state and pose checks are the same as with touch.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float32MultiArray, Header
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

import msg_adapters as ma
from dextacwam_ros.core import se3
from dextacwam_ros.core.errors import ChunkRejected
from dextacwam_ros.core.observation import ObservationIncomplete
from dextacwam_ros.core.rtc import RTCParams, SwitchParams
from dextacwam_ros.core.scheduler import InferenceScheduler, SchedulerParams
from dextacwam_ros.nodes.common import CHUNK_QOS, SENSOR_QOS, STATE_QOS, StackNode, stamp_ns
from dextacwam_ros.nodes.runner import run_node
from dextacwam_ros.policy.chunk_policy import PolicyParams, load_task  # noqa: F401 - load_task: public here too
from dextacwam_ros.policy.gate import GateParams, RequestGate
from dextacwam_ros.policy.loading import ModelSource
from dextacwam_ros.policy.observation import NOT_USED, WAITING, ObservationAssembler, ObservationParams


class InferenceNode(StackNode):
    def __init__(self) -> None:
        super().__init__("inference_node")
        lay = self.layout
        cfg = self.declare_configs()
        self.src, self.policy_params, self.obs_params = cfg[ModelSource], cfg[PolicyParams], cfg[ObservationParams]
        self.gate_params = cfg[GateParams]
        self.switch_params, self.rtc_params = cfg[SwitchParams], cfg[RTCParams]  # switch_policy: one key for the stack
        self.scheduler = InferenceScheduler(lay, cfg[SchedulerParams])
        self.gate = RequestGate(lay, self.scheduler, self.gate_params)
        self.inputs = ObservationAssembler(lay, self.obs_params)
        self.policy: Any = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.ready = False
        self.pub_arms = self.create_publisher(MultiDOFJointTrajectory, lay.topic("chunk_arms"), CHUNK_QOS)
        self.pub_hands = self.create_publisher(JointTrajectory, lay.topic("chunk_hands"), CHUNK_QOS)
        self.pub_forces = self.create_publisher(Float32MultiArray, lay.topic("chunk_forces"), CHUNK_QOS)
        self.pub_request = self.create_publisher(Header, lay.topic("tactile_latent_request"), 10)
        for v in self.obs_params.cameras:
            self.create_subscription(Image, lay.topic("vision", view=v), lambda m, v=v: self._on_vision(v, m), SENSOR_QOS)
        self.create_subscription(Image, lay.topic("tactile_latent"), self._on_latents, SENSOR_QOS)
        for h in lay.hands:
            self.create_subscription(PoseStamped, lay.topic("ee_pose", hand=h), lambda m, h=h: self._on_pose(h, m), STATE_QOS)
        self.create_subscription(JointState, lay.topic("joint_states"), self._on_joints, STATE_QOS)
        self.set_health("model", ma.WARN, "loading")
        self.create_timer(0.01, self._tick)
        self._worker = threading.Thread(target=self._work, name="inference", daemon=False)
        self._worker.start()

    # -- subscriptions --------------------------------------------------------------------------
    def _verdict(self, v: str, stream: str) -> None:
        """Stamp order: duplicates / out-of-order are refused and counted, a restart resets (counted)."""
        if v == "restart":
            self.latency.count(f"{stream}.source_restarts")
        elif v != "ok":
            self.latency.count(f"{stream}.rejected_{v}")

    def _bad(self, stream: str, exc: Exception, counter: str = "rejected") -> None:
        self.latency.count(f"{stream}.{counter}")
        self.set_health(f"input/{stream}", ma.ERROR, str(exc), sticky=True)

    def _on_vision(self, view: str, msg: Image) -> None:
        if not self.stamp_ok(msg.header.stamp, self.layout.topic("vision", view=view), view, f"input/{view}"):
            return
        try:
            rgb = ma.image_to_array(msg)
            if rgb.shape != (*self.layout.image_hw, 3) or msg.encoding != "rgb8":
                raise ma.ImageFormatError(f"{view}: expected rgb8 {self.layout.image_hw}, got {msg.encoding} {rgb.shape}")
        except ma.ImageFormatError as exc:
            return self._bad(view, exc, "rejected_bad_image")
        self._verdict(self.inputs.push_frame(view, stamp_ns(msg.header.stamp), rgb), view)

    def _on_latents(self, msg: Image) -> None:
        recv = self.now_ns()
        if not self.ready or not self.stamp_ok(msg.header.stamp, self.layout.topic("tactile_latent"), "tactile_latent",
                                               "input/tactile_latent"):
            return
        if not self.policy.has_tactile:  # vision-only: a tactile input is refused, never used or dropped unseen
            return self._bad("tactile_latent", ObservationIncomplete(
                "tactile_latent", NOT_USED, "the model has no tactile views (tactile_mode 'none')"), "rejected_no_tactile_views")
        try:
            cfg = self.policy.cfg
            z = ma.image_to_hand_latents(msg, len(self.layout.hands), int(cfg.t_lat), "tactile_latent")
            if z.shape[1:] != (cfg.latent_channels, cfg.t_lat, *cfg.latent_hw):
                raise ma.ImageFormatError(f"tactile_latent: latents {list(z.shape)}, the model takes "
                                          f"[hands, {cfg.latent_channels}, {cfg.t_lat}, {cfg.latent_hw[0]}, {cfg.latent_hw[1]}]")
        except ma.MsgAdapterError as exc:
            return self._bad("tactile_latent", exc)
        self.inputs.push_latents(stamp_ns(msg.header.stamp), z, recv)
        self._wake.set()

    def _on_joints(self, msg: JointState) -> None:
        if not self.stamp_ok(msg.header.stamp, self.layout.topic("joint_states"), "joint_states", "input/joint_states"):
            return
        t = stamp_ns(msg.header.stamp)
        try:
            q = ma.joint_state_to_vector(msg, self.layout.all_joint_names)
        except ma.MsgAdapterError as exc:
            return self._bad("joint_states", exc)
        self.latency.record("joint_state_lag_ms", (self.now_ns() - t) / 1e6)
        self._verdict(self.inputs.push_joints(t, q), "joint_states")

    def _on_pose(self, hand: str, msg: PoseStamped) -> None:
        if not self.stamp_ok(msg.header.stamp, self.layout.topic("ee_pose", hand=hand), f"ee_pose_{hand}", f"input/ee_pose_{hand}"):
            return
        try:
            T = ma.pose_to_matrix(msg)
        except (ma.MsgAdapterError, se3.PoseError) as exc:
            return self._bad(f"ee_pose_{hand}", exc)
        v = self.inputs.push_pose(hand, stamp_ns(msg.header.stamp), T)
        if v != "ok":
            self.latency.count(f"ee_pose_{hand}.{v}")

    # -- scheduling -----------------------------------------------------------------------------
    def _tick(self) -> None:
        """10 ms timer: ask the compressor for latents when the gate says so."""
        if not self.ready:
            return
        now = self.now_ns()
        decision = self.gate.decide(now)
        if decision == "timeout":
            self.latency.count("latent_request_timeouts")
            stream, what = ("tactile_latent", "latents") if self.policy.has_tactile else ("observation", "observation")
            self._refuse(ObservationIncomplete(stream, "STALE",
                                               f"no {what} {self.gate_params.latent_timeout_s:.1f} s after the request"))
        elif decision == "request":
            if not self.policy.has_tactile:  # vision-only: no latents to ask for, the worker takes the cameras now
                self._wake.set()
                return
            req = Header()
            req.stamp.sec, req.stamp.nanosec = divmod(now, 1_000_000_000)
            self.pub_request.publish(req)

    # -- worker ---------------------------------------------------------------------------------
    def _work(self) -> None:
        from dextacwam_ros.policy.chunk_policy import ChunkPolicy

        try:
            self.policy = ChunkPolicy(self.layout, self.policy_params, self.src, self.obs_params.cameras,
                                      self.switch_params, self.rtc_params)
            self.get_logger().info(f"model: {self.policy.source}")
            for ms in self.policy.warm_up(self._stop):
                self.scheduler.record_latency(ms)  # seeds the estimate
                self.latency.record("warmup_chunk_ms", ms)
            if self._stop.is_set():
                return
            self.inputs.tactile = self.policy.has_tactile  # before the first request (ready)
        except Exception as exc:  # noqa: BLE001 - reported, node stays up and says why
            self.set_health("model", ma.ERROR, f"failed to load: {exc}")
            self.get_logger().error(f"model load failed: {exc!r}")
            return
        self.ready = True
        self.set_health("model", ma.OK, f"ready: {self.policy.source}")
        while not self._stop.is_set():
            pending = self.gate.pending()
            self._wake.wait(0.1 if pending is None else 0.01)
            self._wake.clear()
            if pending is None:
                continue
            try:
                obs = self.inputs.assemble(pending, self.now_ns())
            except ObservationIncomplete as exc:
                if exc.reason != WAITING:
                    self.gate.refused()
                    self._refuse(exc)
                continue
            self.gate.start()
            try:
                self._infer(pending, obs)
            finally:
                self.gate.finished()

    def _infer(self, request_ns: int, obs: Any) -> None:
        try:
            # RTC's delay d: the same measured obs -> chunk latency quantile the scheduler starts by
            out = self.policy.infer(obs, self.now_ns(), self.scheduler.latency_estimate_ns() / 1e9)
        except ChunkRejected as exc:
            self._refuse(ObservationIncomplete("model_output", exc.reason_code, exc.detail))
            return
        except Exception as exc:  # noqa: BLE001 - counted and reported; the worker keeps serving requests
            self.latency.count("inference_errors")
            self.set_health("inference", ma.ERROR, f"inference failed: {type(exc).__name__}: {exc}", sticky=True)
            return
        if out.n_clipped:
            self.latency.count("action_values_clipped", out.n_clipped)
        c, lay = out.chunk, self.layout
        arms, hands = ma.chunk_to_msgs(c.t0_ns, c.rel_T, c.hand_targets, lay, frame_id=lay.base_frame)
        self.pub_arms.publish(arms)
        self.pub_hands.publish(hands)
        self.pub_forces.publish(ma.float_array_to_msg(c.forces.astype(np.float32), ["step", "finger", "wrench"]))
        pub = self.now_ns()
        self.gate.finished(c.t0_ns, pub)
        obs_to_chunk = (pub - obs.t_obs) / 1e6
        self.scheduler.record_chunk(c.t0_ns, pub)  # counts chunks_late: the previous chunk had run out
        if out.rtc is not None:
            self.latency.count(f"rtc.{out.rtc.reason}")
            if out.rtc.guided:
                self.latency.record("rtc.delay_steps", out.rtc.d)
                self.latency.record("rtc.prefix_err_rms", out.rtc.prefix_err_rms)
                if out.rtc.d_raw > out.rtc.d:
                    self.latency.count("rtc.delay_clipped")
        values = [("obs_to_chunk_ms", obs_to_chunk), ("request_to_chunk_ms", (pub - request_ns) / 1e6),
                  ("model_compute_ms", out.compute_ms), ("visual_encode_ms", out.timings_ms["visual_encode"]),
                  ("world_model_ms", out.timings_ms["world_model"]), ("action_steps_ms", out.timings_ms["action_steps"]),
                  # after the latents arrived (vision-only: the observation was assembled) and not model compute:
                  # wake-up, assembly, conversion, publishing
                  ("non_model_after_latents_ms", (pub - obs.latents_recv_ns) / 1e6 - out.compute_ms)]
        if obs.latents is not None:  # the compressor's share (a vision-only model has none)
            values += [("request_to_latents_ms", (obs.latents_recv_ns - request_ns) / 1e6),
                       ("tactile_to_latent_ms", (obs.latents_recv_ns - obs.t_obs) / 1e6)]
        for name, v in values:
            self.latency.record(name, v)
        self.latency.count("chunks_published")
        self.set_health("inference", ma.OK, f"chunk {c.chunk_id}: obs->chunk {obs_to_chunk:.0f} ms")

    def _refuse(self, exc: ObservationIncomplete) -> None:
        self.latency.count(f"refused.{exc.stream}.{exc.reason}")
        self.set_health("inference", ma.STALE, f"observation refused: {exc}")

    def extra_latency_values(self) -> dict[str, Any]:
        return {"ready": self.ready, "mode": self.gate_params.mode, "switch_policy": self.switch_params.switch_policy,
                "chunks": 0 if self.policy is None else self.policy.chunks,
                "chunks_late": self.scheduler.counters["chunks_late"],
                "latency_estimate_ms": f"{self.scheduler.latency_estimate_ns() / 1e6:.1f}"}

    def on_shutdown(self) -> None:
        self._stop.set()
        self._wake.set()
        self._worker.join(timeout=1.0)  # runner leaves anyway if it is inside a long model call


def main(args: list[str] | None = None) -> int:
    return run_node(InferenceNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
