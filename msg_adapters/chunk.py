"""The action chunk <-> arrays: MultiDOFJointTrajectory (arms) + JointTrajectory (hands)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dextacwam_ros.core import se3
from msg_adapters._factory import as_float_array, get_factory
from msg_adapters.errors import ChunkFormatError
from msg_adapters.poses import QUAT_NORM_TOL, matrix_to_transform
from msg_adapters.stamps import make_header, ns_to_duration, stamp_ns, time_to_ns


@dataclass(frozen=True)
class ChunkArrays:
    """A decoded chunk: origin time, relative EE targets per step and hand, hand joint targets per step."""

    t0_ns: int
    rel_T: np.ndarray  # [L, n_hands, 4, 4], each relative to the measured EE pose at t0
    hand_targets: np.ndarray  # [L, n_hand_joints]
    time_from_start_ns: np.ndarray  # [L]


def _ee_names(layout: Any) -> list[str]:
    return [str(layout.ee_frames[h]) for h in layout.hands]


def step_offsets_ns(n_steps: int, rate_hz: float) -> np.ndarray:
    """time_from_start of step k = k / rate, in integer nanoseconds."""
    return np.array([int(round(k * 1e9 / rate_hz)) for k in range(n_steps)], dtype=np.int64)


def chunk_to_msgs(
    t0_ns: int,
    rel_T: np.ndarray,
    hand_targets: np.ndarray,
    layout: Any,
    frame_id: str | None = None,
    types: Any = None,
) -> tuple[Any, Any]:
    """Arrays -> (MultiDOFJointTrajectory, JointTrajectory), both stamped t0, step k at k/rate."""
    f = get_factory(types)
    rel_T = np.asarray(rel_T, dtype=np.float64)
    hand_targets = np.asarray(hand_targets, dtype=np.float64)
    ee = _ee_names(layout)
    hand_names = list(layout.hand_joint_names)
    n = int(layout.chunk_len)
    if rel_T.shape != (n, len(ee), 4, 4):
        raise ChunkFormatError(f"chunk_to_msgs: rel_T must be [{n}, {len(ee)}, 4, 4], got {rel_T.shape}")
    if hand_targets.shape != (n, len(hand_names)):
        raise ChunkFormatError(f"chunk_to_msgs: hand_targets must be [{n}, {len(hand_names)}], got {hand_targets.shape}")
    if not (np.all(np.isfinite(rel_T)) and np.all(np.isfinite(hand_targets))):
        raise ChunkFormatError("chunk_to_msgs: non-finite values in the chunk")
    frame = layout.base_frame if frame_id is None else frame_id
    offsets = step_offsets_ns(n, layout.rate_hz)
    arm_points, hand_points = [], []
    for k in range(n):
        try:
            transforms = [matrix_to_transform(rel_T[k, j], f) for j in range(len(ee))]
        except ValueError as exc:
            raise ChunkFormatError(f"chunk_to_msgs: step {k}: {exc}") from exc
        arm_points.append(
            f.new(
                "trajectory_msgs/msg/MultiDOFJointTrajectoryPoint",
                transforms=transforms, velocities=[], accelerations=[],
                time_from_start=ns_to_duration(int(offsets[k]), f),
            )
        )
        hand_points.append(
            f.new(
                "trajectory_msgs/msg/JointTrajectoryPoint",
                positions=f.f64_seq(hand_targets[k]), velocities=f.f64_seq(np.zeros(0)),
                accelerations=f.f64_seq(np.zeros(0)), effort=f.f64_seq(np.zeros(0)),
                time_from_start=ns_to_duration(int(offsets[k]), f),
            )
        )
    arms = f.new("trajectory_msgs/msg/MultiDOFJointTrajectory", header=make_header(t0_ns, frame, f),
                 joint_names=ee, points=arm_points)
    hands = f.new("trajectory_msgs/msg/JointTrajectory", header=make_header(t0_ns, frame, f),
                  joint_names=hand_names, points=hand_points)
    return arms, hands


def _check_times(points: Any, which: str) -> np.ndarray:
    t = np.array([time_to_ns(p.time_from_start) for p in points], dtype=np.int64)
    if t.size and (t[0] < 0 or np.any(np.diff(t) <= 0)):
        raise ChunkFormatError(f"{which}: time_from_start is not strictly increasing from >= 0: {t[:6].tolist()}...")
    return t


def msgs_to_chunk(
    arms_msg: Any, hands_msg: Any, layout: Any, chunk_len: int | None = None, quat_tol: float = QUAT_NORM_TOL
) -> ChunkArrays:
    """(MultiDOFJointTrajectory, JointTrajectory) -> ChunkArrays, validating every field."""
    n = int(layout.chunk_len if chunk_len is None else chunk_len)
    ee = _ee_names(layout)
    hand_names = list(layout.hand_joint_names)
    t_arms, t_hands = stamp_ns(arms_msg), stamp_ns(hands_msg)
    if t_arms != t_hands:
        raise ChunkFormatError(f"chunk: arms stamp {t_arms} != hands stamp {t_hands} (ns)")
    if list(arms_msg.joint_names) != ee:
        raise ChunkFormatError(f"chunk arms: joint_names {list(arms_msg.joint_names)} != {ee}")
    if list(hands_msg.joint_names) != hand_names:
        got = list(hands_msg.joint_names)
        diff = sorted(set(hand_names) ^ set(got))
        raise ChunkFormatError(
            f"chunk hands: joint_names differ from the layout ({len(got)} vs {len(hand_names)}; "
            f"{'order differs' if not diff else 'mismatched: ' + str(diff[:8])})"
        )
    if len(arms_msg.points) != n or len(hands_msg.points) != n:
        raise ChunkFormatError(f"chunk: {len(arms_msg.points)} arm / {len(hands_msg.points)} hand points, expected {n}")
    t_a = _check_times(arms_msg.points, "chunk arms")
    t_h = _check_times(hands_msg.points, "chunk hands")
    if not np.array_equal(t_a, t_h):
        raise ChunkFormatError("chunk: arms and hands time_from_start differ")
    rel_T = np.empty((n, len(ee), 4, 4))
    for k, p in enumerate(arms_msg.points):
        if len(p.transforms) != len(ee):
            raise ChunkFormatError(f"chunk arms: point {k} has {len(p.transforms)} transforms, expected {len(ee)}")
        for j, tf in enumerate(p.transforms):
            xyz = np.array([tf.translation.x, tf.translation.y, tf.translation.z], dtype=np.float64)
            q = np.array([tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w], dtype=np.float64)
            if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(q))):
                raise ChunkFormatError(f"chunk arms: point {k} {ee[j]}: non-finite transform")
            qn = float(np.linalg.norm(q))
            if abs(qn - 1.0) > quat_tol:
                raise ChunkFormatError(f"chunk arms: point {k} {ee[j]}: quaternion norm {qn:.6f} is not 1")
            rel_T[k, j] = se3.pose_to_matrix(xyz, q / qn)
    hand = np.empty((n, len(hand_names)))
    for k, p in enumerate(hands_msg.points):
        pos = as_float_array(p.positions)
        if pos.size != len(hand_names):
            raise ChunkFormatError(f"chunk hands: point {k} has {pos.size} positions, expected {len(hand_names)}")
        if not np.all(np.isfinite(pos)):
            bad = [hand_names[i] for i in np.flatnonzero(~np.isfinite(pos))]
            raise ChunkFormatError(f"chunk hands: point {k}: non-finite targets for {bad}")
        hand[k] = pos
    return ChunkArrays(t0_ns=t_arms, rel_T=rel_T, hand_targets=hand, time_from_start_ns=t_a)
