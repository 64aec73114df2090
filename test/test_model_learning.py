"""It can learn: a few hundred steps on a fixed batch (noise and sigmas fixed) cut both losses >= 10x."""

from __future__ import annotations

import torch

from dextacwam_ros.model import build_model, load_model_config, training_losses

STEPS = 150


def test_world_model_and_action_losses_drop_10x_on_a_fixed_batch():
    cfg = load_model_config("micro")
    model = build_model(cfg, seed=0).train()
    g = torch.Generator().manual_seed(1)
    v, c, t, (h, w) = cfg.num_views, cfg.latent_channels, cfg.t_lat, cfg.latent_hw
    # A small, structured batch: per-view latent "scenes" and a per-dimension action with a slow ramp.
    clean = torch.randn(1, v, c, 1, 1, 1, generator=g).expand(1, v, c, t, h, w) + 0.1 * torch.randn(
        1, v, c, t, h, w, generator=g
    )
    state = torch.rand(1, cfg.action_dim, generator=g) * 2 - 1
    ramp = torch.linspace(-1, 1, cfg.action_chunk).view(1, -1, 1)
    actions = (torch.rand(1, 1, cfg.action_dim, generator=g) * 2 - 1) + 0.05 * ramp
    noise_video = torch.randn(1, v, c, cfg.t_future, h, w, generator=g)
    noise_action = torch.randn(1, cfg.action_chunk, cfg.action_dim, generator=g)
    memory_noise = cfg.loss.cond_noise * torch.randn(1, v, c, cfg.memory_frames, h, w, generator=g)
    sigma = torch.tensor([0.6])
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    torch.set_flush_denormal(True)  # tiny gradients late in training are denormal: very slow on CPU
    try:
        first = None
        for _ in range(STEPS):
            losses = training_losses(
                model, clean, state, actions, 0, noise_video, noise_action, sigma, sigma, memory_noise
            )
            if first is None:
                first = {k: float(x.detach()) for k, x in losses.items()}
            opt.zero_grad()
            losses["total"].backward()
            opt.step()
        with torch.no_grad():
            last = training_losses(model, clean, state, actions, 0, noise_video, noise_action, sigma, sigma, memory_noise)
    finally:
        torch.set_flush_denormal(False)
    assert first["wm_visual"] > 0 and first["wm_tactile"] > 0
    assert float(last["wm"]) * 10 <= first["wm"], (first["wm"], float(last["wm"]))
    assert float(last["act"]) * 10 <= first["act"], (first["act"], float(last["act"]))
    # Both halves of the modality-split loss (Eq. 3) learn.
    assert float(last["wm_visual"]) * 10 <= first["wm_visual"]
    assert float(last["wm_tactile"]) * 10 <= first["wm_tactile"]
    # The frozen VAE did not move (no grads reach it).
    assert all(p.grad is None for p in model.vae.parameters())
