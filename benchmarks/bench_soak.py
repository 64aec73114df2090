"""Soak and steady-state benchmark: the shipped stack on the looped demo bag for 10 minutes, then the same model work alone.

    python -m benchmarks.bench_soak [--duration 600] [--warmup 60] [--requests 20] [--out out/soak] [--no-write]

One run serves both soak targets. The bring-up replays bags/demo in a loop for --duration s (recording the
output bag) with an extra observer process (`--observe`) on the command, EE-target, latency and chunk topics:
one JSON line per chunk (arrival - stamp = obs->chunk) and the executor's, inference node's and compressor's
latency values at 2 Hz (newer than the monitor's report where the monitor lags). Every second psutil samples
RSS and CPU of each process of the stack and of the observer. Then, in this process: RSS growth after the
warm-up ((median of the last 60 s - median of the 60 s after warm-up) / the latter, pass <= 5 %); the output
bag's counts against the monitor's and the executor's; idle ticks after warm-up (target 0), tick jitter p99
(<= 2 ms), obs->chunk p50 and its trend; and the model work of one chunk (both hands' compression, the
camera encode, the world model, the action steps) alone on demo-bag observations, loaded, threaded and
prioritised as the nodes do: stack efficiency = stack obs->chunk p50 / alone p50 (<= 1.25). Writes
samples.csv, observer.jsonl and soak.json under --out, the PNGs under docs/results/ (under --out with
--no-write) and the `soak-bench` section of docs/benchmarks.md (unless --no-write).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shlex
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import write_section
from dextacwam_ros.layout import load_layout, params_dir
from dextacwam_ros.ros_env import configure_ros_env

ROOT = Path(__file__).resolve().parent.parent
TAG = "soak-bench"
# latency values the observer keeps, per node; the first is the node's count (which of two snapshots is newer)
NODE_KEYS = {"executor_node": ("executor.ticks", "executor.ticks_before_first_chunk", "executor.idle_ticks",
                               "executor.idle_ticks_warmup", "executor.held_inputs_stopped", "tick_jitter_ms.p99",
                               "tick_jitter_ms.count", "missed_ticks"),
             "inference_node": ("obs_to_chunk_ms.count", "obs_to_chunk_ms.p50", "model_compute_ms.p50"),
             "compressor_node": ("compress_compute_ms.count", "compress_compute_ms.p50")}
RSS_LIMIT_PCT, JITTER_LIMIT_MS, EFFICIENCY_LIMIT = 5.0, 2.0, 1.25


# ---- ROS-free figures (test/test_bench_soak.py) ------------------------------------------------------------
def proc_name(cmdline: list[str]) -> str:
    """`python -m dextacwam_ros.nodes.X ...` -> X; `-m dextacwam_ros.bringup` -> bringup; else the executable."""
    if "-m" in cmdline[:-1]:
        mod = cmdline[cmdline.index("-m") + 1]
        return {"dextacwam_ros.bringup": "bringup", "benchmarks.bench_soak": "observer"}.get(mod, mod.rsplit(".", 1)[-1])
    return Path(cmdline[0]).name if cmdline else "?"


def median_in(t: Any, v: Any, lo: float, hi: float) -> float:
    t, v = np.asarray(t, float), np.asarray(v, float)
    sel = v[(t >= lo) & (t <= hi) & np.isfinite(v)]
    return float(np.median(sel)) if sel.size else float("nan")


def trend(t: Any, v: Any, warmup_s: float, window_s: float = 120.0) -> tuple[float, float, float]:
    """(median of the first window after warm-up, median of the last window, the window in s). The window shrinks
    to half of what follows the warm-up when the run is shorter than warm-up + 2 windows."""
    t = np.asarray(t, float)
    end = float(t.max()) if t.size else warmup_s
    w = min(window_s, max(end - warmup_s, 0.0) / 2)
    return median_in(t, v, warmup_s, warmup_s + w), median_in(t, v, end - w, end), w


def rss_growth(t: Any, rss: Any, warmup_s: float, window_s: float = 60.0) -> dict[str, float]:
    """Median RSS of the window after warm-up and of the last window (trend), and the growth in % of the former."""
    base, last, w = trend(t, rss, warmup_s, window_s)
    return {"window_s": w, "warm_mib": base, "end_mib": last, "growth_pct": 100.0 * (last - base) / base}


def bounded(first: float, last: float, rel: float = 0.10, abs_ms: float = 5.0) -> bool:
    """No growing queue: the last window's p50 is within rel (or abs_ms, whichever is larger) of the first's."""
    return bool(last <= first + max(rel * first, abs_ms))


def idle_after(snaps: list[dict], warmup_s: float, final: dict | None = None) -> int | None:
    """Holds (idle + warm-up idle ticks) the executor counted after warm-up: `final` (its last values, e.g. the
    report's; default: the last snapshot) less its first snapshot at or after the warm-up's end."""
    after = [s for s in snaps if s["t"] >= warmup_s and "executor.idle_ticks" in s]
    end = final if final else (after[-1] if len(after) > 1 else None)
    if not after or end is None:
        return None
    held = [float(x.get("executor.idle_ticks", 0)) + float(x.get("executor.idle_ticks_warmup", 0)) for x in (after[0], end)]
    return int(held[1] - held[0])


def window_p99s(snaps: list[dict], warmup_s: float, window: int) -> tuple[list[float], float]:
    """Tick jitter p99 of consecutive, non-overlapping `window`-tick windows after warm-up (the executor's p99 is
    over its last `window` ticks), and the fraction of the ticks from the first to the last window they cover (lost
    snapshots leave gaps). With every tick covered, the worst window's p99 bounds the p99 of all those ticks."""
    out, first, last, n = [], None, None, None
    for s in snaps:
        n = s.get("tick_jitter_ms.count") if s["t"] >= warmup_s else None
        if n is None:
            continue
        if last is None:
            first = last = n
        elif n - last >= window:
            out.append(s["tick_jitter_ms.p99"])
            last = n
    total = (last - first) if first is not None else 0
    return out, (len(out) * window / total if total else 0.0)


def newest(node: str, *candidates: dict | None) -> dict:
    """The newest of a node's latency snapshots (the largest count, NODE_KEYS[node][0]); values as floats."""
    key = NODE_KEYS[node][0]
    have = [{k: float(v) for k, v in c.items() if k in NODE_KEYS[node]} for c in candidates if c and key in c]
    return max(have, key=lambda c: c[key], default={})


def published_until(snaps: list[dict], stamps_ns: list[int]) -> tuple[int, int | None]:
    """The executor's count over the window the output bag covers: (hand commands in the bag stamped at or before
    the executor's newest latency snapshot that is not after the bag's last hand command, that snapshot's published
    commands: ticks after its first chunk), or (len(stamps_ns), None) without such a snapshot. snaps: the observer's
    executor snapshots (wall_ns: the snapshot's stamp). The monitor stops before the executor does (and may fall
    behind), so the executor's final count also holds commands published after the bag's last one, in no gap of
    its stamps: those are outside what the bag can be checked against."""
    if not stamps_ns:
        return 0, None
    last = max(stamps_ns)
    before = [s for s in snaps if s["wall_ns"] <= last and "executor.ticks" in s]
    if not before:
        return len(stamps_ns), None
    s = max(before, key=lambda x: x["wall_ns"])
    return (sum(1 for t in stamps_ns if t <= s["wall_ns"]),
            int(s["executor.ticks"] - s["executor.ticks_before_first_chunk"]))


def counter_checks(bag: dict[str, int], stamps: dict[str, list[int]], run: dict, topics: dict[str, str],
                   published: int | None, tol: int, windows: dict[str, tuple[int, int | None]]) -> list[tuple[str, Any, Any, bool | None]]:
    """(what, in the output bag, counted, consistent: None for a reference row). topics: hand, chunk and ee:<hand>
    topic names; stamps: the header stamps in the bag of the hand and EE target topics, by topic name; published:
    the executor's commands at its end (its ticks after the first chunk, newest latency snapshot), for reference;
    windows: published_until's (messages in the bag, executor's count) over the bag's window for the hand topic and
    each EE target topic, equal within tol once the messages the monitor did not receive on that topic are added."""
    cmd = run["commands"]
    ee = {k[3:]: v for k, v in topics.items() if k.startswith("ee:")}
    lost = {topics["hand"]: run.get("commands_not_received") or 0,
            **{v: (run.get("ee_targets_not_received") or {}).get(v) or 0 for v in ee.values()}}
    rows = [("hand commands, monitor's count", bag.get(topics["hand"], 0), cmd, 0),
            ("chunks, monitor's count", bag.get(topics["chunk"], 0), run["chunks_received"], 0),
            ("all recorded messages, monitor's count", sum(bag.values()), run["recorded_messages"], 0),
            *((f"EE targets {h}, monitor's count", bag.get(v, 0), (run.get("ee_targets") or {}).get(v), 0)
              for h, v in ee.items())]
    for what, t in (("hand commands", topics["hand"]), *((f"EE targets {h}", v) for h, v in ee.items())):
        in_bag, at_snap = windows.get(t, (bag.get(t, 0), None))
        rows.append((f"{what} up to the executor's last snapshot within the bag + those the monitor did not receive, "
                     f"executor's count at that snapshot (ticks after its first chunk; +-{tol})", in_bag + lost[t], at_snap, tol))
    out: list[tuple[str, Any, Any, bool | None]] = [(what, b, c, c is not None and abs(b - c) <= t) for what, b, c, t in rows]
    hands = set(stamps.get(topics["hand"], []))
    for h, v in ee.items():  # for reference: a tick whose target or hand command the monitor lost differs here
        out.append((f"EE targets {h} stamped as a hand command in the bag, hand commands (reference)",
                    sum(1 for t in stamps.get(v, []) if t in hands), cmd, None))
    # the whole run, for reference: the executor goes on after the monitor has stopped
    out.append(("hand commands in the bag, executor's count at its end (reference: different windows)",
                bag.get(topics["hand"], 0), published, None))
    return out


# ---- the observer process ------------------------------------------------------------------------------------
def observe(path: Path, domain: int) -> int:
    configure_ros_env(domain_id=domain)
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    import msg_adapters as ma
    from dextacwam_ros.core.shm_prefault import ShmPrefault
    from dextacwam_ros.core.stack_params import ShmPrefaultParams
    from dextacwam_ros.nodes.common import CHUNK_QOS, COMMAND_QOS, DIAG_QOS, stamp_ns

    lay = load_layout()
    rclpy.init()
    node = rclpy.create_node("soak_observer")
    out = path.open("w", buffering=1)
    st = {"commands": 0, "targets": 0}

    def on_chunk(msg: Any) -> None:
        now, t = time.time_ns(), stamp_ns(msg.header.stamp)
        out.write(json.dumps({"kind": "chunk", "wall_ns": now, "stamp_ns": t, "obs_to_chunk_ms": (now - t) / 1e6}) + "\n")

    def on_latency(msg: Any) -> None:  # stamped by the node when published: its time, however late it comes
        for s in msg.status:
            node = s.hardware_id or s.name
            if node in NODE_KEYS:
                v, extra = ma.status_values(s), (st if node == "executor_node" else {})
                out.write(json.dumps({"kind": node, "wall_ns": stamp_ns(msg.header.stamp), **extra,
                                      **{k: float(v[k]) for k in NODE_KEYS[node] if k in v}}) + "\n")

    node.create_subscription(MultiDOFJointTrajectory, lay.topic("chunk_arms"), on_chunk, CHUNK_QOS)
    node.create_subscription(JointState, lay.topic("hand_joint_command"), lambda _m: st.update(commands=st["commands"] + 1),
                             COMMAND_QOS)
    for h in lay.hands:
        node.create_subscription(PoseStamped, lay.topic("ee_target", hand=h), lambda _m: st.update(targets=st["targets"] + 1),
                                 COMMAND_QOS)
    node.create_subscription(DiagnosticArray, lay.topic("latency"), on_latency, DIAG_QOS)
    prefault = ShmPrefault()  # as every stack node does, at its default period
    node.create_timer(ShmPrefaultParams().prefault_shm_period_s, prefault.poll)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    out.close()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# ---- the soak ------------------------------------------------------------------------------------------------
def shmem_mib(pid: int) -> float:
    """RssShmem of a process (Linux /proc/PID/status), MiB: its resident pages of shared memory, which for a stack
    process are the Fast DDS segments it maps (params/fastdds.xml); 0 where the field is missing."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("RssShmem:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def sample(procs: dict[int, Any], root: Any, extra: list[Any]) -> list[tuple[str, int, float, float, float, float]]:
    """(name, pid, RSS MiB, shared MiB, shared memory MiB, CPU % of one core since the last sample) of root, its
    descendants and `extra`.

    Shared is the part of RSS backed by files and shared memory (Linux: RssFile + RssShmem); shared memory
    (RssShmem) is the part of it in the Fast DDS shared-memory segments the process maps, its own and those of the
    writers it reads, and the rest are mapped files (libraries). RSS less shared is its private (anonymous) memory."""
    import psutil

    rows = []
    try:
        tree = [root, *root.children(recursive=True), *extra]
    except psutil.NoSuchProcess:
        return rows
    for p in tree:
        p = procs.setdefault(p.pid, p)  # the same object each time: cpu_percent is since its previous call
        try:
            mem = p.memory_info()
            rows.append((proc_name(p.cmdline()), p.pid, mem.rss / 2**20, getattr(mem, "shared", 0) / 2**20,
                         shmem_mib(p.pid), p.cpu_percent(None)))
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
    return rows


def soak(a: argparse.Namespace) -> tuple[Path, float, int]:
    """Run bring-up + observer, sampling every second: (samples.csv, wall time of the replay start, bring-up exit code)."""
    import psutil

    env = configure_ros_env(dict(os.environ), domain_id=a.domain_id)
    obs = subprocess.Popen([sys.executable, "-m", "benchmarks.bench_soak", "--observe", str(a.out / "observer.jsonl"),
                            "--domain-id", str(a.domain_id)], env=env, cwd=ROOT)
    cmd = [sys.executable, "-m", "dextacwam_ros.bringup", "--bag", str(a.bag), "--loop", "--duration", str(a.duration),
           "--record", str(a.out / "bag"), "--report", str(a.out / "report.json"), "--log-dir", str(a.out / "logs"),
           "--domain-id", str(a.domain_id)]
    log = (a.out / "bringup.log").open("wb")
    bring = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    root, observer, procs = psutil.Process(bring.pid), psutil.Process(obs.pid), {}
    t_replay, deadline = None, time.monotonic() + a.duration + 400
    path = a.out / "samples.csv"
    try:
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["wall_s", "process", "pid", "rss_mib", "shared_mib", "shmem_mib", "cpu_pct"])
            while bring.poll() is None and time.monotonic() < deadline:
                now = time.time()
                rows = sample(procs, root, [observer])
                if t_replay is None and any(r[0] == "bag_replay" for r in rows):
                    t_replay = now
                w.writerows([(f"{now:.3f}", n, pid, f"{rss:.2f}", f"{sh:.2f}", f"{shm:.2f}", f"{cpu:.1f}")
                             for n, pid, rss, sh, shm, cpu in rows])
                time.sleep(max(0.0, 1.0 - (time.time() - now)))
    finally:
        for p in (bring, obs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
        log.close()
    if t_replay is None or not (a.out / "report.json").exists():  # an unclean stop (exit 1) is reported, not fatal
        tail = (a.out / "bringup.log").read_text(errors="replace")[-3000:]
        raise SystemExit(f"bring-up failed (exit {bring.returncode}, replay started: {t_replay is not None}):\n{tail}")
    return path, t_replay, bring.returncode


# ---- the same model work alone -------------------------------------------------------------------------------
def shipped(node: str, cls: type, prefix: str = "") -> Any:
    """The node's config as params/stack.yaml ships it (its section over `/**`)."""
    from dextacwam_ros.bringup import node_params
    from dextacwam_ros.core.params import build, fields_of

    vals = node_params(params_dir() / "stack.yaml", node)
    names = {n for n, _, _ in fields_of(cls, prefix)}
    return build(cls, {k: v for k, v in vals.items() if k in names}, prefix)


def bag_inputs(bag: Path, cameras: list[str], n: int) -> list[dict]:
    """n observations spread over the bag, preprocessed as the camera and tactile nodes do."""
    import msg_adapters as ma
    from dextacwam_ros.bagio import open_bag
    from dextacwam_ros.core.preprocess import tactile_to_model, to_model_image

    lay = load_layout()
    cams = [lay.topic("camera_raw", view=v) for v in cameras]
    fingers = {h: [lay.topic("tactile_raw", hand=h, finger=f) for f in lay.fingers] for h in lay.hands}
    poses = {h: lay.topic("ee_pose", hand=h) for h in lay.hands}
    topics = [*cams, *sum(fingers.values(), []), lay.topic("joint_states"), *poses.values()]
    with open_bag(bag) as b:
        frames = b.topics()[lay.topic("joint_states")].count
        want = {(k * max(1, frames // n)) % frames for k in range(n)}
        seen: Counter[str] = Counter()
        keep: dict[tuple[str, int], Any] = {}
        for m in b.messages(topics):
            if seen[m.topic] in want:
                keep[(m.topic, seen[m.topic])] = m.to_rclpy()
            seen[m.topic] += 1
    hw, out = lay.image_hw, []
    for i in sorted(want):
        js = keep[(lay.topic("joint_states"), i)]
        out.append({"frames": [to_model_image(ma.image_to_rgb(keep[(t, i)]), hw) for t in cams],
                    "stacks": [np.stack([tactile_to_model(ma.image_to_array(keep[(t, i)]), hw) for t in fingers[h]]) for h in lay.hands],
                    "q": ma.joint_state_to_vector(js, lay.all_joint_names), "q_hands": ma.joint_state_to_vector(js, lay.hand_joint_names),
                    "T": {h: ma.pose_to_matrix(keep[(t, i)]) for h, t in poses.items()}})
    return [out[k % len(out)] for k in range(n)]


def measure_alone(bag: Path, n: int, period_ms: float, delay_s: float) -> dict[str, list[float]]:
    """Both hands' compression + ChunkPolicy.infer per request, as the two model nodes run them, one after the other."""
    from dextacwam_ros import stack
    from dextacwam_ros.core import realtime

    spec_c, spec_i = stack.node("compressor_node"), stack.node("inference_node")
    threads = str(spec_i.torch_threads)
    os.environ.update(DEXTACWAM_TORCH_THREADS=threads, OMP_NUM_THREADS=threads, MKL_NUM_THREADS=threads)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch is imported, as the bring-up sets it
    # the inference node's priority (core.realtime) where permitted; as in the bring-up, the caller's env wins
    prio, why = realtime.apply("process", {**spec_i.priority_env(), **os.environ})
    import torch

    from dextacwam_ros.core.rtc import RTCParams, SwitchParams
    from dextacwam_ros.policy.chunk_policy import ChunkPolicy, PolicyParams
    from dextacwam_ros.policy.loading import ModelSource
    from dextacwam_ros.policy.observation import ObservationParams, RawObservation
    from dextacwam_ros.policy.tactile import load_compression

    print(f"[alone] torch threads {threads}; priority: {why or (f'SCHED_FIFO {prio}' if prio else 'normal')}", flush=True)
    lay = load_layout()
    src_c, obs_p = shipped("compressor_node", ModelSource), shipped("inference_node", ObservationParams)
    comp, _ = load_compression(src_c, lay)
    comp.warm_up()
    policy = ChunkPolicy(lay, shipped("inference_node", PolicyParams), shipped("inference_node", ModelSource), obs_p.cameras,
                         shipped("inference_node", SwitchParams), shipped("inference_node", RTCParams, "rtc."))
    policy.warm_up()
    res: dict[str, list[float]] = {}
    t_ns = time.time_ns()
    for k, inp in enumerate(bag_inputs(bag, obs_p.cameras, n + 2)):  # 2 untimed: the first calls on real data
        t_ns += int(period_ms * 1e6)
        t0 = time.perf_counter()
        torch.set_num_threads(spec_c.torch_threads)
        z, c_ms = comp.compress(inp["stacks"], inp["q_hands"], t_ns)
        torch.set_num_threads(spec_i.torch_threads)
        out = policy.infer(RawObservation(t_ns, z, inp["frames"], inp["q"], inp["T"], t_ns), t_ns, delay_s)
        total = (time.perf_counter() - t0) * 1e3
        if k >= 2:
            for key, v in (("total", total), ("compression", c_ms), ("visual_encode", out.timings_ms["visual_encode"]),
                           ("world_model", out.timings_ms["world_model"]), ("action_steps", out.timings_ms["action_steps"])):
                res.setdefault(key, []).append(v)
    if prio and not why:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # the plots and the rest at normal priority
    return res


# ---- analysis, plots, section --------------------------------------------------------------------------------
def analyse(a: argparse.Namespace, samples: Path, t0: float) -> dict[str, Any]:
    from dextacwam_ros.bagio import open_bag
    from dextacwam_ros.core.stack_params import StackNodeParams
    from dextacwam_ros.replay.stamps import read_stamp_ns

    lay = load_layout()
    rep = json.loads((a.out / "report.json").read_text())
    by: dict[str, tuple[list[float], ...]] = {}
    with samples.open() as fh:
        for row in csv.DictReader(fh):
            if float(row["wall_s"]) - t0 <= a.duration:  # the replay, not the stop
                keys = ("wall_s", "rss_mib", "shared_mib", "shmem_mib", "cpu_pct")
                for col, key in zip(by.setdefault(row["process"], ([], [], [], [], [])), keys, strict=True):
                    col.append(float(row.get(key) or 0.0) - (t0 if key == "wall_s" else 0.0))
    procs = {n: {**rss_growth(t, rss, a.warmup), "cpu_pct": median_in(t, cpu, a.warmup, float("inf")), "t": t, "rss": rss,
                 "private": rss_growth(t, np.subtract(rss, shared), a.warmup),
                 "shared": rss_growth(t, shared, a.warmup), "shmem": rss_growth(t, shmem, a.warmup)}
             for n, (t, rss, shared, shmem, cpu) in sorted(by.items())}
    obs: dict[str, list[dict]] = {}
    for line in (a.out / "observer.jsonl").read_text().splitlines():
        d = json.loads(line)
        d["t"] = d["wall_ns"] / 1e9 - t0  # chunks: arrival at the observer; latency snapshots: their stamp
        obs.setdefault(d["kind"], []).append(d)
    chunks, snaps = obs.get("chunk", []), obs.get("executor_node", [])
    ct, cv = [c["t"] for c in chunks], [c["obs_to_chunk_ms"] for c in chunks]
    # the monitor's report holds the last latency values it took; the observer's may be newer (a stalled monitor)
    final = {n: newest(n, rep["nodes"].get(n), (obs.get(n) or [None])[-1]) for n in NODE_KEYS}
    ex, inf = final["executor_node"], final["inference_node"]
    inf_after = [x for x in obs.get("inference_node", []) if x["t"] >= a.warmup and "obs_to_chunk_ms.count" in x]
    topics = {"hand": lay.topic("hand_joint_command"), "chunk": lay.topic("chunk_arms"),
              **{f"ee:{h}": lay.topic("ee_target", hand=h) for h in lay.hands}}
    counts: Counter[str] = Counter()
    stamped = {v for k, v in topics.items() if k != "chunk"}
    stamps: dict[str, list[int]] = {t: [] for t in stamped}  # header stamps, read from the CDR bytes in the same pass
    with open_bag(a.out / "bag") as b:
        for m in b.messages():
            counts[m.topic] += 1
            if m.topic in stamped:
                stamps[m.topic].append(read_stamp_ns(m.rawdata, f"{a.out / 'bag'}: {m.topic}"))
    bag = dict(counts)
    published = int(ex["executor.ticks"] - ex["executor.ticks_before_first_chunk"]) if "executor.ticks" in ex else None
    window = shipped("executor_node", StackNodeParams).latency_window
    p99s, covered = window_p99s(snaps, a.warmup, window)
    return {"report": rep, "final": final, "procs": procs, "rss_window": max(p["window_s"] for p in procs.values()),
            "chunks": (ct, cv), "bag": counter_checks(bag, stamps, rep["run"], topics, published, int(lay.rate_hz),
                                                 {t: published_until(snaps, v) for t, v in stamps.items()}),
            "chunks_after_warmup": int(inf.get("obs_to_chunk_ms.count", 0) - inf_after[0]["obs_to_chunk_ms.count"]) if inf_after else 0,
            "idle_after": idle_after(snaps, a.warmup, ex), "p99s": p99s, "covered": covered, "window": window,
            "observer_p50": median_in(ct, cv, a.warmup, float("inf")), "trend": trend(ct, cv, a.warmup),
            "observer_commands": snaps[-1]["commands"] if snaps else None}


def verdict(ok: bool) -> str:
    return "met" if ok else "**NOT met**"


def render(a: argparse.Namespace, r: dict, alone: dict[str, list[float]], figs: dict[str, str], walls: tuple[float, float],
           rc: int) -> str:
    run, f = r["report"]["run"], r["final"]
    al = {k: float(np.median(v)) for k, v in alone.items()}
    stack_p50 = f["inference_node"].get("obs_to_chunk_ms.p50", float("nan"))
    eff, (first, last, w) = stack_p50 / al["total"], r["trend"]
    worst, mid = (max(r["p99s"]), float(np.median(r["p99s"]))) if r["p99s"] else (float("nan"),) * 2
    idle = r["idle_after"]
    in_window = "all after warm-up" if r["chunks_after_warmup"] >= r["window"] else \
        f"**only {r['chunks_after_warmup']} chunks after warm-up**"
    lines = [f"## Soak: {a.duration / 60:g}-minute looped replay, steady state and stack efficiency", "",
             f"`{shlex.join(['python', '-m', 'benchmarks.bench_soak', *sys.argv[1:]])}` on {platform.machine()}, "
             f"{os.cpu_count()} cores, Python {platform.python_version()}: {a.duration:g} s of looped `{a.bag.name}` through the "
             f"shipped stack and an observer process (warm-up {a.warmup:g} s), then {a.requests} requests of the model work "
             f"alone; soak {walls[0]:.0f} s, alone {walls[1]:.0f} s wall. Bring-up exit {rc}"
             f"{' (unclean stop: see its log)' if rc else ''}. Load average at the end: {os.getloadavg()[0]:.2f}.", "",
             f"RSS per process, medians of the {r['rss_window']:.0f} s after warm-up and of the last {r['rss_window']:.0f} s "
             f"(pass: growth <= {RSS_LIMIT_PCT:g} %):", "",
             "| process | RSS after warm-up (MiB) | RSS at end (MiB) | growth | pass | private: after warm-up → end (MiB) "
             "| shared (files, DDS segments): after warm-up → end (MiB) | of which DDS segments (RssShmem) (MiB) "
             "| CPU % of one core (median) |",
             "|---|---:|---:|---:|---|---:|---:|---:|---:|"]
    lines += [f"| {n} | {p['warm_mib']:.1f} | {p['end_mib']:.1f} | {p['growth_pct']:+.2f} % | "
              f"{'pass' if p['growth_pct'] <= RSS_LIMIT_PCT else '**FAIL**'} | "
              f"{p['private']['warm_mib']:.1f} → {p['private']['end_mib']:.1f} | "
              f"{p['shared']['warm_mib']:.1f} → {p['shared']['end_mib']:.1f} | "
              f"{p['shmem']['warm_mib']:.1f} → {p['shmem']['end_mib']:.1f} | {p['cpu_pct']:.1f} |" for n, p in r["procs"].items()]
    lines += ["", "Counters, the output bag against the monitor's report and the executor:", "",
              "| what | in the bag | counted | consistent |", "|---|---:|---:|---|"]
    lines += [f"| {what} | {b} | {rp} | {'' if ok is None else 'yes' if ok else '**no**'} |" for what, b, rp, ok in r["bag"]]
    ex = f["executor_node"]
    rows = [("idle ticks after warm-up (executor counters: the last less the first snapshot after warm-up)", idle, "0", idle == 0),
            ("idle ticks after the 3rd chunk / before it / holds after the inputs stopped, whole run",
             " / ".join(f"{ex.get(k, float('nan')):.0f}" for k in ("executor.idle_ticks", "executor.idle_ticks_warmup",
                                                                     "executor.held_inputs_stopped")), "", None),
            (f"tick jitter p99 (ms): worst {r['window']}-tick window after warm-up ({100 * r['covered']:.0f} % of the ticks "
             "covered; at 100 % it bounds the p99 of all of them); median window; last window",
             f"{worst:.2f}; {mid:.2f}; {ex.get('tick_jitter_ms.p99', float('nan')):.2f}", f"<= {JITTER_LIMIT_MS:g}",
             worst <= JITTER_LIMIT_MS),
            (f"obs -> chunk p50 (ms) in the stack: inference node, its last {r['window']} chunks ({in_window})",
             f"{stack_p50:.0f}", "", None),
            ("obs -> chunk p50 (ms) at the observer's arrival, after warm-up", f"{r['observer_p50']:.0f}", "", None),
            (f"obs -> chunk p50 at the observer, first / last {w:.0f} s after warm-up (ms): no growing queue",
             f"{first:.0f} / {last:.0f}", "+10 % or 5 ms", bounded(first, last)),
            (f"model work alone p50 (ms), {len(alone['total'])} requests: compression + camera encode + world model + action steps",
             f"{al['total']:.0f} ({al['compression']:.0f} + {al['visual_encode']:.0f} + {al['world_model']:.0f} + "
             f"{al['action_steps']:.0f})", "", None),
            (f"the same in the stack, last {r['window']} chunks: compression + model compute p50 (ms)",
             f"{f['compressor_node'].get('compress_compute_ms.p50', float('nan')):.0f} + "
             f"{f['inference_node'].get('model_compute_ms.p50', float('nan')):.0f}", "", None),
            ("stack efficiency: obs -> chunk p50 in the stack / alone p50", f"{eff:.2f}", f"<= {EFFICIENCY_LIMIT:g}",
             eff <= EFFICIENCY_LIMIT)]
    lines += ["", f"The observer received {r['observer_commands']} hand commands; the report counts {run['commands']} at "
              f"{run['command_rate_hz']} Hz and {run['chunks_received']} chunks.", "", "| steady state | value | target | |",
              "|---|---:|---:|---|"]
    lines += [f"| {n} | {v} | {t} | {'' if ok is None else verdict(ok)} |" for n, v, t, ok in rows]
    return "\n".join([*lines, "", *(f"![{title}]({rel})" for rel, title in figs.items())]) + "\n"


def invalid_run(report: dict[str, Any]) -> str | None:
    """Why a soak's figures describe no stack at all, or None: a run whose executor published no hand command (a
    node that never matched its peers' publishers, seen once: the executor logged "no measured pose yet" for the
    whole 600 s) would pass every counter check with 0 = 0."""
    if not report.get("run", {}).get("commands"):
        return "the executor published no hand command"
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=600.0, help="seconds of looped replay")
    ap.add_argument("--warmup", type=float, default=60.0, help="seconds after the replay start left out of the figures")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "soak")
    ap.add_argument("--bag", type=Path, default=ROOT / "bags" / "demo")
    ap.add_argument("--requests", type=int, default=20, help="requests of the model work alone")
    ap.add_argument("--no-write", action="store_true", help="print only; the PNGs go under --out")
    ap.add_argument("--domain-id", type=int, default=131, help="ROS domain (the test suite uses 1..100)")
    ap.add_argument("--observe", type=Path, help=argparse.SUPPRESS)  # the observer process
    a = ap.parse_args(argv)
    if a.observe:
        return observe(a.observe, a.domain_id)
    a.out = a.out.resolve()
    a.out.mkdir(parents=True, exist_ok=True)
    configure_ros_env(domain_id=a.domain_id)
    w0 = time.monotonic()
    samples, t0, rc = soak(a)
    w1 = time.monotonic()
    r = analyse(a, samples, t0)
    if (why := invalid_run(r["report"])) is not None:
        print(f"[soak] invalid run, nothing written: {why}; the node logs are under {a.out / 'logs'}", flush=True)
        return 1
    delay = r["final"]["inference_node"].get("obs_to_chunk_ms.p50", 1000.0) / 1e3  # only read with switch_policy rtc
    alone = measure_alone(a.bag, a.requests, r["report"]["run"].get("chunk_period_ms.p50") or 600.0, delay)
    walls = (w1 - w0, time.monotonic() - w1)
    from dextacwam_ros.eval.report import line_plot, write_json

    write_json(a.out / "soak.json", {**{k: v for k, v in r.items() if k not in ("procs", "chunks")}, "alone_ms": alone,
                                     "procs": {n: {k: v for k, v in p.items() if k not in ("t", "rss")} for n, p in r["procs"].items()}})
    fig_dir = a.out if a.no_write else ROOT / "docs" / "results"
    fig_dir.mkdir(parents=True, exist_ok=True)
    marks = {f"end of warm-up ({a.warmup:g} s)": a.warmup}
    line_plot(fig_dir / "soak_rss.png", {n: p["rss"] for n, p in r["procs"].items()}, "RSS per process, looped demo replay",
              "s since the replay started", "RSS (MiB)", x={n: p["t"] for n, p in r["procs"].items()}, vlines=marks)
    line_plot(fig_dir / "soak_obs_to_chunk.png", {"obs -> chunk at the observer": r["chunks"][1]}, "obs -> chunk per chunk",
              "s since the replay started", "ms", x=r["chunks"][0], vlines=marks)
    rel = "results/" if not a.no_write else f"{fig_dir}/"
    text = render(a, r, alone, {f"{rel}soak_rss.png": "RSS per process", f"{rel}soak_obs_to_chunk.png": "obs -> chunk"}, walls, rc)
    print(text)
    print(f"figures: {fig_dir / 'soak_rss.png'}, {fig_dir / 'soak_obs_to_chunk.png'}")
    if not a.no_write:
        write_section(ROOT / "docs" / "benchmarks.md", TAG, text)
        print(f"wrote {ROOT / 'docs' / 'benchmarks.md'} ({TAG})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
