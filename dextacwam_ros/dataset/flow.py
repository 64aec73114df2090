"""Stage-1 flow targets from the fingertip images: dense optical flow against a no-contact reference, on a grid.

Per finger, the reference image is the per-pixel median of its `ref_frames` first frames with fingertip force
|f| <= ref_force_n (N); a finger that is never that free uses its `ref_frames` lowest-force frames. Each frame's
dense flow reference -> frame is computed at the sensor's native resolution (OpenCV DIS, ultrafast preset, or
Farneback), so the targets are marker displacements from the undeformed gel in **native pixels** (240x320 sensor:
one grid cell is 10x10 native px). The field is reduced to the grid (24x32) by area averaging (INTER_AREA), giving
dx (+ right) and dy (+ down); the divergence d(dx)/dx + d(dy)/dy is taken on that grid by central differences in
native px per grid cell. A frame that differs from its reference by at most `zero_diff` gray levels everywhere
(sensor noise, LED flicker) has zero flow without running the solver (counted).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

U8 = NDArray[np.uint8]
F32 = NDArray[np.float32]
FLOW_CHANNELS = ("dx", "dy", "div")


def reference_frames(force_norm: NDArray[np.floating], ref_frames: int, ref_force_n: float) -> tuple[list[int], bool]:
    """Frame indices of one finger's reference (sorted) and whether they are contact-free by the force rule."""
    f = np.asarray(force_norm, dtype=np.float64)
    free = np.flatnonzero(f <= ref_force_n)
    k = min(int(ref_frames), f.size)
    if free.size >= 1:
        return sorted(free[:k].tolist()), True
    return sorted(np.argsort(f, kind="stable")[:k].tolist()), False


def median_image(images: list[U8]) -> U8:
    """Per-pixel median of same-size uint8 images (the reference)."""
    if len(images) == 1:
        return images[0].copy()
    return np.median(np.stack(images), axis=0).round().astype(np.uint8)


class FlowComputer:
    """Reference -> frame flow reduced to a [3, gh, gw] (dx, dy, div) float32 grid."""

    def __init__(self, method: str = "dis", grid_hw: tuple[int, int] = (24, 32), zero_diff: int = 1) -> None:
        self.method = method
        self.grid_hw = (int(grid_hw[0]), int(grid_hw[1]))
        self.zero_diff = int(zero_diff)
        self._dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST) if method == "dis" else None
        self.skipped = 0
        self.computed = 0

    def dense(self, ref: U8, img: U8) -> F32:
        """Dense flow [H, W, 2] (native px) from ref to img."""
        if self._dis is not None:
            return self._dis.calc(ref, img, None)
        return cv2.calcOpticalFlowFarneback(ref, img, None, 0.5, 3, 25, 3, 5, 1.2, 0)

    def grid(self, ref: U8, img: U8) -> F32:
        """[3, gh, gw] float32: dx, dy (native px), divergence (native px per grid cell)."""
        gh, gw = self.grid_hw
        diff = cv2.absdiff(ref, img)
        if int(diff.max()) <= self.zero_diff:
            self.skipped += 1
            return np.zeros((3, gh, gw), dtype=np.float32)
        self.computed += 1
        g = cv2.resize(self.dense(ref, img), (gw, gh), interpolation=cv2.INTER_AREA)
        dx, dy = g[..., 0], g[..., 1]
        div = np.gradient(dx, axis=1) + np.gradient(dy, axis=0)
        return np.stack([dx, dy, div]).astype(np.float32)


@dataclass(frozen=True)
class FlowInfo:
    """Provenance of one finger's reference."""

    frames: list[int]
    contact_free: bool
    max_force_n: float
