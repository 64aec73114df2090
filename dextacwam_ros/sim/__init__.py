"""A MuJoCo robot for closed-loop runs (ROS-free): scene from the layout, commands and sensors like the robot's."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; read when mujoco is first imported

from dextacwam_ros.sim.config import SimParams  # noqa: E402

__all__ = ["SimParams"]
