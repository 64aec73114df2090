"""Exceptions raised by the checkpoint converter."""

from __future__ import annotations


class ConvertError(Exception):
    """An upstream artefact cannot be read safely, or does not map onto the project's model; names the file/key."""
