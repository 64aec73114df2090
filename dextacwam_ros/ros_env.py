"""Process environment the stack's DDS traffic needs; set once, by the bring-up and the tests."""

from __future__ import annotations

import os
import sys
from collections.abc import MutableMapping


def configure_ros_env(env: MutableMapping[str, str] | None = None, domain_id: int | None = None) -> MutableMapping[str, str]:
    """Keep discovery on this host, use Fast DDS's large-data transport, make ament find the venv.

    - ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: DDS traffic never leaves the machine.
    - FASTDDS_BUILTIN_TRANSPORTS=LARGE_DATA: shared memory + TCP for big images/latents (a 640x480
      image at 30 Hz: ~3 ms instead of ~13 ms with the default UDP transport; REFERENCE.md D).
    - AMENT_PREFIX_PATH gains sys.prefix so ament_index finds the pip-installed packages.
    """
    env = os.environ if env is None else env
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "LARGE_DATA")
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        prefixes.append(sys.prefix)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(prefixes)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    return env
