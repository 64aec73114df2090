"""dextacwam-eval end to end on the micro config and a tiny dataset from two 2.5 s recorder bags; refusals."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dextacwam_ros.core.preprocess import state_token_row
from dextacwam_ros.dataset import BuildParams, DatasetStore, build_dataset
from dextacwam_ros.eval import metrics as M
from dextacwam_ros.eval.cli import EvalRefused, check_held_out, compatibility_problems, main, window_anchors
from dextacwam_ros.eval.rollout import (
    hand_pose_input,
    hand_pose_scale,
    model_cameras,
    observation_from_window,
    window_latents,
)
from dextacwam_ros.model import (
    ChunkPredictor,
    NormStats,
    build_model,
    load_checkpoint,
    load_model_config,
    save_checkpoint,
)
from dextacwam_ros.recorder.episode import make_episode_bag

pytestmark = pytest.mark.timeout(240)
DURATION_S = 2.5  # 75 frames: anchor 0 fits the 55-frame horizon, anchor 54 does not


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("eval")
    bags = []
    for name, seed in (("train_a", 1), ("val_b", 2)):
        make_episode_bag(base / name, task="handover", duration_s=DURATION_S, seed=seed, camera_hw=(96, 128))
        bags.append(base / name)
    ds = build_dataset(bags, base / "ds", BuildParams(cameras=("head",), val_bags=("val_b",)), progress=False)
    store = DatasetStore(ds)
    ck = base / "ck.safetensors"
    save_checkpoint(
        ck, build_model(load_model_config("micro"), seed=3), NormStats.from_arrays(store.stats.norm_arrays())
    )
    return base, ds, ck


def _strict_json(path: Path) -> dict:
    def bad(token: str) -> None:
        raise AssertionError(f"non-standard JSON token {token}")

    return json.loads(path.read_text(), parse_constant=bad)


def test_end_to_end_report(setup, capsys):
    base, ds, ck = setup
    out = base / "out"
    argv = ["--checkpoint", str(ck), "--dataset", str(ds), "--out", str(out), "--num-steps", "2", "--threads", "1"]
    assert main([*argv, "--world-model", "--tactile"]) == 0
    assert "1 window(s) of 1 episode(s) evaluated, 1 skipped" in capsys.readouterr().out
    rep = _strict_json(out / "report.json")
    meta = rep["meta"]
    assert meta["split"] == "val" and meta["episodes"] == ["ep_00001"]
    assert meta["windows_evaluated"] == 1 and meta["windows_skipped_short"] == 1
    assert meta["windows"]["ep_00001"] == {"evaluated": [0], "skipped_short": [54]}
    assert meta["cameras"] == ["head"] and meta["num_steps"] == 2 and meta["norm_stats_source"] == "checkpoint"
    assert meta["definitions"]["contact_threshold_px"] == 0.5
    assert meta["wm_memory"] == "deploy" and meta["stride"] == 54
    assert set(rep["actions"]) == {"model", "untrained", "hold_last", "mid_range"}
    for name, s in rep["actions"].items():
        assert s["n_chunks"] == 1
        assert list(s["by_horizon"]) == ["[0,1)", "[1,9)", "[9,25)", "[25,54)"], name
        assert len(s["per_step"]["mse"]) == 54
        for k in ("mse", "pos_err_mm/left", "rot_err_deg/right", "hand_mae_rad"):
            assert s["overall"][k] is not None and s["overall"][k] >= 0, (name, k)
    # the reported model numbers are the metrics of the predictor's chunk on that window
    model, stats, _ = load_checkpoint(ck)
    store = DatasetStore(ds)
    ep = store.episode("ep_00001")
    w = ep.window(0)
    obs = observation_from_window(model, ep, 0, norm_stats=stats, window=w)
    a = ChunkPredictor(model, num_steps=2).predict(obs).actions.astype(np.float64)
    e = M.action_step_errors(
        stats.denormalize_action(a), w.chunk.actions, a, stats.normalize_action(w.chunk.actions), store.layout
    )
    assert rep["actions"]["model"]["overall"]["mse"] == pytest.approx(float(e["mse"].mean()), rel=1e-6)
    hold = M.hold_last_chunk(w.chunk.state, store.layout)
    assert rep["actions"]["hold_last"]["per_step"]["mse"][0] == pytest.approx(
        float(
            M.action_step_errors(
                hold,
                w.chunk.actions,
                stats.normalize_action(hold),
                stats.normalize_action(w.chunk.actions),
                store.layout,
            )["mse"][0]
        )
    )
    # world model and tactile sections
    wm = rep["world_model"]
    for g in ("camera", "tactile"):
        assert wm["latent"][g]["n_windows"] == 1 and wm["latent"][g]["copy_last_nmse"] is not None
    assert set(wm["contact_flow_space"]) == {"model", "copy_last", "true_latent_decode"}
    assert len(wm["contact_flow_space"]["model"]["recall_per_finger"]) == 10
    assert set(wm["video"]["psnr"]["per_view"]["model"]) == {"head"}
    assert 0 < wm["video"]["psnr"]["per_view"]["copy_last"]["head"] <= 99
    assert wm["video"]["psnr"]["paired_model_minus_copy_last"]["n_episodes"] == 1
    assert set(rep["tactile_encoder"]) == {"@1", "@9", "clip_frames"}
    # figures and summary
    for name in (
        "action_mse_vs_horizon.png",
        "ee_pos_err_vs_horizon.png",
        "ee_rot_err_vs_horizon.png",
        "hand_mae_vs_horizon.png",
    ):
        img = cv2.imread(str(out / name))
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 100, name
        assert name in rep["figures"]
    md = (out / "summary.md").read_text()
    assert "| hold_last |" in md and "[25,54)" in md and "World-model rollout" in md and "Tactile encoder" in md


def test_observation_from_window_is_the_deployment_input(setup):
    _, ds, ck = setup
    model, stats, _ = load_checkpoint(ck)
    cfg = model.cfg
    ep = DatasetStore(ds).episode("ep_00001")
    w = ep.window(0)
    obs = observation_from_window(model, ep, 0, norm_stats=stats, window=w)
    h, wd = cfg.latent_hw
    assert tuple(obs.visual.shape) == (1, cfg.latent_channels, cfg.memory_frames, h, wd)
    assert tuple(obs.tactile.shape) == (2, cfg.latent_channels, cfg.t_lat, h, wd)
    want = stats.normalize_action(state_token_row(ep.state(0), ep.store.layout))
    assert np.array_equal(obs.state.numpy(), want)
    obs.validated(cfg)
    lat = window_latents(model, ep, w, model_cameras(model, ep), with_future=True)
    assert torch.equal(lat.tactile_obs, obs.tactile)
    # the observation's tactile future comes from the current frame, not from the recorded future
    fingers_now = model.encode_tactile_future(torch.from_numpy(ep.tactile(0)[:5]))
    mem = model.encode_tactile_frames(torch.from_numpy(ep.tactile(w.memory)[:, :5]))[:, :, :, 0].permute(1, 2, 0, 3, 4)
    pose = hand_pose_input(w.hand_pose[0], hand_pose_scale())
    torch.testing.assert_close(obs.tactile[0], model.compress(0, torch.cat([mem, fingers_now], dim=2), pose))
    assert lat.visual_future is not None and lat.visual_future.shape[2] == cfg.t_future


def test_window_anchors_skip_short(setup):
    _, ds, _ = setup
    ep = DatasetStore(ds).episode("ep_00001")
    assert ep.n_frames == 75 and ep.store.window.min_frames == 55
    assert window_anchors(ep, 54) == ([0], [54])
    assert window_anchors(ep, 10) == ([0, 10, 20], [30, 40, 50, 60, 70])


def _edited_copy(src: Path, dst: Path, edit) -> Path:
    doc = json.loads((src / "manifest.json").read_text())
    edit(doc)
    dst.mkdir(parents=True, exist_ok=True)
    (dst / "manifest.json").write_text(json.dumps(doc))
    return dst


def test_refuses_training_split(setup, tmp_path, capsys):
    _, ds, ck = setup
    for split in ("train", "all"):
        assert main(["--checkpoint", str(ck), "--dataset", str(ds), "--split", split, "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert f"--split {split}: evaluating on training episodes is refused" in err


def test_refuses_mismatched_checkpoint_naming_the_mismatch(setup, tmp_path, capsys):
    _, ds, ck = setup
    cfg = load_model_config("micro")

    def edit(doc):
        doc["window"]["memory_frames"] = 3
        doc["params"]["image_hw"] = [96, 128]
        doc["layout"]["joints"]["left_hand"] = {"prefix": "lh_", "count": 22}

    bad = _edited_copy(ds, tmp_path / "bad", edit)
    problems = compatibility_problems(cfg, DatasetStore(bad, check_layout=False))
    text = "; ".join(problems)
    assert "window memory_frames: checkpoint 4 != dataset 3" in text
    assert "image_hw: checkpoint [192, 256] != dataset [96, 128]" in text
    assert "layout joints: groups ['left_hand'] differ" in text
    assert main(["--checkpoint", str(ck), "--dataset", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "does not match dataset" in capsys.readouterr().err
    assert compatibility_problems(cfg, DatasetStore(ds)) == []


def test_refuses_validation_bags_that_are_training_bags(setup, tmp_path):
    _, ds, _ = setup
    store = DatasetStore(ds)
    train_sha = store.episode("ep_00000").entry["bag"]["sha256"]

    def same_bag(doc):
        doc["episodes"][1]["bag"]["sha256"] = train_sha

    with pytest.raises(EvalRefused, match="also the bag of training episode ep_00000"):
        check_held_out(DatasetStore(_edited_copy(ds, tmp_path / "dup", same_bag)), "val")

    def val_is_train_elsewhere(doc):
        doc["split"]["train"] = [e["id"] for e in doc["episodes"]]
        doc["split"]["val"] = []

    other = _edited_copy(ds, tmp_path / "other", val_is_train_elsewhere)
    with pytest.raises(EvalRefused, match="training episode of --train-dataset"):
        check_held_out(store, "val", train_dataset=other)
    with pytest.raises(EvalRefused, match="validation split is empty"):
        check_held_out(DatasetStore(other), "val")
    assert [e.id for e in check_held_out(store, "val", train_dataset=ds)] == ["ep_00001"]


def test_untrained_baseline_differs_from_checkpoint_only_in_trained_parts(setup):
    from dextacwam_ros.eval.cli import _untrained_like

    _, _, ck = setup
    model, _, _ = load_checkpoint(ck)
    u = _untrained_like(model, seed=0)
    sd_m, sd_u = model.state_dict(), u.state_dict()
    assert all(torch.equal(sd_m[k], sd_u[k]) for k in sd_m if k.startswith("vae."))
    assert any(not torch.equal(sd_m[k], sd_u[k]) for k in sd_m if k.startswith("world_model."))
    with torch.no_grad():
        assert math.isfinite(float(sum(p.sum() for p in u.parameters())))


def test_vision_only_checkpoint_is_evaluated_and_its_tactile_metrics_are_not_applicable(setup, tmp_path):
    base, ds, _ = setup
    cfg = load_model_config("micro").replace(tactile_mode="none")
    ck = tmp_path / "vision_only.safetensors"
    save_checkpoint(ck, build_model(cfg, seed=3), NormStats.from_arrays(DatasetStore(ds).stats.norm_arrays()))
    out = tmp_path / "out"
    argv = ["--checkpoint", str(ck), "--dataset", str(ds), "--out", str(out), "--num-steps", "2", "--threads", "1",
            "--world-model", "--tactile", "--no-figures"]
    assert main(argv) == 0
    rep = _strict_json(out / "report.json")
    na = rep["meta"]["not_applicable"]
    assert set(na) == {"tactile_encoder", "world_model.latent.tactile", "world_model.contact_flow_space"}
    assert all("no tactile views (tactile_mode 'none')" in why for why in na.values())
    assert "tactile_encoder" not in rep and set(rep["world_model"]["latent"]) == {"camera"}
    assert "contact_flow_space" not in rep["world_model"]
    assert set(rep["actions"]) == {"model", "untrained", "hold_last", "mid_range"}
    assert all(math.isfinite(s["overall"]["mse"]) for s in rep["actions"].values())
    assert "not applicable: the model has no tactile views" in (out / "summary.md").read_text()
    # the evaluation observation is the deployment input: cameras only, an empty tactile segment
    model = load_checkpoint(ck)[0]
    ep = DatasetStore(ds).episode("ep_00001")
    lat = window_latents(model, ep, ep.window(0), ["head"], with_future=True)
    assert lat.tactile_obs.shape[0] == 0 and lat.clean(true_future=True).shape[0] == 1
