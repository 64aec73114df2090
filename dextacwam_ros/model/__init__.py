"""DexTacWAM in PyTorch (ROS-free): tactile encoder + compressor, world model, action expert, chunk predictor.

The names below load on first use (PEP 562), so a process that only reads configs (the bring-up deciding
which nodes to start) imports `dextacwam_ros.model.config` without torch."""

from __future__ import annotations

import importlib
from typing import Any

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

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))

