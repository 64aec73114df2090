"""Bring-up: start every node of the stack as its own process, optionally replay a bag through it.

    dextacwam-stack --bag bags/demo --record out/demo_commands --report out/report.json

Starts the processes of the node table (dextacwam_ros/stack.py) with one params file, waits until
the inference node reports ready (model built/loaded and warmed up), then starts the bag replay.
Ctrl-C / SIGTERM (or the end of the replay) stops every process: SIGINT to each, then SIGKILL
for any still alive after the grace period; children run in their own sessions so none is
orphaned. The DDS settings the stack needs are set here (ros_env.configure_ros_env), not in the
user's shell.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from dextacwam_ros import stack
from dextacwam_ros.core.rtc import SwitchParams, SwitchPolicy
from dextacwam_ros.core.shm_prefault import ShmPrefault
from dextacwam_ros.core.stack_params import ShmPrefaultParams
from dextacwam_ros.layout import params_dir
from dextacwam_ros.nodes.runner import PARENT_PID_ENV
from dextacwam_ros.ros_env import clean_shm_zombies, configure_ros_env
from dextacwam_ros.stopflag import StopFlag


@dataclass
class Child:
    name: str
    proc: subprocess.Popen[bytes]
    log_path: Path
    started_s: float = field(default_factory=time.monotonic)


class Bringup:
    def __init__(self, params_file: Path, log_dir: Path, overrides: dict[str, list[str]] | None = None,
                 domain_id: int | None = None) -> None:
        self.params_file = params_file
        self.log_dir = log_dir
        self.overrides = overrides or {}
        self.children: list[Child] = []
        self.resources: dict[str, dict[str, float]] = {}
        self.env = dict(os.environ)
        configure_ros_env(self.env, domain_id=domain_id)
        self.env["PYTHONUNBUFFERED"] = "1"
        log_dir.mkdir(parents=True, exist_ok=True)
        # before any child: shared-memory files that killed processes left behind (a previous stack, a previous
        # sim-eval episode) can keep a new participant from receiving anything over shared memory (ros_env)
        self.shm_clean = clean_shm_zombies()

    def command(self, spec: stack.NodeSpec, extra: list[str] | None = None, node_name: str = "") -> list[str]:
        """The node's command line, with a params file that has this run's overrides merged in.

        (A --params-file value wins over a -p on the same command line in rcl, whatever the order, so
        overrides are written into a per-node copy of the params file instead.)
        """
        kvs = self.overrides.get(spec.name, []) + list(extra or [])
        params = self.params_file
        if kvs:
            params = self.log_dir / f"{spec.name}.params.yaml"
            params.write_text(yaml.safe_dump(merge_overrides(self.params_file, node_name or spec.name, kvs)), encoding="utf-8")
        own = ["--params-file", str(params_dir() / spec.params)] if spec.params else []
        rename = ["-r", f"__node:={node_name}"] if node_name else []  # e.g. one bridge per side: two names
        return [sys.executable, "-m", spec.module, "--ros-args", *rename, *own, "--params-file", str(params)]

    def start(self, name: str, extra: list[str] | None = None, node_name: str = "") -> Child:
        spec = stack.node(name)
        env = dict(self.env)
        threads = str(spec.torch_threads)
        # Several torch processes share the cores: OpenMP threads must sleep, not spin, while they wait
        # (spinning workers of one process starve the others: 2-3x slower inference measured here).
        env.update(OMP_NUM_THREADS=threads, MKL_NUM_THREADS=threads, DEXTACWAM_TORCH_THREADS=threads,
                   OMP_WAIT_POLICY=env.get("OMP_WAIT_POLICY", "PASSIVE"))
        for k, v in spec.priority_env().items():  # the node table's priorities (core.realtime); the caller's env wins
            env.setdefault(k, v)
        env[PARENT_PID_ENV] = str(os.getpid())  # the node ends itself when this process dies (nodes/runner.py)
        log_path = self.log_dir / f"{name}.log"
        fh = open(log_path, "wb")  # noqa: SIM115 - owned by the child for its lifetime
        proc = subprocess.Popen(self.command(spec, extra, node_name), stdout=fh, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
        fh.close()
        child = Child(name, proc, log_path)
        self.children.append(child)
        return child

    def sample_resources(self, private: bool = False) -> None:
        """Track each child's peak RSS and CPU time (psutil), for the report. private=True also reads
        its USS and PSS (smaps: ~10 ms per process, so only at the end of a run). RSS counts the
        shared libraries (torch, diffusers) in every process that maps them; USS is the memory only
        that process holds, PSS its share of all it maps."""
        import psutil

        for c in self.children:
            try:
                p = psutil.Process(c.proc.pid)
                rss = p.memory_info().rss
                cpu = p.cpu_times()
                full = p.memory_full_info() if private else None
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                continue
            r = self.resources.setdefault(c.name, {"rss_peak_mb": 0.0, "cpu_s": 0.0, "wall_s": 0.0})
            r["rss_peak_mb"] = max(r["rss_peak_mb"], rss / 2**20)
            r["cpu_s"] = cpu.user + cpu.system
            r["wall_s"] = time.monotonic() - c.started_s
            if full is not None:
                r["uss_end_mb"], r["pss_end_mb"] = full.uss / 2**20, full.pss / 2**20

    def resource_report(self) -> dict[str, dict[str, float]]:
        return {n: {"cpu_pct": round(100 * r["cpu_s"] / max(r["wall_s"], 1e-9), 1), "rss_peak_mb": round(r["rss_peak_mb"], 1),
                    "cpu_s": round(r["cpu_s"], 2),
                    **{k: round(r[k], 1) for k in ("uss_end_mb", "pss_end_mb") if k in r}}
                for n, r in self.resources.items()}

    def dead(self) -> list[Child]:
        return [c for c in self.children if c.proc.poll() is not None]

    def stop(self, grace_s: float = 5.0, names: list[str] | None = None) -> dict[str, int | None]:
        """SIGINT every (named) child, wait up to grace_s in total, SIGKILL what is left. Children whose node table
        entry says stop_last (the monitor) are stopped after the others have exited, with a grace_s of their own."""
        targets = [c for c in self.children if names is None or c.name in names]
        last = [c for c in targets if stack.node(c.name).stop_last]
        codes = self._stop_now([c for c in targets if c not in last], grace_s)
        return {**codes, **self._stop_now(last, grace_s)} if last else codes

    def _stop_now(self, targets: list[Child], grace_s: float) -> dict[str, int | None]:
        for c in targets:
            if c.proc.poll() is None:
                try:
                    os.killpg(c.proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        codes: dict[str, int | None] = {}
        for c in targets:
            try:
                codes[c.name] = c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(c.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                c.proc.wait(timeout=5.0)
                codes[c.name] = None  # needed SIGKILL
        for c in targets:  # reap any grandchildren left in the session
            try:
                os.killpg(c.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self.children = [c for c in self.children if c not in targets]
        return codes

    def tail(self, name: str, lines: int = 30) -> str:
        for c in self.children:
            if c.name == name:
                return "\n".join(c.log_path.read_text(errors="replace").splitlines()[-lines:])
        path = self.log_dir / f"{name}.log"
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:]) if path.exists() else ""


def merge_overrides(params_file: Path, node: str, kvs: list[str]) -> dict:
    """The params file's content with `name:=value` overrides set in the node's section (and in the `/**`
    section where the name is set there too: the result is this node's own copy, so either way only this
    node sees the new value, whichever section rcl reads last)."""
    data = yaml.safe_load(params_file.read_text(encoding="utf-8")) or {}
    section = data.setdefault(node, {}).setdefault("ros__parameters", {})
    common = (data.get("/**") or {}).get("ros__parameters") or {}
    for kv in kvs:
        name, sep, value = kv.partition(":=")
        if not sep or not name:
            raise ValueError(f"parameter override {kv!r} for {node}: expected name:=value")
        section[name] = yaml.safe_load(value) if value != "" else ""
        if name in common:
            common[name] = section[name]
    return data


def node_params(params_file: Path, node: str, kvs: list[str] | None = None) -> dict:
    """The parameter values a node gets from the params file and its `name:=value` overrides: its own section
    over the `/**` section (as rcl applies them to a node named `node`), flat {name: value}."""
    data = merge_overrides(params_file, node, kvs or [])
    return {**((data.get("/**") or {}).get("ros__parameters") or {}), **data[node]["ros__parameters"]}


def replay_topics(bag: Path, params_file: Path, overrides: dict[str, list[str]]) -> list[str]:
    """The bag's topics that the stack subscribes to (the configured cameras, fingertips, joint
    states, EE poses). Replaying the others (unused cameras, wrenches, recorded commands) only costs
    CPU on a machine the stack shares with the replay."""
    from dextacwam_ros.bagio import open_bag
    from dextacwam_ros.layout import load_layout

    cameras = node_params(params_file, "camera_node", overrides.get("camera_node", [])).get("cameras")
    wanted = load_layout().robot_input_topics(tuple(cameras) if cameras else None)
    with open_bag(bag) as b:
        present = set(b.topics())
    chosen = [t for t in wanted if t in present]
    if not chosen:
        raise SystemExit(f"[bringup] {bag} holds none of the stack's input topics {wanted}; it has {sorted(present)}")
    return chosen


# The nodes that take part in the lock-step (core.lockstep), of those that run.
LOCKSTEP_NODES = ("tactile_node", "inference_node", "executor_node")


def sim_params(seed: int, task: str = "push", lockstep_nodes: list[str] | None = None) -> list[str]:
    """sim_node's per-episode parameters as the bring-up gives them (the rest comes from the params file);
    lockstep_nodes: the running nodes, of which the lock-step participants are taken (None: no lock-step)."""
    out = [f"seed:={int(seed)}", f"task:={task}"]
    if lockstep_nodes is not None:
        names = [n for n in LOCKSTEP_NODES if n in lockstep_nodes]
        out += ["lockstep:=true", "lockstep_participants:=[" + ",".join(f"'{n}'" for n in names) + "]"]
    return out


def replay_topics_param(bag: Path, params_file: Path, overrides: dict[str, list[str]]) -> str:
    """The bag_replay `topics` parameter (`topics:=[...]`) for replay_topics()."""
    return "topics:=[" + ",".join(f"'{t}'" for t in replay_topics(bag, params_file, overrides)) + "]"


# Nodes with no role for a vision-only model (tactile_mode "none"): fingertip ingestion and tactile compression.
TACTILE_NODES = ("tactile_node", "compressor_node")


def vision_only(params_file: Path, overrides: dict[str, list[str]]) -> bool:
    """True when the inference node's model (its checkpoint's embedded config, no weights read; or its
    model_config) has no tactile views. A model that cannot be read counts as one with touch (every node
    starts, and the model nodes report why they cannot load it)."""
    from dextacwam_ros.core.params import build, fields_of
    from dextacwam_ros.policy.loading import ModelSource, model_config_of

    values = node_params(params_file, "inference_node", overrides.get("inference_node", []))
    names = {name for name, _, _ in fields_of(ModelSource)}
    try:
        return not model_config_of(build(ModelSource, {k: v for k, v in values.items() if k in names})).has_tactile
    except Exception as exc:  # noqa: BLE001 - the nodes say what is wrong with it
        print(f"[bringup] cannot read the inference node's model config ({type(exc).__name__}: {exc})", flush=True)
        return False


def node_names(params_file: Path, overrides: dict[str, list[str]], split: str | None = None, monitor: bool = True,
               without: tuple[str, ...] = (), check_model: bool = True) -> tuple[list[str], list[str]]:
    """The nodes dextacwam-stack starts, in start order: one side of a split deployment (or the core nodes),
    the monitor unless `monitor` is false or the side is the GPU's, less `without`; with `check_model`, less
    the tactile nodes when the inference node's model is vision-only. Returns (names, the tactile nodes left
    out for a vision-only model)."""
    names = list(stack.SPLIT[split]) if split else [s.name for s in stack.core_nodes()]
    names += ["monitor_node"] if monitor and split != "gpu" else []
    names = [n for n in names if n not in without]
    if not (check_model and vision_only(params_file, overrides)):
        return names, []
    return [n for n in names if n not in TACTILE_NODES], [n for n in names if n in TACTILE_NODES]


class ReadyWatcher:
    """Watches /diagnostics (from this process) for the inference node reporting ready."""

    def __init__(self, env: dict[str, str]) -> None:
        os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                               "FASTDDS_BUILTIN_TRANSPORTS", "AMENT_PREFIX_PATH") if k in env})
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        # args=[]: not sys.argv, whose "-p node:name:=value" rcl would read as (deprecated) remap rules
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("dextacwam_bringup", context=self.context)
        self.ready = threading.Event()
        self.last_status: dict[str, str] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 20)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        # a daemon: a DDS call that never returns at shutdown must not keep the process alive
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - context shut down
            pass

    def _on_diag(self, msg: object) -> None:
        for st in msg.status:  # type: ignore[attr-defined]
            self.last_status[st.name] = f"{int.from_bytes(st.level, 'little') if isinstance(st.level, bytes) else st.level}:{st.message}"
            if st.name == "dextacwam/inference_node/model" and st.message.startswith("ready"):
                self.ready.set()

    def close(self, timeout_s: float = 10.0) -> bool:
        """Shut the watcher's node down within timeout_s; False if the rclpy/DDS calls did not return by then.

        Close it before stopping the nodes. Fast DDS 3.2 can deadlock inside a participant that is removing
        remote participants which just left (eProsima/Fast-DDS#6502: a discovery thread holding the PDP mutex
        waits in ResourceEvent::unregister_timer for the event thread, which waits for that mutex); destroying
        an entity of that participant then waits forever, holding the GIL. The calls run in a daemon thread with
        a time bound, which helps where a call blocks without the GIL; the order is what avoids the deadlock."""
        def _close() -> None:
            self.executor.shutdown(timeout_sec=1.0)
            self.thread.join(timeout=2.0)
            self.node.destroy_node()
            self._rclpy.try_shutdown(context=self.context)

        closer = threading.Thread(target=_close, daemon=True, name="ready_watcher_close")
        closer.start()
        closer.join(timeout_s)
        return not closer.is_alive()


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="dextacwam-stack", description="Start the dextacwam_ros stack (one process per node).")
    ap.add_argument("--params", type=Path, default=params_dir() / "stack.yaml", help="ROS 2 params file for every node")
    ap.add_argument("--bag", type=Path, help="bag to replay through the stack (default: none, live topics)")
    ap.add_argument("--rate", type=float, default=1.0, help="bag replay rate factor")
    ap.add_argument("--sim", action="store_true", help="drive the MuJoCo robot (sim_node, docs/sim.md) in place of a bag "
                    "replay: it starts once the inference node is ready, as the replay does")
    ap.add_argument("--sim-seed", type=int, default=0, help="--sim: the episode seed (cube pose, colours, sensor looks)")
    ap.add_argument("--sim-task", default="push", help="--sim: the task sim_node judges ('' for none)")
    ap.add_argument("--loop", action="store_true", help="loop the bag")
    ap.add_argument("--loops", type=int, default=0, help="loop the bag this many times, then stop (implies --loop)")
    ap.add_argument("--all-topics", action="store_true",
                    help="replay every topic of the bag (default: only the robot topics the stack subscribes to)")
    ap.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds of replay (0: end of bag)")
    ap.add_argument("--record", type=Path, help="write the executed commands and chunks to this rosbag2 (MCAP) directory")
    ap.add_argument("--report", type=Path, help="write the latency report (JSON) here")
    ap.add_argument("--log-dir", type=Path, default=Path("out/logs"), help="per-node log files")
    ap.add_argument("--checkpoint", default="", help="model checkpoint (safetensors); default: the shipped model "
                    "(params/stack.yaml); 'none': the seeded, untrained model from the config")
    ap.add_argument("--model-config", default="", help="model config name or YAML (default from the params file)")
    ap.add_argument("--switch-policy", choices=[p.value for p in SwitchPolicy], default=None,
                    help="chunk switches: naive, blend or rtc, for the inference node and the executor together "
                    "(default: the params file's switch_policy)")
    ap.add_argument("--sim-time", action="store_true",
                    help="simulated time: the replay publishes /clock from the bag's own stamps (restamp off) and "
                    "every node runs with use_sim_time:=true, so --rate slows or speeds up the whole stack")
    ap.add_argument("--synchronous", action="store_true",
                    help="baseline: infer, then play the whole chunk (the authors' client), for comparison")
    ap.add_argument("--lockstep", type=float, default=0.0, metavar="SECONDS",
                    help="--sim only: lock-step on /clock (docs/sim.md): the world steps only when the stack is done with "
                    "each frame, and every chunk plays from exactly SECONDS (whole frames) after its observation, "
                    "whatever the machine's speed; implies --sim-time")
    ap.add_argument("--ready-timeout", type=float, default=180.0, help="seconds to wait for the inference node")
    ap.add_argument("--no-monitor", action="store_true", help="do not start the monitor node")
    ap.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for every process")
    ap.add_argument("--split", choices=sorted(stack.SPLIT), help="run one side of the split deployment (docs/remote.md): "
                    "robot (ingestion, executor, monitor, replay) or gpu (compression, inference), linked by zenoh_bridge")
    ap.add_argument("--zenoh-config", default="", help="Zenoh config file of this side's bridge "
                    "(default: params/zenoh_<side>.yaml)")
    ap.add_argument("--zenoh-connect", default="", help="endpoints the bridge connects to, e.g. tcp/10.0.0.2:7447")
    ap.add_argument("--zenoh-listen", default="", help="endpoints the bridge listens on, e.g. tcp/0.0.0.0:7447")
    ap.add_argument("--compress-images", action="store_true",
                    help="split: images cross as PNG (tactile) / JPEG (cameras); set the same on both sides")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NODE:NAME:=VALUE",
                    help="extra parameter for one node, e.g. executor_node:blend_steps:=8")
    return ap.parse_args(argv)


def node_overrides(a: argparse.Namespace) -> dict[str, list[str]]:
    """Per-node `name:=value` overrides from the command line (-p and the flags that stand for parameters)."""
    overrides: dict[str, list[str]] = {}
    for item in a.param:
        node_name, _, kv = item.partition(":")
        overrides.setdefault(node_name, []).append(kv)
    if a.checkpoint:
        overrides.setdefault("inference_node", []).append(f"checkpoint:={a.checkpoint}")
        overrides.setdefault("compressor_node", []).append(f"checkpoint:={a.checkpoint}")
    if a.model_config:
        overrides.setdefault("inference_node", []).append(f"model_config:={a.model_config}")
        overrides.setdefault("compressor_node", []).append(f"model_config:={a.model_config}")
    if a.switch_policy:
        from dextacwam_ros.node_configs import NODE_CONFIGS

        for node, configs in NODE_CONFIGS.items():  # every node that reads the one stack-wide key
            if any(cls is SwitchParams for cls, _ in configs):
                overrides.setdefault(node, []).append(f"switch_policy:={a.switch_policy}")
    if getattr(a, "lockstep", 0.0):
        a.sim_time = True
        for node in LOCKSTEP_NODES:
            overrides.setdefault(node, []).append("lockstep:=true")
        for node in ("inference_node", "executor_node"):
            overrides.setdefault(node, []).append(f"lockstep_latency_s:={a.lockstep:g}")
        # as fast as the stack allows (a -p sim_node:real_time_factor:=F given too comes later and wins)
        overrides.setdefault("sim_node", []).insert(0, "real_time_factor:=100.0")
    if a.sim_time:
        for spec in stack.NODES:
            if spec.name == "bag_replay":  # the clock's source runs on the wall clock
                overrides.setdefault(spec.name, []).extend(["publish_clock:=true", "restamp:=false"])
            elif spec.name != "sim_node":  # the simulator is a clock source of its own
                overrides.setdefault(spec.name, []).append("use_sim_time:=true")
    if a.synchronous:
        overrides.setdefault("inference_node", []).append("mode:=synchronous")
        overrides.setdefault("executor_node", []).append("latency_matching:=false")
    if not a.no_monitor:
        mon = overrides.setdefault("monitor_node", [])
        if a.record:
            mon.append(f"record_bag:={a.record.resolve()}")
        if a.report:
            mon.append(f"report_file:={a.report.resolve()}")
    if a.split:
        if a.split == "gpu" and (a.bag or a.record or a.report):
            raise SystemExit("[bringup] --bag, --record and --report belong to the robot side (--split robot)")
        peer = next(s for s in stack.SPLIT if s != a.split)
        bridge = overrides.setdefault("zenoh_bridge", [])
        bridge += [f"side:={a.split}", f"peer:={peer}", f"zenoh_config:={a.zenoh_config or f'params/zenoh_{a.split}.yaml'}"]
        bridge += [f"zenoh_connect:={a.zenoh_connect}"] if a.zenoh_connect else []
        bridge += [f"zenoh_listen:={a.zenoh_listen}"] if a.zenoh_listen else []
        bridge += ["image_codec:=compressed"] if a.compress_images else []
    return overrides


def run(a: argparse.Namespace) -> int:
    if a.sim and a.bag:
        raise SystemExit("[bringup] --sim and --bag: one robot at a time")
    if a.lockstep and not a.sim:
        raise SystemExit("[bringup] --lockstep needs --sim: the world it steps is sim_node's")
    overrides = node_overrides(a)
    b = Bringup(a.params, a.log_dir, overrides, domain_id=a.domain_id)
    print(f"[bringup] fastdds shm clean: {b.shm_clean}", flush=True)
    stop = StopFlag()  # set from the signal handlers: no lock may be taken there

    got: list[int] = []

    def _on_signal(signum: int, _frame: object) -> None:
        got.append(signum)  # no print here: a print interrupted by a print raises "reentrant call"
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    watcher = ReadyWatcher(b.env)
    rc = 0
    try:
        names, skipped = node_names(a.params, overrides, a.split, monitor=not a.no_monitor)
        if skipped:
            print(f"[bringup] vision-only model (tactile_mode none): not starting {skipped}", flush=True)
        for name in names:  # the two sides' bridges report under two names (zenoh_bridge_robot, _gpu)
            b.start(name, node_name=f"{name}_{a.split}" if name == "zenoh_bridge" else "")
        print(f"[bringup] started {names} (logs in {a.log_dir})", flush=True)
        t0 = time.monotonic()
        while not watcher.ready.is_set() and not stop.is_set():
            if b.dead():
                for c in b.dead():
                    print(f"[bringup] {c.name} exited with {c.proc.returncode} during start-up:\n{b.tail(c.name)}", flush=True)
                return 1
            if time.monotonic() - t0 > a.ready_timeout:
                print(f"[bringup] inference node not ready after {a.ready_timeout:.0f} s:\n{b.tail('inference_node')}", flush=True)
                return 1
            watcher.ready.wait(0.2)
        if stop.is_set():
            return 0
        print(f"[bringup] inference node ready after {time.monotonic() - t0:.1f} s", flush=True)
        replay = None
        if a.sim:
            replay = b.start("sim_node", sim_params(a.sim_seed, a.sim_task, names if a.lockstep else None))
            print(f"[bringup] simulating the robot: seed {a.sim_seed}, task {a.sim_task or '-'}", flush=True)
        elif a.bag:
            extra = [f"bag:={a.bag.resolve()}", f"rate:={a.rate}", f"loop:={'true' if a.loop or a.loops else 'false'}"]
            extra += [f"loops:={a.loops}"] if a.loops else []
            if not a.all_topics:
                extra.append(replay_topics_param(a.bag, a.params, overrides))
            replay = b.start("bag_replay", extra)
            print(f"[bringup] replaying {a.bag} at {a.rate}x", flush=True)
        t_replay = time.monotonic()
        # the watcher's participant maps the nodes' segments: populated as a node does, at a node's default period
        prefault, t_prefault, prefault_s = ShmPrefault(), 0.0, ShmPrefaultParams().prefault_shm_period_s
        while not stop.is_set():
            if time.monotonic() - t_prefault >= prefault_s:
                prefault.poll()
                t_prefault = time.monotonic()
            if replay is not None and replay.proc.poll() is not None:
                print(f"[bringup] replay finished (exit {replay.proc.returncode})", flush=True)
                time.sleep(0.5)  # let the last chunk and commands drain
                break
            if a.duration and time.monotonic() - t_replay >= a.duration:
                break
            b.sample_resources()
            dead = [c for c in b.dead() if c.name != "bag_replay"]
            if dead:
                for c in dead:
                    print(f"[bringup] {c.name} died (exit {c.proc.returncode}):\n{b.tail(c.name)}", flush=True)
                rc = 1
                break
            stop.wait(0.2)
    finally:
        if got:
            print(f"[bringup] signal {got[0]}: stopping the stack", flush=True)
        b.sample_resources(private=True)
        # the watcher's participant leaves first, while every node is still up: Fast DDS 3.2 can deadlock in a
        # participant that is removing peers that just left (ReadyWatcher.close), and the stop took them all away
        t_close = time.monotonic()
        watcher_closed = watcher.close()
        print(f"[bringup] ready watcher closed in {time.monotonic() - t_close:.2f} s" if watcher_closed else
              f"[bringup] ready watcher (rclpy node) did not close in {time.monotonic() - t_close:.0f} s: "
              "exiting without it", flush=True)
        _EXIT_NOW[0] = not watcher_closed
        t_stop = time.monotonic()
        codes = b.stop(grace_s=5.0)
        unclean = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT)}
        print(f"[bringup] stopped {len(codes)} processes in {time.monotonic() - t_stop:.2f} s"
              + (f"; unclean exits: {unclean}" if unclean else ""), flush=True)
        for name in unclean:  # a crash in native code leaves its threads' Python stacks there (runner: faulthandler)
            print(f"[bringup] {name} log tail:\n{b.tail(name, 80)}", flush=True)
        if unclean and rc == 0:
            rc = 1
    if a.report and a.report.exists():
        report = json.loads(a.report.read_text())
        report["processes"] = b.resource_report()
        report["run"]["mode"] = "synchronous" if a.synchronous else "async"
        a.report.write_text(json.dumps(report, indent=1))
        print_report({k: report[k] for k in ("summary", "run", "processes")})
        from dextacwam_ros.core.run_report import advice

        for line in advice(report):
            print(f"[bringup] {line}", flush=True)
    return rc


def print_report(report: dict) -> None:
    """Human-readable summary of the monitor's JSON report."""
    print("\n=== dextacwam_ros latency report ===")
    for section, values in report.items():
        if isinstance(values, dict):
            print(f"[{section}]")
            for k, v in values.items():
                print(f"  {k:42s} {v}")
        else:
            print(f"{section:44s} {values}")


_EXIT_NOW = [False]  # set when the ready watcher's DDS participant did not close: interpreter exit could block on it


def main(argv: list[str] | None = None) -> int:
    rc = run(parse_args(argv))
    if _EXIT_NOW[0]:  # skip the atexit and C++ static teardown that would wait for that participant
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
