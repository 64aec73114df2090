"""The inference node's logic between its topics (ROS-free): load, warm up, gate, assemble, infer, account.

`InferenceServer` holds the scheduler, the request gate (policy.gate), the observation assembler
(policy.observation) and the chunk policy (policy.chunk_policy). The node feeds it decoded inputs, asks
`tick()` every 10 ms whether to publish a latent request, runs `serve()` on its worker thread and
publishes what `serve()` hands it (the chunk, then the optional predicted fingertip images of
policy.prediction). Counters and stage latencies go to the node's latency sink (`count`, `record`),
component states to its `set_health(component, level, message, sticky=False)`; levels are the
diagnostic_msgs levels (msg_adapters.diagnostics). Everything a chunk is measured by is computed here
(`chunk_latency_values`), so the node only converts messages.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

from dextacwam_ros.core.errors import ChunkRejected
from dextacwam_ros.core.lockstep import LockstepLatencyParams, LockstepParams, latency_frames
from dextacwam_ros.core.observation import ObservationIncomplete
from dextacwam_ros.core.rtc import RTCParams, SwitchParams
from dextacwam_ros.core.scheduler import InferenceScheduler, SchedulerParams
from dextacwam_ros.layout import Layout
from dextacwam_ros.policy.chunk_policy import PolicyOutput, PolicyParams
from dextacwam_ros.policy.gate import GateParams, RequestGate
from dextacwam_ros.policy.loading import ModelSource
from dextacwam_ros.policy.observation import NOT_USED, WAITING, ObservationAssembler, ObservationParams, RawObservation
from dextacwam_ros.policy.prediction import PredictedFrame, PredictionParams, PredictionWorker
from msg_adapters.diagnostics import ERROR, OK, STALE, WARN


class LatencySink(Protocol):
    def count(self, name: str, n: int = 1) -> None: ...

    def record(self, stage: str, value_ms: float) -> None: ...


class LatentShapeError(ValueError):
    """Tactile latents whose shape is not the loaded model's."""


def chunk_latency_values(out: PolicyOutput, obs: RawObservation, request_ns: int, pub_ns: int) -> list[tuple[str, float]]:
    """The stage latencies (ms) of one published chunk, /dextacwam/latency names (docs/architecture.md)."""
    values = [("obs_to_chunk_ms", (pub_ns - obs.t_obs) / 1e6), ("request_to_chunk_ms", (pub_ns - request_ns) / 1e6),
              ("model_compute_ms", out.compute_ms), ("visual_encode_ms", out.timings_ms["visual_encode"]),
              ("world_model_ms", out.timings_ms["world_model"]), ("action_steps_ms", out.timings_ms["action_steps"]),
              # after the latents arrived (vision-only: the observation was assembled) and not model compute:
              # wake-up, assembly, conversion, publishing
              ("non_model_after_latents_ms", (pub_ns - obs.latents_recv_ns) / 1e6 - out.compute_ms)]
    if obs.latents is not None:  # the compressor's share (a vision-only model has none)
        values += [("request_to_latents_ms", (obs.latents_recv_ns - request_ns) / 1e6),
                   ("tactile_to_latent_ms", (obs.latents_recv_ns - obs.t_obs) / 1e6)]
    return values


def rtc_accounting(out: PolicyOutput) -> tuple[list[str], list[tuple[str, float]]]:
    """(counters, values) of how the chunk was guided (switch_policy rtc; none otherwise)."""
    if out.rtc is None:
        return [], []
    counters, values = [f"rtc.{out.rtc.reason}"], []
    if out.rtc.guided:
        values = [("rtc.delay_steps", out.rtc.d), ("rtc.prefix_err_rms", out.rtc.prefix_err_rms)]
        if out.rtc.d_raw > out.rtc.d:
            counters.append("rtc.delay_clipped")
    return counters, values


class InferenceServer:
    """The inference node's state and decisions; `cfg`: the node's declared configs {class: config}."""

    def __init__(self, layout: Layout, cfg: dict[type, Any], latency: LatencySink,
                 set_health: Callable[..., None], now_ns: Callable[[], int]) -> None:
        self.layout = layout
        self.src, self.policy_params, self.obs_params = cfg[ModelSource], cfg[PolicyParams], cfg[ObservationParams]
        self.gate_params = cfg[GateParams]
        self.switch_params, self.rtc_params = cfg[SwitchParams], cfg[RTCParams]  # switch_policy: one key for the stack
        self.prediction_params: PredictionParams = cfg.get(PredictionParams, PredictionParams())
        self.scheduler = InferenceScheduler(layout, cfg[SchedulerParams])
        self.gate = RequestGate(layout, self.scheduler, self.gate_params)
        self.inputs = ObservationAssembler(layout, self.obs_params)
        self.latency, self.set_health, self.now_ns = latency, set_health, now_ns
        # lock-step (core.lockstep): a chunk is published when the simulated clock reads its request time + n - 1
        # frames, never earlier, so that every time the node accounts (the scheduler's latencies, the gate's
        # chunk times) is the same on any machine
        ls, lsl = cfg.get(LockstepParams), cfg.get(LockstepLatencyParams)
        self.lockstep_release_ns = ((latency_frames(lsl.lockstep_latency_s, layout.period_ns) - 1) * layout.period_ns
                                    if ls is not None and ls.lockstep and lsl is not None else None)
        self.lockstep_stall_s = ls.lockstep_stall_s if ls is not None else 0.0
        self.policy: Any = None
        self.prediction: PredictionWorker | None = None
        self.wake = threading.Event()
        self.ready = False
        self.set_health("model", WARN, "loading")

    # -- inputs ---------------------------------------------------------------------------------
    @property
    def has_tactile(self) -> bool:
        return bool(self.policy.has_tactile)

    def refuse_latents(self) -> ObservationIncomplete | None:
        """Why tactile latents are refused before decoding (a vision-only model), else None."""
        if self.has_tactile:
            return None
        return ObservationIncomplete("tactile_latent", NOT_USED, "the model has no tactile views (tactile_mode 'none')")

    def check_latents(self, z: Any) -> Any:
        """Decoded latents [hands, C, T_lat, h, w] of the loaded model's shape, else LatentShapeError."""
        cfg = self.policy.cfg
        if z.shape[1:] != (cfg.latent_channels, cfg.t_lat, *cfg.latent_hw):
            raise LatentShapeError(f"tactile_latent: latents {list(z.shape)}, the model takes "
                                   f"[hands, {cfg.latent_channels}, {cfg.t_lat}, {cfg.latent_hw[0]}, {cfg.latent_hw[1]}]")
        return z

    def push_latents(self, t_ns: int, z: Any, recv_ns: int) -> None:
        self.inputs.push_latents(t_ns, z, recv_ns)
        self.wake.set()

    # -- scheduling -----------------------------------------------------------------------------
    def tick(self, now: int) -> bool:
        """The 10 ms decision: True when a latent request is to be published now."""
        if not self.ready:
            return False
        decision = self.gate.decide(now)
        if decision == "timeout":
            self.latency.count("latent_request_timeouts")
            stream, what = ("tactile_latent", "latents") if self.has_tactile else ("observation", "observation")
            also = self.inputs.stale_cameras(now)
            self.refuse(ObservationIncomplete(stream, "STALE",
                                              f"no {what} {self.gate_params.latent_timeout_s:.1f} s after the request"
                                              + (f"; also {'; '.join(also)}" if also else "")))
        elif decision == "request":
            if not self.has_tactile:  # vision-only: no latents to ask for, the worker takes the cameras now
                self.wake.set()
                return False
            return True
        return False

    def refuse(self, exc: ObservationIncomplete) -> None:
        self.latency.count(f"refused.{exc.stream}.{exc.reason}")
        self.set_health("inference", STALE, f"observation refused: {exc}")

    # -- worker ---------------------------------------------------------------------------------
    def load(self, stop: threading.Event, info: Callable[[str], None], error: Callable[[str], None],
             publish_predicted: Callable[[list[PredictedFrame]], None] | None = None) -> bool:
        """Build/load the model and warm it up; False if that failed (reported: health model ERROR) or stop was set.
        publish_predicted: where the predicted fingertip images go (with publish_predicted_tactile)."""
        from dextacwam_ros.policy.chunk_policy import ChunkPolicy

        pp = self.prediction_params
        try:
            self.policy = ChunkPolicy(self.layout, self.policy_params, self.src, self.obs_params.cameras,
                                      self.switch_params, self.rtc_params, keep_decoder=pp.publish_predicted_tactile)
            info(f"model: {self.policy.source}")
            for ms in self.policy.warm_up(stop):
                # seeds the estimate; in lock-step with the latency every chunk will have, not the machine's
                self.scheduler.record_latency(ms if self.lockstep_release_ns is None else self.lockstep_release_ns / 1e6)
                self.latency.record("warmup_chunk_ms", ms)
            if stop.is_set():
                return False
            self.inputs.tactile = self.policy.has_tactile  # before the first request (ready)
        except Exception as exc:  # noqa: BLE001 - reported, node stays up and says why
            self.set_health("model", ERROR, f"failed to load: {exc}")
            error(f"model load failed: {exc!r}")
            return False
        if pp.publish_predicted_tactile and publish_predicted is not None:
            self.prediction = PredictionWorker(self.layout, self.policy, pp, self.latency, self.set_health, publish_predicted)
        self.ready = True
        self.set_health("model", OK, f"ready: {self.policy.source}")
        return True

    def serve(self, stop: threading.Event, publish: Callable[[PolicyOutput], None]) -> None:
        """Answer requests until stop: assemble the observation, infer, publish(out), account."""
        while not stop.is_set():
            pending = self.gate.pending()
            self.wake.wait(0.1 if pending is None else 0.01)
            self.wake.clear()
            if pending is None:
                continue
            try:
                obs = self.inputs.assemble(pending, self.now_ns())
            except ObservationIncomplete as exc:
                if exc.reason != WAITING:
                    self.gate.refused()
                    self.refuse(exc)
                continue
            self.gate.start()
            try:
                self.infer(pending, obs, publish)
            finally:
                self.gate.finished()

    def infer(self, request_ns: int, obs: RawObservation, publish: Callable[[PolicyOutput], None]) -> None:
        try:
            # RTC's delay d: the same measured obs -> chunk latency quantile the scheduler starts by
            out = self.policy.infer(obs, self.now_ns(), self.scheduler.latency_estimate_ns() / 1e9)
        except ChunkRejected as exc:
            self.refuse(ObservationIncomplete("model_output", exc.reason_code, exc.detail))
            return
        except Exception as exc:  # noqa: BLE001 - counted and reported; the worker keeps serving requests
            self.latency.count("inference_errors")
            self.set_health("inference", ERROR, f"inference failed: {type(exc).__name__}: {exc}", sticky=True)
            return
        if out.n_clipped:
            self.latency.count("action_values_clipped", out.n_clipped)
        if self.lockstep_release_ns is not None:
            self._await_release(request_ns + self.lockstep_release_ns)
        publish(out)
        pub = self.now_ns()
        c = out.chunk
        self.gate.finished(c.t0_ns, pub)
        self.scheduler.record_chunk(c.t0_ns, pub)  # counts chunks_late: the previous chunk had run out
        counters, rtc_values = rtc_accounting(out)
        for name in counters:
            self.latency.count(name)
        values = chunk_latency_values(out, obs, request_ns, pub)
        for name, v in rtc_values + values:
            self.latency.record(name, v)
        self.latency.count("chunks_published")
        self.set_health("inference", OK, f"chunk {c.chunk_id}: obs->chunk {values[0][1]:.0f} ms")
        if self.prediction is not None:  # after the chunk is out: the rollout runs on its own thread
            self.prediction.offer(out)

    def _await_release(self, t_ns: int) -> None:
        """Lock-step: wait until the simulated clock reads t_ns (at most lockstep_stall_s of wall time, counted)."""
        t0 = time.monotonic()
        while self.now_ns() < t_ns:
            if time.monotonic() - t0 > self.lockstep_stall_s:
                self.latency.count("lockstep.stalls")
                self.set_health("lockstep", WARN, f"published a chunk before the clock reached {t_ns / 1e9:.3f} s: "
                                f"waited {self.lockstep_stall_s:g} s", sticky=True)
                return
            time.sleep(0.001)

    def latency_values(self) -> dict[str, Any]:
        """The node's extra /dextacwam/latency values."""
        out = {"ready": self.ready, "mode": self.gate_params.mode, "switch_policy": self.switch_params.switch_policy,
               "chunks": 0 if self.policy is None else self.policy.chunks,
               "chunks_late": self.scheduler.counters["chunks_late"],
               "latency_estimate_ms": f"{self.scheduler.latency_estimate_ns() / 1e6:.1f}"}
        if self.prediction is not None:
            out.update(self.prediction.values())
        return out

    def close(self, timeout_s: float = 3.0) -> None:
        if self.prediction is not None:
            self.prediction.close(timeout_s)
