"""build_dataset(): bags -> dataset directory (episode shards, split, statistics, manifest.json)."""

from __future__ import annotations

import math
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from dextacwam_ros.dataset.chunks import action_chunks, window_anchors
from dextacwam_ros.dataset.config import BuildParams
from dextacwam_ros.dataset.episode import build_bag_episodes
from dextacwam_ros.dataset.errors import BuildConfigError, DatasetError
from dextacwam_ros.dataset.flow import FLOW_CHANNELS
from dextacwam_ros.dataset.manifest import MANIFEST_NAME, SCHEMA_NAME, SCHEMA_VERSION, layout_hash, write_json_atomic
from dextacwam_ros.dataset.shards import ShardReader
from dextacwam_ros.dataset.split import split_bags
from dextacwam_ros.dataset.stats import EXTREME_Z, DatasetStats, RunningStats
from dextacwam_ros.layout import Layout, load_layout

_STATS_BATCH = 64  # anchors per batch when streaming the action chunks


def array_schema(layout: Layout, params: BuildParams) -> dict[str, dict[str, Any]]:
    """The manifest's `arrays`: per shard tensor its dtype, shape ('n' = frames), units and meaning."""
    h, w = params.image_hw or layout.image_hw
    nf, nh = layout.n_fingers_total, len(layout.hands)
    gh, gw = params.flow_grid_hw
    out: dict[str, dict[str, Any]] = {
        "stamp_ns": {
            "dtype": "int64",
            "shape": ["n"],
            "units": "ns",
            "description": "frame clock tick (header-stamp time base) of each frame",
        },
        "state": {
            "dtype": "float64",
            "shape": ["n", layout.state.width],
            "units": "rad, m (pose blocks: row-major 4x4)",
            "description": "measured state in params/layout.yaml state_layout order",
        },
        "ee_target": {
            "dtype": "float64",
            "shape": ["n", nh, 4, 4],
            "units": "m (4x4 homogeneous, base frame)",
            "description": "absolute commanded EE pose per hand (layout hands order), from {hand}_arm/ee_command",
        },
        "arm_target": {
            "dtype": "float64",
            "shape": ["n", layout.action.width_of("arm_joints")],
            "units": "rad",
            "description": "arm joint targets: the NEXT frame's measured arm joints (no command topic); "
            "the last frame repeats its own",
        },
        "hand_target": {
            "dtype": "float64",
            "shape": ["n", layout.action.width_of("hand_targets")],
            "units": "rad",
            "description": "hand joint targets from the recorded hand command, layout hand joint order",
        },
        "force": {
            "dtype": "float64",
            "shape": ["n", nf * 6],
            "units": "N, N m",
            "description": "fingertip wrench per finger (global finger order) fx fy fz tx ty tz, sensor frame",
        },
        "source_stamp_ns": {
            "dtype": "int64",
            "shape": ["n", "streams"],
            "units": "ns",
            "description": "header stamp of the message each frame uses, per stream (episode `streams` order)",
        },
        "filled": {
            "dtype": "bool",
            "shape": ["n", "streams"],
            "units": "",
            "description": "True where the stream had no message within max_skew (dropped; previous message held)",
        },
        "tactile": {
            "dtype": "uint8",
            "shape": ["n", nf, h, w],
            "units": "gray level",
            "description": "fingertip images resized to the model resolution (core.preprocess.tactile_to_model)",
        },
    }
    for v in params.cameras or ():
        out[f"camera.{v}"] = {
            "dtype": "uint8",
            "shape": ["n", h, w, 3],
            "units": "RGB",
            "description": f"{v} camera resized to the model resolution (core.preprocess.to_model_image)",
        }
    if params.flow:
        out["tactile_flow"] = {
            "dtype": "float32",
            "shape": ["n", nf, 3, gh, gw],
            "units": "native px (dx, dy); native px per grid cell (div)",
            "description": "marker displacement from the finger's no-contact reference: "
            f"channels {list(FLOW_CHANNELS)}",
        }
        out["tactile_reference"] = {
            "dtype": "uint8",
            "shape": [nf, "native_h", "native_w"],
            "units": "gray level",
            "description": "per-finger no-contact reference image (native resolution)",
        }
    return out


def compute_stats(
    root: Path, episodes: list[dict[str, Any]], layout: Layout, params: BuildParams, progress: bool = False
) -> DatasetStats:
    """Stats over the given (training) episodes: state, relative action chunks, hand pose, tactile flow."""
    win = params.window
    L = layout.chunk_len
    readers = [ShardReader(root / e["shard"]) for e in episodes]
    anchors = [window_anchors(e["n_frames"], win) for e in episodes]
    n_rows_action = sum(a.size for a in anchors) * L
    st_state = RunningStats(layout.state.width)
    hand_w = layout.state.width_of(f"{layout.hands[0]}_hand_joints")
    st_hand = RunningStats(hand_w)
    st_action = RunningStats(layout.action.width, math.ceil(n_rows_action / params.stats_max_rows))
    # per chunk step: one row per full chunk, H * A wide; the percentile sample holds as many values as st_action's
    n_full = sum(int(np.sum(a + L <= e["n_frames"])) for a, e in zip(anchors, episodes, strict=True))
    st_step = RunningStats(L * layout.action.width, math.ceil(n_full * L / params.stats_max_rows))
    keys: dict[str, RunningStats] = {"state": st_state, "action": st_action, "action_step": st_step,
                                     "hand_pose": st_hand}
    if params.flow:
        gh, gw = params.flow_grid_hw
        n_flow = sum(e["n_frames"] for e in episodes) * layout.n_fingers_total * gh * gw
        keys["tactile_flow"] = RunningStats(3, math.ceil(n_flow / params.stats_max_rows))
    it = list(zip(readers, anchors, strict=True))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="statistics", unit="episode", file=sys.stderr, leave=False)
    for rd, anc in it:
        arrays = {k: rd.array(k) for k in ("state", "ee_target", "arm_target", "hand_target", "force")}
        state = np.asarray(arrays["state"])
        st_state.update(state)
        st_hand.update(np.concatenate([state[:, layout.state.slice(f"{h}_hand_joints")] for h in layout.hands]))
        for i in range(0, anc.size, _STATS_BATCH):
            a, m = action_chunks(arrays, anc[i : i + _STATS_BATCH], layout)
            st_action.update(a[m])
            st_step.update(a[m.all(axis=1)].reshape(-1, L * layout.action.width))
        if params.flow:
            fl = np.asarray(rd.array("tactile_flow"))  # [n, 10, 3, gh, gw]
            keys["tactile_flow"].update(np.moveaxis(fl, 2, -1).reshape(-1, 3))
    return DatasetStats({k: s.result(params.std_floor, params.spread_floor) for k, s in keys.items() if s.n})


def _block_label(blocks: Any, i: int) -> str:
    off = 0
    for name, width in blocks:
        if i < off + width:
            return f"{name}[{i - off}]"
        off += width
    return f"[{i}]"


def extreme_report(stats: DatasetStats, lay: Layout) -> list[str]:
    """One line per statistics key with dimensions whose extreme sample normalises beyond EXTREME_Z (stats.py),
    naming each dimension by the layout (e.g. `state left_arm_joints[6]`, `action_step step 3 state[6]`)."""
    a_w = lay.action.width
    label = {
        "state": lambda i: _block_label(lay.state.blocks, i),
        "action": lambda i: _block_label(lay.action.blocks, i),
        "action_step": lambda i: f"step {i // a_w} {_block_label(lay.action.blocks, i % a_w)}",
        "hand_pose": lambda i: f"hand joint {i}",
        "tactile_flow": lambda i: ("dx", "dy", "div")[i] if i < 3 else f"[{i}]",
    }
    lines = []
    for key, st in stats.keys.items():
        if st.extreme_dims:
            worst = sorted(st.extreme_dims, key=lambda d: -d[1])
            shown = ", ".join(f"{label.get(key, str)(int(d))} |x| {z:g}" for d, z in worst[:6])
            more = f" and {len(worst) - 6} more" if len(worst) > 6 else ""
            lines.append(f"WARNING stats {key}: {len(worst)} dimension(s) with a sample beyond {EXTREME_Z:g} in "
                         f"normalised units (q01..q99 -> [-1, 1]), almost constant with rare large jumps (an angle "
                         f"wrapping at +-pi, a glitch?): {shown}{more}")
    return lines


def _prepare_out(out: Path, overwrite: bool) -> Path:
    if out.exists():
        if not overwrite:
            raise BuildConfigError(f"{out}: already exists (pass overwrite / --overwrite to replace it)")
        if out.is_dir() and any(out.iterdir()) and not (out / MANIFEST_NAME).is_file():
            raise BuildConfigError(
                f"{out}: exists and is not a dataset directory (no {MANIFEST_NAME}); not replacing it"
            )
    partial = out.with_name(out.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)
    (partial / "episodes").mkdir(parents=True)
    return partial


def build_dataset(
    bags: list[str | Path],
    out_dir: str | Path,
    params: BuildParams | None = None,
    layout: Layout | None = None,
    overwrite: bool = False,
    skip_bad: bool = False,
    progress: bool = True,
) -> Path:
    """Build a dataset from bags (rosbag2 directories or bare .mcap/.db3 files), one episode per bag.

    Builds into `<out_dir>.partial` and renames it to out_dir when complete. A bad bag raises its DatasetError
    (naming bag, topic, stamp); with skip_bad it is recorded in the manifest's `skipped` list instead and the
    build goes on. Returns out_dir.
    """
    lay = layout or load_layout()
    p = (params or BuildParams()).resolved(lay)
    out = Path(out_dir)
    paths = sorted({str(Path(b)) for b in bags})
    if not paths:
        raise BuildConfigError("no input bags")
    for b in paths:
        if not Path(b).exists():
            raise BuildConfigError(f"{b}: no such bag")
    lhash = layout_hash(lay)
    t_start = time.perf_counter()
    partial = _prepare_out(out, overwrite)
    episodes: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    built_bags: list[str] = []
    it: Any = paths
    if progress:
        from tqdm import tqdm

        it = tqdm(paths, desc="bags", unit="bag", file=sys.stderr)
    try:
        for b in it:
            t0 = time.perf_counter()
            try:
                results, short = build_bag_episodes(Path(b), partial, len(episodes), lay, p, lhash, progress)
            except DatasetError as exc:
                if not skip_bad:
                    raise
                skipped.append({"bag": b, "error": type(exc).__name__, "message": str(exc)})
                print(f"dextacwam-dataset: skipping {b}: {exc}", file=sys.stderr)
                continue
            dt = time.perf_counter() - t0
            skipped += short
            built_bags.append(b)
            for r in results:
                r.provenance["build_s"] = round(dt * r.n_frames / max(sum(x.n_frames for x in results), 1), 3)
                episodes.append(r.provenance)
        if not episodes:
            raise BuildConfigError(f"no episode could be built from {len(paths)} bag(s); see the errors above")
        split = split_bags(built_bags, p.seed, p.val_fraction, p.val_bags, p.eval_only)
        val_set = set(split["val_bags_resolved"])
        for e in episodes:
            e["split"] = "val" if e["bag"]["path"] in val_set else "train"
        split["train"] = [e["id"] for e in episodes if e["split"] == "train"]
        split["val"] = [e["id"] for e in episodes if e["split"] == "val"]
        stats_eps = [e for e in episodes if e["split"] == "train"] or episodes  # eval_only: its own episodes
        stats = compute_stats(partial, stats_eps, lay, p, progress)
        for line in extreme_report(stats, lay):
            print(f"dextacwam-dataset: {line}", file=sys.stderr)
        manifest = {
            "schema": SCHEMA_NAME,
            "schema_version": SCHEMA_VERSION,
            "layout_hash": lhash,
            "layout": lay.raw,
            "created_unix_s": round(time.time(), 3),
            "build_s": round(time.perf_counter() - t_start, 3),
            "params": p.as_dict(),
            "window": p.window.as_dict(),
            "rate_hz": lay.rate_hz,
            "arrays": array_schema(lay, p),
            "stats": stats.to_json(),
            "split": split,
            "episodes": episodes,
            "skipped": skipped,
            "latents": {},
        }
        write_json_atomic(partial / MANIFEST_NAME, manifest)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    partial.rename(out)
    return out
