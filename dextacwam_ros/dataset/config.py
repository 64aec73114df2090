"""Builder parameters and the training-window geometry (memory frames, video chunk, action chunk)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from dextacwam_ros.dataset.errors import BuildConfigError
from dextacwam_ros.layout import Layout


@dataclass(frozen=True)
class WindowSpec:
    """One training window around an anchor (observation) frame t, all in frames of the 30 Hz clock.

    - action rows: frames t + k, k = 0 .. chunk_len - 1 (step k is meant for t0 + k / rate, as the executor plays it);
    - future video frames: t + video_stride * i, i = 1 .. video_chunk_frames (video_stride = chunk_len //
      video_chunk_frames = 6): t + 6, ..., t + 54, spread evenly over the chunk's 1.8 s (Genie Envisioner's rule:
      every stride-th frame after the last memory frame);
    - memory frames: `memory_frames` picks, the last one is t itself (the frame just before the predicted video
      frames), the others are sparse picks from the `memory_span` frames before t (default (memory_frames - 1) *
      chunk_len: with uniform picking that is t - 162, t - 108, t - 54, t, the frames the deployment memory window,
      core.memory.MemoryWindow, picks). Picks before frame 0 are clamped to 0 (the deployment repeats its first
      frame).
    """

    memory_frames: int = 4
    video_chunk_frames: int = 9
    chunk_len: int = 54
    memory_span: int | None = None

    def __post_init__(self) -> None:
        if self.memory_frames < 1 or self.video_chunk_frames < 1 or self.chunk_len < 1:
            raise BuildConfigError(f"window: memory_frames, video_chunk_frames and chunk_len must be >= 1, got {self}")
        if self.chunk_len % self.video_chunk_frames:
            raise BuildConfigError(
                f"window: chunk_len {self.chunk_len} must be a multiple of video_chunk_frames {self.video_chunk_frames}"
            )
        if self.memory_span is not None and self.memory_span < self.memory_frames - 1:
            raise BuildConfigError(f"window: memory_span {self.memory_span} < memory_frames - 1")

    @property
    def video_stride(self) -> int:
        """Frames between two future video frames (54 // 9 = 6)."""
        return self.chunk_len // self.video_chunk_frames

    @property
    def span(self) -> int:
        """Frames before the anchor that memory picks come from."""
        return (self.memory_frames - 1) * self.chunk_len if self.memory_span is None else int(self.memory_span)

    @property
    def future_offsets(self) -> tuple[int, ...]:
        """Offsets of the future video frames from the anchor: (6, 12, ..., 54)."""
        return tuple(self.video_stride * i for i in range(1, self.video_chunk_frames + 1))

    @property
    def min_frames(self) -> int:
        """Shortest episode holding one full window: anchor 0 plus the last future frame (55 frames by default)."""
        return max(self.future_offsets[-1], self.chunk_len - 1) + 1

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.update(
            video_stride=self.video_stride,
            span=self.span,
            future_offsets=list(self.future_offsets),
            min_frames=self.min_frames,
        )
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> WindowSpec:
        return cls(
            int(d["memory_frames"]),
            int(d["video_chunk_frames"]),
            int(d["chunk_len"]),
            None if d.get("memory_span") is None else int(d["memory_span"]),
        )

    @classmethod
    def from_layout(cls, layout: Layout, **kw: Any) -> WindowSpec:
        return cls(chunk_len=layout.chunk_len, **kw)


@dataclass(frozen=True)
class BuildParams:
    """Everything that decides the dataset's content (recorded in the manifest under `params`).

    cameras: camera views to store (default: the layout's `cameras`); image_hw: model image size (default: layout
    `image`, 192x256). max_skew_ms: largest |header stamp - frame tick| for a message to count for that tick (below
    half a period, so one message never serves two ticks). max_gap_frames: longest run of frames a stream may miss
    (filled by holding its previous message, counted as dropped); a longer run refuses the episode, or splits it at
    the gap with split_on_gap. std_floor: smallest std written to the stats (z-scoring a near-constant dimension
    would otherwise blow it up); spread_floor: smallest q99 - q01 (the interval is widened symmetrically).
    Reference-frame rule for the flow: the first ref_frames frames whose fingertip force |f| <= ref_force_n, per
    finger, median-combined; fingers never that free use their ref_frames lowest-force frames.
    action_norm: how training normalises action chunks: "per_dim" (the authors': one q01/q99 per dimension) or
    "per_step" (one per chunk step and dimension; docs/architecture.md, "Per-step action stats"). Both tables
    are always in the stats; this picks the one the checkpoints embed.
    """

    cameras: tuple[str, ...] | None = None
    image_hw: tuple[int, int] | None = None
    max_skew_ms: float = 15.0
    max_gap_frames: int = 3
    split_on_gap: bool = False
    std_floor: float = 1e-3
    spread_floor: float = 1e-3
    flow: bool = True
    flow_method: str = "dis"
    flow_grid_hw: tuple[int, int] = (24, 32)
    flow_zero_diff: int = 1
    ref_force_n: float = 0.05
    ref_frames: int = 5
    val_fraction: float = 0.1
    seed: int = 0
    val_bags: tuple[str, ...] | None = None
    eval_only: bool = False  # every bag in the validation split (a held-out evaluation set)
    stats_max_rows: int = 300_000
    action_norm: str = "per_dim"
    window: WindowSpec = field(default_factory=WindowSpec)

    def resolved(self, layout: Layout) -> BuildParams:
        """Fill the layout defaults (cameras, image size, chunk length) and check every value."""
        p = replace(
            self,
            cameras=tuple(self.cameras) if self.cameras is not None else tuple(layout.cameras),
            image_hw=tuple(int(v) for v in (self.image_hw or layout.image_hw)),  # type: ignore[arg-type]
            flow_grid_hw=tuple(int(v) for v in self.flow_grid_hw),  # type: ignore[arg-type]
            val_bags=tuple(self.val_bags) if self.val_bags is not None else None,
        )
        unknown = [c for c in p.cameras or () if c not in layout.cameras]
        if unknown:
            raise BuildConfigError(f"cameras {unknown} are not in the layout's cameras {list(layout.cameras)}")
        if p.window.chunk_len != layout.chunk_len:
            raise BuildConfigError(f"window.chunk_len {p.window.chunk_len} != layout chunk_len {layout.chunk_len}")
        period_ms = 1e3 / layout.rate_hz
        if not 0 < p.max_skew_ms < period_ms / 2:
            raise BuildConfigError(
                f"max_skew_ms must be in (0, {period_ms / 2:.2f}) (half a frame period), got {p.max_skew_ms}"
            )
        checks = {
            "max_gap_frames": p.max_gap_frames >= 0,
            "std_floor": p.std_floor > 0,
            "spread_floor": p.spread_floor >= 0,
            "flow_method": p.flow_method in ("dis", "farneback"),
            "action_norm": p.action_norm in ("per_dim", "per_step"),
            "ref_frames": p.ref_frames >= 1,
            "ref_force_n": p.ref_force_n >= 0,
            "val_fraction": 0 <= p.val_fraction < 1,
            "stats_max_rows": p.stats_max_rows >= 1000,
            "flow_zero_diff": p.flow_zero_diff >= 0,
            "image_hw": min(p.image_hw or (0,)) >= 8,
            "flow_grid_hw": min(p.flow_grid_hw) >= 2,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise BuildConfigError(
                f"invalid builder parameters {bad}: {', '.join(f'{k}={getattr(p, k)!r}' for k in bad)}"
            )
        return p

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["window"] = self.window.as_dict()
        for k, v in list(d.items()):
            if isinstance(v, tuple):
                d[k] = list(v)
        return d
