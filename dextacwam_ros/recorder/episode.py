"""make_episode_bag(): render a scripted episode and write it as a rosbag2 MCAP bag (the layout's robot topics)."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import msg_adapters as ma
from dextacwam_ros.bagio import BagWriter
from dextacwam_ros.layout import Layout, load_layout
from dextacwam_ros.recorder import kinematics as kin
from dextacwam_ros.recorder.render_camera import Camera, SceneRenderer, head_camera, wrist_camera
from dextacwam_ros.recorder.render_tactile import TactileRenderer
from dextacwam_ros.recorder.scenario import Episode, EpisodeParams, FrameState, draw_params, fingertip_wrench

GENERATOR_VERSION = "1"
DEFAULT_START_NS = 1_765_584_000 * 1_000_000_000  # fixed epoch so that episodes are reproducible
# Receive delay (ns) of each stream after its header stamp, as a recorder would log it; plus seeded jitter.
LOG_DELAY_NS = {"camera": 9_000_000, "tactile": 6_000_000, "state": 1_500_000, "command": 500_000, "wrench": 2_000_000}
JITTER_NS = 1_500_000


@dataclass(frozen=True)
class EpisodeBag:
    """What make_episode_bag wrote."""

    path: Path
    n_frames: int
    counts: dict[str, int]
    params: EpisodeParams
    topics: dict[str, str]  # topic -> msgtype


def tactile_compressed_topic(raw_topic: str) -> str:
    """image_transport convention: the compressed variant of a raw image topic."""
    return raw_topic + "/compressed"


def episode_topics(lay: Layout, compressed: bool, tactile_compressed: bool) -> dict[str, tuple[str, str]]:
    """topic -> (msgtype, stream kind) of an episode bag."""
    img_t = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    tac_t = "sensor_msgs/msg/CompressedImage" if tactile_compressed else "sensor_msgs/msg/Image"
    out: dict[str, tuple[str, str]] = {}
    for v in lay.cameras:
        out[lay.topic("camera_compressed" if compressed else "camera_raw", view=v)] = (img_t, "camera")
    for (_h, _f), t in lay.tactile_topics().items():
        out[tactile_compressed_topic(t) if tactile_compressed else t] = (tac_t, "tactile")
    out[lay.topic("joint_states")] = ("sensor_msgs/msg/JointState", "state")
    for h in lay.hands:
        out[lay.topic("ee_pose", hand=h)] = ("geometry_msgs/msg/PoseStamped", "state")
        out[lay.topic("ee_command", hand=h)] = ("geometry_msgs/msg/PoseStamped", "command")
    out[lay.topic("hand_command_recorded")] = ("sensor_msgs/msg/JointState", "command")
    for h in lay.hands:
        for f in lay.fingers:
            out[lay.topic("fingertip_wrench", hand=h, finger=f)] = ("geometry_msgs/msg/WrenchStamped", "wrench")
    return out


def camera_views(lay: Layout, st: FrameState, camera_hw: tuple[int, int]) -> dict[str, tuple[Camera, str | None]]:
    """view -> (camera, the hand carrying it or None) of one frame: the head camera, then one wrist camera per hand."""
    views: dict[str, tuple[Camera, str | None]] = {lay.cameras[0]: (head_camera(tuple(camera_hw)), None)}
    for i, h in enumerate(lay.hands):
        if i + 1 < len(lay.cameras):
            views[lay.cameras[i + 1]] = (wrist_camera(st.T_meas[h], tuple(camera_hw)), h)
    return views


def joint_positions(lay: Layout, st: FrameState) -> np.ndarray:
    """Measured joint positions of one frame in /joint_states order (arms, then hands)."""
    return np.concatenate(
        [kin.arm_joint_angles(st.T_meas[h], i) for i, h in enumerate(lay.hands)]
        + [kin.hand_joint_angles(st.closure_meas[h]) for h in lay.hands]
    )


def wrench_msg(ts: Any, w6: np.ndarray, stamp_ns: int, frame_id: str) -> Any:
    T = ts.types
    V = T["geometry_msgs/msg/Vector3"]
    wr = T["geometry_msgs/msg/Wrench"](force=V(x=float(w6[0]), y=float(w6[1]), z=float(w6[2])),
                                       torque=V(x=float(w6[3]), y=float(w6[4]), z=float(w6[5])))
    return T["geometry_msgs/msg/WrenchStamped"](header=ma.make_header(stamp_ns, frame_id, ts), wrench=wr)


def make_episode_bag(
    out_dir: str | Path,
    task: str = "handover",
    duration_s: float = 10.0,
    seed: int = 0,
    camera_hw: tuple[int, int] = (240, 320),
    compressed: bool = False,
    tactile_compressed: bool | None = None,
    jpeg_quality: int = 85,
    start_time_ns: int = DEFAULT_START_NS,
    layout: Layout | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> EpisodeBag:
    """Render a seeded, deterministic bimanual episode into a rosbag2 MCAP bag at out_dir."""
    lay = layout or load_layout()
    if duration_s <= 0:
        raise ValueError(f"duration_s must be > 0, got {duration_s}")
    tac_comp = compressed if tactile_compressed is None else tactile_compressed
    ts = ma.default_typestore()
    params = draw_params(task, seed, duration_s, lay)
    ep = Episode(params, lay)
    topics = episode_topics(lay, compressed, tac_comp)
    scene = SceneRenderer(tuple(camera_hw), params.table_rgb, params.cube_rgb, tuple(lay.hands))
    tactile = {(h, f): TactileRenderer(lay.tactile_native_hw, seed * 100 + lay.finger_index(h, f))
               for h in lay.hands for f in lay.fingers}
    jitter = np.random.default_rng(seed + 7)
    n_frames = int(round(duration_s * lay.rate_hz))
    custom = {
        "generator": "dextacwam_ros.recorder", "generator_version": GENERATOR_VERSION, "task": task,
        "seed": seed, "duration_s": duration_s, "rate_hz": lay.rate_hz, "n_frames": n_frames,
        "camera_hw": f"{camera_hw[0]}x{camera_hw[1]}", "compressed": compressed, "tactile_compressed": tac_comp,
        "episode_params": json.dumps(params.as_dict(), sort_keys=True),
    }
    names_all, names_hand = list(lay.all_joint_names), list(lay.hand_joint_names)
    frames = range(n_frames)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc=f"{task} seed {seed}", unit="frame", file=sys.stderr)
    prev_q: np.ndarray | None = None
    with BagWriter(out_dir, custom_data=custom, overwrite=overwrite) as w:
        for topic, (mt, _) in topics.items():
            w.add_topic(topic, mt)
        for k in frames:
            st = ep.frame(k, lay.rate_hz)
            t_ns = start_time_ns + k * lay.period_ns
            out: list[tuple[int, str, Any]] = []

            def emit(topic: str, msg: Any, kind: str) -> None:
                delay = LOG_DELAY_NS[kind] + int(jitter.integers(0, JITTER_NS))
                out.append((t_ns + delay, topic, msg))  # noqa: B023 - called only within this frame's iteration

            # cameras
            for v, (cam, skip) in camera_views(lay, st, tuple(camera_hw)).items():
                rgb = scene.render(st, cam, skip_hand=skip)
                frame_id = f"{v}_camera_optical_frame"
                if compressed:
                    msg = ma.array_to_compressed(rgb, "jpeg", t_ns, frame_id, quality=jpeg_quality, types=ts)
                    emit(lay.topic("camera_compressed", view=v), msg, "camera")
                else:
                    emit(lay.topic("camera_raw", view=v), ma.array_to_image(rgb, "rgb8", t_ns, frame_id, types=ts), "camera")
            # tactile + wrenches
            for (h, f), topic in lay.tactile_topics().items():
                ct = st.contacts[(h, f)]
                img = tactile[(h, f)].render(ct, k)
                fid = f"{h}_{f}_tactile"
                if tac_comp:
                    emit(tactile_compressed_topic(topic), ma.array_to_compressed(img, "png", t_ns, fid, types=ts), "tactile")
                else:
                    emit(topic, ma.array_to_image(img, "mono8", t_ns, fid, types=ts), "tactile")
                emit(lay.topic("fingertip_wrench", hand=h, finger=f), wrench_msg(ts, fingertip_wrench(ct), t_ns, fid), "wrench")
            # proprioception and demonstration commands
            q = joint_positions(lay, st)
            dq = np.zeros_like(q) if prev_q is None else (q - prev_q) * lay.rate_hz
            prev_q = q
            grip = np.concatenate([np.zeros(len(lay.arm_joint_names))]
                                  + [np.repeat([0.3 * st.contacts[(h, f)].pressure for f in lay.fingers], kin.HAND_JOINTS_PER_FINGER)
                                     for h in lay.hands])
            emit(lay.topic("joint_states"), ma.vector_to_joint_state(names_all, q, t_ns, dq, grip, types=ts), "state")
            for h in lay.hands:
                emit(lay.topic("ee_pose", hand=h), ma.matrix_to_pose_stamped(st.T_meas[h], t_ns, lay.base_frame, ts), "state")
                emit(lay.topic("ee_command", hand=h), ma.matrix_to_pose_stamped(st.T_cmd[h], t_ns, lay.base_frame, ts), "command")
            q_cmd = np.concatenate([kin.hand_joint_angles(st.closure_cmd[h]) for h in lay.hands])
            emit(lay.topic("hand_command_recorded"), ma.vector_to_joint_state(names_hand, q_cmd, t_ns, types=ts), "command")
            for log_ns, topic, msg in sorted(out, key=lambda x: (x[0], x[1])):
                w.write(topic, msg, log_ns)
        counts = dict(w.counts)
    return EpisodeBag(Path(out_dir), n_frames, counts, params, {t: mt for t, (mt, _) in topics.items()})


def make_test_bag(out_dir: str | Path, duration_s: float = 1.0, seed: int = 0, task: str = "handover", **kw: Any) -> EpisodeBag:
    """A short raw-Image episode for tests (small cameras, native tactile), written in well under a second per 1 s."""
    kw.setdefault("camera_hw", (96, 128))
    return make_episode_bag(out_dir, task=task, duration_s=duration_s, seed=seed, compressed=False, **kw)
