"""Training checkpoints: what the nodes load kept apart from what resume needs; atomic writes; no pickle.

    RUN/stage{K}/latest.json                         {"step": N, "dir": "step_0000000N"}, replaced atomically
    RUN/stage{K}/step_{N:08d}/model.safetensors      dextacwam_ros.model.save_checkpoint (config + norm stats)
    RUN/stage{K}/step_{N:08d}/training_state/
        optimizer.safetensors   every optimizer state tensor, key "state/<parameter name>/<state key>"
        optimizer.json          param groups (hyper-parameters + parameter names), non-tensor state
        scheduler.json          LR scheduler state_dict
        rng.safetensors         per rank "rank<r>/<source>": torch CPU, CUDA, numpy, python, noise generator
        rng.json                what rng.safetensors holds
        progress.json           stage, step, samples seen, data position, configs, layout hash, world size

A checkpoint is written into a sibling `.tmp_step_*` directory and renamed into place with os.replace,
so a crash mid-write leaves the previous checkpoint (and latest.json) as they were. Rank 0 writes;
every rank takes part in gathering the per-rank RNG states, and all ranks meet at a barrier after.
Every rank reads the checkpoint on resume (the run directory must be on a filesystem all ranks see).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import random
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from dextacwam_ros.layout import layout_facts
from dextacwam_ros.model.checkpoint import FORMAT as MODEL_FORMAT
from dextacwam_ros.model.checkpoint import MODEL_PREFIX, config_differences, refuse_non_safetensors, save_checkpoint
from dextacwam_ros.model.config import ModelConfig, config_from_dict
from dextacwam_ros.model.errors import CheckpointError, ModelConfigError
from dextacwam_ros.model.norm_stats import NormStats
from dextacwam_ros.train.distributed import DistInfo, all_gather_tensors, barrier, broadcast_flag
from dextacwam_ros.train.errors import CheckpointWriteError, ResumeMismatchError, TrainCheckpointError

log = logging.getLogger(__name__)

FORMAT = "dextacwam_ros.train/1"
MODEL_FILE = "model.safetensors"
STATE_DIR = "training_state"
STATE_FILES = (
    "optimizer.safetensors",
    "optimizer.json",
    "scheduler.json",
    "rng.safetensors",
    "rng.json",
    "progress.json",
)
LATEST = "latest.json"
TMP_PREFIX = ".tmp_step_"


@dataclass
class Progress:
    """Where a stage stands; progress.json. data_position = batches this rank has consumed."""

    stage: int
    step: int
    samples_seen: int
    data_position: int
    world_size: int
    model_config: dict[str, Any]
    layout: dict[str, Any]
    layout_hash: str
    optim: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    format: str = FORMAT

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True, indent=1)

    @classmethod
    def from_json(cls, text: str, where: str) -> Progress:
        try:
            d = json.loads(text)
            if d.get("format") != FORMAT:
                raise TrainCheckpointError(f"{where}: format {d.get('format')!r}; expected {FORMAT!r}")
            return cls(**d)
        except (json.JSONDecodeError, TypeError) as exc:
            raise TrainCheckpointError(f"{where}: not a valid progress file ({exc})") from None


# ---- layout of a run directory --------------------------------------------------------------------------
def stage_dir(run_dir: str | Path, stage: int) -> Path:
    return Path(run_dir) / f"stage{stage}"


def step_dir(run_dir: str | Path, stage: int, step: int) -> Path:
    return stage_dir(run_dir, stage) / f"step_{step:08d}"


def is_complete(ckpt: Path) -> bool:
    """All files present (a renamed directory is complete by construction; this also guards hand edits)."""
    return (ckpt / MODEL_FILE).is_file() and all((ckpt / STATE_DIR / f).is_file() for f in STATE_FILES)


def list_checkpoints(run_dir: str | Path, stage: int) -> list[Path]:
    """Complete step_* directories of a stage, oldest first (temporary directories are ignored)."""
    sd = stage_dir(run_dir, stage)
    if not sd.is_dir():
        return []
    found = [p for p in sd.glob("step_*") if p.is_dir() and p.name[5:].isdigit() and is_complete(p)]
    return sorted(found, key=lambda p: int(p.name[5:]))


def latest_checkpoint(run_dir: str | Path, stage: int) -> Path | None:
    """The checkpoint latest.json points at; if that is missing or incomplete, the newest complete one."""
    sd = stage_dir(run_dir, stage)
    pointer = sd / LATEST
    if pointer.is_file():
        try:
            target = sd / json.loads(pointer.read_text(encoding="utf-8"))["dir"]
        except (json.JSONDecodeError, KeyError, TypeError):
            log.warning("%s: unreadable pointer; scanning for the newest complete checkpoint", pointer)
        else:
            if is_complete(target):
                return target
            log.warning("%s points at %s, which is missing or incomplete; scanning", pointer, target.name)
    found = list_checkpoints(run_dir, stage)
    return found[-1] if found else None


# ---- layout fingerprint -----------------------------------------------------------------------------------
def layout_fingerprint(cfg: ModelConfig) -> dict[str, Any]:
    """The layout facts a checkpoint's tensors and data depend on (topics and frame names left out)."""
    return layout_facts(cfg.lay)


def layout_hash(fingerprint: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(fingerprint, sort_keys=True).encode()).hexdigest()[:16]


def new_progress(
    stage: int,
    step: int,
    samples_seen: int,
    cfg: ModelConfig,
    world_size: int,
    optim: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> Progress:
    """Progress after `step` optimizer steps (one batch per step and rank: data_position = step)."""
    layout = layout_fingerprint(cfg)
    return Progress(
        stage=stage,
        step=step,
        samples_seen=samples_seen,
        data_position=step,
        world_size=world_size,
        model_config=json.loads(cfg.to_json()),
        layout=layout,
        layout_hash=layout_hash(layout),
        optim=dict(optim or {}),
        extra=dict(extra or {}),
    )


# ---- save -------------------------------------------------------------------------------------------------
def save_training_checkpoint(
    run_dir: str | Path,
    progress: Progress,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    generator: torch.Generator,
    dist: DistInfo,
    stats: NormStats | None = None,
    keep_last: int | None = None,
) -> Path:
    """Write step_{progress.step} for progress.stage; collective (call on every rank). Returns its path.

    Raises CheckpointWriteError on every rank if rank 0's write fails; the previous checkpoint stays.
    """
    rng = all_gather_tensors(_rng_tensors(generator, dist.device), dist)
    final = step_dir(run_dir, progress.stage, progress.step)
    failure: str | None = None
    if dist.is_main:
        try:
            _write(final, progress, model, optimizer, scheduler, rng, stats)
            _point_latest(final)
            if keep_last is not None:
                _prune(run_dir, progress.stage, keep_last)
        except Exception as exc:  # any write failure becomes one CheckpointWriteError
            failure = f"{type(exc).__name__}: {exc}"
            log.error("checkpoint %s not written: %s", final, failure)
    if broadcast_flag(failure is not None, dist):
        raise CheckpointWriteError(f"{final}: checkpoint write failed on rank 0 ({failure or 'see rank 0 log'})")
    barrier(dist)
    return final


def _write(
    final: Path,
    progress: Progress,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    rng: list[dict[str, torch.Tensor]],
    stats: NormStats | None,
) -> None:
    parent = final.parent
    parent.mkdir(parents=True, exist_ok=True)
    for stale in parent.glob(TMP_PREFIX + "*"):  # left by a crashed write
        shutil.rmtree(stale, ignore_errors=True)
    tmp = parent / f"{TMP_PREFIX}{progress.step:08d}.{os.getpid()}"
    try:
        (tmp / STATE_DIR).mkdir(parents=True)
        save_checkpoint(tmp / MODEL_FILE, model, stats)  # type: ignore[arg-type]
        _write_optimizer(tmp / STATE_DIR, optimizer, model)
        _write_json(tmp / STATE_DIR / "scheduler.json", scheduler.state_dict())
        _write_rng(tmp / STATE_DIR, rng)
        (tmp / STATE_DIR / "progress.json").write_text(progress.to_json(), encoding="utf-8")
        _fsync_tree(tmp)
        if final.exists():  # re-writing a step (e.g. a run restarted from an older checkpoint)
            old = parent / f".old_{final.name}.{os.getpid()}"
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
        _fsync_dir(parent)
    except Exception:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _point_latest(final: Path) -> None:
    """Atomically replace latest.json so it names `final`."""
    pointer = final.parent / LATEST
    tmp = final.parent / f".{LATEST}.{os.getpid()}"
    step = int(final.name[5:])
    tmp.write_text(json.dumps({"step": step, "dir": final.name, "time": time.time()}), encoding="utf-8")
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, pointer)
    _fsync_dir(final.parent)


def _prune(run_dir: str | Path, stage: int, keep_last: int) -> None:
    found = list_checkpoints(run_dir, stage)
    for old in found[: max(0, len(found) - max(1, keep_last))]:
        shutil.rmtree(old, ignore_errors=True)


def _param_names(model: nn.Module) -> dict[int, str]:
    return {id(p): n for n, p in model.named_parameters()}


def _write_optimizer(directory: Path, optimizer: torch.optim.Optimizer, model: nn.Module) -> None:
    names = _param_names(model)
    tensors: dict[str, torch.Tensor] = {}
    groups: list[dict[str, Any]] = []
    values: dict[str, dict[str, Any]] = {}
    for group in optimizer.param_groups:
        group_names = []
        for p in group["params"]:
            if id(p) not in names:
                raise CheckpointWriteError("optimizer holds a parameter that is not in the model")
            name = names[id(p)]
            group_names.append(name)
            for key, value in optimizer.state.get(p, {}).items():
                if isinstance(value, torch.Tensor):
                    tensors[f"state/{name}/{key}"] = value.detach().contiguous().cpu()
                else:
                    values.setdefault(name, {})[key] = value
        hyper = {k: _jsonable(v) for k, v in group.items() if k not in ("params", "param_names")}
        groups.append({**hyper, "param_names": group_names})
    save_file(tensors, str(directory / "optimizer.safetensors"), metadata={"format": FORMAT})
    _write_json(
        directory / "optimizer.json",
        {"format": FORMAT, "class": type(optimizer).__name__, "param_groups": groups, "values": values},
    )


def _rng_tensors(generator: torch.Generator, device: torch.device) -> dict[str, torch.Tensor]:
    """This rank's RNG states as fixed-shape tensors (so they can be all-gathered)."""
    _, keys, pos, has_gauss, cached = np.random.get_state()  # type: ignore[misc]
    version, py_state, gauss_next = random.getstate()
    out = {
        "torch_cpu": torch.get_rng_state(),
        "noise_generator": generator.get_state(),
        "numpy_keys": torch.from_numpy(np.asarray(keys, dtype=np.int64).copy()),
        "numpy_meta": torch.tensor([pos, has_gauss, cached], dtype=torch.float64),
        "python_state": torch.tensor(py_state, dtype=torch.int64),
        "python_meta": torch.tensor(
            [version, gauss_next is not None, gauss_next or 0.0], dtype=torch.float64
        ),
    }
    if device.type == "cuda":
        out["cuda"] = torch.cuda.get_rng_state(device)
    return out


def _write_rng(directory: Path, per_rank: list[dict[str, torch.Tensor]]) -> None:
    tensors = {f"rank{r}/{k}": v.contiguous() for r, d in enumerate(per_rank) for k, v in d.items()}
    save_file(tensors, str(directory / "rng.safetensors"), metadata={"format": FORMAT})
    _write_json(
        directory / "rng.json",
        {"format": FORMAT, "world_size": len(per_rank), "sources": sorted(per_rank[0]), "numpy": "MT19937"},
    )


def _jsonable(v: Any) -> Any:
    if isinstance(v, tuple):
        return list(v)
    if isinstance(v, torch.Tensor):
        return v.item() if v.numel() == 1 else v.tolist()
    return v


def _write_json(path: Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, sort_keys=True, indent=1), encoding="utf-8")


def _fsync_tree(root: Path) -> None:
    for dirpath, _, files in os.walk(root):
        for f in files:
            with open(Path(dirpath) / f, "rb") as fh:
                os.fsync(fh.fileno())
        _fsync_dir(Path(dirpath))


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# ---- resume -----------------------------------------------------------------------------------------------
def resume(
    run_dir: str | Path,
    stage: int,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    generator: torch.Generator,
    dist: DistInfo,
    optim: dict[str, Any] | None = None,
) -> Progress | None:
    """Restore the latest complete checkpoint of `stage` into the given objects; None if there is none.

    Refused with ResumeMismatchError (naming the field) for another model config, layout, stage, world
    size, set of trainable parameters or optimizer hyper-parameters (`optim`, total_steps excepted).
    """
    ckpt = latest_checkpoint(run_dir, stage)
    if ckpt is None:
        return None
    return load_training_checkpoint(ckpt, model, optimizer, scheduler, generator, dist, optim, stage=stage)


def load_training_checkpoint(
    ckpt: str | Path,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    generator: torch.Generator,
    dist: DistInfo,
    optim: dict[str, Any] | None = None,
    stage: int | None = None,
) -> Progress:
    """Restore one checkpoint directory (see resume); everything is checked before anything is loaded."""
    ckpt = Path(ckpt)
    if not is_complete(ckpt):
        raise TrainCheckpointError(f"{ckpt}: incomplete checkpoint (needs {MODEL_FILE} and {STATE_DIR}/*)")
    state = ckpt / STATE_DIR
    progress = Progress.from_json((state / "progress.json").read_text(encoding="utf-8"), str(state / "progress.json"))
    cfg: ModelConfig = model.cfg  # type: ignore[assignment]
    _check_compatible(ckpt, progress, cfg, dist, optim, stage)
    _load_model(ckpt / MODEL_FILE, model, cfg)
    _load_optimizer(state, optimizer, model)
    scheduler.load_state_dict(json.loads((state / "scheduler.json").read_text(encoding="utf-8")))
    _load_rng(state, generator, dist)
    log.info("resumed %s: stage %d step %d (%d samples)", ckpt, progress.stage, progress.step, progress.samples_seen)
    return progress


def _first_field(diff: str) -> str:
    return diff.split(":", 1)[0]


def _check_compatible(
    ckpt: Path,
    progress: Progress,
    cfg: ModelConfig,
    dist: DistInfo,
    optim: dict[str, Any] | None,
    stage: int | None,
) -> None:
    if stage is not None and progress.stage != stage:
        raise ResumeMismatchError(f"{ckpt}: stage: saved {progress.stage}, now {stage}", "stage")
    try:
        saved = config_from_dict(progress.model_config, where=f"{ckpt} progress.json model_config")
    except ModelConfigError as exc:
        raise TrainCheckpointError(f"{ckpt}: saved model config invalid: {exc}") from None
    diffs = config_differences(saved, cfg)
    if diffs:
        raise ResumeMismatchError(
            f"{ckpt}: checkpoint was trained with another model config: {'; '.join(diffs)}", _first_field(diffs[0])
        )
    fp = layout_fingerprint(cfg)
    if progress.layout_hash != layout_hash(fp) or progress.layout != json.loads(json.dumps(fp)):
        keys = sorted(set(fp) | set(progress.layout))
        key = next((k for k in keys if fp.get(k) != progress.layout.get(k)), "hash")
        raise ResumeMismatchError(
            f"{ckpt}: layout.{key}: saved {progress.layout.get(key)!r}, now {fp.get(key)!r} "
            f"(layout hash {progress.layout_hash} != {layout_hash(fp)})",
            f"layout.{key}",
        )
    if progress.world_size != dist.world_size:
        raise ResumeMismatchError(
            f"{ckpt}: world_size: saved {progress.world_size}, now {dist.world_size} "
            "(per-rank RNG states and data positions would not line up)",
            "world_size",
        )
    if optim is not None:
        for key in sorted(set(optim) | set(progress.optim)):
            if key != "total_steps" and optim.get(key) != progress.optim.get(key):
                raise ResumeMismatchError(
                    f"{ckpt}: optim.{key}: saved {progress.optim.get(key)!r}, now {optim.get(key)!r}",
                    f"optim.{key}",
                )


def _load_model(path: Path, model: nn.Module, cfg: ModelConfig) -> None:
    """Load model.safetensors into `model` in place (strict); its embedded config must match cfg."""
    try:
        refuse_non_safetensors(path)
        with safe_open(str(path), framework="pt", device="cpu") as fh:
            meta = fh.metadata() or {}
            if meta.get("format") != MODEL_FORMAT or "config" not in meta:
                raise TrainCheckpointError(f"{path}: not a model checkpoint (format {meta.get('format')!r})")
            saved = config_from_dict(json.loads(meta["config"]), where=f"{path} embedded config")
            diffs = config_differences(saved, cfg)
            if diffs:
                raise ResumeMismatchError(f"{path}: model config differs: {'; '.join(diffs)}", _first_field(diffs[0]))
            keys = [k for k in fh.keys() if k.startswith(MODEL_PREFIX)]  # noqa: SIM118 - safe_open is not a dict
            sd = {k[len(MODEL_PREFIX):]: fh.get_tensor(k) for k in keys}
    except (CheckpointError, ModelConfigError) as exc:
        raise TrainCheckpointError(f"{path}: {exc}") from None
    own = model.state_dict()
    missing, unexpected = sorted(set(own) - set(sd)), sorted(set(sd) - set(own))
    shapes = [k for k in sd if k in own and sd[k].shape != own[k].shape]
    if missing or unexpected or shapes:
        raise TrainCheckpointError(
            f"{path}: tensors do not match the model: missing {missing[:10]}, unexpected {unexpected[:10]}, "
            f"mis-shaped {shapes[:10]}"
        )
    model.load_state_dict(sd, strict=True)


def _load_optimizer(directory: Path, optimizer: torch.optim.Optimizer, model: nn.Module) -> None:
    meta = json.loads((directory / "optimizer.json").read_text(encoding="utf-8"))
    tensors = load_file(str(directory / "optimizer.safetensors"))
    if meta.get("class") != type(optimizer).__name__:
        raise ResumeMismatchError(
            f"{directory}: optimizer: saved {meta.get('class')!r}, now {type(optimizer).__name__!r}", "optimizer"
        )
    names = _param_names(model)
    saved_groups = meta["param_groups"]
    if len(saved_groups) != len(optimizer.param_groups):
        raise ResumeMismatchError(
            f"{directory}: trainable_parameters: {len(saved_groups)} parameter groups saved, "
            f"{len(optimizer.param_groups)} now",
            "trainable_parameters",
        )
    by_param: dict[str, dict[str, Any]] = {}
    for key, t in tensors.items():
        _, name, skey = key.split("/", 2)
        by_param.setdefault(name, {})[skey] = t
    for name, vals in meta.get("values", {}).items():
        by_param.setdefault(name, {}).update(vals)

    state: dict[int, dict[str, Any]] = {}
    groups: list[dict[str, Any]] = []
    index = 0
    for g_now, g_saved in zip(optimizer.param_groups, saved_groups, strict=True):
        now_names = [names[id(p)] for p in g_now["params"]]
        if now_names != g_saved["param_names"]:
            a, b = set(g_saved["param_names"]), set(now_names)
            odd = sorted(a ^ b)[:5] or ["(same parameters, different order)"]
            raise ResumeMismatchError(
                f"{directory}: trainable_parameters differ from the checkpoint's (e.g. {odd})", "trainable_parameters"
            )
        for p, name in zip(g_now["params"], now_names, strict=True):
            if name in by_param:
                for skey, t in by_param[name].items():
                    if isinstance(t, torch.Tensor) and t.dim() > 0 and t.shape != p.shape:
                        raise TrainCheckpointError(
                            f"{directory}: optimizer state {name}/{skey} has shape {list(t.shape)}, "
                            f"parameter {list(p.shape)}"
                        )
                state[index] = by_param[name]
            index += 1
        hyper = {k: (tuple(v) if isinstance(g_now.get(k), tuple) else v) for k, v in g_saved.items()}
        groups.append({**hyper, "params": list(range(index - len(now_names), index))})
    optimizer.load_state_dict({"state": state, "param_groups": groups})


def _load_rng(directory: Path, generator: torch.Generator, dist: DistInfo) -> None:
    tensors = load_file(str(directory / "rng.safetensors"))
    prefix = f"rank{dist.rank}/"
    mine = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
    if not mine:
        raise TrainCheckpointError(f"{directory}/rng.safetensors: no RNG state for rank {dist.rank}")
    torch.set_rng_state(mine["torch_cpu"])
    try:
        generator.set_state(mine["noise_generator"])
    except RuntimeError as exc:
        raise TrainCheckpointError(
            f"{directory}: noise generator state does not fit a {generator.device} generator ({exc})"
        ) from None
    if "cuda" in mine and dist.device.type == "cuda":
        torch.cuda.set_rng_state(mine["cuda"], dist.device)
    elif "cuda" in mine:
        log.warning("%s: CUDA RNG state saved but resuming on %s; not restored", directory, dist.device)
    pos, has_gauss, cached = mine["numpy_meta"].tolist()
    np.random.set_state(("MT19937", mine["numpy_keys"].numpy().astype(np.uint32), int(pos), int(has_gauss), cached))
    version, has_next, gauss_next = mine["python_meta"].tolist()
    py_state = tuple(int(x) for x in mine["python_state"].tolist())
    random.setstate((int(version), py_state, gauss_next if has_next else None))
