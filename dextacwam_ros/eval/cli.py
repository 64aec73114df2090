"""dextacwam-eval: open-loop evaluation of a checkpoint on the held-out episodes of a dataset.

    dextacwam-eval --checkpoint RUN/stage3/step_N/model.safetensors --dataset data/handover \\
        [--split val] [--out eval_out] [--episodes N] [--num-steps K] [--stride 54] [--world-model] [--tactile]

Refuses (exit 2, message naming the mismatch): a checkpoint whose config or layout does not match the dataset
(layout blocks, joint names, image size, window geometry, widths, camera count), an evaluation over training
episodes (`--split` other than val, a val episode whose bag is also a training bag of the manifest, or of
`--train-dataset`), an empty validation split. Windows: anchors 0, stride, 2 stride, ... of every validation
episode; an anchor whose 54 action rows and 9 future frames do not all lie inside the episode is skipped and
counted (`windows_skipped_short`), never padded.

Per window (always): the chunk of the checkpoint (ChunkPredictor, cfg.inference seed unless --seed), of the
untrained model (same config, seeded init, the checkpoint's frozen VAE copied in so both encode alike) and the
hold_last / mid_range baselines, scored by `metrics.action_step_errors` against the recorded chunk.
--world-model adds the world-model rollout (latent cosine / NMSE vs copy-last on camera and tactile futures,
contact precision / recall / F1 of the predicted tactile futures through the post-fusion flow head, PSNR / SSIM
of the decoded camera futures, paired per episode against copy-last). --tactile adds the stage-1 contact
recall @1 / @9 (pre- and post-fusion flow heads) and retention. A vision-only checkpoint (tactile_mode "none")
has none of the tactile figures: they are listed in meta.not_applicable (metric -> reason) and in the notes,
never computed. Writes report.json, summary.md and PNG figures.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dextacwam_ros.dataset import DatasetError, DatasetStore, EpisodeView, read_manifest
from dextacwam_ros.eval import metrics as M
from dextacwam_ros.eval.metrics import EvalError
from dextacwam_ros.eval.report import write_report
from dextacwam_ros.eval.rollout import (
    RolloutError,
    decode_visual,
    flow_to_physical,
    hand_pose_input,
    hand_pose_scale,
    model_cameras,
    observation_from_window,
    rollout_world_model,
    stage1_flows,
    true_flow_of_hand,
    window_latents,
)
from dextacwam_ros.layout import layout_facts, layout_from_dict
from dextacwam_ros.model import (
    ChunkPredictor,
    DexTacWAM,
    ModelError,
    NormStats,
    build_model,
    load_checkpoint,
    load_model_config,
)
from dextacwam_ros.model.config import ModelConfig

log = logging.getLogger("dextacwam_ros.eval")


class EvalRefused(EvalError):
    """The evaluation would not be valid (mismatched checkpoint/dataset, training episodes, nothing to score)."""


# ---- refusals ------------------------------------------------------------------------------------------------
def compatibility_problems(cfg: ModelConfig, store: DatasetStore) -> list[str]:
    """Every fact the checkpoint and the dataset disagree on, as 'what: checkpoint X != dataset Y'."""
    out: list[str] = []
    man = store.manifest
    try:
        ds_lay = layout_from_dict(man["layout"])
    except Exception as exc:
        return [f"dataset layout: unreadable ({exc})"]
    a, b = layout_facts(cfg.lay), layout_facts(ds_lay)
    for k in a:
        if a[k] != b[k]:
            if isinstance(a[k], dict):
                keys = sorted(g for g in set(a[k]) | set(b[k]) if a[k].get(g) != b[k].get(g))
                out.append(
                    f"layout {k}: groups {keys} differ (checkpoint {[a[k].get(g) for g in keys]} != dataset "
                    f"{[b[k].get(g) for g in keys]})"[:400]
                )
            else:
                out.append(f"layout {k}: checkpoint {a[k]!r} != dataset {b[k]!r}")
    hw = tuple(man["params"].get("image_hw") or ds_lay.image_hw)
    if tuple(cfg.image_hw) != hw:
        out.append(f"image_hw: checkpoint {list(cfg.image_hw)} != dataset {list(hw)}")
    win = store.window
    for name, mine, theirs in (
        ("memory_frames", cfg.memory_frames, win.memory_frames),
        ("video_chunk_frames", cfg.video_chunk_frames, win.video_chunk_frames),
        ("chunk_len", cfg.action_chunk, win.chunk_len),
    ):
        if mine != theirs:
            out.append(f"window {name}: checkpoint {mine} != dataset {theirs}")
    st = store.stats
    if st.action.q01.size != cfg.action_dim:
        out.append(f"action width: checkpoint {cfg.action_dim} != dataset stats {st.action.q01.size}")
    if st.state.q01.size != cfg.state_dim:
        out.append(f"state width: checkpoint {cfg.state_dim} != dataset stats {st.state.q01.size}")
    if "hand_pose" in st.keys and st.hand_pose.mean.size != cfg.hand_pose_dim:
        out.append(f"hand pose width: checkpoint {cfg.hand_pose_dim} != dataset stats {st.hand_pose.mean.size}")
    cams = list(man["params"].get("cameras") or [])
    if len(cams) < cfg.num_visual_views:
        out.append(f"cameras: checkpoint takes {cfg.num_visual_views} view(s), dataset stores {len(cams)} {cams}")
    return out


def check_held_out(store: DatasetStore, split: str, train_dataset: str | Path | None = None) -> list[EpisodeView]:
    """The validation episodes, after refusing anything that would score training data."""
    man_split = store.split
    n_train = len(man_split.get("train", []))
    if split != "val":
        raise EvalRefused(
            f"--split {split}: evaluating on training episodes is refused ({store.root} lists {n_train} training "
            f"episode(s) in manifest split['train']); use --split val"
        )
    eps = store.episodes_of("val")
    if not eps:
        raise EvalRefused(
            f"{store.root}: the validation split is empty (manifest split['val'] = []); rebuild the dataset with "
            "validation bags (dextacwam-dataset --val-bag / --val-fraction)"
        )
    train_ids = set(man_split.get("train", []))
    train_bags = {e.entry.get("bag", {}).get("sha256"): e.id for e in store.episodes if e.id in train_ids}
    foreign: dict[str, str] = {}
    if train_dataset is not None:
        other = read_manifest(train_dataset, check_layout=False)
        ids = set(other["split"].get("train", []))
        foreign = {
            e.get("bag", {}).get("sha256"): f"{train_dataset}:{e['id']}" for e in other["episodes"] if e["id"] in ids
        }
    for ep in eps:
        sha = ep.entry.get("bag", {}).get("sha256")
        where = ep.entry.get("bag", {}).get("path", "?")
        if ep.split != "val" or ep.id in train_ids:
            raise EvalRefused(f"{store.root}: episode {ep.id} is listed as a training episode (split {ep.split!r})")
        if sha and sha in train_bags:
            raise EvalRefused(
                f"{store.root}: validation episode {ep.id} comes from bag {where} (sha256 {sha[:12]}), which is "
                f"also the bag of training episode {train_bags[sha]}"
            )
        if sha and sha in foreign:
            raise EvalRefused(
                f"validation episode {ep.id} (bag {where}, sha256 {sha[:12]}) is a training episode of "
                f"--train-dataset: {foreign[sha]}"
            )
    return eps


def window_anchors(ep: EpisodeView, stride: int) -> tuple[list[int], list[int]]:
    """(anchors to evaluate, anchors skipped as too short for the horizon): 0, stride, 2*stride, ..."""
    last_ok = ep.n_frames - ep.store.window.min_frames
    cand = list(range(0, ep.n_frames, max(int(stride), 1)))
    return [t for t in cand if t <= last_ok], [t for t in cand if t > last_ok]


# ---- the evaluation --------------------------------------------------------------------------------------------
def _norm_stats(stats: NormStats | None, store: DatasetStore, notes: list[str]) -> tuple[NormStats, str]:
    ds = NormStats.from_arrays(store.norm_arrays())
    if stats is None:
        notes.append("the checkpoint carries no norm stats: actions are (de)normalised with the dataset's quantiles")
        return ds, "dataset (checkpoint has none)"
    diff = float(max(np.abs(stats.action_q01 - ds.action_q01).max(), np.abs(stats.action_q99 - ds.action_q99).max()))
    if diff > 1e-6:
        notes.append(
            f"the checkpoint's action quantiles differ from this dataset's by up to {diff:.3g} (raw units); "
            "the checkpoint's are used, as the deployed nodes do"
        )
    return stats, "checkpoint"


def _untrained_like(model: DexTacWAM, seed: int) -> DexTacWAM:
    """Same config, seeded init; the frozen VAE copied from the checkpoint (it is never trained)."""
    u = build_model(model.cfg, seed=seed, device=model.device)
    u.vae.load_state_dict(model.vae.state_dict())
    return u.eval()


def _world_model_window(
    model: DexTacWAM, ep: EpisodeView, w: Any, lat: Any, cams: list[str], args: argparse.Namespace, acc: dict[str, Any]
) -> None:
    """Rollout + latent, contact and video metrics of one window into acc."""
    cfg = model.cfg
    vv, tm = cfg.num_visual_views, cfg.memory_frames
    inp = lat.clean(true_future=args.wm_memory == "true")  # "deploy": memory as the stack builds it
    fut = rollout_world_model(model, inp, args.task, args.num_steps, args.seed).cpu()
    true = lat.clean(true_future=True).cpu()[:, :, tm:]
    mem = inp.cpu()[:, :, :tm]
    copy = torch.from_numpy(M.copy_last_latents(mem.numpy(), cfg.t_future)).float()
    groups = {"camera": slice(0, vv)}
    if cfg.has_tactile and cfg.dit.tactile_future_input == "noise":
        groups["tactile"] = slice(vv, cfg.num_views)
    for g, sl in groups.items():
        acc["latent"][g].add(fut[sl].numpy(), true[sl].numpy(), copy[sl].numpy(), ep.id)
    # contact in flow space through the post-fusion head (compressed tactile views only)
    if acc.get("contact") is not None:
        comp = model.compressor
        fm, fs = acc["flow_stats"]

        def flows(z: torch.Tensor) -> np.ndarray:
            with torch.no_grad():
                out = comp.flow_post(z.to(model.device, model.dtype))  # [hands, 5, 9, gh, gw, 3]
            return flow_to_physical(out, fm, fs).reshape(-1, *out.shape[2:])  # [10, 9, gh, gw, 3]

        truth = np.concatenate([true_flow_of_hand(ep, w.future, h) for h in range(cfg.num_hands)])
        for name, z in (("model", fut[vv:]), ("copy_last", copy[vv:]), ("true_latent_decode", true[vv:])):
            acc["contact"][name].add(flows(z), truth, finger_axis=0)
    # camera futures decoded to pixels, against the true frames and copy-last
    pred_px = decode_visual(model, fut[:vv])  # [V, 9, H, W, 3]
    for vi, cam in enumerate(cams):
        gt = ep.camera(cam, w.future)
        last = np.repeat(ep.camera(cam, int(w.anchor))[None], gt.shape[0], axis=0)
        frames = min(pred_px.shape[1], gt.shape[0])
        for name, clip in (("model", pred_px[vi, -frames:]), ("copy_last", last[-frames:])):
            q = M.video_quality(clip, gt[-frames:])
            acc["video"][name]["psnr"].append(q["psnr"])
            acc["video"][name]["ssim"].append(q["ssim"])
            acc["video"][name]["episode"].append(ep.id)
            acc["video"][name]["view"].append(cam)


def _tactile_window(model: DexTacWAM, ep: EpisodeView, w: Any, acc: dict[str, Any]) -> None:
    """Stage-1 contact recall @1 / @9 of one window (both hands) into acc."""
    fm, fs = acc["flow_stats"]
    nf = model.cfg.fingers_per_hand
    for T in (1, 9):
        frames = np.arange(int(w.anchor), int(w.anchor) + T)
        if frames[-1] >= ep.n_frames:
            continue
        tac = ep.tactile(frames)  # [T, 10, H, W]
        for hi in range(model.cfg.num_hands):
            clip = np.ascontiguousarray(np.moveaxis(tac[:, hi * nf : (hi + 1) * nf], 0, 1))  # [5, T, H, W]
            pose = hand_pose_input(ep.hand_pose(frames)[:, hi], acc["pose_scale"])  # [T, 22], per frame
            pre, post = stage1_flows(model, clip, pose)
            truth = true_flow_of_hand(ep, frames, hi)
            acc[T]["post"].add(flow_to_physical(post, fm, fs), truth)
            if pre is not None:
                acc[T]["pre"].add(flow_to_physical(pre, fm, fs), truth)
            else:
                acc["no_pre_head"] = True


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    """Run the evaluation described by parsed CLI args; returns the report dict (also written to --out)."""
    t_start = time.perf_counter()
    if args.threads:
        torch.set_num_threads(max(1, int(args.threads)))
    model, ck_stats, info = load_checkpoint(args.checkpoint, device=args.device)
    cfg = model.cfg
    if args.config:
        expected = load_model_config(args.config)
        from dextacwam_ros.model.checkpoint import config_differences

        diffs = config_differences(cfg, expected)
        if diffs:
            raise EvalRefused(f"{args.checkpoint}: config differs from --config {args.config}: " + "; ".join(diffs))
    store = DatasetStore(args.dataset, layout=cfg.lay, check_layout=False)
    problems = compatibility_problems(cfg, store)
    if problems:
        raise EvalRefused(f"{args.checkpoint} does not match dataset {store.root}: " + "; ".join(problems))
    episodes = check_held_out(store, args.split, args.train_dataset)
    if args.episodes is not None:
        if int(args.episodes) < 1:
            raise EvalRefused(f"--episodes {args.episodes}: nothing to evaluate; give N >= 1 (or leave it out for all)")
        episodes = episodes[: int(args.episodes)]
    notes: list[str] = []
    stats, stats_src = _norm_stats(ck_stats, store, notes)
    lay = store.layout
    args.stride = int(args.stride or lay.chunk_len)
    cams = model_cameras(model, episodes[0], args.cameras)
    if len(cams) < len(store.manifest["params"].get("cameras") or []):
        notes.append(f"the model takes {len(cams)} camera view(s): evaluating with {cams}")
    seed = int(cfg.inference.seed if args.seed is None else args.seed)
    num_steps = int(cfg.inference.num_steps if args.num_steps is None else args.num_steps)
    args.seed, args.num_steps = seed, num_steps
    models: dict[str, DexTacWAM] = {"model": model}
    if not args.no_untrained:
        models["untrained"] = _untrained_like(model, args.untrained_seed)
    predictors = {k: ChunkPredictor(m, num_steps=num_steps, seed=seed, noise_scale=args.noise_scale)
                  for k, m in models.items()}
    acc = {k: M.ActionAccumulator(lay.chunk_len) for k in (*models, "hold_last", "mid_range")}

    has_flow = "tactile_flow" in store.stats.keys and all("tactile_flow" in e.names for e in episodes)
    if has_flow and (args.world_model or args.tactile):
        notes.append(
            "contact: |(dx, dy, div)| > 0.5 in the dataset's flow units (native px displacement from the finger's "
            "no-contact reference; div in native px per grid cell)"
        )
    flow_stats = (store.stats["tactile_flow"].mean, store.stats["tactile_flow"].std) if has_flow else None
    # metrics that do not exist for this model (vision-only: every tactile one), each with the reason
    not_applicable: dict[str, str] = {}
    no_touch = "not applicable: the model has no tactile views (tactile_mode 'none')"
    wm_acc: dict[str, Any] | None = None
    if args.world_model:
        wm_acc = {
            "latent": {"camera": M.LatentAccumulator(), "tactile": M.LatentAccumulator()},
            "flow_stats": flow_stats,
            "video": {k: {"psnr": [], "ssim": [], "episode": [], "view": []} for k in ("model", "copy_last")},
        }
        if not cfg.has_tactile:
            wm_acc["contact"] = None
            not_applicable.update({"world_model.latent.tactile": no_touch, "world_model.contact_flow_space": no_touch})
            notes.append(f"world-model tactile latents and contact metrics: {no_touch}")
        elif has_flow and cfg.tactile_mode == "compressed" and cfg.dit.tactile_future_input == "noise":
            wm_acc["contact"] = {
                k: M.ContactCounts(lay.n_fingers_total) for k in ("model", "copy_last", "true_latent_decode")
            }
        else:
            wm_acc["contact"] = None
            notes.append(
                "world-model contact metrics skipped: they need dataset flow, compressed tactile views and "
                "co-denoised tactile futures (dit.tactile_future_input 'noise')"
            )
        if cfg.dit.tactile_future_input == "observed":
            notes.append("dit.tactile_future_input 'observed': tactile futures are model inputs, not predictions")
        if args.wm_memory == "deploy":
            notes.append(
                "world model: inputs are the memory slots as deployed (tactile memory compressed with the current "
                "frame as its future), targets the true 9-frame future clip (tactile: compressed with the memory), "
                "copy-last the last memory slot of the input"
            )
        else:
            notes.append(
                "world model (--wm-memory true): inputs are the stage-2 training layout, the tactile memory "
                "compressed together with the TRUE future clip (the compressor's temporal refinement lets future "
                "information into the memory slots); copy-last is the last of those memory slots"
            )
    tac_acc: dict[Any, Any] | None = None
    if args.tactile:
        if not cfg.has_tactile:
            not_applicable["tactile_encoder"] = no_touch
            notes.append(f"stage-1 contact recall and retention (--tactile): {no_touch}")
        elif has_flow and cfg.tactile_mode == "compressed":
            tac_acc = {
                T: {"pre": M.ContactCounts(cfg.fingers_per_hand), "post": M.ContactCounts(cfg.fingers_per_hand)}
                for T in (1, 9)
            }
            tac_acc["flow_stats"] = flow_stats
            tac_acc["pose_scale"] = hand_pose_scale(lay)
            notes.append(
                "stage-1 recall: clips of T consecutive frames from each anchor; flow-head outputs are read as "
                "z-scored with the dataset's tactile_flow mean/std (the authors' convention)"
            )
        else:
            notes.append(
                "stage-1 contact recall skipped: it needs dataset flow (BuildParams flow) and compressed tactile"
            )

    evaluated, skipped = 0, 0
    per_episode_windows: dict[str, dict[str, list[int]]] = {}
    for ep in episodes:
        anchors, short = window_anchors(ep, args.stride)
        skipped += len(short)
        per_episode_windows[ep.id] = {"evaluated": anchors, "skipped_short": short}
        for t in anchors:
            w = ep.window(t, mode="uniform")
            true_raw, mask = w.chunk.actions, w.chunk.mask
            true_norm = stats.normalize_chunk(true_raw)
            for name, m in models.items():
                lat = window_latents(m, ep, w, cams, with_future=bool(args.world_model and name == "model"))
                obs = observation_from_window(
                    m, ep, t, cameras=cams, norm_stats=stats, task=args.task, window=w, latents=lat
                )
                a_norm = predictors[name].predict(obs).actions.astype(np.float64)
                acc[name].add(
                    M.action_step_errors(stats.denormalize_chunk(a_norm), true_raw, a_norm, true_norm, lay),
                    mask,
                    ep.id,
                )
                if name == "model" and wm_acc is not None:
                    _world_model_window(m, ep, w, lat, cams, args, wm_acc)
                if name == "model" and tac_acc is not None:
                    _tactile_window(m, ep, w, tac_acc)
            hold = M.hold_last_chunk(w.chunk.state, lay)
            acc["hold_last"].add(
                M.action_step_errors(hold, true_raw, stats.normalize_chunk(hold), true_norm, lay), mask, ep.id
            )
            mid_n = np.zeros_like(true_norm)
            acc["mid_range"].add(
                M.action_step_errors(stats.denormalize_chunk(mid_n), true_raw, mid_n, true_norm, lay), mask, ep.id
            )
            evaluated += 1
    if evaluated == 0:
        raise EvalRefused(
            f"no window to evaluate: every anchor of the {len(episodes)} validation episode(s) is too short for the "
            f"horizon (an anchor needs {store.window.min_frames} frames from itself to the episode end); "
            f"{skipped} skipped"
        )

    report: dict[str, Any] = {
        "meta": {
            "checkpoint": str(args.checkpoint),
            "config": cfg.name,
            "vae_source": info.vae_source,
            "dataset": str(store.root),
            "split": args.split,
            "episodes": [e.id for e in episodes],
            "windows_evaluated": evaluated,
            "windows_skipped_short": skipped,
            "windows": per_episode_windows,
            "stride": int(args.stride),
            "num_steps": num_steps,
            "noise_scale": args.noise_scale,
            "seed": seed,
            "wm_memory": args.wm_memory if args.world_model else None,
            "untrained_seed": None if args.no_untrained else int(args.untrained_seed),
            "task": args.task,
            "cameras": cams,
            "hands": list(lay.hands),
            "chunk_len": lay.chunk_len,
            "norm_stats_source": stats_src,
            "device": str(model.device),
            "definitions": {
                "contact_threshold_px": M.CONTACT_THRESHOLD_PX,
                "horizon_windows": [M.window_label(a, b) for a, b in M.horizon_windows(lay.chunk_len)],
                "psnr_cap_db": M.PSNR_CAP_DB,
                "ssim": {"window": M.SSIM_WINDOW, "sigma": M.SSIM_SIGMA, "k1": M.SSIM_K1, "k2": M.SSIM_K2},
                "where": "dextacwam_ros/eval/metrics.py module docstring",
            },
            "notes": notes,
            "not_applicable": not_applicable,
        },
        "actions": {k: a.summary() for k, a in acc.items()},
    }
    if wm_acc is not None:
        report["world_model"] = _world_model_summary(wm_acc)
    if tac_acc is not None:
        report["tactile_encoder"] = _tactile_summary(tac_acc)
    report["meta"]["wall_s"] = round(time.perf_counter() - t_start, 3)
    if args.out:
        write_report(args.out, report, figures=not args.no_figures)
    return report


def _world_model_summary(acc: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {"latent": {g: a.summary() for g, a in acc["latent"].items() if a.nmse}}
    if acc.get("contact"):
        out["contact_flow_space"] = {k: c.scores() for k, c in acc["contact"].items()}
    vid: dict[str, Any] = {}
    for metric in ("psnr", "ssim"):
        per_ep = {k: M.episode_means(v[metric], v["episode"]) for k, v in acc["video"].items()}
        per_view = {
            k: {
                cam: float(np.mean([x for x, c in zip(v[metric], v["view"], strict=True) if c == cam]))
                for cam in sorted(set(v["view"]))
            }
            for k, v in acc["video"].items()
        }
        vid[metric] = {
            "per_view": per_view,
            "per_episode": per_ep,
            "paired_model_minus_copy_last": M.paired_difference(per_ep["model"], per_ep["copy_last"]),
        }
    out["video"] = vid
    return out


def _tactile_summary(acc: dict[Any, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for T in (1, 9):
        post = acc[T]["post"].scores()
        pre = acc[T]["pre"].scores() if not acc.get("no_pre_head") else None
        out[f"@{T}"] = {
            "post_fusion": post,
            "pre_fusion": pre,
            "retention": M.retention(post["recall_mean"], pre["recall_mean"]) if pre else float("nan"),
            "retention_authors": M.retention(post["recall_mean_authors"], pre["recall_mean_authors"])
            if pre
            else float("nan"),
        }
    out["clip_frames"] = "consecutive frames t .. t + T - 1 at the 30 Hz frame rate"
    return out


# ---- command line ----------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dextacwam-eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--checkpoint", required=True, help="model.safetensors (dextacwam_ros checkpoint)")
    p.add_argument("--dataset", required=True, help="dataset directory built by dextacwam-dataset")
    p.add_argument("--split", default="val", choices=("val", "train", "all"), help="only 'val' is evaluated (default)")
    p.add_argument("--out", default="eval_out", help="output directory (report.json, summary.md, PNG figures)")
    p.add_argument("--episodes", type=int, default=None, help="evaluate the first N validation episodes")
    p.add_argument("--num-steps", type=int, default=None, help="denoising steps (default: the checkpoint's inference)")
    p.add_argument("--noise-scale", type=float, default=1.0, help="initial action noise scale (1: sample the flow)")
    p.add_argument("--stride", type=int, default=None, help="frames between anchors (default: the chunk length, 54)")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: the checkpoint's inference seed)")
    p.add_argument("--untrained-seed", type=int, default=0, help="init seed of the untrained baseline model")
    p.add_argument("--no-untrained", action="store_true", help="skip the untrained-model baseline")
    p.add_argument("--task", type=int, default=0, help="task id fed to the world model")
    p.add_argument("--cameras", nargs="+", default=None, help="camera views in model order (default: dataset order)")
    p.add_argument("--config", default=None, help="refuse the checkpoint unless its config matches this config")
    p.add_argument("--train-dataset", default=None, help="refuse if a validation bag is a training bag of this dataset")
    p.add_argument(
        "--world-model", action="store_true", help="also score world-model rollouts (latent, contact, video)"
    )
    p.add_argument(
        "--wm-memory",
        default="deploy",
        choices=("deploy", "true"),
        help="world-model memory slots: as deployed (default), or the stage-2 training layout (true future in)",
    )
    p.add_argument("--tactile", action="store_true", help="also score stage-1 contact recall @1 / @9 and retention")
    p.add_argument("--no-figures", action="store_true", help="do not write PNG figures")
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda, cuda:1, ...)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        report = evaluate(args)
    except (EvalError, ModelError, DatasetError, RolloutError) as exc:
        print(f"dextacwam-eval: {exc}", file=sys.stderr)
        return 2
    m = report["meta"]
    print(
        f"dextacwam-eval: {m['windows_evaluated']} window(s) of {len(m['episodes'])} episode(s) evaluated, "
        f"{m['windows_skipped_short']} skipped (too short); report in {args.out}"
    )
    return 0
