"""sensor_msgs/JointState <-> vectors ordered by a joint-name list."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from msg_adapters._factory import as_float_array, get_factory
from msg_adapters.errors import JointStateError, where
from msg_adapters.stamps import make_header


def joint_state_to_vector(msg: Any, names: Sequence[str], field: str = "position", source: str = "") -> np.ndarray:
    """JointState -> float64 [len(names)] of `field` (position/velocity/effort) in the order of `names`."""
    w = where(source, msg)
    msg_names = [str(n) for n in msg.name]
    values = as_float_array(getattr(msg, field))
    if values.size != len(msg_names):
        raise JointStateError(f"{w}: {len(msg_names)} names but {values.size} {field} values")
    dup = sorted(n for n, c in Counter(msg_names).items() if c > 1)
    if dup:
        raise JointStateError(f"{w}: duplicated joint names {dup}")
    index = {n: i for i, n in enumerate(msg_names)}
    missing = [n for n in names if n not in index]
    if missing:
        raise JointStateError(f"{w}: missing {len(missing)} joints: {missing}")
    out = values[[index[n] for n in names]]
    bad = [n for n, v in zip(names, out, strict=True) if not np.isfinite(v)]
    if bad:
        raise JointStateError(f"{w}: non-finite {field} for joints {bad}")
    # the other arrays are empty or one value per name (sensor_msgs/JointState); a message whose other
    # arrays are inconsistent or non-finite for the requested joints comes from a faulty driver: refused whole
    for other in ("position", "velocity", "effort"):
        vals = as_float_array(getattr(msg, other)) if other != field else values
        if other == field or vals.size == 0:
            continue
        if vals.size != len(msg_names):
            raise JointStateError(f"{w}: {len(msg_names)} names but {vals.size} {other} values")
        bad = [n for n in names if not np.isfinite(vals[index[n]])]
        if bad:
            raise JointStateError(f"{w}: non-finite {other} for joints {bad}")
    return out


def vector_to_joint_state(
    names: Sequence[str],
    q: np.ndarray,
    stamp_ns: int,
    velocity: np.ndarray | None = None,
    effort: np.ndarray | None = None,
    frame_id: str = "",
    types: Any = None,
) -> Any:
    """Vector(s) ordered like `names` -> JointState (empty velocity/effort when not given)."""
    f = get_factory(types)
    n = len(names)
    if len(set(names)) != n:
        raise JointStateError(f"vector_to_joint_state: duplicated names {sorted(k for k, c in Counter(names).items() if c > 1)}")
    arrays = {}
    for key, v in (("position", q), ("velocity", velocity), ("effort", effort)):
        a = np.zeros(0) if v is None else np.asarray(v, dtype=np.float64).reshape(-1)
        if v is not None and a.size != n:
            raise JointStateError(f"vector_to_joint_state: {key} has {a.size} values for {n} names")
        arrays[key] = f.f64_seq(a)
    return f.new(
        "sensor_msgs/msg/JointState",
        header=make_header(stamp_ns, frame_id, f),
        name=[str(x) for x in names],
        **arrays,
    )
