"""clean_shm_zombies removes the shared-memory files a killed DDS process left, and only those."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dextacwam_ros.ros_env import clean_shm_zombies

SHM = Path("/dev/shm")
NODE = ("import rclpy, time; rclpy.init(); n = rclpy.create_node('shm_probe'); "
        "p = n.create_publisher(__import__('std_msgs.msg', fromlist=['String']).String, 'shm_probe', 10); "
        "print('up', flush=True); time.sleep(600)")


def _fastdds_files() -> set[str]:
    return {p.name for p in SHM.glob("fastdds_*")}


@pytest.mark.skipif(not SHM.is_dir(), reason="no /dev/shm")
def test_files_of_a_killed_participant_are_removed_and_a_live_ones_kept():
    before = _fastdds_files()
    procs = [subprocess.Popen([sys.executable, "-c", NODE], stdout=subprocess.PIPE, text=True, env=os.environ.copy())
             for _ in range(2)]
    live, killed = procs
    try:
        for p in procs:
            assert p.stdout.readline().strip() == "up"
        time.sleep(1.0)
        theirs = _fastdds_files() - before
        assert theirs, "the participants created no shared-memory files"
        killed.send_signal(signal.SIGKILL)
        killed.wait(10)
        assert _fastdds_files() - before == theirs  # nothing cleans up after a SIGKILL by itself
        summary = clean_shm_zombies()
        assert "cleaned" in summary, summary
        left = _fastdds_files() - before
        assert left and left < theirs, (summary, sorted(theirs), sorted(left))  # the dead one's files went
        # the live participant is left alone, and nothing else is a zombie now
        assert live.poll() is None
        again = clean_shm_zombies()
        assert "0 zombie ports cleaned" in again and "0 zombie segments cleaned" in again, again
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
