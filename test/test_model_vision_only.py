"""tactile_mode "none": the vision-only DexTacWAM (the touch ablation's third variant) on the micro config.

One code path with an empty tactile segment: no tactile module is built, the world model and the action expert
run over the camera views alone, and a tactile input given to the model is refused, never dropped.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dextacwam_ros.model import (
    ChunkPredictor,
    ModelConfigError,
    Observation,
    ObservationError,
    build_model,
    load_checkpoint,
    load_model_config,
    save_checkpoint,
)
from dextacwam_ros.model.action_expert import kv_rms_split
from dextacwam_ros.model.config import config_from_dict
from dextacwam_ros.model.losses import training_losses
from dextacwam_ros.policy.loading import INFERENCE_SKIPS


@pytest.fixture(scope="module")
def vision_only():
    cfg = load_model_config("micro").replace(tactile_mode="none")
    return cfg, build_model(cfg, seed=0)


def _obs(cfg, **over):
    g = torch.Generator().manual_seed(0)
    h, w = cfg.latent_hw
    d = dict(visual=torch.randn(cfg.num_visual_views, cfg.latent_channels, cfg.memory_frames, h, w, generator=g),
             tactile=None, state=torch.rand(cfg.action_dim, generator=g) * 2 - 1, task=1)
    d.update(over)
    return Observation(**d)


def test_vision_only_config_has_camera_views_only():
    micro = load_model_config("micro")
    cfg = micro.replace(tactile_mode="none")
    assert (cfg.num_tactile_views, cfg.num_views, cfg.max_views, cfg.has_tactile) == (0, 1, 1, False)
    assert micro.has_tactile and micro.num_views == 3
    assert config_from_dict(cfg.to_dict()).tactile_mode == "none"  # the checkpoint metadata round trip


def test_config_validation_names_a_bad_tactile_mode():
    with pytest.raises(ModelConfigError, match=r"tactile_mode='vision'; expected one of \['compressed', 'uncompressed', 'none'\]"):
        load_model_config("micro").replace(tactile_mode="vision")
    with pytest.raises(ModelConfigError, match=r"tactile_mode=None; expected one of"):  # YAML null is not "none"
        config_from_dict({**load_model_config("micro").to_dict(), "tactile_mode": None})
    with pytest.raises(ModelConfigError, match=r"dit.tactile_future_input='observed' needs tactile views"):
        load_model_config("micro").replace(tactile_mode="none", dit={"tactile_future_input": "observed"})


def test_vision_only_model_has_no_tactile_parameters(vision_only):
    cfg, m = vision_only
    assert m.gray_to_rgb is None and m.compressor is None
    tops = {k.split(".")[0] for k in m.state_dict()}
    assert tops == {"vae", "world_model", "action_expert"}
    full = build_model(load_model_config("micro"), seed=0)
    shared = {k: v.shape for k, v in full.state_dict().items() if k.split(".")[0] in tops}
    mine = {k: v.shape for k, v in m.state_dict().items()}
    # the same tensors as the visuo-tactile model but the view embedding, one row per view
    assert set(mine) == set(shared)
    assert {k for k in mine if mine[k] != shared[k]} == {"world_model.view_embed"}
    assert mine["world_model.view_embed"] == (cfg.num_visual_views, cfg.dit.inner_dim)
    assert m.vae_dtype == torch.float32
    assert m.set_compute_dtype(torch.float32, torch.float32) is m


def test_vision_only_predicts_a_finite_chunk_from_the_cameras_alone(vision_only):
    cfg, m = vision_only
    pred = ChunkPredictor(m, num_steps=2, seed=3)
    a = pred.predict(_obs(cfg)).actions
    assert a.shape == (cfg.action_chunk, cfg.action_dim) == (54, 226) and np.isfinite(a).all()
    h, w = cfg.latent_hw
    empty = torch.zeros(0, cfg.latent_channels, cfg.t_lat, h, w)
    np.testing.assert_array_equal(pred.predict(_obs(cfg, tactile=empty)).actions, a)  # the empty segment = None
    np.testing.assert_allclose(pred.predict_uncached(_obs(cfg)).actions, a, rtol=0, atol=1e-5)
    other = pred.predict(_obs(cfg, visual=torch.randn(cfg.num_visual_views, 128, 4, h, w))).actions
    assert np.abs(other - a).max() > 1e-4  # the chunk depends on the cameras


def test_vision_only_refuses_tactile_input(vision_only):
    cfg, m = vision_only
    h, w = cfg.latent_hw
    with pytest.raises(ObservationError, match=r"tactile: \[2, 128, 6, 6, 8\]; this model has no tactile views"):
        _obs(cfg, tactile=torch.zeros(2, 128, cfg.t_lat, h, w)).validated(cfg)
    with pytest.raises(ObservationError, match="no tactile views"):
        _obs(cfg, tactile=np.zeros((1, 128, cfg.t_lat, h, w), np.float32)).validated(cfg)
    fingers = torch.zeros(1, 5, *cfg.image_hw, dtype=torch.uint8)
    for call in (lambda: m.encode_tactile_frames(fingers), lambda: m.encode_tactile_future(fingers[0]),
                 lambda: m.tactile_latents(torch.zeros(1, 5, 1, *cfg.image_hw)),
                 lambda: m.compress(0, torch.zeros(5, 128, cfg.t_lat, h, w), None)):
        with pytest.raises(ObservationError, match=r"this model has no tactile views \(tactile_mode 'none'\)"):
            call()
    # and a visuo-tactile model still needs its tactile latents
    full = load_model_config("micro")
    with pytest.raises(ObservationError, match=r"tactile: missing; expected float tensor of shape \[2, 128, 6, 6, 8\]"):
        _obs(full).validated(full)


def test_kv_norm_with_an_empty_tactile_segment_normalises_the_visual_tokens():
    x = torch.randn(2, 10, 16) * 7.0
    rms = kv_rms_split(x, 10, 1e-6)  # every token visual (tactile_mode none)
    torch.testing.assert_close(rms.pow(2).mean(-1), torch.ones(2, 10), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(rms, kv_rms_split(x, 6, 1e-6))  # per token: the split does not change the numbers
    assert torch.equal(kv_rms_split(x, 0, 1e-6), x)  # no visual segment given: off, as upstream


def test_vision_only_losses_have_no_tactile_term_and_train(vision_only):
    cfg, _ = vision_only
    m = build_model(cfg, seed=1).train()
    g = torch.Generator().manual_seed(0)
    v, c, (h, w) = cfg.num_views, cfg.latent_channels, cfg.latent_hw
    clean = torch.randn(1, v, c, cfg.t_lat, h, w, generator=g)
    args = (clean, torch.zeros(1, cfg.action_dim), torch.zeros(1, cfg.action_chunk, cfg.action_dim), 0,
            torch.randn(1, v, c, cfg.t_future, h, w, generator=g), torch.randn(1, cfg.action_chunk, cfg.action_dim, generator=g),
            torch.tensor([0.5]), torch.tensor([0.5]))
    out = training_losses(m, *args)
    assert float(out["wm_tactile"]) == 0.0 and torch.isfinite(out["total"])
    out["total"].backward()
    assert m.world_model.proj_in.weight.grad is not None and m.action_expert.proj_out.weight.grad is not None


def test_vision_only_checkpoint_keeps_tactile_mode_and_loads_for_the_inference_node(vision_only, tmp_path):
    cfg, m = vision_only
    path = tmp_path / "vision_only.safetensors"
    save_checkpoint(path, m)
    loaded, _, info = load_checkpoint(path)
    assert loaded.cfg.tactile_mode == "none" and loaded.compressor is None and not info.missing
    part, _, _ = load_checkpoint(path, skip=INFERENCE_SKIPS)  # the inference node's parts: nothing tactile to skip
    assert part.compressor is None
    a = ChunkPredictor(m, num_steps=2, seed=3).predict(_obs(cfg)).actions
    np.testing.assert_array_equal(ChunkPredictor(part, num_steps=2, seed=3).predict(_obs(cfg)).actions, a)
