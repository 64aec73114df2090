"""Synthetic visuo-tactile robot recorder: seeded bimanual episodes (handover, handover_touch, wipe) written as rosbag2 MCAP."""

from __future__ import annotations

from dextacwam_ros.recorder.episode import EpisodeBag, episode_topics, make_episode_bag, make_test_bag, tactile_compressed_topic
from dextacwam_ros.recorder.scenario import TASKS, EpisodeParams, draw_params, touch_reaction

__all__ = ["TASKS", "EpisodeBag", "EpisodeParams", "draw_params", "episode_topics", "make_episode_bag", "make_test_bag",
           "tactile_compressed_topic", "touch_reaction"]
