"""Exceptions of the ROS-free replay logic."""

from __future__ import annotations


class ReplayError(Exception):
    """Base class of replay errors."""


class ReplayConfigError(ReplayError, ValueError):
    """A replay parameter is invalid (rate, offset, topic selection, remap rule)."""


class ReplayMessageError(ReplayError, ValueError):
    """One message of the bag cannot be replayed as recorded (e.g. too short for the header it should
    start with); the message names the bag, the topic and the message's index. Counted and skipped."""
