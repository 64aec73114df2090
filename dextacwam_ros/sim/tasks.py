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

`handover`: the cube starts on the left hand's side (the recorder's placement moved HANDOVER_CUBE_DY_M in y) and
must end at HANDOVER_MID_Y_M in y and push_m forward of its start in x, which no hand reaches alone in the
expert's way: the left hand pushes it sideways across the midline, palm facing -y, and retreats; the right hand
then takes it over and pushes it forward (HandoverExpert). Success adds to the push's (at the goal, on the table,
upright) that both hands have touched the cube (SimRobot.cube_touched). It is a handover by pushing: the capsule
hands do not grasp.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

import numpy as np

from dextacwam_ros.core import se3
from dextacwam_ros.recorder.scenario import CUBE_HALF_M, R_TOP_DOWN
from dextacwam_ros.sim.config import SIM_TASKS
from dextacwam_ros.sim.scene import (
    FINGER_RADIUS_M,
    FINGER_Y_M,
    HANDOVER_MID_Y_M,
    HIDDEN_CUBE_X_RANGE_M,
    HIDDEN_CUBE_Y_M,
    LINKS_M,
    task_cube_start,
)
from dextacwam_ros.sim.world import SimRobot

# EE -> finger pads along the palm normal, and EE -> fingertips along the approach (fingers straight)
PAD_OFFSET_M = FINGER_Y_M + FINGER_RADIUS_M
TIP_REACH_M = sum(LINKS_M[3]) - 0.025
# the palm turned a quarter about the vertical: pads facing -y (handover's sideways push by the left hand)
R_SIDE_PUSH = se3.so3_exp(np.array([0.0, 0.0, -np.pi / 2])) @ R_TOP_DOWN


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

    def success(self, cube_start: np.ndarray, cube_now: np.ndarray, touched: Collection[str] = ()) -> bool:
        """At the goal, on the table and upright (`touched`, the hands that touched the cube, does not matter)."""
        return placed(cube_now, self.goal(cube_start), self.tolerance_m, self.max_tilt_rad)


def placed(cube_now: np.ndarray, goal: np.ndarray, tolerance_m: float, max_tilt_rad: float) -> bool:
    """The cube's centre within tolerance_m of the goal in the table plane, on the table, upright."""
    err = np.linalg.norm(cube_now[:2, 3] - goal[:2])
    # upright whichever face is up: one of the cube's axes is near vertical
    tilt = min(float(np.arccos(np.clip(abs(cube_now[2, i]), 0.0, 1.0))) for i in range(3))
    on_table = abs(cube_now[2, 3] - CUBE_HALF_M) < 0.01
    return bool(err <= tolerance_m and on_table and tilt <= max_tilt_rad)


@dataclass(frozen=True)
class HandoverTask:
    """The cube from the left hand's side to mid_y_m across the midline and push_m forward, by both hands."""

    hands: tuple[str, ...]
    push_m: float = 0.08
    mid_y_m: float = HANDOVER_MID_Y_M
    tolerance_m: float = 0.02
    max_tilt_rad: float = 0.35

    def goal(self, cube_start: np.ndarray) -> np.ndarray:
        return np.array([cube_start[0, 3] + self.push_m, self.mid_y_m, cube_start[2, 3]])

    def success(self, cube_start: np.ndarray, cube_now: np.ndarray, touched: Collection[str] = ()) -> bool:
        """Placed at the goal, and every hand has touched the cube on the way (a one-handed push fails)."""
        return set(self.hands) <= set(touched) and placed(cube_now, self.goal(cube_start), self.tolerance_m,
                                                            self.max_tilt_rad)


Task = PushTask | HandoverTask


# The cube counts as at rest below this speed between two judgements (a push moves it at 5 cm/s or more)
REST_SPEED_MPS = 0.01


class SettledSuccess:
    """A task's success in a running episode: its goal met with the cube at rest, held for settle_s.

    The goal window is 2 cm wide and a push moves the cube through it: judged at the first frame inside, a push
    that does not stop there (one blind to where the cube is, pushing on past every goal) would count as a success
    that the episode's end does not show. Here a judgement counts when the task's goal is met and the cube moved
    at most rest_speed_mps since the previous judgement; success once such judgements have followed each other for
    settle_s. settle_s 0: the first judgement that meets the goal, at rest or not."""

    def __init__(self, task: Task, settle_s: float, rest_speed_mps: float = REST_SPEED_MPS) -> None:
        if settle_s < 0 or rest_speed_mps <= 0:
            raise ValueError(f"settle_s must be >= 0 and rest_speed_mps > 0, got {settle_s}, {rest_speed_mps}")
        self.task, self.settle_s, self.rest_speed_mps = task, settle_s, rest_speed_mps
        self._prev: tuple[float, np.ndarray] | None = None
        self._since_s: float | None = None

    def update(self, t_s: float, cube_start: np.ndarray, cube_now: np.ndarray, touched: Collection[str] = ()) -> bool:
        """Judge the cube at t_s (s, increasing): whether the success holds now (goal met, settled)."""
        met = self.task.success(cube_start, cube_now, touched)
        if met and self.settle_s > 0:
            prev, self._prev = self._prev, (t_s, cube_now[:3, 3].copy())
            if prev is None or t_s <= prev[0]:
                met = False
            else:
                met = float(np.linalg.norm(cube_now[:3, 3] - prev[1])) / (t_s - prev[0]) <= self.rest_speed_mps
        else:
            self._prev = (t_s, cube_now[:3, 3].copy())
        if not met:
            self._since_s = None
            return False
        if self._since_s is None:
            self._since_s = t_s
        return t_s - self._since_s >= self.settle_s - 1e-9


def make_task(task_name: str, hands: tuple[str, ...]) -> Task:
    """The success rule of a sim task (config.SIM_TASKS) for a layout's hands."""
    if task_name in ("push", "push_hidden"):
        return PushTask()
    if task_name == "handover":
        return HandoverTask(tuple(hands))
    raise ValueError(f"unknown sim task {task_name!r} ({', '.join(SIM_TASKS)})")


def _approach(start: np.ndarray, above: np.ndarray, down: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
    """Waypoints start -> above -> down and their durations at 0.25 m/s (0.3 s at least each)."""
    points = [start, above, down]
    return points, [max(0.3, float(np.linalg.norm(b - a)) / 0.25) for a, b in zip(points, points[1:], strict=False)]


class _OneHand:
    """The multi-hand interface of a one-hand expert: `hands` and `targets(dt)` ({hand: EE target})."""

    hand: str

    @property
    def hands(self) -> tuple[str, ...]:
        return (self.hand,)

    def act(self, dt_s: float) -> np.ndarray:
        raise NotImplementedError

    def targets(self, dt_s: float) -> dict[str, np.ndarray]:
        return {self.hand: self.act(dt_s)}


class PushExpert(_OneHand):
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
        self.approach, self.durations = _approach(start, np.array([x0, c[1], 0.16]), np.array([x0, c[1], self.z_push]))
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


class HiddenPushExpert(_OneHand):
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
        self.approach, self.durations = _approach(start, np.array([x0, HIDDEN_CUBE_Y_M, 0.16]),
                                                  np.array([x0, HIDDEN_CUBE_Y_M, self.z_push]))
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


class HandoverExpert:
    """handover's scripted expert (feedback on the cube's pose, as PushExpert): the left hand approaches the cube's
    +y side with its pads facing -y (R_SIDE_PUSH) and pushes it sideways at `speed_mps` until the cube's centre
    reaches the task's mid_y_m, then backs off (+y) and up; the right hand then approaches behind the cube where it
    now is, pushes it forward (+x) until its centre reaches the goal's x, then backs off and up. One hand moves at
    a time; the other keeps its last target."""

    def __init__(self, sim: SimRobot, task: HandoverTask, speed_mps: float = 0.08, stop_early_m: float = 0.002) -> None:
        self.sim, self.task, self.speed, self.stop_early_m = sim, task, speed_mps, stop_early_m
        self.left, self.right = sim.lay.hands[0], sim.lay.hands[-1]
        self.cube_start = sim.cube_pose()
        c = self.cube_start[:3, 3]
        self.goal = task.goal(self.cube_start)
        self.z_push = 0.006 + TIP_REACH_M  # fingertips 6 mm above the table
        y0 = c[1] + CUBE_HALF_M * 1.45 + PAD_OFFSET_M + 0.02  # pads clear of the cube's +y face whatever its yaw
        self.points, self.durations = _approach(sim.ee_pose(self.left)[:3, 3], np.array([c[0], y0, 0.16]),
                                                np.array([c[0], y0, self.z_push]))
        self.phase, self.t_phase = "left_approach", 0.0
        self.p = self.points[-1].copy()
        self.done = False

    @property
    def hands(self) -> tuple[str, ...]:
        return (self.left, self.right)

    def targets(self, dt_s: float) -> dict[str, np.ndarray]:
        """The EE target of the hand that moves in the next frame (dt_s after the last call)."""
        self.t_phase += dt_s
        sim, cube = self.sim, self.sim.cube_pose()[:3, 3]
        if self.phase == "left_approach":
            p = smooth_path(self.points, self.durations, self.t_phase)
            if self.t_phase >= sum(self.durations):
                self.phase, self.t_phase, self.p = "left_push", 0.0, p.copy()
            return {self.left: se3.make_pose(R_SIDE_PUSH, p)}
        if self.phase == "left_push":
            ee = sim.ee_pose(self.left)[:3, 3]
            self.p[1] = max(self.p[1] - self.speed * dt_s, ee[1] - 0.02)  # the target leads the palm by 2 cm at most
            self.p[0] = self.cube_start[0, 3]
            if cube[1] <= self.task.mid_y_m + self.stop_early_m or self.t_phase > 6.0:
                self.phase, self.t_phase, self.p = "left_retreat", 0.0, ee.copy()
            return {self.left: se3.make_pose(R_SIDE_PUSH, self.p.copy())}
        if self.phase == "left_retreat":
            u = min(1.0, self.t_phase / 0.8)
            p = self.p + np.array([0.0, 0.05, 0.12]) * (u * u * (3.0 - 2.0 * u))
            if u >= 1.0:  # the right hand's approach, to behind the cube where the left hand left it
                x0 = cube[0] - CUBE_HALF_M * 1.45 - PAD_OFFSET_M - 0.02
                self.points, self.durations = _approach(sim.ee_pose(self.right)[:3, 3], np.array([x0, cube[1], 0.16]),
                                                        np.array([x0, cube[1], self.z_push]))
                self.phase, self.t_phase = "right_approach", 0.0
            return {self.left: se3.make_pose(R_SIDE_PUSH, p)}
        if self.phase == "right_approach":
            p = smooth_path(self.points, self.durations, self.t_phase)
            if self.t_phase >= sum(self.durations):
                self.phase, self.t_phase, self.p = "right_push", 0.0, p.copy()
            return {self.right: se3.make_pose(R_TOP_DOWN, p)}
        if self.phase == "right_push":
            ee = sim.ee_pose(self.right)[:3, 3]
            self.p[0] = min(self.p[0] + self.speed * dt_s, ee[0] + 0.02)
            self.p[1] = self.goal[1]
            if cube[0] >= self.goal[0] - self.stop_early_m or self.t_phase > 4.0 * self.task.push_m / self.speed:
                self.phase, self.t_phase, self.p = "right_retreat", 0.0, ee.copy()
            return {self.right: se3.make_pose(R_TOP_DOWN, self.p.copy())}
        p, self.done = retreat_path(self.p, self.t_phase)
        return {self.right: se3.make_pose(R_TOP_DOWN, p)}


Expert = PushExpert | HiddenPushExpert | HandoverExpert


def make_expert(task_name: str, sim: SimRobot, task: Task | None = None) -> Expert:
    """The scripted expert of a sim task (config.SIM_TASKS) from the sim's freshly reset state."""
    if task_name not in SIM_TASKS:
        raise ValueError(f"no scripted expert for task {task_name!r} ({', '.join(SIM_TASKS)})")
    task = task or make_task(task_name, sim.lay.hands)
    if task_name in ("push_hidden", "handover") and sim.p.task != task_name:
        raise ValueError(f"{task_name}'s expert needs a sim built for it (SimParams.task={task_name!r}, got {sim.p.task!r})")
    if task_name == "push" and isinstance(task, PushTask):
        return PushExpert(sim, task)
    if task_name == "push_hidden" and isinstance(task, PushTask):
        return HiddenPushExpert(sim, task)
    if task_name == "handover" and isinstance(task, HandoverTask):
        return HandoverExpert(sim, task)
    raise ValueError(f"no scripted expert for task {task_name!r} with {type(task).__name__} ({', '.join(SIM_TASKS)})")


def run_task(sim: SimRobot, task: Task | None = None, act: bool = True, max_s: float = 8.0,
             task_name: str = "push", expert: Expert | None = None) -> tuple[bool, dict]:
    """One episode of a sim task from the sim's current (freshly reset) state, with the task's expert (or `expert`,
    made for this sim and task); act=False leaves the robot idle."""
    task = task or make_task(task_name, sim.lay.hands)
    expert = expert or make_expert(task_name, sim, task)
    cube_start = sim.cube_pose()
    names = [n for n in sim.names.hand_joints if any(n in sim.lay.joints[f"{h}_hand"] for h in expert.hands)]
    sim.set_hand_targets(names, np.zeros(len(names)))
    n = int(np.ceil(max_s * sim.lay.rate_hz))
    touched = 0
    dt = sim.lay.period_s
    for k in range(n):
        if act:
            for hand, T in expert.targets(dt).items():
                sim.set_ee_target(hand, T)
            if expert.done:
                break
        if not sim.step():
            return False, {"blowup": True}
        if k % 3 == 0:
            obs = sim.observe(images=False)
            touched += any(obs.contacts[(h, f)].active for h in expert.hands for f in sim.lay.fingers)
    cube = sim.cube_pose()
    info = {"hands": list(expert.hands), "cube_start": cube_start[:3, 3].round(4).tolist(),
            "cube_end": cube[:3, 3].round(4).tolist(), "goal": task.goal(cube_start).round(4).tolist(),
            "frames": k + 1, "frames_touching": touched * 3, "cube_touched": sorted(sim.cube_touched)}
    if isinstance(expert, HiddenPushExpert):
        info.update(found=expert.found, x_touch=round(expert.x_touch, 4))
    return task.success(cube_start, cube, sim.cube_touched), info


class PushPlan:
    """The push as an open-loop EE plan from the cube's start position (no feedback): what a demonstrator
    outside the sim can follow, e.g. as chunks through the executor. target(t) is the EE pose t seconds
    after the plan starts at `ee_start`; targets(t) is {hand: target(t)}."""

    def __init__(self, cube_xyz: np.ndarray, ee_start: np.ndarray, task: PushTask | None = None, hand: str = "") -> None:
        self.hand = hand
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

    def targets(self, t_s: float) -> dict[str, np.ndarray]:
        return {self.hand: self.target(t_s)}


class HandoverPlan:
    """handover as an open-loop plan from the cube's start (HandoverExpert's motion without feedback): the left
    hand's sideways push to where the cube's centre reaches the task's mid_y_m, its retreat, then the right hand's
    forward push of the cube from there. targets(t) is {hand: EE pose} t seconds after the plan starts at the
    hands' `ee_start` positions; each hand holds its start before its part and its last pose after."""

    def __init__(self, cube_xyz: np.ndarray, ee_start: dict[str, np.ndarray], task: HandoverTask) -> None:
        c = np.asarray(cube_xyz, dtype=np.float64)
        self.left, self.right = task.hands[0], task.hands[-1]
        z = 0.006 + TIP_REACH_M
        y0 = c[1] + CUBE_HALF_M * 1.45 + PAD_OFFSET_M + 0.02
        y_end = task.mid_y_m + CUBE_HALF_M + PAD_OFFSET_M  # the pads at the cube's +y face once it is at mid_y
        self.left_points = [np.asarray(ee_start[self.left], dtype=np.float64), np.array([c[0], y0, 0.16]),
                            np.array([c[0], y0, z]), np.array([c[0], y_end, z]), np.array([c[0], y_end + 0.05, z + 0.01]),
                            np.array([c[0], y_end + 0.06, 0.16])]
        x0 = c[0] - CUBE_HALF_M * 1.45 - PAD_OFFSET_M - 0.02
        x_end = c[0] - CUBE_HALF_M - PAD_OFFSET_M + task.push_m
        m = task.mid_y_m
        self.right_points = [np.asarray(ee_start[self.right], dtype=np.float64), np.array([x0, m, 0.16]),
                             np.array([x0, m, z]), np.array([x_end, m, z]), np.array([x_end - 0.05, m, z + 0.01]),
                             np.array([x_end - 0.06, m, 0.16])]
        speeds = (0.25, 0.25, 0.08, 0.2, 0.25)  # m/s per segment: slow while pushing
        dur = lambda pts: [max(0.3, float(np.linalg.norm(b - a)) / v)  # noqa: E731
                           for a, b, v in zip(pts[:-1], pts[1:], speeds, strict=True)]
        self.left_durations, self.right_durations = dur(self.left_points), dur(self.right_points)
        self.t_right = float(sum(self.left_durations))
        self.duration_s = self.t_right + float(sum(self.right_durations))

    def targets(self, t_s: float) -> dict[str, np.ndarray]:
        return {self.left: se3.make_pose(R_SIDE_PUSH, smooth_path(self.left_points, self.left_durations, t_s)),
                self.right: se3.make_pose(R_TOP_DOWN, smooth_path(self.right_points, self.right_durations, t_s - self.t_right))}


def make_plan(task_name: str, cube_xyz: np.ndarray, ee_start: dict[str, np.ndarray],
              hands: tuple[str, ...]) -> PushPlan | HandoverPlan:
    """A sim task's open-loop plan from the cube's start and the hands' EE start positions: the push (and
    push_hidden: the cube's start is given, so the plan is privileged) by the hand on the cube's side, or the
    handover by both hands."""
    task = make_task(task_name, hands)
    if isinstance(task, HandoverTask):
        return HandoverPlan(cube_xyz, ee_start, task)
    hand = hands[0] if float(cube_xyz[1]) >= 0 else hands[-1]  # the hand on the cube's side, as PushExpert
    return PushPlan(cube_xyz, ee_start[hand], task, hand=hand)


def seeded_cube_start(seed: int, layout: object, task: str = "push") -> np.ndarray:
    """The cube's start position of a seed and task (as SimRobot.reset places it), without a sim."""
    from dextacwam_ros.recorder.scenario import draw_params

    ep = draw_params("handover", int(seed), 10.0, layout)
    x, y, _ = task_cube_start(task, int(seed), ep.cube_xy, ep.cube_yaw_rad)
    return np.array([x, y, CUBE_HALF_M])
