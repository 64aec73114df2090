"""OpenCV rendering of the synthetic scene (table, cube, cloth, two arms and hands) from a pinhole camera.

Painter's algorithm: primitives sorted far to near, polygons clipped at the near plane. The arms and
the backs of the hands are opaque, so from the head camera they hide the cube and fingertips while
grasping (the occlusion the paper's tasks have).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from dextacwam_ros.core import se3
from dextacwam_ros.recorder import kinematics as kin
from dextacwam_ros.recorder.scenario import CUBE_HALF_M, FrameState

NEAR_M = 0.02
_SHIFT = 4  # fixed-point bits for sub-pixel drawing
_LIGHT = np.array([0.3, 0.2, 0.93]) / np.linalg.norm([0.3, 0.2, 0.93])
_UP_Z = np.array([0.0, 0.0, 1.0])  # look_at's default up (read, never written)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = _UP_Z) -> np.ndarray:
    """T_world_cam of an optical frame (x right, y down, z forward) at eye looking at target."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=-1)
    T[:3, 3] = eye
    return T


@dataclass
class Camera:
    """Pinhole camera: pose in base_link (optical frame) and intrinsics for an (H, W) image."""

    T_world_cam: np.ndarray
    hw: tuple[int, int]
    fov_scale: float = 0.9

    @property
    def f_px(self) -> float:
        return self.fov_scale * self.hw[1]

    def to_cam(self, P: np.ndarray) -> np.ndarray:
        R, t = self.T_world_cam[:3, :3], self.T_world_cam[:3, 3]
        return (np.atleast_2d(P) - t) @ R

    def project(self, Pc: np.ndarray) -> np.ndarray:
        h, w = self.hw
        return np.stack([self.f_px * Pc[:, 0] / Pc[:, 2] + w / 2, self.f_px * Pc[:, 1] / Pc[:, 2] + h / 2], axis=-1)


def _clip_near(Pc: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon against z >= NEAR_M."""
    out = []
    n = len(Pc)
    for i in range(n):
        a, b = Pc[i], Pc[(i + 1) % n]
        ina, inb = a[2] >= NEAR_M, b[2] >= NEAR_M
        if ina:
            out.append(a)
        if ina != inb:
            s = (NEAR_M - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out)


def _shade(rgb: tuple[int, int, int] | np.ndarray, normal: np.ndarray) -> tuple[int, int, int]:
    k = 0.55 + 0.45 * max(0.0, float(np.dot(normal, _LIGHT)))
    return tuple(int(min(255, c * k)) for c in rgb)


class SceneRenderer:
    """Renders one camera view of a FrameState into an RGB uint8 image."""

    WALL_RGB = (188, 196, 205)
    ARM_RGB = (120, 124, 130)
    HAND_RGB = (70, 72, 78)
    FINGER_RGB = (95, 98, 104)
    CLOTH_RGB = (40, 90, 170)

    def __init__(self, hw: tuple[int, int], table_rgb: tuple[int, int, int], cube_rgb: tuple[int, int, int],
                 hands: tuple[str, ...]) -> None:
        self.hw = hw
        self.table_rgb = table_rgb
        self.cube_rgb = cube_rgb
        self.hands = hands

    # -- primitives ---------------------------------------------------------------------------------
    def _poly(self, img: np.ndarray, cam: Camera, P: np.ndarray, rgb: Any) -> None:
        Pc = _clip_near(cam.to_cam(P))
        if len(Pc) < 3:
            return
        uv = np.round(cam.project(Pc) * (1 << _SHIFT)).astype(np.int64)
        if np.abs(uv).max() > 2**28:
            return
        cv2.fillPoly(img, [uv.astype(np.int32)], rgb, lineType=cv2.LINE_AA, shift=_SHIFT)

    def _segment(self, img: np.ndarray, cam: Camera, a: np.ndarray, b: np.ndarray, radius_m: float, rgb: Any) -> None:
        Pc = cam.to_cam(np.stack([a, b]))
        if Pc[0, 2] < NEAR_M and Pc[1, 2] < NEAR_M:
            return
        for i, j in ((0, 1), (1, 0)):
            if Pc[i, 2] < NEAR_M:
                s = (NEAR_M - Pc[i, 2]) / (Pc[j, 2] - Pc[i, 2])
                Pc[i] = Pc[i] + s * (Pc[j] - Pc[i])
        uv = cam.project(Pc)
        if np.abs(uv).max() > 1e6:
            return
        thick = int(np.clip(cam.f_px * radius_m / max(float(Pc[:, 2].mean()), NEAR_M) * 2, 1, 200))
        p0, p1 = (tuple(int(v) for v in np.round(x * (1 << _SHIFT))) for x in uv)
        cv2.line(img, p0, p1, rgb, thick, lineType=cv2.LINE_AA, shift=_SHIFT)

    # -- scene --------------------------------------------------------------------------------------
    def _static(self, img: np.ndarray, cam: Camera) -> None:
        img[:] = self.WALL_RGB
        table = np.array([[-0.2, -0.8, 0.0], [1.1, -0.8, 0.0], [1.1, 0.8, 0.0], [-0.2, 0.8, 0.0]])
        self._poly(img, cam, table, self.table_rgb)
        line_rgb = tuple(int(c * 0.85) for c in self.table_rgb)
        for x in np.arange(0.0, 1.1, 0.1):
            self._segment(img, cam, np.array([x, -0.8, 0.0]), np.array([x, 0.8, 0.0]), 0.002, line_rgb)
        for y in np.arange(-0.8, 0.81, 0.1):
            self._segment(img, cam, np.array([-0.2, y, 0.0]), np.array([1.1, y, 0.0]), 0.002, line_rgb)

    def _items(self, st: FrameState, skip_hand: str | None) -> list[tuple[float, str, Any]]:
        """(world-point for depth, kind, payload) for every dynamic primitive."""
        items: list[tuple[np.ndarray, str, Any]] = []
        if st.cloth_xy is not None:
            x, y = st.cloth_xy
            q = np.array([[x - 0.07, y - 0.06, 1e-3], [x + 0.07, y - 0.06, 1e-3], [x + 0.07, y + 0.06, 1e-3], [x - 0.07, y + 0.06, 1e-3]])
            items.append((q.mean(0) - np.array([0, 0, 0.5]), "poly", (q, self.CLOTH_RGB)))  # always under the hand
        T = st.T_cube
        s = CUBE_HALF_M
        corners = np.array([[i, j, k] for i in (-s, s) for j in (-s, s) for k in (-s, s)]) @ T[:3, :3].T + T[:3, 3]
        faces = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
        for f in faces:
            P = corners[list(f)]
            items.append((P.mean(0), "face", P))
        for i, h in enumerate(self.hands):
            Te = st.T_meas[h]
            S, E, W = kin.arm_chain(Te, i)
            if h != skip_hand:
                items.append(((S + E) / 2, "seg", (S, E, 0.045, self.ARM_RGB)))
                items.append(((E + W) / 2, "seg", (E, W, 0.038, self.ARM_RGB)))
                faces = kin.palm_faces(Te)
                centre = np.mean([f.mean(0) for f in faces], axis=0)
                for f in faces:
                    items.append((f.mean(0), "box", (f, centre, self.HAND_RGB)))
            for line in kin.finger_polylines(Te, st.closure_meas[h]):
                for a, b in zip(line, line[1:], strict=False):
                    items.append(((a + b) / 2, "seg", (a, b, 0.011, self.FINGER_RGB)))
        return items

    def render(self, st: FrameState, cam: Camera, skip_hand: str | None = None) -> np.ndarray:
        """RGB uint8 (H, W, 3) image of the frame from `cam` (skip_hand: the hand carrying the camera)."""
        img = np.empty((*self.hw, 3), np.uint8)
        self._static(img, cam)
        items = self._items(st, skip_hand)
        cam_pos = cam.T_world_cam[:3, 3]
        depth = [float(cam.to_cam(p)[0, 2]) for p, _, _ in items]
        for idx in np.argsort(depth)[::-1]:
            _, kind, payload = items[idx]
            if kind == "poly":
                self._poly(img, cam, payload[0], payload[1])
            elif kind == "seg":
                self._segment(img, cam, *payload)
            else:  # a face of the cube or of a palm box: back-face culled and shaded
                P, centre, rgb = (payload, st.T_cube[:3, 3], self.cube_rgb) if kind == "face" else payload
                n = np.cross(P[1] - P[0], P[3] - P[0])
                n /= np.linalg.norm(n)
                if np.dot(n, P.mean(0) - centre) < 0:
                    n = -n
                if np.dot(n, cam_pos - P.mean(0)) > 0:
                    self._poly(img, cam, P, _shade(rgb, n))
        return img


def head_camera(hw: tuple[int, int]) -> Camera:
    """The head camera: above and behind the shoulders, looking down at the workspace."""
    return Camera(look_at(np.array([0.0, 0.0, 0.80]), np.array([0.45, 0.0, 0.04])), hw, fov_scale=1.0)


def wrist_camera(T_ee: np.ndarray, hw: tuple[int, int]) -> Camera:
    """A wrist camera on the palm side of the hand, looking along the approach axis."""
    R = T_ee[:3, :3]
    W = T_ee[:3, 3] - 0.11 * R[:, 2]
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = W + 0.07 * R[:, 1] - 0.03 * R[:, 2]
    T[:3, :3] = R @ se3.so3_exp(np.array([0.35, 0.0, 0.0]))  # tilted towards the fingers
    return Camera(T, hw, fov_scale=0.5)
