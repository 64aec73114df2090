"""Replay parameters, remap rules and the QoS chosen per message type."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from dextacwam_ros.core.params import param
from dextacwam_ros.replay.errors import ReplayConfigError

# Large sensor messages: reliable keep-last (with Fast DDS LARGE_DATA this is the
# low-latency choice; BEST_EFFORT over UDP lost most large messages, measured).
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
    loops: int = 0  # with loop: stop after this many passes (0: until stopped)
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
        if self.loops < 0:
            raise ReplayConfigError(f"loops must be >= 0, got {self.loops}")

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


@dataclass
class ReplayParams:
    """bag_replay ROS parameters (core.params): what to replay (-> ReplayConfig) and how the node runs."""

    bag: str = param("", "bag directory or .mcap/.db3 file (required)")
    rate: float = param(1.0, "playback speed factor")
    loop: bool = param(False, "restart at the end (stamps keep moving forward when restamping)")
    loops: int = param(0, "with loop: stop after this many passes of the bag (0: until stopped)")
    start_offset_s: float = param(0.0, "skip this many seconds at the bag's start")
    topics: list[str] = param([""], "topics to replay (empty: all)")
    remap: list[str] = param([""], "remap rules '/from:=/to'")
    restamp: bool = param(True, "header.stamp := the replay clock (the original stays in the bag)")
    publish_clock: bool = param(False, "publish rosgraph_msgs/Clock on /clock")
    clock_rate_hz: float = param(100.0, "/clock publish rate")
    progress_period_s: float = param(2.0, "seconds between progress log lines")
    start_delay_s: float = param(1.0, "wait this long for discovery before the first message")
    wait_for_subscribers_s: float = param(0.0, "before starting, wait up to this long until every topic has a subscriber")
    report_path: str = param("", "write the lateness report as JSON here (optional)")
    late_threshold_ms: float = param(5.0, "lateness counted as late in the report")
    drain_timeout_s: float = param(2.0, "at the end, wait this long for subscribers to acknowledge")
    layout_file: str = param("", "layout YAML (for the recording rate)")

    def check(self) -> None:
        if not self.bag:
            raise ReplayConfigError("parameter 'bag' is required (--ros-args -p bag:=path/to/bag)")

    def config(self) -> ReplayConfig:
        """The ROS-free replay configuration (validated)."""
        return ReplayConfig(rate=self.rate, loop=self.loop, loops=self.loops, start_offset_s=self.start_offset_s,
                            topics=tuple(t for t in self.topics if t), remap=parse_remap(self.remap),
                            restamp=self.restamp, publish_clock=self.publish_clock)
