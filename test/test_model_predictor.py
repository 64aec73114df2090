"""Chunk predictor: cache equivalence, determinism, per-modality K/V RMSNorm invariance."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dextacwam_ros.model import ChunkPredictor, Observation, ObservationError, build_model, flow_sigmas, load_model_config


@pytest.fixture(scope="module")
def tiny():
    cfg = load_model_config("tiny")
    return cfg, build_model(cfg, seed=0)


def _obs(cfg, seed=0):
    g = torch.Generator().manual_seed(seed)
    h, w = cfg.latent_hw
    return Observation(
        visual=torch.randn(cfg.num_visual_views, 128, cfg.memory_frames, h, w, generator=g),
        tactile=torch.randn(cfg.num_tactile_views, 128, cfg.t_lat, h, w, generator=g),
        state=torch.rand(cfg.action_dim, generator=g) * 2 - 1,
        task=1,
    )


def test_flow_sigmas_schedule():
    s = flow_sigmas(10)
    assert len(s) == 11 and s[0] == 1.0 and s[-1] == 0.0
    assert torch.allclose(s[:-1], torch.linspace(1, 0.1, 10, dtype=torch.float64))
    shifted = flow_sigmas(10, shift=3.0)
    assert shifted[0] == 1.0 and torch.all(shifted[1:-1] > s[1:-1]) and torch.all(shifted[:-1].diff() < 0)


def test_cached_prediction_equals_full_recompute_each_step(tiny):
    cfg, m = tiny
    pred = ChunkPredictor(m)
    assert pred.num_steps == 10 and pred.seed == 42
    obs = _obs(cfg)
    cached = pred.predict(obs)
    full = pred.predict_uncached(obs)
    assert cached.actions.shape == (54, 226) and cached.actions.dtype == np.float32
    assert np.isfinite(cached.actions).all()
    np.testing.assert_allclose(cached.actions, full.actions, rtol=0, atol=1e-5)
    assert set(cached.timings_ms) == {"world_model", "action_steps", "total"}


def test_same_seed_identical_chunk_different_seed_different(tiny):
    cfg, m = tiny
    obs = _obs(cfg)
    a = ChunkPredictor(m, seed=42).predict(obs).actions
    b = ChunkPredictor(m, seed=42).predict(obs).actions
    c = ChunkPredictor(m, seed=43).predict(obs).actions
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3
    # The observation matters too (not just the noise).
    d = ChunkPredictor(m, seed=42).predict(_obs(cfg, seed=5)).actions
    assert np.abs(a - d).max() > 1e-4


def test_predict_refuses_malformed_observation(tiny):
    cfg, m = tiny
    pred = ChunkPredictor(m, num_steps=2)
    bad = _obs(cfg)
    bad.tactile = bad.tactile[:1]
    with pytest.raises(ObservationError, match=r"tactile: shape \[1, 128, 6, 6, 8\]; expected \[2, 128, 6, 6, 8\]"):
        pred.predict(bad)
    bad = _obs(cfg)
    bad.visual = bad.visual.clone()
    bad.visual[0, 0, 0, 0, 0] = float("inf")
    with pytest.raises(ObservationError, match="visual: 1 non-finite"):
        pred.predict(bad)


def _hidden(m, cfg):
    clean = torch.randn(1, cfg.num_views, 128, cfg.t_lat, 6, 8, generator=torch.Generator().manual_seed(1))
    noise = torch.randn(1, cfg.num_views, 128, cfg.t_future, 6, 8, generator=torch.Generator().manual_seed(2))
    lat, ts = m.noised_latents(clean, noise, 1.0)
    with torch.no_grad():
        return m.world_model(lat, ts, m.task_tokens(0))[1]


def _action_out(m, cfg, hidden):
    g = torch.Generator().manual_seed(3)
    x = torch.randn(1, 54, 226, generator=g)
    state = torch.rand(1, cfg.action_dim, generator=g)
    n_vis = cfg.num_visual_views * cfg.tokens_per_view
    with torch.no_grad():
        cache = m.action_expert.build_cache(hidden, n_vis)
        return m.action_expert(x, torch.tensor([0.7]), state, cache)


def _scale_tactile(cfg, hidden, factor):
    n_vis = cfg.num_visual_views * cfg.tokens_per_view
    out = []
    for h in hidden:
        h = h.clone()
        h[:, n_vis:] *= factor
        out.append(h)
    return out


def test_kv_rmsnorm_makes_action_output_invariant_to_tactile_scale(tiny):
    cfg, m = tiny
    assert cfg.action.kv_norm
    hidden = _hidden(m, cfg)
    ref = _action_out(m, cfg, hidden)
    scaled = _action_out(m, cfg, _scale_tactile(cfg, hidden, 1e3))
    torch.testing.assert_close(scaled, ref, rtol=1e-4, atol=1e-4)


def test_without_kv_rmsnorm_tactile_scale_changes_action_output(tiny):
    cfg, _ = tiny
    c = cfg.replace(action={"kv_norm": False})
    m = build_model(c, seed=0)
    hidden = _hidden(m, c)
    ref = _action_out(m, c, hidden)
    scaled = _action_out(m, c, _scale_tactile(c, hidden, 1e3))
    assert (scaled - ref).abs().max() > 1e-1


def test_bfloat16_compute_tracks_float32(tiny):
    cfg, m32 = tiny
    m16 = build_model(cfg, seed=0, dtype=torch.bfloat16)
    assert m16.dtype == torch.bfloat16 and m16.vae_dtype == torch.float32
    assert m16.world_model.proj_in.weight.dtype == torch.bfloat16
    obs = _obs(cfg)
    a32 = ChunkPredictor(m32, num_steps=4).predict(obs).actions
    p16 = ChunkPredictor(m16, num_steps=4)
    a16 = p16.predict(obs).actions
    assert a16.dtype == np.float32 and np.isfinite(a16).all()
    rms = float(np.sqrt(np.mean((a16 - a32) ** 2)))
    assert rms < 0.02 * float(np.sqrt(np.mean(a32**2))), rms
    np.testing.assert_allclose(p16.predict_uncached(obs).actions, a16, rtol=0, atol=1e-5)
    frames = torch.randint(0, 256, (1, 192, 256, 3), dtype=torch.uint8)
    assert torch.equal(m16.encode_visual(frames), m32.encode_visual(frames))  # the VAE stayed float32
