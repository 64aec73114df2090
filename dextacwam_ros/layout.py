"""The robot/model layout (params/layout.yaml) as one typed object: slices, names, topics."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

PARAMS_DIR = Path(__file__).resolve().parent.parent / "params"


def params_dir() -> Path:
    """Directory holding the YAML params (source tree, or the installed share/ copy)."""
    if PARAMS_DIR.is_dir():
        return PARAMS_DIR
    try:  # installed by colcon / pip: share/dextacwam_ros/params
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("dextacwam_ros")) / "params"
    except Exception:  # noqa: BLE001 - fall back to the share dir next to the interpreter prefix
        import sys

        return Path(sys.prefix) / "share" / "dextacwam_ros" / "params"


def resolve_package_file(path: str | Path) -> Path:
    """A path as given if it exists, else relative to the package root (source tree) or its share/ copy.

    Lets params files name shipped files (e.g. `models/dextacwam_tiny_head.safetensors`) independent of the
    working directory; an absolute or existing path is returned unchanged.
    """
    p = Path(path).expanduser()
    if p.is_absolute() or p.exists():
        return p
    for root in (PARAMS_DIR.parent, params_dir().parent):
        if (root / p).exists():
            return root / p
    return p


def layout_facts(lay: Layout) -> dict[str, Any]:
    """The layout facts model tensors and training data depend on (topics and frame names left out)."""
    return {
        "rate_hz": lay.rate_hz,
        "chunk_len": lay.chunk_len,
        "image_hw": list(lay.image_hw),
        "cameras": list(lay.cameras),
        "hands": list(lay.hands),
        "fingers": list(lay.fingers),
        "joints": {k: list(v) for k, v in sorted(lay.joints.items())},
        "action_layout": [list(b) for b in lay.action.blocks],
        "state_layout": [list(b) for b in lay.state.blocks],
    }


class LayoutError(ValueError):
    """The layout file is inconsistent or a name is unknown."""


@dataclass(frozen=True)
class VectorLayout:
    """Named, contiguous blocks of a flat vector, in order."""

    blocks: tuple[tuple[str, int], ...]

    @property
    def width(self) -> int:
        return sum(w for _, w in self.blocks)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.blocks)

    def slice(self, name: str) -> slice:
        start = 0
        for n, w in self.blocks:
            if n == name:
                return slice(start, start + w)
            start += w
        raise LayoutError(f"no block named {name!r} in layout {list(self.names)}")

    def width_of(self, name: str) -> int:
        s = self.slice(name)
        return s.stop - s.start


@dataclass(frozen=True)
class Layout:
    rate_hz: float
    chunk_len: int
    image_hw: tuple[int, int]
    tactile_native_hw: tuple[int, int]
    cameras: tuple[str, ...]
    hands: tuple[str, ...]
    fingers: tuple[str, ...]
    joints: dict[str, tuple[str, ...]]
    action: VectorLayout
    state: VectorLayout
    topics: dict[str, str]
    ee_frames: dict[str, str]
    base_frame: str
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def period_ns(self) -> int:
        return int(round(1e9 / self.rate_hz))

    @property
    def arm_joint_names(self) -> tuple[str, ...]:
        return self.joints["left_arm"] + self.joints["right_arm"]

    @property
    def hand_joint_names(self) -> tuple[str, ...]:
        return self.joints["left_hand"] + self.joints["right_hand"]

    @property
    def all_joint_names(self) -> tuple[str, ...]:
        return self.arm_joint_names + self.hand_joint_names

    @property
    def n_fingers_total(self) -> int:
        return len(self.hands) * len(self.fingers)

    def finger_index(self, hand: str, finger: str) -> int:
        """Global finger index: hand-major (left 0-4, right 5-9)."""
        return self.hands.index(hand) * len(self.fingers) + self.fingers.index(finger)

    def topic(self, key: str, **fmt: str) -> str:
        try:
            template = self.topics[key]
        except KeyError as exc:
            raise LayoutError(f"no topic {key!r}; known: {sorted(self.topics)}") from exc
        return template.format(**fmt)

    def camera_topics(self, cameras: tuple[str, ...] | None = None) -> dict[str, str]:
        return {v: self.topic("camera_raw", view=v) for v in (cameras or self.cameras)}

    def robot_input_topics(self, cameras: tuple[str, ...] | None = None) -> list[str]:
        """Every robot topic the five nodes subscribe to (camera raw + compressed, fingertip raw +
        compressed, joint states, EE poses): what a bag replay needs to publish to drive the stack."""
        out = []
        for v in cameras or self.cameras:
            out += [self.topic("camera_raw", view=v), self.topic("camera_compressed", view=v)]
        for h in self.hands:
            for f in self.fingers:
                out += [self.topic("tactile_raw", hand=h, finger=f), self.topic("tactile_compressed", hand=h, finger=f)]
        out.append(self.topic("joint_states"))
        out += [self.topic("ee_pose", hand=h) for h in self.hands]
        return out

    def tactile_topics(self) -> dict[tuple[str, str], str]:
        return {
            (h, f): self.topic("tactile_raw", hand=h, finger=f)
            for h in self.hands
            for f in self.fingers
        }


def _expand_joints(spec: dict[str, Any]) -> dict[str, tuple[str, ...]]:
    out: dict[str, tuple[str, ...]] = {}
    for group, g in spec.items():
        if "names" in g:
            out[group] = tuple(str(n) for n in g["names"])
        else:
            out[group] = tuple(f"{g['prefix']}{i + 1}" for i in range(int(g["count"])))
    return out


def _vector(spec: list[dict[str, Any]]) -> VectorLayout:
    return VectorLayout(tuple((str(b["name"]), int(b["width"])) for b in spec))


def layout_from_dict(d: dict[str, Any]) -> Layout:
    joints = _expand_joints(d["joints"])
    lay = Layout(
        rate_hz=float(d["rate_hz"]),
        chunk_len=int(d["chunk_len"]),
        image_hw=(int(d["image"]["height"]), int(d["image"]["width"])),
        tactile_native_hw=(int(d["tactile_native"]["height"]), int(d["tactile_native"]["width"])),
        cameras=tuple(d["cameras"]),
        hands=tuple(d["hands"]),
        fingers=tuple(d["fingers"]),
        joints=joints,
        action=_vector(d["action_layout"]),
        state=_vector(d["state_layout"]),
        topics=dict(d["topics"]),
        ee_frames=dict(d["ee_frames"]),
        base_frame=str(d["base_frame"]),
        raw=d,
    )
    # Consistency checks between blocks that must agree.
    n_hand = sum(len(joints[f"{h}_hand"]) for h in lay.hands)
    n_arm = sum(len(joints[f"{h}_arm"]) for h in lay.hands)
    checks = {
        "action.force": (lay.action.width_of("force"), lay.n_fingers_total * 6),
        "action.arm_joints": (lay.action.width_of("arm_joints"), n_arm),
        "action.hand_targets": (lay.action.width_of("hand_targets"), n_hand),
        "action.state": (lay.action.width_of("state"), lay.state.width),
    }
    for name, (got, want) in checks.items():
        if got != want:
            raise LayoutError(f"layout: {name} has width {got}, expected {want}")
    return lay


@functools.lru_cache(maxsize=8)
def load_layout(path: str | None = None) -> Layout:
    """Load params/layout.yaml (or the given file)."""
    p = Path(path) if path else params_dir() / "layout.yaml"
    with open(p, encoding="utf-8") as fh:
        return layout_from_dict(yaml.safe_load(fh))
