"""dextacwam-make-bag / make_bag: write a synthetic visuo-tactile episode as a rosbag2 MCAP bag."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from dextacwam_ros.bagio import BagError
from dextacwam_ros.recorder.episode import make_episode_bag
from dextacwam_ros.recorder.scenario import TASKS


def parse_hw(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected HxW such as 240x320, got {text!r}") from exc
    if h < 16 or w < 16:
        raise argparse.ArgumentTypeError(f"camera size {h}x{w} is too small (>= 16x16)")
    return h, w


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dextacwam-make-bag", description=__doc__)
    p.add_argument("out", help="output bag directory (rosbag2: metadata.yaml + .mcap)")
    p.add_argument("--task", choices=TASKS, default="handover",
                   help="handover (default), handover_touch (the receiver closes once it feels the cube) or wipe")
    p.add_argument("--duration", type=float, default=10.0, help="episode length in seconds (default 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--camera-hw", type=parse_hw, default=(240, 320), help="camera image size HxW (default 240x320)")
    p.add_argument("--compressed", action="store_true", help="cameras as CompressedImage jpeg (tactile as png)")
    p.add_argument("--raw-tactile", action="store_true", help="with --compressed: keep tactile as raw mono8 Image")
    p.add_argument("--jpeg-quality", type=int, default=85)
    p.add_argument("--overwrite", action="store_true", help="replace an existing output directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    t0 = time.perf_counter()
    try:
        res = make_episode_bag(
            args.out, task=args.task, duration_s=args.duration, seed=args.seed, camera_hw=args.camera_hw,
            compressed=args.compressed, tactile_compressed=(args.compressed and not args.raw_tactile),
            jpeg_quality=args.jpeg_quality, overwrite=args.overwrite, progress=not args.no_progress,
        )
    except (ValueError, OSError, BagError) as exc:
        print(f"dextacwam-make-bag: {exc}", file=sys.stderr)
        return 2
    size = sum(f.stat().st_size for f in res.path.iterdir())
    print(f"wrote {res.path}: {res.n_frames} frames, {sum(res.counts.values())} messages on {len(res.counts)} topics, "
          f"{size / 1e6:.1f} MB in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
