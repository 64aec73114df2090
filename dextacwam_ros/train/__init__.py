"""Training engine for the three DexTacWAM stages: one loop, AdamW + warm-up, DDP, atomic checkpoints.

The stage-specific parts (trainable sub-modules, loss, data) come in through a StageSpec; see
engine.run_stage. Checkpoint layout and resume: checkpoints. torchrun: distributed.
"""

from __future__ import annotations

from dextacwam_ros.train.checkpoints import (
    Progress,
    latest_checkpoint,
    list_checkpoints,
    load_training_checkpoint,
    resume,
    save_training_checkpoint,
    stage_dir,
    step_dir,
)
from dextacwam_ros.train.distributed import (
    DistInfo,
    all_reduce_mean,
    barrier,
    dataset_index,
    init_distributed,
    rank_sample_indices,
    shutdown,
    wrap_model,
)
from dextacwam_ros.train.engine import (
    BatchSource,
    LossFn,
    StageResult,
    StageSpec,
    enable_gradient_checkpointing,
    resolve_precision,
    run_stage,
    select_trainable,
)
from dextacwam_ros.train.errors import (
    CheckpointWriteError,
    DistributedError,
    LossError,
    ResumeMismatchError,
    TrainCheckpointError,
    TrainConfigError,
    TrainError,
    UnsupportedFeatureError,
)
from dextacwam_ros.train.metrics import MetricsLogger, read_metrics
from dextacwam_ros.train.optim import OptimConfig, build_optimizer, build_scheduler, paper_optim, param_groups

__all__ = [
    "BatchSource",
    "CheckpointWriteError",
    "DistInfo",
    "DistributedError",
    "LossError",
    "LossFn",
    "MetricsLogger",
    "OptimConfig",
    "Progress",
    "ResumeMismatchError",
    "StageResult",
    "StageSpec",
    "TrainCheckpointError",
    "TrainConfigError",
    "TrainError",
    "UnsupportedFeatureError",
    "all_reduce_mean",
    "barrier",
    "build_optimizer",
    "build_scheduler",
    "dataset_index",
    "enable_gradient_checkpointing",
    "init_distributed",
    "latest_checkpoint",
    "list_checkpoints",
    "load_training_checkpoint",
    "paper_optim",
    "param_groups",
    "rank_sample_indices",
    "read_metrics",
    "resolve_precision",
    "resume",
    "run_stage",
    "save_training_checkpoint",
    "select_trainable",
    "shutdown",
    "stage_dir",
    "step_dir",
    "wrap_model",
]
