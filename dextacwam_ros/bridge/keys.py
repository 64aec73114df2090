"""ROS 2 topic names <-> Zenoh key expressions, with zenoh-bridge-ros2dds's convention.

The key of a topic is its fully qualified name without the leading '/', under the bridge's
namespace when one is set: `/dextacwam/action_chunk` -> `dextacwam/action_chunk`, and with
namespace `/lab1` -> `lab1/dextacwam/action_chunk`. The reverse strips the namespace again. A
bridge of this package and `zenoh-bridge-ros2dds` configured with the same namespace therefore
use the same keys for the same topics, and a plain Zenoh application sees every topic under it.
"""

from __future__ import annotations

import re

from dextacwam_ros.bridge.errors import BridgeConfigError

# ROS 2 name tokens: alphanumerics and underscores, not starting with a digit (rcl's rules); this
# also keeps every Zenoh wildcard and special character ('*', '$', '?', '#', '@') out of the keys.
_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _tokens(name: str, what: str) -> list[str]:
    if not name.startswith("/"):
        raise BridgeConfigError(f"{what} {name!r}: must be a fully qualified ROS name starting with '/'")
    parts = name[1:].split("/")
    if name != "/" and (not all(parts) or not all(_TOKEN.match(p) for p in parts)):
        raise BridgeConfigError(f"{what} {name!r}: every '/'-separated token must match [A-Za-z_][A-Za-z0-9_]*")
    return [] if name == "/" else parts


def check_namespace(namespace: str) -> str:
    """The namespace normalised ('/' or '/a/b', no trailing '/'); BridgeConfigError if invalid."""
    ns = namespace.rstrip("/") or "/"
    _tokens(ns, "namespace")
    return ns


def topic_to_key(topic: str, namespace: str = "/") -> str:
    """`/a/b` -> `a/b`, or `<ns>/a/b` under namespace `/<ns>`."""
    parts = _tokens(topic, "topic")
    if not parts:
        raise BridgeConfigError("topic '/': not a topic name")
    return "/".join(_tokens(check_namespace(namespace), "namespace") + parts)


def key_to_topic(key: str, namespace: str = "/") -> str | None:
    """The topic a key stands for under the namespace, or None when the key is outside it or not
    a valid topic key (a key from elsewhere on the Zenoh network)."""
    ns = check_namespace(namespace)
    prefix = "" if ns == "/" else ns[1:] + "/"
    if not key.startswith(prefix):
        return None
    topic = "/" + key[len(prefix):]
    try:
        _tokens(topic, "topic")
    except BridgeConfigError:
        return None
    return topic if topic != "/" else None


def namespace_scope(namespace: str = "/") -> str:
    """The key expression that covers every key under the namespace (what the bridge listens to)."""
    ns = check_namespace(namespace)
    return "**" if ns == "/" else ns[1:] + "/**"


def liveliness_key(namespace: str, side: str) -> str:
    """The liveliness token a bridge holds while it runs: `<ns>/dextacwam_bridge/<side>`."""
    if not _TOKEN.match(side):
        raise BridgeConfigError(f"side name {side!r}: must match [A-Za-z_][A-Za-z0-9_]*")
    return topic_to_key(f"/dextacwam_bridge/{side}", namespace)
