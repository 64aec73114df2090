"""Marker-grid tactile images (vision-based fingertip sensor, mono8 240x320 native).

Free space: the undeformed reference image. In contact the markers near the contact centre shift
with the shear and grow with the pressure (Gaussian falloff), and the gel brightens where it is
pressed. A live sensor never returns bit-identical frames for long: its LED illumination beats
against the frame rate, modelled as an offset cycling 0, +1, 0, -1 gray level every 3 frames in the
LED's 16x16 px hot spot (position and phase seeded per sensor). That lets the stack tell a live
sensor in free space from a frozen driver, and keeps the bag small (a few hundred pixels change).
"""

from __future__ import annotations

import cv2
import numpy as np

from dextacwam_ros.recorder.scenario import Contact

_SHIFT = 4
GRID_ROWS, GRID_COLS = 9, 12
MARKER_RADIUS_PX = 5.0
MARKER_GRAY = 28


class TactileRenderer:
    """One fingertip sensor with its own gel background and marker layout (seeded)."""

    def __init__(self, hw: tuple[int, int], seed: int) -> None:
        rng = np.random.default_rng(seed)
        self._phase = int(rng.integers(0, 4))
        self._spot = (int(rng.integers(0, hw[0] - 16)), int(rng.integers(0, hw[1] - 16)))
        self.hw = h, w = hw
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        base = float(rng.uniform(150, 180))
        self.background = (base - 40.0 * r2 + 12.0 * (yy / h) + rng.uniform(-4, 4)).astype(np.float32)
        gy = (np.arange(GRID_ROWS) + 0.5) * h / GRID_ROWS
        gx = (np.arange(GRID_COLS) + 0.5) * w / GRID_COLS
        self.markers = np.stack(np.meshgrid(gx, gy), -1).reshape(-1, 2) + rng.uniform(-1.0, 1.0, (GRID_ROWS * GRID_COLS, 2))
        self._yy, self._xx = yy, xx
        self.reference = self._draw(self.background, self.markers, np.full(len(self.markers), MARKER_RADIUS_PX))

    def _draw(self, bg: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        img = np.clip(bg, 0, 255).astype(np.uint8)
        for (x, y), r in zip(centers, radii, strict=True):
            c = (int(round(x * (1 << _SHIFT))), int(round(y * (1 << _SHIFT))))
            cv2.circle(img, c, int(round(r * (1 << _SHIFT))), MARKER_GRAY, -1, lineType=cv2.LINE_AA, shift=_SHIFT)
        return img

    def flicker(self, frame: int) -> int:
        """Illumination offset (gray levels) of a frame: 0, +1, 0, -1, each held for 3 frames."""
        return (0, 1, 0, -1)[(int(frame) // 3 + self._phase) % 4]

    def render(self, ct: Contact, frame: int | None = None) -> np.ndarray:
        """uint8 (H, W) image for a contact; with `frame`, the LED flicker of that frame is added."""
        img = self._render(ct)
        if frame is None:
            return img
        off = self.flicker(frame)
        if off:
            y, x = self._spot
            patch = img[y:y + 16, x:x + 16].astype(np.int16) + off
            img[y:y + 16, x:x + 16] = np.clip(patch, 0, 255).astype(np.uint8)
        return img

    def _render(self, ct: Contact) -> np.ndarray:
        if not ct.active:
            return self.reference.copy()
        cu, cv_ = ct.center_uv
        sigma = 30.0 + 25.0 * ct.pressure
        d = self.markers - np.array([cu, cv_])
        g = np.exp(-np.sum(d * d, axis=1) / (2 * sigma * sigma))
        centers = self.markers + g[:, None] * np.array(ct.shear_uv)[None, :]
        radii = MARKER_RADIUS_PX * (1.0 + 0.7 * ct.pressure * g)
        blob = np.exp(-((self._xx - cu) ** 2 + (self._yy - cv_) ** 2) / (2 * (0.8 * sigma) ** 2))
        return self._draw(self.background + 45.0 * ct.pressure * blob, centers, radii)
