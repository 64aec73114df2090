"""Which config dataclasses each node's ROS parameters come from (ROS-free; one place).

Every parameter a node declares from these is a dataclass field (core.params.param): its default, its
description and its validation. `params/stack.yaml` sets values for some of them; a test checks that
every key there is such a parameter and equals its field's default, so the file, the node defaults
and the generated parameter table in docs/architecture.md cannot disagree.
"""

from __future__ import annotations

from dextacwam_ros.bridge.config import BridgeParams
from dextacwam_ros.core.chunk_intake import ExecutorNodeParams
from dextacwam_ros.core.executor import ExecutorParams
from dextacwam_ros.core.lockstep import LockstepLatencyParams, LockstepParams
from dextacwam_ros.core.params import fields_of
from dextacwam_ros.core.preprocess import CameraIngestParams
from dextacwam_ros.core.rtc import RTCParams, SwitchParams
from dextacwam_ros.core.run_report import MonitorParams
from dextacwam_ros.core.scheduler import SchedulerParams
from dextacwam_ros.core.stack_params import ShmPrefaultParams, StackNodeParams
from dextacwam_ros.core.tactile_health import HealthParamsS, TactileIngestParams
from dextacwam_ros.policy.capture import CaptureParams
from dextacwam_ros.policy.chunk_policy import PolicyParams
from dextacwam_ros.policy.gate import GateParams
from dextacwam_ros.policy.loading import ModelSource
from dextacwam_ros.policy.observation import ObservationParams
from dextacwam_ros.policy.prediction import PredictionParams
from dextacwam_ros.replay.config import ReplayParams
from dextacwam_ros.sim.config import SimParams

# What every StackNode (nodes/common.py) declares first, before the configs of its own. bag_replay is a
# plain rclpy node: its layout_file is ReplayParams'.
COMMON: tuple[tuple[type, str], ...] = ((StackNodeParams, ""), (ShmPrefaultParams, ""))

# Keyed by the name a node gives itself in code (a launch file may rename it: zenoh_bridge_<side>).
NODE_CONFIGS: dict[str, tuple[tuple[type, str], ...]] = {
    "executor_node": (*COMMON, (ExecutorParams, ""), (ExecutorNodeParams, ""), (SwitchParams, ""), (LockstepParams, ""),
                      (LockstepLatencyParams, "")),
    "inference_node": (*COMMON, (ModelSource, ""), (PolicyParams, ""), (ObservationParams, ""), (GateParams, ""),
                       (SchedulerParams, "scheduler."), (SwitchParams, ""), (RTCParams, "rtc."), (PredictionParams, ""),
                       (LockstepParams, ""), (LockstepLatencyParams, "")),
    "compressor_node": (*COMMON, (ModelSource, ""), (CaptureParams, "")),
    "tactile_node": (*COMMON, (TactileIngestParams, ""), (HealthParamsS, "health."), (LockstepParams, "")),
    "camera_node": (*COMMON, (CameraIngestParams, ""),),
    "monitor_node": (*COMMON, (MonitorParams, ""),),
    "zenoh_bridge": (*COMMON, (BridgeParams, ""),),
    "bag_replay": ((ReplayParams, ""), (ShmPrefaultParams, "")),
    "sim_node": (*COMMON, (SimParams, ""), (LockstepParams, "")),
}


def node_parameters(node: str, common: bool = True) -> list[tuple[str, object, str]]:
    """(name, default, description) of every parameter the node declares (common=False: less COMMON's)."""
    return [row for cls, prefix in NODE_CONFIGS.get(node, ()) if common or (cls, prefix) not in COMMON
            for row in fields_of(cls, prefix)]


BEGIN, END = "<!-- node-params:begin -->", "<!-- node-params:end -->"


def render_table() -> str:
    """The parameter table of docs/architecture.md (generated; `python -m dextacwam_ros.node_configs`)."""
    lines = [BEGIN, "| node | parameter | default | what |", "|---|---|---|---|"]
    rows = []
    for cls, prefix in COMMON:  # each shared config once, naming the nodes without it
        others = [node for node, configs in NODE_CONFIGS.items() if (cls, prefix) not in configs]
        rows += [("every node" + (f" but {', '.join(others)}" if others else ""), row) for row in fields_of(cls, prefix)]
    rows += [(node, row) for node in NODE_CONFIGS for row in node_parameters(node, common=False)]
    for node, (name, default, doc) in rows:
        lines.append(f"| {node} | `{name}` | `{default!r}` | {doc.replace('|', '/')} |")
    return "\n".join([*lines, END])


if __name__ == "__main__":
    import sys
    from pathlib import Path

    doc = Path(__file__).resolve().parent.parent / "docs" / "architecture.md"
    text = doc.read_text(encoding="utf-8")
    if "--write" in sys.argv and BEGIN in text:
        text = text[: text.index(BEGIN)] + render_table() + text[text.index(END) + len(END):]
        doc.write_text(text, encoding="utf-8")
    print(render_table())
