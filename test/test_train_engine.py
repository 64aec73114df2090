"""Training engine: exact resume, frozen parameters, what the nodes load, metrics, warm-up and decay rules."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
import torch
from torch import nn

from dextacwam_ros.model import NormStats, build_model, load_checkpoint, load_model_config
from dextacwam_ros.train import (
    DistInfo,
    LossError,
    OptimConfig,
    StageSpec,
    TrainConfigError,
    UnsupportedFeatureError,
    build_optimizer,
    build_scheduler,
    enable_gradient_checkpointing,
    latest_checkpoint,
    paper_optim,
    param_groups,
    read_metrics,
    resolve_precision,
    run_stage,
)
from dextacwam_ros.train.synthetic import flow_matching_loss, synthetic_batches

N = 3  # steps before the interruption; the reference run takes 2N
RESUME_ATOL = 1e-6  # resumed vs uninterrupted parameters (observed: bit-identical on CPU fp32)
SINGLE = DistInfo()


class _Interrupt(Exception):
    pass


class Recorder:
    """Loss for an action-expert-only stage that records each step's noise and data position."""

    def __init__(self) -> None:
        self.noise: list[float] = []
        self.positions: list[int] = []

    def loss(self, model: nn.Module, batch: dict[str, torch.Tensor], generator: torch.Generator) -> Any:
        state = generator.get_state()
        first = torch.randn(1, generator=generator)
        generator.set_state(state)  # flow_matching_loss draws the same noise from here
        self.noise.append(float(first))
        losses = flow_matching_loss(model, batch, generator)
        return {**losses, "total": losses["act"]}

    def batches(self, cfg: Any) -> Any:
        source = synthetic_batches(cfg, per_rank_batch=1, dist=SINGLE)

        def from_position(position: int) -> Any:
            self.positions.append(position)
            return source(position)

        return from_position


def _spec(rec: Recorder, total: int, every: int, **kw: Any) -> StageSpec:
    return StageSpec(
        stage=3,
        trainable=["action_expert"],
        optim=paper_optim(3).replace(lr=1e-3, warmup_steps=4, warmup_fraction=1.0),
        loss_fn=rec.loss,
        total_steps=total,
        checkpoint_every=every,
        log_every=2,
        precision="fp32",
        **kw,
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """An uninterrupted 2N-step run, and a run interrupted after N steps then resumed in fresh objects."""
    cfg = load_model_config("micro")
    stats = NormStats.identity(cfg.state_dim, cfg.action_dim)
    initial = {k: v.clone() for k, v in build_model(cfg, seed=0).state_dict().items()}

    ref_dir = tmp_path_factory.mktemp("uninterrupted")
    ref = Recorder()
    ref_model = build_model(cfg, seed=0)
    ref_result = run_stage(_spec(ref, 2 * N, 2 * N), ref_model, ref.batches(cfg), ref_dir, stats=stats,
                           dist=SINGLE, progress_bar=False)

    run_dir = tmp_path_factory.mktemp("interrupted")
    first = Recorder()

    def crash_after_checkpoint(step: int, model: nn.Module) -> None:
        if step == N + 1:  # step N's checkpoint is on disk; die mid-way through the next one
            raise _Interrupt

    with pytest.raises(_Interrupt):
        run_stage(_spec(first, 2 * N, N, on_step=crash_after_checkpoint), build_model(cfg, seed=0),
                  first.batches(cfg), run_dir, stats=stats, dist=SINGLE, progress_bar=False)
    torch.manual_seed(12345)  # a fresh process would not share the first run's RNG states
    second = Recorder()
    resumed_model = build_model(cfg, seed=1)  # different init: every weight must come from the checkpoint
    resumed = run_stage(_spec(second, 2 * N, N), resumed_model, second.batches(cfg), run_dir, stats=stats,
                        dist=SINGLE, progress_bar=False)
    return {
        "cfg": cfg, "initial": initial, "ref": ref, "ref_model": ref_model, "ref_result": ref_result,
        "ref_dir": ref_dir, "first": first, "second": second, "resumed_model": resumed_model, "resumed": resumed,
    }


def test_n_steps_checkpoint_resume_n_steps_equals_2n_uninterrupted_steps(runs: dict[str, Any]) -> None:
    ref, first, second = runs["ref"], runs["first"], runs["second"]
    assert runs["resumed"].resumed_from == N and runs["resumed"].step == 2 * N
    assert second.positions == [N]  # the batch source was asked to start after the N consumed batches
    # Noise: fresh every step, and the resumed run continues the generator instead of restarting it.
    assert len(set(ref.noise)) == 2 * N
    assert first.noise[:N] == ref.noise[:N]
    assert second.noise == ref.noise[N:]
    want, got = runs["ref_model"].state_dict(), runs["resumed_model"].state_dict()
    worst = max(float((want[k] - got[k]).abs().max()) for k in want)
    assert worst <= RESUME_ATOL, worst


def test_frozen_parameters_stay_bit_identical_and_trainable_ones_change(runs: dict[str, Any]) -> None:
    initial, final = runs["initial"], runs["ref_model"].state_dict()
    trained = [k for k in final if k.startswith("action_expert.")]
    frozen = [k for k in final if not k.startswith("action_expert.")]
    assert trained and frozen
    assert all(torch.equal(initial[k], final[k]) for k in frozen)
    changed = [k for k in trained if not torch.equal(initial[k], final[k])]
    assert changed == trained, sorted(set(trained) - set(changed))
    assert all(not p.requires_grad for n, p in runs["ref_model"].named_parameters() if n in frozen)


def test_written_model_safetensors_loads_with_the_nodes_loader(runs: dict[str, Any]) -> None:
    ckpt = latest_checkpoint(runs["ref_dir"], 3)
    assert ckpt is not None and ckpt.name == f"step_{2 * N:08d}"
    model, stats, info = load_checkpoint(ckpt / "model.safetensors", config=runs["cfg"])
    assert stats is not None and info.has_norm_stats
    mine = runs["ref_model"].state_dict()
    assert all(torch.equal(v, mine[k]) for k, v in model.state_dict().items())


def test_metrics_jsonl_has_one_line_per_log_step(runs: dict[str, Any]) -> None:
    recs = read_metrics(Path(runs["ref_dir"]) / "stage3" / "metrics.jsonl")
    assert [r["step"] for r in recs] == list(range(2, 2 * N + 1, 2))
    for r in recs:
        assert r["stage"] == 3 and {"total", "act", "wm"} <= set(r["losses"])
        assert all(math.isfinite(v) for v in r["losses"].values())
        assert r["samples_per_s"] > 0 and 0 <= r["data_share"] <= 1 and r["peak_rss_mib"] > 0
        assert r["lr"] > 0 and r["grad_norm"] > 0
    # warm-up of 4 steps: lr after step 2 is 3/4 of the base (the LR the next step uses), then constant
    assert recs[0]["lr"] == pytest.approx(1e-3 * 3 / 4) and recs[-1]["lr"] == pytest.approx(1e-3)


def test_fresh_start_refuses_a_stage_directory_with_checkpoints(runs: dict[str, Any]) -> None:
    rec = Recorder()
    with pytest.raises(TrainConfigError, match="already holds checkpoints"):
        run_stage(_spec(rec, 2 * N, N), build_model(runs["cfg"]), rec.batches(runs["cfg"]), runs["ref_dir"],
                  resume=False, dist=SINGLE, progress_bar=False)


# ---- pieces, without training ------------------------------------------------------------------------------
def test_warmup_rule_scales_with_short_runs() -> None:
    cfg = OptimConfig(warmup_steps=1000, warmup_fraction=0.1)
    assert cfg.effective_warmup(100_000) == 1000  # the paper's 1000 steps for a full run
    assert cfg.effective_warmup(200) == 20  # 10 % of a short run
    model = nn.Linear(2, 2)
    opt = build_optimizer(model, cfg.replace(lr=1.0))
    sched = build_scheduler(opt, cfg.replace(lr=1.0), total_steps=40)  # warm-up 4
    lrs = []
    for _ in range(6):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]


def test_paper_table_per_stage() -> None:
    assert [paper_optim(s).lr for s in (1, 2, 3)] == [1e-4, 3e-4, 5e-5]
    assert [paper_optim(s).weight_decay for s in (1, 2, 3)] == [1e-4, 1e-5, 1e-5]
    assert [paper_optim(s).grad_clip for s in (1, 2, 3)] == [None, 1.0, 1.0]
    assert all(paper_optim(s).betas == (0.9, 0.95) for s in (1, 2, 3))


def test_no_weight_decay_on_biases_norms_and_embeddings() -> None:
    model = build_model(load_model_config("micro"))
    for p in model.parameters():
        p.requires_grad_(True)
    groups = param_groups(model, weight_decay=0.1)
    decayed = {n for g in groups if g["weight_decay"] > 0 for n, _ in g["params"]}
    names = dict(model.named_parameters())
    assert decayed and all(names[n].ndim >= 2 and n.endswith("weight") for n in decayed)
    assert not any(n.endswith(".bias") or "norm" in n.split(".")[-2] for n in decayed if "." in n)
    free = [n for n in names if "embed" in n.rsplit(".", 1)[-1]]  # e.g. world_model.view_embed
    assert free and not decayed & set(free)
    assert "action_expert.proj_out.weight" in decayed


def test_loss_without_total_is_refused_naming_the_key(tmp_path: Path) -> None:
    model = nn.Linear(3, 1)
    spec = StageSpec(stage=2, trainable=lambda n: True, optim=OptimConfig(), total_steps=1,
                     loss_fn=lambda m, b, g: {"mse": m(b).pow(2).mean()}, precision="fp32")
    with pytest.raises(LossError, match="'total'"):
        run_stage(spec, model, [torch.randn(2, 3)], tmp_path, resume=False, dist=SINGLE,
                  progress_bar=False, tensorboard=False)


def test_unknown_trainable_submodule_is_refused(tmp_path: Path) -> None:
    spec = StageSpec(stage=2, trainable=["action_expertt"], optim=OptimConfig(), total_steps=1,
                     loss_fn=flow_matching_loss)
    with pytest.raises(TrainConfigError, match="action_expertt"):
        run_stage(spec, build_model(load_model_config("micro")), [], tmp_path, resume=False,
                  dist=SINGLE, progress_bar=False)


def test_precision_cpu_default_is_fp32_and_bf16_is_an_option() -> None:
    cpu = torch.device("cpu")
    assert resolve_precision("auto", cpu) is None  # measured: bf16 autocast is slower on this CPU
    assert resolve_precision("bf16", cpu) is torch.bfloat16
    assert resolve_precision("fp32", cpu) is None


def test_gradient_checkpointing_hook() -> None:
    with pytest.raises(UnsupportedFeatureError, match="set_gradient_checkpointing"):
        enable_gradient_checkpointing(nn.Linear(2, 2))
    model = build_model(load_model_config("micro"))
    try:
        took = enable_gradient_checkpointing(model)
    except UnsupportedFeatureError:
        pytest.skip("model has no gradient-checkpointing support yet")
    assert took
