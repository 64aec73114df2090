"""NormStats: 1st/99th percentiles for state and action (de)normalisation to [-1, 1].

Per dimension, as the authors' stats. Optionally also per chunk step (`chunk_q01/q99` [H, A]): a relative
chunk's step k is then normalised with the percentiles of step k, so step 0 (one tick from the anchor) keeps
its few-mm range instead of sharing the range of step 53 (docs/architecture.md, "Per-step action stats").
The state token is always normalised per dimension (`normalize_action`); chunks go through `normalize_chunk`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from safetensors.numpy import load_file, save_file

from dextacwam_ros.model.errors import NormStatsError

EPS = 1e-6  # authors' denominator guard: (x - q01) / (q99 - q01 + 1e-6)
KEYS = ("state_q01", "state_q99", "action_q01", "action_q99")
CHUNK_KEYS = ("chunk_q01", "chunk_q99")  # optional, [H, A]


def _vec(name: str, value: Any) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 1 or a.size == 0:
        raise NormStatsError(f"{name}: shape {list(a.shape)}; expected a non-empty 1-D vector")
    if not np.isfinite(a).all():
        raise NormStatsError(f"{name}: {int((~np.isfinite(a)).sum())} non-finite value(s)")
    return a


def _table(name: str, value: Any, width: int) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] != width:
        raise NormStatsError(f"{name}: shape {list(a.shape)}; expected [chunk steps, {width}]")
    if not np.isfinite(a).all():
        raise NormStatsError(f"{name}: {int((~np.isfinite(a)).sum())} non-finite value(s)")
    return a


@dataclass(frozen=True)
class NormStats:
    """q01/q99 per dimension (and optionally per chunk step); x -> (x - q01)/(q99 - q01 + eps)*2 - 1 and back."""

    state_q01: np.ndarray
    state_q99: np.ndarray
    action_q01: np.ndarray
    action_q99: np.ndarray
    chunk_q01: np.ndarray | None = None
    chunk_q99: np.ndarray | None = None

    def __post_init__(self) -> None:
        for k in KEYS:
            object.__setattr__(self, k, _vec(k, getattr(self, k)))
        if (self.chunk_q01 is None) != (self.chunk_q99 is None):
            raise NormStatsError("chunk stats: give both chunk_q01 and chunk_q99, or neither")
        if self.chunk_q01 is not None:
            for k in CHUNK_KEYS:
                object.__setattr__(self, k, _table(k, getattr(self, k), self.action_q01.size))
            if self.chunk_q01.shape != self.chunk_q99.shape:
                raise NormStatsError(f"chunk stats: q01 {list(self.chunk_q01.shape)} vs q99 {list(self.chunk_q99.shape)}")
            bad = np.argwhere(self.chunk_q99 < self.chunk_q01)
            if bad.size:
                raise NormStatsError(f"chunk: q99 < q01 at [step, dim] {bad[:10].tolist()}")
        for part in ("state", "action"):
            lo, hi = getattr(self, f"{part}_q01"), getattr(self, f"{part}_q99")
            if lo.shape != hi.shape:
                raise NormStatsError(f"{part}: q01 has {lo.size} dims, q99 has {hi.size}")
            bad = np.nonzero(hi < lo)[0]
            if bad.size:
                raise NormStatsError(f"{part}: q99 < q01 at dims {bad[:10].tolist()}")

    @property
    def state_dim(self) -> int:
        return int(self.state_q01.size)

    @property
    def action_dim(self) -> int:
        return int(self.action_q01.size)

    @property
    def per_step(self) -> bool:
        """True when chunks are normalised with per-step stats."""
        return self.chunk_q01 is not None

    @classmethod
    def identity(cls, state_dim: int, action_dim: int) -> NormStats:
        """Stats with q01 = -1, q99 = 1: (de)normalisation is the identity up to the 1e-6 guard."""
        return cls(-np.ones(state_dim), np.ones(state_dim), -np.ones(action_dim), np.ones(action_dim))

    @classmethod
    def from_data(cls, states: np.ndarray, actions: np.ndarray) -> NormStats:
        """Percentile stats from [N, state_dim] states and [N, action_dim] actions."""
        s, a = np.asarray(states, np.float64), np.asarray(actions, np.float64)
        return cls(np.percentile(s, 1, 0), np.percentile(s, 99, 0), np.percentile(a, 1, 0), np.percentile(a, 99, 0))

    def _check(self, name: str, x: np.ndarray, dim: int) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1:] != (dim,):
            raise NormStatsError(f"{name}: last axis {list(x.shape)}; expected width {dim}")
        return x

    def normalize_state(self, state: np.ndarray) -> np.ndarray:
        s = self._check("state", state, self.state_dim)
        return ((s - self.state_q01) / (self.state_q99 - self.state_q01 + EPS) * 2 - 1).astype(np.float32)

    def denormalize_state(self, state_n: np.ndarray) -> np.ndarray:
        s = self._check("state", state_n, self.state_dim)
        return (s + 1) / 2 * (self.state_q99 - self.state_q01 + EPS) + self.state_q01

    def normalize_action(self, action: np.ndarray) -> np.ndarray:
        a = self._check("action", action, self.action_dim)
        return ((a - self.action_q01) / (self.action_q99 - self.action_q01 + EPS) * 2 - 1).astype(np.float32)

    def denormalize_action(self, action_n: np.ndarray) -> np.ndarray:
        a = self._check("action", action_n, self.action_dim)
        return (a + 1) / 2 * (self.action_q99 - self.action_q01 + EPS) + self.action_q01

    def _chunk_stats(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.chunk_q01 is None or self.chunk_q99 is None:
            return self.action_q01, self.action_q99
        h = self.chunk_q01.shape[0]
        if x.ndim < 2 or x.shape[-2] != h:
            raise NormStatsError(f"chunk: shape {list(x.shape)}; per-step stats need [..., {h}, {self.action_dim}]")
        return self.chunk_q01, self.chunk_q99

    def normalize_chunk(self, chunk: np.ndarray) -> np.ndarray:
        """A relative action chunk [..., H, A] to [-1, 1]: per step when the stats have chunk_q01/q99."""
        a = self._check("chunk", chunk, self.action_dim)
        lo, hi = self._chunk_stats(a)
        return ((a - lo) / (hi - lo + EPS) * 2 - 1).astype(np.float32)

    def denormalize_chunk(self, chunk_n: np.ndarray) -> np.ndarray:
        """Inverse of normalize_chunk."""
        a = self._check("chunk", chunk_n, self.action_dim)
        lo, hi = self._chunk_stats(a)
        return (a + 1) / 2 * (hi - lo + EPS) + lo

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        keys = KEYS + (CHUNK_KEYS if self.per_step else ())
        return {prefix + k: np.ascontiguousarray(getattr(self, k)) for k in keys}

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any], prefix: str = "") -> NormStats:
        missing = [prefix + k for k in KEYS if prefix + k not in arrays]
        if missing:
            raise NormStatsError(f"norm stats: missing {missing}")
        chunk = [np.asarray(arrays[prefix + k], dtype=np.float64) if prefix + k in arrays else None for k in CHUNK_KEYS]
        return cls(*(np.asarray(arrays[prefix + k], dtype=np.float64) for k in KEYS), *chunk)

    def save(self, path: str | Path) -> None:
        save_file(self.to_arrays(), str(path))

    @classmethod
    def load(cls, path: str | Path) -> NormStats:
        from dextacwam_ros.model.checkpoint_meta import refuse_non_safetensors

        refuse_non_safetensors(Path(path))
        return cls.from_arrays(load_file(str(path)))
