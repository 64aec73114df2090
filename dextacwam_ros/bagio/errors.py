"""Exceptions raised by dextacwam_ros.bagio; every message names the file (and offset where known)."""

from __future__ import annotations


class BagError(Exception):
    """Base class of bag reading/writing errors."""


class BagNotFoundError(BagError, FileNotFoundError):
    """The bag path does not exist or holds no bag files."""


class BagFormatError(BagError):
    """The bag is valid but uses something this reader does not handle, or its metadata is invalid."""


class BagCorruptError(BagError):
    """The file is truncated or damaged; the message names the file and byte offset."""

    def __init__(self, path: object, offset: int | None, detail: str) -> None:
        self.path = str(path)
        self.offset = offset
        self.detail = detail
        where = f" at byte offset {offset}" if offset is not None else ""
        super().__init__(f"{self.path}: {detail}{where}")


class BagDecodeError(BagError):
    """A message's CDR bytes do not match its type."""


class BagWriteError(BagError):
    """A message could not be written (unknown type, bad arguments, closed writer)."""


class BagSchemaWarning(UserWarning):
    """Reading goes on, but not as recorded: the installed definition replaces a broken embedded one, or
    metadata.yaml disagrees with the storage. The message names the file, topic and type."""
