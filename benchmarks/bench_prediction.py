"""What publishing the predicted fingertip images costs the chunk path: the demo bag through the stack with
`publish_predicted_tactile` off, on, and off again, back to back in one run.

    python -m benchmarks.bench_prediction [--bag bags/demo] [--no-write]

The rollout runs in the inference node's own worker thread at normal priority, after each chunk is out
(policy/prediction.py), so it should only take the CPU the real-time threads leave; this measures whether the
chunk path (obs -> chunk, the model's compute, the chunk period, idle ticks) changes when it runs. The off run is
repeated after the on run (off, on, off) so that the spread between the two off runs shows the machine's own
drift. Writes the `prediction-bench` section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

from benchmarks.bench_stack import _f, run_once
from benchmarks.report import DOCS, write_section

ROOT = Path(__file__).resolve().parents[1]
ON = ("-p", "inference_node:publish_predicted_tactile:=true")
ROWS = (  # (label, summary key or callable over the report)
    ("obs -> chunk p50 / p95 (ms)",
     lambda r: f"{_f(r['summary']['obs_to_chunk_ms.p50'], 0)} / {_f(r['summary']['obs_to_chunk_ms.p95'], 0)}"),
    ("inference compute p50 (ms)", lambda r: _f(r["summary"]["model_compute_ms.p50"], 0)),
    ("tactile compression compute p50 (ms)", lambda r: _f(r["summary"]["compress_compute_ms.p50"], 0)),
    ("chunks published / period p50 (ms)", lambda r: f"{r['run']['chunks_received']} / {_f(r['run']['chunk_period_ms.p50'], 0)}"),
    ("idle ticks (after warm-up) / commands", lambda r: f"{_f(r['summary']['idle_ticks'], 0)} / {r['run']['commands']}"),
    ("tick jitter p99 (ms)", lambda r: _f(r["summary"]["tick_jitter_ms.p99"], 2)),
    ("rollouts / predicted images published / chunks dropped while busy",
     lambda r: " / ".join(_node(r, "inference_node", k) for k in
                          ("predicted_tactile.rollouts", "predicted_tactile.images_published", "predicted_tactile.dropped_busy"))),
    ("rollout p50 / decode p50 (ms)",
     lambda r: f"{_node(r, 'inference_node', 'predicted_tactile_rollout_ms.p50')} / "
               f"{_node(r, 'inference_node', 'predicted_tactile_decode_ms.p50')}"),
    ("inference_node CPU % of one core / peak RSS MB",
     lambda r: f"{r.get('processes', {}).get('inference_node', {}).get('cpu_pct', 'n/a')} / "
               f"{r.get('processes', {}).get('inference_node', {}).get('rss_peak_mb', 'n/a')}"),
)


def _node(rep: dict, node: str, key: str) -> str:
    v = rep.get("nodes", {}).get(node, {}).get(key)  # a counter the node never incremented is not reported
    return "n/a" if v is None else str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_prediction", description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, default=ROOT / "bags" / "demo")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_prediction")
    ap.add_argument("--domain-id", type=int, default=91)
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    a = ap.parse_args(argv)
    t0 = time.monotonic()
    runs = {}
    for name, extra in (("off", ()), ("on", ON), ("off again", ())):
        runs[name] = run_once(a.bag, a.out / name.replace(" ", "_"), False, a.domain_id, extra)
        print(f"[bench_prediction] {name}: obs->chunk p50 {runs[name]['summary']['obs_to_chunk_ms.p50']} ms", flush=True)
    p_on = runs["on"]["summary"]["obs_to_chunk_ms.p50"]
    p_off = [runs[k]["summary"]["obs_to_chunk_ms.p50"] for k in ("off", "off again")]
    lines = ["## Predicted fingertip images and the chunk path", "",
             f"`python -m benchmarks.bench_prediction` on {platform.machine()}, {os.cpu_count()} cores, Python "
             f"{platform.python_version()}: bag `{a.bag.name}` through the shipped stack three times back to back, "
             f"`publish_predicted_tactile` off, on, off; {time.monotonic() - t0:.0f} s in all. Load average at the end: "
             f"{os.getloadavg()[0]:.2f}.", "",
             "| figure | off | on | off again |", "|---|---:|---:|---:|"]
    lines += [f"| {label} | {' | '.join(fn(runs[k]) for k in runs)} |" for label, fn in ROWS]
    if p_on is not None and all(v is not None for v in p_off):
        lines += ["", f"obs -> chunk p50 with the prediction on / off: {p_on / p_off[0]:.2f} x the first off run, "
                  f"{p_on / p_off[1]:.2f} x the second (the two off runs differ by {abs(p_off[0] - p_off[1]) / min(p_off):.0%})."]
    text = "\n".join(lines)
    print(text)
    if not a.no_write:
        write_section(DOCS / "benchmarks.md", "prediction-bench", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
