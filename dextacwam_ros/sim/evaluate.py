"""dextacwam-sim-eval: evaluate a policy closed loop against the MuJoCo robot, one seeded episode after another.

    dextacwam-sim-eval --checkpoint C --task push --episodes N [--seed S] [--out DIR] [--synchronous] [--switch-policy P]
                       [--sim-time] [--lockstep L] [--max-s T]
    dextacwam-sim-eval --expert --task push --episodes N [--seed S] [--out DIR]       # the scripted reference
    python -m dextacwam_ros.sim.evaluate ...

Every episode runs the whole stack as `dextacwam-stack --sim` does (dextacwam_ros.bringup: one process per node
over real DDS, the same params file, the same per-node overrides; `--synchronous` is the bring-up's), started
fresh for the episode and stopped after it: nothing of one episode (the executor's last chunk and hold, the
inference node's memory frames, the tactile health) reaches the next. Episode i uses sim seed S + i. Once the
inference node reports ready, sim_node starts with the episode's seed and the task. Before the episode counts, the
camera node and (with touch) the tactile node must have published what the sim sends them (`--ingest-timeout`); a
stack whose ingestion stays silent did not come up (a DDS participant that never matched the sim's publishers),
so the episode is run again on a fresh stack, at most `--ingest-retries` times, and the restarts are counted
(`restarts`, `summary.stack_restarts`) instead of scoring the policy for data it never saw. The episode ends at the
first frame sim_node judges a success, or `--max-s` simulated seconds after its first command, or (no command)
`--start-timeout` wall seconds after the sim started.

`--expert` replaces the model (no inference or compressor node): the task's open-loop plan (sim.tasks.make_plan,
from the seed's cube start) is sent from this process as 54-step chunks, 5 per second, relative to the measured
EE pose at each chunk's stamp, to the real executor, which drives the sim as it drives it for the model. It is
the harness's known-good reference.

Writes OUT/report.json, OUT/summary.md, OUT/contact_sheet.png (head-camera frames of the first success and the
first failure) and per episode OUT/episodes/ep_<seed>/ (the monitor's report, the frames, the node logs).
The bookkeeping (seeds, counters, Wilson interval, figures) is ROS-free: dextacwam_ros/sim/eval_report.py.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from dextacwam_ros.core.rtc import SwitchPolicy
from dextacwam_ros.sim import eval_report as R
from dextacwam_ros.sim.config import SIM_TASKS

SHIPPED = "models/dextacwam_tiny_head.safetensors"
CAMERA_EVERY = 10     # keep every 10th head-camera frame (3 per simulated second) for the contact sheet
SHEET_FRAMES = 6


# ---- the expert's chunks (ROS-free) -----------------------------------------------------------------------------
def expert_chunk(plan: Any, t_start_ns: int, t0_ns: int, anchor: dict[str, np.ndarray],
                 hold: dict[str, np.ndarray], lay: Any) -> np.ndarray:
    """Relative EE poses [chunk_len, hands, 4, 4] of the plan (sim.tasks.make_plan: `targets(t)` {hand: pose}) from t0
    on, against the measured anchors at t0; a hand the plan does not move holds its start pose."""
    from dextacwam_ros.core import se3

    tau = (t0_ns - t_start_ns) / 1e9
    rel = np.empty((lay.chunk_len, len(lay.hands), 4, 4))
    for k in range(lay.chunk_len):
        targets = plan.targets(tau + k / lay.rate_hz)
        for j, h in enumerate(lay.hands):
            rel[k, j] = se3.relative(anchor[h], targets.get(h, hold[h]))
    return rel


# ---- the probe: this process's node -----------------------------------------------------------------------------
class EvalProbe:
    """An rclpy node in the evaluator: /diagnostics (the model's readiness), every node's /dextacwam/latency values,
    the measured EE poses, every CAMERA_EVERY-th head-camera frame (raw, decoded at the end), and the chunk
    publishers for the expert."""

    def __init__(self, camera: str) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import Image
        from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

        from dextacwam_ros.layout import load_layout
        from dextacwam_ros.nodes.common import CHUNK_QOS, COMMAND_QOS, DIAG_QOS, SENSOR_QOS, STATE_QOS

        self.rclpy = rclpy
        self.lay = lay = load_layout()
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("dextacwam_sim_eval", context=self.ctx)
        self.lock = threading.Lock()
        self._clear()
        n = self.node
        n.create_subscription(DiagnosticArray, lay.topic("diagnostics"), self._on_diag, DIAG_QOS)
        n.create_subscription(DiagnosticArray, lay.topic("latency"), self._on_latency, DIAG_QOS)
        for h in lay.hands:
            n.create_subscription(PoseStamped, lay.topic("ee_pose", hand=h), lambda m, h=h: self._on_pose(h, m), STATE_QOS)
        n.create_subscription(PoseStamped, lay.topic("ee_target", hand=lay.hands[0]), self._on_target, COMMAND_QOS)
        self.camera_topic = lay.topic("camera_raw", view=camera)
        n.create_subscription(Image, self.camera_topic, self._on_camera, SENSOR_QOS, raw=True)
        self.pub_arms = n.create_publisher(MultiDOFJointTrajectory, lay.topic("chunk_arms"), CHUNK_QOS)
        self.pub_hands = n.create_publisher(JointTrajectory, lay.topic("chunk_hands"), CHUNK_QOS)
        # the expert's chunks go out from this node's (real-time where permitted) spin thread, 5 per second
        from dextacwam_ros.nodes.common import STEADY

        n.create_timer(0.2, self._send_expert_chunk, clock=STEADY)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(n)
        self.thread = threading.Thread(target=self._spin, name="sim_eval_probe", daemon=True)
        self.thread.start()

    def _clear(self) -> None:
        """The episode's state, empty (a probe watches one episode: run_episode makes one per episode)."""
        with self.lock:
            self.ready = False
            self.latency: dict[str, dict[str, str]] = {}
            self.latency_t: dict[str, float] = {}
            self.poses: dict[str, dict[int, np.ndarray]] = {h: {} for h in self.lay.hands}
            self.frames_raw: list[bytes] = []
            self.digests: dict[int, str] = {}  # header stamp -> SHA-1 of the image data, every frame received
            self.n_camera = 0
            self.expert: tuple | None = None  # (plan, t_start_ns, hold poses) while an expert episode runs
            self.commanded = False  # the executor has published an EE target
            self.chunks_sent = 0

    def start_expert(self, plan: Any, t_start_ns: int, hold: dict[str, np.ndarray]) -> None:
        with self.lock:
            self.expert = (plan, t_start_ns, hold)

    def _send_expert_chunk(self) -> None:
        with self.lock:
            expert, commanded = self.expert, self.commanded
        got = self.common_pose() if expert is not None else None
        if got is None:
            return
        plan, t_start, hold = expert
        t0, anchor = got
        if not commanded:
            # the plan's clock starts with the executor's first command: until then (the executor has no EE pose at the
            # chunk's stamp yet, or the chunk is in flight) every chunk is the plan from its start, so a late first
            # command does not begin mid-plan (a jump through the cube)
            t_start = t0
            with self.lock:
                self.expert = (plan, t0, hold)
        self.publish_chunk(t0, expert_chunk(plan, t_start, t0, anchor, hold, self.lay))
        with self.lock:
            self.chunks_sent += 1

    def _on_target(self, _msg: Any) -> None:
        with self.lock:
            self.commanded = True

    def _spin(self) -> None:  # at the process's priority (own_priority)
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - context shut down at close
            pass

    def _on_diag(self, msg: Any) -> None:
        for st in msg.status:
            if st.name == "dextacwam/inference_node/model" and st.message.startswith("ready"):
                with self.lock:
                    self.ready = True

    def _on_latency(self, msg: Any) -> None:
        import msg_adapters as ma

        now = time.monotonic()
        with self.lock:
            for st in msg.status:
                key = st.hardware_id or st.name
                self.latency[key] = ma.status_values(st)
                self.latency_t[key] = now

    def _on_pose(self, hand: str, msg: Any) -> None:
        import msg_adapters as ma

        T = ma.pose_to_matrix(msg)
        with self.lock:
            d = self.poses[hand]
            d[ma.stamp_ns(msg)] = T
            if len(d) > 300:  # the newest 10 s
                for k in sorted(d)[: len(d) - 300]:
                    del d[k]

    def _on_camera(self, raw: bytes) -> None:
        import hashlib

        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import Image

        msg = deserialize_message(raw, Image)
        digest = hashlib.sha1(bytes(msg.data)).hexdigest()
        with self.lock:
            self.digests[int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)] = digest
            if self.n_camera % CAMERA_EVERY == 0:
                self.frames_raw.append(bytes(raw))
            self.n_camera += 1

    # -- queries --------------------------------------------------------------------------------
    def values(self) -> dict[str, dict[str, str]]:
        with self.lock:
            return {k: dict(v) for k, v in self.latency.items()}

    def sim_value(self, key: str, default: int = -1) -> int:
        with self.lock:
            return R.counter(self.latency, "sim_node", key, default)

    def common_pose(self) -> tuple[int, dict[str, np.ndarray]] | None:
        """The newest stamp at which both hands' EE poses were measured, and those poses."""
        with self.lock:
            common = set.intersection(*(set(d) for d in self.poses.values()))
            if not common:
                return None
            t = max(common)
            return t, {h: self.poses[h][t].copy() for h in self.lay.hands}

    def executor_listens(self) -> bool:
        """executor_node subscribes to the chunk topic (it is up and discovered)."""
        infos = self.node.get_subscriptions_info_by_topic(self.lay.topic("chunk_arms"))
        return any(i.node_name == "executor_node" for i in infos)

    def fresh_reports(self, nodes: list[str], since: float) -> bool:
        with self.lock:
            return all(self.latency_t.get(n, -1.0) >= since for n in nodes)

    def publish_chunk(self, t0_ns: int, rel: np.ndarray) -> None:
        import msg_adapters as ma

        arms, hands = ma.chunk_to_msgs(t0_ns, rel, np.zeros((self.lay.chunk_len, len(self.lay.hand_joint_names))), self.lay)
        self.pub_arms.publish(arms)
        self.pub_hands.publish(hands)

    def frames(self) -> list[tuple[int, np.ndarray]]:
        """The kept camera frames: (header stamp ns, RGB)."""
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import Image

        import msg_adapters as ma

        with self.lock:
            raws = list(self.frames_raw)
        out = []
        for raw in raws:
            msg = deserialize_message(raw, Image)
            out.append((ma.stamp_ns(msg), ma.image_to_array(msg, self.camera_topic)))
        return out

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.thread.join(timeout=2.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def task_settle_s(a: argparse.Namespace, overrides: dict[str, list[str]]) -> float:
    """sim_node's task_settle_s in this run (its success rule): the params file with the overrides, or its default."""
    from dextacwam_ros import bringup
    from dextacwam_ros.sim.config import SimParams

    v = bringup.node_params(a.params, "sim_node", overrides.get("sim_node", [])).get("task_settle_s")
    return SimParams().task_settle_s if v is None else float(v)


# ---- one episode ------------------------------------------------------------------------------------------------
def stack_overrides(a: argparse.Namespace, report: Path) -> dict[str, list[str]]:
    """The bring-up's per-node overrides for this run (dextacwam_ros.bringup.node_overrides), plus -p."""
    from dextacwam_ros import bringup

    argv = ["--params", str(a.params), "--report", str(report)]
    argv += ["--checkpoint", a.checkpoint] if a.checkpoint and not a.expert else []
    argv += ["--synchronous"] if a.synchronous else []
    argv += ["--switch-policy", a.switch_policy] if a.switch_policy else []
    argv += ["--sim-time"] if a.sim_time else []
    argv += ["--lockstep", f"{a.lockstep:g}", "--sim"] if a.lockstep else []
    for p in a.param:
        argv += ["-p", p]
    return bringup.node_overrides(bringup.parse_args(argv))


def run_episode(a: argparse.Namespace, camera: str, index: int, seed: int, ep_dir: Path) -> tuple[R.Episode, list]:
    from dextacwam_ros import bringup
    from dextacwam_ros.sim.tasks import make_plan, seeded_cube_start

    # one probe per episode, closed before the episode's stack stops: Fast DDS 3.2 can deadlock in a participant
    # that is removing peers which just left (dextacwam_ros.bringup.ReadyWatcher.close), so no participant of this
    # process outlives a stack it watched
    probe = EvalProbe(camera=camera)
    lay = probe.lay
    t_wall = time.monotonic()
    report = ep_dir / "stack_report.json"
    overrides = stack_overrides(a, report)
    b = bringup.Bringup(a.params, ep_dir / "logs", overrides)
    # the nodes dextacwam-stack starts: no tactile node or compressor for a vision-only model; the expert stands in
    # for the inference node and needs no compressor
    names, _ = bringup.node_names(a.params, overrides, without=("inference_node", "compressor_node") if a.expert else (),
                                  check_model=not a.expert)
    status, note = "timeout", ""
    frames: list = []
    digests: dict[int, str] = {}
    try:
        for name in names:
            b.start(name)

        def dead() -> str:
            gone = b.dead()
            return "; ".join(f"{c.name} exited with {c.proc.returncode}: {b.tail(c.name, 8)}" for c in gone)

        def wait(pred: Any, timeout_s: float, what: str) -> None:
            t0 = time.monotonic()
            while not pred():
                if (why := dead()):
                    raise EpisodeError(f"{what}: {why}")
                if time.monotonic() - t0 > timeout_s:
                    raise EpisodeError(f"{what}: not within {timeout_s:.0f} s")
                time.sleep(0.05)

        if a.expert:
            wait(probe.executor_listens, a.ready_timeout, "executor_node subscribing to the chunks")
        else:
            wait(lambda: probe.ready, a.ready_timeout, "inference_node ready")
        b.start("sim_node", bringup.sim_params(seed, a.task, names if a.lockstep else None))
        t_sim = time.monotonic()
        wait(lambda: probe.common_pose() is not None and probe.sim_value("frames") > 0, a.start_timeout, "sim_node publishing")
        # every ingestion node passes the sim's data on: a participant that never matched the sim's publishers (seen
        # about once in 20 fresh stacks here) would otherwise be an episode the policy never saw, scored as its failure
        t_ing = time.monotonic()
        while missing := R.ingestion_missing(probe.values(), names, lay.hands):
            if (why := dead()):
                raise EpisodeError(f"waiting for the ingestion nodes: {why}")  # a crash: an error, not restarted
            if time.monotonic() - t_ing > a.ingest_timeout:
                raise EpisodeError(f"{R.INGESTION_FAILED}: {'; '.join(missing)} {a.ingest_timeout:.0f} s after the "
                                   "sim started publishing")
            time.sleep(0.05)
        if a.expert:
            t_start, hold = probe.common_pose()  # type: ignore[misc]
            cube = seeded_cube_start(seed, lay, a.task)
            plan = make_plan(a.task, cube, {h: hold[h][:3, 3] for h in lay.hands}, tuple(lay.hands))
            probe.start_expert(plan, t_start, hold)
        max_frames = int(round(a.max_s * lay.rate_hz))
        # a guard only: the limit is in simulated time (which in lock-step runs as fast as the stack computes)
        wall_limit = a.start_timeout + (40.0 if a.lockstep else 4.0) * a.max_s + 60.0
        stalls = R.StallWatch()
        while True:
            if (why := dead()):
                status, note = "error", why
                break
            if a.lockstep and (n := stalls.after_start(probe.sim_value("first_command_frame"),
                                                       probe.sim_value("lockstep_stalls", 0))):
                raise EpisodeError(f"{R.LOCKSTEP_STALLED}: sim_node went on without a node's grants ({n} times "
                                   "after the first command; sim_node.log names the node)")
            if probe.sim_value("task_success_frame") >= 0:
                status = "success"
                break
            first, frames_now = probe.sim_value("first_command_frame"), probe.sim_value("frames", 0)
            if first >= 0 and frames_now - first >= max_frames:
                status = "timeout"
                break
            if first < 0 and time.monotonic() - t_sim > a.start_timeout:
                status, note = "no_command", f"no command reached the sim within {a.start_timeout:.0f} s"
                break
            if time.monotonic() - t_sim > wall_limit:
                status, note = "timeout", f"wall-clock guard: {wall_limit:.0f} s"
                break
            time.sleep(0.02)
        # the counters: every node's first report after the end (bounded; a node that does not report keeps its last)
        t_end = time.monotonic()
        deadline = t_end + 5.0
        while not probe.fresh_reports(names + ["sim_node"], t_end) and time.monotonic() < deadline:
            time.sleep(0.05)
        values = probe.values()
        frames = probe.frames()
        with probe.lock:
            digests = dict(probe.digests)
    except EpisodeError as exc:
        status, note = "error", str(exc)
        values = probe.values()
    finally:
        probe.close()
        stopped = stop_stack(b)
        note = "; ".join(x for x in (note, stopped) if x)
    ep = R.episode_from_counters(index, seed, values, lay.rate_hz, status, time.monotonic() - t_wall, note)
    (ep_dir / "latency_values.json").write_text(json.dumps(values, indent=1, sort_keys=True))
    (ep_dir / "frame_digests.json").write_text(json.dumps(frame_digests(digests, values, lay)))
    return ep, frames_rel(frames, values, lay)


def stop_stack(b: Any) -> str:
    """Stop the episode's processes (Bringup.stop: SIGINT, SIGKILL after the grace period). On a machine loaded with
    real-time work a killed process took longer than the bring-up's 5 s to be reaped: wait for it longer instead of
    failing the run. Returns a note when that happened."""
    import subprocess

    try:
        b.stop(grace_s=5.0)
        return ""
    except subprocess.TimeoutExpired as exc:
        slow = []
        for c in list(b.children):
            try:
                c.proc.wait(timeout=60.0)
            except subprocess.TimeoutExpired:
                slow.append(c.name)
        b.children = []
        return f"stopping the stack: {exc}" + (f"; still running after 60 s: {slow}" if slow else "")


class EpisodeError(RuntimeError):
    """The stack did not come up or a process died: the episode is recorded as an error."""


def frame_digests(digests: dict[int, str], values: dict, lay: Any) -> dict[str, str]:
    """{sim frame number: SHA-1 of the camera image} of every frame the probe received: two runs of one seed are
    the same episode where these agree (benchmarks/bench_lockstep.py)."""
    origin = R.counter(values, "sim_node", "stamp_origin_ns", 0)
    return {str(int(round((t - origin) / lay.period_ns))): d for t, d in sorted(digests.items())}


def frames_rel(frames: list[tuple[int, np.ndarray]], values: dict, lay: Any) -> list[tuple[float, np.ndarray]]:
    """(simulated s since the first command, RGB) for each kept frame (since the sim's start when no command came)."""
    origin = R.counter(values, "sim_node", "stamp_origin_ns", 0)
    first = max(R.counter(values, "sim_node", "first_command_frame", -1), 0)
    return [(((t - origin) / lay.period_ns - first) / lay.rate_hz, img) for t, img in frames]


# ---- the run ----------------------------------------------------------------------------------------------------
def variant_name(a: argparse.Namespace) -> str:
    base = "expert" if a.expert else ("synchronous" if a.synchronous else "async")
    base = f"{base}, {a.switch_policy}" if a.switch_policy else base
    return f"{base}, lock-step {a.lockstep * 1e3:.0f} ms" if a.lockstep else base


def evaluate(a: argparse.Namespace) -> dict[str, Any]:
    from dextacwam_ros.ros_env import configure_ros_env

    domain = a.domain_id if a.domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID", 1 + os.getpid() % 100))
    configure_ros_env(os.environ, domain_id=domain)
    os.environ["PYTHONUNBUFFERED"] = "1"
    out = Path(a.out)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    seeds = R.episode_seeds(a.seed, a.episodes)
    variant = variant_name(a)
    t0 = time.monotonic()
    sched = own_priority("inference_node" if a.expert else "monitor_node")
    camera = a.camera or probe_camera()
    episodes: list[R.Episode] = []
    kept: dict[int, list] = {}
    try:
        for i, seed in enumerate(seeds):
            ep_dir = out / "episodes" / f"ep_{seed:05d}"
            ep_dir.mkdir(parents=True, exist_ok=True)
            ep, frames = run_episode(a, camera, i, seed, ep_dir)
            failed: list[str] = []
            while ep.status == "error" and ep.note.startswith(R.RESTARTABLE) and len(failed) < a.ingest_retries:
                failed.append(ep.note)
                (ep_dir / "logs").rename(ep_dir / f"logs_restart{len(failed)}")  # the failed stack's logs stay
                print(f"[sim-eval] {variant} episode {i + 1}/{len(seeds)} seed {seed}: "
                      f"{'lock-step stalled' if ep.note.startswith(R.LOCKSTEP_STALLED) else 'the stack did not come up'} "
                      f"({ep.note[:200]}); a fresh stack for the same seed", flush=True)
                ep, frames = run_episode(a, camera, i, seed, ep_dir)
            if failed:
                ep.restarts = len(failed)
                ep.note = "; ".join(x for x in [ep.note, *(f"restart {k + 1}: {n}" for k, n in enumerate(failed))] if x)
            episodes.append(ep)
            picked = R.pick_frames([t for t, _ in frames], ep.duration_s, SHEET_FRAMES)
            sel = [frames[j] for j in picked]
            if sel:
                np.savez_compressed(ep_dir / "frames.npz", t_s=np.array([t for t, _ in sel]),
                                    images=np.stack([img[::2, ::2] for _, img in sel]))
                kept[i] = sel
            print(f"[sim-eval] {variant} episode {i + 1}/{len(seeds)} seed {seed}: {ep.status}"
                  + (f" at {ep.time_to_success_s:.2f} s" if ep.success else "")
                  + f"; drops {ep.drops}, clamped {ep.clamped_ticks}, idle {ep.idle_ticks}, chunks {ep.chunks}"
                  + f" ({ep.wall_s:.0f} s wall){'; ' + ep.note[:300] if ep.note else ''}", flush=True)
            if i + 1 < len(seeds):
                finish(a, out, variant, seeds, episodes, kept, domain, t0, partial=True)  # a run cut short keeps its episodes
    finally:
        restore_priority(sched)
    return finish(a, out, variant, seeds, episodes, kept, domain, t0)


def finish(a: argparse.Namespace, out: Path, variant: str, seeds: list[int], episodes: list[R.Episode], kept: dict[int, list],
           domain: int, t0: float, partial: bool = False) -> dict[str, Any]:
    """Write report.json, summary.md and the contact sheet for the episodes run so far."""
    figures: dict[str, str] = {}
    rows = [(R.row_label(e), [(t, img[::2, ::2]) for t, img in kept[e.index]]) for e in R.sheet_episodes(episodes)
            if e.index in kept]
    if rows and not partial:
        R.contact_sheet(out / "contact_sheet.png", rows, f"{variant} on {a.task}: head camera, time from the first command")
        figures["contact_sheet.png"] = f"{variant}: head camera frames of " + " and ".join(
            "a success" if e.success else "a failure" for e in R.sheet_episodes(episodes) if e.index in kept)
    policy = (f"scripted expert (sim.tasks.make_plan: {a.task}'s open-loop plan as chunks through the executor)" if a.expert
              else f"checkpoint {a.checkpoint or SHIPPED + ' (params file default)'}, "
                   f"{'synchronous (infer, then play the chunk)' if a.synchronous else 'asynchronous'}"
                   + (f", switch policy {a.switch_policy}" if a.switch_policy else ""))
    report = {
        "meta": {"variant": variant, "task": a.task, "policy": policy, "checkpoint": None if a.expert else (a.checkpoint or SHIPPED),
                 "mode": variant, "episodes": len(seeds), "episodes_run": len(episodes), "complete": not partial,
                 "seed": a.seed, "seeds": seeds, "max_s": a.max_s,
                 "task_settle_s": task_settle_s(a, stack_overrides(a, out / "stack_report.json")),
                 "start_timeout_s": a.start_timeout, "params": str(a.params), "overrides": list(a.param),
                 "domain_id": domain, "wall_s": round(time.monotonic() - t0, 1),
                 "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}",
                 "time_base": "simulated seconds (sim_node frames / layout rate); time to success from the first command"},
        "summary": R.summarise(episodes),
        "episodes": [e.as_dict() for e in episodes],
        "figures": figures,
    }
    R.write_report(out, report)
    return report


def own_priority(like: str) -> tuple[int, int] | None:
    """This process at a stack node's real-time priority (where permitted): the monitor's when it only observes, the
    inference node's message-thread priority when it sends the expert's chunks in that node's place. Set on the main
    thread before rclpy starts, so every thread of it has it. At normal priority on a loaded machine the main thread,
    preempted while it held the GIL, stalled the probe's thread, and at the monitor's the probe fell behind other
    real-time work: the expert's chunks reached the executor up to 1.5 s old (refused TOO_OLD). The stack's processes it
    starts inherit it until they apply their own (stack.NodeSpec). Returns the previous policy and priority."""
    from dextacwam_ros import stack
    from dextacwam_ros.core.realtime import set_fifo

    try:
        before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    except (AttributeError, OSError):
        return None
    spec = stack.node(like)
    why = set_fifo(max(spec.process_priority, spec.spin_priority))
    if why:
        print(f"[sim-eval] {why}", flush=True)
    return before


def restore_priority(before: tuple[int, int] | None) -> None:
    if before is not None:
        try:
            os.sched_setscheduler(0, before[0], os.sched_param(before[1]))
        except (PermissionError, OSError):
            pass


def probe_camera() -> str:
    from dextacwam_ros.layout import load_layout

    return load_layout().cameras[0]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from dextacwam_ros.layout import params_dir

    ap = argparse.ArgumentParser(prog="dextacwam-sim-eval", description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="", help=f"model checkpoint (default: the params file's, {SHIPPED}); 'none': untrained")
    ap.add_argument("--task", choices=SIM_TASKS, default="push")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0, help="episode i runs sim seed SEED + i")
    ap.add_argument("--out", type=Path, default=Path("out/sim_eval"))
    ap.add_argument("--synchronous", action="store_true", help="the authors' infer-then-play client (dextacwam-stack --synchronous)")
    ap.add_argument("--switch-policy", choices=[p.value for p in SwitchPolicy], default=None,
                    help="chunk switches for the inference node and the executor together (dextacwam-stack "
                    "--switch-policy; default: the params file's)")
    ap.add_argument("--sim-time", action="store_true",
                    help="every stack node on use_sim_time, driven by sim_node's /clock (dextacwam-stack --sim-time); "
                    "with -p sim_node:real_time_factor:=F the whole stack runs F x real time")
    ap.add_argument("--lockstep", type=float, default=0.0, metavar="SECONDS",
                    help="lock-step on /clock (dextacwam-stack --lockstep): the sim steps only when the stack is done "
                    "with each frame, every chunk plays SECONDS after its observation; the same on any machine")
    ap.add_argument("--expert", action="store_true", help="no model: the task's scripted plan as chunks through the executor")
    ap.add_argument("--max-s", type=float, default=10.0, help="simulated seconds after the first command before an episode fails")
    ap.add_argument("--start-timeout", type=float, default=90.0,
                    help="wall seconds for the stack to come up, the sim to publish and the first command to reach it")
    ap.add_argument("--ready-timeout", type=float, default=180.0, help="wall seconds for the inference node to be ready")
    ap.add_argument("--ingest-timeout", type=float, default=30.0,
                    help="wall seconds after the sim starts publishing for the camera and tactile nodes to publish")
    ap.add_argument("--ingest-retries", type=int, default=1,
                    help="fresh stacks for an episode whose ingestion published nothing, or whose lock-step stalled "
                    "(counted as restarts)")
    ap.add_argument("--params", type=Path, default=params_dir() / "stack.yaml", help="ROS 2 params file for every node")
    ap.add_argument("--camera", default="", help="camera for the contact sheet (default: the layout's first)")
    ap.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's, else one per process)")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NODE:NAME:=VALUE",
                    help="extra parameter for one node, e.g. sim_node:camera_height:=120")
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error("--episodes must be >= 1")
    if a.expert and (a.synchronous or a.checkpoint):
        ap.error("--expert runs no model: no --checkpoint or --synchronous")
    if a.expert and a.lockstep:
        ap.error("--lockstep needs the inference node's grants: not with --expert")
    if a.lockstep:
        a.sim_time = True
    return a


def _on_term(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)  # unwinds through evaluate(): the episode's stack is stopped


def main(argv: list[str] | None = None) -> int:
    import signal

    a = parse_args(argv)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_term) if main_thread else None
    try:
        report = evaluate(a)
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    s = report["summary"]
    lo, hi = s["success_ci95"]
    print(f"[sim-eval] {report['meta']['variant']}: {s['successes']}/{s['episodes']} successes "
          f"(95 % CI {lo:.2f}-{hi:.2f}); report {Path(a.out) / 'report.json'}", flush=True)
    return 1 if s["statuses"]["error"] else 0


if __name__ == "__main__":
    sys.exit(main())
