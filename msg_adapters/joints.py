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
    bad = [n for n, v in zip(names, out) if not np.isfinite(v)]
    if bad:
        raise JointStateError(f"{w}: non-finite {field} for joints {bad}")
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
