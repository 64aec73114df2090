"""SE(3) maths on numpy arrays: 4x4 poses, quaternions (x, y, z, w), rel9 = xyz + 6D rotation.

All functions accept leading batch dimensions. 6D rotation = the first column of R followed by the
second column (r6 = [R00, R10, R20, R01, R11, R21]); decoding is Gram-Schmidt with the third
column as the cross product (Zhou et al. 2019), as in the authors' relative-pose actions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

_EPS = 1e-12


class PoseError(ValueError):
    """A pose is non-finite, degenerate or not a rigid transform."""


def make_pose(R: Array, t: Array) -> Array:
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def inv(T: Array) -> Array:
    """Inverse of a rigid transform (R^T, -R^T t)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_pose(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def compose(A: Array, B: Array) -> Array:
    return np.asarray(A, dtype=np.float64) @ np.asarray(B, dtype=np.float64)


def relative(T_anchor: Array, T_target: Array) -> Array:
    """T_rel = inv(T_anchor) . T_target, so that T_target = T_anchor . T_rel."""
    return compose(inv(T_anchor), T_target)


def rot6d_to_matrix(r6: Array) -> Array:
    r6 = np.asarray(r6, dtype=np.float64)
    a1 = r6[..., 0:3]
    a2 = r6[..., 3:6]
    n1 = np.linalg.norm(a1, axis=-1, keepdims=True)
    if np.any(n1 < 1e-9):
        raise PoseError("6D rotation: first column has zero norm")
    b1 = a1 / n1
    a2p = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    n2 = np.linalg.norm(a2p, axis=-1, keepdims=True)
    if np.any(n2 < 1e-9):
        raise PoseError("6D rotation: columns are parallel")
    b2 = a2p / n2
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def matrix_to_rot6d(R: Array) -> Array:
    R = np.asarray(R, dtype=np.float64)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def rel9_to_matrix(v9: Array) -> Array:
    v9 = np.asarray(v9, dtype=np.float64)
    if v9.shape[-1] != 9:
        raise PoseError(f"rel9 needs 9 values in the last axis, got shape {v9.shape}")
    if not np.all(np.isfinite(v9)):
        raise PoseError("rel9 contains non-finite values")
    return make_pose(rot6d_to_matrix(v9[..., 3:9]), v9[..., 0:3])


def matrix_to_rel9(T: Array) -> Array:
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[..., :3, 3], matrix_to_rot6d(T[..., :3, :3])], axis=-1)


def quat_to_matrix(q_xyzw: Array) -> Array:
    q = np.asarray(q_xyzw, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(n < 1e-9):
        raise PoseError("quaternion is non-finite or has zero norm")
    x, y, z, w = np.moveaxis(q / n, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_quat(R: Array) -> Array:
    """Rotation matrix -> unit quaternion (x, y, z, w) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    batch = R.shape[:-2]
    Rf = R.reshape(-1, 3, 3)
    out = np.empty((Rf.shape[0], 4))
    for i, m in enumerate(Rf):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = np.sqrt(tr + 1.0) * 2
            w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
            w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
        elif m[1, 1] > m[2, 2]:
            s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
            w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
        else:
            s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
            w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
        q = np.array([x, y, z, w])
        q /= np.linalg.norm(q)
        out[i] = -q if q[3] < 0 else q
    return out.reshape(batch + (4,))


def pose_to_matrix(xyz: Array, q_xyzw: Array) -> Array:
    return make_pose(quat_to_matrix(q_xyzw), xyz)


def matrix_to_pose(T: Array) -> tuple[Array, Array]:
    T = np.asarray(T, dtype=np.float64)
    return T[..., :3, 3].copy(), matrix_to_quat(T[..., :3, :3])


def rotation_angle(R: Array) -> Array:
    """Geodesic angle (rad) of a rotation matrix."""
    R = np.asarray(R, dtype=np.float64)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def so3_log(R: Array) -> Array:
    """Rotation vector (axis * angle) of a single rotation matrix."""
    R = np.asarray(R, dtype=np.float64)
    q = matrix_to_quat(R)
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(s, q[..., 3:4])
    scale = np.where(s > _EPS, ang / np.maximum(s, _EPS), 2.0)
    return v * scale


def so3_exp(w: Array) -> Array:
    w = np.asarray(w, dtype=np.float64)
    th = np.linalg.norm(w, axis=-1, keepdims=True)
    half = th / 2.0
    sinc = np.where(th > _EPS, np.sin(half) / np.maximum(th, _EPS), 0.5)
    q = np.concatenate([w * sinc, np.cos(half)], axis=-1)
    return quat_to_matrix(q)


def interpolate(T0: Array, T1: Array, alpha: float) -> Array:
    """SE(3) blend: translation lerp, rotation slerp (alpha=0 -> T0, 1 -> T1)."""
    T0 = np.asarray(T0, dtype=np.float64)
    T1 = np.asarray(T1, dtype=np.float64)
    R0 = T0[..., :3, :3]
    R_rel = np.swapaxes(R0, -1, -2) @ T1[..., :3, :3]
    R = R0 @ so3_exp(alpha * so3_log(R_rel))
    t = (1.0 - alpha) * T0[..., :3, 3] + alpha * T1[..., :3, 3]
    return make_pose(R, t)


def step_towards(T_from: Array, T_to: Array, max_trans_m: float, max_rot_rad: float) -> tuple[Array, bool]:
    """Move from T_from towards T_to by at most the given translation and rotation; (pose, clamped)."""
    dt = np.linalg.norm(np.asarray(T_to)[:3, 3] - np.asarray(T_from)[:3, 3])
    dr = float(rotation_angle(np.asarray(T_from)[:3, :3].T @ np.asarray(T_to)[:3, :3]))
    frac = 1.0
    if dt > max_trans_m:
        frac = min(frac, max_trans_m / dt)
    if dr > max_rot_rad:
        frac = min(frac, max_rot_rad / dr)
    if frac >= 1.0:
        return np.asarray(T_to, dtype=np.float64).copy(), False
    return interpolate(T_from, T_to, frac), True


def se3_error(T: Array) -> float:
    """Largest deviation of T from a valid rigid transform (orthonormality, det, bottom row)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise PoseError(f"pose must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        return float("inf")
    R = T[..., :3, :3]
    eye = np.eye(3)
    orth = np.abs(R @ np.swapaxes(R, -1, -2) - eye).max()
    det = np.abs(np.linalg.det(R) - 1.0).max()
    bottom = np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max()
    return float(max(orth, det, bottom))


def is_valid_se3(T: Array, tol: float = 1e-3) -> bool:
    return se3_error(T) <= tol
