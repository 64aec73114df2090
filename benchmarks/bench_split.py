"""The split deployment against the single-domain stack, in one run: what the Zenoh link costs in the stack.

    python -m benchmarks.bench_split [--duration 40] [--no-write]

Three bring-ups back to back on this machine, each a looped replay of the demo bag for --duration seconds:
- single: every node on one ROS domain (`dextacwam-stack --bag bags/demo`);
- split raw: `--split gpu` and `--split robot` on two domains, joined only by their zenoh_bridge processes
  over Zenoh TCP on localhost, images as raw CDR;
- split compressed: the same with `--compress-images` (JPEG for cameras, PNG for the fingertip stacks).
Per mode: obs->chunk p50 / p95 and its difference to single, the executor's idle ticks and refused chunks,
the bridges' per-class wire latency (sender's put to receiver's publish, p50 / p99) and the bytes per second
crossing the link in each direction; and what a 1 GbE link would add per message at those sizes. Both halves
share the 2 cores here, so the split modes also pay for two extra processes; localhost adds no network time.
Writes the `split-bench` section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.report import DOCS, write_section
from dextacwam_ros.bridge.config import free_local_port

ROOT = Path(__file__).resolve().parents[1]
TAG = "split-bench"
GBE_BYTES_S = 125e6  # 1 Gbit/s of payload, no framing
CLASSES = ("image", "state", "chunk", "status")


def _bringup(*args: str) -> list[str]:
    return [sys.executable, "-m", "dextacwam_ros.bringup", *args]


def run_mode(mode: str, out: Path, bag: Path, duration: float, domain: int) -> dict:
    """One bring-up (two for the split modes); returns the robot side's report plus wall times."""
    out.mkdir(parents=True, exist_ok=True)
    report = out / "report.json"
    replay = ["--bag", str(bag), "--loop", "--duration", f"{duration:g}", "--report", str(report)]
    gpu = None
    t0 = time.monotonic()
    if mode == "single":
        robot_cmd = _bringup(*replay, "--domain-id", str(domain), "--log-dir", str(out / "logs"))
    else:
        port, extra = free_local_port(), (["--compress-images"] if mode == "split compressed" else [])
        gpu = subprocess.Popen(_bringup("--split", "gpu", "--domain-id", str(domain + 1), "--log-dir", str(out / "gpu"),
                                        "--zenoh-connect", f"tcp/127.0.0.1:{port}", *extra),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        robot_cmd = _bringup("--split", "robot", *replay, "--domain-id", str(domain), "--log-dir", str(out / "robot"),
                             "--zenoh-listen", f"tcp/127.0.0.1:{port}", *extra)
    try:
        r = subprocess.run(robot_cmd, capture_output=True, text=True, timeout=duration + 400)
    finally:
        if gpu is not None:
            gpu.send_signal(signal.SIGINT)
            try:
                gpu.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                gpu.kill()
    if r.returncode != 0 or not report.exists():
        raise SystemExit(f"{mode}: bring-up failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-2000:]}")
    rep = json.loads(report.read_text())
    rep["wall_s"] = round(time.monotonic() - t0, 1)
    return rep


def _num(d: dict, key: str) -> float | None:
    v = d.get(key)
    try:
        return None if v in (None, "") else float(v)
    except (TypeError, ValueError):
        return None


def figures(rep: dict, duration: float) -> dict:
    """The figures of one mode from its robot-side report (ROS-free: the report's JSON only)."""
    s, nodes = rep["summary"], rep["nodes"]
    ex = nodes.get("executor_node", {})
    f = {"obs_to_chunk_p50": s.get("obs_to_chunk_ms.p50"), "obs_to_chunk_p95": s.get("obs_to_chunk_ms.p95"),
         "chunks": rep["run"]["chunks_received"], "commands": rep["run"]["commands"],
         "idle_ticks": s.get("idle_ticks"), "too_old": _num(ex, "rejected.TOO_OLD") or 0.0}
    robot, gpu = nodes.get("zenoh_bridge_robot"), nodes.get("zenoh_bridge_gpu")
    if robot is None or gpu is None:
        return f
    # robot -> GPU is what the robot's bridge sent; GPU -> robot what the GPU's sent (forwarded over the link)
    f["up_bytes_s"] = (_num(robot, "bytes_sent") or 0.0) / duration
    f["down_bytes_s"] = (_num(gpu, "bytes_sent") or 0.0) / duration
    f["up_kb_per_msg"] = _num(robot, "sent_kb.mean")
    f["down_kb_per_msg"] = _num(gpu, "sent_kb.mean")
    for cls in CLASSES:  # received on the robot side: chunks, status; on the GPU side: images, state
        for side in (robot, gpu):
            if _num(side, f"wire_ms.{cls}.count"):
                f[f"wire_{cls}"] = (_num(side, f"wire_ms.{cls}.p50"), _num(side, f"wire_ms.{cls}.p99"))
    f["encode_ms_p50"] = _num(robot, "encode_ms.p50")
    f["decode_ms_p50"] = _num(gpu, "decode_ms.p50")
    return f


def _ms(v: float | None, nd: int = 1) -> str:
    return "n/a" if v is None else f"{v:.{nd}f}"


def render(res: dict[str, dict], duration: float) -> str:
    modes = list(res)
    base = res["single"]["obs_to_chunk_p50"]

    def row(name: str, fn) -> str:
        return f"| {name} | " + " | ".join(fn(res[m]) for m in modes) + " |"

    def delta(f: dict) -> str:
        v = f["obs_to_chunk_p50"]
        return "n/a" if v is None or base is None else f"{v - base:+.0f} ({v / base:.2f}x)"

    def wire(cls: str):
        return lambda f: "-" if f"wire_{cls}" not in f else f"{_ms(f[f'wire_{cls}'][0], 2)} / {_ms(f[f'wire_{cls}'][1], 2)}"

    def rate(key: str):
        return lambda f: "-" if key not in f else f"{f[key] / 1e6:.2f} MB/s ({100 * f[key] / GBE_BYTES_S:.1f} % of 1 GbE)"

    lines = ["## Split deployment against the single-domain stack", "",
             f"`python -m benchmarks.bench_split --duration {duration:g}` on {platform.machine()}, {os.cpu_count()} cores, "
             f"Python {platform.python_version()}: the demo bag looped for {duration:g} s per mode, the three modes back "
             f"to back in one run. Both halves of the split share this machine's cores (two bridge processes more than "
             f"the single stack) and the link is localhost: no network time. Load average at the end: "
             f"{os.getloadavg()[0]:.2f}.", "",
             "| figure | " + " | ".join(modes) + " |", "|---|" + "---:|" * len(modes),
             row("obs -> chunk p50 / p95 (ms)", lambda f: f"{_ms(f['obs_to_chunk_p50'], 0)} / {_ms(f['obs_to_chunk_p95'], 0)}"),
             row("obs -> chunk p50 against single (ms)", delta),
             row("chunks / commands", lambda f: f"{f['chunks']} / {f['commands']}"),
             row("idle ticks / chunks refused as too old", lambda f: f"{_ms(f['idle_ticks'], 0)} / {f['too_old']:.0f}"),
             row("wire p50 / p99 (ms): camera and fingertip images", wire("image")),
             row("wire p50 / p99 (ms): joint states and poses", wire("state")),
             row("wire p50 / p99 (ms): chunks", wire("chunk")),
             row("wire p50 / p99 (ms): diagnostics and latency", wire("status")),
             row("image encode / decode p50 (ms)", lambda f: "-" if "up_bytes_s" not in f else
                 f"{_ms(f['encode_ms_p50'], 2)} / {_ms(f['decode_ms_p50'], 2)}"),
             row("robot -> GPU", rate("up_bytes_s")),
             row("GPU -> robot", rate("down_bytes_s")),
             row("mean message robot -> GPU / GPU -> robot (KiB)", lambda f: "-" if "up_bytes_s" not in f else
                 f"{_ms(f['up_kb_per_msg'])} / {_ms(f['down_kb_per_msg'])}"),
             row("1 GbE serialisation of a mean robot -> GPU message (ms)", lambda f: "-" if not f.get("up_kb_per_msg") else
                 f"{f['up_kb_per_msg'] * 1024 / GBE_BYTES_S * 1e3:.2f}"),
             ""]
    images = [res[m].get("wire_image") for m in modes if res[m].get("wire_image")]
    if images:
        worst = max(p50 for p50, _ in images if p50 is not None)
        lines += [f"Target: loopback overhead <= 2 ms p50 per message at model resolution. Image wire p50 here: "
                  f"{', '.join(_ms(p, 2) for p, _ in images)} ms: {'met' if worst <= 2.0 else 'NOT met'} (on a 2-core machine "
                  f"that also runs the model; the bridge alone, without the stack, is in docs/remote.md)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, default=ROOT / "bags" / "demo")
    ap.add_argument("--duration", type=float, default=40.0, help="seconds of looped replay per mode")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_split")
    ap.add_argument("--domain-id", type=int, default=94, help="single and robot side; the GPU side takes the next one")
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    a = ap.parse_args(argv)
    res = {}
    for mode in ("single", "split raw", "split compressed"):
        rep = run_mode(mode, a.out / mode.replace(" ", "_"), a.bag, a.duration, a.domain_id)
        res[mode] = figures(rep, a.duration)
        print(f"{mode}: {json.dumps(res[mode])}", flush=True)
    text = render(res, a.duration)
    print(text)
    if not a.no_write:
        write_section(DOCS / "benchmarks.md", TAG, text)
        print(f"wrote {DOCS / 'benchmarks.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
