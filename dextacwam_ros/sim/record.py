"""dextacwam-sim-record: the scripted expert of a sim task, recorded as rosbag2 MCAP bags the dataset builder takes.

    dextacwam-sim-record --task push --episodes 4 --seed 100 --out bags/sim_push
    python -m dextacwam_ros.sim.record --task push --episodes 4 --seed 100 --out bags/sim_push

One bag per episode (seed S, S+1, ...), written through the project's BagWriter with the synthetic recorder's
topics, message types, frame ids and stamping (`recorder.episode`): every message of frame k has the header
stamp start + k / 30 s and a log time a few ms after it (the recorder's per-stream receive delays and seeded
jitter). The sensors are the sim's own (`SimRobot.observe`: rendered cameras, fingertip images from the
taxels through the recorder's TactileRenderer, measured joints and EE poses, contact wrenches). The
demonstration commands are the expert's: `/{hand}_arm/ee_command` is the EE target in force for the frame
(the idle hand's is its home pose) and `/hands/joint_command_demo` the hand joint command.

Frame k pairs the observation after k control frames with the command the expert sends on seeing it (which
the next `step()` executes): the dataset's action at t is the command issued at t, as the recorder's is.

Episodes the expert did not finish successfully (task failed, physics blow-up, or cut by --max-duration)
go to OUT/failed/ep_XXXXX, so that OUT/ep_* holds only successful demonstrations (imitation learning copies
whatever it is shown); OUT/record_manifest.json lists every episode with its success and where it lies.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import msg_adapters as ma
from dextacwam_ros.bagio import BagError, BagWriter
from dextacwam_ros.layout import Layout, load_layout
from dextacwam_ros.recorder.cli import parse_hw
from dextacwam_ros.recorder.episode import (
    DEFAULT_START_NS,
    JITTER_NS,
    LOG_DELAY_NS,
    episode_topics,
    tactile_compressed_topic,
    wrench_msg,
)
from dextacwam_ros.sim.config import EXPERT_MAX_S, SIM_TASKS

GENERATOR = "dextacwam_ros.sim.record"
GENERATOR_VERSION = "1"
MANIFEST = "record_manifest.json"


@dataclass
class SimEpisode:
    """What record_episode wrote for one seed."""

    seed: int
    path: Path
    n_frames: int
    success: bool
    expert_done: bool
    blowup: bool
    counts: dict[str, int]
    info: dict[str, Any] = field(default_factory=dict)
    sim_s: float = 0.0
    wall_s: float = 0.0
    cpu_s: float = 0.0

    @property
    def status(self) -> str:
        if self.success:
            return "success"
        if self.blowup:
            return "blowup"
        return "failed" if self.expert_done else "truncated"

    def as_dict(self, root: Path) -> dict[str, Any]:
        size = sum(f.stat().st_size for f in self.path.iterdir() if f.is_file()) if self.path.is_dir() else 0
        return {
            "seed": self.seed, "bag": str(self.path.relative_to(root)), "status": self.status, "success": self.success,
            "expert_done": self.expert_done, "frames": self.n_frames, "sim_s": round(self.sim_s, 3),
            "messages": int(sum(self.counts.values())), "bag_bytes": size, "wall_s": round(self.wall_s, 2),
            "cpu_s": round(self.cpu_s, 2), **self.info,
        }


def _expert(task: str, sim: Any) -> tuple[Any, Any, tuple[str, ...]]:
    """(task, expert, commanded hands) of a sim task, from the sim's freshly reset state."""
    from dextacwam_ros.sim.tasks import make_expert, make_task

    if task not in SIM_TASKS:
        raise ValueError(f"task must be one of {list(SIM_TASKS)}, got {task!r}")
    t = make_task(task, tuple(sim.lay.hands))
    ex = make_expert(task, sim, t)
    return t, ex, ex.hands


def record_episode(
    out_dir: str | Path,
    task: str = "push",
    seed: int = 0,
    max_duration_s: float | None = None,
    camera_hw: tuple[int, int] = (240, 320),
    compressed: bool = False,
    tactile_compressed: bool | None = None,
    jpeg_quality: int = 85,
    start_time_ns: int = DEFAULT_START_NS,
    layout: Layout | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> SimEpisode:
    """Run the task's scripted expert for one seeded episode in the sim and write it as one bag at out_dir.

    The episode ends when the expert is done (its last frame: the retreat's end) or at max_duration_s (default: the
    task's EXPERT_MAX_S).
    """
    from dextacwam_ros.sim.config import SimParams
    from dextacwam_ros.sim.world import SimRobot

    lay = layout or load_layout()
    if max_duration_s is None:
        max_duration_s = EXPERT_MAX_S.get(task, 8.0)
    if max_duration_s <= 0:
        raise ValueError(f"max_duration_s must be > 0, got {max_duration_s}")
    tac_comp = compressed if tactile_compressed is None else tactile_compressed
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    params = SimParams(seed=int(seed), cameras=list(lay.cameras), camera_height=int(camera_hw[0]),
                       camera_width=int(camera_hw[1]), task=task)  # the task's scene (push_hidden hides the cube)
    params.check()
    sim = SimRobot(params, lay)
    ts = ma.default_typestore()
    topics = episode_topics(lay, compressed, tac_comp)
    task_obj, expert, hands = _expert(task, sim)
    hand = ",".join(hands)  # the commanded hand(s), as the episode's metadata names them
    names_all, names_hand = list(lay.all_joint_names), list(lay.hand_joint_names)
    hand_cmd = np.zeros(len(names_hand))  # fingers straight (the push expert's); the idle hand's stay open
    mine = [i for i, n in enumerate(names_hand) if any(n in lay.joints[f"{h}_hand"] for h in hands)]
    if not sim.set_hand_targets([names_hand[i] for i in mine], hand_cmd[mine]):
        raise RuntimeError(f"the sim refused the expert's hand command ({sim.counters})")
    jitter = np.random.default_rng(seed + 7)  # the recorder's jitter stream for the same seed
    n_max = int(np.ceil(max_duration_s * lay.rate_hz))
    cube_start = sim.cube_pose()  # before the first step: the seed's start
    custom = {
        "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "task": task, "seed": int(seed),
        "rate_hz": lay.rate_hz, "max_duration_s": max_duration_s, "camera_hw": f"{camera_hw[0]}x{camera_hw[1]}",
        "compressed": compressed, "tactile_compressed": tac_comp, "expert_hand": hand,
        "sim_params": json.dumps({k: v for k, v in params.__dict__.items()}, sort_keys=True),
        "episode_params": json.dumps(sim.episode_params.as_dict(), sort_keys=True),
    }
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_max, desc=f"sim {task} seed {seed}", unit="frame", file=sys.stderr)
    dt = lay.period_s
    n_frames, blowup, touching = 0, False, 0
    try:
        with BagWriter(out_dir, custom_data=custom, overwrite=overwrite) as w:
            for topic, (mt, _) in topics.items():
                w.add_topic(topic, mt)
            while n_frames < n_max:
                obs = sim.observe()  # frame k: after k control frames
                for h, T_target in expert.targets(dt).items():  # the expert's command on seeing frame k (executed
                    sim.set_ee_target(h, T_target)             # by the next step)
                T_cmd = {h: sim.cmd_T[h].copy() for h in lay.hands}  # the targets in force (a refused one keeps the last)
                t_ns = start_time_ns + obs.t_ns
                touching += any(obs.contacts[(h, f)].active for h in hands for f in lay.fingers)
                _write_frame(w, ts, lay, obs, T_cmd, names_all, names_hand, hand_cmd, t_ns, jitter, compressed, tac_comp,
                             jpeg_quality)
                n_frames += 1
                if bar is not None:
                    bar.update(1)
                if expert.done:
                    break
                if not sim.step():
                    blowup = True
                    break
            cube_end = sim.cube_pose()
            success = bool(not blowup and task_obj.success(cube_start, cube_end, sim.cube_touched))
            w.set_custom_data("n_frames", n_frames)
            w.set_custom_data("success", success)
            w.set_custom_data("expert_done", bool(expert.done))
            counts = dict(w.counts)
    finally:
        if bar is not None:
            bar.close()
        sim.close()
    goal = task_obj.goal(cube_start)
    info = {
        "expert_hand": hand, "cube_start": cube_start[:3, 3].round(4).tolist(), "cube_end": cube_end[:3, 3].round(4).tolist(),
        "goal": goal.round(4).tolist(), "goal_error_m": round(float(np.linalg.norm(cube_end[:2, 3] - goal[:2])), 4),
        "frames_touching": int(touching), "cube_touched": sorted(sim.cube_touched), "sim_counters": dict(sim.counters),
    }
    return SimEpisode(int(seed), Path(out_dir), n_frames, success, bool(expert.done), blowup, counts, info,
                      sim_s=n_frames / lay.rate_hz, wall_s=time.perf_counter() - t_wall, cpu_s=time.process_time() - t_cpu)


def _write_frame(w: BagWriter, ts: Any, lay: Layout, obs: Any, T_cmd: dict[str, np.ndarray], names_all: list[str],
                 names_hand: list[str], hand_cmd: np.ndarray, t_ns: int, jitter: np.random.Generator, compressed: bool,
                 tac_comp: bool, jpeg_quality: int) -> None:
    """One frame's messages, as recorder.episode writes them (same topics, types, frame ids, stamps, log delays)."""
    out: list[tuple[int, str, Any]] = []

    def emit(topic: str, msg: Any, kind: str) -> None:
        out.append((t_ns + LOG_DELAY_NS[kind] + int(jitter.integers(0, JITTER_NS)), topic, msg))

    for v in lay.cameras:
        rgb = obs.cameras[v]
        fid = f"{v}_camera_optical_frame"
        if compressed:
            emit(lay.topic("camera_compressed", view=v),
                 ma.array_to_compressed(rgb, "jpeg", t_ns, fid, quality=jpeg_quality, types=ts), "camera")
        else:
            emit(lay.topic("camera_raw", view=v), ma.array_to_image(rgb, "rgb8", t_ns, fid, types=ts), "camera")
    for (h, f), topic in lay.tactile_topics().items():
        img = obs.tactile[(h, f)]
        fid = f"{h}_{f}_tactile"
        if tac_comp:
            emit(tactile_compressed_topic(topic), ma.array_to_compressed(img, "png", t_ns, fid, types=ts), "tactile")
        else:
            emit(topic, ma.array_to_image(img, "mono8", t_ns, fid, types=ts), "tactile")
        emit(lay.topic("fingertip_wrench", hand=h, finger=f), wrench_msg(ts, obs.wrenches[(h, f)], t_ns, fid), "wrench")
    emit(lay.topic("joint_states"),
         ma.vector_to_joint_state(names_all, obs.position, t_ns, obs.velocity, obs.effort, types=ts), "state")
    for h in lay.hands:
        emit(lay.topic("ee_pose", hand=h), ma.matrix_to_pose_stamped(obs.ee[h], t_ns, lay.base_frame, ts), "state")
        emit(lay.topic("ee_command", hand=h), ma.matrix_to_pose_stamped(T_cmd[h], t_ns, lay.base_frame, ts), "command")
    emit(lay.topic("hand_command_recorded"), ma.vector_to_joint_state(names_hand, hand_cmd, t_ns, types=ts), "command")
    for log_ns, topic, msg in sorted(out, key=lambda x: (x[0], x[1])):
        w.write(topic, msg, log_ns)


def record_episodes(
    out_dir: str | Path,
    task: str = "push",
    episodes: int = 1,
    seed: int = 0,
    overwrite: bool = False,
    progress: bool = False,
    log: Any = None,
    **kw: Any,
) -> dict[str, Any]:
    """Record seeds seed .. seed + episodes - 1 into out_dir/ep_XXXXX (successes) and out_dir/failed/ep_XXXXX (the
    rest); write out_dir/record_manifest.json and return it."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    manifest_path = root / MANIFEST
    old = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    by_seed = {int(e["seed"]): e for e in old.get("episodes", []) if old.get("task") == task}
    for s in range(seed, seed + episodes):
        name = f"ep_{s:05d}"
        for p in (root / name, root / "failed" / name):
            if p.exists():
                if not overwrite:
                    raise FileExistsError(f"{p}: already exists (pass --overwrite to replace it)")
                shutil.rmtree(p)
    for s in range(seed, seed + episodes):
        name = f"ep_{s:05d}"
        ep = record_episode(root / name, task=task, seed=s, progress=progress, **kw)
        if not ep.success:  # kept out of OUT/ep_*: a failed demonstration is not one to imitate
            (root / "failed").mkdir(exist_ok=True)
            ep.path = (root / name).rename(root / "failed" / name)
        by_seed[s] = ep.as_dict(root)
        if log is not None:
            e = by_seed[s]
            log(f"{e['bag']}: {e['status']}, {e['frames']} frames ({e['sim_s']:.2f} s simulated), "
                f"{e['bag_bytes'] / 1e6:.1f} MB in {e['wall_s']:.1f} s ({e['sim_s'] / max(e['wall_s'], 1e-9):.2f}x real time)")
        _write_manifest(manifest_path, task, by_seed)
    return json.loads(manifest_path.read_text())


def _write_manifest(path: Path, task: str, by_seed: dict[int, dict[str, Any]]) -> None:
    eps = [by_seed[s] for s in sorted(by_seed)]
    doc = {
        "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "task": task,
        "seeds": [e["seed"] for e in eps],
        "train_bags": [e["bag"] for e in eps if e["success"]],
        "excluded": {"dir": "failed/", "why": "episodes the expert did not finish successfully (task failed, physics "
                     "blow-up, or cut by --max-duration) are not demonstrations to imitate"},
        "n_success": sum(e["success"] for e in eps), "n_episodes": len(eps), "episodes": eps,
    }
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dextacwam-sim-record", description=(__doc__ or "").splitlines()[0])
    p.add_argument("--task", choices=SIM_TASKS, default="push")
    p.add_argument("--episodes", type=int, default=1, help="number of episodes (seeds SEED .. SEED+N-1)")
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument("--out", type=Path, required=True, help="output directory: OUT/ep_XXXXX bags + record_manifest.json")
    p.add_argument("--max-duration", type=float, default=None,
                   help="longest episode in simulated seconds (default: the task's, "
                   + ", ".join(f"{t} {v:g}" for t, v in EXPERT_MAX_S.items()) + "); it ends earlier when the expert is done")
    p.add_argument("--camera-hw", type=parse_hw, default=(240, 320), help="camera image size HxW (default 240x320)")
    p.add_argument("--compressed", action="store_true", help="cameras as CompressedImage jpeg (tactile as png)")
    p.add_argument("--raw-tactile", action="store_true", help="with --compressed: keep tactile as raw mono8 Image")
    p.add_argument("--jpeg-quality", type=int, default=85)
    p.add_argument("--overwrite", action="store_true", help="replace existing episode directories")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        m = record_episodes(
            args.out, task=args.task, episodes=args.episodes, seed=args.seed, overwrite=args.overwrite,
            progress=not args.no_progress, log=print, max_duration_s=args.max_duration, camera_hw=args.camera_hw,
            compressed=args.compressed, tactile_compressed=(args.compressed and not args.raw_tactile),
            jpeg_quality=args.jpeg_quality,
        )
    except (ValueError, OSError, BagError) as exc:
        print(f"dextacwam-sim-record: {exc}", file=sys.stderr)
        return 2
    print(f"{args.out}: {m['n_success']} of {m['n_episodes']} episodes successful; training bags: "
          f"{len(m['train_bags'])} in {args.out}/ep_*, manifest {args.out / MANIFEST}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
