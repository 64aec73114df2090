"""Bag reading and writing: rosbag2 (MCAP, sqlite3, zstd-compressed) and bare .mcap/.db3 files; rosbags-decoded or raw CDR."""

from __future__ import annotations

from dextacwam_ros.bagio.errors import (
    BagCorruptError,
    BagDecodeError,
    BagError,
    BagFormatError,
    BagNotFoundError,
    BagSchemaWarning,
    BagWriteError,
)
from dextacwam_ros.bagio.reader import BagReader, open_bag
from dextacwam_ros.bagio.records import BagMessage, TopicInfo
from dextacwam_ros.bagio.writer import BagWriter

__all__ = [
    "BagCorruptError", "BagDecodeError", "BagError", "BagFormatError", "BagMessage", "BagNotFoundError",
    "BagReader", "BagSchemaWarning", "BagWriteError", "BagWriter", "TopicInfo", "open_bag",
]
