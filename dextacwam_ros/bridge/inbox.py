"""Per-key queues between the Zenoh receive callbacks and the bridge's publishing worker: the project's
one keep-last mailbox (core.mailbox; an image key has depth 1, a reliable key its QoS depth)."""

from __future__ import annotations

from dextacwam_ros.core.mailbox import Mailbox as Inbox

__all__ = ["Inbox"]
