"""inference_node: the world-model/action server — asynchronous 54-step chunk inference.

Wiring only: the logic is policy.server.InferenceServer. The decoded streams go into its observation
assembler; a 10 ms timer asks it whether to request latents from the compressor; the worker thread runs
InferenceServer.serve, which assembles the observation at the latents' stamp, calls ChunkPolicy.infer and
hands this node the chunk to publish: relative EE poses (MultiDOFJointTrajectory), hand targets
(JointTrajectory) and predicted fingertip forces (Float32MultiArray), all stamped with the observation
time. With `publish_predicted_tactile` the world model's predicted fingertip images of each chunk
(policy.prediction, on its own thread after the chunk is out) go out as mono8 Images, one topic per
tactile view, each stamped with its predicted frame's time.

With `lockstep` (core.lockstep.InferenceGrant) the request decision at a frame time waits until every input
of that frame is here (and, with touch, tactile_node's grant of it), runs on a 5 ms wall-clock timer (a
sim-time timer would wait for the clock that waits for this node), and grants sim_node the frame after it;
while a request is in flight the grant stops lockstep_latency_s short of the tick that plays its chunk.

With a vision-only model (tactile_mode "none") the node asks the compressor for nothing: a due request is
answered from the newest camera frames (ObservationAssembler with tactile=False), and tactile latents that
arrive anyway are refused (counted as tactile_latent.rejected_no_tactile_views, health input/tactile_latent
ERROR). Camera, joint-state and pose checks are the same as with touch.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float32MultiArray, Header
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

import msg_adapters as ma
from dextacwam_ros.core import se3
from dextacwam_ros.core.lockstep import InferenceGrant, LockstepLatencyParams, LockstepParams, latency_frames
from dextacwam_ros.core.observation import ObservationIncomplete
from dextacwam_ros.nodes.common import CHUNK_QOS, SENSOR_QOS, STATE_QOS, STEADY, StackNode, stamp_ns
from dextacwam_ros.nodes.runner import run_node
from dextacwam_ros.policy.chunk_policy import PolicyOutput, load_task  # noqa: F401 - load_task: public here too
from dextacwam_ros.policy.prediction import PredictedFrame
from dextacwam_ros.policy.server import InferenceServer, LatentShapeError


class InferenceNode(StackNode):
    def __init__(self) -> None:
        super().__init__("inference_node")
        lay = self.layout
        cfg = self.declare_configs()
        self.server = InferenceServer(lay, cfg, self.latency, self.set_health, self.now_ns)
        self.ls = cfg[LockstepParams]
        self.lgrant = (InferenceGrant(latency_frames(cfg[LockstepLatencyParams].lockstep_latency_s, lay.period_ns), lay.period_ns)
                       if self.ls.lockstep else None)
        self._ls_lock = threading.Lock()
        self.tactile_granted: int | None = None  # lock-step: tactile_node's newest grant
        self._ls_since = time.monotonic()  # lock-step: wall time of the last grant, or of the last request
        self._stop = threading.Event()
        self.pub_arms = self.create_publisher(MultiDOFJointTrajectory, lay.topic("chunk_arms"), CHUNK_QOS)
        self.pub_hands = self.create_publisher(JointTrajectory, lay.topic("chunk_hands"), CHUNK_QOS)
        self.pub_forces = self.create_publisher(Float32MultiArray, lay.topic("chunk_forces"), CHUNK_QOS)
        self.pub_request = self.create_publisher(Header, lay.topic("tactile_latent_request"), 10)
        self.pub_predicted: dict[str, Any] = {}  # predicted fingertip images: one publisher per tactile view
        for v in self.server.obs_params.cameras:
            self.create_subscription(Image, lay.topic("vision", view=v), lambda m, v=v: self._on_vision(v, m), SENSOR_QOS)
        self.create_subscription(Image, lay.topic("tactile_latent"), self._on_latents, SENSOR_QOS)
        for h in lay.hands:
            self.create_subscription(PoseStamped, lay.topic("ee_pose", hand=h), lambda m, h=h: self._on_pose(h, m), STATE_QOS)
        self.create_subscription(JointState, lay.topic("joint_states"), self._on_joints, STATE_QOS)
        if self.lgrant is None:
            self.create_timer(0.01, self._tick)
        else:
            self.pub_grant = self.lockstep_publisher()
            self.lockstep_subscription(self._on_grant)
            self.create_timer(0.005, self._tick, clock=STEADY)
        self._worker = threading.Thread(target=self._work, name="inference", daemon=False)
        self._worker.start()

    @property
    def ready(self) -> bool:
        return self.server.ready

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
        self._verdict(self.server.inputs.push_frame(view, stamp_ns(msg.header.stamp), rgb), view)

    def _on_latents(self, msg: Image) -> None:
        recv = self.now_ns()
        if not self.ready or not self.stamp_ok(msg.header.stamp, self.layout.topic("tactile_latent"), "tactile_latent",
                                               "input/tactile_latent"):
            return
        refused = self.server.refuse_latents()  # vision-only: a tactile input is refused, never used or dropped unseen
        if refused is not None:
            return self._bad("tactile_latent", refused, "rejected_no_tactile_views")
        try:
            z = ma.image_to_hand_latents(msg, len(self.layout.hands), int(self.server.policy.cfg.t_lat), "tactile_latent")
            self.server.check_latents(z)
        except (ma.MsgAdapterError, LatentShapeError) as exc:
            return self._bad("tactile_latent", exc)
        self.server.push_latents(stamp_ns(msg.header.stamp), z, recv)

    def _on_joints(self, msg: JointState) -> None:
        if not self.stamp_ok(msg.header.stamp, self.layout.topic("joint_states"), "joint_states", "input/joint_states"):
            return
        t = stamp_ns(msg.header.stamp)
        try:
            q = ma.joint_state_to_vector(msg, self.layout.all_joint_names)
        except ma.MsgAdapterError as exc:
            return self._bad("joint_states", exc)
        self.latency.record("joint_state_lag_ms", (self.now_ns() - t) / 1e6)
        self._verdict(self.server.inputs.push_joints(t, q), "joint_states")

    def _on_pose(self, hand: str, msg: PoseStamped) -> None:
        if not self.stamp_ok(msg.header.stamp, self.layout.topic("ee_pose", hand=hand), f"ee_pose_{hand}", f"input/ee_pose_{hand}"):
            return
        try:
            T = ma.pose_to_matrix(msg)
        except (ma.MsgAdapterError, se3.PoseError) as exc:
            return self._bad(f"ee_pose_{hand}", exc)
        v = self.server.inputs.push_pose(hand, stamp_ns(msg.header.stamp), T)
        if v != "ok":
            self.latency.count(f"ee_pose_{hand}.{v}")

    # -- scheduling and publishing --------------------------------------------------------------
    def _tick(self) -> None:
        """10 ms timer: ask the compressor for latents when the server says so."""
        now = self.now_ns()
        if self.lgrant is not None:
            return self._tick_lockstep(now)
        self._decide(now)

    def _decide(self, now: int) -> None:
        if self.server.tick(now):
            req = Header()
            req.stamp.sec, req.stamp.nanosec = divmod(now, 1_000_000_000)
            self.pub_request.publish(req)

    def _on_grant(self, node: str, t_ns: int, _chunks: int | None) -> None:
        if node == "tactile_node":
            with self._ls_lock:
                self.tactile_granted = t_ns if self.tactile_granted is None else max(self.tactile_granted, t_ns)

    def _tick_lockstep(self, now: int) -> None:
        """Lock-step: decide at `now` once its inputs are here, then grant what the decision allows."""
        assert self.lgrant is not None
        if now == 0 or not self.server.ready:
            self._ls_since = time.monotonic()  # the stall clock starts with the model ready and the clock running
            return
        stalled = time.monotonic() - self._ls_since > self.ls.lockstep_stall_s
        with self._ls_lock:
            tactile_until = self.tactile_granted
        if not self.lgrant.decide_at(now, self.server.inputs.inputs_until(), tactile_until, self.server.has_tactile):
            if not stalled:
                return
            self.lockstep_stall(self.ls.lockstep_stall_s, f"the inputs of {now / 1e9:.3f} s")
        if stalled and self.server.gate.abandon():  # simulated time stands still: the latent timeout cannot pass
            self.lockstep_stall(self.ls.lockstep_stall_s, "the tactile latents of the request")
            self.server.refuse(ObservationIncomplete("tactile_latent", "STALE", "lock-step: no latents"))
        in_flight = self.server.gate.in_flight()
        self._decide(now)
        if self.server.gate.in_flight() != in_flight:
            self._ls_since = time.monotonic()  # a new request: the stall clock starts again
        g = self.lgrant.grant(now, self.server.gate.in_flight(), assembled=self.server.gate.pending() is None)
        if g is not None:
            self.publish_grant(self.pub_grant, g, self.lgrant.chunks)
            self._ls_since = time.monotonic()

    def _work(self) -> None:
        log = self.get_logger()
        if self.server.load(self._stop, log.info, log.error, self._publish_predicted):
            for v in [] if self.server.prediction is None else self.server.prediction.views:
                self.pub_predicted[v.name] = self.create_publisher(Image, v.topic(self.layout), SENSOR_QOS)
            self.server.serve(self._stop, self._publish_chunk)

    def _publish_chunk(self, out: PolicyOutput) -> None:
        c, lay = out.chunk, self.layout
        arms, hands = ma.chunk_to_msgs(c.t0_ns, c.rel_T, c.hand_targets, lay, frame_id=lay.base_frame)
        self.pub_arms.publish(arms)
        self.pub_hands.publish(hands)
        self.pub_forces.publish(ma.float_array_to_msg(c.forces.astype(np.float32), ["step", "finger", "wrench"]))
        if self.lgrant is not None:
            self.lgrant.chunks += 1  # announced in the next grant, after the chunk is written

    def _publish_predicted(self, frames: list[PredictedFrame]) -> None:
        """From the prediction thread: mono8 Images, one topic per tactile view."""
        for f in frames:
            self.pub_predicted[f.view.name].publish(ma.array_to_image(f.image, "mono8", f.stamp_ns, frame_id=f.view.frame_id))

    def extra_latency_values(self) -> dict[str, Any]:
        return self.server.latency_values()

    def on_shutdown(self) -> None:
        self._stop.set()
        self.server.wake.set()
        self._worker.join(timeout=1.0)  # runner leaves anyway if it is inside a long model call
        self.server.close()


def main(args: list[str] | None = None) -> int:
    return run_node(InferenceNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
