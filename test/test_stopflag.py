"""StopFlag: what the bring-up and every node use for a stop request set by a signal handler."""

import os
import signal
import threading
import time

from dextacwam_ros.stopflag import StopFlag


def test_wait_times_out_unset_and_returns_at_once_when_set():
    f = StopFlag()
    t0 = time.monotonic()
    assert f.wait(0.1) is False and 0.09 <= time.monotonic() - t0 < 0.5
    threading.Timer(0.05, f.set).start()
    t0 = time.monotonic()
    assert f.wait(5.0) is True and time.monotonic() - t0 < 1.0
    assert f.is_set() and f.wait(0.0) is True


def test_a_signal_handler_stops_a_waiting_main_thread_many_times_over():
    """The handler runs on the main thread while it is inside wait(): with threading.Event this
    can deadlock; here every one of many interrupted waits returns promptly."""
    old = signal.getsignal(signal.SIGUSR1)
    try:
        for _ in range(200):
            f = StopFlag(poll_s=0.001)
            signal.signal(signal.SIGUSR1, lambda *_, f=f: f.set())
            threading.Timer(0.002, os.kill, (os.getpid(), signal.SIGUSR1)).start()
            t0 = time.monotonic()
            assert f.wait(2.0) is True
            assert time.monotonic() - t0 < 1.0
    finally:
        signal.signal(signal.SIGUSR1, old)
