"""Test session setup: an isolated ROS domain per run, DDS kept on localhost."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# MuJoCo picks its GL backend when first imported: headless EGL, as dextacwam_ros.sim sets it, also for a test
# module that imports mujoco before the sim package (GLFW with no display cannot render, and its failed
# context then aborts the next renderer in the same process)
os.environ.setdefault("MUJOCO_GL", "egl")

from dextacwam_ros.ros_env import clean_shm_zombies, configure_ros_env  # noqa: E402

# One ROS_DOMAIN_ID per test run (0..101 are valid with default ports; stay in 1..100).
configure_ros_env(domain_id=int(os.environ.get("DEXTACWAM_TEST_DOMAIN", 1 + os.getpid() % 100)))


def pytest_sessionstart(session):
    """Shared-memory files of DDS processes that were killed (earlier runs, a crashed stack) can leave a
    new participant without shared-memory transport, and the stack tests' nodes then receive no images."""
    print(f"fastdds shm clean: {clean_shm_zombies()}")


def pytest_configure(config):
    config.addinivalue_line("markers", "bench: a timing benchmark with thresholds (rates, delays, idle ticks); "
                            "skipped unless selected with -m bench")


def pytest_collection_modifyitems(config, items):
    """Timing thresholds depend on the machine's load: they run only when asked for (-m bench)."""
    if "bench" in (config.getoption("-m") or ""):
        return
    import pytest

    skip = pytest.mark.skip(reason="timing benchmark: run with -m bench")
    for item in items:
        if "bench" in item.keywords:
            item.add_marker(skip)
