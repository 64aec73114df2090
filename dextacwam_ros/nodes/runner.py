"""Run an rclpy node in its own process with a clean, bounded shutdown on SIGINT/SIGTERM.

rclpy's own signal handler is disabled; ours sets an Event, the executor spins in a non-daemon
thread, and shutdown is executor.shutdown -> join -> destroy_node -> try_shutdown. (A daemon spin
thread still alive at interpreter exit aborts with "terminate called without an active exception".)
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

from dextacwam_ros.core import realtime
from dextacwam_ros.ros_env import configure_ros_env
from dextacwam_ros.stopflag import StopFlag

# Set by the bring-up for each child: the pid whose death should end the node.
PARENT_PID_ENV = "DEXTACWAM_PARENT_PID"
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(stop: StopFlag) -> str:
    """When started by the bring-up (PARENT_PID_ENV set), have the kernel send SIGTERM when the parent dies, so a
    killed bring-up or test harness leaves no orphaned nodes on the robot's DDS domain. Returns a note ('' if
    nothing to say). The parent may already be gone by now: then stop at once."""
    want = os.environ.get(PARENT_PID_ENV, "")
    if not want:
        return ""
    if not sys.platform.startswith("linux"):
        return f"{PARENT_PID_ENV} set, but parent-death signals need Linux: this node outlives its parent"
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        return f"prctl(PR_SET_PDEATHSIG) failed: {os.strerror(ctypes.get_errno())}"
    if str(os.getppid()) != want:
        stop.set()
        return f"parent {want} already gone: stopping"
    return ""


def run_node(factory: Callable[[], Any], args: Sequence[str] | None = None, threads: int = 1) -> int:
    # a crash in native code (SIGSEGV, SIGABRT, ...) prints every Python thread's stack to stderr, the node's log
    faulthandler.enable(all_threads=True)
    configure_ros_env()
    # the whole process first (before rclpy starts its threads, so they inherit it): stack.NodeSpec
    _, why = realtime.apply("process")
    if why:
        print(f"[runner] process: {why}", file=sys.stderr)
    import rclpy
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=list(sys.argv if args is None else args), signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()  # set from the signal handlers: no lock may be taken there

    def _on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    note = die_with_parent(stop)  # after the handlers: the parent's death is a clean SIGTERM shutdown
    if note:
        print(f"[runner] {note}", file=sys.stderr)

    node = None
    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    spin_error: list[BaseException] = []
    shutting_down = threading.Event()  # set from the main thread only (never from a signal handler)

    def _spin() -> None:
        _, why = realtime.apply("spin")  # message callbacks preempt this process's workers (and other processes)
        if why:
            print(f"[runner] spin thread: {why}", file=sys.stderr)
        try:
            executor.spin()
        except BaseException as exc:  # noqa: BLE001 - reported below, then shut down
            # once the shutdown has begun, a callback still running past executor.shutdown's timeout (a busy
            # node on a loaded machine) makes the spin raise on the destroyed node (InvalidHandle): not a failure
            if not shutting_down.is_set():
                spin_error.append(exc)
            stop.set()

    spinner = threading.Thread(target=_spin, name="spin", daemon=False)
    try:
        node = factory()
        executor.add_node(node)
        spinner.start()
        while not stop.wait(0.2):
            if getattr(node, "finished", False):  # a node may end itself (e.g. bag replay done)
                break
    finally:
        shutting_down.set()
        if hasattr(node, "on_shutdown"):
            try:
                node.on_shutdown()
            except Exception as exc:  # noqa: BLE001
                print(f"[{getattr(node, 'get_name', lambda: '?')()}] on_shutdown failed: {exc}", file=sys.stderr)
        executor.shutdown(timeout_sec=1.0)
        if spinner.is_alive() or spinner.ident is not None:
            spinner.join(timeout=1.5)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    rc = 0
    if spin_error:
        print(f"spin failed: {spin_error[0]!r}", file=sys.stderr)
        rc = 1
    busy = [t.name for t in threading.enumerate() if t is not threading.current_thread() and t.is_alive() and not t.daemon]
    if busy:
        # A worker still inside a long torch call (e.g. stopped during model warm-up): ROS is already
        # shut down cleanly, so leave without waiting for it instead of blowing the stop deadline.
        print(f"[runner] exiting with worker thread(s) still busy: {busy}", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(rc)
    return rc
