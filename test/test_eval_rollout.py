"""World-model rollout and VAE decoding on the micro config: shapes, determinism, the Euler loop, decoding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dextacwam_ros.eval.rollout import (
    RolloutCancelled,
    RolloutError,
    decode_latents,
    decode_tactile,
    decode_visual,
    encode_tactile_clip,
    encode_visual_clip,
    gray_from_adapter_rgb,
    rollout_world_model,
)
from dextacwam_ros.model import build_model, load_model_config
from dextacwam_ros.model.vae import encode_mode

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def micro():
    cfg = load_model_config("micro")
    return cfg, build_model(cfg, seed=0)


def _clean(cfg, seed=0):
    h, w = cfg.latent_hw
    g = torch.Generator().manual_seed(seed)
    return torch.randn(cfg.num_views, cfg.latent_channels, cfg.t_lat, h, w, generator=g)


def test_rollout_shape_and_determinism(micro):
    cfg, m = micro
    clean = _clean(cfg)
    a = rollout_world_model(m, clean, num_steps=2, seed=7)
    h, w = cfg.latent_hw
    assert a.shape == (cfg.num_views, cfg.latent_channels, cfg.t_future, h, w) and a.dtype == torch.float32
    assert torch.isfinite(a).all()
    assert torch.equal(a, rollout_world_model(m, clean, num_steps=2, seed=7))
    assert (a - rollout_world_model(m, clean, num_steps=2, seed=8)).abs().max() > 1e-3
    # the futures of `clean` are not read (noise mode), the memory is
    noisy_future = clean.clone()
    noisy_future[:, :, cfg.memory_frames :] += 5.0
    assert torch.equal(a, rollout_world_model(m, noisy_future, num_steps=2, seed=7))
    other_memory = clean.clone()
    other_memory[:, :, : cfg.memory_frames] += 1.0
    assert (a - rollout_world_model(m, other_memory, num_steps=2, seed=7)).abs().max() > 1e-4
    batched = rollout_world_model(m, clean[None], num_steps=2, seed=7)
    assert batched.shape == (1, *a.shape) and torch.equal(batched[0], a)


def test_a_cancelled_rollout_stops_before_its_next_step(micro):
    """The inference node's prediction worker asks to stop when the node stops: the rollout ends at the next
    denoising step instead of running on inside torch."""
    cfg, m = micro
    asked: list[int] = []

    def cancel_at_third_ask() -> bool:
        asked.append(1)
        return len(asked) >= 3

    with pytest.raises(RolloutCancelled, match="step 3 of 5"):
        rollout_world_model(m, _clean(cfg), num_steps=5, seed=7, cancel=cancel_at_third_ask)
    assert len(asked) == 3
    never = rollout_world_model(m, _clean(cfg), num_steps=2, seed=7, cancel=lambda: False)
    assert torch.equal(never, rollout_world_model(m, _clean(cfg), num_steps=2, seed=7))


def test_more_steps_change_the_result(micro):
    cfg, m = micro
    clean = _clean(cfg, 1)
    one, three = (rollout_world_model(m, clean, num_steps=k, seed=3) for k in (1, 3))
    assert (one - three).abs().max() > 1e-3


def test_one_step_is_noise_minus_velocity(micro):
    """sigmas [1, 0]: x0 = eps + (0 - 1) * v(eps, sigma 1), the convention x_s = (1-s) x0 + s eps, v = eps - x0."""
    cfg, m = micro
    clean = _clean(cfg, 2)
    tm = cfg.memory_frames
    h, w = cfg.latent_hw
    eps = torch.randn(
        1, cfg.num_views, cfg.latent_channels, cfg.t_future, h, w, generator=torch.Generator().manual_seed(5)
    )
    with torch.no_grad():
        lat = torch.cat([clean[None, :, :, :tm], eps], dim=3)
        ts = torch.zeros(1, cfg.num_views, cfg.t_lat)
        ts[:, :, tm:] = 1000.0
        v, _ = m.world_model(lat, ts, m.task_tokens(0, batch=1))
    want = eps[0] - v[0, :, :, tm:]
    got = rollout_world_model(m, clean, num_steps=1, seed=5)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-5)


def test_observed_tactile_futures_are_not_denoised():
    cfg = load_model_config("micro").replace(dit={"tactile_future_input": "observed"})
    m = build_model(cfg, seed=0)
    clean = _clean(cfg, 3)
    out = rollout_world_model(m, clean, num_steps=2, seed=1)
    vv, tm = cfg.num_visual_views, cfg.memory_frames
    assert torch.equal(out[vv:], clean[vv:, :, tm:])
    assert (out[:vv] - clean[:vv, :, tm:]).abs().max() > 1e-3


def test_rollout_rejects_bad_shapes(micro):
    cfg, m = micro
    with pytest.raises(RolloutError, match="expected"):
        rollout_world_model(m, _clean(cfg)[:, :, :3], num_steps=1)
    with pytest.raises(RolloutError, match="num_steps"):
        rollout_world_model(m, _clean(cfg), num_steps=0)


def test_decode_shapes_and_uint8(micro):
    cfg, m = micro
    h, w = cfg.latent_hw
    z = torch.randn(2, cfg.latent_channels, cfg.t_future, h, w, generator=torch.Generator().manual_seed(0))
    rgb = decode_visual(m, z)
    assert rgb.shape == (2, cfg.video_chunk_frames, *cfg.image_hw, 3) and rgb.dtype == np.uint8
    gray = decode_tactile(m, z)
    assert gray.shape == (2, cfg.video_chunk_frames, *cfg.image_hw) and gray.dtype == np.uint8
    # at the replicate init (w = 1, b = 0) the least-squares inverse of the adapter is the channel mean
    x = torch.rand(1, 3, 2, 8, 8)
    torch.testing.assert_close(gray_from_adapter_rgb(m, x, "lstsq"), gray_from_adapter_rgb(m, x, "mean"))
    with pytest.raises(RolloutError, match="method"):
        gray_from_adapter_rgb(m, x, "max")


def test_decode_inverts_the_camera_latent_normalisation(micro):
    cfg, m = micro
    vae = m.vae
    saved_mean, saved_std = vae.latents_mean.clone(), vae.latents_std.clone()
    try:
        g = torch.Generator().manual_seed(4)
        vae.latents_mean.copy_(torch.randn(cfg.latent_channels, generator=g))
        vae.latents_std.copy_(torch.rand(cfg.latent_channels, generator=g) + 0.5)
        frames = torch.randint(0, 256, (1, 9, *cfg.image_hw, 3), dtype=torch.uint8, generator=g)
        z_norm = encode_visual_clip(m, frames)
        assert z_norm.shape == (1, cfg.latent_channels, 2, *cfg.latent_hw)
        x = frames.float().div(127.5).sub(1).permute(0, 4, 1, 2, 3)
        with torch.no_grad():
            z_raw = encode_mode(vae, x, normalize=False)
            want = vae.decode(z_raw).sample
        torch.testing.assert_close(decode_latents(m, z_norm, normalized=True), want, rtol=1e-4, atol=1e-4)
    finally:
        vae.latents_mean.copy_(saved_mean)
        vae.latents_std.copy_(saved_std)


def test_tactile_clip_encoding_slots(micro):
    cfg, m = micro
    g = torch.Generator().manual_seed(6)
    clip = torch.randint(0, 256, (cfg.fingers_per_hand, 9, *cfg.image_hw), dtype=torch.uint8, generator=g)
    z = encode_tactile_clip(m, clip)
    assert z.shape == (cfg.fingers_per_hand, cfg.latent_channels, 2, *cfg.latent_hw)
    one = encode_tactile_clip(m, clip[:, :1])
    assert one.shape[2] == 1
    torch.testing.assert_close(one[:, :, 0], m.encode_tactile_frames(clip[:, 0][None])[0, :, :, 0])
    with pytest.raises(RolloutError, match="expected"):
        encode_tactile_clip(m, clip[:3])
