"""dextacwam-sim-eval's bookkeeping, ROS-free: episode seeds, the nodes' counters, the summary, report files, figures.

An episode is judged by `sim_node` (docs/sim.md): the frame after which its first command was taken
(`first_command_frame`), the first frame it judged the task a success (`task_success_frame`), both on its
/dextacwam/latency report. Times are simulated seconds (frames / layout rate), so the machine's load does not
stretch them. The counts are the nodes' own counters from their last /dextacwam/latency reports after the
episode ended, so they cover the episode's whole stack run, the time before the first command included
(`drop_counters` says which ones are drops).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dextacwam_ros.eval.report import fmt_value, jsonable, write_json

STATUSES = ("success", "timeout", "no_command", "error")

# counter names (any dotted part starting with one of these) that count a message or a request the node refused or lost
DROP_WORDS = ("dropped", "rejected", "refused")
# the same events counted twice by one node: these keys are left out of its drops
DUPLICATE_PREFIXES: dict[str, tuple[str, ...]] = {
    "executor_node": ("executor.",),      # the core executor's copies of the node's rejected.<reason>
    "sim_node": ("refused_",),            # the simulator's per-reason tallies of the node's refused.<command>
    "camera_node": ("head.", "left_wrist.", "right_wrist."),  # parts of its dropped_messages total
}
STAT_SUFFIXES = (".p50", ".p95", ".p99", ".max", ".min", ".mean", ".count")


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """Episode i runs sim seed `seed + i` (as dextacwam-sim-record numbers its episodes)."""
    return [int(seed) + i for i in range(int(episodes))]


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default z); (nan, nan) for n = 0."""
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    d = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, centre - half), min(1.0, centre + half))


def _int(v: Any) -> int | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return int(round(f)) if math.isfinite(f) else None


INGESTION_FAILED = "ingestion"  # the EpisodeError prefix of a stack whose ingestion never published (a restart)
LOCKSTEP_STALLED = "lock-step stalled"  # ... of a lock-step episode that went on without a node (a restart)
RESTARTABLE = (INGESTION_FAILED, LOCKSTEP_STALLED)


def ingestion_missing(nodes: Mapping[str, Mapping[str, Any]], started: Collection[str], hands: Sequence[str]) -> list[str]:
    """What the stack's ingestion nodes (of those `started`) have not published yet, from their latency values: the
    camera node no frame of any camera (`<camera>.published`), the tactile node no stack of some hand
    (`<hand>.published`). Empty once everything the policy needs flows; a node with no report at all is named so."""
    out = []
    if "camera_node" in started:
        cam = nodes.get("camera_node", {})
        if not any(k.endswith(".published") and (_int(v) or 0) > 0 for k, v in cam.items()):
            out.append("camera_node published no frame" + ("" if cam else " (no latency report from it)"))
    if "tactile_node" in started:
        tac = nodes.get("tactile_node", {})
        out += [f"tactile_node published no {h} stack" + ("" if tac else " (no latency report from it)")
                for h in hands if (_int(tac.get(f"{h}.published")) or 0) <= 0]
    return out


class StallWatch:
    """Lock-step stalls of a running episode: sim_node's `lockstep_stalls` counts each time it went on without a
    node's grants after lockstep_stall_s (a node that stopped granting: seen once, a Fast DDS writer thread spinning
    in the tactile node). A stall before the first command only delays the start; one after it means the episode is
    no longer the exact lock-step one, and a fresh stack runs it again (LOCKSTEP_STALLED)."""

    def __init__(self) -> None:
        self.at_first_command: int | None = None

    def after_start(self, first_command_frame: int, stalls: int) -> int:
        """The stalls since the first command (0 before it)."""
        if first_command_frame < 0:
            return 0
        if self.at_first_command is None:
            self.at_first_command = stalls
        return max(0, stalls - self.at_first_command)


def counter(nodes: Mapping[str, Mapping[str, Any]], node: str, key: str, default: int = 0) -> int:
    """One integer counter of one node's latency values (default when absent)."""
    v = _int(nodes.get(node, {}).get(key))
    return default if v is None else v


def drop_counters(nodes: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, int]]:
    """Per node, its non-zero counters of refused or lost messages: every counter (not a latency statistic) with a
    dotted part starting with dropped, rejected or refused, less the duplicates (DUPLICATE_PREFIXES; and a total
    `a.b` whose parts `a.b.*` are counted too)."""
    out: dict[str, dict[str, int]] = {}
    for node, values in sorted(nodes.items()):
        skip = DUPLICATE_PREFIXES.get(node, ())
        keys = [k for k in values if not k.endswith(STAT_SUFFIXES) and not k.startswith(skip)
                and any(part.startswith(DROP_WORDS) for part in k.split("."))]
        keys = [k for k in keys if not any(o.startswith(k + ".") for o in keys)]
        got = {k: n for k in sorted(keys) if (n := _int(values[k]))}
        if got:
            out[node] = got
    return out


@dataclass
class Episode:
    """One closed-loop episode: what the sim judged and what the stack's counters say."""

    index: int
    seed: int
    status: str                          # one of STATUSES
    success: bool
    time_to_success_s: float | None      # simulated s from the first command to the first success frame
    first_command_s: float | None        # simulated s from the sim's start to its first command
    duration_s: float                    # simulated s from the first command (or the start) to the end of the episode
    goal_error_m: float | None           # the cube centre's distance to the goal (table plane) when it ended
    drops: int
    clamped_ticks: int
    idle_ticks: int
    idle_ticks_warmup: int
    commands: int                        # executor ticks that published a command
    chunks: int                          # chunks the executor accepted
    sim: dict[str, int] = field(default_factory=dict)         # the sim's counters (refusals, clamps, blow-ups, late frames)
    drops_by_node: dict[str, dict[str, int]] = field(default_factory=dict)
    # the executor's chunk switches (core.executor.SwitchReport): {gap|jump_pos_m|rot_rad|hand_rad: {count, mean, max}}
    switch: dict[str, dict[str, float]] = field(default_factory=dict)
    wall_s: float = 0.0
    note: str = ""
    # fresh stacks started again for this episode because an ingestion node published nothing (ingestion_missing):
    # a stack that did not come up, not the policy's doing; the earlier attempts' notes are in `note`
    restarts: int = 0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


SIM_COUNTERS = ("frames", "late_frames", "refused_workspace", "refused_nonfinite", "refused_unknown", "hand_clamped",
                "blowup_resets")


SWITCH_SERIES = tuple(f"{a}_{b}" for a in ("jump", "gap") for b in ("pos_m", "rot_rad", "hand_rad"))


def switch_stats(nodes: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    """The executor's switch series (switch.<name>.count/mean/max on /dextacwam/latency) that it reported."""
    ex = nodes.get("executor_node", {})
    out: dict[str, dict[str, float]] = {}
    for name in SWITCH_SERIES:
        try:
            n, mean, mx = (float(ex[f"switch.{name}.{k}"]) for k in ("count", "mean", "max"))
        except (KeyError, TypeError, ValueError):
            continue
        if n > 0 and math.isfinite(mean) and math.isfinite(mx):
            out[name] = {"count": int(n), "mean": mean, "max": mx}
    return out


def pooled_switch(episodes: Sequence[Episode]) -> dict[str, dict[str, float | int]]:
    """Each switch series over all episodes: count, mean (count-weighted, exact) and max."""
    out: dict[str, dict[str, float | int]] = {}
    for name in SWITCH_SERIES:
        parts = [e.switch[name] for e in episodes if name in e.switch]
        n = sum(int(x["count"]) for x in parts)
        if n:
            out[name] = {"count": n, "mean": round(sum(x["mean"] * x["count"] for x in parts) / n, 5),
                         "max": round(max(x["max"] for x in parts), 5)}
    return out


def episode_from_counters(index: int, seed: int, nodes: Mapping[str, Mapping[str, Any]], rate_hz: float, status: str,
                          wall_s: float, note: str = "") -> Episode:
    """An Episode from the nodes' last latency values (sim_node's frames say when things happened)."""
    sim = nodes.get("sim_node", {})
    first = counter(nodes, "sim_node", "first_command_frame", -1)
    won = counter(nodes, "sim_node", "task_success_frame", -1)
    frames = counter(nodes, "sim_node", "frames", 0)
    success = won >= 0 and status != "error"
    if success:
        status = "success"
    if status == "no_command" and first >= 0:  # decided on an older report (a starved observer): say what the sim counted
        note = "; ".join(x for x in (note, f"the sim's last report has a first command at frame {first} "
                                     f"({first / rate_hz:.1f} s after its start)") if x)
    t_succ = (won - max(first, 0)) / rate_hz if success else None
    try:
        err = float(sim.get("task_goal_error_m", "nan"))
    except (TypeError, ValueError):
        err = math.nan
    drops = drop_counters(nodes)
    return Episode(
        index=index, seed=seed, status=status, success=success,
        time_to_success_s=None if t_succ is None else round(t_succ, 3),
        first_command_s=round(first / rate_hz, 3) if first >= 0 else None,
        duration_s=round(((won if success else frames) - max(first, 0)) / rate_hz, 3),
        goal_error_m=round(err, 4) if math.isfinite(err) else None,
        drops=sum(sum(v.values()) for v in drops.values()),
        clamped_ticks=counter(nodes, "executor_node", "executor.clamped_ticks"),
        idle_ticks=counter(nodes, "executor_node", "executor.idle_ticks"),
        idle_ticks_warmup=counter(nodes, "executor_node", "executor.idle_ticks_warmup"),
        commands=counter(nodes, "executor_node", "executor.ticks") - counter(nodes, "executor_node", "executor.ticks_before_first_chunk"),
        chunks=counter(nodes, "executor_node", "chunks_accepted"),
        sim={k: counter(nodes, "sim_node", k) for k in SIM_COUNTERS},
        drops_by_node=drops, switch=switch_stats(nodes), wall_s=round(wall_s, 1), note=note)


def _stats(xs: Sequence[float]) -> dict[str, float | int | None]:
    a = np.asarray([x for x in xs if x is not None and math.isfinite(x)], dtype=np.float64)
    if a.size == 0:
        return {"n": 0, "mean": None, "median": None, "min": None, "max": None}
    return {"n": int(a.size), "mean": round(float(a.mean()), 3), "median": round(float(np.median(a)), 3),
            "min": round(float(a.min()), 3), "max": round(float(a.max()), 3)}


def summarise(episodes: Sequence[Episode]) -> dict[str, Any]:
    """Success rate with its Wilson 95 % interval, time to success over the successes, and the counts (total and
    per episode)."""
    n = len(episodes)
    k = sum(e.success for e in episodes)
    lo, hi = wilson(k, n)

    def total(name: str) -> dict[str, float | int | None]:
        vals = [getattr(e, name) for e in episodes]
        return {"total": int(sum(vals)), "per_episode_mean": round(sum(vals) / n, 2) if n else None,
                "max": int(max(vals)) if vals else None}

    return {
        "episodes": n, "successes": k, "success_rate": k / n if n else None, "success_ci95": [lo, hi],
        "statuses": {s: sum(e.status == s for e in episodes) for s in STATUSES},
        "time_to_success_s": _stats([e.time_to_success_s for e in episodes if e.success]),
        "goal_error_m": _stats([e.goal_error_m for e in episodes]),
        "drops": total("drops"), "clamped_ticks": total("clamped_ticks"), "idle_ticks": total("idle_ticks"),
        "idle_ticks_warmup": total("idle_ticks_warmup"), "commands": total("commands"), "chunks": total("chunks"),
        "sim_refused_workspace": {"total": sum(e.sim.get("refused_workspace", 0) for e in episodes)},
        "sim_late_frames": {"total": sum(e.sim.get("late_frames", 0) for e in episodes)},
        "switch": pooled_switch(episodes),
        "stack_restarts": sum(e.restarts for e in episodes),
    }


# ---- frames and the contact sheet ----------------------------------------------------------------------------
def pick_frames(times_s: Sequence[float], end_s: float, n: int = 6) -> list[int]:
    """Indices of the frames nearest to n evenly spaced times from 0 (the first command) to end_s (distinct)."""
    t = np.asarray(times_s, dtype=np.float64)
    if t.size == 0:
        return []
    targets = np.linspace(0.0, max(end_s, 0.0), n)
    picked: list[int] = []
    for x in targets:
        i = int(np.argmin(np.abs(t - x)))
        if i not in picked:
            picked.append(i)
    return picked


def contact_sheet(path: Path, rows: Sequence[tuple[str, Sequence[tuple[float, np.ndarray]]]], title: str) -> None:
    """A PNG grid: one row per episode (label, [(t_s, RGB image), ...]), the time above each frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = max((len(fr) for _, fr in rows), default=1)
    fig, axes = plt.subplots(len(rows), cols, figsize=(2.4 * cols, 2.2 * len(rows) + 0.5), dpi=100, squeeze=False)
    for r, (label, frames) in enumerate(rows):
        for c in range(cols):
            ax = axes[r][c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c < len(frames):
                t, img = frames[c]
                ax.imshow(img)
                ax.set_title(f"t = {t:.1f} s", fontsize=8)
            else:
                ax.axis("off")
        axes[r][0].set_ylabel(label, fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def row_label(e: Episode) -> str:
    if e.success:
        return f"seed {e.seed}: success\nat {e.time_to_success_s:.1f} s"
    err = f"\n{100 * e.goal_error_m:.1f} cm from goal" if e.goal_error_m is not None else ""
    return f"seed {e.seed}: {e.status}{err}"


def sheet_episodes(episodes: Sequence[Episode]) -> list[Episode]:
    """The first success and the first failure, where they exist."""
    out = [e for e in episodes if e.success][:1] + [e for e in episodes if not e.success][:1]
    return sorted(out, key=lambda e: e.index)


# ---- report files ----------------------------------------------------------------------------------------------
def _fmt(v: Any, digits: int = 3) -> str:
    return fmt_value(v, digits)


def success_rule(settle_s: float) -> str:
    """How sim_node judged success with task_settle_s (the tables' wording, one place): after "the cube at the goal,
    on the table and upright, "."""
    if settle_s:
        return f"held {settle_s:g} s at rest (sim_node `task_settle_s` {settle_s:g}; it judges every 10 frames)"
    return ("at the first judged frame (sim_node judges every 10 frames; `task_settle_s` 0: a push that passes through "
            "the 2 cm goal window counts, wherever the cube comes to rest)")


def table_row(name: str, s: Mapping[str, Any]) -> str:
    """One markdown row of a variant's summary (the columns of TABLE_HEAD)."""
    lo, hi = s["success_ci95"]
    tts = s["time_to_success_s"]
    t = f"{_fmt(tts['median'])} ({_fmt(tts['min'])}-{_fmt(tts['max'])})" if tts["n"] else "n/a"
    rate = f"{s['successes']}/{s['episodes']} = {_fmt(s['success_rate'])}" if s["episodes"] else "n/a"
    ci = f"[{_fmt(lo, 2)}, {_fmt(hi, 2)}]"

    def c(name_: str) -> str:
        v = s[name_]
        return f"{v['total']} ({_fmt(v['per_episode_mean'])})"

    def sw(name_: str) -> str:  # mm: mean (max) over every switch; n/a in a report written before the series
        v = s.get("switch", {}).get(name_)  # whole mm: the latency topic carries 3 decimals of metres
        return f"{1000 * v['mean']:.0f} ({1000 * v['max']:.0f})" if v else "n/a"

    return (f"| {name} | {rate} | {ci} | {t} | {_fmt(s['goal_error_m']['median'])} | {c('drops')} | {c('clamped_ticks')} | "
            f"{c('idle_ticks')} | {c('chunks')} | {s['sim_refused_workspace']['total']} | {sw('jump_pos_m')} | "
            f"{sw('gap_pos_m')} |")


TABLE_HEAD = ("| variant | success | 95 % CI (Wilson) | time to success, s: median (range) | goal error, m (median) | "
              "drops: total (per episode) | clamped ticks | idle ticks | chunks accepted | EE targets refused by the sim | "
              "command jump at a switch, mm: mean (max) | chunk gap at a switch, mm: mean (max) |\n"
              "|---|---|---|---|---|---|---|---|---|---|---|---|")


def markdown_summary(report: Mapping[str, Any]) -> str:
    meta, s = report["meta"], report["summary"]
    lines = [f"# dextacwam-sim-eval: {meta['variant']} on {meta['task']}", "",
             f"- policy: {meta['policy']}", f"- seeds {meta['seeds']}; at most {meta['max_s']} simulated s per episode "
             "after the first command", f"- wall time {meta.get('wall_s')} s", "", TABLE_HEAD,
             table_row(meta["variant"], s), "", "| episode | seed | status | time to success (s) | goal error (m) | drops | "
             "clamped | idle | chunks | commands | sim late frames | wall (s) |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in report["episodes"]:
        lines.append(f"| {e['index']} | {e['seed']} | {e['status']} | {_fmt(e['time_to_success_s'])} | {_fmt(e['goal_error_m'])} | "
                     f"{e['drops']} | {e['clamped_ticks']} | {e['idle_ticks']} | {e['chunks']} | {e['commands']} | "
                     f"{e['sim'].get('late_frames')} | {e['wall_s']} |")
    for name, t in report.get("figures", {}).items():
        lines += ["", f"![{t}]({name})"]
    lines += ["", "Definitions: `dextacwam_ros/sim/eval_report.py`; every number is in report.json.", ""]
    return "\n".join(lines)


def write_report(out: Path, report: dict[str, Any]) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "report.json"
    write_json(path, report)
    (out / "summary.md").write_text(markdown_summary(jsonable(report)), encoding="utf-8")
    return path
