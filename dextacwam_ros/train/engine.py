"""The training loop for one stage: freeze, build AdamW, resume, (DDP-)wrap, step, log, checkpoint.

Model-agnostic: which parameters train and what the loss is come in through a StageSpec; the loop
only needs `loss_fn(model, batch, generator) -> {"total": scalar, ...}`. Read run_stage top to bottom.
"""

from __future__ import annotations

import contextlib
import logging
import random
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from dextacwam_ros.train import checkpoints as ckpt
from dextacwam_ros.train.distributed import DistInfo, all_reduce_mean, init_distributed, wrap_model
from dextacwam_ros.train.errors import (
    LossError,
    TrainCheckpointError,
    TrainConfigError,
    TrainError,
    UnsupportedFeatureError,
)
from dextacwam_ros.train.metrics import MetricsLogger, peak_cuda_mib, peak_rss_mib
from dextacwam_ros.train.optim import OptimConfig, build_optimizer, build_scheduler

log = logging.getLogger(__name__)

LossFn = Callable[[nn.Module, Any, torch.Generator], Mapping[str, torch.Tensor]]
# Either an iterable of batches (skipped forward on resume) or a callable: position -> iterable from there.
BatchSource = Iterable[Any] | Callable[[int], Iterable[Any]]
Precision = Literal["auto", "bf16", "fp32"]

# CPU default for precision="auto". Measured 2026-12-16 on the 2-core AMD EPYC dev machine (AVX2, no native
# bf16), micro config, world model + action expert training, 2 threads: fp32 13.1 / 14.7 samples/s at B=2 / 4,
# bf16 autocast 1.11 / 1.12 (about 12x slower). So CPU trains in fp32 unless "bf16" is asked for.
CPU_AUTO_BF16 = False
RANK_SEED_STRIDE = 1_000_003  # rank r seeds its RNGs with seed + r * stride


@dataclass
class StageSpec:
    """One training stage: what trains, with which optimizer and loss, for how long.

    trainable: a predicate over parameter names, or sub-module / parameter names (e.g. ["action_expert"]);
        every other parameter is set requires_grad_(False).
    loss_fn(model, batch, generator): the generator is the engine's per-rank noise generator (seeded,
        checkpointed); draw every sigma / noise from it so each step gets fresh noise.
    optim.total_steps is filled from total_steps.
    batch_size: per-rank samples per batch; None -> the leading dim of the first tensor in the batch.
    on_step(step, model): called on every rank after each optimizer step (evaluation, probes).
    """

    stage: int
    trainable: Callable[[str], bool] | Sequence[str]
    optim: OptimConfig
    loss_fn: LossFn
    total_steps: int
    checkpoint_every: int = 1000
    log_every: int = 10
    seed: int = 0
    precision: Precision = "auto"
    gradient_checkpointing: bool = False
    find_unused_parameters: bool = False
    keep_last: int | None = None
    batch_size: int | None = None
    on_step: Callable[[int, nn.Module], None] | None = None

    def __post_init__(self) -> None:
        for name in ("total_steps", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise TrainConfigError(f"StageSpec.{name}={getattr(self, name)!r}; expected >= 1")
        if self.precision not in ("auto", "bf16", "fp32"):
            raise TrainConfigError(f"StageSpec.precision={self.precision!r}; expected 'auto', 'bf16' or 'fp32'")
        if self.optim.total_steps is None:
            self.optim = self.optim.replace(total_steps=self.total_steps)
        elif self.optim.total_steps != self.total_steps:
            raise TrainConfigError(
                f"OptimConfig.total_steps={self.optim.total_steps} != StageSpec.total_steps={self.total_steps}"
            )


@dataclass
class StageResult:
    """What run_stage did: final step, samples seen (all ranks), last logged losses, last checkpoint."""

    stage: int
    step: int
    samples_seen: int
    losses: dict[str, float] = field(default_factory=dict)
    checkpoint: Path | None = None
    resumed_from: int | None = None
    trainable: list[str] = field(default_factory=list)


def run_stage(
    spec: StageSpec,
    model: nn.Module,
    batches: BatchSource,
    run_dir: str | Path,
    *,
    stats: Any = None,
    resume: bool | Literal["auto"] = "auto",
    dist: DistInfo | None = None,
    progress_bar: bool = True,
    tensorboard: bool = True,
) -> StageResult:
    """Train `model` (a DexTacWAM) for one stage; checkpoints go to run_dir/stage{K}/step_N/.

    resume: "auto" continues from the latest checkpoint of this stage if there is one; True requires
    one; False starts fresh and refuses a stage directory that already holds checkpoints.
    stats: NormStats embedded in every model.safetensors (what the nodes load).
    dist: from init_distributed(); None -> read the torchrun environment here.
    """
    dist = dist or init_distributed()
    model.to(dist.device)
    trainable = select_trainable(model, spec.trainable)
    if spec.gradient_checkpointing:
        enable_gradient_checkpointing(model)
    optimizer = build_optimizer(model, spec.optim)
    scheduler = build_scheduler(optimizer, spec.optim)
    rank_seed = spec.seed + dist.rank * RANK_SEED_STRIDE
    seed_everything(rank_seed)
    generator = torch.Generator(device=dist.device).manual_seed(rank_seed)
    autocast_dtype = resolve_precision(spec.precision, dist.device)

    # ---- resume -----------------------------------------------------------------------------------------
    progress = None
    if resume:
        progress = ckpt.resume(
            run_dir, spec.stage, model, optimizer, scheduler, generator, dist, optim=_optim_identity(spec.optim)
        )
        if progress is None and resume is True:
            raise TrainCheckpointError(f"{ckpt.stage_dir(run_dir, spec.stage)}: no checkpoint to resume from")
    elif ckpt.list_checkpoints(run_dir, spec.stage):
        raise TrainConfigError(
            f"{ckpt.stage_dir(run_dir, spec.stage)} already holds checkpoints; resume, or use a new run directory"
        )
    start = progress.step if progress else 0
    samples_seen = progress.samples_seen if progress else 0
    data = _open_batches(batches, progress.data_position if progress else 0)

    # ---- DDP: the loss runs inside the wrapped module so gradients are all-reduced ---------------------------
    train_module = wrap_model(_LossModule(model, spec.loss_fn), dist, spec.find_unused_parameters)
    params = [p for p in model.parameters() if p.requires_grad]
    metrics = MetricsLogger(ckpt.stage_dir(run_dir, spec.stage), enabled=dist.is_main, tensorboard=tensorboard)
    bar = _progress_bar(spec, start, enabled=progress_bar and dist.is_main)
    result = StageResult(spec.stage, start, samples_seen, resumed_from=progress.step if progress else None)
    result.trainable = trainable
    if progress is not None:
        result.checkpoint = ckpt.latest_checkpoint(run_dir, spec.stage)
    if dist.is_main:
        log.info(
            "stage %d: %d trainable tensors (%d params), steps %d..%d, %s, world size %d, device %s",
            spec.stage, len(trainable), sum(p.numel() for p in params), start, spec.total_steps,
            autocast_dtype or "fp32", dist.world_size, dist.device,
        )

    model.train()
    window = _Window()
    try:
        for step in range(start + 1, spec.total_steps + 1):
            t0 = time.perf_counter()
            batch = _to_device(_next_batch(data, step), dist.device)
            window.data_s += time.perf_counter() - t0

            with _autocast(dist.device, autocast_dtype):
                losses = train_module(batch, generator)
            total = _check_total(losses, step)
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            if step == start + 1:
                _check_gradients(model, dist, spec.find_unused_parameters)
            clip = spec.optim.grad_clip if spec.optim.grad_clip is not None else float("inf")
            grad_norm = torch.nn.utils.clip_grad_norm_(params, clip)
            if not torch.isfinite(grad_norm):  # identical on every rank after the all-reduce
                raise LossError(f"step {step}: non-finite gradient norm {float(grad_norm)}; losses {_floats(losses)}")
            optimizer.step()
            scheduler.step()

            n = spec.batch_size or _batch_size(batch)
            samples_seen += n * dist.world_size
            window.add(losses, n * dist.world_size)
            if spec.on_step is not None:
                spec.on_step(step, model)
            if bar is not None:
                bar.update(1)

            if step % spec.log_every == 0 or step == spec.total_steps:
                record = window.record(spec.stage, step, samples_seen, dist, optimizer, float(grad_norm))
                metrics.log(record)
                result.losses = record["losses"]
                if bar is not None:
                    bar.set_postfix(loss=f"{record['losses']['total']:.4g}", lr=f"{record['lr']:.2e}")
                window = _Window()

            if step % spec.checkpoint_every == 0 or step == spec.total_steps:
                t_save = time.perf_counter()
                result.checkpoint = _save(spec, step, samples_seen, model, optimizer, scheduler, generator, dist,
                                          run_dir, stats)
                window.t0 += time.perf_counter() - t_save  # samples/s and data share exclude checkpoint writes
            result.step, result.samples_seen = step, samples_seen
    finally:
        metrics.close()
        if bar is not None:
            bar.close()
    return result


# ---- the pieces run_stage uses, in the order it uses them ---------------------------------------------------
def select_trainable(model: nn.Module, trainable: Callable[[str], bool] | Sequence[str]) -> list[str]:
    """Set requires_grad by name: True where `trainable` selects the parameter, False everywhere else."""
    if callable(trainable):
        pred = trainable
    else:
        prefixes = [str(t) for t in trainable]
        known = {n for n, _ in model.named_modules()} | {n for n, _ in model.named_parameters()}
        unknown = [t for t in prefixes if t not in known]
        if unknown:
            top = sorted(n for n in known if n and "." not in n)
            raise TrainConfigError(f"StageSpec.trainable: no sub-module(s) {unknown}; top-level modules: {top}")

        def pred(name: str) -> bool:
            return any(name == t or name.startswith(t + ".") for t in prefixes)

    names = []
    for name, p in model.named_parameters():
        keep = bool(pred(name))
        p.requires_grad_(keep)
        if keep:
            names.append(name)
    if not names:
        raise TrainConfigError(f"StageSpec.trainable={trainable!r} selects no parameter")
    return names


def enable_gradient_checkpointing(model: nn.Module) -> list[str]:
    """Turn on activation recomputation in backward; returns the sub-modules that took the flag.

    The hook, in order: the model's own set_gradient_checkpointing(enabled: bool) if it has one; else
    every sub-module of this package (dextacwam_ros.*) with a boolean `gradient_checkpointing`
    attribute (the convention its world model and action expert follow). Upstream (diffusers)
    modules are left alone: their flag needs diffusers' own enable_gradient_checkpointing().
    """
    fn = getattr(model, "set_gradient_checkpointing", None)
    if callable(fn):
        fn(True)
        return [""]
    took = []
    for name, mod in model.named_modules():
        if type(mod).__module__.startswith("dextacwam_ros.") and isinstance(
            getattr(mod, "gradient_checkpointing", None), bool
        ):
            mod.gradient_checkpointing = True
            took.append(name)
    if not took:
        raise UnsupportedFeatureError(
            f"StageSpec.gradient_checkpointing: {type(model).__name__} has neither set_gradient_checkpointing(enabled) "
            "nor sub-modules with a `gradient_checkpointing` flag; add one (torch.utils.checkpoint per block)"
        )
    log.info("gradient checkpointing on in %s", took)
    return took


def seed_everything(seed: int) -> None:
    """Seed python `random`, numpy and torch (CPU and CUDA) global RNGs."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def resolve_precision(precision: Precision, device: torch.device) -> torch.dtype | None:
    """bf16 autocast dtype, or None for fp32. "auto": bf16 on CUDA with bf16 support; CPU_AUTO_BF16 on CPU."""
    if precision == "fp32":
        return None
    if device.type == "cuda":
        ok = torch.cuda.is_bf16_supported()
        if precision == "bf16" and not ok:
            raise UnsupportedFeatureError(f"precision='bf16': {torch.cuda.get_device_name(device)} has no bf16")
        return torch.bfloat16 if ok else None
    if device.type == "cpu":
        return torch.bfloat16 if precision == "bf16" or CPU_AUTO_BF16 else None
    if precision == "bf16":
        raise UnsupportedFeatureError(f"precision='bf16': no bf16 autocast on {device.type}")
    return None


def _autocast(device: torch.device, dtype: torch.dtype | None) -> contextlib.AbstractContextManager[Any]:
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


def _optim_identity(optim: OptimConfig) -> dict[str, Any]:
    """OptimConfig fields a resume must agree on (total_steps may grow; the warm-up is in the scheduler)."""
    return {k: v for k, v in optim.to_dict().items() if k != "total_steps"}


class _LossModule(nn.Module):
    """model + loss_fn as one module, so DDP's forward (and its gradient sync) covers the whole loss."""

    def __init__(self, model: nn.Module, loss_fn: LossFn) -> None:
        super().__init__()
        self.model = model
        self.loss_fn = loss_fn

    def forward(self, batch: Any, generator: torch.Generator) -> Mapping[str, torch.Tensor]:
        return self.loss_fn(self.model, batch, generator)


def _open_batches(batches: BatchSource, position: int) -> Iterator[Any]:
    """An iterator positioned after `position` batches: a callable is asked to start there, else skip."""
    if callable(batches):
        return iter(batches(position))
    it = iter(batches)
    if position:
        log.info("batch source is a plain iterable: skipping %d batches to the resume position", position)
        for i in range(position):
            try:
                next(it)
            except StopIteration:
                raise TrainError(f"batch source ended after {i} batches; resume position is {position}") from None
    return it


def _next_batch(data: Iterator[Any], step: int) -> Any:
    try:
        return next(data)
    except StopIteration:
        raise TrainError(f"batch source ran out before step {step}") from None


def _to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, Mapping):
        return {k: _to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(_to_device(v, device) for v in batch)
    return batch


def _batch_size(batch: Any) -> int:
    """Leading dim of the first tensor found in the batch."""
    if isinstance(batch, torch.Tensor):
        return int(batch.shape[0]) if batch.dim() else 1
    values = batch.values() if isinstance(batch, Mapping) else batch if isinstance(batch, (list, tuple)) else ()
    for v in values:
        n = _batch_size(v) if isinstance(v, (torch.Tensor, Mapping, list, tuple)) else 0
        if n:
            return n
    raise TrainConfigError("cannot infer the batch size (no tensor in the batch); set StageSpec.batch_size")


def _check_total(losses: Mapping[str, torch.Tensor], step: int) -> torch.Tensor:
    if not isinstance(losses, Mapping) or "total" not in losses:
        keys = list(losses) if isinstance(losses, Mapping) else type(losses).__name__
        raise LossError(f"step {step}: loss_fn must return a dict with key 'total'; got {keys}")
    total = losses["total"]
    if not isinstance(total, torch.Tensor) or total.dim() != 0:
        raise LossError(f"step {step}: losses['total'] must be a scalar tensor, got {type(total).__name__}")
    if not total.requires_grad:
        raise LossError(f"step {step}: losses['total'] does not depend on any trainable parameter")
    return total


def _check_gradients(model: nn.Module, dist: DistInfo, find_unused: bool) -> None:
    """After the first backward: name trainable parameters that got no gradient."""
    unused = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    if not unused:
        return
    msg = f"{len(unused)} trainable parameter(s) got no gradient, e.g. {unused[:5]}"
    if dist.distributed and not find_unused:
        raise TrainConfigError(f"{msg}: freeze them (StageSpec.trainable) or set find_unused_parameters=True")
    log.warning("%s; they are not updated", msg)


class _Window:
    """Sums over the steps since the last log line."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.data_s = 0.0
        self.samples = 0
        self.steps = 0
        self.loss_sums: dict[str, torch.Tensor] = {}

    def add(self, losses: Mapping[str, torch.Tensor], samples: int) -> None:
        self.steps += 1
        self.samples += samples
        for k, v in losses.items():
            v = v.detach().float()
            self.loss_sums[k] = self.loss_sums[k] + v if k in self.loss_sums else v

    def record(
        self, stage: int, step: int, samples_seen: int, dist: DistInfo, optimizer: torch.optim.Optimizer,
        grad_norm: float,
    ) -> dict[str, Any]:
        if dist.device.type == "cuda":
            torch.cuda.synchronize(dist.device)
        elapsed = max(time.perf_counter() - self.t0, 1e-9)
        local = {f"loss/{k}": float(v) / self.steps for k, v in self.loss_sums.items()}
        local["data_share"] = self.data_s / elapsed
        mean = all_reduce_mean(local, dist)
        rec: dict[str, Any] = {  # losses: window means over steps and ranks; grad_norm: last step, pre-clip
            "stage": stage,
            "step": step,
            "losses": {k[5:]: v for k, v in mean.items() if k.startswith("loss/")},
            "lr": optimizer.param_groups[0]["lr"],
            "grad_norm": grad_norm,
            "samples_per_s": self.samples / elapsed,
            "data_share": mean["data_share"],
            "samples_seen": samples_seen,
            "peak_rss_mib": peak_rss_mib(),
            "time": time.time(),
        }
        cuda = peak_cuda_mib(dist.device)
        if cuda is not None:
            rec["peak_cuda_mib"] = cuda
        return rec


def _save(
    spec: StageSpec,
    step: int,
    samples_seen: int,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    generator: torch.Generator,
    dist: DistInfo,
    run_dir: str | Path,
    stats: Any,
) -> Path:
    cfg = model.cfg  # type: ignore[attr-defined]
    progress = ckpt.new_progress(
        spec.stage, step, samples_seen, cfg, dist.world_size, optim=_optim_identity(spec.optim),
        extra={"precision": spec.precision, "torch": torch.__version__, "trainable_tensors": len(optimizer.state)},
    )
    return ckpt.save_training_checkpoint(
        run_dir, progress, model, optimizer, scheduler, generator, dist, stats=stats, keep_last=spec.keep_last
    )


def _floats(losses: Mapping[str, torch.Tensor]) -> dict[str, float]:
    return {k: float(v.detach()) for k, v in losses.items()}


def _progress_bar(spec: StageSpec, start: int, enabled: bool) -> Any:
    """tqdm bar on the main rank, or None (tqdm missing or disabled)."""
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=spec.total_steps, initial=start, desc=f"stage {spec.stage}", dynamic_ncols=True)
