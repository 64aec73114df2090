"""The action chunk as the executor sees it, and its validation against limits."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from dextacwam_ros.core import se3
from dextacwam_ros.core.errors import ChunkRejected, InputError
from dextacwam_ros.layout import Layout

Array = NDArray[np.float64]


class RejectReason(StrEnum):
    """Stable reason codes for refused chunks (counted as `rejected.<code>`)."""

    INCOMPLETE = "INCOMPLETE"  # wrong number of steps or wrong array shapes
    NON_FINITE = "NON_FINITE"
    FROM_FUTURE = "FROM_FUTURE"  # t0 ahead of now by more than max_future (clock mismatch)
    TOO_OLD = "TOO_OLD"  # now - t0 > max_age
    IN_PAST = "IN_PAST"  # its last step is already in the past
    INVALID_SE3 = "INVALID_SE3"
    REL_TRANSLATION_OUT_OF_BOUNDS = "REL_TRANSLATION_OUT_OF_BOUNDS"
    REL_ROTATION_OUT_OF_BOUNDS = "REL_ROTATION_OUT_OF_BOUNDS"
    HAND_OUT_OF_LIMITS = "HAND_OUT_OF_LIMITS"
    NOT_NEWER = "NOT_NEWER"  # t0 not newer than the newest accepted chunk (duplicate / reordered)
    BAD_ANCHOR = "BAD_ANCHOR"  # anchor pose missing, non-finite or not SE(3)


@dataclass
class Chunk:
    """One predicted chunk: step k is meant for t0_ns + k * period; poses relative to the anchor at t0.

    rel_T: [L, n_hands, 4, 4] (hands in layout order: left, right), T_rel = inv(T_anchor) . T_target.
    hand_targets: [L, n_hand_joints] rad, layout.hand_joint_names order.
    forces: optional [L, n_fingers_total, 6], for monitoring only.
    """

    t0_ns: int
    rel_T: Array
    hand_targets: Array
    chunk_id: int
    received_ns: int
    forces: Array | None = None

    @property
    def n_steps(self) -> int:
        return int(np.shape(self.rel_T)[0]) if np.ndim(self.rel_T) >= 1 else 0


@dataclass(frozen=True)
class ChunkLimits:
    """What a chunk must satisfy to be played."""

    chunk_len: int
    period_ns: int
    n_hands: int
    n_hand_joints: int
    max_age_ns: int = 1_000_000_000
    max_future_ns: int = 200_000_000
    max_rel_trans_m: float = 0.5
    max_rel_rot_rad: float = math.pi
    hand_q_min: Array = field(default_factory=lambda: np.full(1, -math.pi))
    hand_q_max: Array = field(default_factory=lambda: np.full(1, math.pi))
    se3_tol: float = 1e-3

    @classmethod
    def for_layout(cls, layout: Layout, **kw: object) -> ChunkLimits:
        """Limits with the chunk length, period and widths of the layout."""
        return cls(
            chunk_len=layout.chunk_len,
            period_ns=layout.period_ns,
            n_hands=len(layout.hands),
            n_hand_joints=len(layout.hand_joint_names),
            **kw,  # type: ignore[arg-type]
        )


def chunk_from_action(
    action: Array, layout: Layout, t0_ns: int, chunk_id: int, received_ns: int
) -> Chunk:
    """Build a Chunk from a raw (denormalised) [L, action_width] model output, decoding rel9 poses."""
    a = np.asarray(action, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != layout.action.width:
        raise InputError(f"action: expected shape [L, {layout.action.width}], got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ChunkRejected(RejectReason.NON_FINITE.value, f"action[{bad[0]}, {bad[1]}] is not finite")
    try:
        rel_T = np.stack([se3.rel9_to_matrix(a[:, layout.action.slice(f"{h}_rel_pose")]) for h in layout.hands], axis=1)
    except se3.PoseError as exc:
        raise ChunkRejected(RejectReason.INVALID_SE3.value, f"rel_pose decode: {exc}") from exc
    n_f = layout.n_fingers_total
    forces = a[:, layout.action.slice("force")].reshape(a.shape[0], n_f, -1)
    return Chunk(
        t0_ns=int(t0_ns),
        rel_T=rel_T,
        hand_targets=a[:, layout.action.slice("hand_targets")].copy(),
        chunk_id=int(chunk_id),
        received_ns=int(received_ns),
        forces=forces,
    )


def _reject(reason: RejectReason, detail: str) -> ChunkRejected:
    return ChunkRejected(reason.value, detail)


def validate_chunk(chunk: Chunk, now_ns: int, limits: ChunkLimits) -> None:
    """Raise ChunkRejected(reason_code, detail) if the chunk must not be played at now_ns."""
    L = limits.chunk_len
    rel = np.asarray(chunk.rel_T)
    hand = np.asarray(chunk.hand_targets)
    want_rel = (L, limits.n_hands, 4, 4)
    if rel.shape != want_rel:
        raise _reject(RejectReason.INCOMPLETE, f"rel_T shape {rel.shape}, expected {want_rel}")
    if hand.shape != (L, limits.n_hand_joints):
        raise _reject(RejectReason.INCOMPLETE, f"hand_targets shape {hand.shape}, expected {(L, limits.n_hand_joints)}")
    if chunk.forces is not None and (np.ndim(chunk.forces) < 1 or np.shape(chunk.forces)[0] != L):
        raise _reject(RejectReason.INCOMPLETE, f"forces shape {np.shape(chunk.forces)}, expected [{L}, ...]")
    for name, arr in (("rel_T", rel), ("hand_targets", hand)):
        if not np.all(np.isfinite(arr)):
            idx = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
            raise _reject(RejectReason.NON_FINITE, f"{name}{list(idx)} is not finite")
    if chunk.forces is not None and not np.all(np.isfinite(chunk.forces)):
        raise _reject(RejectReason.NON_FINITE, "forces contain non-finite values")

    t0, now = int(chunk.t0_ns), int(now_ns)
    if t0 - now > limits.max_future_ns:
        ahead_ms, max_ms = (t0 - now) / 1e6, limits.max_future_ns / 1e6
        raise _reject(RejectReason.FROM_FUTURE, f"t0 is {ahead_ms:.1f} ms ahead of now (max {max_ms:.1f} ms)")
    if now - t0 > limits.max_age_ns:
        age_ms, max_ms = (now - t0) / 1e6, limits.max_age_ns / 1e6
        raise _reject(RejectReason.TOO_OLD, f"t0 is {age_ms:.1f} ms old (max {max_ms:.1f} ms)")
    t_last = t0 + (L - 1) * limits.period_ns
    if t_last < now:
        raise _reject(RejectReason.IN_PAST, f"its last step is {(now - t_last) / 1e6:.1f} ms in the past")

    err = _se3_errors(rel)
    worst = np.unravel_index(int(np.argmax(err)), err.shape)
    if err[worst] > limits.se3_tol:
        raise _reject(RejectReason.INVALID_SE3,
                      f"rel_T[{worst[0]}, {worst[1]}] deviates {err[worst]:.2e} from SE(3) (tol {limits.se3_tol:g})")
    trans = np.linalg.norm(rel[..., :3, 3], axis=-1)
    i, h = np.unravel_index(int(np.argmax(trans)), trans.shape)
    if trans[i, h] > limits.max_rel_trans_m:
        raise _reject(RejectReason.REL_TRANSLATION_OUT_OF_BOUNDS,
                      f"rel_T[{i}, {h}] translation {trans[i, h]:.3f} m > {limits.max_rel_trans_m:g} m")
    ang = se3.rotation_angle(rel[..., :3, :3])
    i, h = np.unravel_index(int(np.argmax(ang)), ang.shape)
    if ang[i, h] > limits.max_rel_rot_rad:
        raise _reject(RejectReason.REL_ROTATION_OUT_OF_BOUNDS,
                      f"rel_T[{i}, {h}] rotation {ang[i, h]:.3f} rad > {limits.max_rel_rot_rad:g} rad")
    q_min = np.broadcast_to(np.asarray(limits.hand_q_min, dtype=np.float64), hand.shape[1:])
    q_max = np.broadcast_to(np.asarray(limits.hand_q_max, dtype=np.float64), hand.shape[1:])
    bad = (hand < q_min) | (hand > q_max)
    if np.any(bad):
        bi, bj = (int(x) for x in np.argwhere(bad)[0])
        raise _reject(RejectReason.HAND_OUT_OF_LIMITS,
                      f"hand_targets[{bi}, {bj}] = {hand[bi, bj]:.3f} rad outside [{q_min[bj]:.3f}, {q_max[bj]:.3f}]")


def _se3_errors(T: Array) -> Array:
    """Per-pose deviation from SE(3) (orthonormality, det, bottom row), shape T.shape[:-2]."""
    R = T[..., :3, :3]
    orth = np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max(axis=(-1, -2))
    det = np.abs(np.linalg.det(R) - 1.0)
    bottom = np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    return np.maximum(np.maximum(orth, det), bottom)
