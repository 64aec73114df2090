"""Predicted fingertip images: the world model's rollout of a chunk's observation, decoded (ROS-free).

Off by default (`publish_predicted_tactile`). When on, the inference node loads the VAE decoder too and
hands every published chunk's model Observation to a `PredictionWorker`, after the chunk is out. The
worker's own thread (normal scheduling, below every real-time thread of the stack) rolls the world
model out from that observation (eval.rollout.rollout_world_model: multi-step denoising of the future
video and tactile latents, from the chunk predictor's seed, so it starts from the noise the chunk's
world-model pass saw), decodes the tactile future latents with the VAE (eval.rollout.decode_tactile,
gray uint8 at the model's image size) and hands the frames to the node to publish. One rollout at a
time: a chunk offered while one runs replaces any chunk still waiting (counted as
`predicted_tactile.dropped_busy`), so the worker never falls behind; `predicted_tactile_every` keeps
only every Nth chunk.

Views and times: one image stream per tactile view of the model, in model order. A compressed model
(tactile_mode "compressed") has one latent per hand, a fusion of its five fingers: its decoded image is
a visualisation of the hand's predicted contact, not any one finger's image (topic `predicted_tactile`,
frame_id `<hand>_hand`). An uncompressed model has one view per fingertip (topic `predicted_fingertip`,
frame_id `<hand>_<finger>`). A vision-only model has none, and nothing is published. The T_fut future
latents decode to the video chunk's frames (9), the future frames of the training window: frame i
(0-based) is the prediction for t_obs + (i + 1) * chunk_len / video_chunk_frames control periods (every
6th step of the 54-step chunk), and that is its stamp.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from dextacwam_ros.core.params import param
from dextacwam_ros.layout import Layout
from msg_adapters.diagnostics import ERROR, OK, WARN


@dataclass
class PredictionParams:
    """inference_node: predicted fingertip images (world-model rollout + VAE decode of each chunk's observation)."""

    publish_predicted_tactile: bool = param(False, "publish the world model's predicted fingertip images of each chunk "
                                            "(rollout + VAE decode on a worker thread after the chunk is published; "
                                            "loads the VAE decoder)")
    predicted_tactile_every: int = param(1, "roll out every Nth published chunk (1: every chunk the worker is free for)")
    predicted_tactile_steps: int = param(0, "denoising steps of the rollout (0: the model config's inference.num_steps)")

    def check(self) -> None:
        from dextacwam_ros.core.errors import ParamError

        if self.predicted_tactile_every < 1 or self.predicted_tactile_steps < 0:
            raise ParamError(f"PredictionParams: need predicted_tactile_every >= 1, predicted_tactile_steps >= 0; got {self}")


@dataclass(frozen=True)
class PredictedView:
    """One tactile view of the model and where its predicted images go."""

    name: str          # key of the view: "<hand>" or "<hand>/<finger>"
    topic_key: str     # layout topic key
    fmt: dict[str, str]
    frame_id: str

    def topic(self, layout: Layout) -> str:
        return layout.topic(self.topic_key, **self.fmt)


@dataclass
class PredictedFrame:
    view: PredictedView
    stamp_ns: int
    image: np.ndarray  # [H, W] uint8 (mono8)


def predicted_views(cfg: Any, layout: Layout) -> list[PredictedView]:
    """The model's tactile views in model order (hands in layout order; fingers within a hand)."""
    if cfg.tactile_mode == "compressed":
        return [PredictedView(h, "predicted_tactile", {"hand": h}, f"{h}_hand") for h in layout.hands]
    if cfg.tactile_mode == "uncompressed":
        return [PredictedView(f"{h}/{f}", "predicted_fingertip", {"hand": h, "finger": f}, f"{h}_{f}")
                for h in layout.hands for f in layout.fingers]
    return []


def frame_offsets_ns(layout: Layout, cfg: Any, n_frames: int) -> list[int]:
    """Offsets from t_obs of the n decoded future frames: (i + 1) * (chunk_len / video_chunk_frames) periods."""
    if n_frames != cfg.video_chunk_frames or layout.chunk_len % n_frames:
        raise ValueError(f"decoded {n_frames} future frames; the model's video chunk has {cfg.video_chunk_frames} "
                         f"over a {layout.chunk_len}-step chunk")
    stride = layout.chunk_len // n_frames
    return [(i + 1) * stride * layout.period_ns for i in range(n_frames)]


def predict_tactile(model: Any, model_obs: Any, num_steps: int, seed: int,
                    cancel: Callable[[], bool] | None = None) -> tuple[np.ndarray, dict[str, float]]:
    """Rollout + decode: gray uint8 [V_t, frames, H, W] of the tactile future, and its timings (ms). `cancel`: see
    eval.rollout.rollout_world_model (RolloutCancelled)."""
    import torch

    from dextacwam_ros.eval.rollout import decode_tactile, rollout_world_model

    cfg = model.cfg
    t0 = time.perf_counter()
    o = model_obs.validated(cfg)
    with torch.inference_mode():
        clean = model.observation_latents(o.visual.to(model.device, model.dtype)[None],
                                          o.tactile.to(model.device, model.dtype)[None])
        fut = rollout_world_model(model, clean, task=o.task, num_steps=num_steps or None, seed=seed, cancel=cancel)[0]
        t1 = time.perf_counter()
        gray = decode_tactile(model, fut[cfg.num_visual_views:])
    t2 = time.perf_counter()
    return gray, {"rollout": (t1 - t0) * 1e3, "decode": (t2 - t1) * 1e3}


def predicted_frames(views: list[PredictedView], gray: np.ndarray, t_obs_ns: int, offsets_ns: list[int]) -> list[PredictedFrame]:
    """One frame per view and future time, in time order then view order."""
    if gray.shape[:2] != (len(views), len(offsets_ns)):
        raise ValueError(f"decoded {list(gray.shape)}: expected [{len(views)} views, {len(offsets_ns)} frames, H, W]")
    return [PredictedFrame(v, int(t_obs_ns) + off, gray[vi, fi]) for fi, off in enumerate(offsets_ns)
            for vi, v in enumerate(views)]


class PredictionWorker:
    """offer(policy output) after each published chunk; a thread rolls out, decodes and calls publish(frames)."""

    def __init__(self, layout: Layout, policy: Any, params: PredictionParams, latency: Any,
                 set_health: Callable[..., None], publish: Callable[[list[PredictedFrame]], None]) -> None:
        self.layout, self.policy, self.p = layout, policy, params
        self.latency, self.set_health, self.publish = latency, set_health, publish
        self.views = predicted_views(policy.cfg, layout)
        self._cond = threading.Condition()
        self._slot: Any = None   # (chunk id, t_obs, model Observation) waiting for the thread
        self._stop = False
        self.offered = 0
        self.rollouts = 0
        self.published = 0
        self._thread: threading.Thread | None = None
        if not self.views:
            set_health("prediction", WARN, "no tactile views (tactile_mode 'none'): no fingertip images to predict")
            return
        set_health("prediction", OK, f"predicting {len(self.views)} tactile view(s) of every "
                   f"{'' if params.predicted_tactile_every == 1 else f'{params.predicted_tactile_every}th '}chunk")
        self._thread = threading.Thread(target=self._run, name="tactile prediction", daemon=True)
        self._thread.start()

    def offer(self, out: Any) -> bool:
        """Queue the chunk's observation for a rollout (True), unless decimated away or there is nothing to predict."""
        self.offered += 1
        if self._thread is None or out.model_obs is None or (self.offered - 1) % self.p.predicted_tactile_every:
            return False
        with self._cond:
            if self._slot is not None:
                self.latency.count("predicted_tactile.dropped_busy")
            self._slot = (out.chunk.chunk_id, out.chunk.t0_ns, out.model_obs)
            self._cond.notify()
        return True

    def _take(self) -> Any:
        with self._cond:
            while self._slot is None and not self._stop:
                self._cond.wait(0.5)
            job, self._slot = self._slot, None
            return None if self._stop else job

    def _run(self) -> None:
        from dextacwam_ros.core.realtime import set_normal

        why = set_normal()  # below the model worker, the spin threads and ingestion
        if why:
            self.set_health("prediction", WARN, why)
        from dextacwam_ros.eval.rollout import RolloutCancelled

        while (job := self._take()) is not None:
            chunk_id, t_obs, model_obs = job
            try:
                gray, ms = predict_tactile(self.policy.model, model_obs, self.p.predicted_tactile_steps, self.policy.p.seed,
                                           cancel=lambda: self._stop)
                frames = predicted_frames(self.views, gray, t_obs, frame_offsets_ns(self.layout, self.policy.cfg, gray.shape[1]))
                self.publish(frames)
            except RolloutCancelled:
                return  # close(): the node is stopping
            except Exception as exc:  # noqa: BLE001 - counted and reported; chunks are unaffected
                self.latency.count("predicted_tactile.errors")
                self.set_health("prediction", ERROR, f"rollout failed: {type(exc).__name__}: {exc}", sticky=True)
                continue
            self.rollouts += 1
            self.published += len(frames)
            self.latency.count("predicted_tactile.rollouts")
            self.latency.count("predicted_tactile.images_published", len(frames))
            self.latency.record("predicted_tactile_rollout_ms", ms["rollout"])
            self.latency.record("predicted_tactile_decode_ms", ms["decode"])
            self.set_health("prediction", OK, f"chunk {chunk_id}: {len(frames)} predicted images "
                            f"(rollout {ms['rollout']:.0f} ms, decode {ms['decode']:.0f} ms)")

    def values(self) -> dict[str, Any]:
        return {"predicted_tactile.views": len(self.views)}

    def close(self, timeout_s: float = 3.0) -> bool:
        """Stop the thread: a rollout under way ends before its next denoising step (the shipped model's 10-step
        rollout took 9.7 s in the stack here, about 1 s a step; a thread left inside torch at interpreter exit
        aborted the node: "terminate called without an active exception"). True if it ended within timeout_s."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout_s)
            return not self._thread.is_alive()
        return True
