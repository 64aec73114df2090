"""Predicted fingertip images (policy.prediction) on the real micro model: the views and their topics, the
predicted frames' times, rollout + decode, and the worker that runs it after a chunk."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import torch
import yaml

from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.params import build
from dextacwam_ros.core.timing import LatencyMonitor
from dextacwam_ros.layout import load_layout
from dextacwam_ros.model import load_model_config
from dextacwam_ros.model.checkpoint import NotLoaded
from dextacwam_ros.policy.chunk_policy import ChunkPolicy, PolicyParams
from dextacwam_ros.policy.loading import ModelSource
from dextacwam_ros.policy.observation import RawObservation
from dextacwam_ros.policy.prediction import (
    PredictionParams,
    PredictionWorker,
    frame_offsets_ns,
    predict_tactile,
    predicted_frames,
    predicted_views,
)

pytestmark = pytest.mark.timeout(300)

LAY = load_layout()
MS = 1_000_000


@pytest.fixture(scope="module")
def policy():
    return ChunkPolicy(LAY, PolicyParams(num_steps=2, warmup_runs=0), ModelSource(model_config="micro", checkpoint="none"),
                       ["head"], keep_decoder=True)


def observation(policy, t_obs: int, seed: int = 0) -> RawObservation:
    cfg = policy.cfg
    g = np.random.default_rng(seed)
    z = g.standard_normal((len(LAY.hands), cfg.latent_channels, cfg.t_lat, *cfg.latent_hw)).astype(np.float32)
    frame = g.integers(0, 256, (*LAY.image_hw, 3), dtype=np.uint8)
    return RawObservation(t_obs, z, [frame], np.zeros(len(LAY.all_joint_names)), {h: np.eye(4) for h in LAY.hands}, t_obs)


def test_views_topics_and_frame_times() -> None:
    cfg = load_model_config("micro")
    views = predicted_views(cfg, LAY)
    assert [v.topic(LAY) for v in views] == ["/dextacwam/predicted_tactile/left", "/dextacwam/predicted_tactile/right"]
    assert [v.frame_id for v in views] == ["left_hand", "right_hand"]
    fingers = predicted_views(cfg.replace(tactile_mode="uncompressed"), LAY)
    assert len(fingers) == cfg.num_hands * cfg.fingers_per_hand
    assert fingers[6].topic(LAY) == "/dextacwam/predicted_tactile/right/index" and fingers[6].frame_id == "right_index"
    assert predicted_views(cfg.replace(tactile_mode="none"), LAY) == []
    offsets = frame_offsets_ns(LAY, cfg, cfg.video_chunk_frames)  # every 6th step of the 54-step chunk
    assert offsets == [6 * (i + 1) * LAY.period_ns for i in range(9)]
    with pytest.raises(ValueError, match="decoded 5 future frames"):
        frame_offsets_ns(LAY, cfg, 5)
    gray = np.arange(2 * 9, dtype=np.uint8).reshape(2, 9, 1, 1) * np.ones((1, 1, 4, 4), np.uint8)
    frames = predicted_frames(views, gray, 1000, offsets)
    assert [(f.view.name, f.stamp_ns) for f in frames[:3]] == [("left", 1000 + offsets[0]), ("right", 1000 + offsets[0]),
                                                                ("left", 1000 + offsets[1])]
    assert frames[3].image[0, 0] == gray[1, 1, 0, 0]
    with pytest.raises(ValueError, match="expected \\[2 views, 9 frames"):
        predicted_frames(views, gray[:, :4], 1000, offsets)
    with pytest.raises(ParamError):
        build(PredictionParams, {"predicted_tactile_every": 0})


def test_decoder_is_loaded_only_when_asked() -> None:
    plain = ChunkPolicy(LAY, PolicyParams(warmup_runs=0), ModelSource(model_config="micro", checkpoint="none"), ["head"])
    assert isinstance(plain.model.vae.decoder, NotLoaded)


def test_rollout_decodes_finite_gray_frames_deterministically(policy) -> None:
    out = policy.infer(observation(policy, 10**12), 10**12)
    assert out.model_obs is not None
    gray, ms = predict_tactile(policy.model, out.model_obs, 2, policy.p.seed)
    cfg = policy.cfg
    assert gray.shape == (cfg.num_tactile_views, cfg.video_chunk_frames, *LAY.image_hw) and gray.dtype == np.uint8
    assert ms["rollout"] > 0 and ms["decode"] > 0
    again, _ = predict_tactile(policy.model, out.model_obs, 2, policy.p.seed)
    np.testing.assert_array_equal(gray, again)
    other, _ = predict_tactile(policy.model, out.model_obs, 1, policy.p.seed)  # the steps are the rollout's
    assert not np.array_equal(gray, other)
    # the predicted future follows the observation: other tactile latents, other images
    obs2 = out.model_obs
    obs2 = type(obs2)(visual=obs2.visual, tactile=torch.as_tensor(obs2.tactile) + 1.0, state=obs2.state, task=obs2.task)
    moved, _ = predict_tactile(policy.model, obs2, 2, policy.p.seed)
    assert not np.array_equal(gray, moved)


def test_worker_publishes_every_nth_chunk_off_the_caller_thread(policy) -> None:
    lat, health = LatencyMonitor(50), {}
    got: list = []
    done = threading.Event()
    caller = threading.get_ident()

    def publish(frames) -> None:
        got.append((threading.get_ident(), frames))
        done.set()

    w = PredictionWorker(LAY, policy, PredictionParams(True, 2, 1), lat,
                         lambda c, lvl, msg, sticky=False: health.__setitem__(c, (lvl, msg)), publish)
    try:
        t_obs = 2 * 10**12
        out = policy.infer(observation(policy, t_obs, 1), t_obs)
        assert w.offer(out)  # chunk 1: rolled out
        assert done.wait(120), health
        assert not w.offer(out)  # chunk 2: decimated (every 2nd)
        tid, frames = got[0]
        assert tid != caller and len(frames) == 2 * 9
        assert all(f.stamp_ns > t_obs and f.image.shape == LAY.image_hw for f in frames)
        assert sorted({f.stamp_ns for f in frames}) == [t_obs + o for o in frame_offsets_ns(LAY, policy.cfg, 9)]
        deadline = time.monotonic() + 60  # the worker accounts for the rollout after publishing it
        while "predicted images" not in health["prediction"][1] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert lat.counter("predicted_tactile.rollouts") == 1 and lat.counter("predicted_tactile.images_published") == 18
        assert lat.snapshot()["predicted_tactile_rollout_ms.count"] == 1
        assert health["prediction"][0] == 0 and "18 predicted images" in health["prediction"][1]
    finally:
        w.close(5.0)


def test_closing_the_worker_ends_a_rollout_under_way(policy) -> None:
    """A node stopping mid-rollout: the worker's thread leaves before the rollout's next denoising step and
    publishes nothing (a thread left inside torch at interpreter exit aborted the inference node)."""
    lat, health, got = LatencyMonitor(50), {}, []
    # 2000 denoising steps of the micro model: a rollout far longer than the close below waits
    w = PredictionWorker(LAY, policy, PredictionParams(True, 1, 2000), lat,
                         lambda c, lvl, msg, sticky=False: health.__setitem__(c, (lvl, msg)), got.append)
    t_obs = 3 * 10**12
    assert w.offer(policy.infer(observation(policy, t_obs, 2), t_obs))
    deadline = time.monotonic() + 30
    while w._slot is not None and time.monotonic() < deadline:  # the thread took the job: its rollout runs
        time.sleep(0.01)
    time.sleep(0.2)
    assert w.close(10.0), "the worker thread did not end"
    assert not got
    assert lat.counter("predicted_tactile.rollouts") == 0 and lat.counter("predicted_tactile.errors") == 0


def test_worker_with_a_vision_only_model_predicts_nothing(tmp_path) -> None:
    path = tmp_path / "micro_vision_only.yaml"
    path.write_text(yaml.safe_dump(load_model_config("micro").replace(tactile_mode="none").to_dict()))
    vision_only = ChunkPolicy(LAY, PolicyParams(warmup_runs=0), ModelSource(model_config=str(path), checkpoint="none"),
                              ["head"], keep_decoder=True)
    health = {}
    w = PredictionWorker(LAY, vision_only, PredictionParams(True), LatencyMonitor(10),
                         lambda c, lvl, msg, sticky=False: health.__setitem__(c, (lvl, msg)), lambda f: None)
    assert w.views == [] and health["prediction"][0] == 1 and "no tactile views" in health["prediction"][1]
    assert not w.offer(vision_only.infer(RawObservation(10**12, None, [np.zeros((*LAY.image_hw, 3), np.uint8)],
                                                        np.zeros(len(LAY.all_joint_names)),
                                                        {h: np.eye(4) for h in LAY.hands}, 10**12), 10**12))
