"""inference_node: the world-model/action server — asynchronous 54-step chunk inference.

Buffers the ingested camera frames, the compressed tactile latents, joint states and measured EE
poses; when the scheduler says so (early enough, from its own measured latency, that the new
chunk lands before the current one runs out) it asks the compressor for fresh tactile latents,
assembles the observation at their stamp, runs the chunk predictor (one world-model pass + cached
action denoising) and publishes the chunk: relative EE poses (MultiDOFJointTrajectory), hand
targets (JointTrajectory) and predicted fingertip forces (Float32MultiArray), all stamped with
the observation time.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float32MultiArray, Header
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

import msg_adapters as ma
from dextacwam_ros.core import se3
from dextacwam_ros.core.chunk import chunk_from_action
from dextacwam_ros.core.errors import ChunkRejected, PoseUnavailable
from dextacwam_ros.core.memory import MemoryWindow
from dextacwam_ros.core.norm_table import load_norm_table
from dextacwam_ros.core.observation import (
    ObservationIncomplete, check_fresh, match_within, newest_pair, require_finite)
from dextacwam_ros.core.pose_history import PoseHistory
from dextacwam_ros.core.preprocess import state_token_row, state_vector
from dextacwam_ros.core.scheduler import InferenceScheduler, SchedulerParams
from dextacwam_ros.core.sync import StampBuffer
from dextacwam_ros.layout import params_dir, resolve_package_file
from dextacwam_ros.nodes.common import CHUNK_QOS, SENSOR_QOS, STATE_QOS, StackNode, stamp_ns
from dextacwam_ros.nodes.runner import run_node


class InferenceNode(StackNode):
    def __init__(self) -> None:
        super().__init__("inference_node")
        lay = self.layout
        p = self.declare
        self.seed = p("seed", 42, "noise seed of the chunk predictor (fixed: same input -> same chunk)")
        self.num_steps = p("num_steps", 10, "action denoising steps (Euler flow matching)")
        self.noise_scale = p("noise_scale", 1.0, "initial action noise scale: 1 samples the flow, 0 a deterministic chunk")
        self.declare_model_params()
        self.cameras = list(p("cameras", list(lay.cameras), "camera views the model uses, in model order"))
        self.task_id = p("task_id", 0, "task index for the task embedding")
        self.task_embedding = p("task_embedding", "", "safetensors file with a precomputed text embedding 'text' "
                                "[L, caption_channels] (configs with dit.task_source: text, e.g. paper); overrides task_id")
        self.mode = p("mode", "async", "'async' (start early, from measured latency) or 'synchronous' (infer, then play the whole chunk: the authors' client)")
        self.sync_tol_s = p("sync_tol_s", 0.034, "max |camera - tactile| stamp difference (one tactile frame period)")
        self.max_obs_age_s = p("max_obs_age_s", 0.8, "observations older than this are refused (STALE)")
        self.pose_max_gap_s = p("pose_max_gap_s", 0.1, "max gap between EE pose samples to interpolate over")
        self.latent_timeout_s = p("latent_timeout_s", 1.0, "a latent request unanswered this long is retried")
        self.input_wait_s = p("input_wait_s", 0.15, "wait this long for camera/joint/pose data up to t_obs still in flight")
        self.warmup_runs = p("warmup_runs", 2, "predictions run at start-up before reporting ready")
        self.action_clip = p("action_clip", 1.5, "clip normalised actions to +-this before denormalising "
                             "(1 = the training data's 1st..99th percentile; 0: off); clipped values are counted")
        sched = SchedulerParams.from_dict({
            k: p(f"scheduler.{k}", v, d) for k, v, d in (
                ("margin_steps", 4, "new chunk must land this many steps before the current one ends"),
                ("safety_factor", 1.25, "latency estimate = p95 of measured latencies x this"),
                ("cold_start_latency_s", 1.0, "latency estimate before anything was measured"),
                ("min_replan_period_s", 0.3, "never start inferences closer together than this"),
            )})
        if self.mode not in ("async", "synchronous"):
            raise ValueError(f"inference_node: mode must be 'async' or 'synchronous', got {self.mode!r}")
        self.scheduler = InferenceScheduler(lay, sched)
        tol = int(self.sync_tol_s * 1e9)
        self.tol_ns = tol
        self.cam_buf = {v: StampBuffer[np.ndarray](90) for v in self.cameras}
        self.latent_buf = {h: StampBuffer[tuple[np.ndarray, int]](8) for h in lay.hands}
        self.latent_compute_ms: dict[tuple[str, int], float] = {}
        self.joint_buf = StampBuffer[np.ndarray](120)
        self.poses = {h: PoseHistory() for h in lay.hands}
        self.memory = MemoryWindow(slots=4, commit_period_ns=lay.chunk_len * lay.period_ns)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._request_sent_ns: int | None = None
        self._request_latent_after_ns = 0
        self.current_chunk_t0: int | None = None
        self.current_chunk_pub_ns: int | None = None
        self.chunk_id = 0
        self.ready = False
        self._busy = False
        self.refusals: dict[str, int] = {}

        self.pub_arms = self.create_publisher(MultiDOFJointTrajectory, lay.topic("chunk_arms"), CHUNK_QOS)
        self.pub_hands = self.create_publisher(JointTrajectory, lay.topic("chunk_hands"), CHUNK_QOS)
        self.pub_forces = self.create_publisher(Float32MultiArray, lay.topic("chunk_forces"), CHUNK_QOS)
        self.pub_request = self.create_publisher(Header, lay.topic("tactile_latent_request"), 10)
        for v in self.cameras:
            self.create_subscription(Image, lay.topic("vision", view=v), lambda m, v=v: self._on_vision(v, m), SENSOR_QOS)
        for h in lay.hands:
            self.create_subscription(Image, lay.topic("tactile_latent", hand=h), lambda m, h=h: self._on_latent(h, m), SENSOR_QOS)
            self.create_subscription(DiagnosticArray, lay.topic("tactile_latent_timing", hand=h),
                                     lambda m, h=h: self._on_latent_timing(h, m), 10)
            self.create_subscription(PoseStamped, lay.topic("ee_pose", hand=h), lambda m, h=h: self._on_pose(h, m), STATE_QOS)
        self.create_subscription(JointState, lay.topic("joint_states"), self._on_joints, STATE_QOS)
        self.set_health("model", ma.WARN, "loading")
        self.create_timer(0.01, self._tick)
        self._worker = threading.Thread(target=self._work, name="inference", daemon=False)
        self._worker.start()

    # -- model ----------------------------------------------------------------------------------
    def _load_model(self) -> None:
        from dextacwam_ros.model import ChunkPredictor, NormStats

        self.model, stats, source = self.load_model()
        self.cfg = self.model.cfg
        self.predictor = ChunkPredictor(self.model, num_steps=int(self.num_steps), seed=int(self.seed),
                                        noise_scale=float(self.noise_scale))
        if stats is not None:
            self.stats = stats
            stats_src = "checkpoint"
        else:
            t = load_norm_table(self.norm_stats or params_dir() / "norm_stats_default.yaml", self.layout)
            self.stats = NormStats(t.state_q01, t.state_q99, t.action_q01, t.action_q99)
            stats_src = str(self.norm_stats or "norm_stats_default.yaml")
        self.task = load_task(self.task_embedding, int(self.task_id))
        self.source = f"{source}; normalisation stats from {stats_src}"
        self.get_logger().info(f"model: {self.source}")

    def _warm_up(self) -> None:
        import torch

        from dextacwam_ros.model import Observation

        h, w = self.layout.image_hw
        frames = torch.zeros(len(self.cameras), h, w, 3, dtype=torch.uint8)
        for _ in range(max(1, int(self.warmup_runs))):
            if self._stop.is_set():
                return
            t0 = time.perf_counter()
            z = self.model.encode_visual(frames)
            mem = z.repeat(1, 1, 4, 1, 1)
            c, t_lat, (lh, lw) = self.cfg.latent_channels, self.cfg.t_lat, self.cfg.latent_hw
            tac = torch.zeros(len(self.layout.hands), c, t_lat, lh, lw)
            obs = Observation(visual=mem, tactile=tac, state=torch.zeros(self.layout.action.width), task=self.task)
            self.predictor.predict(obs)
            self.scheduler.record_latency((time.perf_counter() - t0) * 1e3)  # seeds the estimate
        self.latency.record("warmup_chunk_ms", (time.perf_counter() - t0) * 1e3)

    # -- subscriptions --------------------------------------------------------------------------
    def _push(self, buf: StampBuffer[Any], t_ns: int, item: Any, stream: str) -> None:
        """Buffer by stamp; duplicates / out-of-order are refused and counted, a restart resets."""
        v = buf.push(t_ns, item)
        if v == "restart":
            self.latency.count(f"{stream}.source_restarts")
        elif v != "ok":
            self.latency.count(f"{stream}.rejected_{v}")

    def _on_vision(self, view: str, msg: Image) -> None:
        t = stamp_ns(msg.header.stamp)
        try:
            rgb = ma.image_to_array(msg)
            if rgb.shape != (*self.layout.image_hw, 3) or msg.encoding != "rgb8":
                raise ma.ImageFormatError(f"{view}: expected rgb8 {self.layout.image_hw}, got {msg.encoding} {rgb.shape}")
        except ma.ImageFormatError as exc:
            self.latency.count(f"{view}.rejected_bad_image")
            self.set_health(f"input/{view}", ma.ERROR, str(exc), sticky=True)
            return
        with self._lock:
            self._push(self.cam_buf[view], t, rgb, view)

    def _on_latent(self, hand: str, msg: Image) -> None:
        t = stamp_ns(msg.header.stamp)
        recv = self.now_ns()
        if not self.ready:
            return
        try:
            z = ma.image_to_latent(msg, int(self.cfg.t_lat))
            require_finite(f"tactile_latent/{hand}", z)
        except (ma.MsgAdapterError, ObservationIncomplete) as exc:
            self.latency.count(f"latent_{hand}.rejected")
            self.set_health(f"input/latent_{hand}", ma.ERROR, str(exc), sticky=True)
            return
        with self._lock:
            self._push(self.latent_buf[hand], t, (z, recv), f"latent_{hand}")
        self._wake.set()

    def _on_latent_timing(self, hand: str, msg: DiagnosticArray) -> None:
        for st in msg.status:
            vals = {kv.key: kv.value for kv in st.values}
            if "compute_ms" in vals:
                with self._lock:
                    self.latent_compute_ms[(hand, stamp_ns(msg.header.stamp))] = float(vals["compute_ms"])
                    if len(self.latent_compute_ms) > 64:
                        self.latent_compute_ms.pop(next(iter(self.latent_compute_ms)))

    def _on_joints(self, msg: JointState) -> None:
        t = stamp_ns(msg.header.stamp)
        try:
            q = ma.joint_state_to_vector(msg, self.layout.all_joint_names)
        except ma.MsgAdapterError as exc:
            self.latency.count("joint_states.rejected")
            self.set_health("input/joint_states", ma.ERROR, str(exc), sticky=True)
            return
        self.latency.record("joint_state_lag_ms", (self.now_ns() - t) / 1e6)
        with self._lock:
            self._push(self.joint_buf, t, q, "joint_states")

    def _on_pose(self, hand: str, msg: PoseStamped) -> None:
        try:
            T = ma.pose_to_matrix(msg)
        except (ma.MsgAdapterError, se3.PoseError) as exc:
            self.latency.count(f"ee_pose_{hand}.rejected")
            self.set_health(f"input/ee_pose_{hand}", ma.ERROR, str(exc), sticky=True)
            return
        with self._lock:
            verdict = self.poses[hand].add(stamp_ns(msg.header.stamp), T)
        if verdict != "ok":
            self.latency.count(f"ee_pose_{hand}.{verdict}")

    # -- scheduling -----------------------------------------------------------------------------
    def _tick(self) -> None:
        """10 ms timer: decide whether to ask the compressor for latents for a new inference."""
        if not self.ready:
            return
        now = self.now_ns()
        with self._lock:
            pending = self._request_sent_ns
        if self._busy:
            return  # one inference at a time; the next request is decided when it is done
        if pending is not None:
            if now - pending > self.latent_timeout_s * 1e9:
                self.latency.count("latent_request_timeouts")
                self._refuse(ObservationIncomplete("tactile_latent", "STALE",
                                                   f"no latents {self.latent_timeout_s:.1f} s after the request"))
                with self._lock:
                    self._request_sent_ns = None
            return
        if self.mode == "synchronous":
            # authors' client: infer, then play the whole chunk, then infer again
            end = None if self.current_chunk_pub_ns is None else self.current_chunk_pub_ns + self.layout.chunk_len * self.layout.period_ns
            due = end is None or now >= end
        else:
            due = self.scheduler.should_start(now, self.current_chunk_t0, busy=self._busy)
        if due:
            with self._lock:
                self._request_sent_ns = now
                self._request_latent_after_ns = now - int(self.max_obs_age_s * 1e9)
            req = Header()
            req.stamp.sec, req.stamp.nanosec = divmod(now, 1_000_000_000)
            self.pub_request.publish(req)

    # -- worker ---------------------------------------------------------------------------------
    def _work(self) -> None:
        try:
            self._load_model()
            self._warm_up()
            if self._stop.is_set():
                return
        except Exception as exc:  # noqa: BLE001 - reported, node stays up and says why
            self.set_health("model", ma.ERROR, f"failed to load: {exc}")
            self.get_logger().error(f"model load failed: {exc!r}")
            return
        self.ready = True
        self.set_health("model", ma.OK, f"ready: {self.source}")
        while not self._stop.is_set():
            self._wake.wait(0.1 if self._request_sent_ns is None else 0.01)
            self._wake.clear()
            with self._lock:
                pending = self._request_sent_ns
            if pending is None:
                continue
            try:
                inputs = self._assemble(pending)
            except ObservationIncomplete as exc:
                if exc.reason == "WAITING":
                    continue
                self._refuse(exc)
                with self._lock:
                    self._request_sent_ns = None
                continue
            with self._lock:
                self._request_sent_ns = None
            self._busy = True
            try:
                self._infer(pending, *inputs)
            finally:
                self._busy = False

    def _assemble(self, request_ns: int) -> tuple[Any, ...]:
        """Newest observation answering the request, or WAITING until both latents arrived."""
        lay = self.layout
        with self._lock:
            t_obs, latents = newest_pair([self.latent_buf[h] for h in lay.hands], list(lay.hands), self.tol_ns)
            if min(m.item[1] for m in latents) < request_ns:
                # the freshest pair was received before this request: wait for the answer
                raise ObservationIncomplete("tactile_latent", "WAITING", "")
            now = self.now_ns()
            check_fresh(t_obs, now, int(self.max_obs_age_s * 1e9))
            # Data stamped up to t_obs may still be in flight (or queued behind this process's
            # callbacks): wait for it up to input_wait_s after the latents arrived, then refuse.
            in_flight = now - max(m.item[1] for m in latents) < self.input_wait_s * 1e9

            def need(buf: StampBuffer[Any], stream: str) -> Any:
                try:
                    return match_within(buf, t_obs, self.tol_ns, stream).item
                except ObservationIncomplete:
                    latest = buf.latest()
                    if in_flight and (latest is None or latest[0] < t_obs):
                        raise ObservationIncomplete(stream, "WAITING", "") from None
                    raise

            frames = [need(self.cam_buf[v], f"camera/{v}") for v in self.cameras]
            q = need(self.joint_buf, "joint_states")
            gap = int(self.pose_max_gap_s * 1e9)
            T = {}
            for h in lay.hands:
                try:
                    T[h] = self.poses[h].at(t_obs, gap, edge_tol_ns=self.tol_ns)
                except PoseUnavailable as exc:
                    if in_flight and exc.reason == "OUTSIDE_RANGE" and "after" in exc.detail:
                        raise ObservationIncomplete("ee_pose", "WAITING", "") from None
                    raise ObservationIncomplete(f"ee_pose/{h}", "UNAVAILABLE", str(exc)) from exc
            compute = sum(self.latent_compute_ms.get((h, m.t_ns), 0.0) for h, m in zip(lay.hands, latents))
            recv = max(m.item[1] for m in latents)
        return t_obs, [m.item[0] for m in latents], frames, q, T, compute, recv

    def _infer(self, request_ns: int, t_obs: int, latents: list[np.ndarray], frames: list[np.ndarray],
               q: np.ndarray, T: dict[str, np.ndarray], latent_compute_ms: float, latent_recv_ns: int) -> None:
        import torch

        from dextacwam_ros.model import Observation

        lay = self.layout
        t_start = time.perf_counter()
        groups = {g: q[sl] for g, sl in self._joint_groups().items()}
        s_raw = state_vector(groups, T[lay.hands[0]], T[lay.hands[1]], lay)
        s = self.stats.normalize_action(state_token_row(s_raw, lay))  # the action expert's state token
        with torch.inference_mode():
            z_now = self.model.encode_visual(torch.from_numpy(np.stack(frames)))  # [V, C, 1, h, w]
            mem = self.memory.update(t_obs, z_now)
            visual = torch.cat(list(mem), dim=2)
            tactile = torch.from_numpy(np.stack(latents)).float()
            t_enc = time.perf_counter()
            obs = Observation(visual=visual, tactile=tactile, state=torch.from_numpy(s).float(), task=self.task)
            res = self.predictor.predict(obs)
        compute_ms = (time.perf_counter() - t_start) * 1e3
        a = res.actions
        if self.action_clip > 0:
            n_clip = int(np.count_nonzero(np.abs(a) > self.action_clip))
            if n_clip:
                self.latency.count("action_values_clipped", n_clip)
                a = np.clip(a, -self.action_clip, self.action_clip)
        raw = self.stats.denormalize_action(a)
        now = self.now_ns()
        self.chunk_id += 1
        try:
            chunk = chunk_from_action(raw, lay, t_obs, self.chunk_id, now)
        except ChunkRejected as exc:
            self._refuse(ObservationIncomplete("model_output", exc.reason, exc.detail))
            return
        arms, hands = ma.chunk_to_msgs(t_obs, chunk.rel_T, chunk.hand_targets, lay, frame_id=lay.base_frame)
        forces = ma.float_array_to_msg(chunk.forces.astype(np.float32), ["step", "finger", "wrench"])
        self.pub_arms.publish(arms)
        self.pub_hands.publish(hands)
        self.pub_forces.publish(forces)
        pub_ns = self.now_ns()
        self.current_chunk_t0 = t_obs
        self.current_chunk_pub_ns = pub_ns
        obs_to_chunk = (pub_ns - t_obs) / 1e6
        tactile_pipeline = (latent_recv_ns - t_obs) / 1e6
        self.scheduler.record_latency((pub_ns - request_ns) / 1e6)
        self.latency.record("obs_to_chunk_ms", obs_to_chunk)
        self.latency.record("request_to_chunk_ms", (pub_ns - request_ns) / 1e6)
        self.latency.record("model_compute_ms", compute_ms + latent_compute_ms)
        self.latency.record("inference_compute_ms", compute_ms)
        self.latency.record("visual_encode_ms", (t_enc - t_start) * 1e3)
        self.latency.record("world_model_ms", res.timings_ms.get("world_model", float("nan")))
        self.latency.record("action_steps_ms", res.timings_ms.get("action_steps", float("nan")))
        self.latency.record("tactile_to_latent_ms", tactile_pipeline)
        self.latency.record("obs_to_chunk_non_model_ms", obs_to_chunk - compute_ms - latent_compute_ms)
        # where the non-model part goes: before the latents arrive (tactile ingest, waiting for the
        # capture, transport) and after (worker wake-up, assembly, conversion, publishing)
        self.latency.record("non_model_before_latents_ms", tactile_pipeline - latent_compute_ms)
        self.latency.record("non_model_after_latents_ms", (pub_ns - latent_recv_ns) / 1e6 - compute_ms)
        self.latency.count("chunks_published")
        self.set_health("inference", ma.OK, f"chunk {self.chunk_id}: obs->chunk {obs_to_chunk:.0f} ms")

    def _joint_groups(self) -> dict[str, slice]:
        lay = self.layout
        out, start = {}, 0
        for g in ("left_arm", "right_arm", "left_hand", "right_hand"):
            n = len(lay.joints[g])
            out[g] = slice(start, start + n)
            start += n
        return out

    def _refuse(self, exc: ObservationIncomplete) -> None:
        key = f"{exc.stream}.{exc.reason}"
        self.refusals[key] = self.refusals.get(key, 0) + 1
        self.latency.count(f"refused.{key}")
        self.set_health("inference", ma.STALE, f"observation refused: {exc}")

    def extra_latency_values(self) -> dict[str, Any]:
        return {"ready": self.ready, "mode": self.mode, "chunks": self.chunk_id,
                "latency_estimate_ms": f"{self.scheduler.latency_estimate_ns() / 1e6:.1f}"}

    def on_shutdown(self) -> None:
        self._stop.set()
        self._wake.set()
        self._worker.join(timeout=1.0)  # runner leaves anyway if it is inside a long model call


def load_task(path: str, task_id: int) -> Any:
    """The task conditioning: a task id, or the precomputed text embedding in a safetensors file (key 'text')."""
    if not path:
        return task_id
    from safetensors.torch import load_file

    from dextacwam_ros.model.checkpoint import refuse_non_safetensors

    refuse_non_safetensors(resolve_package_file(path))
    t = load_file(str(resolve_package_file(path)))
    if "text" not in t:
        raise ValueError(f"task_embedding {path}: no tensor 'text' (have {sorted(t)})")
    return t["text"].float()


def main(args: list[str] | None = None) -> int:
    return run_node(InferenceNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
