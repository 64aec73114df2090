"""Readers for upstream artefacts: safetensors files and step directories, weights-only torch files, stats JSON.

Every reader refuses what it cannot read safely, naming the file (and the key where one is at fault):
a truncated or corrupted safetensors file, a torch file that needs full unpickling, a stats JSON
with missing keys, wrong widths, non-finite values or a std below the floor.
"""

from __future__ import annotations

import json
import math
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open

from dextacwam_ros.convert.errors import ConvertError
from dextacwam_ros.layout import Layout

DIT_WEIGHTS = "diffusion_pytorch_model.safetensors"
DIT_INDEX = "diffusion_pytorch_model.safetensors.index.json"


def read_safetensors(path: Path) -> dict[str, torch.Tensor]:
    """Every tensor of one safetensors file; a truncated or corrupt file is refused naming it."""
    if not path.is_file():
        raise ConvertError(f"{path}: no such file")
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(8)
    if len(head) < 8:
        raise ConvertError(f"{path}: truncated safetensors file ({size} bytes, no header)")
    n = int.from_bytes(head, "little")
    if 8 + n > size:
        raise ConvertError(f"{path}: truncated or corrupt safetensors file (header of {n} bytes, file {size} bytes)")
    try:
        with safe_open(str(path), framework="pt", device="cpu") as fh:
            keys = list(fh.keys())
            out = {}
            for k in keys:
                try:
                    out[k] = fh.get_tensor(k)
                except Exception as exc:  # noqa: BLE001 - safetensors raises several types
                    raise ConvertError(f"{path}: tensor {k!r} cannot be read ({exc})") from None
            return out
    except ConvertError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise ConvertError(f"{path}: truncated or corrupt safetensors file ({exc})") from None


def read_weights_only(path: Path) -> Any:
    """A torch.save file through torch.load(weights_only=True) only; anything needing full unpickling is refused."""
    if not path.is_file():
        raise ConvertError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise ConvertError(f"{path}: not a torch.save zip archive (legacy or raw pickle); refusing to unpickle it")
    try:
        return torch.load(str(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConvertError(
            f"{path}: needs full unpickling, which could execute code; refused (weights_only load failed: {first})"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, ValueError) as exc:
        raise ConvertError(f"{path}: truncated or corrupt torch file ({exc})") from None


def _tensor_dict(obj: Any, where: str) -> dict[str, torch.Tensor]:
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ConvertError(f"{where}: expected a state dict of tensors")
    return dict(obj)


@dataclass
class DiTStep:
    """A GE / DexTacWAM step directory: the DiT weights, its config.json, and the optional projector."""

    path: Path
    weights: dict[str, torch.Tensor]
    config: dict[str, Any]
    projector: dict[str, torch.Tensor] | None


def read_dit_step(path: Path) -> DiTStep:
    """`step_N/` with diffusion_pytorch_model.safetensors (single or sharded), config.json, optional projector.pt;
    or a bare DiT .safetensors file (GE-base is published as one, `GE_base_fast_v0.1.safetensors`: no config.json)."""
    if path.is_file() and path.suffix == ".safetensors":
        return DiTStep(path=path, weights=read_safetensors(path), config={}, projector=None)
    if not path.is_dir():
        raise ConvertError(f"{path}: expected a step directory with {DIT_WEIGHTS} and config.json, or a DiT .safetensors")
    cfg_path = path / "config.json"
    if not cfg_path.is_file():
        raise ConvertError(f"{path}: no config.json")
    try:
        config = json.loads(cfg_path.read_text())
    except json.JSONDecodeError as exc:
        raise ConvertError(f"{cfg_path}: invalid JSON ({exc})") from None
    if (path / DIT_WEIGHTS).is_file():
        weights = read_safetensors(path / DIT_WEIGHTS)
    elif (path / DIT_INDEX).is_file():
        index = json.loads((path / DIT_INDEX).read_text()).get("weight_map", {})
        weights = {}
        for shard in sorted(set(index.values())):
            weights.update(read_safetensors(path / shard))
        missing = sorted(set(index) - set(weights))
        if missing:
            raise ConvertError(f"{path / DIT_INDEX}: {len(missing)} indexed key(s) absent from the shards: {missing[:5]}")
    else:
        raise ConvertError(f"{path}: neither {DIT_WEIGHTS} nor {DIT_INDEX}")
    projector = None
    if (path / "projector.pt").is_file():
        blob = read_weights_only(path / "projector.pt")
        if not isinstance(blob, dict) or "projector" not in blob:
            raise ConvertError(f"{path / 'projector.pt'}: expected a dict with a 'projector' state dict")
        projector = _tensor_dict(blob["projector"], f"{path / 'projector.pt'}['projector']")
    return DiTStep(path=path, weights=weights, config=config, projector=projector)


def read_stage1(path: Path) -> dict[str, torch.Tensor]:
    """DexTacWAM stage-1 `model.pt` ({"model": state_dict, ...}) through weights_only loading."""
    blob = read_weights_only(path)
    sd = blob.get("model", blob) if isinstance(blob, dict) else blob
    return _tensor_dict(sd, f"{path}['model']")


def read_vae_dir(path: Path) -> dict[str, torch.Tensor]:
    """A diffusers AutoencoderKLLTXVideo directory (or its parent with a vae/ subfolder)."""
    if (path / "vae").is_dir():
        path = path / "vae"
    cfg = path / "config.json"
    if not cfg.is_file():
        raise ConvertError(f"{path}: no config.json (expected a diffusers LTX-Video VAE directory)")
    name = json.loads(cfg.read_text()).get("_class_name")
    if name not in (None, "AutoencoderKLLTXVideo"):
        raise ConvertError(f"{cfg}: _class_name {name!r}, expected AutoencoderKLLTXVideo")
    return read_safetensors(path / DIT_WEIGHTS)


STATS_FIELDS = ("mean", "std", "q01", "q99")


def read_stats_json(path: Path, layout: Layout, std_floor: float, allow_constant: bool = False) -> dict[str, dict]:
    """The authors' stats JSON -> {"state": {mean,std,q01,q99}, "action": {...}} in params/layout.yaml order.

    The action (226) is the relative action (`*_relative_eef`, 136) followed by the state echo
    (`*_state_eef`, 90); the state is `*_state_eef`. A std below std_floor is refused naming the key
    and dims, unless allow_constant and the dim is truly constant (q01 == q99 == mean), as the 4x4
    homogeneous row of an EE pose is.
    """
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConvertError(f"{path}: cannot read stats JSON ({exc})") from None

    def find(suffix: str, width: int) -> dict[str, np.ndarray]:
        keys = [k for k in data if k.endswith(suffix)]
        if len(keys) != 1:
            raise ConvertError(f"{path}: expected exactly one key ending in {suffix!r}, found {keys}")
        key = keys[0]
        entry = data[key]
        out = {}
        for f in STATS_FIELDS:
            if f not in entry:
                raise ConvertError(f"{path}: {key}.{f} missing")
            a = np.asarray(entry[f], dtype=np.float64)
            if a.shape != (width,):
                raise ConvertError(f"{path}: {key}.{f} has shape {list(a.shape)}; the layout needs {width}")
            if not np.isfinite(a).all():
                raise ConvertError(f"{path}: {key}.{f} has non-finite values at dims {np.nonzero(~np.isfinite(a))[0][:10].tolist()}")
            out[f] = a
        low = np.nonzero(out["std"] < std_floor)[0]
        if low.size:
            const = (out["q01"][low] == out["q99"][low]) & (out["mean"][low] == out["q01"][low])
            if not (allow_constant and const.all()):
                raise ConvertError(
                    f"{path}: {key}.std below the floor {std_floor:g} at dims {low[:12].tolist()} "
                    f"(values {[float(x) for x in out['std'][low[:4]]]}); pass --allow-constant-dims to accept dims "
                    "that are exactly constant (q01 == q99 == mean)"
                )
            out["std"] = np.maximum(out["std"], std_floor)
        bad = np.nonzero(out["q99"] < out["q01"])[0]
        if bad.size:
            raise ConvertError(f"{path}: {key}: q99 < q01 at dims {bad[:10].tolist()}")
        return out

    n_state = layout.state.width
    n_rel = layout.action.width - n_state
    rel, state = find("_relative_eef", n_rel), find("_state_eef", n_state)
    action = {f: np.concatenate([rel[f], state[f]]) for f in STATS_FIELDS}
    if not all(math.isfinite(float(x)) for x in action["q01"]):
        raise ConvertError(f"{path}: non-finite action stats")
    return {"state": state, "action": action}
