"""A node process that crashes in native code (a segfault inside a library) leaves the Python stack of every
thread in its log (nodes/runner.py enables faulthandler), so a crash during a stack's start or stop is
diagnosable from the log the bring-up prints, not only from its exit status."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

pytestmark = pytest.mark.timeout(120)

CRASH = """
import ctypes
from dextacwam_ros.nodes.runner import run_node

def crashing_factory():
    ctypes.string_at(0)  # reads address 0: SIGSEGV in native code

run_node(crashing_factory, args=[])
"""


def test_a_segfault_in_a_node_prints_every_threads_python_stack():
    p = subprocess.run([sys.executable, "-c", CRASH], capture_output=True, text=True, timeout=100)
    assert p.returncode == -signal.SIGSEGV, (p.returncode, p.stderr[-2000:])
    assert "Fatal Python error: Segmentation fault" in p.stderr, p.stderr[-2000:]
    assert "in crashing_factory" in p.stderr and "in run_node" in p.stderr, p.stderr[-2000:]
