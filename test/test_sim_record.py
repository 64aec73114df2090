"""dextacwam-sim-record: a sim expert episode as a recorder-format bag, built unchanged into a training dataset."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dextacwam_ros.sim  # noqa: F401 - sets MUJOCO_GL before mujoco is imported
import msg_adapters as ma
from dextacwam_ros.bagio import open_bag
from dextacwam_ros.dataset import BuildParams, DatasetStore, build_dataset
from dextacwam_ros.layout import load_layout
from dextacwam_ros.recorder import episode_topics, make_test_bag
from dextacwam_ros.recorder.episode import DEFAULT_START_NS
from dextacwam_ros.sim import record
from dextacwam_ros.sim.world import home_pose

LAY = load_layout()
HW = (48, 64)
SEED = 7  # the push expert's hand reaches the cube about 1.5 s in (seed 7: the left hand)
SECONDS = 2.0
N = int(round(SECONDS * LAY.rate_hz))
ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.timeout(180)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("simrec") / "push"
    rc = record.main(["--task", "push", "--episodes", "1", "--seed", str(SEED), "--out", str(out),
                      "--max-duration", str(SECONDS), "--camera-hw", f"{HW[0]}x{HW[1]}", "--no-progress"])
    assert rc == 0
    return out, json.loads((out / record.MANIFEST).read_text())


@pytest.fixture(scope="module")
def store(recorded, tmp_path_factory):
    out, m = recorded
    ds = build_dataset([out / m["episodes"][0]["bag"]], tmp_path_factory.mktemp("ds") / "ds",
                       BuildParams(image_hw=HW, val_fraction=0.0), progress=False)
    return DatasetStore(ds)


def test_the_manifest_marks_the_cut_episode_and_keeps_it_out_of_the_training_bags(recorded):
    out, m = recorded
    assert m["task"] == "push" and m["seeds"] == [SEED] and m["n_episodes"] == 1
    (e,) = m["episodes"]
    # cut at 2 s, before the push is done: not a success, so under failed/ and not among the training bags
    assert e["status"] == "truncated" and e["success"] is False and e["expert_done"] is False
    assert e["frames"] == N and e["bag"] == f"failed/ep_{SEED:05d}" and m["train_bags"] == [] and m["n_success"] == 0
    assert (out / e["bag"] / "metadata.yaml").is_file() and not (out / f"ep_{SEED:05d}").exists()
    assert e["frames_touching"] > 0 and e["sim_counters"]["blowup_resets"] == 0
    assert e["messages"] == N * len(episode_topics(LAY, False, False)) and e["bag_bytes"] > 0
    with open_bag(out / e["bag"]) as bag:
        assert bag.custom_data["generator"] == record.GENERATOR and bag.custom_data["success"] == "False"
        assert int(bag.custom_data["n_frames"]) == N and bag.custom_data["seed"] == str(SEED)


def test_topics_types_frame_ids_and_stamps_are_the_recorders(recorded, tmp_path):
    out, m = recorded
    ref = tmp_path / "ref"
    make_test_bag(ref, duration_s=0.1, seed=SEED, camera_hw=(32, 48))
    with open_bag(ref) as b:
        ref_types = {t: i.msgtype for t, i in b.topics().items()}
        ref_ids = {}
        for msg in b.messages():
            ref_ids.setdefault(msg.topic, msg.decode().header.frame_id)
    assert ref_types == {t: mt for t, (mt, _) in episode_topics(LAY, False, False).items()}
    by_stamp: dict[int, int] = {}
    with open_bag(out / m["episodes"][0]["bag"]) as bag:
        assert {t: i.msgtype for t, i in bag.topics().items()} == ref_types
        assert {i.count for i in bag.topics().values()} == {N}
        for msg in bag.messages():
            d = msg.decode()
            s = ma.stamp_ns(d)
            by_stamp[s] = by_stamp.get(s, 0) + 1
            assert s < msg.log_time_ns < s + LAY.period_ns  # logged after its stamp, within its frame
            assert d.header.frame_id == ref_ids[msg.topic], msg.topic
            if msg.topic == LAY.topic("joint_states"):
                assert list(d.name) == list(LAY.all_joint_names)
            elif msg.topic == LAY.topic("hand_command_recorded"):
                assert list(d.name) == list(LAY.hand_joint_names)
            elif msg.topic.startswith("/tactile") and msg.msgtype == "sensor_msgs/msg/Image":
                assert (d.encoding, d.height, d.width) == ("mono8", *LAY.tactile_native_hw)
            elif msg.topic == LAY.topic("camera_raw", view=LAY.cameras[0]):
                assert (d.encoding, d.height, d.width) == ("rgb8", *HW)
    assert sorted(by_stamp) == [DEFAULT_START_NS + k * LAY.period_ns for k in range(N)]  # the 30 Hz frame clock
    assert set(by_stamp.values()) == {len(ref_types)}  # every topic once per frame, one stamp per frame


def test_the_dataset_builder_takes_the_bag_unchanged(recorded, store):
    (ep,) = store.episodes
    assert ep.n_frames == N
    assert ep.entry["counts"] == {"dropped": 0, "duplicate": 0, "out_of_order": 0, "unused": 0}
    assert ep.entry["stamps"]["first_ns"] == DEFAULT_START_NS
    for name in ("state", "ee_target", "arm_target", "hand_target", "force"):
        assert np.all(np.isfinite(ep[name])), name
    anchors = ep.anchors()
    assert anchors.size == N - store.window.min_frames + 1
    for t in anchors:
        ch = ep.action_chunk(int(t))
        assert ch.mask.all() and np.all(np.isfinite(ch.actions)) and np.all(np.isfinite(ch.state))
    # the expert's commands: its hand's target moves down to the cube and pushes; the idle hand's stays home
    i_ex = LAY.hands.index(recorded[1]["episodes"][0]["expert_hand"])
    tgt = ep["ee_target"]
    assert np.ptp(tgt[:, i_ex, :3, 3], axis=0).max() > 0.05
    idle = 1 - i_ex
    np.testing.assert_allclose(tgt[:, idle], np.broadcast_to(home_pose(idle), tgt[:, idle].shape), atol=1e-9)


def test_fingertip_images_deform_only_where_the_expert_touches(recorded, store):
    (ep,) = store.episodes
    hand = recorded[1]["episodes"][0]["expert_hand"]
    tac = ep.tactile(slice(None)).astype(np.int16)  # [n, 10, h, w], model resolution
    force = ep["force"].reshape(N, LAY.n_fingers_total, 6)
    diff = np.abs(tac - tac[:1]).reshape(N, LAY.n_fingers_total, -1).max(axis=2)  # vs the free-space first frame
    deformed = diff > 20  # the LED flicker moves a pixel by 1-2 gray levels
    mine = [LAY.finger_index(hand, f) for f in LAY.fingers]
    other = [LAY.finger_index(h, f) for h in LAY.hands if h != hand for f in LAY.fingers]
    assert deformed[:, mine].any(), diff[:, mine].max()  # the expert's pads touch the cube ...
    assert not deformed[:30].any()  # ... not while the hand is still on its way (the first second)
    assert not deformed[:, other].any(), diff[:, other].max()  # the idle hand touches nothing
    # a deformed fingertip image comes with a pressing normal force on that finger (fz < 0 on the finger)
    t, f = np.nonzero(deformed)
    assert np.all(force[t, f, 2] < -0.01), force[t, f, 2]


def test_same_seed_gives_identical_bags(tmp_path):
    a, b = (record.record_episode(tmp_path / n, seed=SEED, max_duration_s=0.2, camera_hw=(32, 48)) for n in "ab")
    assert a.n_frames == b.n_frames == 6
    with open_bag(a.path) as ra, open_bag(b.path) as rb:
        ma_, mb = list(ra.messages()), list(rb.messages())
    assert len(ma_) == 6 * len(episode_topics(LAY, False, False))
    assert all(x.topic == y.topic and x.log_time_ns == y.log_time_ns and x.rawdata == y.rawdata
               for x, y in zip(ma_, mb, strict=True))


def test_python_m_runs_the_cli():
    r = subprocess.run([sys.executable, "-m", "dextacwam_ros.sim.record", "--help"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and "--episodes" in r.stdout and "--out" in r.stdout, r.stderr
