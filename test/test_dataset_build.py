"""dextacwam-dataset on real recorder bags: rows vs the bag, chunk maths, stats, split, manifest, flow, latents, CLI."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from safetensors import safe_open

import msg_adapters as ma
from dextacwam_ros.bagio import open_bag
from dextacwam_ros.core import preprocess, se3
from dextacwam_ros.core.chunk import chunk_from_action
from dextacwam_ros.dataset import (
    BuildParams,
    DatasetStore,
    LayoutMismatchError,
    SchemaVersionError,
    StaleLatentCacheError,
    action_chunks,
    build_dataset,
    future_indices,
    layout_hash,
    memory_indices,
    window_anchors,
)
from dextacwam_ros.dataset.__main__ import main as cli_main
from dextacwam_ros.dataset.errors import BuildConfigError, LatentCacheError
from dextacwam_ros.dataset.latents import compute_latents, load_latents
from dextacwam_ros.dataset.split import split_bags
from dextacwam_ros.layout import layout_from_dict, load_layout
from dextacwam_ros.model import NormStats
from dextacwam_ros.recorder import make_test_bag
from dextacwam_ros.recorder.scenario import Episode, draw_params

LAY = load_layout()
HW = (48, 64)
DURATION_S = 2.5
N = int(round(DURATION_S * LAY.rate_hz))
pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    base = tmp_path_factory.mktemp("dataset")
    bags = []
    for name, task, seed in (("a_handover", "handover", 1), ("b_wipe", "wipe", 2), ("c_handover", "handover", 3)):
        make_test_bag(base / name, duration_s=DURATION_S, seed=seed, task=task, camera_hw=HW)
        bags.append(base / name)
    out = build_dataset(bags, base / "ds", BuildParams(image_hw=HW, seed=0, val_fraction=0.34), progress=False)
    return out, bags


@pytest.fixture(scope="module")
def store(built):
    return DatasetStore(built[0])


def _bag_messages(bag: Path, topic: str) -> dict[int, object]:
    """header stamp -> decoded message."""
    with open_bag(bag) as b:
        return {ma.stamp_ns(m.decode()): m.decode() for m in b.messages([topic])}


def test_manifest_shards_and_no_pickle(built, store):
    out, bags = built
    m = store.manifest
    assert m["schema"] == "dextacwam_ros.dataset" and m["schema_version"] == 1
    assert m["layout_hash"] == layout_hash(LAY) and len(m["layout_hash"]) == 64
    assert [e.n_frames for e in store.episodes] == [N, N, N]
    assert sorted(e.entry["bag"]["path"] for e in store.episodes) == sorted(str(b) for b in bags)
    for e in store.episodes:
        assert len(e.entry["bag"]["sha256"]) == 64 and e.entry["bag"]["size_bytes"] > 0
        assert e.entry["counts"] == {"dropped": 0, "duplicate": 0, "out_of_order": 0, "unused": 0}
        assert e.entry["stamps"]["last_ns"] - e.entry["stamps"]["first_ns"] == (N - 1) * LAY.period_ns
        assert set(e.entry["topics"]) >= {LAY.topic("joint_states"), LAY.topic("hand_command_recorded")}
        for name, spec in m["arrays"].items():
            shape = [
                e.n_frames if d == "n" else len(e.entry["streams"]) if d == "streams" else d for d in spec["shape"]
            ]
            shape = [
                e.entry["tactile_native_hw"][0]
                if d == "native_h"
                else e.entry["tactile_native_hw"][1]
                if d == "native_w"
                else d
                for d in shape
            ]
            arr = e.array(name)
            assert list(arr.shape) == shape and arr.dtype.name == spec["dtype"], name
            assert isinstance(arr, np.memmap) and not arr.flags.writeable
    # the shards are plain safetensors: safe_open reads them lazily and agrees with the memmaps
    ep = store.episode(0)
    with safe_open(str(out / ep.entry["shard"]), framework="numpy") as f:
        assert set(f.keys()) == set(ep.names)
        np.testing.assert_array_equal(f.get_slice("tactile")[5:7], ep.tactile(slice(5, 7)))
        np.testing.assert_array_equal(f.get_tensor("state"), ep.state(slice(None)))
        assert f.metadata()["layout_hash"] == m["layout_hash"]
    files = [p for p in out.rglob("*") if p.is_file()]
    assert files and all(p.suffix in (".json", ".safetensors") for p in files)
    assert not any(b"\x80\x04\x95" in p.read_bytes()[:64] for p in files)  # no pickle protocol-4 header anywhere


def test_rows_match_the_bag_by_name_and_stamp(built, store):
    ep = store.episode(0)
    bag = Path(ep.entry["bag"]["path"])
    stamps = ep["stamp_ns"]
    js = _bag_messages(bag, LAY.topic("joint_states"))
    hc = _bag_messages(bag, LAY.topic("hand_command_recorded"))
    ee = {h: _bag_messages(bag, LAY.topic("ee_pose", hand=h)) for h in LAY.hands}
    cmd = {h: _bag_messages(bag, LAY.topic("ee_command", hand=h)) for h in LAY.hands}
    wr = _bag_messages(bag, LAY.topic("fingertip_wrench", hand="right", finger="index"))
    state, force = ep.state(slice(None)), ep["force"]
    fi = LAY.finger_index("right", "index")
    for t in (0, 17, N - 1):
        s = int(stamps[t])
        q = ma.joint_state_to_vector(js[s], LAY.all_joint_names)
        want = preprocess.state_vector(
            preprocess.joints_by_group(LAY.all_joint_names, q, LAY),
            ma.pose_to_matrix(ee["left"][s]),
            ma.pose_to_matrix(ee["right"][s]),
            LAY,
        )
        np.testing.assert_allclose(state[t], want, atol=1e-12)
        np.testing.assert_allclose(
            state[t, LAY.state.slice("right_hand_joints")],
            ma.joint_state_to_vector(js[s], LAY.joints["right_hand"]),
            atol=1e-12,
        )
        np.testing.assert_allclose(
            ep["hand_target"][t], ma.joint_state_to_vector(hc[s], LAY.hand_joint_names), atol=1e-12
        )
        for i, h in enumerate(LAY.hands):
            np.testing.assert_allclose(ep["ee_target"][t, i], ma.pose_to_matrix(cmd[h][s]), atol=1e-12)
        w = wr[s].wrench
        np.testing.assert_allclose(
            force[t, fi * 6 : fi * 6 + 6],
            [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z],
            atol=1e-12,
        )
    arm = np.concatenate([state[:, LAY.state.slice(f"{h}_arm_joints")] for h in LAY.hands], axis=1)
    np.testing.assert_array_equal(ep["arm_target"][:-1], arm[1:])  # next frame's measured arm joints
    np.testing.assert_array_equal(ep["arm_target"][-1], arm[-1])
    # frames: the stack's own preprocessing of the decoded bag images
    cam = _bag_messages(bag, LAY.topic("camera_raw", view="left_wrist"))
    tac = _bag_messages(bag, LAY.topic("tactile_raw", hand="left", finger="middle"))
    for t in (3, N - 2):
        s = int(stamps[t])
        np.testing.assert_array_equal(
            ep.camera("left_wrist", t), preprocess.to_model_image(ma.image_to_rgb(cam[s]), HW)
        )
        np.testing.assert_array_equal(
            ep.tactile(t)[LAY.finger_index("left", "middle")],
            preprocess.tactile_to_model(ma.image_to_array(tac[s]), HW),
        )
    assert not ep["filled"][:].any()
    assert (ep["source_stamp_ns"][:] == stamps[:, None]).all()


def test_action_chunk_maths(store):
    ep = next(e for e in store.episodes if "handover" in e.entry["bag"]["path"])  # the hands turn in a handover
    n = ep.n_frames
    t = 7
    ch = ep.action_chunk(t)
    L = LAY.chunk_len
    assert ch.actions.shape == (L, LAY.action.width) == (54, 226) and ch.mask.all()
    np.testing.assert_array_equal(ch.state, ep.state(t))
    np.testing.assert_array_equal(ch.frames, t + np.arange(L))
    A = LAY.action
    np.testing.assert_array_equal(ch.actions[:, A.slice("state")], ep.state(slice(t, t + L)))
    np.testing.assert_array_equal(ch.actions[:, A.slice("force")], ep["force"][t : t + L])
    np.testing.assert_array_equal(ch.actions[:, A.slice("hand_targets")], ep["hand_target"][t : t + L])
    np.testing.assert_array_equal(ch.actions[:, A.slice("arm_joints")], ep["arm_target"][t : t + L])
    # decode the rel9 poses exactly as the executor does, compose with the ONE anchor (measured EE pose at t)
    chunk = chunk_from_action(ch.actions, LAY, 0, 0, 0)
    for i, h in enumerate(LAY.hands):
        T_anchor = ep.state(t)[LAY.state.slice(f"{h}_ee_pose")].reshape(4, 4)
        T_abs = T_anchor @ chunk.rel_T[:, i]
        assert np.abs(T_abs - ep["ee_target"][t : t + L, i]).max() < 1e-6
        np.testing.assert_allclose(
            ch.actions[0, A.slice(f"{h}_rel_pose")],
            se3.matrix_to_rel9(se3.relative(T_anchor, ep["ee_target"][t, i])),
            atol=1e-12,
        )
    turned = [
        se3.rotation_angle(
            ep["ee_target"][t + k, i, :3, :3].T @ ep.state(t)[LAY.state.slice(f"{h}_ee_pose")].reshape(4, 4)[:3, :3]
        )
        for k in range(L)
        for i, h in enumerate(LAY.hands)
    ]
    assert max(turned) > 0.2  # rotations that a row/column mix-up in the 6D encoding would not survive
    # the anchor's own pose relative to itself is the identity: xyz 0, first column e_x, second column e_y
    arrays = {k: np.asarray(ep[k]) for k in ("state", "arm_target", "hand_target", "force")}
    arrays["ee_target"] = np.stack(
        [ep.state(slice(None))[:, LAY.state.slice(f"{h}_ee_pose")].reshape(-1, 4, 4) for h in LAY.hands], axis=1
    )
    a, _ = action_chunks(arrays, np.array([t]), LAY)
    ident = np.array([0, 0, 0, 1, 0, 0, 0, 1, 0], dtype=float)
    for h in LAY.hands:
        np.testing.assert_allclose(a[0, 0, A.slice(f"{h}_rel_pose")], ident, atol=1e-12)
        assert np.abs(a[0, 1:, A.slice(f"{h}_rel_pose")] - ident).max() > 1e-4  # later rows: the arm moved
    # past the end: rows repeat the last real row and are masked out
    tp = n - 10
    pad = ep.action_chunk(tp)
    assert pad.mask.sum() == 10 and pad.mask[:10].all() and not pad.mask[10:].any()
    assert (pad.frames[10:] == n - 1).all()
    np.testing.assert_array_equal(pad.actions[10:], np.repeat(pad.actions[9:10], L - 10, axis=0))
    with pytest.raises(IndexError):
        ep.action_chunk(n)


def test_window_index_and_frame_picks(store):
    spec = store.window
    assert (spec.memory_frames, spec.video_chunk_frames, spec.chunk_len, spec.video_stride) == (4, 9, 54, 6)
    assert spec.min_frames == 55
    np.testing.assert_array_equal(window_anchors(N, spec), np.arange(N - 54))
    assert window_anchors(54, spec).size == 0 and window_anchors(N, spec, allow_padding=True).size == N
    np.testing.assert_array_equal(memory_indices(200, spec), [38, 92, 146, 200])
    np.testing.assert_array_equal(memory_indices(60, spec), [0, 0, 6, 60])  # clamped at the episode start
    np.testing.assert_array_equal(memory_indices(60, spec, n_memory=2), [0, 60])
    rnd = memory_indices(300, spec, n_memory=6, mode="random", rng=np.random.default_rng(0))
    assert rnd.size == 6 and rnd[-1] == 300 and (np.diff(rnd) > 0).all() and rnd[0] >= 300 - spec.span
    idx, mask = future_indices(5, spec, N)
    np.testing.assert_array_equal(idx, 5 + 6 * np.arange(1, 10))
    assert mask.all()
    idx, mask = future_indices(N - 20, spec, N)
    assert idx.max() == N - 1 and mask.sum() == 3
    wi = store.window_index("train")
    train = store.episodes_of("train")
    assert wi.shape == (len(train) * (N - 54), 2)
    assert set(wi[:, 0].tolist()) == {e.index for e in train}
    ep = store.episode(int(wi[0, 0]))
    w = ep.window(int(wi[-1, 1]))
    assert w.memory[-1] == w.anchor and w.future_mask.all() and w.chunk.mask.all()
    assert w.actions_norm.shape == (54, 226) and w.actions_norm.dtype == np.float32
    assert w.hand_pose.shape == (2, 22) and w.hand_pose_z.shape == (2, 22)
    np.testing.assert_array_equal(w.hand_pose[1], ep.state(w.anchor)[LAY.state.slice("right_hand_joints")])
    assert ep.camera("head", w.future).shape == (9, *HW, 3)
    assert ep.tactile(w.memory).shape == (4, 10, *HW)
    assert ep.flow(w.future).shape == (9, 10, 3, 24, 32)


def test_stats_floor_quantiles_and_train_only(built, store):
    st = store.stats
    floor = store.manifest["params"]["std_floor"]
    assert floor == 1e-3
    widths = {"state": 90, "action": 226, "hand_pose": 22, "tactile_flow": 3}
    for key, width in widths.items():
        k = st[key]
        assert k.mean.shape == k.std.shape == k.q01.shape == k.q99.shape == (width,), key
        assert (k.q01 <= k.q99).all() and (k.q99 - k.q01 >= store.manifest["params"]["spread_floor"] - 1e-12).all()
        assert (k.std >= floor).all()
        floored = np.flatnonzero(k.std_raw < floor)
        assert floored.tolist() == k.std_floored_dims
        np.testing.assert_array_equal(k.std[floored], floor)
        assert np.isfinite(k.mean).all()
    # the bottom row of each 4x4 EE pose has zero spread: floored, and centred so (0 0 0 1) normalises to 0
    s = LAY.state.slice("left_ee_pose")
    bottom = np.arange(s.start + 12, s.start + 16)
    assert set(bottom.tolist()) <= set(st.state.std_floored_dims) & set(st.state.spread_widened_dims)
    np.testing.assert_allclose(st.state.to_unit(store.episode(0).state(0))[bottom], 0, atol=2e-3)
    # over the training episodes only
    train = store.episodes_of("train")
    states = np.concatenate([e.state(slice(None)) for e in train])
    np.testing.assert_allclose(st.state.mean, states.mean(0), atol=1e-9)
    np.testing.assert_allclose(st.state.std_raw, states.std(0), atol=1e-9)
    np.testing.assert_allclose(st.state.q01_raw, np.percentile(states, 1, axis=0), atol=1e-9)
    hands = np.concatenate([states[:, LAY.state.slice(f"{h}_hand_joints")] for h in LAY.hands])
    np.testing.assert_allclose(st.hand_pose.mean, hands.mean(0), atol=1e-9)
    assert st.action.n == len(train) * (N - 54) * 54
    chunks = np.concatenate([e.action_chunk(t).actions for e in train for t in e.anchors()])
    np.testing.assert_allclose(st.action.mean, chunks.mean(0), atol=1e-9)
    np.testing.assert_allclose(st.action.q99_raw, np.percentile(chunks, 99, axis=0), atol=1e-9)
    w = train[0].window(3)
    np.testing.assert_allclose(
        w.actions_norm, (w.chunk.actions - st.action.q01) / (st.action.q99 - st.action.q01 + 1e-6) * 2 - 1, atol=1e-5
    )
    assert set(st.norm_arrays()) == {"state_q01", "state_q99", "action_q01", "action_q99"}
    # per chunk step: the same rows, one percentile pair per (step, dim); step 0 sits one tick from the anchor
    step = st["action_step"]
    assert step.n == len(train) * (N - 54) and step.q01.shape == (54 * 226,)
    per_step = chunks.reshape(-1, 54, 226)
    np.testing.assert_allclose(step.q99_raw.reshape(54, 226), np.percentile(per_step, 99, axis=0), atol=1e-9)
    arr = st.norm_arrays(per_step=True)
    assert arr["chunk_q01"].shape == arr["chunk_q99"].shape == (54, 226)
    pos = LAY.action.slice("left_rel_pose")
    spread = arr["chunk_q99"][:, pos] - arr["chunk_q01"][:, pos]
    assert spread[0, :3].max() < spread[-1, :3].max()  # rel9 xyz: step 0 narrower than step 53
    assert store.action_norm == "per_dim" and set(store.norm_arrays()) == set(st.norm_arrays())


def test_per_step_dataset_normalises_chunks_per_step(built, tmp_path):
    ps = DatasetStore(built[0])
    ps.manifest["params"]["action_norm"] = "per_step"
    assert ps.action_norm == "per_step" and set(ps.norm_arrays()) >= {"chunk_q01", "chunk_q99"}
    stats = NormStats.from_arrays(ps.norm_arrays())
    w = ps.episodes_of("train")[0].window(3)
    np.testing.assert_allclose(w.actions_norm, stats.normalize_chunk(w.chunk.actions), atol=1e-5)
    np.testing.assert_allclose(stats.denormalize_chunk(w.actions_norm), w.chunk.actions, atol=1e-5)
    # the state token stays per dimension
    np.testing.assert_allclose(stats.normalize_action(w.chunk.actions[:1]),
                               ps.stats.action.to_unit(w.chunk.actions[:1]), atol=1e-6)
    with pytest.raises(BuildConfigError, match="action_norm"):
        BuildParams(action_norm="per_frame").resolved(LAY)


def test_window_actions_norm_is_norm_stats_normalize_chunk_bit_for_bit(built):
    """Window.actions_norm comes from NormStats.normalize_chunk (one implementation): per dimension and per
    step, bit-identical to the manifest stats' own quantile formula (KeyStats.to_unit) it replaced."""
    for norm in ("per_dim", "per_step"):
        st = DatasetStore(built[0])
        st.manifest["params"]["action_norm"] = norm
        ks = st.stats.action if norm == "per_dim" else st.stats["action_step"]
        assert st.norm_stats.per_step == (norm == "per_step")
        ep = st.episodes_of("train")[0]
        for t in (0, 3, ep.n_frames - 1):  # a full chunk and the padded ones at the end
            w = ep.window(t)
            a = w.chunk.actions
            old = ks.to_unit(np.asarray(a).reshape(-1)).reshape(np.shape(a)) if norm == "per_step" else ks.to_unit(a)
            assert w.actions_norm.dtype == np.float32 and w.actions_norm.shape == a.shape
            np.testing.assert_array_equal(w.actions_norm, old)
            np.testing.assert_array_equal(w.actions_norm, NormStats.from_arrays(st.norm_arrays()).normalize_chunk(a))
    # the stats follow a change of action_norm (not a stale cache)
    st = DatasetStore(built[0])
    assert not st.norm_stats.per_step
    st.manifest["params"]["action_norm"] = "per_step"
    assert st.norm_stats.per_step


def test_split_is_by_episode_recorded_and_deterministic(built, store):
    sp = store.split
    ids = [e.id for e in store.episodes]
    assert sorted(sp["train"] + sp["val"]) == sorted(ids) and not set(sp["train"]) & set(sp["val"])
    assert len(sp["val"]) == 1 and sp["rule"] == "seeded" and sp["seed"] == 0
    for e in store.episodes:
        assert e.split == ("val" if e.id in sp["val"] else "train")
    assert set(store.window_index("val")[:, 0].tolist()) == {store.episode(i).index for i in sp["val"]}
    bags = [str(b) for b in built[1]]
    again = split_bags(bags, 0, 0.34)
    assert again["val_bags_resolved"] == sp["val_bags_resolved"]
    assert len({tuple(split_bags(bags, s, 0.34)["val_bags_resolved"]) for s in range(8)}) >= 2  # the seed decides
    explicit = split_bags(bags, 0, 0.0, ("b_wipe",))
    assert explicit["rule"] == "explicit" and explicit["val_bags_resolved"] == [str(built[1][1])]


def _copy_manifest(src: Path, dst: Path, edit) -> Path:
    dst.mkdir()
    doc = json.loads((src / "manifest.json").read_text())
    edit(doc)
    (dst / "manifest.json").write_text(json.dumps(doc))
    return dst


def test_manifest_refuses_wrong_schema_and_layout(built, tmp_path):
    out = built[0]
    bad = _copy_manifest(out, tmp_path / "v2", lambda d: d.update(schema_version=2))
    with pytest.raises(SchemaVersionError, match="version 2"):
        DatasetStore(bad)
    other = _copy_manifest(out, tmp_path / "lay", lambda d: d.update(layout_hash="0" * 64))
    with pytest.raises(LayoutMismatchError, match="layout"):
        DatasetStore(other)
    raw = json.loads(json.dumps(LAY.raw))
    raw["joints"]["left_arm"] = {"names": [f"la{i}" for i in range(7)]}
    with pytest.raises(LayoutMismatchError):
        DatasetStore(out, layout=layout_from_dict(raw))
    assert DatasetStore(out, layout=layout_from_dict(raw), check_layout=False).manifest["layout_hash"] == layout_hash(
        LAY
    )


def test_flow_targets_match_the_rendered_marker_displacement(store):
    """The recorder shifts markers by g * shear (g: Gaussian of the distance to the contact, sigma = 30 + 25 p)."""
    gy, gx = np.mgrid[0:24, 0:32]
    cx, cy = gx * 10 + 4.5, gy * 10 + 4.5  # grid-cell centres in native px (240x320 -> 24x32: 10 px cells)
    fingers = [(h, f) for h in LAY.hands for f in LAY.fingers]
    checked = 0
    for ep in store.episodes:
        with open_bag(ep.entry["bag"]["path"]) as b:
            cd = b.custom_data
        scen = Episode(draw_params(cd["task"], int(cd["seed"]), float(cd["duration_s"]), LAY), LAY)
        flow = ep.flow(slice(None))
        for ref in ep.entry["flow"]["reference"].values():
            assert ref["contact_free"] and ref["max_force_n"] == 0.0
        for k in range(ep.n_frames):
            st = scen.frame(k, LAY.rate_hz)
            for fi, key in enumerate(fingers):
                ct, F = st.contacts[key], flow[k, fi]
                if not ct.active:
                    assert np.hypot(F[0], F[1]).max() < 0.5, (ep.id, k, key)  # below the contact threshold
                    continue
                sig = 30 + 25 * ct.pressure
                g = np.exp(-((cx - ct.center_uv[0]) ** 2 + (cy - ct.center_uv[1]) ** 2) / (2 * sig**2))
                expect = g[None] * np.asarray(ct.shear_uv)[:, None, None]
                far = g < 0.01
                if far.any():
                    assert np.hypot(F[0][far], F[1][far]).max() < 0.5, (ep.id, k, key)
                near = g > 0.6
                got, want = F[:2, near].mean(axis=1), expect[:, near].mean(axis=1)
                if np.linalg.norm(want) > 1.0:
                    assert np.linalg.norm(got - want) < 0.6, (ep.id, k, key, got, want)
                    assert got @ want / (np.linalg.norm(got) * np.linalg.norm(want)) > 0.95
                    assert np.hypot(*got) > 0.5  # counts as contact downstream
                    checked += 1
    assert checked >= 50


def test_latent_cache_round_trip_and_stale_identity(built, tmp_path):
    import torch

    ds = tmp_path / "ds"
    shutil.copytree(built[0], ds, copy_function=os.link)  # hard links: the manifest is replaced, never written in place

    def encode(x: torch.Tensor) -> torch.Tensor:  # uint8 [B, 10, 48, 64] -> float32 [B, 10, 6, 8]
        return torch.nn.functional.avg_pool2d(x.float(), 8)

    entry = compute_latents(ds, "tac_pool", "sha256:abc", encode, source="tactile", batch_size=7, progress=False)
    assert entry["latent_shape"] == [10, 6, 8] and entry["dtype"] == "float32"
    cache = load_latents(ds, "tac_pool", "sha256:abc")
    store = DatasetStore(ds)
    ep = store.episode(2)
    z = cache.episode(ep.id)
    assert isinstance(z, np.memmap) and z.shape == (ep.n_frames, 10, 6, 8)
    want = encode(torch.from_numpy(ep.tactile(slice(None)))).numpy()
    np.testing.assert_allclose(z, want, rtol=1e-6)
    np.testing.assert_array_equal(cache.frame_index(ep.id)[:, 0], np.arange(ep.n_frames))
    assert store.manifest["latents"]["tac_pool"]["encoder_id"] == "sha256:abc"
    assert json.loads((built[0] / "manifest.json").read_text())["latents"] == {}  # the original is untouched
    with pytest.raises(
        StaleLatentCacheError, match="cache 'tac_pool' was computed by encoder 'sha256:abc', not 'sha256:def'"
    ):
        load_latents(ds, "tac_pool", "sha256:def")
    with pytest.raises(LatentCacheError, match="exists"):
        compute_latents(ds, "tac_pool", "sha256:def", encode, progress=False)
    # clips: the 9 future frames of every anchor, e.g. for a causal video VAE
    spec = store.window

    def clips(e):
        return np.stack([future_indices(int(t), spec, e.n_frames)[0] for t in e.anchors()])

    def encode_clip(x: torch.Tensor) -> torch.Tensor:  # uint8 [B, 9, H, W, 3] -> [B, 3]
        return x.float().mean(dim=(1, 2, 3))

    compute_latents(ds, "head_clip", "id-2", encode_clip, source="camera.head", clips=clips, progress=False)
    c2 = load_latents(ds, "head_clip", "id-2")
    fi = c2.frame_index(ep.id)
    assert fi.shape == (ep.n_frames - 54, 9)
    np.testing.assert_allclose(
        c2.episode(ep.id)[4], ep.camera("head", fi[4]).astype(np.float32).mean(axis=(0, 1, 2)), rtol=1e-5
    )
    # an episode whose content changed (rebuilt) makes every cache stale
    doc = json.loads((ds / "manifest.json").read_text())
    doc["episodes"][0]["content_id"] = "0" * 64
    (ds / "manifest.json").unlink()
    (ds / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(StaleLatentCacheError, match=doc["episodes"][0]["id"]):
        load_latents(ds, "tac_pool", "sha256:abc")


def test_cli_build_info_and_module_entry(built, tmp_path, capsys):
    bag = built[1][1]
    out = tmp_path / "cli_ds"
    rc = cli_main(
        ["build", str(bag), "-o", str(out), "--image-hw", "24x32", "--no-flow", "--cameras", "head", "--no-progress"]
    )
    assert rc == 0, capsys.readouterr().err
    assert "1 episodes" in capsys.readouterr().out
    s = DatasetStore(out)
    assert s.episode(0).names.count("camera.head") == 1 and "tactile_flow" not in s.episode(0).names
    assert s.manifest["params"]["cameras"] == ["head"] and s.split["val"] == []
    assert cli_main(["info", str(out)]) == 0 and "ep_00000" in capsys.readouterr().out
    assert cli_main(["build", str(bag), "-o", str(out), "--no-progress"]) == 2
    assert "already exists" in capsys.readouterr().err
    r = subprocess.run(
        [sys.executable, "-m", "dextacwam_ros.dataset", "--help"], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert r.returncode == 0 and "build" in r.stdout
    from dextacwam_ros import stack

    assert "dextacwam-dataset = dextacwam_ros.dataset.__main__:main" in stack.console_scripts()


def test_default_params_use_the_layout():
    p = BuildParams().resolved(LAY)
    assert p.image_hw == LAY.image_hw == (192, 256) and p.cameras == LAY.cameras
    assert p.window.chunk_len == LAY.chunk_len


def test_compressed_bare_mcap_and_sqlite3_inputs(tmp_path):
    """jpeg cameras + png fingertips, given as a bare .mcap file and as a bare .db3 file (rosbags-written)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from dextacwam_ros.recorder import make_episode_bag

    rec = make_episode_bag(tmp_path / "comp", duration_s=1.9, seed=4, camera_hw=(32, 48), compressed=True)
    mcap = rec.path / "comp_0.mcap"
    ts = ma.default_typestore()
    with open_bag(rec.path) as src:
        with Writer(tmp_path / "sq", version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
            conns = {t: w.add_connection(t, i.msgtype, typestore=ts) for t, i in src.topics().items()}
            for m in src.messages():
                w.write(conns[m.topic], m.log_time_ns, m.rawdata)
    db3 = next((tmp_path / "sq").glob("*.db3"))
    out = build_dataset([mcap, db3], tmp_path / "ds", BuildParams(image_hw=(24, 32), cameras=("head",)), progress=False)
    st = DatasetStore(out)
    a, b = st.episodes
    assert a.n_frames == b.n_frames == 57 and {a.entry["bag"]["path"], b.entry["bag"]["path"]} == {str(mcap), str(db3)}
    for name in ("state", "ee_target", "tactile", "camera.head", "tactile_flow"):
        np.testing.assert_array_equal(a[name], b[name])
    tac = _bag_messages(mcap, LAY.topic("tactile_compressed", hand="right", finger="thumb"))
    cam = _bag_messages(mcap, LAY.topic("camera_compressed", view="head"))
    s = int(a["stamp_ns"][40])
    np.testing.assert_array_equal(
        a.tactile(40)[LAY.finger_index("right", "thumb")],
        preprocess.tactile_to_model(ma.compressed_to_gray(tac[s]), (24, 32)),
    )
    np.testing.assert_array_equal(
        a.camera("head", 40), preprocess.to_model_image(ma.compressed_to_rgb(cam[s]), (24, 32))
    )
    assert (
        a.entry["topics"][LAY.topic("camera_compressed", view="head")]["msgtype"] == "sensor_msgs/msg/CompressedImage"
    )


def test_an_almost_constant_dimension_with_rare_jumps_is_reported_by_name():
    """A wrist angle at its branch cut flips by 2 pi in a few samples: its q01..q99 spread is floored, and the flips
    normalise to |x| ~ 1e4. The stats list it (extreme_dims) and the builder's report names it by the layout."""
    from dextacwam_ros.dataset.build import extreme_report
    from dextacwam_ros.dataset.stats import EXTREME_Z, DatasetStats, KeyStats, RunningStats

    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, LAY.state.width))
    x[:, 6] = np.pi  # left_arm_joints[6]: constant ...
    x[::500, 6] = -np.pi  # ... but for 4 flips (0.2 %: inside q01..q99's tails)
    rs = RunningStats(LAY.state.width)
    for part in np.array_split(x, 7):
        rs.update(part)
    st = rs.result(std_floor=1e-3, spread_floor=1e-3)
    assert [d for d, _ in st.extreme_dims] == [6]  # the Gaussian dimensions reach |x| ~ 1.6, not EXTREME_Z
    z = st.extreme_dims[0][1]
    assert z > EXTREME_Z and abs(st.to_unit(x[1])[6] - st.to_unit(x[500])[6]) > 1000
    assert KeyStats.from_json(json.loads(json.dumps(st.to_json()))).extreme_dims == st.extreme_dims
    (line,) = extreme_report(DatasetStats({"state": st}), LAY)
    assert "stats state: 1 dimension" in line and "left_arm_joints[6]" in line
    assert extreme_report(DatasetStats({"state": KeyStats.from_json({**st.to_json(), "extreme_dims": []})}), LAY) == []
