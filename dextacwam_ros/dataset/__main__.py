"""dextacwam-dataset: build a training dataset from bags (build), or summarise one (info)."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from dextacwam_ros.dataset.build import build_dataset
from dextacwam_ros.dataset.config import BuildParams, WindowSpec
from dextacwam_ros.dataset.errors import DatasetError
from dextacwam_ros.dataset.store import DatasetStore
from dextacwam_ros.layout import LayoutError, load_layout


def _hw(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected HxW such as 192x256, got {text!r}") from exc
    return h, w


def _csv(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def build_parser() -> argparse.ArgumentParser:
    d = BuildParams()
    ap = argparse.ArgumentParser(prog="dextacwam-dataset", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="bags -> dataset directory (one episode per bag)")
    b.add_argument("bags", nargs="+", help="rosbag2 directories or bare .mcap/.db3 files")
    b.add_argument("-o", "--out", required=True, help="output dataset directory")
    b.add_argument("--layout", default=None, help="layout YAML (default: params/layout.yaml)")
    b.add_argument("--cameras", type=_csv, default=None, help="comma-separated camera views (default: layout cameras)")
    b.add_argument("--image-hw", type=_hw, default=None, help="stored image size HxW (default: layout image, 192x256)")
    b.add_argument(
        "--max-skew-ms",
        type=float,
        default=d.max_skew_ms,
        help=f"largest |stamp - frame tick| for a message to count (default {d.max_skew_ms})",
    )
    b.add_argument(
        "--max-gap-frames",
        type=int,
        default=d.max_gap_frames,
        help=f"longest run of frames a stream may miss (held, counted) (default {d.max_gap_frames})",
    )
    b.add_argument("--split-on-gap", action="store_true", help="cut an episode at a longer gap instead of refusing it")
    b.add_argument(
        "--std-floor", type=float, default=d.std_floor, help=f"smallest std in the stats (default {d.std_floor})"
    )
    b.add_argument(
        "--spread-floor",
        type=float,
        default=d.spread_floor,
        help=f"smallest q99 - q01 in the stats (default {d.spread_floor})",
    )
    b.add_argument("--no-flow", action="store_true", help="no tactile flow targets")
    b.add_argument("--flow-method", choices=("dis", "farneback"), default=d.flow_method)
    b.add_argument(
        "--ref-force-n",
        type=float,
        default=d.ref_force_n,
        help=f"fingertip force (N) at or below which a frame is contact-free (default {d.ref_force_n})",
    )
    b.add_argument(
        "--ref-frames",
        type=int,
        default=d.ref_frames,
        help=f"frames median-combined into a flow reference (default {d.ref_frames})",
    )
    b.add_argument("--seed", type=int, default=d.seed, help="split seed")
    b.add_argument(
        "--val-fraction",
        type=float,
        default=d.val_fraction,
        help=f"share of bags for validation (default {d.val_fraction})",
    )
    b.add_argument(
        "--val-bags",
        type=_csv,
        default=None,
        help="comma-separated validation bags (path or name); overrides --val-fraction",
    )
    b.add_argument("--eval-only", action="store_true", help="every bag in the validation split (a held-out set)")
    b.add_argument("--memory-frames", type=int, default=d.window.memory_frames)
    b.add_argument("--video-chunk-frames", type=int, default=d.window.video_chunk_frames)
    b.add_argument(
        "--stats-max-rows",
        type=int,
        default=d.stats_max_rows,
        help=f"rows sampled for the percentiles per key (default {d.stats_max_rows})",
    )
    b.add_argument(
        "--action-norm",
        choices=("per_dim", "per_step"),
        default=d.action_norm,
        help=f"action chunk normalisation the checkpoints embed (default {d.action_norm})",
    )
    b.add_argument("--skip-bad", action="store_true", help="record a bad bag in the manifest and go on")
    b.add_argument("--overwrite", action="store_true", help="replace an existing dataset directory")
    b.add_argument("--no-progress", action="store_true")
    i = sub.add_parser("info", help="summarise a dataset")
    i.add_argument("dataset")
    i.add_argument("--layout", default=None)
    return ap


def _info(store: DatasetStore) -> None:
    m = store.manifest
    print(
        f"{store.root}: {len(store)} episodes, schema {m['schema']} v{m['schema_version']}, "
        f"layout {m['layout_hash'][:12]}, built in {m['build_s']} s"
    )
    for e in store.episodes:
        c = e.entry["counts"]
        print(
            f"  {e.id} {e.split:5s} {e.n_frames:6d} frames  {e.entry['bag']['path']}  dropped {c['dropped']} "
            f"duplicate {c['duplicate']} out_of_order {c['out_of_order']} unused {c['unused']}"
        )
    print(f"  windows: train {len(store.window_index('train'))}, val {len(store.window_index('val'))}")
    for k, st in store.stats.keys.items():
        print(
            f"  stats {k:13s} width {st.mean.size:4d}  n {st.n}  std floored {len(st.std_floored_dims)} dims, "
            f"spread widened {len(st.spread_widened_dims)}, extreme {len(st.extreme_dims)}"
        )
    for k, v in m.get("latents", {}).items():
        print(f"  latents {k}: encoder {v['encoder_id']}, source {v['source']}, shape {v['latent_shape']} {v['dtype']}")
    for s in m.get("skipped", []):
        print(f"  skipped: {s}")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        lay = load_layout(args.layout)
        if args.cmd == "info":
            _info(DatasetStore(args.dataset, lay))
            return 0
        params = BuildParams(
            cameras=args.cameras,
            image_hw=args.image_hw,
            max_skew_ms=args.max_skew_ms,
            max_gap_frames=args.max_gap_frames,
            split_on_gap=args.split_on_gap,
            std_floor=args.std_floor,
            spread_floor=args.spread_floor,
            flow=not args.no_flow,
            flow_method=args.flow_method,
            ref_force_n=args.ref_force_n,
            ref_frames=args.ref_frames,
            val_fraction=args.val_fraction,
            seed=args.seed,
            action_norm=args.action_norm,
            val_bags=args.val_bags,
            eval_only=args.eval_only,
            stats_max_rows=args.stats_max_rows,
            window=WindowSpec(args.memory_frames, args.video_chunk_frames, lay.chunk_len),
        )
        t0 = time.perf_counter()
        out = build_dataset(
            args.bags,
            args.out,
            params,
            lay,
            overwrite=args.overwrite,
            skip_bad=args.skip_bad,
            progress=not args.no_progress,
        )
        store = DatasetStore(out, lay)
        frames = sum(e.n_frames for e in store.episodes)
        print(
            f"wrote {out}: {len(store)} episodes, {frames} frames ({frames / lay.rate_hz:.1f} s), "
            f"{len(store.window_index('train'))} train / {len(store.window_index('val'))} val windows "
            f"in {time.perf_counter() - t0:.1f} s"
        )
        return 0
    except (DatasetError, LayoutError, OSError) as exc:
        print(f"dextacwam-dataset: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
