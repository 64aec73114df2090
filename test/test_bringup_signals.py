"""The one-command bring-up: SIGTERM (as from a service manager) and SIGINT (Ctrl-C) stop every
process of the stack cleanly (each on SIGINT, within the bring-up's grace period), leaving no orphan
and no "terminate called" abort; the inference node loads a safetensors checkpoint when given one and
says so on /diagnostics."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import psutil
import pytest
from stack_harness import Probe, model_ready

pytestmark = pytest.mark.timeout(300)


def _stack_pids(root_pid: int) -> set[int]:
    try:
        return {p.pid for p in psutil.Process(root_pid).children(recursive=True)}
    except psutil.NoSuchProcess:
        return set()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_bringup_stops_every_process_on_sigint_within_its_grace(tmp_path, sig):
    probe = Probe()
    cmd = [sys.executable, "-m", "dextacwam_ros.bringup", "--log-dir", str(tmp_path / "logs"),
           "--domain-id", os.environ["ROS_DOMAIN_ID"], "--no-monitor"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        probe.wait_for(model_ready(probe), 300, "inference node ready")
        probe.close()  # before the stack leaves (stack_harness.teardown)
        children = _stack_pids(p.pid)
        assert len(children) >= 5, children
        t0 = time.monotonic()
        p.send_signal(sig)
        out, _ = p.communicate(timeout=60)
        took = time.monotonic() - t0
        # every process left on SIGINT within the bring-up's grace period (else it is SIGKILLed and
        # reported as an unclean exit, and the bring-up fails): an event, not a wall-clock threshold
        assert p.returncode == 0, f"stop took {took:.1f} s:\n{out}"
        assert "unclean exits" not in out and "terminate called" not in out, out
        logs = "".join(f.read_text(errors="replace") for f in (tmp_path / "logs").glob("*.log"))
        assert "terminate called" not in logs
        time.sleep(0.5)
        alive = [pid for pid in children if psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE]
        assert not alive, f"orphans left: {alive}"
    finally:
        if p.poll() is None:  # never leave a stack running on the test domain: it would feed later tests
            for pid in _stack_pids(p.pid) | {p.pid}:
                try:
                    os.killpg(pid, signal.SIGKILL) if pid != p.pid else p.kill()
                except (ProcessLookupError, PermissionError):
                    pass
        probe.close()  # a no-op when already closed


def test_inference_node_loads_a_checkpoint_and_says_so(tmp_path):
    from stack_harness import start_stack

    from dextacwam_ros.model import build_model, load_model_config, save_checkpoint

    ckpt = tmp_path / "tiny_head.safetensors"
    save_checkpoint(ckpt, build_model(load_model_config("tiny_head"), seed=3))
    b = start_stack(tmp_path, nodes=[], overrides={"inference_node": [f"checkpoint:={ckpt}"]})
    probe = Probe()
    try:
        b.start("inference_node")
        probe.wait_for(model_ready(probe), 300, "inference node ready")
        d = probe.latest_diag("dextacwam/inference_node/model")
        assert d is not None and f"checkpoint {ckpt}" in d.message, d
    finally:
        probe.close()  # before the stack leaves (stack_harness.teardown)
        b.stop(grace_s=5.0)


def test_ready_watcher_close_is_bounded_when_a_dds_call_blocks():
    """The bring-up's own rclpy node (it watches /diagnostics for the ready model) is shut down in a daemon
    thread: a teardown call that never returns (Fast DDS can block destroying a participant) makes close()
    report False after its timeout instead of hanging the stack's stop."""
    import threading

    from dextacwam_ros.bringup import ReadyWatcher

    watcher = ReadyWatcher(dict(os.environ))
    release = threading.Event()
    destroy = watcher.node.destroy_node
    calls: list[str] = []

    def blocked_destroy() -> None:
        calls.append("destroy_node")
        release.wait()
        destroy()

    watcher.node.destroy_node = blocked_destroy
    try:
        assert watcher.close(timeout_s=0.5) is False
        assert calls == ["destroy_node"]  # the teardown reached the blocked call and is still in it
    finally:
        release.set()  # the daemon closer finishes the teardown
    deadline = time.monotonic() + 30
    while watcher.context.ok() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not watcher.context.ok()


def test_ready_watcher_closes():
    from dextacwam_ros.bringup import ReadyWatcher

    watcher = ReadyWatcher(dict(os.environ))
    assert watcher.close() is True
    assert not watcher.context.ok() and not watcher.thread.is_alive()


_CHILD = """
import signal, sys, time
name, path, linger = sys.argv[1], sys.argv[2], float(sys.argv[3])
def on_int(*_):
    with open(path, "a") as fh:
        fh.write(f"{name} sigint {time.monotonic()}\\n")
    time.sleep(linger)  # a node finishing its shutdown
    with open(path, "a") as fh:
        fh.write(f"{name} exit {time.monotonic()}\\n")
    sys.exit(0)
signal.signal(signal.SIGINT, on_int)
open(path + "." + name, "w").close()
while True:
    time.sleep(0.05)
"""


def test_the_recorder_is_stopped_after_the_rest_of_the_stack(tmp_path):
    """Bringup.stop: the monitor (stop_last in the node table) gets its SIGINT only once every other child has
    exited, so it records all they published, and it has a grace period of its own."""
    from dextacwam_ros import stack
    from dextacwam_ros.bringup import Bringup, Child

    assert [s.name for s in stack.NODES if s.stop_last] == ["monitor_node"]
    b = Bringup(tmp_path / "stack.yaml", tmp_path / "logs")
    events = tmp_path / "events"
    for name, linger in (("monitor_node", 0.0), ("executor_node", 1.0), ("camera_node", 0.3)):
        proc = subprocess.Popen([sys.executable, "-c", _CHILD, name, str(events), str(linger)], start_new_session=True)
        b.children.append(Child(name, proc, tmp_path / f"{name}.log"))
    deadline = time.monotonic() + 30
    while not all((tmp_path / f"events.{n}").exists() for n in ("monitor_node", "executor_node", "camera_node")):
        assert time.monotonic() < deadline, "children did not start"
        time.sleep(0.05)
    codes = b.stop(grace_s=5.0)
    assert codes == {"executor_node": 0, "camera_node": 0, "monitor_node": 0}, codes
    t = {(n, what): float(v) for n, what, v in (line.split() for line in events.read_text().splitlines())}
    assert t[("monitor_node", "sigint")] >= max(t[("executor_node", "exit")], t[("camera_node", "exit")]), t
    assert t[("executor_node", "sigint")] < t[("camera_node", "exit")]  # the others are stopped together
