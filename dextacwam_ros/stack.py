"""The node table: every process of the stack, in start order. Standard library only.

This table is the one place the stack's processes are listed. setup.py derives the executables
from it, the bring-up (`dextacwam_ros.bringup`) starts processes from it, and
`launch/dextacwam.launch.py` is generated from it (`python -m dextacwam_ros.stack --write-launch`;
a test checks the committed file is current).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class NodeSpec:
    name: str                 # executable name == default ROS node name
    module: str               # python module with main()
    role: str                 # one line: what the process does
    core: bool = True         # part of the five-node stack (else a tool started on request)
    torch_threads: int = 1    # OMP/MKL threads given to the process
    spin_priority: int = 0    # SCHED_FIFO priority of the spin (message) thread where permitted; 0: normal
    process_priority: int = 0  # SCHED_FIFO priority of every thread of the process (middleware included); 0: normal
    thread_priority: int = 0  # SCHED_FIFO priority of the node's own timing thread (executor ticks, replay publishing)
    params: str = ""          # its own params file in params/, given before the stack's (which wins)
    stop_last: bool = False   # stopped after every other process (a recorder: it takes all they published)

    def priority_env(self) -> dict[str, str]:
        """The environment that asks the process for these priorities (applied by core.realtime)."""
        from dextacwam_ros.core.realtime import env_for

        return env_for(self.process_priority, self.spin_priority, self.thread_priority)


# Start order matters only for readiness: consumers first, so no early message is lost.
NODES: tuple[NodeSpec, ...] = (
    # executor: its spin thread holds the executor lock while offering a chunk; at real-time priority it
    # is not preempted there while the (higher-priority) tick thread waits for the lock. Every other
    # thread of the process is real-time too (process_priority): a normal-priority thread holding the
    # GIL while the cores are busy with real-time work stalled the tick thread (13-32 missed ticks).
    # The tick thread runs above everything else of the stack.
    NodeSpec("executor_node", "dextacwam_ros.nodes.executor_node", "30 Hz chunk executor: latency matching, blending, clamps, hold",
             spin_priority=40, process_priority=40, thread_priority=50),
    NodeSpec("inference_node", "dextacwam_ros.nodes.inference_node", "world-model/action server: asynchronous 54-step chunk inference",
             torch_threads=1, spin_priority=20, process_priority=10),
    # Model nodes: compressor and inference run one after the other (request -> latents -> chunk), each
    # on one torch thread, the whole process (model worker included) at SCHED_FIFO 10, above ingestion,
    # below the executor and the spin threads: on the 2-core demo machine that keeps one core for the
    # chunk's critical path and leaves the other
    # to ingestion. Measured (docs/architecture.md): time-sliced with ingestion at normal priority the
    # chunk took ~1 s (idle ticks); two threads at FIFO lose more to the other core's preemptions.
    # Ingestion (camera, tactile) runs at FIFO 5, every thread of it (middleware included): below the
    # model, above the monitor and anything else on the machine, so it is not starved behind them.
    NodeSpec("compressor_node", "dextacwam_ros.nodes.compressor_node",
             "tactile compression: gray->RGB, frozen VAE, finger- and pose-aware compressor",
             torch_threads=1, spin_priority=20, process_priority=10),
    NodeSpec("tactile_node", "dextacwam_ros.nodes.tactile_node",
             "tactile-image ingestion: 10 fingertips -> 2 synchronised hand stacks, health",
             process_priority=5),
    NodeSpec("camera_node", "dextacwam_ros.nodes.camera_node", "camera ingestion: decode, RGB 192x256 antialiased",
             process_priority=5),
    # The monitor records what the stack commands: at the lowest real-time priority, below every stack
    # process but above any normal-priority job on the machine, which starved it for seconds (commands
    # lost from the report and the output bag once their keep-last queues overflowed).
    # It is stopped last, so the bag ends with the executor's last complete tick and holds what was queued for it.
    NodeSpec("monitor_node", "dextacwam_ros.nodes.monitor_node", "latency/health report and command recording to a bag", core=False,
             process_priority=1, stop_last=True),
    NodeSpec("bag_replay", "dextacwam_ros.nodes.bag_replay", "replay a recorded bag on its topics in real time (stands in for the robot)",
             core=False, process_priority=30, thread_priority=30),  # every thread as its publishing thread (see the executor)
    # the split deployment's link between the robot PC and the GPU server (docs/remote.md); it carries
    # the GPU side's input and the robot side's chunks: real-time as ingestion, below the model
    NodeSpec("zenoh_bridge", "dextacwam_ros.nodes.zenoh_bridge", "ROS 2 topics <-> Zenoh (split deployment: robot PC / GPU server)",
             core=False, process_priority=5, params="zenoh_bridge.yaml"),
    # the MuJoCo robot (docs/sim.md): stands in for the robot like bag_replay, but reacts to the commands. Real-time as the
    # replay (the robot's sensors are never late): at normal priority, behind the stack's real-time processes, its frames
    # fell behind the wall clock and the stack refused its observations as stale
    NodeSpec("sim_node", "dextacwam_ros.nodes.sim_node", "MuJoCo robot on the robot's topics, driven by the executor's commands",
             core=False, process_priority=30),
)

# The split deployment (`dextacwam-stack --split robot|gpu`): the processes of each side, in start order.
SPLIT: dict[str, tuple[str, ...]] = {
    "robot": ("zenoh_bridge", "executor_node", "tactile_node", "camera_node"),  # + monitor_node, bag_replay
    "gpu": ("zenoh_bridge", "inference_node", "compressor_node"),
}

# Executables that are not ROS nodes (console tools).
TOOLS: dict[str, str] = {
    "bringup": "dextacwam_ros.bringup:main",
    "make_bag": "dextacwam_ros.recorder.cli:main",
}


def node(name: str) -> NodeSpec:
    for spec in NODES:
        if spec.name == name:
            return spec
    raise KeyError(f"no node {name!r}; known: {[s.name for s in NODES]}")


def core_nodes() -> tuple[NodeSpec, ...]:
    return tuple(s for s in NODES if s.core)


def console_scripts() -> list[str]:
    """`name = module:main` for every node and tool (setup.py entry points)."""
    entries = [f"{s.name} = {s.module}:main" for s in NODES]
    entries += [f"{name} = {target}" for name, target in TOOLS.items()]
    entries += ["dextacwam-stack = dextacwam_ros.bringup:main", "dextacwam-make-bag = dextacwam_ros.recorder.cli:main"]
    entries += [
        "dextacwam-convert-checkpoint = dextacwam_ros.convert.cli:main",
        "dextacwam-dataset = dextacwam_ros.dataset.__main__:main",
        "dextacwam-train = dextacwam_ros.train.cli:main",
        "dextacwam-train-recipe = dextacwam_ros.train.recipe:main",
        "dextacwam-eval = dextacwam_ros.eval.cli:main",
        "dextacwam-sim-record = dextacwam_ros.sim.record:main",
        "dextacwam-sim-eval = dextacwam_ros.sim.evaluate:main",
    ]
    return entries


LAUNCH_HEADER = '''\
# GENERATED by `python -m dextacwam_ros.stack --write-launch` from dextacwam_ros/stack.py.
# Do not edit by hand; a test checks it matches the node table.
"""ros2 launch dextacwam_ros dextacwam.launch.py [params_file:=...] [bag:=...]"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
'''


def render_launch() -> str:
    lines = [LAUNCH_HEADER, "", "def generate_launch_description():"]
    lines += [
        "    share = get_package_share_directory('dextacwam_ros')",
        "    params = LaunchConfiguration('params_file')",
        "    bag = LaunchConfiguration('bag')",
        "    actions = [",
        "        DeclareLaunchArgument('params_file', default_value=os.path.join(share, 'params', 'stack.yaml')),",
        "        DeclareLaunchArgument('bag', default_value='', description='bag to replay (empty: live robot)'),",
        "        SetEnvironmentVariable('FASTDDS_DEFAULT_PROFILES_FILE', os.path.join(share, 'params', 'fastdds.xml')),",
        "        SetEnvironmentVariable('OMP_WAIT_POLICY', 'PASSIVE'),",
        "    ]",
    ]
    for s in NODES:
        if s.name == "bag_replay":
            lines += [
                f"    actions.append(Node(package='dextacwam_ros', executable='{s.name}', name='{s.name}',",
                "                        parameters=[params, {'bag': bag}], output='screen',",
                f"                        additional_env={s.priority_env()!r},",
                "                        condition=IfCondition(PythonExpression([\"'\", bag, \"' != ''\"]))))",
            ]
        elif s.core:
            env = {"OMP_NUM_THREADS": str(s.torch_threads), "DEXTACWAM_TORCH_THREADS": str(s.torch_threads), **s.priority_env()}
            lines += [
                f"    actions.append(Node(package='dextacwam_ros', executable='{s.name}', name='{s.name}',",
                "                        parameters=[params], output='screen',",
                f"                        additional_env={env!r}))",
            ]
    lines += ["    return LaunchDescription(actions)", ""]
    return "\n".join(lines)


LAUNCH_PATH = Path(__file__).resolve().parent.parent / "launch" / "dextacwam.launch.py"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--write-launch", action="store_true", help="regenerate launch/dextacwam.launch.py")
    ap.add_argument("--list", action="store_true", help="print the node table")
    a = ap.parse_args(argv)
    if a.write_launch:
        LAUNCH_PATH.write_text(render_launch(), encoding="utf-8")
        print(f"wrote {LAUNCH_PATH}")
    if a.list or not a.write_launch:
        for s in NODES:
            print(f"{s.name:16s} {'core' if s.core else 'tool':5s} {s.role}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
