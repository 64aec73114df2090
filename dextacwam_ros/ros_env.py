"""Process environment the stack's DDS traffic needs; set once, by the bring-up and the tests."""

from __future__ import annotations

import os
import sys
from collections.abc import MutableMapping


def configure_ros_env(env: MutableMapping[str, str] | None = None, domain_id: int | None = None) -> MutableMapping[str, str]:
    """Keep discovery on this host, use Fast DDS's large-data transport, make ament find the venv.

    - ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: DDS traffic never leaves the machine.
    - FASTDDS_DEFAULT_PROFILES_FILE=params/fastdds.xml: shared memory with a 16 MB segment, big UDP
      buffers, 50 ms heartbeats (see the file for the measurement behind it), unless the user set a
      profile or FASTDDS_BUILTIN_TRANSPORTS already.
    - AMENT_PREFIX_PATH gains sys.prefix so ament_index finds the pip-installed packages.
    """
    from dextacwam_ros.layout import params_dir

    env = os.environ if env is None else env
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if "FASTDDS_BUILTIN_TRANSPORTS" not in env:
        env.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(params_dir() / "fastdds.xml"))
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        prefixes.append(sys.prefix)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(prefixes)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    return env


def clean_shm_zombies(timeout_s: float = 60.0) -> str:
    """Remove Fast DDS shared-memory ports and segments whose owner died (`fastdds shm clean`, the tool
    the Fast DDS wheel installs under sys.prefix/tools). A killed process leaves its files in /dev/shm; a
    participant that later opens the same port can fail with "Failed init_port ...: open_and_lock_file
    failed" and then receives nothing over shared memory (eProsima/Fast-DDS#5737). Segments of live
    processes are left alone. Returns the tool's summary, or why it did not run."""
    import subprocess
    from pathlib import Path

    tool = Path(sys.prefix) / "tools" / "fastdds" / "fastdds.py"
    if not tool.is_file():
        return f"not cleaned: no {tool}"
    try:
        r = subprocess.run([sys.executable, str(tool), "shm", "clean"], capture_output=True, text=True, timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"not cleaned: {exc}"
    out = " ".join(line.strip() for line in (r.stdout + r.stderr).splitlines() if "cleaned" in line or "rror" in line)
    return out or f"exit {r.returncode}"
