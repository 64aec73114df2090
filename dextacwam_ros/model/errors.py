"""Exceptions raised by the DexTacWAM model package."""

from __future__ import annotations


class ModelError(Exception):
    """Base class of every error raised by dextacwam_ros.model."""


class ModelConfigError(ModelError, ValueError):
    """A model config file or field is missing, unknown or inconsistent."""


class ObservationError(ModelError, ValueError):
    """An observation tensor has the wrong shape, dtype or non-finite values, or a view is missing."""


class CheckpointError(ModelError):
    """A checkpoint file is not safetensors, or its config/tensors do not match the model."""


class NormStatsError(ModelError, ValueError):
    """Normalisation statistics are missing, mis-shaped, non-finite or have q99 < q01."""
