"""Normalisation statistics from a per-block YAML table (params/norm_stats_default.yaml).

The arrays feed `dextacwam_ros.model.NormStats`, which does the (de)normalisation maths.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from dextacwam_ros.layout import Layout, VectorLayout

Array = NDArray[np.float64]


class NormTableError(ValueError):
    """A statistics table is missing a block or has the wrong width."""


@dataclass(frozen=True)
class NormArrays:
    state_q01: Array
    state_q99: Array
    action_q01: Array
    action_q99: Array
    hand_pose_mean: float
    hand_pose_std: float


def _fill(spec: dict[str, Any], vec: VectorLayout, what: str, state: tuple[Array, Array] | None) -> tuple[Array, Array]:
    q01 = np.zeros(vec.width)
    q99 = np.zeros(vec.width)
    for name, width in vec.blocks:
        s = vec.slice(name)
        entry = spec.get(name)
        if entry == "same_as_state" and state is not None:
            q01[s], q99[s] = state
            continue
        if not isinstance(entry, dict) or "q01" not in entry or "q99" not in entry:
            raise NormTableError(f"{what}.{name}: needs q01 and q99")
        for key, arr in (("q01", q01), ("q99", q99)):
            v = np.asarray(entry[key], dtype=np.float64)
            if v.ndim == 0:
                v = np.full(width, float(v))
            if v.shape != (width,):
                raise NormTableError(f"{what}.{name}.{key}: expected {width} values, got {v.size}")
            arr[s] = v
    if np.any(q99 < q01) or not (np.all(np.isfinite(q01)) and np.all(np.isfinite(q99))):
        raise NormTableError(f"{what}: q99 must be >= q01 and finite in every dimension")
    return q01, q99


def load_norm_table(path: str | Path, layout: Layout) -> NormArrays:
    with open(path, encoding="utf-8") as fh:
        d = yaml.safe_load(fh)
    sq01, sq99 = _fill(d["state"], layout.state, "state", None)
    aq01, aq99 = _fill(d["action"], layout.action, "action", (sq01, sq99))
    hp = d.get("hand_pose", {"mean": 0.0, "std": 1.0})
    if float(hp["std"]) <= 0:
        raise NormTableError("hand_pose.std must be > 0")
    return NormArrays(sq01, sq99, aq01, aq99, float(hp["mean"]), float(hp["std"]))


def hand_pose_scale(layout: Layout | None = None) -> tuple[float, float]:
    """The compressor's scalar hand-pose z-score (mean, std) from params/norm_stats_default.yaml.

    The compressor node, the training windows and the evaluation all read it here, so they agree.
    """
    from dextacwam_ros.layout import load_layout, params_dir

    t = load_norm_table(params_dir() / "norm_stats_default.yaml", layout or load_layout())
    return float(t.hand_pose_mean), float(t.hand_pose_std)
