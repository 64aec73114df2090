"""Real-time scheduling (SCHED_FIFO) of the stack's processes and threads: the one mechanism.

The node table (`dextacwam_ros/stack.py`, NodeSpec) holds every priority. The bring-up and the generated
launch file hand them to each process as environment variables (`env_for`), and the process applies
them with `apply`:

- `process`: on the main thread before rclpy starts, so every thread created later (the middleware's
  receive threads included) inherits it;
- `spin`: on the thread that runs the message callbacks;
- `thread`: on the node's own timing-critical thread (the executor's tick thread, the replay's
  publishing thread).

0 or unset: normal scheduling. Without permission (no `rtprio` limit) the thread keeps normal
scheduling and `apply` says why, for the caller to log. Standard library only, ROS-free.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

ENV = {"process": "DEXTACWAM_PROCESS_PRIORITY", "spin": "DEXTACWAM_SPIN_PRIORITY", "thread": "DEXTACWAM_THREAD_PRIORITY"}


def env_for(process: int = 0, spin: int = 0, thread: int = 0) -> dict[str, str]:
    """The environment variables that ask a process for these priorities (only the non-zero ones)."""
    return {ENV[k]: str(int(v)) for k, v in (("process", process), ("spin", spin), ("thread", thread)) if int(v) > 0}


def requested(kind: str, env: Mapping[str, str] | None = None) -> int:
    """The priority the environment asks for (`process`, `spin` or `thread`); 0: normal scheduling."""
    value = (os.environ if env is None else env).get(ENV[kind], "0")
    try:
        return max(0, int(value))
    except ValueError:
        return 0


def set_fifo(priority: int) -> str:
    """SCHED_FIFO at `priority` for the calling thread (Linux: pid 0 = this thread). Returns "" when set
    (or when priority is 0), else why it was refused."""
    if int(priority) <= 0:
        return ""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (PermissionError, OSError, AttributeError) as exc:
        return f"SCHED_FIFO {int(priority)} refused ({exc}): normal scheduling"
    return ""


def set_normal(nice: int = 10) -> str:
    """Normal scheduling (SCHED_OTHER) for the calling thread, at this nice value (Linux: per thread), below
    every real-time thread of its process: for background work in a real-time process. "" when set, else why not."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, 0, int(nice))
    except (PermissionError, OSError, AttributeError) as exc:
        return f"normal scheduling at nice {int(nice)} refused ({exc})"
    return ""


def apply(kind: str, env: Mapping[str, str] | None = None) -> tuple[int, str]:
    """Apply the requested priority of this kind to the calling thread: (priority, "" or why not)."""
    prio = requested(kind, env)
    return prio, set_fifo(prio)
