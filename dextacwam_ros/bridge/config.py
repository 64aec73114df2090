"""The bridge node's parameters (one dataclass; the node declares every field) and its Zenoh session
configuration (a Zenoh config file, YAML or JSON5, with optional endpoint overrides)."""

from __future__ import annotations

import json
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dextacwam_ros.bridge.errors import BridgeConfigError
from dextacwam_ros.bridge.keys import check_namespace, liveliness_key
from dextacwam_ros.core.params import param


@dataclass
class BridgeParams:
    side: str = param("robot", "this bridge's side: its liveliness token and the routes it sends (source == side)")
    peer: str = param("gpu", "the other side: its liveliness is watched, its routes are accepted from Zenoh")
    zenoh_config: str = param("params/zenoh_robot.yaml", "Zenoh session config file (YAML/JSON5: mode, endpoints, TLS, "
                              "user/password); relative: to the working directory, else the package")
    zenoh_connect: str = param("", "comma-separated endpoints replacing the file's connect/endpoints (empty: the file's)")
    zenoh_listen: str = param("", "comma-separated endpoints replacing the file's listen/endpoints (empty: the file's)")
    namespace: str = param("/", "Zenoh key prefix, as zenoh-bridge-ros2dds's namespace: /lab1 -> keys lab1/<topic>")
    routes: list[str] = param(["stack"], "routes: 'stack' (the split deployment, from the layout) and/or "
                              "'<source> <topic> <pkg/msg/Type> <image|state|chunk|command|status> [raw|png|jpeg|auto]'")
    image_codec: str = param("raw", "the stack routes' images: raw (CDR as is) or compressed (PNG tactile, JPEG cameras)",
                             choices=("raw", "compressed"))
    jpeg_quality: int = param(90, "JPEG quality (1-100) of compressed colour images")
    png_level: int = param(1, "PNG compression level (0-9; higher: smaller, slower)")
    max_rate_hz: float = param(200.0, "samples per second accepted from Zenoh on one key (bursts up to as many); "
                               "beyond it they are dropped, counted and reported (0: no limit)")

    def check(self) -> None:
        """Called by core.params.build once the values are in (the node does not start on an error)."""
        self.namespace = check_namespace(self.namespace)
        liveliness_key(self.namespace, self.side)  # side names must be key tokens
        liveliness_key(self.namespace, self.peer)
        if not 1 <= self.jpeg_quality <= 100:
            raise BridgeConfigError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")
        if not 0 <= self.png_level <= 9:
            raise BridgeConfigError(f"png_level must be in 0..9, got {self.png_level}")
        if not self.max_rate_hz >= 0:
            raise BridgeConfigError(f"max_rate_hz must be >= 0 (0: no limit), got {self.max_rate_hz}")


def endpoints(text: str) -> list[str]:
    return [e.strip() for e in text.split(",") if e.strip()]


def zenoh_config(p: BridgeParams, resolve: Any = Path) -> Any:
    """zenoh.Config from the params' file plus the endpoint overrides; BridgeConfigError names the file."""
    import zenoh

    path = Path(p.zenoh_config)
    if not path.is_file():
        path = Path(resolve(p.zenoh_config))
    if not path.is_file():
        raise BridgeConfigError(f"zenoh_config {p.zenoh_config!r}: no such file")
    try:
        cfg = zenoh.Config.from_file(str(path))
        for key, value in (("connect/endpoints", p.zenoh_connect), ("listen/endpoints", p.zenoh_listen)):
            if endpoints(value):
                cfg.insert_json5(key, json.dumps(endpoints(value)))
    except zenoh.ZError as exc:
        raise BridgeConfigError(f"zenoh_config {path}: {exc}") from exc
    return cfg


def free_local_port() -> int:
    """A TCP port free on 127.0.0.1 now, for a local Zenoh endpoint (tests, benchmarks)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
