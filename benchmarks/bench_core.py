"""Benchmark of the ROS-free core: per-call cost of the executor path and sync-vs-async idle time.

Run: .venv/bin/python -m benchmarks.bench_core [--write docs/benchmarks.md]
Prints every figure; --write replaces only this benchmark's section of the file (benchmarks.report).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from benchmarks.report import write_section
from dextacwam_ros.core import se3
from dextacwam_ros.core.chunk import Chunk
from dextacwam_ros.core.executor import ChunkExecutor, ExecutorParams
from dextacwam_ros.core.pose_history import PoseHistory
from dextacwam_ros.core.preprocess import tactile_to_model, to_model_image
from dextacwam_ros.core.sync_client import simulate_async, simulate_sync
from dextacwam_ros.core.tactile_health import HandHealth
from dextacwam_ros.core.timing import summarize
from dextacwam_ros.layout import Layout, load_layout

HEADING = "## Core (ROS-free logic)"
TAG = "core-bench"


def _p50_p99_max(a: np.ndarray) -> tuple[float, float, float]:
    s = summarize(a, (50.0, 99.0))
    return s["p50"], s["p99"], s["max"]


def _time_us(fn: Callable[[int], object], n: int) -> tuple[float, float, float]:
    """(p50, p99, max) wall time of fn(i) in microseconds over n calls."""
    out = np.empty(n)
    for i in range(n):
        t = time.perf_counter_ns()
        fn(i)
        out[i] = (time.perf_counter_ns() - t) / 1e3
    return _p50_p99_max(out)


def _chunk(lay: Layout, t0: int, cid: int, rng: np.random.Generator, smooth: bool = True) -> Chunk:
    """smooth: 2 mm / 5 mrad per step plus a small per-chunk offset (no clamping); else random jumps."""
    L, n_q = lay.chunk_len, len(lay.hand_joint_names)
    off = rng.uniform(-0.005, 0.005, 3)
    rel = np.empty((L, len(lay.hands), 4, 4))
    for k in range(L):
        for h in range(len(lay.hands)):
            if smooth:
                rel[k, h] = se3.make_pose(se3.so3_exp(np.array([0.0, 0.0, 0.005 * k])), off + np.array([0.002 * k, 0.0, 0.0]))
            else:
                rel[k, h] = se3.make_pose(se3.so3_exp(rng.uniform(-0.3, 0.3, 3)), rng.uniform(-0.05, 0.05, 3))
    q = 0.5 + 0.002 * np.arange(L)[:, None] + np.zeros((1, n_q)) if smooth else rng.uniform(0.0, 1.0, (L, n_q))
    return Chunk(t0, rel, q, cid, t0)


def bench_calls(lay: Layout) -> list[tuple[str, tuple[float, float, float]]]:
    rng = np.random.default_rng(0)
    P = lay.period_ns
    rows: list[tuple[str, tuple[float, float, float]]] = []
    anchors = {h: np.eye(4) for h in lay.hands}
    chunks = [_chunk(lay, i * 20 * P, i + 1, rng) for i in range(200)]

    ex = ChunkExecutor(lay, ExecutorParams())
    offer_us = _time_us(lambda i: ex.offer(chunks[i], anchors, chunks[i].t0_ns + 5 * P), 200)
    rows.append(("ChunkExecutor.offer (validate + compose 54x2 poses)", offer_us))

    # ticks: a new chunk every 20 ticks -> blends (5 ticks) and plain playing
    for label, smooth in (("", True), (", both arms clamped (random-jump chunks)", False)):
        ex = ChunkExecutor(lay, ExecutorParams())
        for hand in lay.hands:
            ex.set_measured(hand, np.eye(4), 0)
        ex.set_measured_hand_q(np.zeros(len(lay.hand_joint_names)), 0)
        chunks_t = [_chunk(lay, i * 20 * P, i + 1, rng, smooth) for i in range(150)]
        by_status: dict[str, list[float]] = {}
        for i in range(20 * 150):
            if i % 20 == 0:
                ex.offer(chunks_t[i // 20], anchors, i * P)
            t = time.perf_counter_ns()
            c = ex.tick(i * P)
            key = "CLAMPED" if c.clamped else c.status.value
            by_status.setdefault(key, []).append((time.perf_counter_ns() - t) / 1e3)
        for status in ("PLAYING", "BLENDING", "CLAMPED"):
            if status in by_status and (smooth or status == "CLAMPED"):
                a = np.asarray(by_status[status])
                name = f"ChunkExecutor.tick, {status}{label}" if smooth else f"ChunkExecutor.tick{label}"
                rows.append((name, _p50_p99_max(a)))

    h = PoseHistory(max_age_ns=2 * 10**9)
    for k in range(60):
        h.add(k * P, se3.make_pose(se3.so3_exp(np.array([0.0, 0.0, 0.01 * k])), np.array([0.01 * k, 0, 0])))
    rows.append(("PoseHistory.at (interpolated anchor)", _time_us(lambda i: h.at(30 * P + (i % 97) * 10**5, 2 * P), 2000)))

    hh = HandHealth(lay.fingers)
    frames = [rng.integers(0, 255, lay.image_hw, dtype=np.uint8) for _ in range(8)]

    def health(i: int) -> None:
        for f in lay.fingers:
            hh.update(f, i * P, frames[i % 8])

    rows.append(("HandHealth.update, 5 fingers 192x256", _time_us(health, 500)))
    img = rng.integers(0, 255, (1080, 1920, 3), dtype=np.uint8)
    rows.append(("to_model_image 1080x1920 -> 192x256 (INTER_AREA)", _time_us(lambda i: to_model_image(img, lay.image_hw), 100)))
    tac = rng.integers(0, 255, lay.tactile_native_hw, dtype=np.uint8)
    rows.append(("tactile_to_model 240x320 -> 192x256", _time_us(lambda i: tactile_to_model(tac, lay.image_hw), 500)))
    return rows


def bench_idle(lay: Layout) -> list[tuple[str, str, int, int, float, int, int]]:
    """Same latency series through the synchronous client and the async scheduler + executor."""
    rng = np.random.default_rng(1)
    series = {
        "constant 300 ms": [0.3] * 60,
        "uniform 200-600 ms": list(rng.uniform(0.2, 0.6, 60)),
        "tiny-model-like 450 ms +-15 %": list(rng.normal(0.45, 0.0675, 60).clip(0.2, 0.8)),
    }
    rows = []
    for name, lat in series.items():
        s = simulate_sync(lat, lay)
        a = simulate_async(lat, lay, duration_s=s.ticks * lay.period_s)
        rows.append((name, f"{np.mean(lat) * 1e3:.0f}", s.idle_ticks, s.ticks, a.idle_fraction, a.idle_ticks, a.ticks))
    return rows


def render(calls: list[tuple[str, tuple[float, float, float]]], idle: list[tuple[str, str, int, int, float, int, int]]) -> str:
    load = os.getloadavg()
    lines = [
        HEADING,
        "",
        "Measured by `.venv/bin/python -m benchmarks.bench_core --write docs/benchmarks.md` on "
        f"{platform.machine()} ({os.cpu_count()} cores), Python {platform.python_version()}, "
        f"load average {load[0]:.1f} at the end of the run. The machine was shared with other jobs "
        "(concurrent load), so maxima and p99 include their interference.",
        "",
        "Per-call cost of the ROS-free parts the nodes call (wall time, microseconds):",
        "",
        "| call | p50 us | p99 us | max us |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {n} | {a:.0f} | {b:.0f} | {c:.0f} |" for n, (a, b, c) in calls]
    lines += [
        "",
        "Idle (starved) ticks, same latency series, simulated on the 30 Hz tick grid "
        "(`core.sync_client`; the first inference is warm-up in both and not counted). Synchronous = "
        "the authors' client (infer, then play all 54 steps); asynchronous = InferenceScheduler + "
        "ChunkExecutor with default parameters:",
        "",
        "| latency series | mean ms | sync idle ticks | sync ticks | sync idle % | async idle ticks | async ticks |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, mean, si, st, _af, ai, at in idle:
        lines.append(f"| {name} | {mean} | {si} | {st} | {100 * si / st:.1f} | {ai} | {at} |")
    lines += ["", "These are logic costs and a timing simulation; the full-stack figures come from the stack run.", ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--write", type=Path, help="markdown file whose core section is replaced")
    args = ap.parse_args()
    lay = load_layout()
    calls = bench_calls(lay)
    idle = bench_idle(lay)
    section = render(calls, idle)
    print(section)
    if args.write:
        write_section(args.write, TAG, section)


if __name__ == "__main__":
    main()
