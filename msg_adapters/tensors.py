"""Dense tensors carried as sensor_msgs/Image: latents (32FC<C>) and per-hand tactile stacks (8UC5)."""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_adapters.errors import ImageFormatError, where
from msg_adapters.image import array_to_image, image_to_array


def latent_to_image(latent: np.ndarray, stamp_ns: int, frame_id: str = "", msg_cls: Any = None, types: Any = None) -> Any:
    """float32 latent [C, T, h, w] -> Image of height T*h, width w, encoding 32FC<C>."""
    lat = np.asarray(latent)
    if lat.ndim != 4:
        raise ImageFormatError(f"latent_to_image: latent must be [C, T, h, w], got shape {lat.shape}")
    if not np.all(np.isfinite(lat)):
        raise ImageFormatError(f"latent_to_image: latent {frame_id!r} has non-finite values")
    c, t, h, w = lat.shape
    hwc = np.ascontiguousarray(lat.astype(np.float32, copy=False).transpose(1, 2, 3, 0)).reshape(t * h, w, c)
    return array_to_image(hwc, f"32FC{c}", stamp_ns, frame_id, msg_cls=msg_cls, types=types)


def image_to_latent(msg: Any, t_lat: int, source: str = "") -> np.ndarray:
    """Image 32FC<C> of height T*h -> float32 latent [C, T, h, w]."""
    w = where(source, msg)
    enc = str(msg.encoding)
    if not enc.startswith("32FC"):
        raise ImageFormatError(f"{w}: latent image needs encoding 32FC<C>, got {enc!r}")
    if t_lat <= 0 or int(msg.height) % t_lat != 0:
        raise ImageFormatError(f"{w}: height {msg.height} is not a multiple of t_lat={t_lat}")
    arr = image_to_array(msg, source)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    hh, ww, c = arr.shape
    lat = arr.reshape(t_lat, hh // t_lat, ww, c).transpose(3, 0, 1, 2)
    if not np.all(np.isfinite(lat)):
        raise ImageFormatError(f"{w}: latent has non-finite values")
    return np.ascontiguousarray(lat)


def fingers_to_image(
    stack: np.ndarray, stamp_ns: int, frame_id: str = "", msg_cls: Any = None, types: Any = None
) -> Any:
    """uint8 finger stack [F, H, W] (F = 5 per hand) -> Image H x W encoding 8UC<F>."""
    s = np.asarray(stack)
    if s.ndim != 3 or s.dtype != np.uint8:
        raise ImageFormatError(f"fingers_to_image: need uint8 [fingers, H, W], got {s.dtype} {s.shape}")
    return array_to_image(np.ascontiguousarray(s.transpose(1, 2, 0)), f"8UC{s.shape[0]}", stamp_ns, frame_id,
                          msg_cls=msg_cls, types=types)


def image_to_fingers(msg: Any, n_fingers: int | None = 5, source: str = "") -> np.ndarray:
    """Image 8UC<F> -> uint8 [F, H, W]; F must equal n_fingers when given."""
    w = where(source, msg)
    enc = str(msg.encoding)
    if not enc.startswith("8UC"):
        raise ImageFormatError(f"{w}: finger stack needs encoding 8UC<fingers>, got {enc!r}")
    arr = image_to_array(msg, source)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if n_fingers is not None and arr.shape[2] != n_fingers:
        raise ImageFormatError(f"{w}: finger stack has {arr.shape[2]} channels, expected {n_fingers}")
    return np.ascontiguousarray(arr.transpose(2, 0, 1))


def hand_latents_to_image(latents: np.ndarray, stamp_ns: int, frame_id: str = "", msg_cls: Any = None, types: Any = None) -> Any:
    """float32 latents of every hand [hands, C, T, h, w] -> one Image (height hands*T*h, 32FC<C>): both
    hands of a capture travel together, under its stamp."""
    z = np.asarray(latents)
    if z.ndim != 5:
        raise ImageFormatError(f"hand_latents_to_image: latents must be [hands, C, T, h, w], got shape {z.shape}")
    n, c, t, h, w = z.shape
    return latent_to_image(z.transpose(1, 0, 2, 3, 4).reshape(c, n * t, h, w), stamp_ns, frame_id, msg_cls, types)


def image_to_hand_latents(msg: Any, hands: int, t_lat: int, source: str = "") -> np.ndarray:
    """Image from hand_latents_to_image -> float32 [hands, C, T, h, w]; a wrong size names the source."""
    if hands <= 0 or int(msg.height) % (hands * t_lat) != 0:
        raise ImageFormatError(f"{where(source, msg)}: height {msg.height} is not {hands} hands x t_lat={t_lat} x h")
    lat = image_to_latent(msg, hands * t_lat, source)  # [C, hands*T, h, w]
    c, _, h, w = lat.shape
    return np.ascontiguousarray(lat.reshape(c, hands, t_lat, h, w).transpose(1, 0, 2, 3, 4))
