"""Benchmark: chunk prediction latency (VAE, world-model pass, cached action steps), peak RSS, V=3 vs V=11.

Run: python -m dextacwam_ros.model.bench [--config tiny] [--iters 20] [--threads N] [--dtypes fp32,bf16]
Every variant is measured interleaved (one iteration of each in turn), so ratios share the same load.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
from collections.abc import Callable

import torch

from dextacwam_ros.core.timing import summarize
from dextacwam_ros.model.config import ModelConfig, load_model_config
from dextacwam_ros.model.dextacwam import DexTacWAM, build_model
from dextacwam_ros.model.observation import Observation
from dextacwam_ros.model.predictor import ChunkPredictor

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far (Linux ru_maxrss is KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def p50(xs: list[float]) -> float:
    return summarize(xs, (50.0,))["p50"]


def pct(xs: list[float]) -> str:
    s = summarize(xs, (50.0, 95.0))
    return f"p50 {s['p50']:7.1f} ms  p95 {s['p95']:7.1f} ms"


def deployment_step(cfg: ModelConfig, model: DexTacWAM) -> Callable[[], dict[str, float]]:
    """One inference as the nodes run it: encode current camera frames, predict; and one hand's compressor path."""
    pred = ChunkPredictor(model)
    g = torch.Generator().manual_seed(0)
    hh, ww = cfg.image_hw
    h, w = cfg.latent_hw
    frames = torch.randint(0, 256, (cfg.num_visual_views, hh, ww, 3), dtype=torch.uint8, generator=g)
    fingers = torch.randint(0, 256, (cfg.fingers_per_hand, hh, ww), dtype=torch.uint8, generator=g)
    pose = torch.zeros(cfg.hand_pose_dim)
    tactile = torch.randn(cfg.num_tactile_views, cfg.latent_channels, cfg.t_lat, h, w, generator=g)

    def step() -> dict[str, float]:
        t0 = time.perf_counter()
        z = model.encode_visual(frames)  # first call: every memory slot holds the current frame
        obs = Observation(visual=z.expand(-1, -1, cfg.memory_frames, -1, -1).contiguous(), tactile=tactile,
                          state=torch.zeros(cfg.action_dim), task=0)
        t1 = time.perf_counter()
        c1 = time.process_time()
        res = pred.predict(obs)
        c2 = time.process_time()
        t2 = time.perf_counter()
        mem = model.encode_tactile_frames(fingers[None])[0]  # [5, C, 1, h, w]
        fut = model.encode_tactile_future(fingers)  # [5, C, 2, h, w]: the 9-frame clip
        t3 = time.perf_counter()
        model.compress(0, torch.cat([mem.expand(-1, -1, cfg.memory_frames, -1, -1), fut], dim=2), pose)
        t4 = time.perf_counter()
        return {
            "vae_cameras": (t1 - t0) * 1e3,
            "world_model": res.timings_ms["world_model"],
            "action_steps": res.timings_ms["action_steps"],
            "chunk_total": res.timings_ms["total"],
            "chunk process CPU time / threads": (c2 - c1) * 1e3 / torch.get_num_threads(),
            "end_to_end (vae + chunk)": (t2 - t0) * 1e3,
            "hand: vae frame + 9-frame clip": (t3 - t2) * 1e3,
            "hand: compress": (t4 - t3) * 1e3,
        }

    return step


def views_step(c: ModelConfig, dtype: torch.dtype) -> Callable[[], dict[str, float]]:
    """Chunk prediction only (DiT pass + cached action steps) for config c."""
    pred = ChunkPredictor(build_model(c, seed=0, dtype=dtype))
    g = torch.Generator().manual_seed(0)
    h, w = c.latent_hw
    obs = Observation(
        visual=torch.randn(c.num_visual_views, c.latent_channels, c.memory_frames, h, w, generator=g),
        tactile=torch.randn(c.num_tactile_views, c.latent_channels, c.t_lat, h, w, generator=g),
        state=torch.zeros(c.action_dim),
        task=0,
    )
    return lambda: pred.predict(obs).timings_ms


def run_interleaved(
    steps: dict[str, Callable[[], dict[str, float]]], iters: int, warmup: int
) -> dict[str, dict[str, list[float]]]:
    """Run one iteration of every variant in turn; collect per-variant lists of each timing."""
    out: dict[str, dict[str, list[float]]] = {n: {} for n in steps}
    for i in range(warmup + iters):
        for name, step in steps.items():
            t = step()
            if i >= warmup:
                for k, v in t.items():
                    out[name].setdefault(k, []).append(v)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="torch.set_num_threads (0 = leave default)")
    ap.add_argument("--dtypes", default="fp32,bf16", help="compute dtypes to measure, comma-separated")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    dnames = args.dtypes.split(",")
    cfg = load_model_config(args.config)
    print(f"config {cfg.name}; torch {torch.__version__}; threads {torch.get_num_threads()}; "
          f"cpu {platform.processor() or platform.machine()} x{os.cpu_count()}; load avg {os.getloadavg()}")
    print(f"iters {args.iters} (+{args.warmup} warm-up), variants interleaved; action steps {cfg.inference.num_steps}")

    dep = run_interleaved(
        {d: deployment_step(cfg, build_model(cfg, seed=0, dtype=DTYPES[d])) for d in dnames}, args.iters, args.warmup
    )
    print(f"\n[deployment] {cfg.num_visual_views} cameras + {cfg.num_tactile_views} hand latents "
          f"(V={cfg.num_views}, {cfg.num_views * cfg.tokens_per_view} tokens); VAE always fp32")
    for d in dnames:
        print(f" compute {d}:")
        for k, xs in dep[d].items():
            print(f"  {k:32s} {pct(xs)}")
    print(f"  peak RSS so far                  {peak_rss_mib():7.0f} MiB")

    variants = {}
    for d in dnames:
        for vname, c in (("V=3", cfg.replace(num_visual_views=1, tactile_mode="compressed")),
                         ("V=11", cfg.replace(num_visual_views=1, tactile_mode="uncompressed"))):
            variants[f"{d} {vname} ({c.num_views * c.tokens_per_view} tokens)"] = views_step(c, DTYPES[d])
    views = run_interleaved(variants, args.iters, args.warmup)
    print("\n[compression] head camera + 2 hand latents (V=3) vs head + 10 fingertips (V=11), chunk prediction only")
    for name, d in views.items():
        print(f"  {name:24s} world_model {pct(d['world_model'])} | action_steps {pct(d['action_steps'])} | "
              f"total {pct(d['total'])}")
    names = list(views)
    for i in range(0, len(names), 2):
        a, b = views[names[i]], views[names[i + 1]]
        print(f"  {names[i].split()[0]}: ratio V=11 / V=3 p50 total {p50(b['total']) / p50(a['total']):.2f}x, "
              f"world-model pass {p50(b['world_model']) / p50(a['world_model']):.2f}x (paper, RTX 4090 bf16: 1.29x)")
    print(f"  peak RSS (whole run)             {peak_rss_mib():7.0f} MiB")
    print(f"load avg at the end {os.getloadavg()}")


if __name__ == "__main__":
    main()
