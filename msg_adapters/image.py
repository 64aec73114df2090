"""sensor_msgs/Image and CompressedImage <-> numpy, for every encoding the stack uses."""

from __future__ import annotations

import re
import sys
from typing import Any

import cv2
import numpy as np

from msg_adapters._factory import as_buffer, get_factory
from msg_adapters.errors import ImageFormatError, where
from msg_adapters.stamps import make_header

# encoding -> (numpy dtype, channels); the OpenCV-style "<bits><U|S|F>C<n>" family is parsed below.
_NAMED: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4), "bgra8": ("u1", 4),
    "mono8": ("u1", 1), "mono16": ("u2", 1),
    "rgb16": ("u2", 3), "bgr16": ("u2", 3), "rgba16": ("u2", 4), "bgra16": ("u2", 4),
}
_CV_RE = re.compile(r"^(8|16|32|64)(U|S|F)C(\d+)$")
_CV_KIND = {("8", "U"): "u1", ("8", "S"): "i1", ("16", "U"): "u2", ("16", "S"): "i2",
            ("32", "S"): "i4", ("32", "F"): "f4", ("64", "F"): "f8"}
_HOST_BIG = sys.byteorder == "big"


def encoding_info(encoding: str, label: str = "image") -> tuple[np.dtype, int]:
    """(dtype, channels) of an Image encoding; ImageFormatError (prefixed with `label`) if unknown."""
    if encoding in _NAMED:
        code, ch = _NAMED[encoding]
        return np.dtype(code), ch
    m = _CV_RE.match(encoding)
    if m and (m.group(1), m.group(2)) in _CV_KIND and int(m.group(3)) >= 1:
        return np.dtype(_CV_KIND[(m.group(1), m.group(2))]), int(m.group(3))
    raise ImageFormatError(
        f"{label}: unsupported encoding {encoding!r} "
        f"(expected one of {sorted(_NAMED)} or <8|16|32|64><U|S|F>C<n>, e.g. 32FC128)"
    )


def _geometry(msg: Any, w: str) -> tuple[np.dtype, int, int, int, int, int, np.ndarray]:
    """(dtype, channels, height, width, step, row bytes, data buffer) of an Image, or ImageFormatError."""
    dtype, ch = encoding_info(str(msg.encoding), w)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise ImageFormatError(f"{w}: empty image (height {height}, width {width})")
    row_bytes = width * ch * dtype.itemsize
    if step < row_bytes:
        raise ImageFormatError(f"{w}: step {step} < width*{ch * dtype.itemsize} ({row_bytes}) for {msg.encoding}")
    buf = as_buffer(msg.data)
    if buf.size < step * height:
        raise ImageFormatError(f"{w}: data has {buf.size} bytes, expected step*height = {step * height}")
    return dtype, ch, height, width, step, row_bytes, buf


def image_to_array(msg: Any, source: str = "") -> np.ndarray:
    """Image -> (H, W) or (H, W, C) array in the message's channel order, native byte order."""
    dtype, ch, height, width, step, row_bytes, buf = _geometry(msg, where(source, msg))
    rows = buf[: step * height].reshape(height, step)[:, :row_bytes]
    wire = dtype.newbyteorder(">" if msg.is_bigendian else "<")
    arr = np.ascontiguousarray(rows).view(wire).astype(dtype.newbyteorder("="), copy=True)
    arr = arr.reshape(height, width, ch)
    return arr[:, :, 0] if ch == 1 else arr


RGB_SOURCE_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16")


def _check_rgb_encoding(msg: Any, source: str) -> str:
    enc = str(msg.encoding)
    if enc not in RGB_SOURCE_ENCODINGS:
        raise ImageFormatError(
            f"{where(source, msg)}: encoding {enc!r} is not a colour/mono image "
            "(expected rgb8, bgr8, rgba8, bgra8, mono8 or mono16)"
        )
    return enc


def check_rgb_image(msg: Any, source: str = "") -> None:
    """The checks of image_to_rgb without the conversion (encoding, size, step, data length): cheap enough for a
    subscription callback, so a bad frame is diagnosed even if a newer frame replaces it before it is decoded."""
    _check_rgb_encoding(msg, source)
    _geometry(msg, where(source, msg))


def image_to_rgb(msg: Any, source: str = "") -> np.ndarray:
    """Image (rgb8/bgr8/rgba8/bgra8/mono8/mono16) -> uint8 (H, W, 3) RGB."""
    enc = _check_rgb_encoding(msg, source)
    arr = image_to_array(msg, source)  # the geometry checks
    if enc == "rgb8":
        return arr
    if enc == "bgr8":
        return np.ascontiguousarray(arr[:, :, ::-1])
    if enc == "rgba8":
        return np.ascontiguousarray(arr[:, :, :3])
    if enc == "bgra8":
        return np.ascontiguousarray(arr[:, :, 2::-1])
    if enc == "mono16":
        arr = (arr >> 8).astype(np.uint8)
    return np.repeat(arr[:, :, None], 3, axis=2)


def array_to_image(
    arr: np.ndarray, encoding: str, stamp_ns: int, frame_id: str = "", msg_cls: Any = None, types: Any = None
) -> Any:
    """(H, W) or (H, W, C) array -> Image with the given encoding (dtype/channels must match)."""
    f = get_factory(types, msg_cls)
    dtype, ch = encoding_info(encoding, "array_to_image")
    a = np.asarray(arr)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] != ch:
        raise ImageFormatError(f"array_to_image: encoding {encoding} needs shape (H, W, {ch}), got {np.shape(arr)}")
    if a.dtype != dtype:
        raise ImageFormatError(f"array_to_image: encoding {encoding} needs dtype {dtype}, got {a.dtype}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ImageFormatError(f"array_to_image: empty image, shape {a.shape}")
    a = np.ascontiguousarray(a, dtype=dtype.newbyteorder("="))
    return f.new(
        "sensor_msgs/msg/Image",
        cls=msg_cls,
        header=make_header(stamp_ns, frame_id, f),
        height=int(a.shape[0]),
        width=int(a.shape[1]),
        encoding=encoding,
        is_bigendian=int(_HOST_BIG),
        step=int(a.shape[1] * ch * dtype.itemsize),
        data=f.u8_seq(a.reshape(-1).view(np.uint8)),
    )


def _compressed_kind(fmt: str, w: str) -> str:
    f = fmt.lower()
    if "jpeg" in f or "jpg" in f:
        return "jpeg"
    if "png" in f:
        return "png"
    raise ImageFormatError(f"{w}: unsupported compressed format {fmt!r} (expected jpeg or png)")


def compressed_to_array(msg: Any, source: str = "") -> np.ndarray:
    """CompressedImage (jpeg/png) -> decoded array as OpenCV gives it: (H, W) gray or (H, W, 3) BGR."""
    w = where(source, msg)
    _compressed_kind(str(msg.format), w)
    buf = as_buffer(msg.data)
    if buf.size == 0:
        raise ImageFormatError(f"{w}: compressed image has no data")
    out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if out is None:
        raise ImageFormatError(f"{w}: could not decode {buf.size} bytes as {msg.format!r}")
    return out


def compressed_to_rgb(msg: Any, source: str = "") -> np.ndarray:
    """CompressedImage -> uint8 (H, W, 3) RGB."""
    a = compressed_to_array(msg, source)
    if a.dtype != np.uint8:
        a = (a >> 8).astype(np.uint8)
    if a.ndim == 2:
        return np.repeat(a[:, :, None], 3, axis=2)
    if a.shape[2] == 4:
        return cv2.cvtColor(a, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(a, cv2.COLOR_BGR2RGB)


def compressed_to_gray(msg: Any, source: str = "") -> np.ndarray:
    """CompressedImage -> uint8 (H, W) single channel (e.g. a tactile marker image)."""
    a = compressed_to_array(msg, source)
    if a.dtype != np.uint8:
        a = (a >> 8).astype(np.uint8)
    return a if a.ndim == 2 else cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)


def array_to_compressed(
    arr: np.ndarray,
    fmt: str,
    stamp_ns: int,
    frame_id: str = "",
    quality: int = 90,
    order: str = "rgb",
    msg_cls: Any = None,
    types: Any = None,
) -> Any:
    """uint8 (H, W) gray or (H, W, 3) array (channel `order` rgb or bgr) -> CompressedImage jpeg/png."""
    kind = _compressed_kind(fmt, "array_to_compressed")
    a = np.asarray(arr)
    if a.dtype != np.uint8 or not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
        raise ImageFormatError(f"array_to_compressed: need uint8 (H, W) or (H, W, 3), got {a.dtype} {a.shape}")
    if order not in ("rgb", "bgr"):
        raise ImageFormatError(f"array_to_compressed: order must be 'rgb' or 'bgr', got {order!r}")
    if a.ndim == 3 and order == "rgb":
        a = cv2.cvtColor(a, cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if kind == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, enc = cv2.imencode("." + ("jpg" if kind == "jpeg" else "png"), a, params)
    if not ok:
        raise ImageFormatError(f"array_to_compressed: OpenCV failed to encode {kind}")
    src_enc = "mono8" if a.ndim == 2 else order + "8"
    f = get_factory(types, msg_cls)
    return f.new(
        "sensor_msgs/msg/CompressedImage",
        cls=msg_cls,
        header=make_header(stamp_ns, frame_id, f),
        format=f"{src_enc}; {kind} compressed {'mono8' if a.ndim == 2 else 'bgr8'}",
        data=f.u8_seq(enc.tobytes()),
    )
