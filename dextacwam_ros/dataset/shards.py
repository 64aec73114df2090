"""Episode shards: standard safetensors files, written in place through memory maps and read back as memmaps.

A shard is an ordinary safetensors file (8-byte little-endian header length, JSON header, raw little-endian
tensor bytes), readable with `safetensors.safe_open`. Writing: the shapes are known before the data (the
alignment pass fixes the frame count), so the file is laid out first and every tensor is filled through a
writable np.memmap, frame by frame, never holding an episode in memory. Tensors are stored in order of
decreasing item size, so every tensor starts aligned to its dtype. Reading: `ShardReader.array(name)` is a
read-only np.memmap view (zero copy, pages loaded on access).
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dextacwam_ros.dataset.errors import ManifestError

_DTYPES: dict[str, str] = {
    "float64": "F64",
    "float32": "F32",
    "float16": "F16",
    "int64": "I64",
    "int32": "I32",
    "int16": "I16",
    "int8": "I8",
    "uint8": "U8",
    "uint16": "U16",
    "uint32": "U32",
    "uint64": "U64",
    "bool": "BOOL",
}
_NUMPY = {v: k for k, v in _DTYPES.items()}
_MAX_HEADER = 100 << 20


def _st_dtype(dtype: Any) -> str:
    name = np.dtype(dtype).name
    if name not in _DTYPES:
        raise ValueError(f"dtype {name} cannot be stored in safetensors")
    return _DTYPES[name]


class ShardWriter:
    """Lay out a safetensors file for the given tensors and fill them through writable memmaps.

    specs: name -> (dtype, shape). Writes to `<path>.partial` and renames on close(); abort() removes it.
    """

    def __init__(
        self,
        path: str | Path,
        specs: Mapping[str, tuple[Any, tuple[int, ...]]],
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".partial")
        names = sorted(specs, key=lambda n: (-np.dtype(specs[n][0]).itemsize, list(specs).index(n)))
        header: dict[str, Any] = {}
        offset = 0
        self._layout: dict[str, tuple[np.dtype, tuple[int, ...], int]] = {}
        for n in names:
            dt, shape = np.dtype(specs[n][0]), tuple(int(v) for v in specs[n][1])
            nbytes = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
            header[n] = {"dtype": _st_dtype(dt), "shape": list(shape), "data_offsets": [offset, offset + nbytes]}
            self._layout[n] = (dt, shape, offset)
            offset += nbytes
        if metadata:
            header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
        raw = json.dumps(header, separators=(",", ":")).encode()
        raw += b" " * ((-(8 + len(raw))) % 8)
        self._data_start = 8 + len(raw)
        self.nbytes = self._data_start + offset
        self.tmp.parent.mkdir(parents=True, exist_ok=True)
        with open(self.tmp, "wb") as fh:
            fh.write(struct.pack("<Q", len(raw)))
            fh.write(raw)
            fh.truncate(self.nbytes)
        self._maps: dict[str, np.memmap] = {}
        self._closed = False

    def array(self, name: str) -> np.ndarray:
        """Writable view of one tensor (zero-filled until written)."""
        if name not in self._maps:
            dt, shape, off = self._layout[name]
            if int(np.prod(shape, dtype=np.int64)) == 0:
                return np.zeros(shape, dtype=dt)
            self._maps[name] = np.memmap(
                self.tmp, dtype=dt.newbyteorder("<"), mode="r+", offset=self._data_start + off, shape=shape
            )
        return self._maps[name]

    def close(self) -> Path:
        """Flush every view and move the file into place."""
        if not self._closed:
            for m in self._maps.values():
                m.flush()
            self._maps.clear()
            os.replace(self.tmp, self.path)
            self._closed = True
        return self.path

    def abort(self) -> None:
        self._maps.clear()
        self._closed = True
        self.tmp.unlink(missing_ok=True)


def read_header(path: str | Path) -> tuple[dict[str, Any], int]:
    """(header dict, byte offset of the data buffer) of a safetensors file; ManifestError if malformed."""
    p = Path(path)
    try:
        size = p.stat().st_size
        with open(p, "rb") as fh:
            head = fh.read(8)
            if len(head) < 8:
                raise ManifestError(f"{p}: not a safetensors file (shorter than 8 bytes)")
            (n,) = struct.unpack("<Q", head)
            if n > min(_MAX_HEADER, size - 8):
                raise ManifestError(f"{p}: not a safetensors file (header length {n} for a {size}-byte file)")
            header = json.loads(fh.read(n))
    except FileNotFoundError as exc:
        raise ManifestError(f"{p}: shard file is missing") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{p}: safetensors header is not JSON ({exc})") from exc
    end = max((v["data_offsets"][1] for k, v in header.items() if k != "__metadata__"), default=0)
    if 8 + n + end > size:
        raise ManifestError(f"{p}: truncated shard ({size} bytes, header describes {8 + n + end})")
    return header, 8 + n


class ShardReader:
    """Read-only memmap views of a shard's tensors."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.header, self._data_start = read_header(self.path)
        self.metadata: dict[str, str] = dict(self.header.get("__metadata__", {}))
        self._cache: dict[str, np.ndarray] = {}

    @property
    def names(self) -> list[str]:
        return [k for k in self.header if k != "__metadata__"]

    def shape(self, name: str) -> tuple[int, ...]:
        return tuple(self._entry(name)["shape"])

    def _entry(self, name: str) -> dict[str, Any]:
        try:
            return self.header[name]
        except KeyError as exc:
            raise ManifestError(f"{self.path}: no tensor {name!r} (has {sorted(self.names)})") from exc

    def array(self, name: str) -> np.ndarray:
        """Read-only np.memmap of a tensor (an empty ndarray for zero-size tensors)."""
        if name in self._cache:
            return self._cache[name]
        e = self._entry(name)
        dt = np.dtype(_NUMPY[e["dtype"]]).newbyteorder("<")
        shape = tuple(int(v) for v in e["shape"])
        a, b = e["data_offsets"]
        if int(np.prod(shape, dtype=np.int64)) * dt.itemsize != b - a:
            raise ManifestError(f"{self.path}: tensor {name!r} shape {shape} does not match its {b - a} bytes")
        if b == a:
            arr: np.ndarray = np.zeros(shape, dtype=dt)
        else:
            arr = np.memmap(self.path, dtype=dt, mode="r", offset=self._data_start + a, shape=shape)
        self._cache[name] = arr
        return arr
