"""Model-input preparation: antialiased resize of camera/tactile images, the 90-D state vector."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from dextacwam_ros.core import se3
from dextacwam_ros.core.errors import InputError
from dextacwam_ros.core.params import param
from dextacwam_ros.layout import Layout

Array = NDArray[np.float64]
U8 = NDArray[np.uint8]


def _check_hw(hw: tuple[int, int]) -> tuple[int, int]:
    h, w = (int(x) for x in hw)
    if h <= 0 or w <= 0:
        raise InputError(f"target size must be positive (height, width), got {hw}")
    return h, w


def resize_antialiased(img: NDArray[np.generic], hw: tuple[int, int]) -> NDArray[np.generic]:
    """Resize to (height, width): INTER_AREA along shrinking axes, INTER_LINEAR along growing ones."""
    h_out, w_out = _check_hw(hw)
    h_in, w_in = img.shape[:2]
    if (h_in, w_in) == (h_out, w_out):
        return img.copy()
    shrink_h, shrink_w = h_out <= h_in, w_out <= w_in
    if shrink_h and shrink_w:
        out = cv2.resize(img, (w_out, h_out), interpolation=cv2.INTER_AREA)
    elif not shrink_h and not shrink_w:
        out = cv2.resize(img, (w_out, h_out), interpolation=cv2.INTER_LINEAR)
    elif shrink_h:  # shrink height with AREA first, then grow width linearly
        out = cv2.resize(img, (w_in, h_out), interpolation=cv2.INTER_AREA)
        out = cv2.resize(out, (w_out, h_out), interpolation=cv2.INTER_LINEAR)
    else:
        out = cv2.resize(img, (w_out, h_in), interpolation=cv2.INTER_AREA)
        out = cv2.resize(out, (w_out, h_out), interpolation=cv2.INTER_LINEAR)
    if img.ndim == 3 and out.ndim == 2:  # cv2 drops a trailing channel axis of size 1
        out = out[..., None]
    return out


def to_model_image(rgb_u8: U8, hw: tuple[int, int] = (192, 256)) -> U8:
    """HxWx3 uint8 RGB (any size) -> hw[0] x hw[1] x 3 uint8 RGB, antialiased."""
    a = np.asarray(rgb_u8)
    if a.dtype != np.uint8:
        raise InputError(f"camera image: expected dtype uint8, got {a.dtype}")
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] == 0 or a.shape[1] == 0:
        raise InputError(f"camera image: expected shape HxWx3 (RGB), got {a.shape}")
    return np.ascontiguousarray(resize_antialiased(a, hw))


def tactile_to_model(gray_u8: U8, hw: tuple[int, int] = (192, 256)) -> U8:
    """HxW (or HxWx1) uint8 gray tactile image -> hw uint8, antialiased."""
    a = np.asarray(gray_u8)
    if a.dtype != np.uint8:
        raise InputError(f"tactile image: expected dtype uint8, got {a.dtype}")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise InputError(f"tactile image: expected shape HxW (mono), got {np.shape(gray_u8)}")
    return np.ascontiguousarray(resize_antialiased(a, hw))


def normalize_u8(img_u8: U8) -> NDArray[np.float32]:
    """uint8 -> float32 in [-1, 1] (x / 127.5 - 1), as the model expects."""
    a = np.asarray(img_u8)
    if a.dtype != np.uint8:
        raise InputError(f"normalize_u8: expected dtype uint8, got {a.dtype}")
    return a.astype(np.float32) / np.float32(127.5) - np.float32(1.0)


def joints_by_group(names: Sequence[str], positions: Sequence[float], layout: Layout) -> dict[str, Array]:
    """Pick every layout joint group out of a (names, positions) joint state, by name.

    Raises InputError naming the missing joints, or a length mismatch, or a non-finite value.
    Extra joints are ignored.
    """
    if len(names) != len(positions):
        raise InputError(f"joint state: {len(names)} names but {len(positions)} positions")
    pos = np.asarray(positions, dtype=np.float64)
    index = {n: i for i, n in enumerate(names)}
    if len(index) != len(names):
        dup = sorted({n for n in names if list(names).count(n) > 1})
        raise InputError(f"joint state: duplicate joint names {dup}")
    missing = [n for n in layout.all_joint_names if n not in index]
    if missing:
        more = f" (+{len(missing) - 5} more)" if len(missing) > 5 else ""
        raise InputError(f"joint state: missing joints {missing[:5]}{more}")
    out: dict[str, Array] = {}
    for group, jn in layout.joints.items():
        q = pos[[index[n] for n in jn]]
        if not np.all(np.isfinite(q)):
            bad = [jn[i] for i in np.flatnonzero(~np.isfinite(q))]
            raise InputError(f"joint state: non-finite position for {bad}")
        out[group] = q
    return out


def state_vector(q_by_group: Mapping[str, Array], T_left: Array, T_right: Array, layout: Layout) -> Array:
    """The model state in layout order: `<group>_joints` blocks from q_by_group, `<hand>_ee_pose` as row-major 4x4."""
    poses = {"left": T_left, "right": T_right}
    parts: list[Array] = []
    for name, width in layout.state.blocks:
        if name.endswith("_joints"):
            group = name[: -len("_joints")]
            if group not in q_by_group:
                raise InputError(f"state_vector: no joints for group {group!r} (have {sorted(q_by_group)})")
            v = np.asarray(q_by_group[group], dtype=np.float64).reshape(-1)
            if v.shape[0] != width:
                raise InputError(f"state_vector: group {group!r} has {v.shape[0]} joints, layout expects {width}")
        elif name.endswith("_ee_pose"):
            hand = name[: -len("_ee_pose")]
            if hand not in poses:
                raise InputError(f"state_vector: no EE pose for hand {hand!r}")
            T = np.asarray(poses[hand], dtype=np.float64)
            if T.shape != (4, 4) or not se3.is_valid_se3(T):
                raise InputError(f"state_vector: {hand} EE pose must be a valid 4x4 SE(3) pose, got shape {T.shape}")
            v = T.reshape(-1)
            if v.shape[0] != width:
                raise InputError(f"state_vector: block {name!r} has width {width}, a 4x4 pose gives 16")
        else:
            raise InputError(f"state_vector: don't know how to fill state block {name!r}")
        if not np.all(np.isfinite(v)):
            raise InputError(f"state_vector: block {name!r} contains non-finite values")
        parts.append(v)
    return np.concatenate(parts)


def state_token_row(state: Array, layout: Layout) -> Array:
    """The 226-D state token in the action layout (raw units): the state expressed as "hold still".

    The authors feed the state to the action expert as one row of the action layout (136 action +
    90 state echo). Here: forces 0, arm/hand joint targets = the measured joints, each relative EE
    pose = identity (the anchor relative to itself), the state echo = the state itself. state
    [..., 90] raw -> [..., 226] raw; normalise it with the action statistics.
    """
    s = np.asarray(state, dtype=np.float64)
    if s.shape[-1] != layout.state.width:
        raise InputError(f"state_token_row: state width {s.shape[-1]}, layout state is {layout.state.width}")
    lead = s.shape[:-1]
    out = np.zeros((*lead, layout.action.width), dtype=np.float64)
    sa, ss = layout.action.slice, layout.state.slice
    arms = [s[..., ss(f"{h}_arm_joints")] for h in layout.hands]
    hands = [s[..., ss(f"{h}_hand_joints")] for h in layout.hands]
    out[..., sa("arm_joints")] = np.concatenate(arms, axis=-1)
    out[..., sa("hand_targets")] = np.concatenate(hands, axis=-1)
    eye9 = se3.matrix_to_rel9(np.eye(4))
    for h in layout.hands:
        out[..., sa(f"{h}_rel_pose")] = eye9
    out[..., sa("state")] = s
    return out


@dataclass
class CameraIngestParams:
    """camera_node parameters."""

    cameras: list[str] = param(["head"], "camera views to ingest, in model order (as inference_node.cameras)")
    transport: str = param("auto", "'raw' (sensor_msgs/Image), 'compressed' (CompressedImage) or 'auto' (both)",
                           choices=("raw", "compressed", "auto"))
    stale_after_s: float = param(0.5, "a camera with no frame for this long is STALE")
    restart_jump_s: float = param(1.0, "a stamp this far backwards means the source restarted")
