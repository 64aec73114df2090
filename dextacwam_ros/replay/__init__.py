"""ROS-free bag replay: configuration, timeline, CDR restamping, lateness statistics and the player loop."""

from __future__ import annotations

from dextacwam_ros.replay.config import QosSpec, ReplayConfig, ReplayParams, parse_remap, qos_for
from dextacwam_ros.replay.errors import ReplayConfigError, ReplayError, ReplayMessageError
from dextacwam_ros.replay.player import Player, Progress
from dextacwam_ros.replay.stamps import has_leading_header, read_stamp_ns, with_stamp_ns
from dextacwam_ros.replay.stats import LatenessStats
from dextacwam_ros.replay.timeline import Timeline, make_timeline

__all__ = ["LatenessStats", "Player", "Progress", "QosSpec", "ReplayConfig", "ReplayConfigError", "ReplayError",
           "ReplayMessageError", "ReplayParams",
           "Timeline", "has_leading_header", "make_timeline", "parse_remap", "qos_for", "read_stamp_ns", "with_stamp_ns"]
