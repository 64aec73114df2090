"""Observation: the model-space inputs of one chunk prediction, validated at the boundary."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dextacwam_ros.model.config import ModelConfig
from dextacwam_ros.model.errors import ObservationError


def as_float_tensor(name: str, value: Any, shape: tuple[int, ...]) -> torch.Tensor:
    """Check a float tensor/array's presence, dtype, shape and finiteness; raise ObservationError naming it."""
    if value is None:
        raise ObservationError(f"{name}: missing; expected float tensor of shape {list(shape)}")
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(value)
    if not isinstance(value, torch.Tensor):
        raise ObservationError(f"{name}: expected a torch.Tensor or numpy array, got {type(value).__name__}")
    if not value.is_floating_point():
        raise ObservationError(f"{name}: dtype {value.dtype}; expected a float dtype, shape {list(shape)}")
    if tuple(value.shape) != shape:
        raise ObservationError(f"{name}: shape {list(value.shape)}; expected {list(shape)}")
    if not torch.isfinite(value).all():
        n_bad = int((~torch.isfinite(value)).sum())
        raise ObservationError(f"{name}: {n_bad} non-finite value(s) (NaN/inf); expected all finite")
    return value


def as_uint8_tensor(name: str, value: Any, shape: tuple[int, ...]) -> torch.Tensor:
    """Check a uint8 image tensor/array's presence, dtype and shape; raise ObservationError naming it."""
    if value is None:
        raise ObservationError(f"{name}: missing; expected uint8 tensor of shape {list(shape)}")
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(np.ascontiguousarray(value))
    if not isinstance(value, torch.Tensor):
        raise ObservationError(f"{name}: expected a torch.Tensor or numpy array, got {type(value).__name__}")
    if value.dtype != torch.uint8:
        raise ObservationError(f"{name}: dtype {value.dtype}; expected torch.uint8, shape {list(shape)}")
    if len(value.shape) != len(shape) or any(s != -1 and v != s for v, s in zip(value.shape, shape, strict=True)):
        want = ["N" if s == -1 else s for s in shape]
        raise ObservationError(f"{name}: shape {list(value.shape)}; expected {want}")
    return value


@dataclass
class Observation:
    """Latent memory of the visual views, compressed (or per-finger) tactile latents, state, task."""

    visual: Any  # [V_v, C, T_mem, h, w] float; the last memory slot is the current frame
    # [V_t, C, T_lat, h, w] float; V_t = 2 hands (or 10 fingertips when uncompressed). A vision-only model
    # (tactile_mode "none", V_t = 0) takes None or an empty [0, C, T_lat, h, w] and refuses any tactile latent.
    tactile: Any
    state: Any  # [action_dim] state token in the action layout (core.preprocess.state_token_row), normalised
    task: Any = 0  # int task id, or a precomputed text embedding [L_txt, caption_channels]

    def validated(self, cfg: ModelConfig) -> Observation:
        """Return a copy with torch tensors, after checking every field against cfg."""
        c = cfg.latent_channels
        h, w = cfg.latent_hw
        visual = as_float_tensor("visual", self.visual, (cfg.num_visual_views, c, cfg.memory_frames, h, w))
        tactile = self._tactile(cfg)
        state = as_float_tensor("state", self.state, (cfg.action_dim,))
        task = self.task
        if isinstance(task, (bool, np.bool_)):
            raise ObservationError("task: got a bool; expected an int task id or a text embedding tensor")
        if isinstance(task, (int, np.integer)):
            if not 0 <= int(task) < cfg.dit.num_tasks:
                raise ObservationError(f"task: id {int(task)} out of range [0, {cfg.dit.num_tasks})")
            task = int(task)
        else:
            if isinstance(task, (torch.Tensor, np.ndarray)) and len(task.shape) == 2:
                shape = (int(task.shape[0]), cfg.dit.caption_channels)
            else:
                shape = (-1, cfg.dit.caption_channels)
            if shape[0] < 1:
                raise ObservationError(f"task: text embedding has no tokens; expected [L>=1, {shape[1]}]")
            try:
                task = as_float_tensor("task", task, shape)
            except ObservationError as exc:
                raise ObservationError(f"{exc} (text embedding [L_txt, {cfg.dit.caption_channels}])") from None
        return Observation(visual=visual, tactile=tactile, state=state, task=task)

    def _tactile(self, cfg: ModelConfig) -> torch.Tensor:
        """The tactile latents as a tensor; for a vision-only model the empty segment [0, C, T_lat, h, w]."""
        h, w = cfg.latent_hw
        shape = (cfg.num_tactile_views, cfg.latent_channels, cfg.t_lat, h, w)
        if not cfg.has_tactile:
            t = self.tactile
            if t is None:
                return torch.zeros(shape)
            n = len(t) if isinstance(t, (torch.Tensor, np.ndarray)) and len(t.shape) else None
            if n != 0:  # a tactile input given to a model that has no tactile views is refused, never dropped
                got = list(t.shape) if isinstance(t, (torch.Tensor, np.ndarray)) else type(t).__name__
                raise ObservationError(f"tactile: {got}; this model has no tactile views (tactile_mode 'none'): "
                                       "expected None (or an empty [0, ...] tensor)")
        return as_float_tensor("tactile", self.tactile, shape)
