"""Normalisation statistics: mean / std / q01 / q99 per dimension, with a std floor and a spread floor.

mean and std are exact over every sample (streamed, Chan's parallel update in float64); q01 and q99 are the 1st and
99th percentiles (numpy linear interpolation) of every sample, or of an evenly strided subset when there are more
rows than `max_rows`. Floors (a near-zero std broke one of the authors' checkpoints):
std = max(std_raw, std_floor); where q99 - q01 < spread_floor the interval is widened symmetrically about its centre
to spread_floor. The raw values and the floored dimensions are kept beside them.

Each dimension's smallest and largest sample is tracked too: a dimension whose extreme lies more than EXTREME_Z
half-spreads from the q01..q99 centre (normalised |x| > EXTREME_Z, where q01..q99 maps to [-1, 1]) is listed in
`extreme_dims` and reported by the dataset builder. Such a dimension is almost constant with rare large jumps (an
angle flipping by 2 pi at its branch cut, a glitch), and its normalised training targets would dominate the loss.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
EPS = 1e-6  # the authors' guard in (x - q01) / (q99 - q01 + 1e-6) * 2 - 1
EXTREME_Z = 20.0  # normalised units (q01..q99 -> [-1, 1]) beyond which a dimension's extreme is reported


class RunningStats:
    """Streaming per-dimension mean/variance plus a sample of rows for the percentiles."""

    def __init__(self, width: int, sample_stride: int = 1) -> None:
        self.width = int(width)
        self.n = 0
        self.mean = np.zeros(self.width)
        self.m2 = np.zeros(self.width)
        self.lo = np.full(self.width, np.inf)
        self.hi = np.full(self.width, -np.inf)
        self.stride = max(int(sample_stride), 1)
        self._offset = 0
        self._sample: list[np.ndarray] = []

    def update(self, x: np.ndarray) -> None:
        """Add rows x [N, width]."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.width)
        if x.shape[0] == 0:
            return
        nb = x.shape[0]
        mb = x.mean(axis=0)
        m2b = ((x - mb) ** 2).sum(axis=0)
        tot = self.n + nb
        delta = mb - self.mean
        self.mean = self.mean + delta * (nb / tot)
        self.m2 = self.m2 + m2b + delta**2 * (self.n * nb / tot)
        self.n = tot
        self.lo = np.minimum(self.lo, x.min(axis=0))
        self.hi = np.maximum(self.hi, x.max(axis=0))
        first = (-self._offset) % self.stride
        self._sample.append(x[first :: self.stride].astype(np.float32 if self.stride > 1 else np.float64))
        self._offset += nb

    def result(self, std_floor: float, spread_floor: float) -> KeyStats:
        if self.n == 0:
            raise ValueError("no samples")
        sample = np.concatenate(self._sample, axis=0).astype(np.float64)
        std_raw = np.sqrt(self.m2 / self.n)
        q01, q99 = np.percentile(sample, [1, 99], axis=0)
        return KeyStats.with_floors(self.mean, std_raw, q01, q99, self.n, sample.shape[0], std_floor, spread_floor,
                                    lo=self.lo, hi=self.hi)


@dataclass(frozen=True)
class KeyStats:
    """Statistics of one key (state, action, hand_pose, tactile_flow); every vector has the key's width."""

    mean: F64
    std: F64
    q01: F64
    q99: F64
    std_raw: F64
    q01_raw: F64
    q99_raw: F64
    n: int
    n_quantile_rows: int
    std_floored_dims: list[int] = field(default_factory=list)
    spread_widened_dims: list[int] = field(default_factory=list)
    extreme_dims: list[list[float]] = field(default_factory=list)  # [dim, normalised |x| of its extreme] (> EXTREME_Z)

    @classmethod
    def with_floors(
        cls,
        mean: F64,
        std_raw: F64,
        q01_raw: F64,
        q99_raw: F64,
        n: int,
        n_q: int,
        std_floor: float,
        spread_floor: float,
        lo: F64 | None = None,
        hi: F64 | None = None,
    ) -> KeyStats:
        std = np.maximum(std_raw, std_floor)
        spread = q99_raw - q01_raw
        narrow = spread < spread_floor
        centre = (q99_raw + q01_raw) / 2
        q01 = np.where(narrow, centre - spread_floor / 2, q01_raw)
        q99 = np.where(narrow, centre + spread_floor / 2, q99_raw)
        extreme: list[list[float]] = []
        if lo is not None and hi is not None:
            half = (q99 - q01 + EPS) / 2
            z = np.maximum(np.abs(np.asarray(hi) - centre), np.abs(np.asarray(lo) - centre)) / half
            extreme = [[int(i), round(float(z[i]), 1)] for i in np.flatnonzero(z > EXTREME_Z)]
        return cls(
            np.asarray(mean, float),
            std,
            q01,
            q99,
            np.asarray(std_raw, float),
            np.asarray(q01_raw, float),
            np.asarray(q99_raw, float),
            int(n),
            int(n_q),
            np.flatnonzero(std_raw < std_floor).tolist(),
            np.flatnonzero(narrow).tolist(),
            extreme,
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "q01": self.q01.tolist(),
            "q99": self.q99.tolist(),
            "std_raw": self.std_raw.tolist(),
            "q01_raw": self.q01_raw.tolist(),
            "q99_raw": self.q99_raw.tolist(),
            "n": self.n,
            "n_quantile_rows": self.n_quantile_rows,
            "std_floored_dims": self.std_floored_dims,
            "spread_widened_dims": self.spread_widened_dims,
            "extreme_dims": self.extreme_dims,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> KeyStats:
        a = {
            k: np.asarray(d[k], dtype=np.float64)
            for k in ("mean", "std", "q01", "q99", "std_raw", "q01_raw", "q99_raw")
        }
        return cls(
            **a,
            n=int(d["n"]),
            n_quantile_rows=int(d["n_quantile_rows"]),
            std_floored_dims=list(d.get("std_floored_dims", [])),
            spread_widened_dims=list(d.get("spread_widened_dims", [])),
            extreme_dims=[list(x) for x in d.get("extreme_dims", [])],
        )

    # -- normalisation (the authors' formulas) ---------------------------------------------------------
    def to_unit(self, x: np.ndarray) -> NDArray[np.float32]:
        """Quantile normalisation to about [-1, 1]: (x - q01) / (q99 - q01 + 1e-6) * 2 - 1."""
        return ((np.asarray(x, np.float64) - self.q01) / (self.q99 - self.q01 + EPS) * 2 - 1).astype(np.float32)

    def from_unit(self, x: np.ndarray) -> F64:
        """Inverse of to_unit: (a + 1) / 2 * (q99 - q01 + 1e-6) + q01."""
        return (np.asarray(x, np.float64) + 1) / 2 * (self.q99 - self.q01 + EPS) + self.q01

    def zscore(self, x: np.ndarray) -> NDArray[np.float32]:
        """(x - mean) / std (std floored)."""
        return ((np.asarray(x, np.float64) - self.mean) / self.std).astype(np.float32)


@dataclass(frozen=True)
class DatasetStats:
    """The manifest's `stats`: state [90], action [226] (relative chunks), action_step [54 * 226] (the same rows
    per chunk step, full chunks only), hand_pose [22] (both hands pooled), tactile_flow [3] (dx, dy, div pooled
    over fingers and cells)."""

    keys: dict[str, KeyStats]

    def __getitem__(self, key: str) -> KeyStats:
        return self.keys[key]

    @property
    def state(self) -> KeyStats:
        return self.keys["state"]

    @property
    def action(self) -> KeyStats:
        return self.keys["action"]

    @property
    def hand_pose(self) -> KeyStats:
        return self.keys["hand_pose"]

    def norm_arrays(self, per_step: bool = False) -> dict[str, F64]:
        """q01/q99 arrays under the names `dextacwam_ros.model.NormStats.from_arrays` takes; with per_step, also
        the per-chunk-step table (`action_step`, flattened [H * A] in the manifest) as chunk_q01/q99 [H, A]."""
        out = {
            "state_q01": self.state.q01,
            "state_q99": self.state.q99,
            "action_q01": self.action.q01,
            "action_q99": self.action.q99,
        }
        if per_step:
            if "action_step" not in self.keys:
                raise KeyError("action_step: this dataset has no per-step action stats (rebuild it)")
            a = self.action.q01.size
            out["chunk_q01"] = self.keys["action_step"].q01.reshape(-1, a)
            out["chunk_q99"] = self.keys["action_step"].q99.reshape(-1, a)
        return out

    def to_json(self) -> dict[str, Any]:
        return {k: v.to_json() for k, v in self.keys.items()}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> DatasetStats:
        return cls({k: KeyStats.from_json(v) for k, v in d.items() if isinstance(v, dict) and "mean" in v})
