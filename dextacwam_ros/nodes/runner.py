"""Run an rclpy node in its own process with a clean, bounded shutdown on SIGINT/SIGTERM.

rclpy's own signal handler is disabled; ours sets an Event, the executor spins in a non-daemon
thread, and shutdown is executor.shutdown -> join -> destroy_node -> try_shutdown. (A daemon spin
thread still alive at interpreter exit aborts with "terminate called without an active exception".)
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

from dextacwam_ros.ros_env import configure_ros_env
from dextacwam_ros.stopflag import StopFlag


def _raise_process_priority() -> None:
    """SCHED_FIFO for the whole process where $DEXTACWAM_PROCESS_PRIORITY asks for it: set on the
    main thread before rclpy starts, so every thread created after it (the middleware's receive
    threads included) inherits it."""
    prio = int(os.environ.get("DEXTACWAM_PROCESS_PRIORITY", "0"))
    if prio <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except (PermissionError, OSError):
        print("[runner] no real-time priority for the process", file=sys.stderr)


def run_node(factory: Callable[[], Any], args: Sequence[str] | None = None, threads: int = 1) -> int:
    configure_ros_env()
    _raise_process_priority()
    import rclpy
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=list(sys.argv if args is None else args), signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()  # set from the signal handlers: no lock may be taken there

    def _on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)

    node = None
    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    spin_error: list[BaseException] = []

    def _spin() -> None:
        prio = int(os.environ.get("DEXTACWAM_SPIN_PRIORITY", "0"))
        if prio > 0:  # message callbacks preempt this process's workers (and other processes)
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            except (PermissionError, OSError):
                print("[runner] no real-time priority for the spin thread", file=sys.stderr)
        try:
            executor.spin()
        except BaseException as exc:  # noqa: BLE001 - reported below, then shut down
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
