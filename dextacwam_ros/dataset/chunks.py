"""Training windows: anchor frames, memory and future frame picks, and the 54 x 226 relative action chunk.

Pure numpy. Conventions (docs/training.md, "Dataset format"):

- an action row k of the chunk anchored at frame t holds the targets of frame t + k (k = 0 .. L-1), as the
  executor plays step k at t0 + k / rate;
- the rel9 poses are relative to the anchor's *measured* EE pose (the state at t), one anchor per chunk:
  T_rel = inv(T_anchor) . T_target, rel9 = xyz + first column of R + second column of R (`core.se3`), which is what
  `core.chunk.chunk_from_action` decodes and the executor composes back as T_anchor . T_rel;
- rows past the episode end repeat the last real row (the last frame's targets, relative to the same anchor) and
  are False in the mask.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dextacwam_ros.core import se3
from dextacwam_ros.dataset.config import WindowSpec
from dextacwam_ros.dataset.errors import DatasetError
from dextacwam_ros.layout import Layout

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

# Per-frame arrays the chunk needs, with their per-frame shapes given the layout.
CHUNK_SOURCES = ("state", "ee_target", "arm_target", "hand_target", "force")


def memory_indices(
    t: int, spec: WindowSpec, n_memory: int | None = None, mode: str = "uniform", rng: np.random.Generator | None = None
) -> I64:
    """Frame indices [n_memory] of the memory frames for anchor t, oldest first; the last one is t.

    uniform: evenly spaced over [t - span, t] (span = spec.span; defaults give t-162, t-108, t-54, t);
    random: n_memory - 1 distinct sorted picks from [t - span, t - 1], then t (needs rng).
    Indices below 0 are clamped to 0 (start of the episode: the first frame is repeated).
    """
    n = spec.memory_frames if n_memory is None else int(n_memory)
    if n < 1:
        raise DatasetError(f"memory_indices: n_memory must be >= 1, got {n}")
    t = int(t)
    span = spec.span
    if n == 1:
        out = np.array([t], dtype=np.int64)
    elif mode == "uniform":
        out = np.rint(np.linspace(t - span, t, n)).astype(np.int64)
    elif mode == "random":
        if rng is None:
            raise DatasetError("memory_indices: mode 'random' needs rng")
        pool = max(span, n - 1)
        picks = np.sort(rng.choice(pool, size=n - 1, replace=False)) + (t - pool)
        out = np.concatenate([picks.astype(np.int64), [t]])
    else:
        raise DatasetError(f"memory_indices: mode must be 'uniform' or 'random', got {mode!r}")
    return np.maximum(out, 0)


def future_indices(t: int, spec: WindowSpec, n_frames: int | None = None) -> tuple[I64, NDArray[np.bool_]]:
    """Future video frame indices [video_chunk_frames] (t + 6, ..., t + 54) and their mask.

    With n_frames, indices past the episode end are clamped to the last frame and False in the mask.
    """
    idx = int(t) + np.asarray(spec.future_offsets, dtype=np.int64)
    if n_frames is None:
        return idx, np.ones(idx.size, dtype=bool)
    mask = idx < n_frames
    return np.minimum(idx, n_frames - 1), mask


def window_anchors(n_frames: int, spec: WindowSpec, allow_padding: bool = False) -> I64:
    """Anchor frames of an episode's training windows.

    Default: every t whose future video frames and action rows all lie inside the episode
    (0 <= t <= n_frames - spec.min_frames). allow_padding: every frame (windows past the end are padded, with masks).
    """
    last = n_frames - 1 if allow_padding else n_frames - spec.min_frames
    return np.arange(0, max(last + 1, 0), dtype=np.int64)


@dataclass(frozen=True)
class ActionChunk:
    """One training chunk: actions [L, action_width] (raw units, relative poses), mask [L], state [state_width]."""

    anchor: int
    actions: F64
    mask: NDArray[np.bool_]
    state: F64
    frames: I64  # [L] the frame each row comes from (clamped at the end)


def ee_poses_from_state(state: F64, layout: Layout) -> F64:
    """[..., state_width] -> [..., n_hands, 4, 4] measured EE poses (row-major 4x4 blocks of the state)."""
    s = np.asarray(state, dtype=np.float64)
    return np.stack(
        [s[..., layout.state.slice(f"{h}_ee_pose")].reshape(s.shape[:-1] + (4, 4)) for h in layout.hands], axis=-3
    )


def action_chunks(
    arrays: Mapping[str, np.ndarray], anchors: NDArray[np.integer], layout: Layout, chunk_len: int | None = None
) -> tuple[F64, NDArray[np.bool_]]:
    """Relative action chunks for many anchors at once: ([A, L, action_width] float64, mask [A, L]).

    arrays: per-frame `state` [n, 90], `ee_target` [n, n_hands, 4, 4] (absolute EE targets, base frame),
    `arm_target` [n, 14], `hand_target` [n, 44], `force` [n, 60] (any array-likes, e.g. memmaps).
    """
    L = layout.chunk_len if chunk_len is None else int(chunk_len)
    state = np.asarray(arrays["state"], dtype=np.float64)
    n = state.shape[0]
    t = np.asarray(anchors, dtype=np.int64).reshape(-1)
    if n == 0 or (t.size and (t.min() < 0 or t.max() >= n)):
        raise DatasetError(f"action_chunks: anchors must be in [0, {n - 1}], got {t.min()}..{t.max()}")
    frames = t[:, None] + np.arange(L, dtype=np.int64)[None, :]
    mask = frames < n
    frames = np.minimum(frames, n - 1)
    out = np.empty((t.size, L, layout.action.width), dtype=np.float64)
    anchor_T = ee_poses_from_state(state[t], layout)  # [A, H, 4, 4]
    ee_target = np.asarray(arrays["ee_target"], dtype=np.float64)
    for name, _ in layout.action.blocks:
        sl = layout.action.slice(name)
        if name == "force":
            out[..., sl] = np.asarray(arrays["force"], dtype=np.float64)[frames]
        elif name == "arm_joints":
            out[..., sl] = np.asarray(arrays["arm_target"], dtype=np.float64)[frames]
        elif name == "hand_targets":
            out[..., sl] = np.asarray(arrays["hand_target"], dtype=np.float64)[frames]
        elif name == "state":
            out[..., sl] = state[frames]
        elif name.endswith("_rel_pose") and name[: -len("_rel_pose")] in layout.hands:
            h = layout.hands.index(name[: -len("_rel_pose")])
            T_rel = se3.relative(anchor_T[:, None, h], ee_target[frames, h])  # [A, L, 4, 4]
            out[..., sl] = se3.matrix_to_rel9(T_rel)
        else:
            raise DatasetError(
                f"action layout block {name!r} has no dataset source (known: force, arm_joints, "
                f"hand_targets, <hand>_rel_pose, state)"
            )
    return out, mask


def action_chunk(arrays: Mapping[str, np.ndarray], t: int, layout: Layout, chunk_len: int | None = None) -> ActionChunk:
    """The chunk anchored at frame t: actions [L, 226] raw (rel9 relative to the measured EE pose at t), mask, state."""
    a, m = action_chunks(arrays, np.array([int(t)]), layout, chunk_len)
    L = a.shape[1]
    n = np.asarray(arrays["state"]).shape[0]
    frames = np.minimum(int(t) + np.arange(L, dtype=np.int64), n - 1)
    return ActionChunk(int(t), a[0], m[0], np.asarray(arrays["state"][int(t)], dtype=np.float64).copy(), frames)
