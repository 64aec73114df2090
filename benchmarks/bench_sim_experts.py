"""Success of the sim tasks' scripted experts, ROS-free, and what push_hidden's expert loses without touch.

    python -m benchmarks.bench_sim_experts [--seeds 50] [--no-write]

For each task (push, push_hidden, handover) the scripted expert runs one episode per seed (sim.tasks.run_task, no
cameras rendered). For push_hidden the same motion also runs blind to the contact (HiddenPushExpert with
blind_touch_x): it acts as if it touched at a fixed palm x, one push for every start. Several fixed x are
tried and each one's success is reported; the best is the most a policy without touch gets from this motion.
Writes the `sim-experts` section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

import dextacwam_ros.sim  # noqa: F401 - MUJOCO_GL before mujoco
from benchmarks.report import DOCS, write_section
from dextacwam_ros.sim.config import EXPERT_MAX_S, SIM_TASKS, SimParams
from dextacwam_ros.sim.scene import HIDDEN_CUBE_X_RANGE_M
from dextacwam_ros.sim.tasks import HiddenPushExpert, PushTask, run_task
from dextacwam_ros.sim.world import SimRobot

WHO = {"push": "PushExpert (the cube's pose)", "push_hidden": "HiddenPushExpert (fingertip contacts, its own pose)",
       "handover": "HandoverExpert (the cube's pose; left hand sideways, then right hand forward)"}


def expert(task: str, seeds: range) -> dict:
    ok, errs, frames = 0, [], []
    for s in seeds:
        sim = SimRobot(SimParams(seed=s, task=task), render_cameras=False)
        success, info = run_task(sim, task_name=task, max_s=EXPERT_MAX_S[task])
        ok += bool(success)
        errs.append(float(np.linalg.norm(np.subtract(info["cube_end"][:2], info["goal"][:2]))))
        frames.append(info["frames"])
    return {"ok": ok, "n": len(seeds), "err_mean_mm": 1e3 * float(np.mean(errs)), "err_max_mm": 1e3 * float(np.max(errs)),
            "frames_mean": float(np.mean(frames))}


def blind(touch_x: float, seeds: range) -> int:
    task, ok = PushTask(), 0
    for s in seeds:
        sim = SimRobot(SimParams(seed=s, task="push_hidden"), render_cameras=False)
        success, _ = run_task(sim, task, max_s=EXPERT_MAX_S["push_hidden"], expert=HiddenPushExpert(sim, task, blind_touch_x=touch_x))
        ok += bool(success)
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_sim_experts", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50, help="episodes per task: seeds 0..N-1")
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    a = ap.parse_args(argv)
    seeds = range(a.seeds)
    t0 = time.perf_counter()
    res = {t: expert(t, seeds) for t in SIM_TASKS}
    lo, hi = HIDDEN_CUBE_X_RANGE_M
    # palm x at the touch of a cube starting at the range's quarter points and ends (the expert touches ~49 mm
    # behind the cube's centre)
    xs = [round(lo + f * (hi - lo) - 0.049, 3) for f in (0.0, 0.25, 0.5, 0.625, 0.75, 1.0)]
    blind_ok = {x: blind(x, seeds) for x in xs}
    wall = time.perf_counter() - t0
    best_x = max(blind_ok, key=lambda x: blind_ok[x])
    lines = [
        "## Scripted experts in the sim",
        "",
        f"`python -m benchmarks.bench_sim_experts --seeds {a.seeds}` on {platform.machine()}, Python "
        f"{platform.python_version()}: one episode per seed 0..{a.seeds - 1} and task, at most "
        f"{', '.join(f'{v:g} simulated s ({t})' for t, v in EXPERT_MAX_S.items())}, "
        f"ROS-free, no cameras rendered; {wall:.0f} s wall.",
        "",
        "| task | expert | success | distance to the goal at the end, mean / largest (mm) | frames, mean |",
        "|---|---|---:|---:|---:|",
    ]
    for t, r in res.items():
        lines.append(f"| {t} | {WHO[t]} | {r['ok']}/{r['n']} | {r['err_mean_mm']:.1f} / {r['err_max_mm']:.1f} | "
                     f"{r['frames_mean']:.0f} |")
    lines += ["", "push_hidden's motion blind to the contact, acting as if it touched at a fixed palm x (one push for "
              "every start):", "", "| palm x at the assumed touch (m) | success |", "|---:|---:|"]
    lines += [f"| {x:.3f} | {blind_ok[x]}/{a.seeds}{' (best)' if x == best_x else ''} |" for x in xs]
    h = res["push_hidden"]
    lines += ["", f"With touch the expert succeeds {h['ok']}/{h['n']}; the best blind push {blind_ok[best_x]}/{a.seeds} "
              f"(with touch {h['ok'] / max(blind_ok[best_x], 1):.1f}x the successes)."]
    text = "\n".join(lines)
    print(text)
    if not a.no_write:
        write_section(DOCS / "benchmarks.md", "sim-experts", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
