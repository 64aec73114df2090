"""Chunk switches naive vs blend vs rtc with the shipped model on held-out recorder episodes -> docs/benchmarks.md.

    python -m benchmarks.bench_switch [--episodes 1] [--duration-s 10] [--run-dir runs/eval]

A ROS-free simulation of the stack's timing over recorded episodes with the policy in the loop: camera frames and
measured EE poses / hand joints come from the episode's dataset frames (seeds 20000+, never trained on: training
uses 1001+, the demo bag 0; made by the recorder as `benchmarks.results_shipped` makes them); the real
InferenceScheduler decides when to start, the real ChunkPolicy (the inference node's) predicts the chunk from the
frame's observation (`eval.rollout.observation_from_window`, the deployed observation rule), the chunk lands one
latency later and the real ChunkExecutor plays it on a 30 Hz tick grid. The latency is the stack's measured
obs -> chunk (`--latency-ms`, the "Stack" section's p50) plus, for rtc, the guidance's measured extra share of the
action steps applied to the stack's action-step time (`--action-ms`): on this shared 2-core machine a whole-stack
run per policy would cost minutes of wall time per episode and its latency would follow the machine's load, not
the policy. naive and blend play the same plain chunk sequence (they differ only in the executor); rtc has its own.

Figures: the command jump at each chunk switch (the change from the previous tick's command, per-tick clamps off so
the jump is the switch's own; max and p99 over switches) for position (m, worst arm), rotation (rad, worst arm) and
hand (rad, worst joint); the tracking error of the commands (clamps as deployed) against the recorded commanded
trajectory (mean / p95); late chunks (the scheduler's `chunks_late`) and idle ticks; the chunk predictor's compute.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import DOCS, write_section
from dextacwam_ros.core import se3
from dextacwam_ros.core.executor import ChunkExecutor, ExecStatus, ExecutorParams
from dextacwam_ros.core.rtc import MASK_SCHEDULES, RTC_METHODS, RTCParams, SwitchParams, SwitchPolicy
from dextacwam_ros.core.scheduler import InferenceScheduler, SchedulerParams
from dextacwam_ros.layout import Layout, load_layout, resolve_package_file

ROOT = Path(__file__).resolve().parents[1]
SEED0 = 20000


@dataclass
class Landed:
    t_obs_ns: int
    t_land_ns: int
    out: Any  # PolicyOutput
    anchors: np.ndarray  # [n_hands, 4, 4]


@dataclass
class Sequence:
    chunks: list[Landed] = field(default_factory=list)
    late: int = 0
    action_ms: list[float] = field(default_factory=list)
    paired_plain_ms: list[float] = field(default_factory=list)  # plain action steps on the same observation, right after
    world_model_ms: list[float] = field(default_factory=list)
    delays: list[int] = field(default_factory=list)


def measured(ep: Any, lay: Layout, f: int) -> tuple[np.ndarray, np.ndarray]:
    """Measured EE poses [n_hands, 4, 4] and hand joints [n_q] at frame f."""
    st = ep.state(int(f))
    T = np.stack([st[lay.state.slice(f"{h}_ee_pose")].reshape(4, 4) for h in lay.hands])
    q = np.concatenate([st[lay.state.slice(f"{h}_hand_joints")] for h in lay.hands])
    return T, q


def chunk_sequence(policy: Any, full: Any, ep: Any, lay: Layout, n_frames: int, latency_ns: Any,
                   obs_cache: dict[int, Any], paired: bool = False) -> Sequence:
    """Scheduler + policy over the episode's frames; latency_ns(out, plain_action_ms) -> the chunk's obs -> chunk
    latency. paired: also time a plain prediction of the same observation right after each call (the compute
    comparison then shares the machine's load of that moment)."""
    from dextacwam_ros.eval.rollout import observation_from_window

    P = lay.period_ns
    sch = InferenceScheduler(lay, SchedulerParams())
    seq, in_flight, newest_t0 = Sequence(), None, None
    for f in range(n_frames):
        t = f * P
        if in_flight is not None and in_flight.t_land_ns <= t:
            seq.late += int(sch.record_chunk(in_flight.t_obs_ns, in_flight.t_land_ns))
            seq.chunks.append(in_flight)
            newest_t0, in_flight = in_flight.t_obs_ns, None
        if in_flight is None and sch.should_start(t, newest_t0, busy=False):
            if f not in obs_cache:
                obs_cache[f] = observation_from_window(full, ep, f, norm_stats=policy.stats)
            T, _ = measured(ep, lay, f)
            out = policy.predict_chunk(obs_cache[f], t, T, t, sch.latency_estimate_ns() / 1e9)
            seq.action_ms.append(out.timings_ms["action_steps"])
            seq.world_model_ms.append(out.timings_ms["world_model"])
            plain_ms = policy.predictor.predict(obs_cache[f]).timings_ms["action_steps"] if paired else float("nan")
            seq.paired_plain_ms.append(plain_ms)
            if out.rtc is not None and out.rtc.guided:
                seq.delays.append(out.rtc.d)
            in_flight = Landed(t, t + int(latency_ns(out, plain_ms)), out, T)
    return seq


def play(seq: Sequence, ep: Any, lay: Layout, n_frames: int, policy: SwitchPolicy, clamps: bool) -> dict[str, Any]:
    """The executor over the chunk sequence: switch jumps and tracking error against the recorded commands."""
    P = lay.period_ns
    base = ExecutorParams()
    params = base if clamps else dataclasses.replace(base, max_trans_m_per_tick=1e3, max_rot_rad_per_tick=1e3,
                                                     max_hand_rad_per_tick=1e3)
    ex = ChunkExecutor(lay, params, policy)
    ee_target = np.asarray(ep.array("ee_target"))
    hand_target = np.asarray(ep.array("hand_target"))
    phase = P // 3  # ticks between camera frames
    events = [(c.t_land_ns, 0, i) for i, c in enumerate(seq.chunks)]
    events += [(f * P, 1, f) for f in range(n_frames)] + [(f * P + phase, 2, f) for f in range(n_frames - 1)]
    jumps: list[tuple[float, float, float]] = []
    steps: list[float] = []  # position change from the previous tick's command, every tick (worst arm)
    track: list[tuple[float, float, float]] = []
    prev = None
    for t, kind, i in sorted(events):
        if kind == 0:
            c = seq.chunks[i]
            ex.offer(c.out.chunk, dict(zip(lay.hands, c.anchors, strict=True)), t)
        elif kind == 1:
            T, q = measured(ep, lay, i)
            for h_i, h in enumerate(lay.hands):
                ex.set_measured(h, T[h_i], t)
            ex.set_measured_hand_q(q, t)
        else:
            cmd = ex.tick(t)
            if not cmd.has_command or cmd.status not in (ExecStatus.PLAYING, ExecStatus.BLENDING,
                                                          ExecStatus.HOLDING_EXHAUSTED):
                prev = None
                continue
            T = np.stack([cmd.T_ee[h] for h in lay.hands])
            f = min(int(round((t - phase) / P)), n_frames - 1)
            track.append((float(np.linalg.norm(T[:, :3, 3] - ee_target[f, :, :3, 3], axis=-1).max()),
                          float(se3.rotation_angle(np.swapaxes(T[:, :3, :3], -1, -2) @ ee_target[f, :, :3, :3]).max()),
                          float(np.abs(cmd.hand_q - hand_target[f]).mean())))
            if prev is not None and cmd.chunk_id is not None and prev[0] is not None and cmd.chunk_id != prev[0]:
                Tp, qp = prev[1], prev[2]
                jumps.append((float(np.linalg.norm(T[:, :3, 3] - Tp[:, :3, 3], axis=-1).max()),
                              float(se3.rotation_angle(np.swapaxes(Tp[:, :3, :3], -1, -2) @ T[:, :3, :3]).max()),
                              float(np.abs(cmd.hand_q - qp).max())))
            if prev is not None:
                steps.append(float(np.linalg.norm(T[:, :3, 3] - prev[1][:, :3, 3], axis=-1).max()))
            prev = (cmd.chunk_id, T, cmd.hand_q.copy())
    c = ex.counters
    return {"jumps": np.asarray(jumps).reshape(-1, 3), "track": np.asarray(track).reshape(-1, 3),
            "steps": np.asarray(steps).reshape(-1, 1),
            "idle_ticks": c["idle_ticks"], "switches": c["chunk_switches"], "blends": c["blends"],
            "clamped_ticks": c["clamped_ticks"]}


def _q(a: np.ndarray, col: int, q: float) -> float:
    """Percentile q of column col (100: the max); NaN when there is no row."""
    return float(np.percentile(a[:, col], q)) if len(a) else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, default=ROOT / "models" / "dextacwam_tiny_head.safetensors")
    ap.add_argument("--run-dir", type=Path, default=ROOT / "runs" / "eval")
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--duration-s", type=float, default=10.0, help="simulated seconds per episode (<= its length)")
    ap.add_argument("--latency-ms", type=float, default=622.0, help="obs -> chunk of a plain chunk (Stack p50)")
    ap.add_argument("--action-ms", type=float, default=123.0, help="the stack's cached action steps p50 (Stack)")
    ap.add_argument("--beta", type=float, default=RTCParams().beta)
    ap.add_argument("--schedule", default=RTCParams().schedule, choices=MASK_SCHEDULES, help="rtc soft mask schedule")
    ap.add_argument("--no-doc", action="store_true", help="print only; leave docs/benchmarks.md")
    a = ap.parse_args(argv)

    import torch

    from dextacwam_ros.dataset import BuildParams, build_dataset
    from dextacwam_ros.dataset.store import DatasetStore
    from dextacwam_ros.model import load_checkpoint
    from dextacwam_ros.policy.chunk_policy import ChunkPolicy, PolicyParams
    from dextacwam_ros.policy.loading import ModelSource
    from dextacwam_ros.train.recipe import generate_episodes

    torch.set_num_threads(2)
    lay = load_layout()
    ds_dir = a.run_dir / "dataset"
    if not (ds_dir / "manifest.json").is_file():
        bags = generate_episodes(a.run_dir / "bags", {"count": max(a.episodes, 4), "duration_s": 10.0, "seed0": SEED0}, 2)
        build_dataset(bags, ds_dir, BuildParams(cameras=("head",), eval_only=True), progress=False)
    store = DatasetStore(ds_dir)
    src = ModelSource(checkpoint=str(a.checkpoint))
    full = load_checkpoint(str(resolve_package_file(src.checkpoint)))[0]  # the observation encoders (compressor)
    pp = PolicyParams(warmup_runs=0)
    plain = ChunkPolicy(lay, pp, src, ["head"], SwitchParams("blend"))
    # rtc with each method (core.rtc.RTC_METHODS; the first is the default the stack deploys)
    rtcs = {m: ChunkPolicy(lay, pp, src, ["head"], SwitchParams("rtc"), RTCParams(beta=a.beta, method=m, schedule=a.schedule))
            for m in RTC_METHODS}
    lat_ns = int(a.latency_ms * 1e6)
    rows_of = ["naive", "blend", *(f"rtc {m}" for m in RTC_METHODS)]
    res: dict[str, list[dict[str, Any]]] = {r: [] for r in rows_of}
    seqs: dict[str, list[Sequence]] = {"plain": [], **{m: [] for m in RTC_METHODS}}
    t_start = time.perf_counter()
    for ep in store.episodes[: a.episodes]:
        n = min(ep.n_frames, int(a.duration_s * lay.rate_hz))
        cache: dict[int, Any] = {}
        s_plain = chunk_sequence(plain, full, ep, lay, n, lambda out, plain_ms: lat_ns, cache)

        def rtc_latency(out: Any, plain_ms: float) -> int:
            return lat_ns + int(max(0.0, out.timings_ms["action_steps"] / plain_ms - 1.0) * a.action_ms * 1e6)

        seqs["plain"].append(s_plain)
        plays = [("naive", SwitchPolicy.NAIVE, s_plain), ("blend", SwitchPolicy.BLEND, s_plain)]
        for m, pol_m in rtcs.items():
            pol_m.guide.reset()
            seqs[m].append(chunk_sequence(pol_m, full, ep, lay, n, rtc_latency, cache, paired=True))
            plays.append((f"rtc {m}", SwitchPolicy.RTC, seqs[m][-1]))
        for row, pol, seq in plays:
            r = play(seq, ep, lay, n, pol, clamps=False)
            r["track"] = play(seq, ep, lay, n, pol, clamps=True)["track"]
            r["late"] = seq.late
            res[row].append(r)
    wall = time.perf_counter() - t_start

    rows = []
    summary: dict[str, dict[str, float]] = {}
    for pol, runs in res.items():
        j = np.concatenate([r["jumps"] for r in runs])
        tr = np.concatenate([r["track"] for r in runs])
        st = np.concatenate([r["steps"] for r in runs])
        summary[pol] = {"p99_pos": _q(j, 0, 99), "mean_track_pos": float(tr[:, 0].mean()), "max_step": _q(st, 0, 100)}
        rows.append(f"| {pol} | {len(j)} | {_q(j, 0, 100):.4f} / {_q(j, 0, 99):.4f} | {_q(st, 0, 100):.4f} / "
                    f"{_q(st, 0, 99):.4f} | {_q(j, 1, 100):.4f} / "
                    f"{_q(j, 1, 99):.4f} | {_q(j, 2, 100):.4f} / {_q(j, 2, 99):.4f} | {np.mean(tr[:, 0]):.4f} / "
                    f"{_q(tr, 0, 95):.4f} | {tr[:, 1].mean():.4f} / {_q(tr, 1, 95):.4f} | {tr[:, 2].mean():.4f} / "
                    f"{_q(tr, 2, 95):.4f} | {sum(r['late'] for r in runs)} | {sum(r['idle_ticks'] for r in runs)} |")
    dep = f"rtc {RTC_METHODS[0]}"  # the deployed method
    compute = []
    for m in RTC_METHODS:
        pa = np.concatenate([s.paired_plain_ms for s in seqs[m]])  # same observation, same moment
        ra = np.concatenate([s.action_ms for s in seqs[m]])
        compute.append(f"{m} {np.median(ra):.0f} vs {np.median(pa):.0f} (added {np.median(ra - pa):.0f} ms, ratio "
                       f"{np.median(ra / pa):.2f}x)")
    wm = np.concatenate([s.world_model_ms for k in seqs for s in seqs[k]])
    delays = [d for s in seqs[RTC_METHODS[0]] for d in s.delays]
    ratio = summary[dep]["p99_pos"] / summary["naive"]["p99_pos"] if summary["naive"]["p99_pos"] > 0 else float("nan")
    met = ratio <= 0.1 and summary[dep]["mean_track_pos"] <= summary["blend"]["mean_track_pos"]
    eps = [e.id for e in store.episodes[: a.episodes]]
    text = "\n".join([
        "## Chunk switches: naive vs blend vs rtc (shipped model, held-out episodes)",
        "",
        f"Generated by `python -m benchmarks.bench_switch --episodes {a.episodes} --duration-s {a.duration_s:g}"
        f"{'' if a.beta == RTCParams().beta else f' --beta {a.beta:g}'}"
        f"{'' if a.schedule == RTCParams().schedule else f' --schedule {a.schedule}'}`: checkpoint `{a.checkpoint.name}`, "
        f"held-out recorder episodes {eps} of `{ds_dir.relative_to(ROOT) if ds_dir.is_relative_to(ROOT) else ds_dir}` "
        f"(seeds {SEED0}+), {platform.machine()} CPU, {wall:.0f} s wall. A ROS-free simulation with the policy in the "
        f"loop (why and how: the script's docstring): the real scheduler, ChunkPolicy and ChunkExecutor on a 30 Hz "
        f"grid; latency {a.latency_ms:g} ms obs -> chunk (the Stack section's p50) plus, for rtc, its measured extra "
        f"action-step share of {a.action_ms:g} ms; rtc with each method (`rtc.method`, docs/executor.md §14; "
        f"{RTC_METHODS[0]} is the default), mask schedule {a.schedule}, guidance beta {a.beta:g}, d from the scheduler's p90 "
        f"(d used: {min(delays) if delays else '-'}..{max(delays) if delays else '-'} steps).",
        "",
        "Jumps: the command change at the switch tick, per-tick clamps off (the switch's own discontinuity), "
        "max / p99 over switches. Any tick: the same change on every tick that follows a commanding tick (a jump "
        "a method only moves into the chunk shows here). Tracking: commands (clamps as deployed) against the "
        "recorded commanded trajectory, mean / p95 over ticks; hand tracking is the mean over joints.",
        "",
        "| policy | switches | jump pos (m) max / p99 | any tick pos (m) max / p99 | jump rot (rad) max / p99 | "
        "jump hand (rad) max / p99 | track pos (m) | track rot (rad) | track hand (rad) | late chunks | idle ticks |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        *rows,
        "",
        f"Chunk predictor compute on this machine during the run (ms, p50): world model {np.median(wm):.0f}; action "
        f"steps of each rtc call vs a plain prediction of the same observation right after it: {'; '.join(compute)} "
        "(guidance: one VJP through the action expert per step; inpaint: none).",
        "",
        f"Target ({dep}): p99 position jump <= 0.1 x naive with tracking no worse than blend: ratio {ratio:.2f}, "
        f"tracking {summary[dep]['mean_track_pos']:.4f} m vs blend {summary['blend']['mean_track_pos']:.4f} m: "
        f"**{'met' if met else 'not met'}**. Largest change on any tick: {dep} {summary[dep]['max_step']:.4f} m, "
        f"blend {summary['blend']['max_step']:.4f} m, naive {summary['naive']['max_step']:.4f} m.",
    ])
    if not a.no_doc:
        write_section(DOCS / "benchmarks.md", "switch-bench", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
