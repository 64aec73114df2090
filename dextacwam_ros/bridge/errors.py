"""Errors of the bridge's configuration and wire data; each message names its source."""

from __future__ import annotations


class BridgeConfigError(ValueError):
    """A bridge parameter, route or Zenoh configuration that cannot work."""


class BridgeWireError(ValueError):
    """A message from Zenoh that is not what its key declares (dropped, counted, diagnosed)."""
