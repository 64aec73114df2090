"""Training objectives: modality-split world-model loss (paper Eq. 3) and action flow-matching loss (Eq. 5)."""

from __future__ import annotations

import torch

from dextacwam_ros.model.dextacwam import DexTacWAM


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
    """One DiT pass for both losses; noise and sigmas are passed in so a caller can hold them fixed.

    clean [B, V, C, T_lat, h, w] (visual views first, then tactile), state [B, S] and actions [B, 54, A]
    normalised, noise_video [B, V, C, T_fut, h, w], noise_action [B, 54, A], sigma_* [B] in (0, 1],
    memory_noise [B, V, C, T_mem, h, w] already scaled (e.g. cfg.loss.cond_noise * randn) or None.
    Returns wm_visual, wm_tactile, wm (= lambda_v * visual + lambda_tau * tactile), act, total.
    """
    cfg = model.cfg
    vv, tm = cfg.num_visual_views, cfg.memory_frames
    latents, ts = model.noised_latents(clean, noise_video, sigma_video, memory_noise)
    text = model.task_tokens(task, batch=clean.shape[0])
    vel, hidden = model.world_model(latents, ts, text)

    # Eq. 3 on the noised (future) slots: v_theta(s_sigma, sigma) ~ eps - s_clean.
    target = noise_video - clean[:, :, :, tm:]
    err = (vel[:, :, :, tm:] - target).pow(2)
    wm_visual = err[:, :vv].mean()
    if cfg.dit.tactile_future_input == "noise":
        wm_tactile = err[:, vv:].mean()
    else:
        wm_tactile = torch.zeros((), device=err.device, dtype=err.dtype)
    wm = cfg.loss.lambda_v * wm_visual + cfg.loss.lambda_tau * wm_tactile

    # Eq. 5: one flow-matching MSE over the full action vector.
    s = sigma_action.view(-1, 1, 1).to(actions.dtype)
    noisy = (1 - s) * actions + s * noise_action
    cache = model.action_expert.build_cache(hidden, vv * cfg.tokens_per_view)
    v_act = model.action_expert(noisy, sigma_action, state, cache)
    act = (v_act - (noise_action - actions)).pow(2).mean()
    return {"wm_visual": wm_visual, "wm_tactile": wm_tactile, "wm": wm, "act": act, "total": wm + act}
