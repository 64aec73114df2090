"""The paper's stages on real (tiny) recorder bags: the recipe end to end on the micro config, and learning.

The learning test draws fresh noise and sigma every step and checks the held-out action loss (validation
windows, fixed evaluation noise) falls below the untrained model's by a stated margin; no fixed batch is
memorised.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from dextacwam_ros.dataset import DatasetStore
from dextacwam_ros.model import build_model, load_checkpoint, load_model_config
from dextacwam_ros.train import stages as st
from dextacwam_ros.train.engine import StageSpec, run_stage
from dextacwam_ros.train.errors import TrainConfigError
from dextacwam_ros.train.metrics import read_metrics
from dextacwam_ros.train.optim import OptimConfig
from dextacwam_ros.train.recipe import STAGE1_SKIPPED, generate_episodes, run_recipe

RECIPE = {
    "model": "micro",
    "seed": 5,
    "threads": 2,
    "episodes": {"count": 3, "duration_s": 3.0, "seed0": 7001, "task": "handover", "camera_hw": [48, 64]},
    "dataset": {"cameras": ["head"], "val_fraction": 0.34, "anchor_stride": 6},
    "stage0": {"steps": 3, "batch_size": 4, "lr": 1.0e-3, "weight_decay": 1.0e-4},
    "stage1": {"steps": 2, "batch_size": 2, "lr": 3.0e-4, "weight_decay": 1.0e-4, "grad_clip": None},
    "stage2": {"steps": 3, "batch_size": 2, "lr": 3.0e-4, "weight_decay": 1.0e-5},
    "stage3": {"steps": 3, "batch_size": 2, "lr": 3.0e-4, "weight_decay": 1.0e-5},
}


@pytest.fixture(scope="module")
def recipe_run(tmp_path_factory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("recipe")
    path = root / "recipe.yaml"
    path.write_text(yaml.safe_dump(RECIPE))
    report = run_recipe(path, root / "run", root / "model.safetensors", workers=2)
    return root, report


def test_recipe_runs_every_stage_and_writes_a_loadable_checkpoint(recipe_run) -> None:
    root, report = recipe_run
    for step in ("episodes", "dataset", "stage0", "stage1", "latent_cache_train", "stage2", "stage3"):
        assert step in report["steps"], step
    for k in (0, 1, 2, 3):
        assert (root / "run" / f"stage{k}" / "latest.json").is_file()
    assert np.isfinite(report["stage0_val_psnr_db"])
    assert all(np.isfinite(v) for v in report["val_losses"].values())
    deployed = load_model_config("micro").replace(compressor={"flow_pre_head": False})
    model, stats, info = load_checkpoint(root / "model.safetensors", config=deployed)
    assert stats is not None and info.has_norm_stats
    # The shipped file keeps the trained weights of the last stage, without the stage-1-only pre-fusion flow head
    # (as the authors' stage-2/3 checkpoints): the world model and action expert bf16-rounded, the frozen
    # encoders whose latents the stages cached exact.
    assert model.compressor.aux_flow_pre is None and not model.cfg.compressor.flow_pre_head
    last = load_checkpoint(sorted((root / "run" / "stage3").glob("step_*"))[-1] / "model.safetensors")[0]
    for k, v in last.state_dict().items():
        if v.is_floating_point() and not k.startswith("compressor.aux_flow_pre."):
            frozen = k.startswith(("vae.", "gray_to_rgb.", "compressor."))
            torch.testing.assert_close(model.state_dict()[k], v if frozen else v.to(torch.bfloat16).float(), rtol=0, atol=0)


def test_stages_train_only_their_parts(recipe_run) -> None:
    root, _ = recipe_run
    ck = {k: load_checkpoint(sorted((root / "run" / f"stage{k}").glob("step_*"))[-1] / "model.safetensors")[0]
          for k in (0, 1, 2, 3)}
    seeded = build_model(load_model_config("micro"), seed=RECIPE["seed"])

    def same(a, b, prefix: str) -> bool:
        sa, sb = a.state_dict(), b.state_dict()
        return all(torch.equal(sa[k], sb[k]) for k in sa if k.startswith(prefix) and sa[k].is_floating_point())

    assert not same(ck[0], seeded, "vae.encoder.") and same(ck[0], seeded, "compressor.")
    assert same(ck[1], ck[0], "vae.encoder.") and not same(ck[1], ck[0], "compressor.")
    assert same(ck[2], ck[1], "compressor.") and same(ck[2], ck[1], "action_expert.")
    assert not same(ck[2], ck[1], "world_model.")
    assert same(ck[3], ck[2], "compressor.") and not same(ck[3], ck[2], "action_expert.")


def test_stage3_learns_beyond_the_untrained_model(recipe_run) -> None:
    """Held-out action loss after 40 steps (fresh noise and sigma each step) < 0.8 x the untrained model's (0.55 here)."""
    root, _ = recipe_run
    run = root / "run"
    model = load_checkpoint(sorted((run / "stage2").glob("step_*"))[-1] / "model.safetensors")[0]
    train, val = st.LatentWindows(run / "latents" / "train.safetensors"), st.LatentWindows(run / "latents" / "val.safetensors")

    def held_out() -> float:
        g, rng = torch.Generator().manual_seed(123), np.random.default_rng(123)
        with torch.no_grad():
            return float(np.mean([float(st.stage3_loss(model, val.batch(rng, 4, "clean_deploy"), g)["total"])
                                  for _ in range(6)]))

    model.eval()
    before = held_out()
    spec = StageSpec(stage=3, trainable=["world_model", "action_expert"],
                     optim=OptimConfig(lr=1e-3, weight_decay=1e-5, warmup_steps=10, grad_clip=1.0),
                     loss_fn=st.stage3_loss, total_steps=40, checkpoint_every=40, log_every=20, seed=9)
    run_stage(spec, model, st.batches(lambda g: train.batch(g, 4, "clean_deploy"), 11), root / "learn",
              progress_bar=False, resume=False)
    model.eval()
    after = held_out()
    assert np.isfinite(after) and after < 0.8 * before, (before, after)


def test_stage_batches_have_the_layout_shapes(recipe_run) -> None:
    root, _ = recipe_run
    store = DatasetStore(root / "run" / "dataset")
    cfg = load_model_config("micro")
    rng = np.random.default_rng(0)
    b = st.TactileClipSampler(store, 2).sample(rng)
    t = b["gray"].shape[2]
    assert b["gray"].shape == (2, 5, t, *cfg.image_hw) and b["flow"].shape == (2, 5, t, 24, 32, 3)
    assert b["pose"].shape == (2, t, cfg.hand_pose_dim) and torch.isfinite(b["flow"]).all()
    w = st.LatentWindows(root / "run" / "latents" / "train.safetensors").batch(rng, 3, "clean_true")
    h, ww = cfg.latent_hw
    assert w["clean"].shape == (3, cfg.num_views, cfg.latent_channels, cfg.t_lat, h, ww)
    assert w["actions"].shape == (3, cfg.action_chunk, cfg.action_dim) and w["state_token"].shape == (3, cfg.action_dim)
    assert torch.isfinite(w["clean"]).all() and torch.isfinite(w["actions"]).all()


@pytest.fixture(scope="module")
def vision_only_run(recipe_run, tmp_path_factory) -> tuple[Path, dict]:
    """The same recipe with tactile_mode none, on the visuo-tactile run's bags and dataset (as the ablation runs it)."""
    root, _ = recipe_run
    vo = tmp_path_factory.mktemp("vision_only")
    cfg_path = vo / "model_micro_vision_only.yaml"
    cfg_path.write_text(yaml.safe_dump(load_model_config("micro").replace(tactile_mode="none").to_dict()))
    (vo / "run").mkdir()
    for d in ("bags", "dataset"):
        (vo / "run" / d).symlink_to((root / "run" / d).resolve(), target_is_directory=True)
    path = vo / "recipe.yaml"
    path.write_text(yaml.safe_dump({**RECIPE, "model": str(cfg_path)}))
    return vo, run_recipe(path, vo / "run", vo / "model.safetensors", workers=1)


def test_vision_only_recipe_skips_stage1_and_trains_stages_2_and_3(recipe_run, vision_only_run) -> None:
    vo, report = vision_only_run
    run = vo / "run"
    assert report["steps"]["stage1"] == {"skipped": True, "reason": STAGE1_SKIPPED}
    assert not (run / "stage1").exists()
    for k in (0, 2, 3):
        assert (run / f"stage{k}" / "latest.json").is_file()
        rows = read_metrics(run / f"stage{k}" / "metrics.jsonl")
        assert rows and all(np.isfinite(r["losses"]["total"]) for r in rows)
    assert all(np.isfinite(v) for v in report["val_losses"].values()) and np.isfinite(report["total_wall_s"])
    cfg = load_model_config(RECIPE["model"]).replace(tactile_mode="none")
    w = st.LatentWindows(run / "latents" / "train.safetensors").batch(np.random.default_rng(0), 2, "clean_deploy")
    assert w["clean"].shape == (2, 1, cfg.latent_channels, cfg.t_lat, *cfg.latent_hw)  # the camera view alone
    model, stats, _ = load_checkpoint(vo / "model.safetensors")  # the shipped file, reloaded
    assert model.cfg.tactile_mode == "none" and model.compressor is None and model.gray_to_rgb is None
    assert stats is not None and not any(k.startswith(("compressor.", "gray_to_rgb.")) for k in model.state_dict())
    # stage 0 saw the same frames with the same seeds: the cameras are encoded by the visuo-tactile run's VAE
    root, _ = recipe_run
    full = load_checkpoint(root / "model.safetensors")[0].state_dict()
    vae = {k: v for k, v in model.state_dict().items() if k.startswith("vae.")}
    assert vae and all(torch.equal(v, full[k]) for k, v in vae.items())


def test_uncompressed_recipe_trains_on_per_fingertip_views(recipe_run, tmp_path) -> None:
    """tactile_mode uncompressed: the windows hold one tactile view per fingertip (no compression), stages 2 and
    3 train on them and the shipped file reloads as an uncompressed model."""
    root, _ = recipe_run
    cfg = load_model_config("micro").replace(tactile_mode="uncompressed")
    cfg_path = tmp_path / "model_micro_uncompressed.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg.to_dict()))
    (tmp_path / "run").mkdir()
    for d in ("bags", "dataset"):
        (tmp_path / "run" / d).symlink_to((root / "run" / d).resolve(), target_is_directory=True)
    path = tmp_path / "recipe.yaml"
    path.write_text(yaml.safe_dump({**RECIPE, "model": str(cfg_path)}))
    report = run_recipe(path, tmp_path / "run", tmp_path / "model.safetensors", workers=1)
    for k in (2, 3):
        rows = read_metrics(tmp_path / "run" / f"stage{k}" / "metrics.jsonl")
        assert rows and all(np.isfinite(r["losses"]["total"]) for r in rows)
    assert all(np.isfinite(v) for v in report["val_losses"].values())
    w = st.LatentWindows(tmp_path / "run" / "latents" / "train.safetensors").batch(np.random.default_rng(0), 2, "clean_true")
    assert cfg.num_tactile_views == 10
    assert w["clean"].shape == (2, cfg.num_visual_views + 10, cfg.latent_channels, cfg.t_lat, *cfg.latent_hw)
    model, _, _ = load_checkpoint(tmp_path / "model.safetensors")
    assert model.cfg.tactile_mode == "uncompressed"


def test_episode_seeds_must_not_reuse_the_demo_seed(tmp_path) -> None:
    with pytest.raises(TrainConfigError, match="seed0 must be > 0"):
        generate_episodes(tmp_path, {"count": 1, "duration_s": 2.0, "seed0": 0}, workers=1)


def test_sim_episodes_train_through_the_recipe_and_failed_ones_stay_out(tmp_path) -> None:
    """episodes.source sim: the MuJoCo expert's bags (dextacwam-sim-record's format) go through the unchanged
    dataset builder and stages; an episode the expert did not finish is kept in failed/, not trained on."""
    pytest.importorskip("mujoco")
    cut = generate_episodes(tmp_path / "cut", {"source": "sim", "task": "push_hidden", "count": 1, "duration_s": 1.0,
                                               "seed0": 11, "camera_hw": [48, 64]}, workers=1)
    assert cut == [] and (tmp_path / "cut" / "failed" / "ep_00011" / "metadata.yaml").is_file()  # 1 s: not done
    with pytest.raises(TrainConfigError, match="source sim"):
        generate_episodes(tmp_path / "x", {"source": "sim", "task": "wipe", "count": 1, "duration_s": 1.0, "seed0": 1},
                          workers=1)
    recipe = {**RECIPE, "episodes": {"source": "sim", "task": "push_hidden", "count": 2, "duration_s": 8.0,
                                     "seed0": 11, "camera_hw": [48, 64]},
              # episodes of ~170 frames: few anchors, or the latent cache takes minutes
              "dataset": {**RECIPE["dataset"], "val_fraction": 0.5, "anchor_stride": 60}}
    path = tmp_path / "recipe.yaml"
    path.write_text(yaml.safe_dump(recipe))
    report = run_recipe(path, tmp_path / "run", tmp_path / "model.safetensors", workers=2)
    bags = sorted(p.name for p in (tmp_path / "run" / "bags").glob("ep_*"))
    assert bags == ["ep_00011", "ep_00012"] and not (tmp_path / "run" / "bags" / "failed").exists()
    assert {"stage0", "stage1", "stage2", "stage3"} <= set(report["steps"]), report["steps"]
    model, stats, info = load_checkpoint(tmp_path / "model.safetensors")
    assert info.n_tensors > 0 and model.cfg.has_tactile and stats is not None


def test_stage3_target_clip_bounds_only_the_action_targets() -> None:
    from dextacwam_ros.train.recipe import _stage

    batch = {"actions": torch.tensor([[[-2700.0, 0.3, 1.4, 9.0]]]), "state_token": torch.tensor([[50.0]])}
    out = st.clip_targets(batch, 1.5)
    assert torch.equal(out["actions"], torch.tensor([[[-1.5, 0.3, 1.4, 1.5]]]))
    assert out["state_token"] is batch["state_token"] and batch["actions"][0, 0, 0] == -2700.0  # the cache is untouched
    assert st.clip_targets(batch, None) is batch
    assert _stage({"steps": 1, "batch_size": 1, "lr": 1e-3, "weight_decay": 0.0, "target_clip": 1.5}, "stage3").target_clip == 1.5
    for where, clip in (("stage2", 1.5), ("stage3", 0.0), ("stage3", -1.0)):
        with pytest.raises(TrainConfigError, match="target_clip"):
            _stage({"steps": 1, "batch_size": 1, "lr": 1e-3, "weight_decay": 0.0, "target_clip": clip}, where)
