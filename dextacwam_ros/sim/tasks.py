"""Tasks with success computed in the sim, and their scripted experts (ROS-free).

`push`: push the cube `push_m` forward (+x) along the table with one hand's finger pads; success when
the cube's centre is within `tolerance_m` of the goal (its start moved by push_m in x), still on the
table and upright. The start is the seed's (the recorder's cube placement: position and yaw). The
expert (PushExpert) drives the hand on the cube's side, fingers straight.

`push_hidden`: the same push and success, but the cube is not rendered (no camera sees it or the contact)
and starts on a fixed line y = HIDDEN_CUBE_Y_M at a seeded x over twice the push distance: where the push
begins is known only by touch. Its expert (HiddenPushExpert) uses what a policy has, the fingertip contacts
and its own EE pose, not the cube's state: it feels forward along the line from behind the nearest start
until a pad touches, then pushes push_m further.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dextacwam_ros.core import se3
from dextacwam_ros.recorder.scenario import CUBE_HALF_M, R_TOP_DOWN
from dextacwam_ros.sim.scene import FINGER_RADIUS_M, FINGER_Y_M, HIDDEN_CUBE_X_RANGE_M, HIDDEN_CUBE_Y_M, LINKS_M, hidden_cube_xy
from dextacwam_ros.sim.world import SimRobot

# EE -> finger pads along the palm normal, and EE -> fingertips along the approach (fingers straight)
PAD_OFFSET_M = FINGER_Y_M + FINGER_RADIUS_M
TIP_REACH_M = sum(LINKS_M[3]) - 0.025


def smooth_path(points: list[np.ndarray], durations: list[float], t_s: float) -> np.ndarray:
    """The position t_s into a path through `points`, each segment eased (smoothstep) over its duration."""
    for (a, b), d in zip(zip(points, points[1:], strict=False), durations, strict=True):
        if t_s <= d:
            u = max(0.0, t_s) / d
            return a + (b - a) * (u * u * (3.0 - 2.0 * u))
        t_s -= d
    return points[-1].copy()


def retreat_path(p0: np.ndarray, t_s: float, duration_s: float = 0.8) -> tuple[np.ndarray, bool]:
    """The experts' end of a push: back 5 cm off the cube and up 12 cm from p0, eased over duration_s; (position
    t_s in, whether it is done)."""
    u = min(1.0, t_s / duration_s)
    return p0 + np.array([-0.05, 0.0, 0.12]) * (u * u * (3.0 - 2.0 * u)), u >= 1.0


@dataclass(frozen=True)
class PushTask:
    push_m: float = 0.08
    tolerance_m: float = 0.02
    max_tilt_rad: float = 0.35

    def goal(self, cube_start: np.ndarray) -> np.ndarray:
        return cube_start[:3, 3] + np.array([self.push_m, 0.0, 0.0])

    def success(self, cube_start: np.ndarray, cube_now: np.ndarray) -> bool:
        err = np.linalg.norm(cube_now[:2, 3] - self.goal(cube_start)[:2])
        # upright whichever face is up: one of the cube's axes is near vertical
        tilt = min(float(np.arccos(np.clip(abs(cube_now[2, i]), 0.0, 1.0))) for i in range(3))
        on_table = abs(cube_now[2, 3] - CUBE_HALF_M) < 0.01
        return bool(err <= self.tolerance_m and on_table and tilt <= self.max_tilt_rad)


class PushExpert:
    """Scripted expert: EE waypoints from the cube's start pose to behind it, then a push along the goal line with
    feedback on the cube's pose (the sim's state, as a scripted demonstrator has it): forward at `speed_mps`
    until the cube's centre reaches the goal's x (the target leads the palm by 2 cm at most); then back and up."""

    def __init__(self, sim: SimRobot, task: PushTask, speed_mps: float = 0.08, stop_early_m: float = 0.002) -> None:
        self.sim, self.task, self.speed, self.stop_early_m = sim, task, speed_mps, stop_early_m
        self.cube_start = sim.cube_pose()
        c = self.cube_start[:3, 3]
        self.goal = task.goal(self.cube_start)
        self.hand = sim.lay.hands[0] if c[1] >= 0 else sim.lay.hands[-1]
        self.z_push = 0.006 + TIP_REACH_M  # fingertips 6 mm above the table
        x0 = c[0] - CUBE_HALF_M * 1.45 - PAD_OFFSET_M - 0.02  # pads clear of the cube's back whatever its yaw
        start = sim.ee_pose(self.hand)[:3, 3]
        self.approach = [start, np.array([x0, c[1], 0.16]), np.array([x0, c[1], self.z_push])]
        self.durations = [max(0.3, float(np.linalg.norm(b - a)) / 0.25) for a, b in zip(self.approach, self.approach[1:], strict=False)]
        self.phase = "approach"
        self.t_phase = 0.0
        self.p = self.approach[-1].copy()
        self.done = False

    def _smooth(self, t_s: float) -> np.ndarray:
        return smooth_path(self.approach, self.durations, t_s)

    def act(self, dt_s: float) -> np.ndarray:
        """The EE target of the next frame (dt_s after the last call)."""
        self.t_phase += dt_s
        cube = self.sim.cube_pose()[:3, 3]
        if self.phase == "approach":
            p = self._smooth(self.t_phase)
            if self.t_phase >= sum(self.durations):
                self.phase, self.t_phase, self.p = "push", 0.0, p.copy()
        elif self.phase == "push":
            ee = self.sim.ee_pose(self.hand)[:3, 3]
            self.p[0] = min(self.p[0] + self.speed * dt_s, ee[0] + 0.02)  # the target leads the palm by 2 cm at most
            self.p[1] = self.goal[1]  # the hand stays on the goal line (the flat pads square the cube up)
            p = self.p.copy()
            if cube[0] >= self.goal[0] - self.stop_early_m or self.t_phase > 4.0 * self.task.push_m / self.speed:
                self.phase, self.t_phase, self.p = "retreat", 0.0, ee.copy()
        else:
            p, self.done = retreat_path(self.p, self.t_phase)
        return se3.make_pose(R_TOP_DOWN, p)


class HiddenPushExpert:
    """push_hidden's scripted expert, from touch and proprioception only: the approach to behind the nearest cube
    start on the line, fingertips 3.5 cm above the table; then forward at `feel_speed_mps` until a pad of the hand
    touches (its fingertip image's contact, as the tactile node sees it); then the push at `speed_mps` until the
    palm has travelled push_m beyond where it touched (the target leads the palm by 2 cm at most); then back and
    up. Feeling for longer than the start range allows ends the episode (`found` stays False).

    `blind_touch_x` makes it the same motion without touch: it acts as if it touched when the palm reaches that
    x (what a policy blind to the contact can do at best: one push for every start)."""

    def __init__(self, sim: SimRobot, task: PushTask, speed_mps: float = 0.08, feel_speed_mps: float = 0.05,
                 blind_touch_x: float | None = None) -> None:
        self.sim, self.task, self.speed, self.feel_speed = sim, task, speed_mps, feel_speed_mps
        self.blind_touch_x = blind_touch_x
        self.hand = sim.lay.hands[0] if HIDDEN_CUBE_Y_M >= 0 else sim.lay.hands[-1]
        # fingertips 3.5 cm above the table: only the distal links (the pads) face the cube's upper 1.5 cm. Lower,
        # the middle links or the capsule joints meet its top edge first and no fingertip image shows the touch
        # (measured: 2-3 cm pushes before a pad felt it, or none); the longer pinky would press the table.
        self.z_push = 0.035 + TIP_REACH_M
        x0 = HIDDEN_CUBE_X_RANGE_M[0] - CUBE_HALF_M * 1.45 - PAD_OFFSET_M - 0.02
        self.x_feel_end = HIDDEN_CUBE_X_RANGE_M[1] - CUBE_HALF_M + 0.01  # beyond the farthest start's back face
        start = sim.ee_pose(self.hand)[:3, 3]
        self.approach = [start, np.array([x0, HIDDEN_CUBE_Y_M, 0.16]), np.array([x0, HIDDEN_CUBE_Y_M, self.z_push])]
        self.durations = [max(0.3, float(np.linalg.norm(b - a)) / 0.25) for a, b in zip(self.approach, self.approach[1:], strict=False)]
        self.phase, self.t_phase = "approach", 0.0
        self.p = self.approach[-1].copy()
        self.x_touch = float("nan")
        self.found = False
        self.done = False

    def touching(self) -> bool:
        """A pad of the hand is in contact, as its fingertip image shows it (SimRobot.contact_of; not observe(),
        whose arm velocities are differences between its calls)."""
        sim, wr = self.sim, self.sim.wrenches()
        return any(sim.contact_of(sim.taxel_depth((self.hand, f)), wr[(self.hand, f)]).active for f in sim.lay.fingers)

    def act(self, dt_s: float) -> np.ndarray:
        """The EE target of the next frame (dt_s after the last call)."""
        self.t_phase += dt_s
        ee = self.sim.ee_pose(self.hand)[:3, 3]
        if self.phase == "approach":
            p = smooth_path(self.approach, self.durations, self.t_phase)
            if self.t_phase >= sum(self.durations):
                self.phase, self.t_phase, self.p = "feel", 0.0, p.copy()
        elif self.phase == "feel":
            if self.touching() if self.blind_touch_x is None else ee[0] >= self.blind_touch_x:
                self.found, self.x_touch = True, float(ee[0])
                self.phase, self.t_phase, self.p = "push", 0.0, ee.copy()
            elif ee[0] >= self.x_feel_end:
                self.phase, self.t_phase, self.p = "retreat", 0.0, ee.copy()
            else:
                self.p[0] = min(self.p[0] + self.feel_speed * dt_s, ee[0] + 0.01)
            p = self.p.copy()
        elif self.phase == "push":
            self.p[0] = min(self.p[0] + self.speed * dt_s, ee[0] + 0.02)
            p = self.p.copy()
            if ee[0] >= self.x_touch + self.task.push_m or self.t_phase > 4.0 * self.task.push_m / self.speed:
                self.phase, self.t_phase, self.p = "retreat", 0.0, ee.copy()
        else:
            p, self.done = retreat_path(self.p, self.t_phase)
        return se3.make_pose(R_TOP_DOWN, p)


def make_expert(task_name: str, sim: SimRobot, task: PushTask | None = None) -> PushExpert | HiddenPushExpert:
    """The scripted expert of a sim task ("push" or "push_hidden") from the sim's freshly reset state."""
    task = task or PushTask()
    if task_name == "push":
        return PushExpert(sim, task)
    if task_name == "push_hidden":
        if sim.p.task != "push_hidden":
            raise ValueError(f"push_hidden's expert needs a sim built for it (SimParams.task='push_hidden', got {sim.p.task!r})")
        return HiddenPushExpert(sim, task)
    raise ValueError(f"no scripted expert for task {task_name!r} (push, push_hidden)")


def run_push(sim: SimRobot, task: PushTask | None = None, act: bool = True, max_s: float = 8.0,
             task_name: str = "push", expert: PushExpert | HiddenPushExpert | None = None) -> tuple[bool, dict]:
    """One push (or push_hidden) episode from the sim's current (freshly reset) state, with the task's expert (or
    `expert`, made for this sim and task); act=False leaves the robot idle."""
    task = task or PushTask()
    expert = expert or make_expert(task_name, sim, task)
    cube_start = sim.cube_pose()
    names = [n for n in sim.names.hand_joints if n in sim.lay.joints[f"{expert.hand}_hand"]]
    sim.set_hand_targets(names, np.zeros(len(names)))
    n = int(np.ceil(max_s * sim.lay.rate_hz))
    touched = 0
    dt = sim.lay.period_s
    for k in range(n):
        if act:
            sim.set_ee_target(expert.hand, expert.act(dt))
            if expert.done:
                break
        if not sim.step():
            return False, {"blowup": True}
        if k % 3 == 0:
            obs = sim.observe(images=False)
            touched += any(obs.contacts[(expert.hand, f)].active for f in sim.lay.fingers)
    cube = sim.cube_pose()
    info = {"hand": expert.hand, "cube_start": cube_start[:3, 3].round(4).tolist(),
            "cube_end": cube[:3, 3].round(4).tolist(), "goal": task.goal(cube_start).round(4).tolist(),
            "frames": k + 1, "frames_touching": touched * 3}
    if isinstance(expert, HiddenPushExpert):
        info.update(found=expert.found, x_touch=round(expert.x_touch, 4))
    return task.success(cube_start, cube), info


class PushPlan:
    """The push as an open-loop EE plan from the cube's start position (no feedback): what a demonstrator
    outside the sim can follow, e.g. as chunks through the executor. target(t) is the EE pose t seconds
    after the plan starts at `ee_start`."""

    def __init__(self, cube_xyz: np.ndarray, ee_start: np.ndarray, task: PushTask | None = None) -> None:
        task = task or PushTask()
        c = np.asarray(cube_xyz, dtype=np.float64)
        z = 0.006 + TIP_REACH_M
        x0 = c[0] - CUBE_HALF_M * 1.45 - PAD_OFFSET_M - 0.02
        x_end = c[0] - CUBE_HALF_M - PAD_OFFSET_M + task.push_m
        self.points = [np.asarray(ee_start, dtype=np.float64), np.array([x0, c[1], 0.16]), np.array([x0, c[1], z]),
                       np.array([x_end, c[1], z]), np.array([x_end - 0.05, c[1], z + 0.01]), np.array([x_end - 0.06, c[1], 0.16])]
        speeds = (0.25, 0.25, 0.08, 0.2, 0.25)  # m/s per segment: slow while pushing
        self.durations = [max(0.3, float(np.linalg.norm(b - a)) / v)
                          for a, b, v in zip(self.points[:-1], self.points[1:], speeds, strict=True)]
        self.duration_s = float(sum(self.durations))

    def target(self, t_s: float) -> np.ndarray:
        return se3.make_pose(R_TOP_DOWN, smooth_path(self.points, self.durations, t_s))


def seeded_cube_start(seed: int, layout: object, task: str = "push") -> np.ndarray:
    """The cube's start position of a seed and task (as SimRobot.reset places it), without a sim."""
    from dextacwam_ros.recorder.scenario import draw_params

    xy = hidden_cube_xy(seed) if task == "push_hidden" else draw_params("handover", int(seed), 10.0, layout).cube_xy
    return np.array([*xy, CUBE_HALF_M])
