"""sim_node parameters (core.params): the scene, its timing and the command limits. ROS-free."""

from __future__ import annotations

from dataclasses import dataclass

from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.params import param

# The tasks whose success the sim computes (sim/tasks.py: make_task, make_expert, make_plan).
SIM_TASKS = ("push", "push_hidden", "handover")
# The longest a scripted-expert episode of each task runs by default, simulated s (the experts take about 3.5, 5.6
# and 8.3 s: benchmarks/bench_sim_experts.py); dextacwam-sim-record's --max-duration overrides it.
EXPERT_MAX_S = {"push": 8.0, "push_hidden": 10.0, "handover": 12.0}


@dataclass
class SimParams:
    """What the MuJoCo robot simulates and how fast (sim_node ROS parameters)."""

    seed: int = param(0, "episode seed: cube pose and colours, sensor looks (same seed -> same observations)")
    real_time_factor: float = param(1.0, "simulated seconds per wall-clock second (e.g. 0.3 to emulate a slower model)")
    physics_dt_s: float = param(0.001, "MuJoCo physics step, s")
    cameras: list[str] = param([""], "cameras to render and publish (empty: the layout's first camera, the stack's default)")
    camera_height: int = param(240, "camera image height, px")
    camera_width: int = param(320, "camera image width, px")
    taxels: list[int] = param([8, 6], "taxel grid of each fingertip's tactile sensor (along the finger, across)")
    tactile_full_depth_m: float = param(0.001, "gel indentation (taxel depth) of a full contact; the scene's gel is 1 mm")
    tactile_full_force_n: float = param(8.0, "normal fingertip force that renders as full pressure")
    shear_px_per_n: float = param(6.0, "marker shear (px) per newton of tangential fingertip force")
    workspace_min: list[float] = param([-0.1, -0.7, -0.05], "EE target workspace box, lower corner (base_link, m)")
    workspace_max: list[float] = param([0.9, 0.7, 0.7], "EE target workspace box, upper corner (base_link, m)")
    max_ee_speed_mps: float = param(1.0, "the palm's target moves towards a commanded EE pose at most this fast")
    max_ee_angular_speed_rps: float = param(3.0, "... and turns at most this fast (rad/s)")
    publish_clock: bool = param(True, "publish the simulation time on /clock")
    lockstep_participants: list[str] = param([""], "with lockstep: the nodes whose grants each step waits for "
                                             "(core.lockstep; dextacwam-stack --lockstep sets them)")
    task: str = param("", "task whose success sim_node reports on /diagnostics (component task; sim/tasks.py); "
                      "push_hidden also hides the cube from the cameras and draws its start along a line; handover "
                      "starts it on the left hand's side",
                      choices=("", *SIM_TASKS))
    task_settle_s: float = param(0.5, "the task succeeds once its goal has held this long with the cube at rest "
                                 "(sim/tasks.py SettledSuccess; 0: at the first frame that meets the goal, a push "
                                 "passing through it included)")

    def check(self) -> None:
        if not (0.0 < self.real_time_factor <= 100.0):
            raise ParamError(f"real_time_factor must be in (0, 100], got {self.real_time_factor}")
        if not (0.0 <= self.task_settle_s <= 5.0):
            raise ParamError(f"task_settle_s must be in [0, 5] s, got {self.task_settle_s}")
        if not (1e-4 <= self.physics_dt_s <= 0.01):
            raise ParamError(f"physics_dt_s must be in [1e-4, 0.01], got {self.physics_dt_s}")
        if self.camera_height < 8 or self.camera_width < 8:
            raise ParamError(f"camera size must be at least 8x8, got {self.camera_height}x{self.camera_width}")
        if len(self.taxels) != 2 or min(self.taxels) < 2:
            raise ParamError(f"taxels must be two integers >= 2, got {self.taxels}")
        if len(self.workspace_min) != 3 or len(self.workspace_max) != 3 or any(
                a >= b for a, b in zip(self.workspace_min, self.workspace_max, strict=True)):
            raise ParamError(f"workspace_min < workspace_max, three values each; got {self.workspace_min}, {self.workspace_max}")
        if min(self.tactile_full_depth_m, self.tactile_full_force_n, self.max_ee_speed_mps, self.max_ee_angular_speed_rps) <= 0:
            raise ParamError("tactile_full_depth_m, tactile_full_force_n, max_ee_speed_mps and max_ee_angular_speed_rps must be > 0")
