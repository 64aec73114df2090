"""Compressed transport of sensor_msgs/Image pixel data (OpenCV), and back.

encode() turns an image array (as msg_adapters.image_to_array gives it) into PNG or JPEG bytes and
a CompressedImage `format` string in image_transport's style, `<encoding>; <png|jpeg> compressed
<packing>`; decode() reverses it from those two alone. Packing says how the pixels sit in the
PNG/JPEG: `mono8`/`mono16` (one channel), `bgr8`/`bgr16` (colour, OpenCV's channel order) or
`planar8`/`planar16` (any other channel count, e.g. the tactile 8UC5 hand stack: the channels
stacked as one (C*H, W) grey image). The encoding's dtype and channel count (msg_adapters) are
checked against what decodes. PNG is lossless: decode(encode(x)) == x. JPEG (8-bit mono or
colour only) is lossy, with the quality given.
"""

from __future__ import annotations

import re

import cv2
import numpy as np

from dextacwam_ros.bridge.errors import BridgeConfigError, BridgeWireError
from msg_adapters import ImageFormatError, encoding_info

CODECS = ("raw", "png", "jpeg", "auto")  # auto: jpeg for 8-bit colour (cameras), png for the rest
_COLOUR = {"rgb8", "bgr8", "rgb16", "bgr16"}
_FORMAT = re.compile(r"^(?P<enc>[A-Za-z0-9_]+); (?P<kind>png|jpeg) compressed (?P<pack>mono|bgr|planar)(?P<bits>8|16)$")


def choose(codec: str, encoding: str) -> str:
    """The codec used for an image of this encoding ('auto' resolved)."""
    if codec == "auto":
        return "jpeg" if encoding in ("rgb8", "bgr8") else "png"
    return codec


def encode(arr: np.ndarray, encoding: str, codec: str, jpeg_quality: int = 90, png_level: int = 1) -> tuple[bytes, str]:
    """(compressed bytes, CompressedImage format) for an (H, W) or (H, W, C) uint8/uint16 array."""
    kind = choose(codec, encoding)
    if kind not in ("png", "jpeg"):
        raise BridgeConfigError(f"codec {codec!r}: not a compression codec")
    a = np.asarray(arr)
    if a.dtype not in (np.uint8, np.uint16):
        raise BridgeWireError(f"{encoding}: {kind} needs 8- or 16-bit pixels, got {a.dtype}")
    bits = 8 * a.dtype.itemsize
    ch = 1 if a.ndim == 2 else a.shape[2]
    if ch == 1:
        pack, img = "mono", a.reshape(a.shape[0], a.shape[1])
    elif ch == 3 and encoding in _COLOUR:
        pack, img = "bgr", (cv2.cvtColor(a, cv2.COLOR_RGB2BGR) if encoding.startswith("rgb") else a)
    else:
        pack, img = "planar", np.ascontiguousarray(a.transpose(2, 0, 1)).reshape(ch * a.shape[0], a.shape[1])
    if kind == "jpeg":
        if bits != 8 or pack == "planar":
            raise BridgeConfigError(f"{encoding}: jpeg carries 8-bit mono or colour images only; use png")
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    else:
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, int(png_level)])
    if not ok:
        raise BridgeWireError(f"{encoding}: OpenCV failed to encode {kind}")
    return buf.tobytes(), f"{encoding}; {kind} compressed {pack}{bits}"


def decode(data: bytes | np.ndarray, fmt: str, source: str = "") -> tuple[np.ndarray, str]:
    """(image array, its Image encoding) back from encode()'s bytes and format; BridgeWireError names the source."""
    w = source or "compressed image"
    m = _FORMAT.match(fmt)
    if m is None:
        raise BridgeWireError(f"{w}: format {fmt!r} is not '<encoding>; <png|jpeg> compressed <mono|bgr|planar><8|16>'")
    try:
        dtype, channels = encoding_info(m["enc"], w)
    except ImageFormatError as exc:
        raise BridgeWireError(str(exc)) from None
    buf = np.frombuffer(data, dtype=np.uint8) if isinstance(data, (bytes, bytearray, memoryview)) else np.asarray(data, np.uint8)
    if buf.size == 0:
        raise BridgeWireError(f"{w}: no compressed data")
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise BridgeWireError(f"{w}: {buf.size} bytes do not decode as {m['kind']}")
    bits, pack, enc = int(m["bits"]), m["pack"], m["enc"]
    if 8 * img.dtype.itemsize != bits or img.dtype != dtype:
        raise BridgeWireError(f"{w}: decoded {img.dtype} pixels, format says {bits}-bit {enc}")
    got_ch = 1 if img.ndim == 2 else img.shape[2]
    if pack == "mono":
        if got_ch != 1 or channels != 1:
            raise BridgeWireError(f"{w}: mono packing, decoded {got_ch} channel(s), {enc} has {channels}")
        return img, enc
    if pack == "bgr":
        if got_ch != 3 or channels != 3:
            raise BridgeWireError(f"{w}: bgr packing, decoded {got_ch} channel(s), {enc} has {channels}")
        return (cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if enc.startswith("rgb") else img), enc
    if got_ch != 1 or img.shape[0] % channels:
        raise BridgeWireError(f"{w}: planar packing of {channels} channels, decoded {img.shape}")
    h = img.shape[0] // channels
    return np.ascontiguousarray(img.reshape(channels, h, img.shape[1]).transpose(1, 2, 0)), enc
