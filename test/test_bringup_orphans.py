"""A bring-up that dies without cleaning up (SIGKILL, a crashed test harness) takes its nodes with it:
each child asked the kernel for SIGTERM on its parent's death (nodes/runner.py), so no orphaned node
keeps publishing commands on the domain."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.timeout(300)

PARENT = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from dextacwam_ros.bringup import Bringup
    from dextacwam_ros.layout import params_dir
    b = Bringup(params_dir() / "stack.yaml", Path(sys.argv[1]), domain_id=int(sys.argv[2]))
    c = b.start("executor_node")
    print(c.proc.pid, flush=True)
    time.sleep(600)  # killed by the test
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by init) counts as gone
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_nodes_stop_when_the_bringup_is_killed(tmp_path):
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(tmp_path / "logs"), os.environ["ROS_DOMAIN_ID"]],
                              cwd=ROOT, stdout=subprocess.PIPE, text=True)
    child = 0
    try:
        child = int(parent.stdout.readline())
        log = tmp_path / "logs" / "executor_node.log"
        t0 = time.monotonic()  # up and logging (past rclpy.init and the prctl) before the parent is killed
        while "[executor_node]" not in (log.read_text(errors="replace") if log.exists() else ""):
            assert _alive(child), f"executor_node exited early:\n{log.read_text(errors='replace')[-2000:]}"
            assert time.monotonic() - t0 < 180, "executor_node never logged (liveness bound)"
            time.sleep(0.2)
        assert _alive(child)
        parent.send_signal(signal.SIGKILL)  # no cleanup in the parent at all
        parent.wait(timeout=30)
        t0 = time.monotonic()
        while _alive(child) and time.monotonic() - t0 < 60:  # a liveness bound, not a timing check
            time.sleep(0.1)
        assert not _alive(child), "executor_node outlived its killed bring-up"
        text = log.read_text(errors="replace")
        assert "Traceback" not in text, text[-2000:]
    finally:
        if parent.poll() is None:
            parent.kill()
        if child and _alive(child):
            os.kill(child, signal.SIGKILL)
