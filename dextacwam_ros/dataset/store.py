"""DatasetStore / EpisodeView: open a built dataset and read it through memory maps.

    store = DatasetStore("data/handover")            # checks schema version and layout hash
    ep = store.episode("ep_00000")                     # or store.episode(0)
    for ep_index, t in store.window_index("train"):   # every (episode, anchor) training window
        w = store.episode(ep_index).window(t)          # frame indices, chunk (raw + normalised), state, ...

Every array is a read-only np.memmap view of the episode's safetensors shard; nothing is loaded until indexed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from dextacwam_ros.dataset.chunks import (
    CHUNK_SOURCES,
    ActionChunk,
    action_chunk,
    future_indices,
    memory_indices,
    window_anchors,
)
from dextacwam_ros.dataset.config import WindowSpec
from dextacwam_ros.dataset.errors import ManifestError
from dextacwam_ros.dataset.manifest import read_manifest
from dextacwam_ros.dataset.shards import ShardReader
from dextacwam_ros.dataset.stats import DatasetStats
from dextacwam_ros.layout import Layout, load_layout

if TYPE_CHECKING:
    from dextacwam_ros.model.norm_stats import NormStats

I64 = NDArray[np.int64]


@dataclass(frozen=True)
class Window:
    """Everything one training sample needs, for an (episode, anchor t) pair; frame data stay lazy (indices).

    memory: [n_memory] frame indices (oldest first, last = t); future: [9] frame indices (clamped) + future_mask;
    chunk: raw 54 x 226 relative action rows with mask; actions_norm: the rows quantile-normalised with the
    dataset's action stats (to about [-1, 1]; per chunk step when its action_norm is per_step); state [90] raw
    and state_norm; hand_pose [n_hands, 22] raw and hand_pose_z (z-scored with the pooled hand-pose stats).
    """

    episode: str
    anchor: int
    memory: I64
    future: I64
    future_mask: NDArray[np.bool_]
    chunk: ActionChunk
    actions_norm: NDArray[np.float32]
    state_norm: NDArray[np.float32]
    hand_pose: NDArray[np.float64]
    hand_pose_z: NDArray[np.float32]


class EpisodeView:
    """One episode: its manifest entry and lazy arrays."""

    def __init__(self, store: DatasetStore, index: int, entry: dict[str, Any]) -> None:
        self.store = store
        self.index = index
        self.entry = entry
        self.id: str = entry["id"]
        self.n_frames: int = int(entry["n_frames"])
        self.split: str = entry.get("split", "")
        self._reader: ShardReader | None = None

    @property
    def reader(self) -> ShardReader:
        if self._reader is None:
            rd = ShardReader(self.store.root / self.entry["shard"])
            n = rd.shape("stamp_ns")[0] if "stamp_ns" in rd.names else -1
            if (
                n != self.n_frames
                or rd.metadata.get("layout_hash", self.store.manifest["layout_hash"])
                != self.store.manifest["layout_hash"]
            ):
                raise ManifestError(
                    f"{rd.path}: shard does not match its manifest entry ({n} frames, manifest "
                    f"{self.n_frames}; layout {rd.metadata.get('layout_hash', '?')[:16]})"
                )
            self._reader = rd
        return self._reader

    @property
    def names(self) -> list[str]:
        return self.reader.names

    def array(self, name: str) -> np.ndarray:
        """Read-only memmap of a shard tensor (see the manifest's `arrays` for shapes and units)."""
        return self.reader.array(name)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.array(name)

    # -- frames ---------------------------------------------------------------------------------------
    # The accessors below return writable copies (ready for torch.from_numpy); `array()` is the zero-copy view.
    def camera(self, view: str, frames: Any) -> NDArray[np.uint8]:
        """uint8 [..., H, W, 3] RGB frames of a camera at the given frame index/indices."""
        return np.array(self.array(f"camera.{view}")[frames])

    def tactile(self, frames: Any) -> NDArray[np.uint8]:
        """uint8 [..., 10, H, W] fingertip images (global finger order) at the given frames."""
        return np.array(self.array("tactile")[frames])

    def flow(self, frames: Any) -> NDArray[np.float32]:
        """float32 [..., 10, 3, 24, 32] flow targets (dx, dy in native px; div in native px per cell)."""
        return np.array(self.array("tactile_flow")[frames])

    def state(self, t: Any) -> NDArray[np.float64]:
        """[..., 90] raw state at frame(s) t."""
        return np.array(self.array("state")[t], dtype=np.float64)

    def hand_pose(self, t: Any) -> NDArray[np.float64]:
        """[..., n_hands, 22] hand joint angles (rad) at frame(s) t, the compressor's pose input."""
        lay = self.store.layout
        s = self.state(t)
        return np.stack([s[..., lay.state.slice(f"{h}_hand_joints")] for h in lay.hands], axis=-2)

    # -- windows --------------------------------------------------------------------------------------
    def anchors(self, allow_padding: bool = False) -> I64:
        """Anchor frames of this episode's training windows."""
        return window_anchors(self.n_frames, self.store.window, allow_padding)

    def memory_indices(
        self, t: int, n_memory: int | None = None, mode: str = "uniform", rng: np.random.Generator | None = None
    ) -> I64:
        return memory_indices(t, self.store.window, n_memory, mode, rng)

    def future_indices(self, t: int) -> tuple[I64, NDArray[np.bool_]]:
        return future_indices(t, self.store.window, self.n_frames)

    def action_chunk(self, t: int) -> ActionChunk:
        """Raw [54, 226] chunk anchored at t (rel9 relative to the measured EE pose at t), mask, state[t]."""
        if not 0 <= int(t) < self.n_frames:
            raise IndexError(f"{self.id}: anchor {t} outside [0, {self.n_frames - 1}]")
        return action_chunk({k: self.array(k) for k in CHUNK_SOURCES}, int(t), self.store.layout)

    def window(
        self, t: int, n_memory: int | None = None, mode: str = "uniform", rng: np.random.Generator | None = None
    ) -> Window:
        """Frame indices, chunk (raw and normalised), state and hand pose of the window anchored at t."""
        st = self.store.stats
        ch = self.action_chunk(t)
        fut, fmask = self.future_indices(t)
        hp = self.hand_pose(int(t))
        return Window(
            self.id,
            int(t),
            self.memory_indices(t, n_memory, mode, rng),
            fut,
            fmask,
            ch,
            self.store.norm_stats.normalize_chunk(ch.actions),
            st.state.to_unit(ch.state),
            hp,
            st.hand_pose.zscore(hp),
        )


class DatasetStore:
    """A built dataset: manifest (checked), stats, split, episodes, window index."""

    def __init__(self, root: str | Path, layout: Layout | None = None, check_layout: bool = True) -> None:
        self.root = Path(root)
        self.layout = layout or load_layout()
        self.manifest = read_manifest(self.root, self.layout, check_layout)
        self.window_spec = WindowSpec.from_dict(self.manifest["window"])
        self.stats = DatasetStats.from_json(self.manifest["stats"])
        self._episodes = [EpisodeView(self, i, e) for i, e in enumerate(self.manifest["episodes"])]
        self._by_id = {e.id: e for e in self._episodes}
        self._norm_stats: tuple[str, NormStats] | None = None

    @property
    def window(self) -> WindowSpec:
        return self.window_spec

    @property
    def action_norm(self) -> str:
        """"per_dim" or "per_step": how action chunks are normalised (BuildParams.action_norm)."""
        return str(self.manifest.get("params", {}).get("action_norm", "per_dim"))

    def norm_arrays(self) -> dict[str, Any]:
        """The q01/q99 arrays of `dextacwam_ros.model.NormStats.from_arrays`, per step when action_norm says so."""
        return self.stats.norm_arrays(per_step=self.action_norm == "per_step")

    @property
    def norm_stats(self) -> NormStats:
        """NormStats of `norm_arrays()` (kept while action_norm stays): what Window.actions_norm is made with."""
        if self._norm_stats is None or self._norm_stats[0] != self.action_norm:
            from dextacwam_ros.model.norm_stats import NormStats  # imports torch (the model package): on first use

            self._norm_stats = (self.action_norm, NormStats.from_arrays(self.norm_arrays()))
        return self._norm_stats[1]

    @property
    def split(self) -> dict[str, Any]:
        return self.manifest["split"]

    @property
    def episodes(self) -> list[EpisodeView]:
        return list(self._episodes)

    def __len__(self) -> int:
        return len(self._episodes)

    def episode(self, key: int | str) -> EpisodeView:
        if isinstance(key, str):
            try:
                return self._by_id[key]
            except KeyError as exc:
                raise KeyError(f"{self.root}: no episode {key!r} (have {sorted(self._by_id)[:8]}...)") from exc
        return self._episodes[int(key)]

    def episodes_of(self, split: str) -> list[EpisodeView]:
        """Episodes of 'train' or 'val' (or 'all')."""
        if split == "all":
            return self.episodes
        if split not in ("train", "val"):
            raise ValueError(f"split must be 'train', 'val' or 'all', got {split!r}")
        ids = set(self.split[split])
        return [e for e in self._episodes if e.id in ids]

    def window_index(self, split: str = "train", allow_padding: bool = False) -> I64:
        """[M, 2] int64 rows (episode index, anchor frame) of every training window of a split."""
        rows = [
            np.stack([np.full(a.size, e.index), a], axis=1)
            for e in self.episodes_of(split)
            for a in [e.anchors(allow_padding)]
        ]
        return np.concatenate(rows).astype(np.int64) if rows else np.zeros((0, 2), dtype=np.int64)
