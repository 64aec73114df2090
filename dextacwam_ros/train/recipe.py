"""dextacwam-train-recipe: one command from nothing to a trained checkpoint (episodes -> dataset -> stages 0-3).

    dextacwam-train-recipe params/train_tiny_head.yaml --run-dir runs/tiny_head [--out models/X.safetensors]

Every step is resumable: episodes and the dataset are reused when present, each stage resumes from its
latest checkpoint (`run_stage(resume="auto")`), the latent cache is rebuilt only when missing. The recipe
writes RUN/recipe_report.json with the wall time and figures of every step, and the final checkpoint (the
config and normalisation stats embedded, weights in bfloat16) where --out says. A vision-only model config
(tactile_mode "none") runs the same steps without stage 1 (`steps.stage1`: skipped, with the reason); stage 0
still trains the VAE on camera and fingertip frames, so every variant of an ablation encodes its cameras with
the same VAE.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from safetensors.torch import save_file

from dextacwam_ros.dataset import BuildParams, DatasetStore, build_dataset
from dextacwam_ros.model import build_model, load_model_config
from dextacwam_ros.model.checkpoint import FORMAT, MODEL_PREFIX, STATS_PREFIX
from dextacwam_ros.model.vae import encode_mode
from dextacwam_ros.train import stages as st
from dextacwam_ros.train.engine import StageSpec, run_stage
from dextacwam_ros.train.errors import TrainConfigError
from dextacwam_ros.train.metrics import peak_rss_mib
from dextacwam_ros.train.optim import OptimConfig

log = logging.getLogger(__name__)
# Why a vision-only model (tactile_mode "none") has no stage 1; recorded in recipe_report.json (steps.stage1).
STAGE1_SKIPPED = ("tactile_mode 'none': the model has no tactile views, so no gray->RGB adapter and no compressor "
                  "to train")


@dataclass
class StageCfg:
    steps: int
    batch_size: int
    lr: float
    weight_decay: float
    grad_clip: float | None = 1.0
    warmup_steps: int = 1000
    warmup_fraction: float = 0.1
    # stage 3 only: clip the normalised action targets to +-this (None: off); see stages.clip_targets
    target_clip: float | None = None


def _stage(d: dict[str, Any], where: str) -> StageCfg:
    try:
        sc = StageCfg(**d)
    except TypeError as exc:
        raise TrainConfigError(f"{where}: {exc}") from None
    if sc.target_clip is not None and (where != "stage3" or not sc.target_clip > 0):
        raise TrainConfigError(f"{where}: target_clip {sc.target_clip!r}: only stage3 has action targets to clip, "
                               "and the clip must be > 0 (or null for none)")
    return sc


def _make_bag(args: tuple[str, str, float, int, tuple[int, int] | None]) -> str:
    from dextacwam_ros.recorder.episode import make_episode_bag

    out, task, duration, seed, camera_hw = args
    size = {"camera_hw": camera_hw} if camera_hw else {}  # else the recorder's own default
    make_episode_bag(Path(out), task=task, duration_s=duration, seed=seed, progress=False, **size)
    return out


def _make_sim_bag(args: tuple[str, str, float, int, tuple[int, int] | None]) -> str:
    """One sim expert episode (dextacwam-sim-record's); an episode the expert did not finish successfully goes
    to failed/ next to the others (as dextacwam-sim-record keeps it out of the training bags)."""
    from dextacwam_ros.sim.record import record_episode

    out, task, duration, seed, camera_hw = args
    ep = record_episode(Path(out), task=task, seed=seed, max_duration_s=duration, camera_hw=camera_hw or (240, 320),
                        overwrite=True)
    if ep.success and ep.expert_done and not ep.blowup:
        return out
    failed = Path(out).parent / "failed" / Path(out).name
    failed.parent.mkdir(parents=True, exist_ok=True)
    if failed.exists():
        shutil.rmtree(failed)
    shutil.move(out, failed)
    return f"{out}: the expert failed (success {ep.success}, done {ep.expert_done}, blow-up {ep.blowup}): {failed}"


EPISODE_SOURCES = ("recorder", "sim")


def episode_dir(root: Path, seed: int) -> Path:
    return root / f"ep_{seed:05d}"


def episode_done(root: Path, seed: int) -> bool:
    """The seed's episode was written: as a training bag, or (a sim episode the expert failed) under failed/."""
    return any((d / "metadata.yaml").is_file() for d in (episode_dir(root, seed), episode_dir(root / "failed", seed)))


def generate_episodes(root: Path, cfg: dict[str, Any], workers: int) -> list[Path]:
    """Episodes with seeds seed0 .. seed0+count-1 (disjoint from the demo bag's seed 0), cameras rendered at
    camera_hw (H, W; default: the source's size; the dataset resizes to the model's image size).

    source "recorder" (default): the synthetic recorder's task (handover, handover_touch, wipe), duration_s each.
    source "sim": the MuJoCo robot's scripted expert (dextacwam-sim-record; push, push_hidden, handover), at most duration_s
    each (an episode ends when the expert is done). Episodes the expert failed are kept in failed/ and left
    out of the list returned."""
    seed0, n = int(cfg["seed0"]), int(cfg["count"])
    if seed0 <= 0:
        raise TrainConfigError("episodes.seed0 must be > 0: seed 0 is the bundled demo bag")
    source = str(cfg.get("source", "recorder"))
    if source not in EPISODE_SOURCES:
        raise TrainConfigError(f"episodes.source must be one of {list(EPISODE_SOURCES)}, got {source!r}")
    if source == "sim":
        from dextacwam_ros.sim.config import SIM_TASKS

        task = str(cfg.get("task", "push"))
        if task not in SIM_TASKS:
            raise TrainConfigError(f"episodes.task for source sim must be one of {list(SIM_TASKS)}, got {task!r}")
    else:
        task = str(cfg.get("task", "handover"))
    hw = cfg.get("camera_hw")
    if hw is not None and not (isinstance(hw, (list, tuple)) and len(hw) == 2
                               and all(isinstance(x, int) and x > 0 for x in hw)):
        raise TrainConfigError(f"episodes.camera_hw must be [H, W] (positive integers), got {hw!r}")
    jobs = []
    for i in range(n):
        if not episode_done(root, seed0 + i):
            jobs.append((str(episode_dir(root, seed0 + i)), task, float(cfg["duration_s"]), seed0 + i,
                         (int(hw[0]), int(hw[1])) if hw else None))
    if jobs:
        root.mkdir(parents=True, exist_ok=True)
        with mp.get_context("spawn").Pool(max(1, workers)) as pool:
            for done in pool.imap_unordered(_make_sim_bag if source == "sim" else _make_bag, jobs):
                log.info("episode %s", done)
    return [d for i in range(n) if ((d := episode_dir(root, seed0 + i)) / "metadata.yaml").is_file()]


def _spec(stage: int, sc: StageCfg, trainable: Any, loss_fn: Any, seed: int) -> StageSpec:
    optim = OptimConfig(lr=sc.lr, weight_decay=sc.weight_decay, grad_clip=sc.grad_clip,
                        warmup_steps=sc.warmup_steps, warmup_fraction=sc.warmup_fraction)
    return StageSpec(stage=stage, trainable=trainable, optim=optim, loss_fn=loss_fn, total_steps=sc.steps,
                     checkpoint_every=max(1, sc.steps // 2), log_every=max(1, sc.steps // 20), seed=seed,
                     precision="auto", keep_last=1)


def calibrate_visual_latents(model: Any, store: DatasetStore, n: int = 64) -> None:
    """Per-channel mean/std of camera latents -> the VAE's latents_mean/std (the LTX pipeline's normalisation)."""
    rng = np.random.default_rng(0)
    sampler = st.FrameSampler(store, n, tactile_share=0.0)
    with torch.no_grad():
        z = encode_mode(model.vae, sampler.sample(rng), normalize=False)  # [n, C, 1, h, w]
    mean = z.mean(dim=(0, 2, 3, 4))
    std = z.std(dim=(0, 2, 3, 4)).clamp_min(1e-3)
    model.vae.latents_mean.copy_(mean)
    model.vae.latents_std.copy_(std)


FROZEN_ENCODERS = ("vae.", "gray_to_rgb.", "compressor.")  # their outputs are the stages' cached latents


def save_shipped(path: Path, model: Any, stats: Any, meta_extra: dict[str, str]) -> None:
    """The deployable checkpoint (the nodes load it into their compute dtype), without the stage-1-only pre-fusion
    flow head (flow_pre_head: false), as the authors' stage-2/3 checkpoints. The trained world model and action
    expert are stored in bfloat16; the frozen encoders (VAE, gray->RGB, compressor) stay float32: stages 2 and 3
    learned from latents their float32 weights encoded, and rounding them would feed the deployed model other
    inputs (about 1 % relative, test/test_train_serve_parity.py)."""
    cfg = model.cfg.replace(compressor={"flow_pre_head": False})

    def stored(k: str, v: torch.Tensor) -> torch.Tensor:
        keep = not v.is_floating_point() or k.startswith(FROZEN_ENCODERS)
        return v.detach().to(v.dtype if keep else torch.bfloat16).contiguous()

    tensors = {MODEL_PREFIX + k: stored(k, v) for k, v in model.state_dict().items()
               if not k.startswith("compressor.aux_flow_pre.")}
    for k, a in stats.to_arrays(STATS_PREFIX).items():
        tensors[k] = torch.from_numpy(a.copy())
    meta = {"format": FORMAT, "config": cfg.to_json(), "has_norm_stats": "1",
            "vae_source": "trained by the recipe (stage 0)", **meta_extra}
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata=meta)


def run_recipe(recipe_path: Path, run_dir: Path, out: Path | None, workers: int = 2) -> dict[str, Any]:
    r = yaml.safe_load(Path(recipe_path).read_text())
    torch.set_num_threads(int(r.get("threads", 2)))
    torch.set_flush_denormal(True)
    seed = int(r.get("seed", 0))
    report: dict[str, Any] = {"recipe": str(recipe_path), "seed": seed, "steps": {}}
    old_path = run_dir / "recipe_report.json"
    old = json.loads(old_path.read_text()).get("steps", {}) if old_path.is_file() else {}
    t_all = time.perf_counter()

    def timed(name: str, fn: Any) -> Any:
        """Run and time one step; a stage that was already complete keeps the timing of the run that did it."""
        t0 = time.perf_counter()
        res = fn()
        done_before = getattr(res, "resumed_from", None) is not None and res.resumed_from >= res.step
        if done_before and name in old:
            report["steps"][name] = {**old[name], "reused": True}
        else:
            report["steps"][name] = {"wall_s": round(time.perf_counter() - t0, 1),
                                     "peak_rss_mib": round(peak_rss_mib(), 1)}
        log.info("%s: %.1f s", name, report["steps"][name]["wall_s"])
        return res

    dp = r.get("dataset", {})
    if dp.get("bags"):  # your own recordings: bag paths (relative to the recipe file), no synthetic episodes
        bags = [(Path(recipe_path).parent / b).resolve() for b in dp["bags"]]
    else:
        n_have = sum(episode_done(run_dir / "bags", int(r["episodes"]["seed0"]) + i) for i in range(int(r["episodes"]["count"])))
        if n_have == int(r["episodes"]["count"]) and "episodes" in old:
            report["steps"]["episodes"] = {**old["episodes"], "reused": True}
            bags = generate_episodes(run_dir / "bags", r["episodes"], workers)
        else:
            bags = timed("episodes", lambda: generate_episodes(run_dir / "bags", r["episodes"], workers))
    ds_dir = run_dir / "dataset"
    if (ds_dir / "manifest.json").is_file() and "dataset" in old:
        report["steps"]["dataset"] = {**old["dataset"], "reused": True}
    if not (ds_dir / "manifest.json").is_file():
        params = BuildParams(cameras=tuple(dp.get("cameras", ["head"])), val_fraction=float(dp.get("val_fraction", 0.1)),
                             seed=seed, action_norm=str(dp.get("action_norm", BuildParams.action_norm)))
        timed("dataset", lambda: build_dataset(bags, ds_dir, params, progress=False))
    store = DatasetStore(ds_dir)
    stats = st.norm_stats(store)
    cfg = load_model_config(r["model"])
    model = build_model(cfg, seed=seed)
    model.vae.requires_grad_(True)
    s = {k: _stage(r[k], k) for k in ("stage0", "stage1", "stage2", "stage3")}

    # Stage 0: the VAE as an autoencoder on camera + fingertip frames.
    fs = st.FrameSampler(store, s["stage0"].batch_size)
    timed("stage0", lambda: run_stage(_spec(0, s["stage0"], ["vae"], st.stage0_loss, seed), model,
                                      st.batches(lambda g: {"frames": fs.sample(g)}, seed), run_dir, stats=stats,
                                      progress_bar=False))
    val_frames = st.FrameSampler(store, 32, split="val").sample(np.random.default_rng(1))
    report["stage0_val_psnr_db"] = round(st.psnr(model, val_frames), 2)
    calibrate_visual_latents(model, store)
    model.vae.requires_grad_(False)

    # Stage 1: tactile encoder (gray->RGB, compressor, pose encoder, TimeSformer, flow heads); VAE frozen.
    if cfg.has_tactile:
        ts = st.TactileClipSampler(store, s["stage1"].batch_size)
        timed("stage1", lambda: run_stage(_spec(1, s["stage1"], ["gray_to_rgb", "compressor"], st.stage1_batch_loss,
                                                seed), model, st.batches(ts.sample, seed + 1), run_dir, stats=stats,
                                          progress_bar=False))
    else:
        report["steps"]["stage1"] = {"skipped": True, "reason": STAGE1_SKIPPED}
        log.info("stage1: skipped (%s)", STAGE1_SKIPPED)

    # Latent cache: the frozen VAE and compressor, once per window.
    model.eval()
    stride = int(dp.get("anchor_stride", 6))
    caches = {}
    for split in ("train", "val"):
        path = run_dir / "latents" / f"{split}.safetensors"
        if path.is_file() and f"latent_cache_{split}" in old:
            report["steps"][f"latent_cache_{split}"] = {**old[f"latent_cache_{split}"], "reused": True}
        if not path.is_file():
            timed(f"latent_cache_{split}", lambda p=path, sp=split: st.build_latent_cache(model, store, p, sp, stride,
                                                                                       progress=False))
        caches[split] = st.LatentWindows(path)
    report["windows"] = {k: v.n for k, v in caches.items()}

    # Stage 2: the DiT on visuo-tactile co-denoising; tactile encoder and VAE frozen.
    tr = caches["train"]
    b2 = s["stage2"].batch_size
    timed("stage2", lambda: run_stage(_spec(2, s["stage2"], ["world_model"], st.stage2_loss, seed), model,
                                      st.batches(lambda g: tr.batch(g, b2, "clean_true"), seed + 2), run_dir,
                                      stats=stats, progress_bar=False))
    # Stage 3: DiT + the (still freshly initialised) action expert, action loss only.
    b3 = s["stage3"].batch_size
    c3 = s["stage3"].target_clip
    timed("stage3", lambda: run_stage(_spec(3, s["stage3"], ["world_model", "action_expert"], st.stage3_loss, seed),
                                      model, st.batches(lambda g: st.clip_targets(tr.batch(g, b3, "clean_deploy"), c3),
                                                        seed + 3), run_dir, stats=stats, progress_bar=False))
    model.eval()
    report["val_losses"] = held_out_losses(model, caches["val"], seed, target_clip=c3)
    report["this_invocation_wall_s"] = round(time.perf_counter() - t_all, 1)
    report["total_wall_s"] = round(sum(v.get("wall_s", 0.0) for v in report["steps"].values()), 1)  # every step, once
    report["peak_rss_mib"] = round(peak_rss_mib(), 1)
    if out is not None:
        cmd = " ".join(["dextacwam-train-recipe", str(recipe_path), "--run-dir", str(run_dir), "--out", str(out)])
        meta = {"recipe": str(recipe_path), "command": cmd}
        if not dp.get("bags"):
            e = r["episodes"]
            meta["episode_seeds"] = f"{e['seed0']}..{int(e['seed0']) + int(e['count']) - 1}"
        save_shipped(out, model, stats, meta)
        report["checkpoint"] = str(out)
    (run_dir / "recipe_report.json").write_text(json.dumps(report, indent=2))
    return report


@torch.no_grad()
def held_out_losses(model: Any, val: st.LatentWindows, seed: int, batches: int = 8, size: int = 4,
                    target_clip: float | None = None) -> dict[str, float]:
    """Mean stage-2 and stage-3 losses on validation windows, with noise drawn from a fixed generator; the stage-3
    loss on targets clipped as in training (target_clip)."""
    g = torch.Generator().manual_seed(seed + 99)
    rng = np.random.default_rng(seed + 99)
    wm, act = [], []
    for _ in range(batches):
        wm.append(float(st.stage2_loss(model, val.batch(rng, size, "clean_true"), g, task_dropout=0.0)["total"]))
        act.append(float(st.stage3_loss(model, st.clip_targets(val.batch(rng, size, "clean_deploy"), target_clip), g)["total"]))
    return {"stage2_wm": float(np.mean(wm)), "stage3_act": float(np.mean(act))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="dextacwam-train-recipe", description=__doc__.splitlines()[0])
    ap.add_argument("recipe", type=Path, help="recipe YAML (e.g. params/train_tiny_head.yaml)")
    ap.add_argument("--run-dir", type=Path, required=True)
    ap.add_argument("--out", type=Path, default=None, help="where to write the final checkpoint")
    ap.add_argument("--workers", type=int, default=2, help="recorder processes for the episodes")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    report = run_recipe(args.recipe, args.run_dir, args.out, args.workers)
    json.dump(report, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
