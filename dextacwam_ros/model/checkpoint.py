"""Checkpoint I/O: safetensors only, config embedded; strict key/shape matching; pickle refused."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from dextacwam_ros.model.checkpoint_meta import FORMAT, embedded_config, refuse_non_safetensors
from dextacwam_ros.model.config import ModelConfig
from dextacwam_ros.model.dextacwam import DexTacWAM, build_model
from dextacwam_ros.model.errors import CheckpointError, ModelError, NormStatsError
from dextacwam_ros.model.norm_stats import NormStats

log = logging.getLogger(__name__)

MODEL_PREFIX = "model."
STATS_PREFIX = "norm_stats."
# Fields that may differ between a checkpoint and the expected config without changing the weights.
_RUNTIME_FIELDS = {"name", "inference", "vae.path", "vae.seed", "loss"}


@dataclass
class CheckpointInfo:
    """What load_checkpoint found and loaded."""

    path: str
    config_name: str
    n_tensors: int
    has_norm_stats: bool
    vae_source: str
    missing: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)
    mismatched: list[str] = field(default_factory=list)


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = list(v) if isinstance(v, tuple) else v
    return out


def config_differences(a: ModelConfig, b: ModelConfig) -> list[str]:
    """Structural fields that differ ("field: a != b"), ignoring runtime-only fields."""
    fa, fb = _flatten(a.to_dict()), _flatten(b.to_dict())
    diffs = []
    for k in sorted(set(fa) | set(fb)):
        if k in _RUNTIME_FIELDS or k.split(".")[0] in _RUNTIME_FIELDS:
            continue
        if fa.get(k) != fb.get(k):
            diffs.append(f"{k}: {fa.get(k)!r} != {fb.get(k)!r}")
    # Layout widths matter even if the file path is the same name.
    for attr in ("action_dim", "state_dim", "num_views", "t_lat"):
        if getattr(a, attr) != getattr(b, attr):
            diffs.append(f"{attr}: {getattr(a, attr)} != {getattr(b, attr)}")
    return diffs


def save_checkpoint(path: str | Path, model: DexTacWAM, stats: NormStats | None = None) -> None:
    """Write model weights (+ optional norm stats) and the config to one safetensors file."""
    tensors = {MODEL_PREFIX + k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    if stats is not None:
        if stats.state_dim != model.cfg.state_dim or stats.action_dim != model.cfg.action_dim:
            raise NormStatsError(
                f"norm stats widths state {stats.state_dim} / action {stats.action_dim} do not match the model "
                f"({model.cfg.state_dim} / {model.cfg.action_dim})"
            )
        for k, a in stats.to_arrays(STATS_PREFIX).items():
            tensors[k] = torch.from_numpy(a.copy())
    meta = {
        "format": FORMAT,
        "config": model.cfg.to_json(),
        "has_norm_stats": "1" if stats is not None else "0",
        "vae_source": model.vae_source,
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata=meta)


class NotLoaded(nn.Module):
    """Stands in for a sub-module a process does not load (load_checkpoint(skip=...)); calling it says so."""

    def __init__(self, name: str) -> None:
        super().__init__()
        self.name = name

    def forward(self, *_args: Any, **_kw: Any) -> Any:
        raise ModelError(f"{self.name} is not loaded in this process (the checkpoint was read without it)")


def _under(key: str, prefixes: Sequence[str]) -> bool:
    return any(key == p or key.startswith(p + ".") for p in prefixes)


def _open(p: Path, config: ModelConfig | None) -> tuple[Any, dict[str, str], ModelConfig]:
    """The open safetensors file, its metadata and its embedded config (checked against `config`)."""
    refuse_non_safetensors(p)
    try:
        fh = safe_open(str(p), framework="pt", device="cpu")
    except Exception as exc:  # noqa: BLE001 - safetensors raises several types for corrupt files
        raise CheckpointError(f"{p}: cannot be read as safetensors ({exc})") from None
    meta = fh.metadata() or {}
    cfg = embedded_config(p, meta)
    if config is not None:
        diffs = config_differences(cfg, config)
        if diffs:
            raise CheckpointError(f"{p}: checkpoint config does not match the expected config: " + "; ".join(diffs))
    return fh, meta, cfg.replace(vae={"path": None})  # the weights come from this file


def _stats(p: Path, fh: Any, meta: dict[str, str]) -> NormStats | None:
    if meta.get("has_norm_stats") != "1":
        return None
    arrays = {k: fh.get_tensor(k).numpy() for k in fh.keys() if k.startswith(STATS_PREFIX)}
    try:
        return NormStats.from_arrays(arrays, prefix=STATS_PREFIX)
    except NormStatsError as exc:
        raise CheckpointError(f"{p}: norm stats invalid: {exc}") from None


def read_parts(
    path: str | Path, parts: Sequence[str], config: ModelConfig | None = None
) -> tuple[ModelConfig, dict[str, torch.Tensor], NormStats | None, CheckpointInfo]:
    """Read only the model tensors under `parts` (sub-module names, e.g. "compressor", "vae.encoder"):
    (config, {key without the "model." prefix: tensor as stored}, stats or None, info).

    safetensors reads each tensor on its own, so the rest of the file is never loaded. A part with no
    tensor in the file is an error naming it.
    """
    p = Path(path)
    fh, meta, cfg = _open(p, config)
    wanted = {k[len(MODEL_PREFIX):]: k for k in fh.keys() if k.startswith(MODEL_PREFIX) and _under(k[len(MODEL_PREFIX):], parts)}
    empty = [part for part in parts if not any(_under(k, (part,)) for k in wanted)]
    if empty:
        raise CheckpointError(f"{p}: no tensors for {empty} (looked for model.<part>.*)")
    tensors = {k: fh.get_tensor(full) for k, full in wanted.items()}
    stats = _stats(p, fh, meta)
    info = CheckpointInfo(path=str(p), config_name=cfg.name, n_tensors=len(tensors), has_norm_stats=stats is not None,
                          vae_source=f"loaded from checkpoint {p} (saved: {meta.get('vae_source', '?')})")
    return cfg, tensors, stats, info


def skip_parts(model: nn.Module, names: Sequence[str]) -> None:
    """Replace the named sub-modules (dotted paths) by NotLoaded, which holds no weights: parts this process
    never runs. A part the config does not build (None, e.g. the compressor of tactile_mode "none") stays None;
    a name that is not a sub-module is a CheckpointError."""
    for name in names:
        parent, _, leaf = name.rpartition(".")
        holder = model.get_submodule(parent) if parent else model
        if leaf in vars(holder) and getattr(holder, leaf) is None:
            continue  # a part this config does not build (the compressor of a vision-only model): nothing to skip
        if not isinstance(getattr(holder, leaf, None), nn.Module):
            raise CheckpointError(f"skip: {name!r} is not a sub-module of the model")
        setattr(holder, leaf, NotLoaded(name))


def load_checkpoint(
    path: str | Path,
    strict: bool = True,
    config: ModelConfig | None = None,
    device: str | torch.device = "cpu",
    skip: Sequence[str] = (),
) -> tuple[DexTacWAM, NormStats | None, CheckpointInfo]:
    """Load (model, stats or None, info); strict: any missing/unexpected/mis-shaped key is an error.

    `config`, when given, is the config the caller expects: structural differences are refused.
    `skip`: sub-modules this process never runs (e.g. ("compressor", "vae.decoder") in the inference
    node); their tensors are not read and they are replaced by NotLoaded, which holds no weights. A skipped
    part the config does not build (None, e.g. the compressor of tactile_mode "none") stays None.
    """
    p = Path(path)
    fh, meta, cfg = _open(p, config)
    keys = list(fh.keys())
    model_keys = {k[len(MODEL_PREFIX):]: k for k in keys if k.startswith(MODEL_PREFIX)}
    model = build_model(cfg, seed=0, device="cpu")
    skip_parts(model, skip)
    model_keys = {k: v for k, v in model_keys.items() if not _under(k, skip)}
    own = model.state_dict()
    missing = sorted(set(own) - set(model_keys))
    unexpected = sorted(set(model_keys) - set(own)) + sorted(
        k for k in keys if not k.startswith(MODEL_PREFIX) and not k.startswith(STATS_PREFIX)
    )
    mismatched = []
    sd: dict[str, torch.Tensor] = {}
    for k, full in model_keys.items():
        if k not in own:
            continue
        t = fh.get_tensor(full)
        if tuple(t.shape) != tuple(own[k].shape):
            mismatched.append(f"{k}: file {list(t.shape)} vs model {list(own[k].shape)}")
            continue
        sd[k] = t
    if strict and (missing or unexpected or mismatched):
        raise CheckpointError(
            f"{p}: checkpoint does not match its model: {len(missing)} missing {missing[:20]}, "
            f"{len(unexpected)} unexpected {unexpected[:20]}, {len(mismatched)} mis-shaped {mismatched[:20]}"
        )
    model.load_state_dict(sd, strict=False)
    stats = _stats(p, fh, meta)
    model.vae_source = f"loaded from checkpoint {p} (saved: {meta.get('vae_source', '?')})"
    model = model.to(device).eval()
    info = CheckpointInfo(
        path=str(p),
        config_name=cfg.name,
        n_tensors=len(sd),
        has_norm_stats=stats is not None,
        vae_source=model.vae_source,
        missing=missing,
        unexpected=unexpected,
        mismatched=mismatched,
    )
    log.info("checkpoint %s: config %s, %d tensors, norm stats %s", p, cfg.name, len(sd), info.has_norm_stats)
    return model, stats, info
