"""AdamW + constant-with-warm-up schedule from a small OptimConfig (the paper's optimisation table)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from dextacwam_ros.train.errors import TrainConfigError

# Modules whose `weight` matrix is decayed; every other parameter is not (see param_groups).
_DECAYED_MODULES: tuple[type[nn.Module], ...] = (nn.Linear, nn.Conv1d, nn.Conv2d, nn.Conv3d, nn.MultiheadAttention)


@dataclass(frozen=True)
class OptimConfig:
    """AdamW hyper-parameters and the warm-up rule.

    warm-up steps actually used = min(warmup_steps, ceil(warmup_fraction * total_steps)): the paper's
    1000 steps for a full run, a proportional warm-up (10 % by default) for a short one.
    grad_clip: max global L2 norm, or None for no clipping (the paper clips stages 2 and 3 only).
    total_steps: None -> taken from the StageSpec.
    """

    lr: float = 1e-4
    weight_decay: float = 1e-5
    betas: tuple[float, float] = (0.9, 0.95)
    eps: float = 1e-8
    warmup_steps: int = 1000
    warmup_fraction: float = 0.1
    grad_clip: float | None = 1.0
    total_steps: int | None = None

    def __post_init__(self) -> None:
        if not self.lr > 0:
            raise TrainConfigError(f"OptimConfig.lr={self.lr!r}; expected > 0")
        if self.weight_decay < 0:
            raise TrainConfigError(f"OptimConfig.weight_decay={self.weight_decay!r}; expected >= 0")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise TrainConfigError(f"OptimConfig.betas={self.betas!r}; expected two values in [0, 1)")
        if self.warmup_steps < 0 or not 0 <= self.warmup_fraction <= 1:
            raise TrainConfigError(
                f"OptimConfig warm-up: warmup_steps={self.warmup_steps!r} (>= 0), "
                f"warmup_fraction={self.warmup_fraction!r} (in [0, 1])"
            )
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise TrainConfigError(f"OptimConfig.grad_clip={self.grad_clip!r}; expected > 0 or None")
        if self.total_steps is not None and self.total_steps < 1:
            raise TrainConfigError(f"OptimConfig.total_steps={self.total_steps!r}; expected >= 1")

    def replace(self, **changes: Any) -> OptimConfig:
        return dataclasses.replace(self, **changes)

    def effective_warmup(self, total_steps: int | None = None) -> int:
        """Warm-up length in optimizer steps: min(warmup_steps, ceil(warmup_fraction * total_steps))."""
        total = total_steps if total_steps is not None else self.total_steps
        if total is None:
            raise TrainConfigError("OptimConfig.total_steps is not set (needed for the warm-up rule)")
        return min(self.warmup_steps, math.ceil(self.warmup_fraction * total))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["betas"] = list(self.betas)
        return d


# Paper, "Training configurations": AdamW (0.9, 0.95), constant LR after a 1000-step warm-up.
PAPER_OPTIM: dict[int, OptimConfig] = {
    1: OptimConfig(lr=1e-4, weight_decay=1e-4, grad_clip=None),  # stage 1: no clipping in the paper
    2: OptimConfig(lr=3e-4, weight_decay=1e-5, grad_clip=1.0),
    3: OptimConfig(lr=5e-5, weight_decay=1e-5, grad_clip=1.0),
}


def paper_optim(stage: int, total_steps: int | None = None) -> OptimConfig:
    """The paper's OptimConfig for stage 1, 2 or 3."""
    if stage not in PAPER_OPTIM:
        raise TrainConfigError(f"stage={stage!r}; the paper has stages {sorted(PAPER_OPTIM)}")
    return PAPER_OPTIM[stage].replace(total_steps=total_steps)


def param_groups(model: nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """Two AdamW groups over the trainable parameters, named by their `model.named_parameters()` names.

    Decayed: the weight matrices of Linear / Conv / MultiheadAttention layers. Not decayed: everything
    else — biases, norm scales (LayerNorm / RMSNorm / GroupNorm), nn.Embedding tables and free
    nn.Parameters (view / task embeddings, adaLN scale-shift tables). Decay would pull these towards 0,
    which is not a prior they have (a norm scale's neutral value is 1; an embedding has no scale to limit).
    Frozen parameters (requires_grad False) are left out.
    """
    decay_ids: set[int] = set()
    for mod in model.modules():
        if isinstance(mod, _DECAYED_MODULES):
            for pname, p in mod.named_parameters(recurse=False):
                if p.ndim >= 2 and "weight" in pname:
                    decay_ids.add(id(p))
    decay: list[tuple[str, nn.Parameter]] = []
    no_decay: list[tuple[str, nn.Parameter]] = []
    for name, p in model.named_parameters():
        if p.requires_grad:
            (decay if id(p) in decay_ids else no_decay).append((name, p))
    if not decay and not no_decay:
        raise TrainConfigError("no trainable parameters: every parameter has requires_grad=False")
    groups = [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return [g for g in groups if g["params"]]


def build_optimizer(model: nn.Module, cfg: OptimConfig) -> torch.optim.AdamW:
    """AdamW over param_groups(model); each group carries `param_names` (torch's named-parameter groups)."""
    return torch.optim.AdamW(param_groups(model, cfg.weight_decay), lr=cfg.lr, betas=cfg.betas, eps=cfg.eps)


class WarmupConstant:
    """LR multiplier min(1, (steps_done + 1) / warmup): linear warm-up, then constant.

    A callable object (not a lambda) so LambdaLR.state_dict() stores `warmup` and the schedule
    survives a resume even if the caller's total_steps changed.
    """

    def __init__(self, warmup: int) -> None:
        self.warmup = int(warmup)

    def __call__(self, steps_done: int) -> float:
        return 1.0 if self.warmup <= 0 else min(1.0, (steps_done + 1) / self.warmup)


def build_scheduler(
    optimizer: torch.optim.Optimizer, cfg: OptimConfig, total_steps: int | None = None
) -> torch.optim.lr_scheduler.LambdaLR:
    """Constant schedule after cfg.effective_warmup(total_steps) linear warm-up steps."""
    return torch.optim.lr_scheduler.LambdaLR(optimizer, WarmupConstant(cfg.effective_warmup(total_steps)))
