"""Test session setup: an isolated ROS domain per run, DDS kept on localhost."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from dextacwam_ros.ros_env import configure_ros_env  # noqa: E402

# One ROS_DOMAIN_ID per test run (0..101 are valid with default ports; stay in 1..100).
configure_ros_env(domain_id=int(os.environ.get("DEXTACWAM_TEST_DOMAIN", 1 + os.getpid() % 100)))
