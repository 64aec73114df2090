"""One bag -> one (or, split at gaps, several) aligned episode shard(s).

Two passes over the bag. Pass 1 reads the header stamp of every message of the required streams (from the raw
CDR bytes, no decode for images) and decodes the small messages (joint states, EE poses and commands, hand
command, wrenches), checking names and finiteness. The alignment (`align.py`) then fixes the frame clock, which
message each frame uses per stream, and the counts. Pass 2 decodes only the image messages that frames use,
resizes them with the stack's own preprocessing (`core.preprocess`), computes the flow targets and writes
everything straight into the memory-mapped shard.
"""

from __future__ import annotations

import hashlib
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import msg_adapters as ma
from dextacwam_ros.bagio import BagError, BagReader, open_bag
from dextacwam_ros.core import preprocess
from dextacwam_ros.core.errors import InputError
from dextacwam_ros.dataset import align
from dextacwam_ros.dataset.config import BuildParams
from dextacwam_ros.dataset.errors import (
    BadMessageError,
    BagInputError,
    EpisodeTooShortError,
    ImageSizeError,
    JointNameError,
    MissingStreamError,
    NonFiniteError,
    StreamGapError,
)
from dextacwam_ros.dataset.flow import FlowComputer, median_image, reference_frames
from dextacwam_ros.dataset.shards import ShardWriter
from dextacwam_ros.layout import Layout
from dextacwam_ros.replay.stamps import read_stamp_ns

IMAGE_KINDS = ("camera", "tactile")


@dataclass(frozen=True)
class StreamSpec:
    """A stream the dataset needs: key (e.g. 'tactile/left/thumb'), kind, acceptable topics (raw first)."""

    key: str
    kind: str  # camera | tactile | joint_states | ee_pose | ee_command | hand_command | wrench
    candidates: tuple[str, ...]
    hand: str = ""
    finger: str = ""
    view: str = ""


def required_streams(layout: Layout, cameras: tuple[str, ...]) -> list[StreamSpec]:
    """Every stream of an episode, in a fixed order (the column order of `source_stamp_ns` / `filled`)."""
    out = [
        StreamSpec(
            f"camera/{v}",
            "camera",
            (layout.topic("camera_raw", view=v), layout.topic("camera_compressed", view=v)),
            view=v,
        )
        for v in cameras
    ]
    for h in layout.hands:
        for f in layout.fingers:
            out.append(
                StreamSpec(
                    f"tactile/{h}/{f}",
                    "tactile",
                    (
                        layout.topic("tactile_raw", hand=h, finger=f),
                        layout.topic("tactile_compressed", hand=h, finger=f),
                    ),
                    hand=h,
                    finger=f,
                )
            )
    out.append(StreamSpec("joint_states", "joint_states", (layout.topic("joint_states"),)))
    for h in layout.hands:
        out.append(StreamSpec(f"ee_pose/{h}", "ee_pose", (layout.topic("ee_pose", hand=h),), hand=h))
        out.append(StreamSpec(f"ee_command/{h}", "ee_command", (layout.topic("ee_command", hand=h),), hand=h))
    out.append(StreamSpec("hand_command", "hand_command", (layout.topic("hand_command_recorded"),)))
    for h in layout.hands:
        for f in layout.fingers:
            out.append(
                StreamSpec(
                    f"wrench/{h}/{f}", "wrench", (layout.topic("fingertip_wrench", hand=h, finger=f),), hand=h, finger=f
                )
            )
    return out


def bag_fingerprint(path: Path) -> tuple[str, int]:
    """(sha256 hex, total bytes) of a bag: its storage file, or every file of a bag directory (sorted by name)."""
    files = [path] if path.is_file() else sorted(p for p in path.iterdir() if p.is_file())
    h = hashlib.sha256()
    size = 0
    for f in files:
        h.update(f.name.encode() + b"\0")
        with open(f, "rb") as fh:
            while block := fh.read(1 << 22):
                h.update(block)
                size += len(block)
    return h.hexdigest(), size


@dataclass
class _Stream:
    spec: StreamSpec
    topic: str
    msgtype: str
    stamps: list[int] = field(default_factory=list)
    values: list[np.ndarray] = field(default_factory=list)  # numeric kinds: one vector/matrix per message
    first_shape: tuple[int, ...] | None = None  # image kinds: decoded shape of the first message
    first_encoding: str = ""


@dataclass
class EpisodeResult:
    """What build_episode wrote for one segment of a bag."""

    shard: Path
    n_frames: int
    provenance: dict[str, Any]


class _Reader:
    """Shared state of one bag's build."""

    def __init__(self, bag_path: Path, layout: Layout, params: BuildParams) -> None:
        self.path = bag_path
        self.lay = layout
        self.p = params
        self.specs = required_streams(layout, tuple(params.cameras or ()))
        self.streams: dict[str, _Stream] = {}

    # -- helpers --------------------------------------------------------------------------------------
    def _decode(self, m: Any, stamp: int) -> Any:
        try:
            return m.decode()
        except BagError as exc:
            raise BadMessageError(f"message does not decode ({exc})", self.path, m.topic, stamp) from exc

    def _names_index(self, names: list[str], wanted: tuple[str, ...], topic: str, stamp: int) -> list[int]:
        index: dict[str, int] = {}
        dup = []
        for i, n in enumerate(names):
            if n in index:
                dup.append(n)
            index[n] = i
        missing = [n for n in wanted if n not in index]
        if dup or missing:
            what = []
            if missing:
                more = f" (+{len(missing) - 6} more)" if len(missing) > 6 else ""
                what.append(f"missing {len(missing)} layout joints {missing[:6]}{more}")
            if dup:
                what.append(f"duplicated names {sorted(set(dup))[:6]}")
            raise JointNameError(
                f"joint names do not match params/layout.yaml joints: {'; '.join(what)} (message has {names[:4]}"
                f"{'...' if len(names) > 4 else ''}; map your names with explicit `names:` lists in the layout)",
                self.path,
                topic,
                stamp,
            )
        return [index[n] for n in wanted]

    def _numeric(self, st: _Stream, msg: Any, stamp: int) -> np.ndarray:
        kind, topic = st.spec.kind, st.topic
        if kind in ("joint_states", "hand_command"):
            wanted = self.lay.all_joint_names if kind == "joint_states" else self.lay.hand_joint_names
            names = [str(n) for n in msg.name]
            pos = np.asarray(msg.position, dtype=np.float64).reshape(-1)
            if pos.size != len(names):
                raise JointNameError(f"{len(names)} joint names but {pos.size} positions", self.path, topic, stamp)
            q = pos[self._names_index(names, wanted, topic, stamp)]
            bad = np.flatnonzero(~np.isfinite(q))
            if bad.size:
                raise NonFiniteError(
                    f"non-finite position for joints {[wanted[i] for i in bad[:6]]}: {q[bad[:6]].tolist()}",
                    self.path,
                    topic,
                    stamp,
                )
            return q
        if kind in ("ee_pose", "ee_command"):
            p, o = msg.pose.position, msg.pose.orientation
            v = np.array([p.x, p.y, p.z, o.x, o.y, o.z, o.w], dtype=np.float64)
            if not np.all(np.isfinite(v)):
                raise NonFiniteError(f"non-finite pose (xyz, quaternion xyzw) {v.tolist()}", self.path, topic, stamp)
            try:
                return ma.pose_to_matrix(msg, topic)
            except ma.MsgAdapterError as exc:
                raise BadMessageError(str(exc), self.path, topic, stamp) from exc
        if kind == "wrench":
            f, t = msg.wrench.force, msg.wrench.torque
            v = np.array([f.x, f.y, f.z, t.x, t.y, t.z], dtype=np.float64)
            if not np.all(np.isfinite(v)):
                raise NonFiniteError(f"non-finite wrench (fx fy fz tx ty tz) {v.tolist()}", self.path, topic, stamp)
            return v
        raise AssertionError(kind)

    def _image(self, st: _Stream, msg: Any, stamp: int) -> np.ndarray:
        """Decoded image: camera -> uint8 HxWx3 RGB, tactile -> uint8 HxW gray (native)."""
        topic = st.topic
        try:
            compressed = st.msgtype.endswith("CompressedImage")
            if st.spec.kind == "camera":
                return ma.compressed_to_rgb(msg, topic) if compressed else ma.image_to_rgb(msg, topic)
            if compressed:
                return ma.compressed_to_gray(msg, topic)
            enc = str(msg.encoding)
            if enc not in ("mono8", "mono16", "8UC1"):
                raise BadMessageError(
                    f"tactile image encoding {enc!r}: expected mono8 (or mono16) gray", self.path, topic, stamp
                )
            a = ma.image_to_array(msg, topic)
            return (a >> 8).astype(np.uint8) if a.dtype == np.uint16 else a
        except ma.MsgAdapterError as exc:
            raise BadMessageError(str(exc), self.path, topic, stamp) from exc

    # -- pass 1 ---------------------------------------------------------------------------------------
    def scan(self, bag: BagReader) -> None:
        topics = bag.topics()
        missing = []
        for sp in self.specs:
            hit = next((t for t in sp.candidates if t in topics and t not in bag.unknown_topics), None)
            if hit is None:
                missing.append(sp)
                continue
            self.streams[sp.key] = _Stream(sp, hit, topics[hit].msgtype)
        if missing:
            first = missing[0]
            raise MissingStreamError(
                f"required stream{'s' if len(missing) > 1 else ''} missing: "
                + "; ".join(f"{sp.key} (topic {' or '.join(sp.candidates)})" for sp in missing)
                + f". The bag has {len(topics)} topics; topic names come from params/layout.yaml `topics`",
                self.path,
                first.candidates[0],
            )
        by_topic = {st.topic: st for st in self.streams.values()}
        for m in bag.messages(by_topic):
            st = by_topic[m.topic]
            try:
                stamp = read_stamp_ns(m.rawdata)
            except Exception as exc:  # noqa: BLE001 - struct.error / IndexError on a too-short message
                raise BadMessageError(
                    f"message at log time {m.log_time_ns} has no readable header stamp ({exc})", self.path, m.topic
                ) from exc
            st.stamps.append(stamp)
            if st.spec.kind in IMAGE_KINDS:
                if st.first_shape is None:
                    img = self._image(st, self._decode(m, stamp), stamp)
                    st.first_shape = tuple(img.shape)
            else:
                st.values.append(self._numeric(st, self._decode(m, stamp), stamp))

    # -- alignment ------------------------------------------------------------------------------------
    def align(self) -> tuple[np.ndarray, dict[str, align.StreamAlignment], list[tuple[int, int]], list[dict[str, Any]]]:
        lay, p = self.lay, self.p
        skew_ns = int(round(p.max_skew_ms * 1e6))
        orders = {
            k: align.order_stream(st.topic, np.asarray(st.stamps, dtype=np.int64)) for k, st in self.streams.items()
        }
        empty = [self.streams[k].topic for k, o in orders.items() if o.stamps.size == 0]
        if empty:
            raise MissingStreamError(f"stream has no messages ({len(empty)} such: {empty[:4]})", self.path, empty[0])
        # the clock takes its phase from the first stream in spec order: the first stored camera (else a fingertip)
        ticks = align.frame_clock(list(orders.values()), lay.period_ns, skew_ns)
        need = p.window.min_frames
        if ticks.size == 0:
            late = max(orders.values(), key=lambda o: int(o.stamps[0]))
            early = min(orders.values(), key=lambda o: int(o.stamps[-1]))
            raise EpisodeTooShortError(
                f"the streams do not overlap in time: {early.topic} ends at {early.stamps[-1]} ns before "
                f"{late.topic} starts at {late.stamps[0]} ns",
                self.path,
                late.topic,
                int(late.stamps[0]),
            )
        aligned = {k: align.align_stream(o, ticks, skew_ns, p.max_gap_frames) for k, o in orders.items()}
        gaps = [(k, a, n) for k, al in aligned.items() for a, n in al.gaps]
        skipped: list[dict[str, Any]] = []
        if gaps and not p.split_on_gap:
            k, a, n = min(gaps, key=lambda g: (g[1], g[0]))
            raise StreamGapError(
                f"no message within {p.max_skew_ms} ms of {n} consecutive frames ({n * 1e3 / lay.rate_hz:.0f} ms, "
                f"from this frame on); the limit is {p.max_gap_frames} frames (max_gap_frames); pass split_on_gap "
                f"(--split-on-gap) to cut the episode there instead",
                self.path,
                self.streams[k].topic,
                int(ticks[a]),
            )
        segments = align.segments_between_gaps(int(ticks.size), [(a, n) for _, a, n in gaps])
        kept = []
        for a, b in segments:
            if b - a >= need:
                kept.append((a, b))
            else:
                skipped.append(
                    {
                        "bag": str(self.path),
                        "first_stamp_ns": int(ticks[a]),
                        "last_stamp_ns": int(ticks[b - 1]),
                        "frames": b - a,
                        "reason": f"segment shorter than one training window ({need} frames)",
                    }
                )
        if not kept:
            a, b = max(segments, key=lambda s: s[1] - s[0]) if segments else (0, 0)
            stamp = int(ticks[a]) if segments else int(ticks[0])
            raise EpisodeTooShortError(
                f"{'longest gap-free segment has' if gaps else 'aligned episode has'} {b - a} frames "
                f"({(b - a) / lay.rate_hz:.2f} s at {lay.rate_hz:g} Hz); one training window needs {need} "
                f"(anchor + {p.window.future_offsets[-1]} future frames)",
                self.path,
                None,
                stamp,
            )
        return ticks, aligned, kept, skipped

    # -- per-segment numeric arrays -----------------------------------------------------------------
    def numeric_arrays(self, aligned: dict[str, align.StreamAlignment], a: int, b: int) -> dict[str, np.ndarray]:
        lay = self.lay
        n = b - a

        def vals(key: str) -> list[np.ndarray]:
            st, al = self.streams[key], aligned[key]
            return [st.values[int(s)] for s in al.seq[a:b]]

        js = np.stack(vals("joint_states"))  # [n, 58] in all_joint_names order
        names = lay.all_joint_names
        groups = {g: np.array([names.index(j) for j in jn]) for g, jn in lay.joints.items()}
        ee = {h: np.stack(vals(f"ee_pose/{h}")) for h in lay.hands}
        state = np.empty((n, lay.state.width))
        for i in range(n):
            q = {g: js[i, idx] for g, idx in groups.items()}
            try:
                state[i] = preprocess.state_vector(q, ee[lay.hands[0]][i], ee[lay.hands[-1]][i], lay)
            except InputError as exc:
                key = "joint_states" if "joint" in str(exc) else f"ee_pose/{lay.hands[0]}"
                raise BadMessageError(
                    f"state: {exc}", self.path, self.streams[key].topic, int(aligned[key].stamp[a + i])
                ) from exc
        arm_idx = np.concatenate([groups[f"{h}_arm"] for h in lay.hands])
        arm_meas = js[:, arm_idx]
        arm_target = np.concatenate([arm_meas[1:], arm_meas[-1:]], axis=0)  # next frame's measured arm joints
        ee_target = np.stack([np.stack(vals(f"ee_command/{h}")) for h in lay.hands], axis=1)
        hand_target = np.stack(vals("hand_command"))
        force = np.concatenate([np.stack(vals(f"wrench/{h}/{f}")) for h in lay.hands for f in lay.fingers], axis=1)
        keys = [sp.key for sp in self.specs]
        return {
            "state": state,
            "ee_target": ee_target,
            "arm_target": arm_target,
            "hand_target": hand_target,
            "force": force,
            "source_stamp_ns": np.stack([aligned[k].stamp[a:b] for k in keys], axis=1),
            "filled": np.stack([aligned[k].filled[a:b] for k in keys], axis=1),
        }


def _topic_counts(al: align.StreamAlignment, a: int, b: int) -> dict[str, int]:
    """Per-topic counts: frames/dropped of this segment, bag_frames/bag_dropped of the whole bag's clock;
    messages, duplicate, out_of_order and unused are per bag (a message belongs to no segment until aligned)."""
    prov = al.provenance()
    prov["bag_frames"], prov["bag_dropped"] = prov.pop("frames"), prov.pop("dropped")
    return {**prov, "frames": b - a, "dropped": int(al.filled[a:b].sum())}


def build_bag_episodes(
    bag_path: Path,
    out_dir: Path,
    first_index: int,
    layout: Layout,
    params: BuildParams,
    layout_hash_hex: str,
    progress: bool = False,
) -> tuple[list[EpisodeResult], list[dict[str, Any]]]:
    """Build the episode shard(s) of one bag into out_dir/episodes/; returns (results, skipped segments).

    Raises a DatasetError subclass naming the bag, topic and stamp for every bad input.
    """
    lay, p = layout, params
    rd = _Reader(bag_path, lay, p)
    try:
        bag = open_bag(bag_path)
    except BagError as exc:
        raise BagInputError(str(exc), bag_path) from exc
    try:
        sha, size = bag_fingerprint(bag_path)
        try:
            rd.scan(bag)
        except BagError as exc:
            raise BagInputError(f"reading failed: {exc}", bag_path) from exc
        ticks, aligned, segments, skipped = rd.align()
        hw = tuple(p.image_hw or lay.image_hw)
        gh, gw = p.flow_grid_hw
        tac_keys = [f"tactile/{h}/{f}" for h in lay.hands for f in lay.fingers]
        native = {k: rd.streams[k].first_shape for k in tac_keys}
        nat_hw = native[tac_keys[0]]
        for k in tac_keys:
            if native[k] != nat_hw:
                st = rd.streams[k]
                raise ImageSizeError(
                    f"fingertip image size {native[k]} differs from {tac_keys[0]}'s {nat_hw}; "
                    "every fingertip sensor must have the same native size",
                    bag_path,
                    st.topic,
                    st.stamps[0],
                )
        n_f = lay.n_fingers_total
        keys = [sp.key for sp in rd.specs]
        results: list[EpisodeResult] = []
        writers: list[ShardWriter] = []
        seg_info = []
        try:
            for si, (a, b) in enumerate(segments):
                n = b - a
                num = rd.numeric_arrays(aligned, a, b)
                specs: dict[str, tuple[Any, tuple[int, ...]]] = {
                    "stamp_ns": (np.int64, (n,)),
                    **{k: (v.dtype, v.shape) for k, v in num.items()},
                    **{f"camera.{v}": (np.uint8, (n, hw[0], hw[1], 3)) for v in p.cameras or ()},
                    "tactile": (np.uint8, (n, n_f, hw[0], hw[1])),
                }
                if p.flow:
                    specs["tactile_flow"] = (np.float32, (n, n_f, 3, gh, gw))
                    specs["tactile_reference"] = (np.uint8, (n_f, nat_hw[0], nat_hw[1]))
                eid = f"ep_{first_index + si:05d}"
                w = ShardWriter(
                    out_dir / "episodes" / f"{eid}.safetensors",
                    specs,
                    {
                        "episode": eid,
                        "bag": str(bag_path),
                        "layout_hash": layout_hash_hex,
                        "segment": f"{si}/{len(segments)}",
                    },
                )
                writers.append(w)
                w.array("stamp_ns")[:] = ticks[a:b]
                for k, v in num.items():
                    w.array(k)[:] = v
                force_norm = np.linalg.norm(num["force"].reshape(n, n_f, 6)[:, :, :3], axis=2)  # [n, 10] N
                refs = [reference_frames(force_norm[:, i], p.ref_frames, p.ref_force_n) for i in range(n_f)]
                seg_info.append({"range": (a, b), "id": eid, "refs": refs, "force_norm": force_norm})
            flow_stats = _pass2(bag, rd, aligned, segments, writers, seg_info, hw, p, progress)
        except BaseException:
            for w in writers:
                w.abort()
            raise
        bag_prov = {
            "path": str(bag_path),
            "resolved_path": str(bag_path.resolve()),
            "sha256": sha,
            "size_bytes": size,
            "storage": [s.path.name for s in bag.sources],
            "custom_data": {k: v[:2000] for k, v in bag.custom_data.items()},
        }
        for si, ((a, b), w, info) in enumerate(zip(segments, writers, seg_info, strict=True)):
            shard = w.close()
            topics = {}
            for k in keys:
                st, al = rd.streams[k], aligned[k]
                entry = {"stream": k, "msgtype": st.msgtype, **_topic_counts(al, a, b)}
                if st.first_shape is not None:
                    entry["native_shape"] = list(st.first_shape)
                topics[st.topic] = entry
            content = hashlib.sha256(f"{sha}:{a}:{b}:{layout_hash_hex}:{p.as_dict()}".encode()).hexdigest()
            prov = {
                "id": info["id"],
                "shard": f"episodes/{info['id']}.safetensors",
                "n_frames": b - a,
                "bag": bag_prov,
                "segment": {
                    "index": si,
                    "of": len(segments),
                    "first_tick": a,
                    "last_tick": b - 1,
                    "bag_ticks": int(ticks.size),
                },
                "stamps": {"first_ns": int(ticks[a]), "last_ns": int(ticks[b - 1]), "period_ns": lay.period_ns},
                "streams": keys,
                "topics": topics,
                "counts": {
                    c: int(sum(t[c] for t in topics.values()))
                    for c in ("dropped", "duplicate", "out_of_order", "unused")
                },
                "content_id": content,
                "tactile_native_hw": list(nat_hw),
            }
            if p.flow:
                prov["flow"] = {
                    "reference": {
                        f"{h}/{f}": {
                            "frames": info["refs"][i][0],
                            "contact_free": info["refs"][i][1],
                            "max_force_n": float(info["force_norm"][info["refs"][i][0], i].max()),
                        }
                        for i, (h, f) in enumerate((h, f) for h in lay.hands for f in lay.fingers)
                    },
                    **flow_stats[si],
                }
            results.append(EpisodeResult(shard, b - a, prov))
        return results, skipped
    finally:
        bag.close()


def _pass2(
    bag: BagReader,
    rd: _Reader,
    aligned: dict[str, align.StreamAlignment],
    segments: list[tuple[int, int]],
    writers: list[ShardWriter],
    seg_info: list[dict[str, Any]],
    hw: tuple[int, int],
    p: BuildParams,
    progress: bool,
) -> list[dict[str, int]]:
    """Decode the used image messages, resize, compute flows, write into the shards."""
    lay = rd.lay
    fingers = [(h, f) for h in lay.hands for f in lay.fingers]
    # topic -> seq -> [(segment, local tick)]
    need: dict[str, dict[int, list[tuple[int, int]]]] = defaultdict(lambda: defaultdict(list))
    key_of_topic: dict[str, str] = {}
    for k, st in rd.streams.items():
        if st.spec.kind not in IMAGE_KINDS:
            continue
        key_of_topic[st.topic] = k
        seq = aligned[k].seq
        for si, (a, b) in enumerate(segments):
            for i in range(a, b):
                need[st.topic][int(seq[i])].append((si, i - a))
    flows = [FlowComputer(p.flow_method, p.flow_grid_hw, p.flow_zero_diff) for _ in segments]
    # flow references: per (segment, finger) the ticks to collect, the collected images, pending frames
    ref_want = {(si, fi): set(info["refs"][fi][0]) for si, info in enumerate(seg_info) for fi in range(len(fingers))}
    ref_got: dict[tuple[int, int], dict[int, np.ndarray]] = defaultdict(dict)
    ref_img: dict[tuple[int, int], np.ndarray] = {}
    pending: dict[tuple[int, int], list[tuple[int, np.ndarray]]] = defaultdict(list)

    def put_flow(si: int, fi: int, t: int, img: np.ndarray) -> None:
        writers[si].array("tactile_flow")[t, fi] = flows[si].grid(ref_img[(si, fi)], img)

    total = sum(len(v) for v in need.values())
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc=f"{rd.path.name} images", unit="msg", file=sys.stderr, leave=False)
    seqs: dict[str, int] = defaultdict(int)
    try:
        for m in bag.messages(list(need)):
            seq = seqs[m.topic]
            seqs[m.topic] += 1
            uses = need[m.topic].get(seq)
            if not uses:
                continue
            k = key_of_topic[m.topic]
            st = rd.streams[k]
            stamp = read_stamp_ns(m.rawdata)
            if stamp != st.stamps[seq]:
                raise BagInputError(
                    f"message {seq} reads with stamp {stamp} ns on the second pass, {st.stamps[seq]} ns on the first "
                    "(is the bag still being written?)",
                    rd.path,
                    m.topic,
                    stamp,
                )
            img = rd._image(st, rd._decode(m, stamp), stamp)
            if tuple(img.shape) != st.first_shape:
                raise ImageSizeError(
                    f"image is {img.shape[1]}x{img.shape[0]} (WxH) but the stream's first image is "
                    f"{st.first_shape[1]}x{st.first_shape[0]}; an image stream must keep one size",
                    rd.path,
                    m.topic,
                    stamp,
                )
            if st.spec.kind == "camera":
                small = preprocess.to_model_image(img, hw)
                for si, t in uses:
                    writers[si].array(f"camera.{st.spec.view}")[t] = small
            else:
                fi = fingers.index((st.spec.hand, st.spec.finger))
                small = preprocess.tactile_to_model(img, hw)
                for si, t in uses:
                    writers[si].array("tactile")[t, fi] = small
                    if not p.flow:
                        continue
                    key = (si, fi)
                    if key in ref_img:
                        put_flow(si, fi, t, img)
                        continue
                    if t in ref_want[key]:
                        ref_got[key][t] = img
                    pending[key].append((t, img))
                    if len(ref_got[key]) == len(ref_want[key]):
                        ref_img[key] = median_image([ref_got[key][i] for i in sorted(ref_got[key])])
                        writers[si].array("tactile_reference")[fi] = ref_img[key]
                        for tt, im in pending.pop(key):
                            put_flow(si, fi, tt, im)
                        ref_got.pop(key)
            if bar is not None:
                bar.update(len(uses))
    except BagError as exc:
        raise BagInputError(f"reading images failed: {exc}", rd.path) from exc
    finally:
        if bar is not None:
            bar.close()
    if p.flow and len(ref_img) != len(ref_want):
        raise BadMessageError(f"flow references incomplete for {sorted(set(ref_want) - set(ref_img))[:4]}", rd.path)
    return [{"computed": fc.computed, "zero_without_solver": fc.skipped, "method": p.flow_method} for fc in flows]
