"""Exceptions raised by msg_adapters: one class per message family, all ValueErrors."""

from __future__ import annotations


class MsgAdapterError(ValueError):
    """A message does not match what the adapter expects."""


class ImageFormatError(MsgAdapterError):
    """An Image/CompressedImage has an unsupported encoding or inconsistent size fields."""


class JointStateError(MsgAdapterError):
    """A JointState is missing, duplicates or has non-finite values for requested joints."""


class PoseFormatError(MsgAdapterError):
    """A pose/transform message is non-finite or holds an invalid rotation."""


class ChunkFormatError(MsgAdapterError):
    """The pair of action-chunk trajectory messages is inconsistent or invalid."""


class ArrayFormatError(MsgAdapterError):
    """A MultiArray's layout does not match its data."""


class DiagnosticFormatError(MsgAdapterError):
    """A diagnostic status has an unknown level or malformed key/values."""


class StampError(MsgAdapterError):
    """A header stamp is zero, negative, not normalised, or outside the window around now."""


def where(source: str, msg: object | None = None) -> str:
    """Label for error messages: the given source (topic), else the header's frame_id."""
    if source:
        return repr(source)
    header = getattr(msg, "header", None)
    frame = getattr(header, "frame_id", "") if header is not None else ""
    return f"frame {frame!r}" if frame else "message"
