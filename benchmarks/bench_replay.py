"""Replay benchmark: publish lateness of bag_replay at 1x and the highest sustained rate; reader and generator speed.

    python -m benchmarks.bench_replay [--bag bags/demo] [--rates 1,2,4,8,16] [--write-doc]

Each rate runs the real bag_replay node (a separate process, console entry point) against a
subscriber in this process that takes every replayed topic, over Fast DDS LARGE_DATA on localhost.
A rate is "sustained" when the replay keeps its schedule: the last 10 % of messages are published a
median <= 5 ms late (no growing backlog) and p99 lateness <= 10 ms. Delivery to the one Python
subscriber of all 29 topics is reported beside it (that subscriber, not the replay, drops first).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

from benchmarks.report import write_section
from dextacwam_ros import stack
from dextacwam_ros.bagio import open_bag
from dextacwam_ros.ros_env import configure_ros_env

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "benchmarks.md"
HEADING = "## Recordings and replay"
TAG = "replay-bench"


def _run_rate(bag: Path, rate: float, topics: dict[str, str], timeout_s: float) -> dict[str, Any]:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from msg_adapters import RclpyFactory

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("replay_bench_listener", context=ctx)
    received: Counter[str] = Counter()
    lock = threading.Lock()

    def cb(topic: str):
        def _f(_msg: Any) -> None:
            with lock:
                received[topic] += 1
        return _f

    for t, mt in topics.items():
        node.create_subscription(RclpyFactory.msg_class(mt), t, cb(t), QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE),
                                 raw=True)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=False)
    spin.start()
    with tempfile.TemporaryDirectory() as td:
        report = Path(td) / "report.json"
        cmd = [sys.executable, "-m", "dextacwam_ros.nodes.bag_replay", "--ros-args", "-p", f"bag:={bag}",
               "-p", f"rate:={rate}", "-p", f"report_path:={report}", "-p", "start_delay_s:=0.5",
               "-p", "wait_for_subscribers_s:=20.0",
               "-p", "progress_period_s:=1000.0"]
        t0 = time.monotonic()
        env = {**os.environ, **stack.node("bag_replay").priority_env()}  # its real-time priorities, as the bring-up gives them
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, env=env)
        wall = time.monotonic() - t0
        time.sleep(0.5)  # let the last messages arrive
        ex.shutdown()
        spin.join(timeout=3)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if proc.returncode != 0 or not report.exists():
            raise RuntimeError(f"bag_replay failed at rate {rate}: rc {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
        rep = json.loads(report.read_text())
    rep["received"] = sum(received.values())
    rep["missing_per_topic"] = {t: n - received[t] for t, n in rep["per_topic"].items() if received[t] < n}
    rep["wall_s"] = wall
    rep["sustained"] = rep["tail_p50_ms"] <= 5.0 and rep["p99_ms"] <= 10.0  # the publisher keeps the schedule
    return rep


def _reader_speed(bag: Path) -> dict[str, float]:
    t0 = time.perf_counter()
    n = nbytes = 0
    with open_bag(bag) as b:
        for m in b.messages():
            n += 1
            nbytes += len(m.rawdata)
    raw_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    with open_bag(bag) as b:
        for m in b.messages():
            m.decode()
    return {"messages": n, "mbytes": nbytes / 1e6, "raw_s": raw_s, "decode_s": time.perf_counter() - t0}


def _generator_speed() -> float:
    from dextacwam_ros.recorder import make_episode_bag

    with tempfile.TemporaryDirectory() as td:
        t0 = time.perf_counter()
        make_episode_bag(Path(td) / "ep", duration_s=10.0, seed=0)
        return time.perf_counter() - t0


def _touch_vs_head(seeds: tuple[int, ...] = (0, 1, 2)) -> dict[str, float]:
    """How visible contact is: head-image vs tactile change at contact onset; cube area hidden while grasping."""
    import numpy as np

    from dextacwam_ros.layout import load_layout
    from dextacwam_ros.recorder.render_camera import SceneRenderer, head_camera
    from dextacwam_ros.recorder.render_tactile import TactileRenderer
    from dextacwam_ros.recorder.scenario import Episode, draw_params

    lay = load_layout()
    head_d, touch_d, hidden = [], [], []
    for seed in seeds:
        p = draw_params("handover", seed, 10.0, lay)
        ep = Episode(p, lay)
        cam = head_camera((240, 320))
        red = SceneRenderer((240, 320), p.table_rgb, (255, 0, 0), lay.hands)
        blue = SceneRenderer((240, 320), p.table_rgb, (0, 0, 255), lay.hands)
        key = (lay.hands[0], p.grasp_fingers[1])
        tac = TactileRenderer(lay.tactile_native_hw, seed)
        prev, free_px, onset_done = None, None, False
        for k in range(int(10.0 * lay.rate_hz)):
            st = ep.frame(k, lay.rate_hz)
            active = st.contacts[key].active
            if k % 3 and not (active and not onset_done):
                continue
            head = red.render(st, cam).astype(int)
            cube_px = int((np.abs(head - blue.render(st, cam)).sum(-1) > 0).sum())
            free_px = cube_px if free_px is None else free_px
            touch = tac.render(st.contacts[key]).astype(int)
            if active and not onset_done and prev is not None:
                head_d.append(np.abs(head - prev[0]).mean())
                touch_d.append(np.abs(touch - prev[1]).mean())
                onset_done = True
            if active:
                hidden.append(1.0 - cube_px / free_px)
            prev = (head, touch)
    return {"head_change": float(np.mean(head_d)), "touch_change": float(np.mean(touch_d)),
            "hidden_mean": float(np.mean(hidden)), "hidden_max": float(np.max(hidden)), "seeds": len(seeds)}


def _load() -> str:
    try:
        return ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def render(results: list[dict[str, Any]], reader: dict[str, float], gen_s: float, bag: Path, load_before: str, load_after: str,
           touch: dict[str, float]) -> str:
    """The benchmarks.md section."""
    size_mb = sum(f.stat().st_size for f in bag.iterdir()) / 1e6 if bag.is_dir() else bag.stat().st_size / 1e6
    lines = [
        HEADING, "",
        f"Measured by `python -m benchmarks.bench_replay` on `{bag.relative_to(ROOT) if bag.is_relative_to(ROOT) else bag}` "
        f"({size_mb:.1f} MB, {reader['messages']} messages, {reader['mbytes']:.0f} MB of raw CDR: 3 rgb8 240x320 cameras, "
        "10 mono8 240x320 tactile streams, joints, poses, commands, wrenches at 30 Hz). This machine: 2 shared cores, "
        f"**figures taken under concurrent load from other jobs** (load average {load_before} before, {load_after} after). "
        "Lateness = time the message was handed to `publish()` minus its due time on the replay timeline; bag_replay "
        "(defaults: publishing thread at SCHED_FIFO 30) runs as its own process, a subscriber to every topic in another, "
        "Fast DDS LARGE_DATA on localhost.", "",
        "| rate | messages | received | lateness p50 | p99 | max | median of last 10 % | publish() p50 / p99 | wall | sustained |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['rate']:g}x | {r['count']} | {r['received']} | {r['p50_ms']:.2f} ms | {r['p99_ms']:.2f} ms | {r['max_ms']:.1f} ms | "
            f"{r['tail_p50_ms']:.2f} ms | {r['publish_call_p50_ms']:.2f} / {r['publish_call_p99_ms']:.2f} ms | {r['wall_s']:.1f} s | "
            f"{'yes' if r['sustained'] else 'no'} |"
        )
    sustained = [r["rate"] for r in results if r["sustained"]]
    one = next((r for r in results if r["rate"] == 1.0), None)
    lines += [""]
    if one is not None:
        lines.append(f"- 1x: p99 publish lateness **{one['p99_ms']:.2f} ms** "
                     f"(target <= 5 ms: {'met' if one['p99_ms'] <= 5.0 else 'not met'}).")
    lines += [
        f"- Highest sustained rate factor: **{max(sustained):g}x**" if sustained else "- No rate was sustained.",
        "  (sustained = the replay keeps its schedule: median lateness of the last 10 % <= 5 ms and p99 <= 10 ms;",
        "  'received' counts what one Python subscriber of all 29 topics got: reliable keep-last QoS, publisher",
        "  depth 30 (images) / 50, subscriber depth 50; where it is short of 'messages' while the replay keeps its",
        "  schedule, that one subscriber process is the bottleneck; 'wall' includes ~3.5 s of process start and discovery).",
        f"- Reader: all {reader['messages']} messages as raw CDR in {reader['raw_s']:.2f} s "
        f"({reader['mbytes'] / reader['raw_s']:.0f} MB/s); decoded to rosbags dataclasses in {reader['decode_s']:.2f} s.",
        f"- Generator: the 10 s handover episode (300 frames, 240x320 cameras) in **{gen_s:.1f} s** (target <= 30 s).",
        f"- Touch vs head camera ({touch['seeds']} handover seeds, the frame where a grasp finger first touches, against the frame "
        f"before): mean absolute change {touch['head_change']:.3f} gray levels in the head image vs {touch['touch_change']:.2f} in "
        f"that finger's tactile image; while grasping, the hand hides on average {100 * touch['hidden_mean']:.0f} % "
        f"(at most {100 * touch['hidden_max']:.0f} %) of the cube area visible before the reach.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bag", default=str(ROOT / "bags" / "demo"))
    ap.add_argument("--rates", default="1,2,4,8,16")
    ap.add_argument("--write-doc", action="store_true", help="update this section of docs/benchmarks.md")
    args = ap.parse_args(argv)
    configure_ros_env()
    bag = Path(args.bag).resolve()
    load_before = _load()
    with open_bag(bag) as b:
        topics = {t: i.msgtype for t, i in b.topics().items() if t not in b.unknown_topics}
        span_s = b.duration_ns / 1e9
    results = []
    for rate in (float(r) for r in args.rates.split(",")):
        rep = _run_rate(bag, rate, topics, timeout_s=span_s / rate + 60)
        print(f"rate {rate:g}x: p50 {rep['p50_ms']:.2f} ms p99 {rep['p99_ms']:.2f} ms max {rep['max_ms']:.1f} ms "
              f"tail {rep['tail_p50_ms']:.2f} ms received {rep['received']}/{rep['count']} sustained {rep['sustained']} "
              f"missing {rep['missing_per_topic']}", flush=True)
        results.append(rep)
    reader = _reader_speed(bag)
    print(f"reader: {reader}", flush=True)
    gen_s = _generator_speed()
    print(f"generator: 10 s episode in {gen_s:.1f} s", flush=True)
    touch = _touch_vs_head()
    print(f"touch vs head: {touch}", flush=True)
    text = render(results, reader, gen_s, bag, load_before, _load(), touch)
    print(text)
    if args.write_doc:
        write_section(DOC, TAG, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
