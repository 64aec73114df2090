"""DexTacWAM in PyTorch (ROS-free): tactile encoder + compressor, world model, action expert, chunk predictor.

The names below load on first use (PEP 562), so a process that only reads configs (the bring-up deciding
which nodes to start) imports `dextacwam_ros.model.config` without torch."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_WHERE = {
    "CheckpointInfo": "checkpoint", "load_checkpoint": "checkpoint", "save_checkpoint": "checkpoint",
    "COMPRESSOR_VARIANTS": "config", "ModelConfig": "config", "config_from_dict": "config", "load_model_config": "config",
    "DexTacWAM": "dextacwam", "build_model": "dextacwam",
    "CheckpointError": "errors", "ModelConfigError": "errors", "ModelError": "errors", "NormStatsError": "errors",
    "ObservationError": "errors",
    "training_losses": "losses",
    "NormStats": "norm_stats",
    "Observation": "observation",
    "ChunkPredictor": "predictor", "ChunkResult": "predictor", "flow_sigmas": "predictor",
}

__all__ = [
    "COMPRESSOR_VARIANTS",
    "CheckpointError",
    "CheckpointInfo",
    "ChunkPredictor",
    "ChunkResult",
    "DexTacWAM",
    "ModelConfig",
    "ModelConfigError",
    "ModelError",
    "NormStats",
    "NormStatsError",
    "Observation",
    "ObservationError",
    "build_model",
    "config_from_dict",
    "flow_sigmas",
    "load_checkpoint",
    "load_model_config",
    "save_checkpoint",
    "training_losses",
]
assert set(__all__) == set(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


if TYPE_CHECKING:
    from dextacwam_ros.model.checkpoint import CheckpointInfo, load_checkpoint, save_checkpoint
    from dextacwam_ros.model.config import COMPRESSOR_VARIANTS, ModelConfig, config_from_dict, load_model_config
    from dextacwam_ros.model.dextacwam import DexTacWAM, build_model
    from dextacwam_ros.model.errors import CheckpointError, ModelConfigError, ModelError, NormStatsError, ObservationError
    from dextacwam_ros.model.losses import training_losses
    from dextacwam_ros.model.norm_stats import NormStats
    from dextacwam_ros.model.observation import Observation
    from dextacwam_ros.model.predictor import ChunkPredictor, ChunkResult, flow_sigmas
