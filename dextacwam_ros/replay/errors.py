"""Exceptions of the ROS-free replay logic."""

from __future__ import annotations


class ReplayError(Exception):
    """Base class of replay errors."""


class ReplayConfigError(ReplayError, ValueError):
    """A replay parameter is invalid (rate, offset, topic selection, remap rule)."""
