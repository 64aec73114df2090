"""Benchmark: chunk prediction latency (VAE, world-model pass, cached action steps), peak RSS, V=3 vs V=11.

Run: python -m dextacwam_ros.model.bench [--config tiny] [--iters 20] [--threads N]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time

import numpy as np
import torch

from dextacwam_ros.model.config import ModelConfig, load_model_config
from dextacwam_ros.model.dextacwam import DexTacWAM, build_model
from dextacwam_ros.model.observation import Observation
from dextacwam_ros.model.predictor import ChunkPredictor


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far (Linux ru_maxrss is KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def pct(xs: list[float]) -> str:
    a = np.asarray(xs)
    return f"p50 {np.percentile(a, 50):7.1f} ms  p95 {np.percentile(a, 95):7.1f} ms"


def random_obs(cfg: ModelConfig, model: DexTacWAM, frames: torch.Tensor, tactile: torch.Tensor) -> Observation:
    """First-call observation: every memory slot holds the current frame's latent (as at deployment)."""
    z = model.encode_visual(frames)  # [V_v, C, 1, h, w]
    visual = z.expand(-1, -1, cfg.memory_frames, -1, -1).contiguous()
    return Observation(visual=visual, tactile=tactile, state=torch.zeros(cfg.state_dim), task=0)


def bench_deployment(cfg: ModelConfig, iters: int, warmup: int) -> dict[str, list[float]]:
    """Camera encodes + chunk prediction, and the tactile compressor path (one hand), for cfg as given."""
    model = build_model(cfg, seed=0)
    pred = ChunkPredictor(model)
    g = torch.Generator().manual_seed(0)
    hh, ww = cfg.image_hw
    frames = torch.randint(0, 256, (cfg.num_visual_views, hh, ww, 3), dtype=torch.uint8, generator=g)
    fingers = torch.randint(0, 256, (cfg.fingers_per_hand, hh, ww), dtype=torch.uint8, generator=g)
    pose = torch.zeros(cfg.t_lat, cfg.hand_pose_dim)
    h, w = cfg.latent_hw
    tactile = torch.randn(cfg.num_tactile_views, cfg.latent_channels, cfg.t_lat, h, w, generator=g)
    out: dict[str, list[float]] = {k: [] for k in ("vae_cameras", "world_model", "action_steps", "chunk_total",
                                                   "end_to_end", "tactile_future_encode", "compress")}
    mem = model.encode_tactile_frames(fingers[None].expand(cfg.memory_frames, -1, -1, -1))[:, :, :, 0]
    for i in range(warmup + iters):
        t0 = time.perf_counter()
        obs = random_obs(cfg, model, frames, tactile)
        t1 = time.perf_counter()
        res = pred.predict(obs)
        t2 = time.perf_counter()
        fut = model.encode_tactile_future(fingers)
        t3 = time.perf_counter()
        model.compress(0, torch.cat([mem.permute(1, 2, 0, 3, 4), fut], dim=2), pose)
        t4 = time.perf_counter()
        if i >= warmup:
            out["vae_cameras"].append((t1 - t0) * 1e3)
            out["world_model"].append(res.timings_ms["world_model"])
            out["action_steps"].append(res.timings_ms["action_steps"])
            out["chunk_total"].append(res.timings_ms["total"])
            out["end_to_end"].append((t2 - t0) * 1e3)
            out["tactile_future_encode"].append((t3 - t2) * 1e3)
            out["compress"].append((t4 - t3) * 1e3)
    return out


def bench_views(cfg: ModelConfig, iters: int, warmup: int) -> dict[str, dict[str, list[float]]]:
    """V=3 (head + 2 hand latents, 864 tokens) vs V=11 (head + 10 fingertips, 3168), interleaved in one run."""
    variants = {
        "V=3": cfg.replace(num_visual_views=1, tactile_mode="compressed"),
        "V=11": cfg.replace(num_visual_views=1, tactile_mode="uncompressed"),
    }
    runs = {}
    for name, c in variants.items():
        m = build_model(c, seed=0)
        g = torch.Generator().manual_seed(0)
        h, w = c.latent_hw
        obs = Observation(
            visual=torch.randn(1, c.latent_channels, c.memory_frames, h, w, generator=g),
            tactile=torch.randn(c.num_tactile_views, c.latent_channels, c.t_lat, h, w, generator=g),
            state=torch.zeros(c.state_dim),
            task=0,
        )
        runs[name] = (ChunkPredictor(m), obs, c.num_views * c.tokens_per_view)
    out: dict[str, dict[str, list[float]]] = {n: {"world_model": [], "action_steps": [], "total": []} for n in runs}
    for i in range(warmup + iters):
        for name, (pred, obs, _) in runs.items():
            r = pred.predict(obs)
            if i >= warmup:
                for k in out[name]:
                    out[name][k].append(r.timings_ms[k])
    for name, (_, _, tokens) in runs.items():
        out[name]["tokens"] = [float(tokens)]
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="torch.set_num_threads (0 = leave default)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = load_model_config(args.config)
    print(f"config {cfg.name}; torch {torch.__version__}; threads {torch.get_num_threads()}; "
          f"cpu {platform.processor() or platform.machine()} x{os.cpu_count()}; load avg {os.getloadavg()}")
    print(f"iters {args.iters} (+{args.warmup} warm-up); action steps {cfg.inference.num_steps}")

    dep = bench_deployment(cfg, args.iters, args.warmup)
    print(f"\n[deployment] {cfg.num_visual_views} cameras + {cfg.num_tactile_views} hand latents "
          f"(V={cfg.num_views}, {cfg.num_views * cfg.tokens_per_view} tokens)")
    for k, xs in dep.items():
        print(f"  {k:22s} {pct(xs)}")
    print(f"  peak RSS so far        {peak_rss_mib():7.0f} MiB")

    views = bench_views(cfg, args.iters, args.warmup)
    print("\n[compression] same run, interleaved, head camera only")
    for name, d in views.items():
        print(f"  {name:5s} ({int(d['tokens'][0])} tokens) world_model {pct(d['world_model'])} | "
              f"action_steps {pct(d['action_steps'])} | total {pct(d['total'])}")
    r = np.percentile(views["V=11"]["total"], 50) / np.percentile(views["V=3"]["total"], 50)
    rw = np.percentile(views["V=11"]["world_model"], 50) / np.percentile(views["V=3"]["world_model"], 50)
    print(f"  ratio V=11 / V=3 p50: total {r:.2f}x, world-model pass {rw:.2f}x (paper, RTX 4090 bf16: 1.29x)")
    print(f"  peak RSS (whole run)   {peak_rss_mib():7.0f} MiB")


if __name__ == "__main__":
    main()
