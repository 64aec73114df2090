"""Exceptions of dextacwam_ros.dataset: every message names the bag, the topic and the header stamp it is about."""

from __future__ import annotations

from pathlib import Path


def format_stamp(stamp_ns: int) -> str:
    """Header stamp in seconds with all nine decimals, e.g. '1765584000.033333333 s'."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return f"{sec}.{nsec:09d} s"


class DatasetError(Exception):
    """Base class: building, reading or caching a dataset failed. `bag`, `topic`, `stamp_ns` name the source."""

    def __init__(
        self, detail: str, bag: str | Path | None = None, topic: str | None = None, stamp_ns: int | None = None
    ) -> None:
        self.detail = detail
        self.bag = str(bag) if bag is not None else None
        self.topic = topic
        self.stamp_ns = None if stamp_ns is None else int(stamp_ns)
        where = []
        if self.bag:
            where.append(self.bag)
        if topic:
            where.append(f"topic {topic}")
        if self.stamp_ns is not None:
            where.append(f"stamp {format_stamp(self.stamp_ns)}")
        super().__init__(f"{': '.join(where)}: {detail}" if where else detail)


class BagInputError(DatasetError):
    """The bag cannot be opened or read (missing, damaged, unsupported storage)."""


class MissingStreamError(DatasetError):
    """A stream the dataset needs (camera, fingertip, joint states, EE pose/command, hand command, wrench) is absent."""


class JointNameError(DatasetError):
    """A JointState does not carry the layout's joint names (missing or duplicated names)."""


class NonFiniteError(DatasetError):
    """NaN or Inf in a value that feeds the state or the actions."""


class BadMessageError(DatasetError):
    """A message does not decode or is invalid (unsupported image encoding, non-unit quaternion, ...)."""


class ImageSizeError(DatasetError):
    """An image stream changes its size within the episode."""


class StreamGapError(DatasetError):
    """A stream has no message for more consecutive frames than the gap limit allows."""


class EpisodeTooShortError(DatasetError):
    """The aligned episode (or segment) is shorter than one training window."""


class BuildConfigError(DatasetError):
    """Bad builder parameters or output location."""


class ManifestError(DatasetError):
    """The dataset manifest is missing, unreadable or inconsistent with the shards."""


class SchemaVersionError(ManifestError):
    """The manifest was written with another schema (name or version) than this code reads."""


class LayoutMismatchError(ManifestError):
    """The dataset was built for another layout (params/layout.yaml) than the one in use."""


class LatentCacheError(DatasetError):
    """A latent cache is missing, incomplete or its encoder output is invalid."""


class StaleLatentCacheError(LatentCacheError):
    """A latent cache was computed by another encoder (identity string) or from other episode content."""
