"""Message construction for two back-ends: rclpy message classes and rosbags typestore dataclasses."""

from __future__ import annotations

import array
import functools
import importlib
from typing import Any, Protocol

import numpy as np


class MsgFactory(Protocol):
    """Builds messages by ROS type name (e.g. 'sensor_msgs/msg/Image') for one back-end."""

    def new(self, msgtype: str, cls: Any = None, **fields: Any) -> Any: ...

    def u8_seq(self, data: bytes | np.ndarray) -> Any: ...

    def f64_seq(self, values: np.ndarray) -> Any: ...

    def f32_seq(self, values: np.ndarray) -> Any: ...

    def byte(self, value: int) -> Any: ...


class RclpyFactory:
    """Builds rclpy message objects (the generated Python classes of the message packages)."""

    @staticmethod
    @functools.cache
    def msg_class(msgtype: str) -> Any:
        pkg, _, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.msg"), name)

    def new(self, msgtype: str, cls: Any = None, **fields: Any) -> Any:
        return (cls or self.msg_class(msgtype))(**fields)

    def u8_seq(self, data: bytes | np.ndarray) -> Any:
        buf = data if isinstance(data, bytes) else np.ascontiguousarray(data, dtype=np.uint8).tobytes()
        out = array.array("B")
        out.frombytes(buf)
        return out

    def f64_seq(self, values: np.ndarray) -> Any:
        out = array.array("d")
        out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
        return out

    def f32_seq(self, values: np.ndarray) -> Any:
        out = array.array("f")
        out.frombytes(np.ascontiguousarray(values, dtype=np.float32).tobytes())
        return out

    def byte(self, value: int) -> Any:
        return bytes([int(value)])


class TypestoreFactory:
    """Builds rosbags dataclasses from a typestore (default: ROS 2 Kilted)."""

    def __init__(self, typestore: Any) -> None:
        self.typestore = typestore

    def new(self, msgtype: str, cls: Any = None, **fields: Any) -> Any:
        return (cls or self.typestore.types[msgtype])(**fields)

    def u8_seq(self, data: bytes | np.ndarray) -> Any:
        if isinstance(data, bytes):
            return np.frombuffer(data, dtype=np.uint8).copy()
        return np.array(data, dtype=np.uint8).reshape(-1)

    def f64_seq(self, values: np.ndarray) -> Any:
        return np.array(values, dtype=np.float64).reshape(-1)

    def f32_seq(self, values: np.ndarray) -> Any:
        return np.array(values, dtype=np.float32).reshape(-1)

    def byte(self, value: int) -> Any:
        return int(value)


@functools.lru_cache(maxsize=1)
def default_typestore() -> Any:
    """The rosbags ROS 2 Kilted typestore (used for rosbags dataclasses and bag serialization)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_KILTED)


_RCLPY = RclpyFactory()


def get_factory(types: Any = None, msg_cls: Any = None) -> MsgFactory:
    """Resolve `types` (None -> rclpy, a rosbags Typestore, or a MsgFactory) / a message class."""
    if types is None and msg_cls is not None and hasattr(msg_cls, "__msgtype__"):
        return TypestoreFactory(default_typestore())  # a rosbags dataclass was given
    if types is None:
        return _RCLPY
    if hasattr(types, "new") and hasattr(types, "u8_seq"):
        return types
    if hasattr(types, "types") and hasattr(types, "serialize_cdr"):
        return TypestoreFactory(types)
    raise TypeError(f"types must be None, a rosbags Typestore or a MsgFactory, got {type(types).__name__}")


def as_buffer(data: Any) -> np.ndarray:
    """A uint8 view of a message's byte sequence (bytes, array.array, numpy or list)."""
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8) if data.dtype == np.uint8 else data.astype(np.uint8).reshape(-1)
    if isinstance(data, (bytes, bytearray, memoryview, array.array)):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8).reshape(-1)


def as_float_array(values: Any, dtype: Any = np.float64) -> np.ndarray:
    """A numpy copy of a float sequence field (array.array, numpy or list)."""
    if isinstance(values, np.ndarray):
        return values.astype(dtype, copy=True).reshape(-1)
    return np.asarray(list(values) if not isinstance(values, array.array) else values, dtype=dtype).reshape(-1)
