"""geometry_msgs Pose/PoseStamped/Transform/TransformStamped <-> 4x4 homogeneous matrices."""

from __future__ import annotations

from typing import Any

import numpy as np

from dextacwam_ros.core import se3
from msg_adapters._factory import get_factory
from msg_adapters.errors import PoseFormatError, where
from msg_adapters.stamps import make_header

QUAT_NORM_TOL = 1e-3


def _xyz_quat(msg: Any) -> tuple[np.ndarray, np.ndarray, str]:
    if hasattr(msg, "pose") and hasattr(msg, "header"):
        msg = msg.pose  # PoseStamped
    elif hasattr(msg, "transform"):
        msg = msg.transform  # TransformStamped
    if hasattr(msg, "position") and hasattr(msg, "orientation"):
        p, q, kind = msg.position, msg.orientation, "Pose"
    elif hasattr(msg, "translation") and hasattr(msg, "rotation"):
        p, q, kind = msg.translation, msg.rotation, "Transform"
    else:
        raise PoseFormatError(f"pose_to_matrix: {type(msg).__name__} is not a Pose, PoseStamped, Transform or TransformStamped")
    return np.array([p.x, p.y, p.z], dtype=np.float64), np.array([q.x, q.y, q.z, q.w], dtype=np.float64), kind


def quat_check(q_xyzw: np.ndarray, label: str, tol: float = QUAT_NORM_TOL) -> np.ndarray:
    """Validate a quaternion (finite, |norm - 1| <= tol) and return it normalised."""
    if not np.all(np.isfinite(q_xyzw)):
        raise PoseFormatError(f"{label}: quaternion has non-finite values {q_xyzw.tolist()}")
    n = float(np.linalg.norm(q_xyzw))
    if abs(n - 1.0) > tol:
        raise PoseFormatError(f"{label}: quaternion norm {n:.6f} is not 1 (tolerance {tol})")
    return q_xyzw / n


def pose_to_matrix(msg: Any, source: str = "", tol: float = QUAT_NORM_TOL) -> np.ndarray:
    """Pose / PoseStamped / Transform / TransformStamped -> float64 4x4 (validated)."""
    xyz, q, kind = _xyz_quat(msg)
    label = where(source, msg)
    if not np.all(np.isfinite(xyz)):
        raise PoseFormatError(f"{label}: {kind} position has non-finite values {xyz.tolist()}")
    return se3.pose_to_matrix(xyz, quat_check(q, label, tol))


def _check_T(T: np.ndarray, label: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise PoseFormatError(f"{label}: pose must be 4x4, got shape {T.shape}")
    err = se3.se3_error(T)
    if err > 1e-3:
        raise PoseFormatError(f"{label}: not a rigid transform (error {err:.3g})")
    return T


def matrix_to_pose(T: np.ndarray, types: Any = None) -> Any:
    """4x4 -> geometry_msgs/Pose."""
    f = get_factory(types)
    xyz, q = se3.matrix_to_pose(_check_T(T, "matrix_to_pose"))
    return f.new(
        "geometry_msgs/msg/Pose",
        position=f.new("geometry_msgs/msg/Point", x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
        orientation=f.new("geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def matrix_to_transform(T: np.ndarray, types: Any = None) -> Any:
    """4x4 -> geometry_msgs/Transform."""
    f = get_factory(types)
    xyz, q = se3.matrix_to_pose(_check_T(T, "matrix_to_transform"))
    return f.new(
        "geometry_msgs/msg/Transform",
        translation=f.new("geometry_msgs/msg/Vector3", x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
        rotation=f.new("geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def matrix_to_pose_stamped(T: np.ndarray, stamp_ns: int, frame_id: str, types: Any = None) -> Any:
    """4x4 (pose in `frame_id`) -> geometry_msgs/PoseStamped."""
    f = get_factory(types)
    return f.new("geometry_msgs/msg/PoseStamped", header=make_header(stamp_ns, frame_id, f), pose=matrix_to_pose(T, f))


def matrix_to_transform_stamped(T: np.ndarray, stamp_ns: int, frame_id: str, child_frame_id: str, types: Any = None) -> Any:
    """4x4 (child in parent `frame_id`) -> geometry_msgs/TransformStamped."""
    f = get_factory(types)
    return f.new(
        "geometry_msgs/msg/TransformStamped",
        header=make_header(stamp_ns, frame_id, f),
        child_frame_id=child_frame_id,
        transform=matrix_to_transform(T, f),
    )


def rel9_to_matrix(v9: np.ndarray) -> np.ndarray:
    """xyz + 6D rotation -> 4x4 (re-export of dextacwam_ros.core.se3)."""
    return se3.rel9_to_matrix(v9)


def matrix_to_rel9(T: np.ndarray) -> np.ndarray:
    """4x4 -> xyz + 6D rotation (re-export of dextacwam_ros.core.se3)."""
    return se3.matrix_to_rel9(T)
