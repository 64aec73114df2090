"""A smoke recipe: random latent batches (a function of the global sample index) + training_losses.

No data, no VAE in the loop: it exercises the engine, DDP and checkpoints on any model config until the
stage-specific datasets and losses exist. `python -m dextacwam_ros.train --recipe synthetic ...`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from itertools import count

import torch
from torch import nn

from dextacwam_ros.model import ModelConfig, build_model, load_model_config, training_losses
from dextacwam_ros.train.cli import Recipe, TrainOptions
from dextacwam_ros.train.distributed import DistInfo, rank_sample_indices
from dextacwam_ros.train.engine import StageSpec
from dextacwam_ros.train.optim import paper_optim

SIGMA_MIN = 1e-3  # sigma ~ U(SIGMA_MIN, 1) per sample and per step


def synthetic_sample(cfg: ModelConfig, index: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """One sample, determined by (seed, index): clean latents [V, C, T_lat, h, w], state token [A], actions [54, A].

    The state token is in the action layout (model.observation: core.preprocess.state_token_row).
    """
    g = torch.Generator().manual_seed(seed * 1_000_003 + index)
    v, c, t, (h, w) = cfg.num_views, cfg.latent_channels, cfg.t_lat, cfg.latent_hw
    scene = torch.randn(v, c, 1, 1, 1, generator=g).expand(v, c, t, h, w)
    clean = scene + 0.1 * torch.randn(v, c, t, h, w, generator=g)
    state = torch.rand(cfg.action_dim, generator=g) * 2 - 1
    ramp = torch.linspace(-1, 1, cfg.action_chunk).view(-1, 1)
    actions = (torch.rand(1, cfg.action_dim, generator=g) * 2 - 1) + 0.05 * ramp
    return {"clean": clean.contiguous(), "state": state, "actions": actions, "task": torch.tensor(index % 2)}


def collate(samples: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}


def synthetic_batches(
    cfg: ModelConfig, per_rank_batch: int, dist: DistInfo, seed: int = 0
) -> Callable[[int], Iterator[dict[str, torch.Tensor]]]:
    """Batch source for run_stage: position -> this rank's batches from that step on (sharded by global index)."""

    def from_position(position: int) -> Iterator[dict[str, torch.Tensor]]:
        for step in count(position):
            idx = rank_sample_indices(step, per_rank_batch, dist.rank, dist.world_size)
            yield collate([synthetic_sample(cfg, i, seed) for i in idx])

    return from_position


def draw_noise(cfg: ModelConfig, batch_size: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Fresh flow-matching noise and sigma for one step, from the engine's generator."""
    v, c, (h, w) = cfg.num_views, cfg.latent_channels, cfg.latent_hw
    dev = generator.device

    def randn(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=generator, device=dev)

    def sigma() -> torch.Tensor:
        return SIGMA_MIN + (1 - SIGMA_MIN) * torch.rand(batch_size, generator=generator, device=dev)

    return {
        "noise_video": randn(batch_size, v, c, cfg.t_future, h, w),
        "noise_action": randn(batch_size, cfg.action_chunk, cfg.action_dim),
        "sigma_video": sigma(),
        "sigma_action": sigma(),
        "memory_noise": cfg.loss.cond_noise * randn(batch_size, v, c, cfg.memory_frames, h, w),
    }


def flow_matching_loss(
    model: nn.Module, batch: dict[str, torch.Tensor], generator: torch.Generator
) -> dict[str, torch.Tensor]:
    """training_losses with noise and sigma drawn from the engine's generator (batch may also carry them)."""
    noise = {k: batch[k] for k in ("noise_video", "noise_action", "sigma_video", "sigma_action", "memory_noise")
             if k in batch}
    if len(noise) != 5:
        noise = draw_noise(model.cfg, batch["clean"].shape[0], generator)  # type: ignore[arg-type]
    return training_losses(
        model,  # type: ignore[arg-type]
        batch["clean"],
        batch["state"],
        batch["actions"],
        batch["task"],
        noise["noise_video"],
        noise["noise_action"],
        noise["sigma_video"],
        noise["sigma_action"],
        noise["memory_noise"],
    )


def recipe(opts: TrainOptions, dist: DistInfo) -> Recipe:
    """World model + action expert on synthetic latents, with the paper's optimizer for opts.stage."""
    cfg = load_model_config(opts.config)
    model = build_model(cfg, seed=opts.seed)
    optim = paper_optim(opts.stage)
    if opts.lr is not None:
        optim = optim.replace(lr=opts.lr)
    spec = StageSpec(
        stage=opts.stage,
        trainable=["world_model", "action_expert"],
        optim=optim,
        loss_fn=flow_matching_loss,
        total_steps=opts.steps,
        checkpoint_every=opts.checkpoint_every,
        log_every=opts.log_every,
        seed=opts.seed,
        precision=opts.precision,
        gradient_checkpointing=opts.gradient_checkpointing,
    )
    return Recipe(spec=spec, model=model, batches=synthetic_batches(cfg, opts.batch_size, dist, seed=opts.seed))
