"""Bags -> training dataset: aligned 30 Hz episodes, action/state rows, flow targets, stats, split, latent cache.

Build: `build_dataset(bags, out_dir, BuildParams(...))` or `dextacwam-dataset build BAG... -o OUT`.
Read: `DatasetStore(out_dir)` -> episodes (memmapped arrays), window index, chunks, stats.
Latents: `dextacwam_ros.dataset.latents` (torch needed only there). Format: docs/training.md.
"""

from __future__ import annotations

from dextacwam_ros.dataset.build import build_dataset, compute_stats
from dextacwam_ros.dataset.chunks import (
    ActionChunk,
    action_chunk,
    action_chunks,
    ee_poses_from_state,
    future_indices,
    memory_indices,
    window_anchors,
)
from dextacwam_ros.dataset.config import BuildParams, WindowSpec
from dextacwam_ros.dataset.errors import (
    BadMessageError,
    BagInputError,
    BuildConfigError,
    DatasetError,
    EpisodeTooShortError,
    ImageSizeError,
    JointNameError,
    LatentCacheError,
    LayoutMismatchError,
    ManifestError,
    MissingStreamError,
    NonFiniteError,
    SchemaVersionError,
    StaleLatentCacheError,
    StreamGapError,
)
from dextacwam_ros.dataset.manifest import SCHEMA_NAME, SCHEMA_VERSION, layout_hash, read_manifest
from dextacwam_ros.dataset.stats import DatasetStats, KeyStats
from dextacwam_ros.dataset.store import DatasetStore, EpisodeView, Window

__all__ = [
    "ActionChunk",
    "BadMessageError",
    "BagInputError",
    "BuildConfigError",
    "BuildParams",
    "DatasetError",
    "DatasetStats",
    "DatasetStore",
    "EpisodeTooShortError",
    "EpisodeView",
    "ImageSizeError",
    "JointNameError",
    "KeyStats",
    "LatentCacheError",
    "LayoutMismatchError",
    "ManifestError",
    "MissingStreamError",
    "NonFiniteError",
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "SchemaVersionError",
    "StaleLatentCacheError",
    "StreamGapError",
    "Window",
    "WindowSpec",
    "action_chunk",
    "action_chunks",
    "build_dataset",
    "compute_stats",
    "ee_poses_from_state",
    "future_indices",
    "layout_hash",
    "memory_indices",
    "read_manifest",
    "window_anchors",
]
