"""colcon build of the package in a fresh workspace, then every executable resolved and started
exactly as `ros2 run dextacwam_ros <exe>` does: ament index -> <prefix>/lib/dextacwam_ros/<exe>.

(There is no ros2 CLI on pip; ros2 run is get_package_prefix() + lib/<pkg>/<exe> + exec.)
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from zenoh_harness import free_port

from dextacwam_ros import stack

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent


def _source_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout.split("\n")
    return [f for f in out if f and (ROOT / f).is_file()]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    colcon = shutil.which("colcon", path=str(VENV_BIN)) or shutil.which("colcon")
    if colcon is None:
        pytest.fail("colcon is not installed (requirements.txt installs colcon-common-extensions)")
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "dextacwam_ros"
    for f in _source_files():
        dst = src / f
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst)
    env = dict(os.environ, PATH=f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    r = subprocess.run([colcon, "build", "--base-paths", "src"], cwd=ws, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, f"colcon build failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return ws


def _sourced(ws: Path, command: str) -> list[str]:
    venv = Path(sys.prefix)
    return ["bash", "-c", f"export PATH={venv}/bin:$PATH AMENT_PREFIX_PATH={venv}; source {ws}/install/setup.bash; {command}"]


def test_ament_index_resolves_every_executable(workspace):
    names = [s.name for s in stack.NODES] + list(stack.TOOLS)
    probe = ("python -c 'import os; from ament_index_python.packages import get_package_prefix as g; "
             "p = g(\"dextacwam_ros\"); print(p); "
             f"[print(\"MISSING\", e) for e in {json.dumps(names)} "
             "if not os.access(os.path.join(p, \"lib\", \"dextacwam_ros\", e), os.X_OK)]'")
    r = subprocess.run(_sourced(workspace, probe), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "MISSING" not in r.stdout, r.stdout + r.stderr
    assert r.stdout.strip().splitlines()[0] == str(workspace / "install" / "dextacwam_ros")
    share = workspace / "install" / "dextacwam_ros" / "share" / "dextacwam_ros"
    for f in ("package.xml", "params/stack.yaml", "params/layout.yaml", "params/model_tiny.yaml",
              "launch/dextacwam.launch.py"):
        assert (share / f).is_file(), f


def test_each_node_starts_via_ros2_run_resolution_and_stops_cleanly_on_sigint(workspace):
    """Start every core node (and the monitor) the way ros2 run does; SIGINT; each exits 0, none hangs.

    The exit budget (30 s for all of them) only tells a hang from a slow exit on a loaded machine; how
    fast a node stops is not what this test checks."""
    exes = [s.name for s in stack.NODES if s.name != "bag_replay"]
    procs = {}
    for exe in exes:
        # the bridge listens on a free local port, not on its default 7447 (which may be taken here)
        extra = f" -p zenoh_listen:=tcp/127.0.0.1:{free_port()}" if exe == "zenoh_bridge" else ""
        cmd = ("exec \"$(python -c \"from ament_index_python.packages import get_package_prefix as g; "
               f"print(g('dextacwam_ros'))\")/lib/dextacwam_ros/{exe}\" --ros-args "
               f"--params-file {workspace}/install/dextacwam_ros/share/dextacwam_ros/params/stack.yaml{extra}")
        procs[exe] = subprocess.Popen(_sourced(workspace, cmd), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      start_new_session=True)
    logs = {exe: [] for exe in exes}
    readers = [threading.Thread(target=lambda e=exe, p=p: logs[e].extend(iter(p.stdout.readline, b"")), daemon=True)
               for exe, p in procs.items()]
    for t in readers:
        t.start()
    try:
        deadline = time.monotonic() + 90.0  # model nodes import torch and build the seeded model
        while time.monotonic() < deadline and not all(
                any(f"[{e}]".encode() in line for line in logs[e]) for e in exes):
            for exe, p in procs.items():
                assert p.poll() is None, f"{exe} exited early ({p.returncode}):\n{b''.join(logs[exe]).decode()[-2000:]}"
            time.sleep(0.2)
        time.sleep(1.0)
        for p in procs.values():
            os.killpg(p.pid, signal.SIGINT)
        t0 = time.monotonic()
        for _exe, p in procs.items():
            p.wait(timeout=max(0.1, 30.0 - (time.monotonic() - t0)))
        for t in readers:
            t.join(timeout=2.0)
        for exe, p in procs.items():
            out = b"".join(logs[exe]).decode(errors="replace")
            assert p.returncode == 0, f"{exe} exit {p.returncode}:\n{out[-2000:]}"
            assert "terminate called" not in out, out[-2000:]
            assert f"[{exe}]" in out, f"{exe} never logged:\n{out[-2000:]}"
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
