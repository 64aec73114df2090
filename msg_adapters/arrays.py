"""std_msgs/Float32MultiArray <-> numpy with a labelled, row-major layout."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from msg_adapters._factory import as_float_array, get_factory
from msg_adapters.errors import ArrayFormatError


def float_array_to_msg(arr: np.ndarray, labels: Sequence[str], types: Any = None) -> Any:
    """float array of any shape -> Float32MultiArray with one labelled dim per axis (row-major strides)."""
    a = np.asarray(arr, dtype=np.float32)
    if len(labels) != a.ndim:
        raise ArrayFormatError(f"float_array_to_msg: {len(labels)} labels for an array of shape {a.shape}")
    f = get_factory(types)
    strides = [int(np.prod(a.shape[i:])) for i in range(a.ndim)]
    dims = [
        f.new("std_msgs/msg/MultiArrayDimension", label=str(lbl), size=int(n), stride=int(s))
        for lbl, n, s in zip(labels, a.shape, strides, strict=True)
    ]
    layout = f.new("std_msgs/msg/MultiArrayLayout", dim=dims, data_offset=0)
    return f.new("std_msgs/msg/Float32MultiArray", layout=layout, data=f.f32_seq(a.reshape(-1)))


def float_array_labels(msg: Any) -> list[str]:
    """Dimension labels of a MultiArray, outermost first."""
    return [str(d.label) for d in msg.layout.dim]


def msg_to_float_array(msg: Any, source: str = "") -> np.ndarray:
    """Float32MultiArray -> float32 array shaped by its layout (validated against the data length)."""
    label = repr(source) if source else "Float32MultiArray"
    data = as_float_array(msg.data, np.float32)
    dims = list(msg.layout.dim)
    offset = int(msg.layout.data_offset)
    if not dims:
        return data[offset:]
    shape = [int(d.size) for d in dims]
    for i, d in enumerate(dims):
        want = int(np.prod(shape[i:]))
        if int(d.stride) != want:
            raise ArrayFormatError(
                f"{label}: dim {i} ({d.label!r}) stride {d.stride}, expected {want} for a dense row-major layout"
            )
    need = offset + int(np.prod(shape))
    if data.size < need:
        raise ArrayFormatError(f"{label}: layout {shape} (+offset {offset}) needs {need} values, data has {data.size}")
    return data[offset:need].reshape(shape)
