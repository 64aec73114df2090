"""Seeded message fuzzer (ROS-free test tooling): malformed messages for every topic a stack node subscribes to.

    targets = subscriptions(layout, cameras=("head",), latent=LatentGeometry(128, 6, 6, 8))
    fuzzer = MsgFuzzer(layout, latent, seed=0)
    for wave in plan(targets, rounds=1):            # one class per target and wave
        for target, cls in wave:
            case = fuzzer.case(target, cls, now_ns)  # one or more (topic, msgtype, fields) messages

A message is described by plain field values (`fields`: nested dicts/lists of ints, floats, strings,
bytes, in the message's own structure), so this module needs no ROS. `build_rclpy(msgtype, fields)`
turns one into an rclpy message (the only function that imports the message packages).

Every case is malformed: wrong sizes and steps, zero or huge (uint32) dimensions, images far larger
than the layout, unknown or wrong encodings, NaN/Inf in float fields (poses, joint positions,
velocities and efforts, float image data, chunk trajectories), stamps that are zero, negative, far in
the past, in the future or not normalised, joint arrays of mismatched lengths, unknown or duplicated
names. Each target lists its consumers: the node, the prefix of the /dextacwam/latency counters that
count its rejections and the /diagnostics component that reports them.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

FUZZ_FRAME = "msg_fuzz"  # header.frame_id of every fuzzed message (lets an observer tell them from the stack's)
UINT32_MAX = 2**32 - 1

STAMP_CLASSES = ("stamp.zero", "stamp.negative", "stamp.far_past", "stamp.future", "stamp.nanosec_overflow")
IMAGE_CLASSES = ("image.short_data", "image.empty_data", "image.step_too_small", "image.zero_height",
                 "image.zero_width", "image.huge_dims", "image.huge_step", "image.oversized_declared",
                 "image.unknown_encoding", "image.wrong_encoding")
STRICT_IMAGE_CLASSES = ("image.oversized",)  # topics whose size the layout fixes (ingestion takes any size)
FLOAT_IMAGE_CLASSES = ("image.nan_data", "image.inf_data")
COMPRESSED_CLASSES = ("compressed.unknown_format", "compressed.empty_data", "compressed.garbage", "compressed.truncated")
JOINT_CLASSES = ("joints.nan_position", "joints.inf_position", "joints.nan_velocity", "joints.inf_effort",
                 "joints.position_length", "joints.velocity_length", "joints.effort_length",
                 "joints.unknown_names", "joints.duplicate_names", "joints.empty")
POSE_CLASSES = ("pose.nonfinite_position", "pose.nonfinite_orientation", "pose.zero_quaternion",
                "pose.unnormalised_quaternion")
CHUNK_CLASSES = ("chunk.nonfinite_translation", "chunk.nonfinite_rotation", "chunk.zero_quaternion",
                 "chunk.nonfinite_hand_target", "chunk.point_count", "chunk.transform_count",
                 "chunk.hand_positions_length", "chunk.unknown_frame", "chunk.duplicate_hand_names",
                 "chunk.time_not_increasing", "chunk.hand_out_of_limits", "chunk.rel_pose_out_of_limits")
DIAG_CLASSES = ("diag.unknown_level",)  # /diagnostics: the monitor reads each status's level
LATENCY_CLASSES = ("diag.duplicate_keys",)  # /dextacwam/latency: the monitor reads each status's key/values
COMMAND_POSE_CLASSES = ("command.nonfinite_pose", "command.zero_quaternion")
COMMAND_JOINT_CLASSES = ("command.nonfinite_joint",)

IMAGE_KINDS = ("camera_raw", "tactile_raw", "tactile_stack", "vision", "tactile_latent")
KIND_CLASSES: dict[str, tuple[str, ...]] = {
    "camera_raw": IMAGE_CLASSES + STAMP_CLASSES,
    "tactile_raw": IMAGE_CLASSES + STAMP_CLASSES,
    "tactile_stack": IMAGE_CLASSES + STRICT_IMAGE_CLASSES + STAMP_CLASSES,
    "vision": IMAGE_CLASSES + STRICT_IMAGE_CLASSES + STAMP_CLASSES,
    "tactile_latent": IMAGE_CLASSES + STRICT_IMAGE_CLASSES + FLOAT_IMAGE_CLASSES + STAMP_CLASSES,
    "camera_compressed": COMPRESSED_CLASSES + STAMP_CLASSES,
    "tactile_compressed": COMPRESSED_CLASSES + STAMP_CLASSES,
    "joint_states": JOINT_CLASSES + STAMP_CLASSES,
    "ee_pose": POSE_CLASSES + STAMP_CLASSES,
    "chunk": CHUNK_CLASSES + STAMP_CLASSES,
    "latent_request": STAMP_CLASSES,
    "diagnostics": DIAG_CLASSES,
    "latency_report": LATENCY_CLASSES,
    "command_pose": COMMAND_POSE_CLASSES,
    "command_joints": COMMAND_JOINT_CLASSES,
}
UNKNOWN_ENCODINGS = ("yuv422_yuy2", "bayer_rggb8", "fuzz8", "", "8UC0", "16FC3", "RGB8", "rgb8 ", "32FC-1", "8UC99999999999")


@dataclass(frozen=True)
class LatentGeometry:
    """The tactile latent image of one capture: 32FC<channels>, height hands*t_lat*h, width w."""

    channels: int
    t_lat: int
    h: int
    w: int


@dataclass(frozen=True)
class Consumer:
    node: str
    counter: str  # prefix of the node's /dextacwam/latency counters that count a rejected message
    component: str  # /diagnostics component dextacwam/<node>/<component> that reports it


@dataclass(frozen=True)
class Target:
    """One subscribed input (a topic, or the two topics of an action chunk) and who reads it."""

    name: str
    kind: str
    topics: tuple[str, ...]
    msgtypes: tuple[str, ...]
    consumers: tuple[Consumer, ...]
    spec: tuple[Any, ...] = ()  # kind-specific: image (encoding, h, w), ...

    @property
    def classes(self) -> tuple[str, ...]:
        return KIND_CLASSES[self.kind]


@dataclass(frozen=True)
class Msg:
    topic: str
    msgtype: str
    fields: dict[str, Any]


@dataclass(frozen=True)
class Case:
    target: str
    cls: str
    messages: tuple[Msg, ...]
    detail: str = ""


def subscriptions(layout: Any, cameras: Sequence[str], latent: LatentGeometry, monitor: bool = True) -> list[Target]:
    """Every topic a node of the stack subscribes to, with its consumers (from the nodes' wiring)."""
    lay = layout
    img, cimg = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"
    h, w = lay.image_hw
    th, tw = lay.tactile_native_hw
    out: list[Target] = []
    for v in cameras:
        cam = (Consumer("camera_node", f"{v}.rejected", v),)
        out.append(Target(f"camera_raw/{v}", "camera_raw", (lay.topic("camera_raw", view=v),), (img,), cam, ("rgb8", 240, 320)))
        out.append(Target(f"camera_compressed/{v}", "camera_compressed", (lay.topic("camera_compressed", view=v),), (cimg,), cam,
                          ("rgb", 240, 320)))
        out.append(Target(f"vision/{v}", "vision", (lay.topic("vision", view=v),), (img,),
                          (Consumer("inference_node", f"{v}.rejected", f"input/{v}"),), ("rgb8", h, w)))
    for hand in lay.hands:
        for f in lay.fingers:
            tac = (Consumer("tactile_node", f"{hand}.{f}.rejected", f"{hand}/{f}"),)
            out.append(Target(f"tactile_raw/{hand}/{f}", "tactile_raw", (lay.topic("tactile_raw", hand=hand, finger=f),), (img,),
                              tac, ("mono8", th, tw)))
            out.append(Target(f"tactile_compressed/{hand}/{f}", "tactile_compressed",
                              (lay.topic("tactile_compressed", hand=hand, finger=f),), (cimg,), tac, ("gray", th, tw)))
        out.append(Target(f"tactile_stack/{hand}", "tactile_stack", (lay.topic("tactile", hand=hand),), (img,),
                          (Consumer("compressor_node", f"{hand}.rejected", f"input/{hand}"),), (f"8UC{len(lay.fingers)}", h, w)))
        out.append(Target(f"ee_pose/{hand}", "ee_pose", (lay.topic("ee_pose", hand=hand),), ("geometry_msgs/msg/PoseStamped",),
                          tuple(Consumer(n, f"ee_pose_{hand}.rejected", f"input/ee_pose_{hand}")
                                for n in ("inference_node", "executor_node"))))
    n_lat = len(lay.hands) * latent.t_lat * latent.h
    out.append(Target("tactile_latent", "tactile_latent", (lay.topic("tactile_latent"),), (img,),
                      (Consumer("inference_node", "tactile_latent.rejected", "input/tactile_latent"),),
                      (f"32FC{latent.channels}", n_lat, latent.w)))
    out.append(Target("joint_states", "joint_states", (lay.topic("joint_states"),), ("sensor_msgs/msg/JointState",),
                      tuple(Consumer(n, "joint_states.rejected", "input/joint_states")
                            for n in ("inference_node", "executor_node", "compressor_node"))))
    out.append(Target("chunk", "chunk", (lay.topic("chunk_arms"), lay.topic("chunk_hands")),
                      ("trajectory_msgs/msg/MultiDOFJointTrajectory", "trajectory_msgs/msg/JointTrajectory"),
                      (Consumer("executor_node", "rejected.", "chunks"),)))
    out.append(Target("latent_request", "latent_request", (lay.topic("tactile_latent_request"),), ("std_msgs/msg/Header",),
                      (Consumer("compressor_node", "latent_request.rejected", "input/latent_request"),)))
    if monitor:
        mon = (Consumer("monitor_node", "callback_errors", "internal"),)
        for key, kind in (("diagnostics", "diagnostics"), ("latency", "latency_report")):
            out.append(Target(key, kind, (lay.topic(key),), ("diagnostic_msgs/msg/DiagnosticArray",), mon))
        for hand in lay.hands:
            topic = lay.topic("ee_target", hand=hand)
            out.append(Target(f"ee_target/{hand}", "command_pose", (topic,), ("geometry_msgs/msg/PoseStamped",),
                              (Consumer("monitor_node", f"{topic}.rejected", "commands"),)))
        topic = lay.topic("hand_joint_command")
        out.append(Target("hand_joint_command", "command_joints", (topic,), ("sensor_msgs/msg/JointState",),
                          (Consumer("monitor_node", f"{topic}.rejected", "commands"),)))
    return out


def plan(targets: Sequence[Target], rounds: int = 1) -> list[list[tuple[Target, str]]]:
    """Waves of (target, class): wave i gives every target its class i (cycling through shorter lists),
    over `rounds` passes of the longest list. Each target gets at most one message (case) per wave."""
    n = max(len(t.classes) for t in targets) * max(1, int(rounds))
    return [[(t, t.classes[i % len(t.classes)]) for t in targets] for i in range(n)]


def _stamp(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nsec}


def _header(t_ns: int) -> dict[str, Any]:
    return {"stamp": _stamp(t_ns), "frame_id": FUZZ_FRAME}


def _bad_stamp(cls: str, now_ns: int) -> dict[str, int]:
    if cls == "stamp.zero":
        return {"sec": 0, "nanosec": 0}
    if cls == "stamp.negative":
        return {"sec": -5, "nanosec": 0}
    if cls == "stamp.far_past":
        return _stamp(now_ns - 86_400 * 1_000_000_000)
    if cls == "stamp.future":
        return _stamp(now_ns + 3_600 * 1_000_000_000)
    if cls == "stamp.nanosec_overflow":
        return {"sec": now_ns // 1_000_000_000, "nanosec": 1_500_000_000}
    raise KeyError(cls)


_DTYPES = {"8U": np.uint8, "16U": np.uint16, "32F": np.float32, "64F": np.float64}


def _encoding_dtype(enc: str) -> tuple[Any, int]:
    named = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "mono8": (np.uint8, 1), "mono16": (np.uint16, 1)}
    if enc in named:
        return named[enc]
    bits, ch = enc.split("C")
    return _DTYPES[bits], int(ch)


class MsgFuzzer:
    """Seeded generator of malformed messages; the same seed and call order give the same messages."""

    def __init__(self, layout: Any, latent: LatentGeometry, seed: int = 0) -> None:
        self.lay = layout
        self.latent = latent
        self.rng = random.Random(seed)
        self.np_rng = np.random.default_rng(seed)

    # -- good templates (the fuzz damages one aspect of a well-formed message) -------------------
    def _image(self, enc: str, h: int, w: int, t_ns: int) -> dict[str, Any]:
        dtype, ch = _encoding_dtype(enc)
        if np.dtype(dtype).kind == "f":
            arr = self.np_rng.standard_normal((h, w, ch)).astype(dtype)
        else:
            arr = self.np_rng.integers(0, 255, (h, w, ch), dtype=np.uint8).astype(dtype)
        return {"header": _header(t_ns), "height": h, "width": w, "encoding": enc, "is_bigendian": 0,
                "step": w * ch * np.dtype(dtype).itemsize, "data": arr.tobytes()}

    def _compressed(self, mode: str, h: int, w: int, t_ns: int) -> dict[str, Any]:
        shape = (h, w) if mode == "gray" else (h, w, 3)
        arr = self.np_rng.integers(0, 255, shape, dtype=np.uint8)
        ok, enc = cv2.imencode(".png", arr)
        assert ok
        return {"header": _header(t_ns), "format": f"{'mono8' if mode == 'gray' else 'bgr8'}; png compressed", "data": enc.tobytes()}

    def _joints(self, t_ns: int) -> dict[str, Any]:
        names = list(self.lay.all_joint_names)
        n = len(names)
        return {"header": _header(t_ns), "name": names, "position": [0.0] * n, "velocity": [0.0] * n, "effort": [0.0] * n}

    def _pose(self, t_ns: int, y: float) -> dict[str, Any]:
        return {"header": _header(t_ns), "pose": {"position": {"x": 0.45, "y": y, "z": 0.3},
                                                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}

    def _chunk(self, t_ns: int) -> tuple[dict[str, Any], dict[str, Any]]:
        lay = self.lay
        n, ee, hand_names = int(lay.chunk_len), [str(lay.ee_frames[h]) for h in lay.hands], list(lay.hand_joint_names)
        tfs = [_stamp(round(k * 1e9 / lay.rate_hz)) for k in range(n)]
        ident = {"translation": {"x": 0.0, "y": 0.0, "z": 0.0}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
        arms = {"header": _header(t_ns), "joint_names": ee,
                "points": [{"transforms": [_copy(ident) for _ in ee], "velocities": [], "accelerations": [],
                            "time_from_start": dict(tfs[k])} for k in range(n)]}
        hands = {"header": _header(t_ns), "joint_names": hand_names,
                 "points": [{"positions": [0.0] * len(hand_names), "velocities": [], "accelerations": [], "effort": [],
                             "time_from_start": dict(tfs[k])} for k in range(n)]}
        return arms, hands

    def _nonfinite(self) -> float:
        return self.rng.choice((math.nan, math.inf, -math.inf))

    # -- cases ------------------------------------------------------------------------------------
    def case(self, target: Target, cls: str, now_ns: int) -> Case:
        if cls not in target.classes:
            raise KeyError(f"{target.name}: no class {cls!r} (has {target.classes})")
        kind = target.kind
        if kind in IMAGE_KINDS:
            fields, detail = self._image_case(target, cls, now_ns)
        elif kind in ("camera_compressed", "tactile_compressed"):
            mode, h, w = target.spec
            fields = self._compressed(mode, h, w, now_ns)
            detail = self._damage_compressed(fields, cls, now_ns)
        elif kind == "joint_states":
            fields = self._joints(now_ns)
            detail = self._damage_joints(fields, cls, now_ns)
        elif kind == "ee_pose":
            fields = self._pose(now_ns, 0.2 if target.name.endswith("left") else -0.2)
            detail = self._damage_pose(fields, cls, now_ns)
        elif kind == "chunk":
            arms, hands = self._chunk(now_ns - 50_000_000)  # fresh: only the damage makes it invalid
            detail = self._damage_chunk(arms, hands, cls, now_ns)
            return Case(target.name, cls, (Msg(target.topics[0], target.msgtypes[0], arms),
                                           Msg(target.topics[1], target.msgtypes[1], hands)), detail)
        elif kind == "latent_request":
            fields, detail = {"stamp": _bad_stamp(cls, now_ns), "frame_id": FUZZ_FRAME}, ""
        elif kind in ("diagnostics", "latency_report"):
            fields, detail = self._diag_case(cls, now_ns)
        elif kind == "command_pose":
            fields = self._pose(now_ns, 0.2)
            detail = self._damage_pose(fields, "pose.nonfinite_position" if cls == "command.nonfinite_pose" else "pose.zero_quaternion",
                                       now_ns)
        elif kind == "command_joints":
            names = list(self.lay.hand_joint_names)
            q = [0.0] * len(names)
            i = self.rng.randrange(len(names))
            q[i] = self._nonfinite()
            fields, detail = {"header": _header(now_ns), "name": names, "position": q, "velocity": [], "effort": []}, f"{names[i]}={q[i]}"
        else:
            raise KeyError(kind)
        return Case(target.name, cls, (Msg(target.topics[0], target.msgtypes[0], fields),), detail)

    def _image_case(self, target: Target, cls: str, now_ns: int) -> tuple[dict[str, Any], str]:
        enc, h, w = target.spec
        if cls == "image.oversized":  # complete and well formed, but far larger than the layout fixes
            return self._image(enc, 2 * h, 2 * w, now_ns), f"{2 * h}x{2 * w}"
        if cls == "image.wrong_encoding":
            wrong = {"camera_raw": "32FC1", "tactile_raw": "rgb8", "tactile_stack": "8UC3", "vision": "bgr8",
                     "tactile_latent": f"32FC{max(1, self.latent.channels // 2)}"}[target.kind]
            wh = (h, 2 * w) if target.kind == "tactile_latent" else (h, w)  # same byte count for the latent
            return self._image(wrong, *wh, now_ns), wrong
        m = self._image(enc, h, w, now_ns)
        row = int(m["step"])
        detail = ""
        if cls == "image.short_data":
            m["data"] = m["data"][: len(m["data"]) // 2]
        elif cls == "image.empty_data":
            m["data"] = b""
        elif cls == "image.step_too_small":
            m["step"] = row - 1
        elif cls == "image.zero_height":
            m["height"] = 0
        elif cls == "image.zero_width":
            m["width"] = 0
        elif cls == "image.huge_dims":
            m["height"] = m["width"] = m["step"] = UINT32_MAX
        elif cls == "image.huge_step":
            m["step"] = UINT32_MAX
        elif cls == "image.oversized_declared":  # declares 100x the size per side, carries the original data
            m["height"], m["width"], m["step"] = 100 * h, 100 * w, 100 * row
        elif cls == "image.unknown_encoding":
            m["encoding"] = detail = self.rng.choice(UNKNOWN_ENCODINGS)
        elif cls in ("image.nan_data", "image.inf_data"):
            arr = np.frombuffer(m["data"], dtype=np.float32).copy()
            idx = self.np_rng.choice(arr.size, size=max(1, arr.size // 1000), replace=False)
            arr[idx] = np.nan if cls == "image.nan_data" else np.inf
            m["data"] = arr.tobytes()
            detail = f"{idx.size} values"
        elif cls in STAMP_CLASSES:
            m["header"]["stamp"] = _bad_stamp(cls, now_ns)
        else:
            raise KeyError(cls)
        return m, detail

    def _damage_compressed(self, m: dict[str, Any], cls: str, now_ns: int) -> str:
        if cls == "compressed.unknown_format":
            m["format"] = self.rng.choice(("webp", "", "raw", "bmp", "tiff; lzw"))
            return m["format"]
        if cls == "compressed.empty_data":
            m["data"] = b""
        elif cls == "compressed.garbage":
            m["data"] = self.np_rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()
        elif cls == "compressed.truncated":
            m["data"] = m["data"][: len(m["data"]) // 3]
        elif cls in STAMP_CLASSES:
            m["header"]["stamp"] = _bad_stamp(cls, now_ns)
        else:
            raise KeyError(cls)
        return ""

    def _damage_joints(self, m: dict[str, Any], cls: str, now_ns: int) -> str:
        names = m["name"]
        hand = [names.index(n) for n in self.lay.hand_joint_names]  # every consumer reads the hand joints
        i = self.rng.choice(hand)
        if cls in ("joints.nan_position", "joints.inf_position", "joints.nan_velocity", "joints.inf_effort"):
            field = {"joints.nan_position": "position", "joints.inf_position": "position",
                     "joints.nan_velocity": "velocity", "joints.inf_effort": "effort"}[cls]
            m[field][i] = math.nan if "nan" in cls else self.rng.choice((math.inf, -math.inf))
            return f"{field}[{names[i]}]={m[field][i]}"
        if cls == "joints.position_length":
            m["position"] = m["position"][:-1]
        elif cls == "joints.velocity_length":
            m["velocity"] = m["velocity"][:-3]
        elif cls == "joints.effort_length":
            m["effort"] = m["effort"] + [0.0, 0.0]
        elif cls == "joints.unknown_names":
            m["name"][i] = f"fuzz_joint_{i}"
            return m["name"][i]
        elif cls == "joints.duplicate_names":
            j = self.rng.choice([k for k in hand if k != i])
            m["name"][j] = names[i]
            return names[i]
        elif cls == "joints.empty":
            m["name"], m["position"], m["velocity"], m["effort"] = [], [], [], []
        elif cls in STAMP_CLASSES:
            m["header"]["stamp"] = _bad_stamp(cls, now_ns)
        else:
            raise KeyError(cls)
        return ""

    def _damage_pose(self, m: dict[str, Any], cls: str, now_ns: int) -> str:
        pose = m["pose"]
        if cls == "pose.nonfinite_position":
            k = self.rng.choice("xyz")
            pose["position"][k] = self._nonfinite()
            return f"position.{k}={pose['position'][k]}"
        if cls == "pose.nonfinite_orientation":
            k = self.rng.choice("xyzw")
            pose["orientation"][k] = self._nonfinite()
            return f"orientation.{k}={pose['orientation'][k]}"
        if cls == "pose.zero_quaternion":
            pose["orientation"] = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0}
        elif cls == "pose.unnormalised_quaternion":
            pose["orientation"] = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 2.0}
        elif cls in STAMP_CLASSES:
            m["header"]["stamp"] = _bad_stamp(cls, now_ns)
        else:
            raise KeyError(cls)
        return ""

    def _damage_chunk(self, arms: dict[str, Any], hands: dict[str, Any], cls: str, now_ns: int) -> str:
        n = len(arms["points"])
        k = self.rng.randrange(n)
        j = self.rng.randrange(len(arms["joint_names"]))
        tf = arms["points"][k]["transforms"][j]
        if cls == "chunk.nonfinite_translation":
            c = self.rng.choice("xyz")
            tf["translation"][c] = self._nonfinite()
            return f"point {k} {arms['joint_names'][j]} translation.{c}"
        if cls == "chunk.nonfinite_rotation":
            c = self.rng.choice("xyzw")
            tf["rotation"][c] = self._nonfinite()
            return f"point {k} {arms['joint_names'][j]} rotation.{c}"
        if cls == "chunk.zero_quaternion":
            tf["rotation"] = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0}
        elif cls == "chunk.nonfinite_hand_target":
            i = self.rng.randrange(len(hands["joint_names"]))
            hands["points"][k]["positions"][i] = self._nonfinite()
            return f"point {k} {hands['joint_names'][i]}"
        elif cls == "chunk.point_count":
            arms["points"].pop()
            hands["points"].pop()
        elif cls == "chunk.transform_count":
            arms["points"][k]["transforms"].pop()
        elif cls == "chunk.hand_positions_length":
            hands["points"][k]["positions"].pop()
        elif cls == "chunk.unknown_frame":
            arms["joint_names"][j] = "fuzz_ee"
        elif cls == "chunk.duplicate_hand_names":
            hands["joint_names"][1] = hands["joint_names"][0]
        elif cls == "chunk.time_not_increasing":
            k = max(1, k)
            for part in (arms, hands):
                part["points"][k]["time_from_start"] = dict(part["points"][k - 1]["time_from_start"])
        elif cls == "chunk.hand_out_of_limits":
            hands["points"][k]["positions"][0] = 10.0  # rad, beyond any hand joint
        elif cls == "chunk.rel_pose_out_of_limits":
            tf["translation"]["x"] = 5.0  # m from the anchor
        elif cls in STAMP_CLASSES:
            stamp = _bad_stamp(cls, now_ns)
            arms["header"]["stamp"], hands["header"]["stamp"] = dict(stamp), dict(stamp)
        else:
            raise KeyError(cls)
        return f"point {k}"

    def _diag_case(self, cls: str, now_ns: int) -> tuple[dict[str, Any], str]:
        status = {"level": 0, "name": f"{FUZZ_FRAME}/status", "message": "fuzzed", "hardware_id": FUZZ_FRAME,
                  "values": [{"key": "a", "value": "1"}]}
        if cls == "diag.unknown_level":
            status["level"] = self.rng.choice((4, 7, 200, 255))
            detail = f"level {status['level']}"
        elif cls == "diag.duplicate_keys":
            status["values"] = [{"key": "a", "value": "1"}, {"key": "a", "value": "2"}]
            detail = "key 'a' twice"
        else:
            raise KeyError(cls)
        return {"header": _header(now_ns), "status": [status]}, detail


def _copy(d: dict[str, Any]) -> dict[str, Any]:
    return {k: _copy(v) if isinstance(v, dict) else v for k, v in d.items()}


def cases_by_class(cases: Iterable[Case]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in cases:
        out[c.cls] = out.get(c.cls, 0) + 1
    return out


# -- building rclpy messages (needs the ROS message packages) ------------------------------------
def _msgtype(field_type: str) -> str:
    pkg, _, name = field_type.partition("/")
    return f"{pkg}/msg/{name}"


def build_rclpy(msgtype: str, fields: dict[str, Any]) -> Any:
    """Plain field values -> an rclpy message of `msgtype` (e.g. 'sensor_msgs/msg/Image')."""
    import array

    from msg_adapters import RclpyFactory

    cls = RclpyFactory.msg_class(msgtype)
    msg = cls()
    types = cls.get_fields_and_field_types()
    for key, value in fields.items():
        t = types[key]
        if isinstance(value, dict):
            value = build_rclpy(_msgtype(t), value)
        elif t.startswith("sequence<") and "/" in t:
            inner = _msgtype(t[len("sequence<"):-1])
            value = [build_rclpy(inner, v) for v in value]
        elif t == "octet":
            value = bytes([int(value)])
        elif t == "sequence<double>":
            value = array.array("d", value)
        elif t == "sequence<float>":
            value = array.array("f", value)
        setattr(msg, key, value)
    return msg
