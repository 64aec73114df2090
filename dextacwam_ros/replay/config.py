"""Replay parameters, remap rules and the QoS chosen per message type."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from dextacwam_ros.replay.errors import ReplayConfigError

# Large sensor messages: reliable keep-last (with Fast DDS LARGE_DATA this is the
# low-latency choice; BEST_EFFORT over UDP lost most large messages, REFERENCE.md D).
_SENSOR_TYPES = {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/PointCloud2"}
_LATCHED_TOPICS = {"/tf_static"}


@dataclass(frozen=True)
class QosSpec:
    """ROS-free description of a QoS profile (reliable/best_effort, depth, volatile/transient_local)."""

    reliability: str = "reliable"
    depth: int = 10
    durability: str = "volatile"


def qos_for(topic: str, msgtype: str) -> QosSpec:
    """The QoS the replay publishes a topic with."""
    if topic in _LATCHED_TOPICS:
        return QosSpec(depth=1, durability="transient_local")
    if msgtype in _SENSOR_TYPES:
        return QosSpec(depth=30)  # ~1 s: a subscriber that falls behind briefly is not overwritten
    return QosSpec(depth=50)


def parse_remap(rules: Iterable[str]) -> dict[str, str]:
    """['/a:=/b', ...] (or '/a:/b') -> {'/a': '/b'}."""
    out: dict[str, str] = {}
    for rule in rules:
        rule = rule.strip()
        if not rule:
            continue
        src, sep, dst = rule.partition(":=")
        if not sep:
            src, sep, dst = rule.partition(":")
        if not sep or not src.startswith("/") or not dst.startswith("/"):
            raise ReplayConfigError(f"remap rule {rule!r}: expected '/from:=/to' with absolute topic names")
        if src in out:
            raise ReplayConfigError(f"remap rule {rule!r}: {src} is remapped twice")
        out[src] = dst
    return out


@dataclass(frozen=True)
class ReplayConfig:
    """What to replay and how."""

    rate: float = 1.0
    loop: bool = False
    start_offset_s: float = 0.0
    topics: tuple[str, ...] = ()  # empty: every topic of the bag
    remap: Mapping[str, str] = field(default_factory=dict)
    restamp: bool = True
    publish_clock: bool = False

    def __post_init__(self) -> None:
        if not (self.rate > 0.0) or self.rate > 1000.0:
            raise ReplayConfigError(f"rate must be in (0, 1000], got {self.rate}")
        if self.start_offset_s < 0.0:
            raise ReplayConfigError(f"start_offset_s must be >= 0, got {self.start_offset_s}")

    def select(self, bag_topics: Mapping[str, str]) -> dict[str, str]:
        """Input topic -> output topic for the topics to replay (validated against the bag)."""
        chosen = list(self.topics) if self.topics else sorted(bag_topics)
        missing = [t for t in chosen if t not in bag_topics]
        if missing:
            raise ReplayConfigError(f"topics {missing} are not in the bag (it has {sorted(bag_topics)})")
        unused = [s for s in self.remap if s not in chosen]
        if unused:
            raise ReplayConfigError(f"remap sources {unused} are not among the replayed topics")
        out = {t: self.remap.get(t, t) for t in chosen}
        dup = sorted({o for o in out.values() if list(out.values()).count(o) > 1})
        if dup:
            raise ReplayConfigError(f"remapping sends several topics to {dup}")
        return out
