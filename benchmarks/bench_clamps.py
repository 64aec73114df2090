"""Demo bag through the whole stack: the seeded (untrained) model, the shipped model, and the shipped model with a
short chunk-switch blend, interleaved.

    python -m benchmarks.bench_clamps [--bag bags/demo] [--repeats 2] [--candidate NAME=PATH ...] [--no-write]

Prints and records the executor's clamped-tick share (ticks where a per-tick limit cut the command), idle ticks
and obs->chunk latency of each configuration, from the bring-up's reports. Target: the shipped model's clamped
share under 10 %. `--candidate NAME=PATH` adds another checkpoint as configured (e.g. a recipe variant, before it
replaces the shipped model).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.report import DOCS, write_section
from dextacwam_ros.core.executor import ExecutorParams

ROOT = Path(__file__).resolve().parents[1]


def run(bag: Path, out: Path, checkpoint: str, domain: int, params: tuple[str, ...] = ()) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    rep = out / "report.json"
    cmd = [sys.executable, "-m", "dextacwam_ros.bringup", "--bag", str(bag), "--report", str(rep),
           "--log-dir", str(out / "logs"), "--domain-id", str(domain)]
    if checkpoint:
        cmd += ["--checkpoint", checkpoint]
    for p in params:
        cmd += ["-p", p]
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT)
    if r.returncode != 0 or not rep.exists():
        raise SystemExit(f"bring-up failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-2000:]}")
    d = json.loads(rep.read_text())
    d["wall_s"] = round(time.monotonic() - t0, 1)
    return d


def counts(d: dict) -> dict[str, float]:
    """One run's figures. The share is over the executor's own ticks from the first chunk on (its counters):
    the bring-up's command subscriber (`run.commands`, shown beside it) can miss messages on a loaded machine."""
    s, r = d["summary"], d["run"]
    ex = d["nodes"]["executor_node"]
    ticks = int(float(ex["executor.ticks"])) - int(float(ex["executor.ticks_before_first_chunk"]))
    return {"ticks": ticks, "commands": int(r["commands"]), "clamped": int(s["clamped_ticks"] or 0),
            "idle": int(s["idle_ticks"] or 0), "p50": s.get("obs_to_chunk_ms.p50")}


def row(name: str, runs: list[dict[str, float]]) -> tuple[str, float]:
    """Pooled over the repeats (clamped ticks / ticks), with each run's share beside it."""
    ticks = sum(r["ticks"] for r in runs)
    clamped = sum(r["clamped"] for r in runs)
    share = 100 * clamped / max(ticks, 1)
    each = ", ".join(f"{100 * r['clamped'] / max(r['ticks'], 1):.1f}" for r in runs)
    lat = [r["p50"] for r in runs if r["p50"] is not None]
    p50 = f"{float(np.median(lat)):.0f}" if lat else "n/a"
    text = (f"| {name} | {ticks} | {sum(r['commands'] for r in runs)} | {clamped} ({share:.1f} %) | {each} | "
            f"{sum(r['idle'] for r in runs)} | {p50} |")
    return text, share


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, default=ROOT / "bags" / "demo")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_clamps")
    ap.add_argument("--candidate", action="append", default=[], metavar="NAME=PATH",
                    help="another checkpoint, run as configured after the shipped model")
    ap.add_argument("--repeats", type=int, default=2, help="runs per configuration, interleaved (the demo's "
                    "clamped share moves with the machine's load from run to run)")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    cands = [c.partition("=")[::2] for c in a.candidate]
    if any(not path for _, path in cands):
        raise SystemExit(f"--candidate: expected NAME=PATH, got {a.candidate}")
    short_blend = 5
    configs = [
        ("seeded (untrained), `--checkpoint none`, noise_scale 1", "none", ("inference_node:noise_scale:=1.0",)),
        ("shipped model, noise_scale 1 (sampling the flow)", "", ("inference_node:noise_scale:=1.0",)),
        (f"shipped model, `blend_steps` {short_blend}", "", (f"executor_node:blend_steps:={short_blend}",)),
        ("shipped model, as configured (`params/stack.yaml`)", "", ()),
        *[(f"candidate {name} (`{path}`), as configured", path, ()) for name, path in cands],
    ]
    results: list[list[dict[str, float]]] = [[] for _ in configs]
    for rep in range(max(1, a.repeats)):
        for i, (_, ckpt, params) in enumerate(configs):
            results[i].append(counts(run(a.bag, a.out / f"c{i}_r{rep}", ckpt, 41 + i, params)))
    rows = [row(name, res) for (name, _, _), res in zip(configs, results, strict=True)]
    shares = [sh for _, sh in rows]
    load = os.getloadavg()[0]
    text = "\n".join([
        "## Demo: seeded vs shipped model (clamped ticks)",
        "",
        f"Generated by `python -m benchmarks.bench_clamps --repeats {a.repeats}"
        f"{''.join(f' --candidate {c}' for c in a.candidate)}`: `{a.bag.name}` bag through all nodes, every "
        f"configuration {a.repeats}x, interleaved, on this machine (load average {load:.2f} at the end). A clamped "
        "tick is one where the executor's per-tick limits cut the command; the share is over the executor's ticks "
        "from its first chunk on, pooled over the runs, each run's share beside it. The shipped executor blends a "
        f"chunk switch over {ExecutorParams().blend_steps} ticks (`blend_steps`); the `blend_steps` "
        f"{short_blend} row shows the same model with a short blend.",
        "",
        "| configuration | executor ticks from the first chunk | commands received | clamped ticks (pooled) "
        "| per run (%) | idle ticks | obs -> chunk p50 (ms, median of runs) |",
        "|---|---|---|---|---|---|---|",
        *[r for r, _ in rows],
        "",
        f"Clamped share: {shares[0]:.1f} % seeded vs {shares[1]:.1f} % shipped sampling at noise 1 vs "
        f"{shares[2]:.1f} % shipped with `blend_steps` {short_blend} vs {shares[3]:.1f} % shipped as configured"
        + "".join(f" vs {sh:.1f} % candidate {name}" for (name, _), sh in zip(cands, shares[4:], strict=True))
        + f" (target: under 10 %: **{'met' if shares[3] < 10 else 'not met'}** as configured).",
    ])
    print(text)
    if not a.no_write:
        write_section(DOCS / "benchmarks.md", "clamp-bench", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
