"""Exceptions of the ROS-free core, each naming the field and what was expected."""

from __future__ import annotations


class CoreError(ValueError):
    """Base class of every error raised by dextacwam_ros.core."""


class ParamError(CoreError):
    """A parameter is missing, unknown, of the wrong type or out of range."""


class InputError(CoreError):
    """An input array or value has the wrong shape, dtype or contents."""


class ChunkRejected(CoreError):
    """A chunk failed validation; `reason_code` is a stable RejectReason string."""

    def __init__(self, reason_code: str, detail: str) -> None:
        super().__init__(f"chunk rejected ({reason_code}): {detail}")
        self.reason_code = reason_code
        self.detail = detail


class PoseUnavailable(CoreError):
    """No pose can be given for the requested time; `reason` is NO_DATA, GAP_TOO_LARGE or OUTSIDE_RANGE."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"pose unavailable ({reason}): {detail}")
        self.reason = reason
        self.detail = detail
