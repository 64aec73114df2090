"""DexTacWAM in PyTorch (ROS-free): tactile encoder + compressor, world model, action expert, chunk predictor."""

from __future__ import annotations

from dextacwam_ros.model.checkpoint import CheckpointInfo, load_checkpoint, save_checkpoint
from dextacwam_ros.model.config import COMPRESSOR_VARIANTS, ModelConfig, config_from_dict, load_model_config
from dextacwam_ros.model.dextacwam import DexTacWAM, build_model
from dextacwam_ros.model.errors import (
    CheckpointError,
    ModelConfigError,
    ModelError,
    NormStatsError,
    ObservationError,
)
from dextacwam_ros.model.losses import training_losses
from dextacwam_ros.model.norm_stats import NormStats
from dextacwam_ros.model.observation import Observation
from dextacwam_ros.model.predictor import ChunkPredictor, ChunkResult, flow_sigmas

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
