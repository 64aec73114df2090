"""Lock-step against real time: is an episode the same on a quiet and on a loaded machine?

    python -m benchmarks.bench_lockstep [--episodes 2] [--seed 40] [--max-s 4] [--lockstep 0.3] [--hogs 2]
                                        [--run-dir out/bench_lockstep] [--no-write]

Runs `dextacwam-sim-eval --task push` with the shipped model four times on the same seeds: lock-step
(`--lockstep L`) on the otherwise idle machine and beside `--hogs` busy-looping processes, then on real time
(no lock-step) the same two ways. Each episode writes the SHA-1 of every kept camera frame by its sim frame
number (`frame_digests.json`); two runs of a seed are the same episode where the digests of the frames both
kept agree. Prints per run: wall time per simulated second, obs -> first command (simulated ms), stalls, the
episode's outcome; per seed: how many frames agree between the quiet and the loaded run. Regenerates the
`lockstep-bench` section of docs/benchmarks.md unless --no-write.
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

from benchmarks.report import DOCS, write_section

ROOT = Path(__file__).resolve().parents[1]
SMALL_CAMERA = ["-p", "sim_node:camera_height:=96", "-p", "sim_node:camera_width:=128"]
RUNS = ("lockstep_quiet", "lockstep_loaded", "realtime_quiet", "realtime_loaded")


def hogs(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def run(a: argparse.Namespace) -> None:
    from dextacwam_ros.sim.evaluate import main as sim_eval

    for name in a.runs:
        flags = ["--lockstep", f"{a.lockstep:g}"] if name.startswith("lockstep") else []
        load = hogs(a.hogs) if name.endswith("loaded") else []
        t0 = time.monotonic()
        try:
            sim_eval(["--task", "push", "--episodes", str(a.episodes), "--seed", str(a.seed), "--max-s", str(a.max_s),
                      "--out", str(a.run_dir / name), *flags, *SMALL_CAMERA])
        except Exception as exc:  # noqa: BLE001 - the other runs still go; the section shows what was written
            print(f"[bench_lockstep] {name} failed: {type(exc).__name__}: {exc}", flush=True)
        finally:
            for p in load:
                p.kill()
                p.wait()
        (a.run_dir / name / "bench.json").write_text(json.dumps({"wall_s": round(time.monotonic() - t0, 1),
                                                                 "hogs": len(load), "load_end": os.getloadavg()[0]}))


def episode_values(run_dir: Path, seed: int) -> tuple[dict, dict]:
    ep = run_dir / "episodes" / f"ep_{seed:05d}"
    return json.loads((ep / "latency_values.json").read_text()), json.loads((ep / "frame_digests.json").read_text())


def agreement(d1: dict[str, str], d2: dict[str, str]) -> tuple[int, int, int | None]:
    """(frames both kept, of them identical, the first frame number where they differ or None)."""
    common = sorted(set(d1) & set(d2), key=int)
    diff = [k for k in common if d1[k] != d2[k]]
    return len(common), len(common) - len(diff), (int(diff[0]) if diff else None)


def section(a: argparse.Namespace) -> str:
    reports = {n: json.loads((a.run_dir / n / "report.json").read_text()) for n in RUNS if (a.run_dir / n / "report.json").is_file()}
    bench = {n: json.loads((a.run_dir / n / "bench.json").read_text()) for n in reports if (a.run_dir / n / "bench.json").is_file()}
    if not reports:
        raise SystemExit(f"no report.json under {a.run_dir}/<run>/")
    meta = next(iter(reports.values()))["meta"]
    seeds = meta["seeds"]
    lines = ["## Lock-step against real time (push, shipped model)", "",
             f"`python -m benchmarks.bench_lockstep --episodes {a.episodes} --seed {a.seed} --max-s {a.max_s:g} --lockstep "
             f"{a.lockstep:g} --hogs {a.hogs}` on {platform.machine()}, {os.cpu_count()} cores: `dextacwam-sim-eval --task push` "
             f"(sim seeds {seeds[0]}..{seeds[-1]}, head camera at 96 x 128) with the shipped checkpoint, each run once on the "
             f"otherwise idle machine and once beside {a.hogs} busy-looping processes, lock-step ({a.lockstep * 1e3:.0f} ms) "
             "and real time. An episode's frames are compared by the SHA-1 of each kept camera image (every 10th frame) "
             "with the same sim frame number.", "",
             "| run | seed | status | sim frames | wall s per sim s | obs -> first command, sim ms (p50 / max) | "
             "lock-step stalls | chunks | goal distance (m) | stacks run again (did not come up) |",
             "|---|---:|---|---:|---:|---|---:|---:|---:|---:|"]
    vals: dict[tuple[str, int], tuple[dict, dict]] = {}
    for name, rep in reports.items():
        for ep in rep["episodes"]:
            try:
                v, d = episode_values(a.run_dir / name, ep["seed"])
            except FileNotFoundError:
                continue
            vals[(name, ep["seed"])] = (v, d)
            sim, ex = v.get("sim_node", {}), v.get("executor_node", {})
            frames = int(sim.get("frames", 0))
            rtf = float(sim.get("real_time_factor", "nan"))
            lines.append(f"| {name} | {ep['seed']} | {ep['status']} | {frames} | {1 / rtf if rtf > 0 else float('nan'):.2f} | "
                         f"{float(ex.get('obs_to_command_ms.p50', 'nan')):.1f} / {float(ex.get('obs_to_command_ms.max', 'nan')):.1f} | "
                         f"{sim.get('lockstep_stalls', '-')} | {ep['chunks']} | {ep.get('goal_error_m')} | "
                         f"{ep.get('restarts', 0)} |")
    lines += ["", "Quiet against loaded, per seed (frames both runs kept; identical; the first that differs):", "",
              "| mode | seed | frames compared | identical | first difference (sim frame) |", "|---|---:|---:|---:|---:|"]
    same = {}
    for mode in ("lockstep", "realtime"):
        for seed in seeds:
            q, ld = vals.get((f"{mode}_quiet", seed)), vals.get((f"{mode}_loaded", seed))
            if q is None or ld is None:
                continue
            n, ok, first = agreement(q[1], ld[1])
            same.setdefault(mode, []).append(n > 0 and ok == n)
            lines.append(f"| {mode} | {seed} | {n} | {ok} | {'-' if first is None else first} |")
    lines += ["", f"Identical episodes, quiet against loaded: lock-step {sum(same.get('lockstep', []))} of "
              f"{len(same.get('lockstep', []))}, real time {sum(same.get('realtime', []))} of {len(same.get('realtime', []))}. "
              f"Wall time of each run (s): " + ", ".join(f"{n} {b['wall_s']:.0f}" for n, b in bench.items()) + ".", "",
              "In lock-step the world waits for the stack, so what it sees and does at each frame is the same whatever "
              "else the machine runs; at real time it moves on while the model computes, so when a chunk lands, and "
              "what the robot did meanwhile, changes with the load. The sim frames a run reports go past the episode's "
              "end by as much as the evaluator took to stop it, so counts taken at the end (refused commands) can "
              "differ between two identical episodes. The shipped model is not trained on the sim's push (goal "
              "distance: the cube did not move); the comparison is of the stack's determinism, not of success."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--seed", type=int, default=40)
    ap.add_argument("--max-s", type=float, default=4.0)
    ap.add_argument("--lockstep", type=float, default=0.3)
    ap.add_argument("--hogs", type=int, default=2)
    ap.add_argument("--run-dir", type=Path, default=ROOT / "out" / "bench_lockstep")
    ap.add_argument("--runs", type=lambda v: [x for x in v.split(",") if x], default=list(RUNS),
                    help=f"comma-separated runs to (re)do, of {','.join(RUNS)}; the section reads every run in RUN_DIR")
    ap.add_argument("--from-report", action="store_true", help="only regenerate the section from RUN_DIR")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    if unknown := [r for r in a.runs if r not in RUNS]:
        ap.error(f"unknown runs {unknown}; known: {list(RUNS)}")
    if not a.from_report:
        run(a)
    text = section(a)
    print(text)
    if not a.no_write:
        write_section(DOCS / "benchmarks.md", "lockstep-bench", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
