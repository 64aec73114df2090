"""Exceptions raised by the training engine (dextacwam_ros.train)."""

from __future__ import annotations


class TrainError(Exception):
    """Base class of every error raised by dextacwam_ros.train."""


class TrainConfigError(TrainError, ValueError):
    """A StageSpec / OptimConfig field is invalid, or a stage selects no (or unknown) parameters."""


class UnsupportedFeatureError(TrainError):
    """A requested option (e.g. gradient checkpointing) is not supported by the model passed in."""


class LossError(TrainError):
    """loss_fn returned no "total" entry, a non-scalar, or a non-finite value."""


class DistributedError(TrainError):
    """The torchrun environment (RANK / WORLD_SIZE / LOCAL_RANK) is incomplete or inconsistent."""


class CheckpointWriteError(TrainError):
    """A training checkpoint could not be written (the previous one is left intact)."""


class TrainCheckpointError(TrainError):
    """A training checkpoint directory is incomplete, unreadable or not in this engine's format."""


class ResumeMismatchError(TrainCheckpointError):
    """A checkpoint belongs to another model config, layout, stage, world size or parameter set.

    `field` names the first differing field (e.g. "dit.num_layers", "layout.action_layout", "world_size").
    """

    def __init__(self, message: str, field: str) -> None:
        super().__init__(message)
        self.field = field
