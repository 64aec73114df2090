"""DDP: two gloo ranks under torchrun hold identical weights after a step, equal to one process on the
combined batch; sharding and the torchrun environment.

Exact in principle: each rank's loss is a mean over its B samples, DDP averages the ranks' gradients,
so the gradient is that of the mean over the 2B samples — what one process computes on the combined
batch, up to float summation order. Noise is carried in the batch here (drawn per sample from its
global index) so that both sides see the same noise; the engine's generator is per rank.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from dextacwam_ros.model import build_model, load_model_config
from dextacwam_ros.train import (
    DistInfo,
    DistributedError,
    StageSpec,
    TrainConfigError,
    init_distributed,
    rank_sample_indices,
    run_stage,
)
from dextacwam_ros.train.cli import Recipe, TrainOptions
from dextacwam_ros.train.distributed import dataset_index
from dextacwam_ros.train.engine import _check_gradients
from dextacwam_ros.train.optim import paper_optim
from dextacwam_ros.train.synthetic import collate, draw_noise, flow_matching_loss, synthetic_sample

ROOT = Path(__file__).resolve().parent.parent
PER_RANK = 1
GRAD_RTOL, GRAD_ATOL = 1e-4, 1e-5  # atol is relative to each tensor's largest gradient (summation-order noise)
# AdamW with eps = 1: the first step is lr * g / (|g| + 1) ~ lr * g, linear in the gradient. With the
# default eps it is ~ lr * sign(g): blind to a mis-scaled gradient and ill-conditioned where |g| ~ eps.
LR, EPS = 1e-2, 1.0
WEIGHT_ATOL = 1e-6


def _batches(cfg: Any, per_rank: int, dist: DistInfo) -> Any:
    """Synthetic batches plus per-sample noise (a function of the global sample index)."""

    def from_position(position: int) -> Any:
        step = position
        while True:
            idx = rank_sample_indices(step, per_rank, dist.rank, dist.world_size)
            batch = collate([synthetic_sample(cfg, i) for i in idx])
            noises = [draw_noise(cfg, 1, torch.Generator().manual_seed(10_000 + i)) for i in idx]
            batch.update({k: torch.cat([n[k] for n in noises]) for k in noises[0]})
            yield batch
            step += 1

    return from_position


def _spec(steps: int, on_step: Any = None) -> StageSpec:
    return StageSpec(
        stage=2,
        trainable=["world_model", "action_expert"],
        optim=paper_optim(2).replace(lr=LR, eps=EPS, warmup_steps=0, grad_clip=None),  # clipping would mask 2x
        loss_fn=flow_matching_loss,  # uses the batch's noise when it carries all of it
        total_steps=steps,
        checkpoint_every=steps,
        log_every=1,
        precision="fp32",
        on_step=on_step,
    )


def _dump(out_dir: Path, rank: int) -> Any:
    def on_step(step: int, model: nn.Module) -> None:
        tensors = {}
        for n, p in model.named_parameters():
            if p.requires_grad:
                tensors[f"param/{n}"] = p.detach().clone()
                tensors[f"grad/{n}"] = p.grad.detach().clone()
        save_file(tensors, str(out_dir / f"rank{rank}_step{step}.safetensors"))

    return on_step


def ddp_recipe(opts: TrainOptions, dist: DistInfo) -> Recipe:
    """Run by each torchrun rank (--recipe test/test_train_ddp.py:ddp_recipe)."""
    cfg = load_model_config(opts.config)
    out_dir = Path(os.environ["DDP_TEST_OUT"])
    return Recipe(_spec(opts.steps, _dump(out_dir, dist.rank)), build_model(cfg, seed=opts.seed),
                  _batches(cfg, opts.batch_size, dist))


def _atol(grad: torch.Tensor) -> float:
    return GRAD_ATOL * max(float(grad.abs().max()), 1e-12)


def _torchrun() -> list[str]:
    exe = Path(sys.executable).with_name("torchrun")
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "torch.distributed.run"]


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("ddp")
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    env.update({"DDP_TEST_OUT": str(out), "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"})
    env["CUDA_VISIBLE_DEVICES"] = ""  # gloo on CPU even where a GPU exists
    cmd = [
        *_torchrun(),
        "--standalone", "--nproc_per_node=2", "-m", "dextacwam_ros.train",
        "--recipe", f"{ROOT / 'test' / 'test_train_ddp.py'}:ddp_recipe", "--run-dir", str(out / "run"),
        "--config", "micro", "--stage", "2", "--steps", "1", "--batch-size", str(PER_RANK), "--no-progress-bar",
    ]
    proc = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads([line for line in proc.stdout.splitlines() if '"result": ' in line][-1])
    return {"out": out, "result": result}


def test_two_gloo_ranks_hold_identical_weights_equal_to_one_process_on_the_combined_batch(
    ddp_run: dict[str, Any], tmp_path: Path
) -> None:
    out = ddp_run["out"]
    r0, r1 = (load_file(str(out / f"rank{r}_step1.safetensors")) for r in (0, 1))
    assert r0.keys() == r1.keys()
    assert all(torch.equal(r0[k], r1[k]) for k in r0)  # after the all-reduce: bit-identical on both ranks
    assert ddp_run["result"]["result"]["samples_seen"] == 2 * PER_RANK

    # One process, the two ranks' batches as one batch of 2, same initial weights and noise.
    cfg = load_model_config("micro")
    run_stage(_spec(1, _dump(tmp_path, 0)), build_model(cfg, seed=0), _batches(cfg, 2 * PER_RANK, DistInfo()),
              tmp_path / "combined", dist=DistInfo(), progress_bar=False)
    single = load_file(str(tmp_path / "rank0_step1.safetensors"))
    assert single.keys() == r0.keys()
    for k in r0:
        if k.startswith("grad/"):
            torch.testing.assert_close(r0[k], single[k], rtol=GRAD_RTOL, atol=_atol(single[k]))
        else:
            torch.testing.assert_close(r0[k], single[k], rtol=0, atol=WEIGHT_ATOL)

    # The tolerances discriminate: rank 0's batch alone (no all-reduce) gives other gradients, and a
    # sum instead of a mean over ranks (2x) would be far outside them.
    run_stage(_spec(1, _dump(tmp_path, 1)), build_model(cfg, seed=0), _batches(cfg, PER_RANK, DistInfo()),
              tmp_path / "alone", dist=DistInfo(), progress_bar=False)
    alone = load_file(str(tmp_path / "rank1_step1.safetensors"))
    grads = [k for k in r0 if k.startswith("grad/")]
    assert all(not torch.allclose(alone[k], single[k], rtol=GRAD_RTOL, atol=_atol(single[k])) for k in grads)
    assert all(not torch.allclose(2 * single[k], single[k], rtol=GRAD_RTOL, atol=_atol(single[k])) for k in grads)


def test_rank0_alone_writes_one_checkpoint_with_every_ranks_rng(ddp_run: dict[str, Any]) -> None:
    stage = ddp_run["out"] / "run" / "stage2"
    assert [p.name for p in stage.glob("step_*")] == ["step_00000001"]
    state = stage / "step_00000001" / "training_state"
    progress = json.loads((state / "progress.json").read_text())
    assert progress["world_size"] == 2 and progress["samples_seen"] == 2 * PER_RANK
    rng = load_file(str(state / "rng.safetensors"))
    assert not torch.equal(rng["rank0/noise_generator"], rng["rank1/noise_generator"])  # seeded per rank
    assert not torch.equal(rng["rank0/torch_cpu"], rng["rank1/torch_cpu"])
    assert len((stage / "metrics.jsonl").read_text().splitlines()) == 1  # rank 0 logs, once per log step


def test_rank_sample_indices_concatenate_to_the_single_process_batch() -> None:
    for step in range(3):
        ranks = [list(rank_sample_indices(step, 2, r, 3)) for r in range(3)]
        assert [i for r in ranks for i in r] == list(rank_sample_indices(step, 6, 0, 1))
    assert sorted(dataset_index(i, 5, seed=1) for i in range(5)) == list(range(5))  # one epoch: a permutation
    assert [dataset_index(i, 5, seed=1) for i in range(5)] != [dataset_index(i, 5, seed=1) for i in range(5, 10)]


def test_without_torchrun_variables_it_is_one_process(monkeypatch: pytest.MonkeyPatch) -> None:
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(k, raising=False)
    info = init_distributed(device="cpu")
    assert (info.rank, info.world_size, info.distributed, info.is_main) == (0, 1, False, True)
    monkeypatch.setenv("RANK", "0")
    with pytest.raises(DistributedError, match="WORLD_SIZE"):
        init_distributed(device="cpu")


def test_a_trainable_parameter_without_gradient_needs_find_unused_parameters_under_ddp() -> None:
    model = nn.Sequential(nn.Linear(2, 2), nn.Linear(2, 2))
    model[0](torch.randn(1, 2)).sum().backward()  # model[1] gets no gradient
    ddp = DistInfo(world_size=2, backend="gloo")
    with pytest.raises(TrainConfigError, match=r"1\.weight"):
        _check_gradients(model, ddp, find_unused=False)
    _check_gradients(model, ddp, find_unused=True)  # DDP then handles them (a warning is logged)
    _check_gradients(model, DistInfo(), find_unused=False)  # one process: only a warning
