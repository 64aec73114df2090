"""The parameters every stack node shares (nodes/common.StackNode declares them before its own; ROS-free)."""

from __future__ import annotations

from dataclasses import dataclass

from dextacwam_ros.core.params import param


@dataclass
class StackNodeParams:
    # The spin thread shares the GIL with model / worker threads: hand it over every 1 ms instead of
    # 5 ms, or a busy worker delays message callbacks enough for keep-last queues to overflow.
    gil_switch_interval_s: float = param(0.001, "Python GIL switch interval, s")
    layout_file: str = param("", "layout YAML (empty: the package's params/layout.yaml)")
    latency_window: int = param(300, "samples per sliding latency window")
    health_hold_s: float = param(2.0, "a WARN/ERROR/STALE stays on /diagnostics at least this long")


@dataclass
class ShmPrefaultParams:
    """Every node of the package, bag_replay included (core.shm_prefault)."""

    prefault_shm_period_s: float = param(2.0, "look for newly mapped Fast DDS shared-memory segments this often and "
                                         "populate their pages (core.shm_prefault: resident from the start, no first-"
                                         "read page faults); 0: off")

    def __post_init__(self) -> None:
        if not self.prefault_shm_period_s >= 0:
            from dextacwam_ros.core.params import ParamError

            raise ParamError(f"prefault_shm_period_s must be >= 0, got {self.prefault_shm_period_s}")
