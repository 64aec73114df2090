"""Full-stack benchmark: the demo bag through all five nodes, asynchronous vs synchronous, one run.

    python -m benchmarks.bench_stack [--bag bags/demo] [--write docs/benchmarks.md]

Runs the bring-up twice back to back on the same machine — the stack as shipped (asynchronous
inference, latency-matched executor) and the same stack driven synchronously (infer, then play
the whole chunk, as the authors' client does) — and prints/records executor jitter, idle ticks,
observation->chunk latency and its part not spent in model compute, observation->first command,
and CPU / RSS per node.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.report import write_section
from dextacwam_ros.layout import params_dir

ROOT = Path(__file__).resolve().parent.parent
TAG = "stack-bench"


def run_once(bag: Path, out: Path, synchronous: bool, domain: int, extra: tuple[str, ...] = ()) -> dict:
    """One bring-up over the bag (extra: more dextacwam-stack arguments, e.g. ("-p", "node:name:=value"))."""
    out.mkdir(parents=True, exist_ok=True)
    report = out / "report.json"
    cmd = [sys.executable, "-m", "dextacwam_ros.bringup", "--bag", str(bag), "--report", str(report),
           "--log-dir", str(out / "logs"), "--domain-id", str(domain), "--params", str(params_dir() / "stack.yaml"),
           *extra]
    if synchronous:
        cmd.append("--synchronous")
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if r.returncode != 0 or not report.exists():
        raise SystemExit(f"bring-up failed ({r.returncode}):\n{r.stdout[-4000:]}\n{r.stderr[-2000:]}")
    rep = json.loads(report.read_text())
    rep["wall_s"] = round(time.monotonic() - t0, 1)
    return rep


def _f(v: object, nd: int = 1) -> str:
    return "n/a" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def render(a: dict, s: dict, bag: Path) -> str:
    sa, ss = a["summary"], s["summary"]
    ra, rs = a["run"], s["run"]

    def idle_frac(rep: dict) -> str:
        n = rep["run"]["commands"]
        idle = rep["summary"]["idle_ticks"] or 0
        return f"{100.0 * idle / max(n, 1):.1f} %"

    rows = [
        ("executor tick jitter p50 / p99 / max (ms)",
         lambda r: f"{_f(r['summary']['tick_jitter_ms.p50'], 2)} / {_f(r['summary']['tick_jitter_ms.p99'], 2)} / "
                   f"{_f(r['summary']['tick_jitter_ms.max'], 2)}"),
        ("commands published (rate Hz)", lambda r: f"{r['run']['commands']} ({_f(r['run']['command_rate_hz'], 2)})"),
        ("idle (starved) ticks", lambda r: f"{_f(r['summary']['idle_ticks'], 0)} ({idle_frac(r)})"),
        ("holds during warm-up (before the 3rd chunk)", lambda r: _f(r["summary"].get("idle_ticks_warmup"), 0)),
        ("holds after the bag's state stream ended (not idle)", lambda r: _f(r["summary"].get("held_inputs_stopped"), 0)),
        ("chunks published / period p50 (ms)", lambda r: f"{r['run']['chunks_received']} / {_f(r['run']['chunk_period_ms.p50'], 0)}"),
        ("obs -> chunk p50 / p95 (ms), incl. tactile compression",
         lambda r: f"{_f(r['summary']['obs_to_chunk_ms.p50'], 0)} / {_f(r['summary']['obs_to_chunk_ms.p95'], 0)}"),
        ("  request -> latents received p50 (ms): capture wait + compression + transport",
         lambda r: _f(r["summary"].get("request_to_latents_ms.p50"), 0)),
        ("  inference compute p50 (ms): encode + WM + action", lambda r: _f(r["summary"]["model_compute_ms.p50"], 0)),
        ("  after the latents, not model compute p50 (ms)", lambda r: _f(r["summary"].get("non_model_after_latents_ms.p50"), 1)),
        ("  world model / cached action steps / visual encode p50 (ms)",
         lambda r: f"{_f(r['summary']['world_model_ms.p50'], 0)} / {_f(r['summary']['action_steps_ms.p50'], 0)} / "
                   f"{_f(r['summary']['visual_encode_ms.p50'], 0)}"),
        ("  tactile compression compute p50 (ms, both hands)", lambda r: _f(r["summary"]["compress_compute_ms.p50"], 0)),
        ("chunk -> first command p50 (ms)", lambda r: _f(r["summary"]["chunk_to_first_command_ms.p50"], 1)),
        ("obs -> first command p50 (ms)", lambda r: _f(r["summary"]["obs_to_command_ms.p50"], 0)),
        ("skipped steps (latency matching)", lambda r: _f(r["summary"]["skipped_steps"], 0)),
        ("clamped ticks", lambda r: _f(r["summary"]["clamped_ticks"], 0)),
    ]
    lines = ["## Stack: demo bag through all five nodes", "",
             f"`python -m benchmarks.bench_stack` on {platform.machine()}, {os.cpu_count()} cores, Python "
             f"{platform.python_version()}, tiny model config, bag `{bag.name}`; both modes measured back to back in "
             f"one run on the same machine. Load average at the end: {os.getloadavg()[0]:.2f}.", "",
             "| figure | asynchronous (shipped) | synchronous (authors' client) |", "|---|---:|---:|"]
    lines += [f"| {name} | {fn(a)} | {fn(s)} |" for name, fn in rows]
    lines += ["", "CPU and peak RSS per process (asynchronous run):", "", "| process | CPU % of one core | peak RSS MB |",
              "|---|---:|---:|"]
    for n, r in sorted(a.get("processes", {}).items()):
        lines.append(f"| {n} | {r['cpu_pct']} | {r['rss_peak_mb']} |")
    idle_a, idle_s = sa["idle_ticks"] or 0, ss["idle_ticks"] or 0
    warm_a, warm_s = sa.get("idle_ticks_warmup") or 0, ss.get("idle_ticks_warmup") or 0
    lines += ["", f"Idle ticks removed by asynchronous inference: {_f(idle_s, 0)} -> {_f(idle_a, 0)}, and "
              f"{_f(warm_s, 0)} -> {_f(warm_a, 0)} before the 3rd chunk (over {rs['commands']} and {ra['commands']} commands)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, default=ROOT / "bags" / "demo")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_stack")
    ap.add_argument("--write", type=Path, help="update the stack section of this markdown file")
    ap.add_argument("--domain-id", type=int, default=90)
    a = ap.parse_args(argv)
    asy = run_once(a.bag, a.out / "async", False, a.domain_id)
    syn = run_once(a.bag, a.out / "sync", True, a.domain_id)
    text = render(asy, syn, a.bag)
    print(text)
    if a.write:
        write_section(a.write, TAG, text)
        print(f"wrote {a.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
