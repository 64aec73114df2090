"""The message fuzzer (no ROS graph): seeded, covers every class of every input, and every case it makes is
refused by the adapter path its node takes or by the stamp window; the adapters' stamp and JointState checks."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest

import msg_adapters as ma
from benchmarks.msg_fuzz import (
    FUZZ_FRAME,
    KIND_CLASSES,
    STAMP_CLASSES,
    LatentGeometry,
    MsgFuzzer,
    build_rclpy,
    plan,
    subscriptions,
)
from dextacwam_ros.core.preprocess import tactile_to_model, to_model_image
from dextacwam_ros.layout import load_layout

LAY = load_layout()
LATENT = LatentGeometry(128, 6, 6, 8)


def _refused_by_adapters(kind, msgs):
    """Run the conversion the consuming node runs; True when it raises a MsgAdapterError/ValueError."""
    m = msgs[0]
    try:
        if kind == "camera_raw":
            to_model_image(ma.image_to_rgb(m, "cam"), LAY.image_hw)
        elif kind == "camera_compressed":
            ma.compressed_to_rgb(m)
        elif kind == "tactile_raw":
            if m.encoding != "mono8":
                return True
            tactile_to_model(ma.image_to_array(m), LAY.image_hw)
        elif kind == "tactile_compressed":
            tactile_to_model(ma.compressed_to_gray(m), LAY.image_hw)
        elif kind == "tactile_stack":
            return ma.image_to_fingers(m).shape != (len(LAY.fingers), *LAY.image_hw)
        elif kind == "vision":
            return ma.image_to_array(m).shape != (*LAY.image_hw, 3) or m.encoding != "rgb8"
        elif kind == "tactile_latent":
            z = ma.image_to_hand_latents(m, len(LAY.hands), LATENT.t_lat)
            return z.shape[1:] != (LATENT.channels, LATENT.t_lat, LATENT.h, LATENT.w)
        elif kind == "joint_states":
            ma.joint_state_to_vector(m, LAY.all_joint_names)
        elif kind in ("ee_pose", "command_pose"):
            ma.pose_to_matrix(m)
        elif kind == "chunk":
            ma.msgs_to_chunk(msgs[0], msgs[1], LAY)
        elif kind == "diagnostics":
            for st in m.status:
                ma.status_level(st)
        elif kind == "latency_report":
            for st in m.status:
                ma.status_values(st)
        elif kind == "command_joints":
            return not np.all(np.isfinite(np.asarray(m.position)))
        elif kind == "latent_request":
            return False
    except (ma.MsgAdapterError, ValueError):
        return True
    return False


def test_every_case_is_refused_by_its_node_path_or_the_stamp_window():
    targets = subscriptions(LAY, ("head",), LATENT)
    assert {t.kind for t in targets} == set(KIND_CLASSES)
    fz = MsgFuzzer(LAY, LATENT, seed=3)
    now = time.time_ns()
    seen = set()
    # the executor checks a chunk's limits itself (against its measured anchor): those two pass the adapter
    limit_classes = {"chunk.hand_out_of_limits", "chunk.rel_pose_out_of_limits"}
    for wave in plan(targets, rounds=1):
        for t, cls in wave:
            case = fz.case(t, cls, now)
            assert all(m.topic in t.topics for m in case.messages)
            msgs = [build_rclpy(m.msgtype, m.fields) for m in case.messages]
            stamps = [getattr(getattr(m, "header", None), "stamp", None) or getattr(m, "stamp", None) for m in msgs]
            assert all((getattr(m, "header", m)).frame_id == FUZZ_FRAME for m in msgs)
            if cls in STAMP_CLASSES:
                for s in stamps:
                    with pytest.raises(ma.StampError):
                        ma.check_stamp(s, now, t.name)
            elif cls not in limit_classes:
                assert _refused_by_adapters(t.kind, msgs), f"{t.name} {cls} ({case.detail}) passed"
            seen.add((t.name, cls))
    assert seen == {(t.name, c) for t in targets for c in t.classes}


def test_fuzzer_is_seeded():
    targets = subscriptions(LAY, ("head",), LATENT)
    now = 1_700_000_000_000_000_000
    runs = []
    for _ in range(2):
        fz = MsgFuzzer(LAY, LATENT, seed=11)
        runs.append([fz.case(t, c, now) for w in plan(targets) for t, c in w])
    assert runs[0] == runs[1]
    other = [MsgFuzzer(LAY, LATENT, seed=12).case(t, c, now) for w in plan(targets) for t, c in w]
    assert other != runs[0]


def test_check_stamp_window():
    now = 1_700_000_000_000_000_000
    t = SimpleNamespace
    assert ma.check_stamp(t(sec=now // 10**9, nanosec=5), now, "/x") == now + 5
    assert ma.check_stamp(t(sec=now // 10**9 - 9, nanosec=0), now, "/x") == now - 9 * 10**9
    for stamp, text in ((t(sec=0, nanosec=0), "zero"), (t(sec=-1, nanosec=0), "negative"),
                        (t(sec=now // 10**9, nanosec=10**9), "nanosec"), (t(sec=now // 10**9 + 2, nanosec=0), "future"),
                        (t(sec=now // 10**9 - 11, nanosec=0), "past")):
        with pytest.raises(ma.StampError, match=f"'/x'.*{text}"):
            ma.check_stamp(stamp, now, "/x")


def test_joint_state_other_arrays_must_match_and_be_finite():
    names = ["a", "b", "c"]
    ok = ma.vector_to_joint_state(names, [1.0, 2.0, 3.0], 0, velocity=[0.0, 0.0, 0.0])
    assert ma.joint_state_to_vector(ok, ["a"]).tolist() == [1.0]
    bare = ma.vector_to_joint_state(names, [1.0, 2.0, 3.0], 0)  # empty velocity/effort: allowed
    assert ma.joint_state_to_vector(bare, names).tolist() == [1.0, 2.0, 3.0]
    short = ma.vector_to_joint_state(names, [1.0, 2.0, 3.0], 0, velocity=[0.0, 0.0, 0.0])
    short.velocity = short.velocity[:2]
    with pytest.raises(ma.JointStateError, match="3 names but 2 velocity values"):
        ma.joint_state_to_vector(short, ["a"], source="/joint_states")
    nan = ma.vector_to_joint_state(names, [1.0, 2.0, 3.0], 0, effort=[0.0, np.nan, 0.0])
    with pytest.raises(ma.JointStateError, match=r"non-finite effort for joints \['b'\]"):
        ma.joint_state_to_vector(nan, names)
    assert ma.joint_state_to_vector(nan, ["a", "c"]).tolist() == [1.0, 3.0]  # only the joints it reads
