"""Plausible arm/hand geometry for the synthetic robot: shoulder-elbow-wrist chain, joint angles, fingers.

Not the real robot's kinematics: a 2-link arm (upper arm, forearm) solved in closed form so that the
rendered arm, the joint_states and the EE poses agree with each other.
"""

from __future__ import annotations

import numpy as np

from dextacwam_ros.recorder.scenario import TOOL_OFFSET_M

UPPER_ARM_M = 0.30
FOREARM_M = 0.30
SHOULDER_Y_M = 0.22
SHOULDER_Z_M = 0.34
PALM_LEN_M = 0.085
PALM_HALF_WIDTH_M = 0.04
FINGER_SEG_M = (0.035, 0.03)

# Per-finger joint count of the 22-DoF hand (thumb, index, middle, ring, pinky) and the closed pose (rad).
HAND_JOINTS_PER_FINGER = (5, 4, 4, 4, 5)
_CLOSED = {5: np.array([0.4, 1.1, 0.6, 0.5, 0.4]), 4: np.array([0.0, 1.3, 1.2, 0.8])}


def shoulder(hand_index: int) -> np.ndarray:
    """Shoulder position of a hand (0 = left at +y, 1 = right at -y)."""
    return np.array([0.0, SHOULDER_Y_M if hand_index == 0 else -SHOULDER_Y_M, SHOULDER_Z_M])


def arm_chain(T_ee: np.ndarray, hand_index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(shoulder, elbow, wrist) positions for an EE pose; the elbow bends outwards and up."""
    S = shoulder(hand_index)
    W = T_ee[:3, 3] - TOOL_OFFSET_M * T_ee[:3, 2]
    d_vec = W - S
    d = float(np.clip(np.linalg.norm(d_vec), 1e-3, UPPER_ARM_M + FOREARM_M - 1e-3))
    axis = d_vec / max(np.linalg.norm(d_vec), 1e-9)
    hint = np.array([0.0, 0.6 if hand_index == 0 else -0.6, 1.0])
    n = hint - np.dot(hint, axis) * axis
    n /= max(np.linalg.norm(n), 1e-9)
    a = (UPPER_ARM_M**2 - FOREARM_M**2 + d * d) / (2 * d)
    h = np.sqrt(max(UPPER_ARM_M**2 - a * a, 0.0))
    E = S + a * axis + h * n
    return S, E, W


def arm_joint_angles(T_ee: np.ndarray, hand_index: int, center: np.ndarray | None = None) -> np.ndarray:
    """7 joint angles (rad) consistent with arm_chain: shoulder yaw/pitch/roll, elbow, wrist ZYX.

    The angles come from atan2, in (-pi, pi]. A pose whose wrist angle sits at pi (the palm straight down has
    the wrist roll there) then flips between +pi and -pi with the smallest motion, a 2 pi jump in a joint that
    did not move. With `center` (7 angles, e.g. those of the home pose) every angle is taken on the branch within
    pi of its centre instead, so motions around the centre stay continuous."""
    S, E, W = arm_chain(T_ee, hand_index)
    u = E - S
    f = W - E
    q1 = np.arctan2(u[1], u[0])
    q2 = np.arctan2(u[2], np.hypot(u[0], u[1]))
    q4 = np.pi - np.arccos(np.clip(np.dot(-u, f) / (np.linalg.norm(u) * np.linalg.norm(f)), -1.0, 1.0))
    plane_n = np.cross(u, f)
    q3 = np.arctan2(plane_n[2], np.hypot(plane_n[0], plane_n[1]))
    R = T_ee[:3, :3]
    q5 = np.arctan2(R[1, 0], R[0, 0])
    q6 = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    q7 = np.arctan2(R[2, 1], R[2, 2])
    q = np.array([q1, q2, q3, q4, q5, q6, q7])
    if center is None:
        return q
    c = np.asarray(center, dtype=np.float64)
    return c + np.mod(q - c + np.pi, 2.0 * np.pi) - np.pi


def hand_joint_angles(closure: np.ndarray) -> np.ndarray:
    """22 hand joint angles (rad) from per-finger closure in [0, 1]."""
    return np.concatenate([_CLOSED[n] * float(c) for n, c in zip(HAND_JOINTS_PER_FINGER, closure, strict=False)])


def finger_polylines(T_ee: np.ndarray, closure: np.ndarray) -> list[np.ndarray]:
    """3D polylines [3, 3] (base, knuckle, tip) of thumb + 4 fingers, curling towards the palm normal."""
    R, W = T_ee[:3, :3], T_ee[:3, 3] - TOOL_OFFSET_M * T_ee[:3, 2]
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    lines = []
    for i, c in enumerate(closure):
        if i == 0:  # thumb: from the palm side, opposing the fingers
            base = W + 0.03 * z + PALM_HALF_WIDTH_M * x - 0.01 * y
            d0 = np.cos(0.9 * c) * (0.5 * z + 0.5 * x) - np.sin(0.9 * c) * x + 0.6 * y * c
        else:
            off = (-0.75 + 0.5 * (i - 1)) * PALM_HALF_WIDTH_M
            base = W + PALM_LEN_M * z + off * x
            d0 = np.cos(0.9 * c) * z + np.sin(0.9 * c) * y
        d0 = d0 / np.linalg.norm(d0)
        k = base + FINGER_SEG_M[0] * d0
        d1 = np.cos(1.5 * c) * z + np.sin(1.5 * c) * y if i else d0 * np.cos(0.5 * c) + y * np.sin(0.5 * c)
        d1 = d1 / np.linalg.norm(d1)
        lines.append(np.stack([base, k, k + FINGER_SEG_M[1] * d1]))
    return lines


PALM_THICK_M = 0.045


def palm_faces(T_ee: np.ndarray) -> list[np.ndarray]:
    """The 6 faces [4, 3] of the palm box (width x thickness x length, from the wrist along the approach)."""
    R, W = T_ee[:3, :3], T_ee[:3, 3] - TOOL_OFFSET_M * T_ee[:3, 2]
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    w, t = PALM_HALF_WIDTH_M, PALM_THICK_M / 2
    c = np.array([W + i * w * x + j * t * y + k * PALM_LEN_M * z for i in (-1, 1) for j in (-1, 1) for k in (0, 1)])
    return [c[list(f)] for f in ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))]
