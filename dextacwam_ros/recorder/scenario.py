"""Scripted bimanual episodes (handover, handover_touch, wipe): per-frame EE plans, grasp closures, cube pose, contacts.

Frames are base_link: x forward, y left, z up, table top at z = 0. A hand frame has z = approach
(wrist -> fingertips), y = palm normal (the side fingers curl towards), x = y cross z.
All randomness comes from the episode seed, drawn once up front, so an episode is a pure function of
(task, duration, seed).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from dextacwam_ros.core import se3

CUBE_HALF_M = 0.025
TOOL_OFFSET_M = 0.11  # wrist -> EE (grasp) point along the approach axis
LAG_S = 0.05  # the measured pose and closure trail the command (tracking controller)
MAX_NORMAL_N = 8.0
TASKS = ("handover", "handover_touch", "wipe")

# handover_touch: the receiving (right) hand's closure while it feels for the cube, and the demonstrator's
# reaction, in episode fractions. The closure rises linearly from FEEL_START at 1 / FEEL_SPAN per episode;
# the fingertips meet the cube at the episode's hidden `touch_closure`; REACT_DELAY after the measured closure
# reaches it, the hand squeezes and the handover proceeds.
FEEL_START = 0.54
FEEL_SPAN = 0.30
REACT_DELAY = 0.03
TOUCH_CLOSURE_RANGE = (0.25, 0.65)


def _rot_from_axes(z_axis: np.ndarray, y_hint: np.ndarray) -> np.ndarray:
    """Rotation whose z column is z_axis and y column is as close as possible to y_hint."""
    z = z_axis / np.linalg.norm(z_axis)
    y = y_hint - np.dot(y_hint, z) * z
    y /= np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z], axis=-1)


R_TOP_DOWN = _rot_from_axes(np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]))  # approach down, palm faces +x


def _smooth(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


@dataclass(frozen=True)
class Key:
    """A keyframe of one hand's plan: time fraction, EE position, EE rotation and commanded closure."""

    t: float
    p: tuple[float, float, float]
    R: Any
    closure: float


def _sample_plan(keys: list[Key], s: float) -> tuple[np.ndarray, float]:
    """EE pose (4x4) and closure at episode fraction s (smoothstep between keyframes)."""
    if s <= keys[0].t:
        k = keys[0]
        return se3.make_pose(np.asarray(k.R), np.asarray(k.p)), k.closure
    for a, b in zip(keys, keys[1:], strict=False):
        if s <= b.t:
            u = _smooth((s - a.t) / max(b.t - a.t, 1e-9))
            Ta = se3.make_pose(np.asarray(a.R), np.asarray(a.p))
            Tb = se3.make_pose(np.asarray(b.R), np.asarray(b.p))
            return se3.interpolate(Ta, Tb, u), a.closure + (b.closure - a.closure) * u
    k = keys[-1]
    return se3.make_pose(np.asarray(k.R), np.asarray(k.p)), k.closure


@dataclass
class Contact:
    """Contact of one fingertip: pressure in [0, 1], centre on the sensor (px), shear (px)."""

    pressure: float = 0.0
    center_uv: tuple[float, float] = (160.0, 120.0)
    shear_uv: tuple[float, float] = (0.0, 0.0)

    @property
    def active(self) -> bool:
        return self.pressure > 0.0


@dataclass
class FrameState:
    """Everything the renderers and message builders need for one 30 Hz frame."""

    t_s: float
    T_cmd: dict[str, np.ndarray]  # hand -> commanded EE pose (4x4, base frame)
    T_meas: dict[str, np.ndarray]  # hand -> measured EE pose
    closure_cmd: dict[str, np.ndarray]  # hand -> per-finger commanded closure [5]
    closure_meas: dict[str, np.ndarray]  # hand -> per-finger measured closure [5] (stops at contact)
    T_cube: np.ndarray
    contacts: dict[tuple[str, str], Contact] = field(default_factory=dict)
    cloth_xy: tuple[float, float] | None = None  # wipe: cloth centre under the right hand


@dataclass(frozen=True)
class EpisodeParams:
    """The seeded parameters of one episode (written into the bag's metadata)."""

    task: str
    seed: int
    duration_s: float
    cube_xy: tuple[float, float]
    cube_yaw_rad: float
    handover_xyz: tuple[float, float, float]
    cube_rgb: tuple[int, int, int]
    table_rgb: tuple[int, int, int]
    contact_uv: tuple[tuple[float, float], ...]  # per finger (global order), sensor px
    grasp_fingers: tuple[str, ...]
    closure_contact: float
    time_jitter: float
    touch_closure: float | None = None  # handover_touch: receiving-hand closure at which its fingertips meet the cube

    def as_dict(self) -> dict[str, Any]:
        """Every set field (a task's own fields only: handover's dict has no touch_closure)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items() if v is not None}


def draw_params(task: str, seed: int, duration_s: float, layout: Any) -> EpisodeParams:
    """Draw the episode's random parameters from its seed."""
    if task not in TASKS:
        raise ValueError(f"task must be one of {list(TASKS)}, got {task!r}")
    rng = np.random.default_rng(seed)
    h, w = layout.tactile_native_hw
    n_f = layout.n_fingers_total
    uv = tuple((float(w / 2 + rng.uniform(-0.15, 0.15) * w), float(h / 2 + rng.uniform(-0.15, 0.15) * h)) for _ in range(n_f))
    fingers = tuple(layout.fingers[:3]) if rng.uniform() < 0.5 else tuple(layout.fingers[:4])
    params = EpisodeParams(
        task=task,
        seed=int(seed),
        duration_s=float(duration_s),
        cube_xy=(float(0.45 + rng.uniform(-0.04, 0.04)), float(0.16 + rng.uniform(-0.03, 0.03))),
        cube_yaw_rad=float(rng.uniform(-0.3, 0.3)),
        handover_xyz=(float(0.42 + rng.uniform(-0.03, 0.03)), float(rng.uniform(-0.02, 0.02)), float(0.20 + rng.uniform(-0.02, 0.03))),
        cube_rgb=tuple(int(c) for c in rng.integers(40, 230, size=3)),
        table_rgb=tuple(int(c) for c in (150 + rng.integers(-20, 20), 130 + rng.integers(-20, 20), 105 + rng.integers(-20, 20))),
        contact_uv=uv,
        grasp_fingers=fingers,
        closure_contact=float(rng.uniform(0.55, 0.65)),
        time_jitter=float(rng.uniform(-0.02, 0.02)),
    )
    if task == "handover_touch":  # drawn after the shared fields: the same seed gives the same scene as handover
        params = replace(params, touch_closure=float(rng.uniform(*TOUCH_CLOSURE_RANGE)))
    return params


def touch_reaction(p: EpisodeParams) -> tuple[float, float]:
    """handover_touch: (contact, reaction) episode fractions. Contact: the measured closure (the command delayed
    by the 50 ms tracking lag) reaches touch_closure; reaction: REACT_DELAY later the hand squeezes."""
    if p.touch_closure is None:
        raise ValueError(f"task {p.task!r} has no touch_closure")
    s_contact = FEEL_START + FEEL_SPAN * p.touch_closure + LAG_S / p.duration_s
    return s_contact, s_contact + REACT_DELAY


class Episode:
    """Frame-by-frame state of a scripted episode (deterministic given its parameters)."""

    def __init__(self, params: EpisodeParams, layout: Any) -> None:
        self.p = params
        self.lay = layout
        self.hands = tuple(layout.hands)
        self.fingers = tuple(layout.fingers)
        self.rng = np.random.default_rng(params.seed + 1)
        plans = {"handover": self._handover_keys, "handover_touch": self._touch_keys, "wipe": self._wipe_keys}
        self.keys = plans[params.task]()
        self._holder_offset: dict[str, np.ndarray] = {}
        self._cube = se3.make_pose(se3.so3_exp(np.array([0.0, 0.0, params.cube_yaw_rad])),
                                   np.array([*params.cube_xy, CUBE_HALF_M]))
        self._prev_T: dict[str, np.ndarray] = {}
        self._lag_s = LAG_S
        wipe_start = self.keys[self.hands[1]][2].p if params.task == "wipe" else (0.0, 0.0, 0.0)
        self._cloth_xy = (float(wipe_start[0]), float(wipe_start[1]))

    # -- plans -----------------------------------------------------------------------------------
    def _handover_keys(self) -> dict[str, list[Key]]:
        p, j = self.p, self.p.time_jitter
        cx, cy = p.cube_xy
        hx, hy, hz = p.handover_xyz
        R_l = R_TOP_DOWN @ se3.so3_exp(np.array([0.0, 0.0, p.cube_yaw_rad]))
        R_r = _rot_from_axes(np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]))  # approach +y (towards left)
        grasp_z = CUBE_HALF_M + 0.005
        home_l, home_r = (0.28, 0.30, 0.28), (0.28, -0.30, 0.28)
        c = 1.0
        left = [
            Key(0.00, home_l, R_TOP_DOWN, 0.0), Key(0.14 + j, (cx, cy, 0.13), R_l, 0.0),
            Key(0.24 + j, (cx, cy, grasp_z), R_l, 0.0), Key(0.31 + j, (cx, cy, grasp_z), R_l, c),
            Key(0.48 + j, (hx, hy + 0.02, hz), R_TOP_DOWN, c), Key(0.66, (hx, hy + 0.02, hz), R_TOP_DOWN, c),
            Key(0.72, (hx, hy + 0.02, hz), R_TOP_DOWN, 0.0), Key(0.84, (hx - 0.05, hy + 0.12, hz + 0.08), R_TOP_DOWN, 0.0),
            Key(1.00, home_l, R_TOP_DOWN, 0.0),
        ]
        place = (hx, -0.16, CUBE_HALF_M + 0.005)
        right = [
            Key(0.00, home_r, R_TOP_DOWN, 0.0), Key(0.46, home_r, R_TOP_DOWN, 0.0),
            Key(0.56, (hx, hy - 0.09, hz - 0.005), R_r, 0.0), Key(0.60, (hx, hy - 0.015, hz - 0.005), R_r, 0.0),
            Key(0.66, (hx, hy - 0.015, hz - 0.005), R_r, c), Key(0.74, (hx, hy - 0.015, hz - 0.005), R_r, c),
            Key(0.86, (place[0], place[1], place[2] + 0.002), R_r, c), Key(0.91, (place[0], place[1], place[2] + 0.002), R_r, 0.0),
            Key(1.00, (place[0] - 0.06, place[1] - 0.10, 0.20), R_r, 0.0),
        ]
        return {self.hands[0]: left, self.hands[1]: right}

    def _touch_keys(self) -> dict[str, list[Key]]:
        """handover_touch: the handover, but the receiving hand closes slowly around the cube until its fingertips
        feel it (at the hidden touch_closure), then squeezes; the giver releases and the receiver carries the cube
        away only after that reaction. Until the reaction every pose and closure is the same whatever
        touch_closure is: nothing but touch tells when the fingertips met the cube."""
        p = self.p
        hx, hy, hz = p.handover_xyz
        left = [k for k in self._handover_keys()[self.hands[0]] if k.t <= 0.48 + p.time_jitter]
        _, s_r = touch_reaction(p)
        hold, c = left[-1].p, left[-1].closure
        left += [Key(s_r + 0.02, hold, R_TOP_DOWN, c), Key(s_r + 0.05, hold, R_TOP_DOWN, 0.0),
                 Key(s_r + 0.15, (hx - 0.05, hy + 0.12, hz + 0.08), R_TOP_DOWN, 0.0),
                 Key(1.00, (0.28, 0.30, 0.28), R_TOP_DOWN, 0.0)]
        R_r = _rot_from_axes(np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
        home_r, grasp = (0.28, -0.30, 0.28), (hx, hy - 0.015, hz - 0.005)
        place = (hx, -0.16, CUBE_HALF_M + 0.007)
        right = [  # closures here are for reading only: _touch_closure gives the receiving hand's closure
            Key(0.00, home_r, R_TOP_DOWN, 0.0), Key(0.40, home_r, R_TOP_DOWN, 0.0),
            Key(0.50, (hx, hy - 0.09, hz - 0.005), R_r, 0.0), Key(FEEL_START, grasp, R_r, 0.0),
            Key(s_r + 0.05, grasp, R_r, 1.0), Key(s_r + 0.15, place, R_r, 1.0), Key(s_r + 0.18, place, R_r, 0.0),
            Key(1.00, (place[0] - 0.06, place[1] - 0.10, 0.20), R_r, 0.0),
        ]
        return {self.hands[0]: left, self.hands[1]: right}

    def _touch_closure(self, s: float) -> float:
        """handover_touch: the receiving hand's commanded closure at episode fraction s."""
        _, s_r = touch_reaction(self.p)
        feel = min(max((s - FEEL_START) / FEEL_SPAN, 0.0), 1.0)
        if s < s_r:
            return feel
        c_r = min(max((s_r - FEEL_START) / FEEL_SPAN, 0.0), 1.0)
        if s < s_r + 0.15:
            return c_r + (1.0 - c_r) * _smooth((s - s_r) / 0.02)  # squeeze
        return 1.0 - _smooth((s - s_r - 0.15) / 0.03)  # open at the place pose

    def _wipe_keys(self) -> dict[str, list[Key]]:
        hx, _, _ = self.p.handover_xyz
        R_w = _rot_from_axes(np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]))
        z_touch = 0.012  # EE below the free-fingertip height -> sustained contact
        y0, y1 = -0.30, -0.06
        left = [Key(0.0, (0.28, 0.30, 0.28), R_TOP_DOWN, 0.0), Key(1.0, (0.30, 0.28, 0.26), R_TOP_DOWN, 0.0)]
        right = [
            Key(0.00, (0.28, -0.30, 0.28), R_w, 0.0), Key(0.15, (hx, y0, 0.10), R_w, 0.35),
            Key(0.22, (hx, y0, z_touch), R_w, 0.35), Key(0.42, (hx, y1, z_touch), R_w, 0.35),
            Key(0.62, (hx, y0, z_touch), R_w, 0.35), Key(0.82, (hx, y1, z_touch), R_w, 0.35),
            Key(0.90, (hx, y1, 0.12), R_w, 0.0), Key(1.00, (0.28, -0.30, 0.28), R_w, 0.0),
        ]
        return {self.hands[0]: left, self.hands[1]: right}

    # -- per frame -------------------------------------------------------------------------------
    def frame(self, k: int, rate_hz: float) -> FrameState:
        """State of frame k (call with k = 0, 1, 2, ... in order: grasps are stateful)."""
        t_s = k / rate_hz
        s = t_s / self.p.duration_s
        s_meas = (t_s - self._lag_s) / self.p.duration_s
        T_cmd, T_meas, cl_cmd, cl_meas = {}, {}, {}, {}
        for h in self.hands:
            T_cmd[h], c_cmd = _sample_plan(self.keys[h], s)
            T_meas[h], c_lag = _sample_plan(self.keys[h], s_meas)
            cl_cmd[h] = np.full(len(self.fingers), c_cmd)
            cl_meas[h] = np.full(len(self.fingers), c_lag)
        contacts = {(h, f): Contact(center_uv=self.p.contact_uv[self.lay.finger_index(h, f)]) for h in self.hands for f in self.fingers}
        if self.p.task == "handover_touch":
            h = self.hands[1]
            cl_cmd[h] = np.full(len(self.fingers), self._touch_closure(s))
            cl_meas[h] = np.full(len(self.fingers), self._touch_closure(s_meas))
        state = FrameState(t_s, T_cmd, T_meas, cl_cmd, cl_meas, self._cube, contacts)
        if self.p.task == "handover":
            self._handover_contacts(state)
        elif self.p.task == "handover_touch":
            tc = float(self.p.touch_closure)  # type: ignore[arg-type]
            _, s_r = touch_reaction(self.p)
            c_r = self._touch_closure(s_r)  # the squeeze stops the fingers where they were when it began
            self._handover_contacts(state, contact={self.hands[1]: (tc, c_r)})
        else:
            self._wipe_contacts(state)
        self._prev_T = {h: T_meas[h] for h in self.hands}
        return state

    def _accel_shear(self, h: str, T: np.ndarray) -> np.ndarray:
        prev = self._prev_T.get(h)
        v = np.zeros(3) if prev is None else (T[:3, 3] - prev[:3, 3])
        return (T[:3, :3].T @ v)[:2] * 60.0  # motion in the hand frame -> px of shear

    def _handover_contacts(self, st: FrameState, contact: dict[str, tuple[float, float]] | None = None) -> None:
        """Grasps of the cube. contact: hand -> (closure at which its fingertips meet the cube, closure at which
        they stop); default for every hand (closure_contact, closure_contact)."""
        th_all = self.p.closure_contact
        limits = {h: (contact or {}).get(h, (th_all, th_all)) for h in self.hands}
        gripping = []
        for h in self.hands:
            at_cube = np.linalg.norm(st.T_meas[h][:3, 3] - self._cube[:3, 3]) < 0.06
            c = float(st.closure_meas[h][0])
            if at_cube and c >= limits[h][0]:
                gripping.append(h)
        for h in list(self._holder_offset):
            if h not in gripping:
                del self._holder_offset[h]
        for h in gripping:
            if h not in self._holder_offset:
                self._holder_offset[h] = se3.relative(st.T_meas[h], self._cube)
        if self._holder_offset:
            first = next(iter(self._holder_offset))  # the hand that grasped first carries the cube
            self._cube = st.T_meas[first] @ self._holder_offset[first]
        elif self._cube[2, 3] > CUBE_HALF_M:  # released: the cube drops onto the table, upright
            T = self._cube.copy()
            T[2, 3] = CUBE_HALF_M
            yaw = np.arctan2(T[1, 0], T[0, 0])
            T[:3, :3] = se3.so3_exp(np.array([0.0, 0.0, yaw]))
            self._cube = T
        st.T_cube = self._cube
        n_hold = max(len(gripping), 1)
        for h in gripping:
            th, stop = limits[h]
            c_cmd = float(st.closure_cmd[h][0])
            squeeze = min(max((c_cmd - th) / (1.0 - th), 0.0), 1.0)
            lifted = self._cube[2, 3] > CUBE_HALF_M + 0.01
            load = (1.0 / n_hold) * (1.0 if lifted else 0.2)
            acc = self._accel_shear(h, st.T_meas[h])
            for i, f in enumerate(self.fingers):
                if f not in self.p.grasp_fingers:
                    continue
                st.closure_meas[h][i] = min(st.closure_meas[h][i], stop)  # the finger stops on the cube
                ct = st.contacts[(h, f)]
                ct.pressure = 0.35 + 0.6 * squeeze
                ct.shear_uv = (float(acc[0] + 1.5 * np.sin(i)), float(6.0 * load + acc[1]))

    def _wipe_contacts(self, st: FrameState) -> None:
        h = self.hands[1]
        T = st.T_meas[h]
        depth = 0.03 - T[2, 3]  # fingertips reach ~3 cm below the EE point
        acc = self._accel_shear(h, T)
        if depth > 0.0:  # the cloth is dragged only while the fingers press on it
            self._cloth_xy = (float(T[0, 3]), float(T[1, 3]))
        st.cloth_xy = self._cloth_xy
        if depth <= 0.0:
            return
        for i, f in enumerate(self.fingers[1:4], start=1):
            ct = st.contacts[(h, f)]
            ct.pressure = float(min(1.0, depth / 0.018) * (0.75 + 0.2 * np.sin(2 * np.pi * 0.7 * st.t_s + i)))
            ct.shear_uv = (float(-acc[0] * 1.5), float(-acc[1] * 1.5))


def fingertip_wrench(ct: Contact) -> np.ndarray:
    """Fingertip wrench in the sensor frame [fx, fy, fz, tx, ty, tz] (N, N m) from a contact."""
    if not ct.active:
        return np.zeros(6)
    fn = MAX_NORMAL_N * ct.pressure
    fx, fy = 0.08 * ct.shear_uv[0], 0.08 * ct.shear_uv[1]
    return np.array([fx, fy, -fn, -0.01 * fy, 0.01 * fx, 0.0])
