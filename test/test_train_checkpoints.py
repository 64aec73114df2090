"""Training checkpoints: atomic writes survive a crash, resume refuses foreign checkpoints, RNG and names."""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from dextacwam_ros.model import build_model, load_checkpoint, load_model_config
from dextacwam_ros.train import (
    CheckpointWriteError,
    DistInfo,
    ResumeMismatchError,
    build_optimizer,
    build_scheduler,
    latest_checkpoint,
    list_checkpoints,
    resume,
    save_training_checkpoint,
    select_trainable,
)
from dextacwam_ros.train import checkpoints as ckpt
from dextacwam_ros.train.optim import OptimConfig

SINGLE = DistInfo()
OPTIM = OptimConfig(lr=1e-3, total_steps=10, warmup_steps=5)


class _Killed(BaseException):
    """Stands in for SIGKILL: not an Exception, so no handler tidies up after it."""


def _state(cfg: Any, trainable: list[str], seed: int = 0, optim: OptimConfig = OPTIM) -> dict[str, Any]:
    """Model + AdamW (after one step with random gradients) + scheduler + noise generator."""
    model = build_model(cfg, seed=seed)
    select_trainable(model, trainable)
    opt = build_optimizer(model, optim)
    sched = build_scheduler(opt, optim)
    g = torch.Generator().manual_seed(seed)
    for p in model.parameters():
        if p.requires_grad:
            p.grad = torch.randn(p.shape, generator=g)
    opt.step()
    sched.step()
    return {"model": model, "optimizer": opt, "scheduler": sched, "generator": torch.Generator().manual_seed(7)}


def _save(run_dir: Path, st: dict[str, Any], step: int, cfg: Any, keep_last: int | None = None) -> Path:
    progress = ckpt.new_progress(3, step, step * 2, cfg, 1, optim=OPTIM.to_dict())
    return save_training_checkpoint(
        run_dir, progress, st["model"], st["optimizer"], st["scheduler"], st["generator"], SINGLE, keep_last=keep_last
    )


def _resume(run_dir: Path, st: dict[str, Any]) -> Any:
    return resume(run_dir, 3, st["model"], st["optimizer"], st["scheduler"], st["generator"], SINGLE)


@pytest.fixture(scope="module")
def cfg() -> Any:
    return load_model_config("micro")


@pytest.fixture()
def saved(tmp_path: Path, cfg: Any) -> dict[str, Any]:
    st = _state(cfg, ["action_expert"])
    path = _save(tmp_path, st, 1, cfg)
    return {"run_dir": tmp_path, "path": path, **st}


def _pointer(run_dir: Path) -> dict[str, Any]:
    return json.loads((run_dir / "stage3" / "latest.json").read_text())


def test_crash_during_a_checkpoint_write_leaves_the_previous_one_loadable(
    saved: dict[str, Any], cfg: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    run_dir = saved["run_dir"]

    def half_written(*a: Any, **k: Any) -> None:  # model + optimizer are on disk by now
        raise OSError("disk full")

    monkeypatch.setattr(ckpt, "_write_rng", half_written)
    with pytest.raises(CheckpointWriteError, match="disk full"):
        _save(run_dir, saved, 2, cfg)
    assert _pointer(run_dir)["dir"] == "step_00000001"
    assert not (run_dir / "stage3" / "step_00000002").exists()
    assert not list((run_dir / "stage3").glob(ckpt.TMP_PREFIX + "*"))  # an exception tidies its temp dir

    # A hard kill mid-write leaves a half-written temp dir behind; nothing may read it.
    monkeypatch.setattr(ckpt, "_write_rng", lambda *a, **k: (_ for _ in ()).throw(_Killed()))
    with pytest.raises(_Killed):
        _save(run_dir, saved, 2, cfg)
    tmp = list((run_dir / "stage3").glob(ckpt.TMP_PREFIX + "*"))
    assert len(tmp) == 1 and (tmp[0] / "model.safetensors").is_file()
    assert _pointer(run_dir)["dir"] == "step_00000001"
    assert latest_checkpoint(run_dir, 3) == saved["path"]
    assert [p.name for p in list_checkpoints(run_dir, 3)] == ["step_00000001"]

    model, _, _ = load_checkpoint(saved["path"] / "model.safetensors", config=cfg)  # what the nodes do
    assert all(torch.equal(v, saved["model"].state_dict()[k]) for k, v in model.state_dict().items())
    fresh = _state(cfg, ["action_expert"], seed=3)
    assert _resume(run_dir, fresh).step == 1

    monkeypatch.undo()  # the next successful write replaces the pointer and clears the stale temp dir
    _save(run_dir, fresh, 2, cfg)
    assert _pointer(run_dir)["dir"] == "step_00000002"
    assert not list((run_dir / "stage3").glob(ckpt.TMP_PREFIX + "*"))


def test_resume_restores_weights_optimizer_scheduler_and_every_rng(saved: dict[str, Any], cfg: Any) -> None:
    g = saved["generator"]
    expect = (torch.rand(3), np.random.rand(3), random.random(), torch.rand(3, generator=g))
    # The values above are what follows the saved states; draw them again after scrambling and resuming.
    torch.manual_seed(99)
    np.random.seed(99)
    random.seed(99)
    fresh = _state(cfg, ["action_expert"], seed=5)
    progress = _resume(saved["run_dir"], fresh)
    assert (progress.stage, progress.step, progress.samples_seen, progress.data_position) == (3, 1, 2, 1)
    got = (torch.rand(3), np.random.rand(3), random.random(), torch.rand(3, generator=fresh["generator"]))
    assert torch.equal(expect[0], got[0]) and np.array_equal(expect[1], got[1]) and expect[2] == got[2]
    assert torch.equal(expect[3], got[3])
    want_sd, got_sd = saved["model"].state_dict(), fresh["model"].state_dict()
    assert all(torch.equal(want_sd[k], got_sd[k]) for k in want_sd)
    a, b = saved["optimizer"].state_dict(), fresh["optimizer"].state_dict()
    assert a["param_groups"] == b["param_groups"]
    for i, s in a["state"].items():
        assert all(torch.equal(v, b["state"][i][k]) for k, v in s.items())
    assert saved["scheduler"].state_dict() == fresh["scheduler"].state_dict()


def test_optimizer_state_is_keyed_by_parameter_name_and_nothing_is_pickled(saved: dict[str, Any]) -> None:
    from safetensors import safe_open

    state_dir = saved["path"] / "training_state"
    names = {n for n, p in saved["model"].named_parameters() if p.requires_grad}
    with safe_open(str(state_dir / "optimizer.safetensors"), framework="pt") as fh:
        keys = list(fh.keys())
    assert {k.split("/")[1] for k in keys} == names
    assert {k.rsplit("/", 1)[1] for k in keys} == {"exp_avg", "exp_avg_sq", "step"}
    files = [p for p in saved["path"].rglob("*") if p.is_file()]
    assert {p.suffix for p in files} == {".safetensors", ".json"}
    for p in files:
        head = p.read_bytes()[:4]
        assert head[:1] != b"\x80" and head != b"PK\x03\x04", p  # no pickle, no torch.save zip


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ("dit.num_layers", "dit.num_layers"),
        ("layout file edited", "layout.rate_hz"),
        ("world size", "world_size"),
        ("trainable set", "trainable_parameters"),
        ("learning rate", "optim.lr"),
    ],
)
def test_resume_refuses_a_foreign_checkpoint_naming_the_field(
    saved: dict[str, Any], cfg: Any, change: str, field: str
) -> None:
    run_dir = saved["run_dir"]
    other, trainable, optim = cfg, ["action_expert"], None
    if change == "dit.num_layers":
        other = cfg.replace(dit={"num_layers": cfg.dit.num_layers + 1})
    elif change == "trainable set":
        trainable = ["action_expert", "world_model"]
    elif change == "learning rate":
        optim = {**OPTIM.to_dict(), "lr": 5e-4}
    elif change in ("layout file edited", "world size"):
        progress_file = saved["path"] / "training_state" / "progress.json"
        d = json.loads(progress_file.read_text())
        if change == "world size":
            d["world_size"] = 2
        else:
            d["layout"]["rate_hz"] = 15.0
        progress_file.write_text(json.dumps(d))
    st = _state(other, trainable, seed=2)
    before = {k: v.clone() for k, v in st["model"].state_dict().items()}
    with pytest.raises(ResumeMismatchError) as info:
        resume(run_dir, 3, st["model"], st["optimizer"], st["scheduler"], st["generator"], SINGLE, optim=optim)
    assert info.value.field == field and field.split(".")[-1] in str(info.value)
    if change != "trainable set":  # refused before anything was loaded
        assert all(torch.equal(before[k], v) for k, v in st["model"].state_dict().items())


def test_latest_falls_back_to_the_newest_complete_checkpoint(saved: dict[str, Any], cfg: Any) -> None:
    import shutil

    run_dir = saved["run_dir"]
    second = _save(run_dir, saved, 2, cfg)
    assert latest_checkpoint(run_dir, 3) == second
    (second / "training_state" / "rng.json").unlink()  # damaged by hand: incomplete
    assert latest_checkpoint(run_dir, 3) == saved["path"]
    shutil.rmtree(second)
    assert latest_checkpoint(run_dir, 3) == saved["path"]
    assert latest_checkpoint(run_dir, 2) is None


def test_keep_last_prunes_older_checkpoints(saved: dict[str, Any], cfg: Any) -> None:
    run_dir = saved["run_dir"]
    for step in (2, 3):
        _save(run_dir, saved, step, cfg, keep_last=2)
    assert [p.name for p in list_checkpoints(run_dir, 3)] == ["step_00000002", "step_00000003"]
    assert _pointer(run_dir)["dir"] == "step_00000003"
