"""Evaluation of DexTacWAM checkpoints: metrics (numpy), model rollouts, reports; `dextacwam-eval` is the CLI.

    from dextacwam_ros.eval import metrics, rollout
    metrics.contact_scores(pred_flow, true_flow)          # definitions: dextacwam_ros/eval/metrics.py docstring
    rollout.rollout_world_model(model, clean, num_steps=10, seed=42)

Importing this package does not import torch; `rollout` and `cli` do.
"""

from __future__ import annotations

from dextacwam_ros.eval.metrics import (
    CONTACT_THRESHOLD_PX,
    HORIZON_WINDOWS,
    PSNR_CAP_DB,
    ActionAccumulator,
    ContactCounts,
    EvalError,
    LatentAccumulator,
    MetricInputError,
    action_step_errors,
    contact_mask,
    contact_scores,
    copy_last_latents,
    f1_score,
    hold_last_chunk,
    latent_cosine,
    latent_nmse,
    paired_difference,
    psnr,
    retention,
    ssim,
    video_quality,
)

__all__ = [
    "CONTACT_THRESHOLD_PX",
    "HORIZON_WINDOWS",
    "PSNR_CAP_DB",
    "ActionAccumulator",
    "ContactCounts",
    "EvalError",
    "LatentAccumulator",
    "MetricInputError",
    "action_step_errors",
    "contact_mask",
    "contact_scores",
    "copy_last_latents",
    "f1_score",
    "hold_last_chunk",
    "latent_cosine",
    "latent_nmse",
    "paired_difference",
    "psnr",
    "retention",
    "ssim",
    "video_quality",
]
