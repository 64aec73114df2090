"""Training objectives: modality-split world-model loss (paper Eq. 3) and action flow-matching loss (Eq. 5).

Stage 2 trains the world model with `world_model_loss` only; stage 3 trains with `action_loss` only (the
paper's training table): its DiT pass sees the future slots at sigma = 1, exactly what the single-pass
predictor feeds at deployment. `training_losses` keeps the joint objective (both terms from one DiT pass).
Noise and sigmas are arguments, so the caller samples them afresh every step from its own generator.
"""

from __future__ import annotations

import torch

from dextacwam_ros.model.dextacwam import DexTacWAM


def world_model_pass(
    model: DexTacWAM,
    clean: torch.Tensor,
    noise_video: torch.Tensor,
    sigma_video: torch.Tensor,
    text: torch.Tensor,
    memory_noise: torch.Tensor | None = None,
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """One DiT pass on noised futures: (velocity [B, V, C, T_lat, h, w], per-block hidden states)."""
    latents, ts = model.noised_latents(clean, noise_video, sigma_video, memory_noise)
    return model.world_model(latents, ts, text)


def world_model_loss(
    model: DexTacWAM, clean: torch.Tensor, noise_video: torch.Tensor, vel: torch.Tensor
) -> dict[str, torch.Tensor]:
    """Eq. 3 on the future slots: lambda_v * visual + lambda_tau * tactile velocity MSE, target eps - z."""
    cfg = model.cfg
    vv, tm = cfg.num_visual_views, cfg.memory_frames
    err = (vel[:, :, :, tm:] - (noise_video - clean[:, :, :, tm:])).pow(2)
    wm_visual = err[:, :vv].mean()
    if cfg.dit.tactile_future_input == "noise" and err.shape[1] > vv:
        wm_tactile = err[:, vv:].mean()
    else:
        wm_tactile = torch.zeros((), device=err.device, dtype=err.dtype)
    wm = cfg.loss.lambda_v * wm_visual + cfg.loss.lambda_tau * wm_tactile
    return {"wm_visual": wm_visual, "wm_tactile": wm_tactile, "wm": wm}


def action_loss(
    model: DexTacWAM,
    hidden: list[torch.Tensor],
    state_token: torch.Tensor,
    actions: torch.Tensor,
    noise_action: torch.Tensor,
    sigma_action: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eq. 5: flow-matching MSE of the action velocity; mask [B, 54] excludes padded steps past an episode end."""
    cfg = model.cfg
    s = sigma_action.view(-1, 1, 1).to(actions.dtype)
    noisy = (1 - s) * actions + s * noise_action
    cache = model.action_expert.build_cache(hidden, cfg.num_visual_views * cfg.tokens_per_view)
    v_act = model.action_expert(noisy, sigma_action, state_token, cache)
    err = (v_act - (noise_action - actions)).pow(2)
    if mask is None:
        return err.mean()
    m = mask.to(err.dtype)[:, :, None]
    return (err * m).sum() / (m.sum() * err.shape[-1]).clamp_min(1.0)


def training_losses(
    model: DexTacWAM,
    clean: torch.Tensor,
    state: torch.Tensor,
    actions: torch.Tensor,
    task: int | torch.Tensor,
    noise_video: torch.Tensor,
    noise_action: torch.Tensor,
    sigma_video: torch.Tensor,
    sigma_action: torch.Tensor,
    memory_noise: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Joint objective from one DiT pass (both terms): wm_visual, wm_tactile, wm, act, total.

    clean [B, V, C, T_lat, h, w] (visual views first, then tactile), state [B, A] (the state token) and
    actions [B, 54, A] normalised, noise_video [B, V, C, T_fut, h, w], noise_action [B, 54, A],
    sigma_* [B] in (0, 1], memory_noise [B, V, C, T_mem, h, w] already scaled, or None.
    """
    text = model.task_tokens(task, batch=clean.shape[0])
    vel, hidden = world_model_pass(model, clean, noise_video, sigma_video, text, memory_noise)
    out = world_model_loss(model, clean, noise_video, vel)
    out["act"] = action_loss(model, hidden, state, actions, noise_action, sigma_action)
    out["total"] = out["wm"] + out["act"]
    return out
