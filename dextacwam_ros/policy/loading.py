"""Which model a node runs and loading the parts of it that the node needs (ROS-free)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from dextacwam_ros.core.params import param
from dextacwam_ros.layout import resolve_package_file

# The inference node never runs these (tactile compression is the compressor's process).
INFERENCE_SKIPS = ("compressor", "vae.decoder")


@dataclass
class ModelSource:
    """The parameters that say which model a node runs (the same in every model node)."""

    model_config: str = param("tiny_head", "model config name (params/model_<name>.yaml) or YAML path")
    checkpoint: str = param("models/dextacwam_tiny_head.safetensors",
                            "safetensors checkpoint (relative: to the package's share dir if not found); "
                            "empty or 'none': build the seeded, untrained model from model_config")
    model_seed: int = param(0, "seed for building the model from config (no checkpoint)")
    device: str = param("cpu", "torch device (cpu, cuda)")
    dtype: str = param("auto", "model compute dtype: auto (bf16 where the CPU/GPU has it), float32, bfloat16, float16",
                       choices=("auto", "float32", "bfloat16", "float16"))
    norm_stats: str = param("", "normalisation table YAML when the checkpoint has none (empty: params/norm_stats_default.yaml)")

    @property
    def has_checkpoint(self) -> bool:
        return bool(self.checkpoint) and self.checkpoint.lower() != "none"


def model_config_of(src: ModelSource) -> Any:
    """The config of the model a node would run: the checkpoint's embedded config (read without loading any
    tensor), else model_config's."""
    from dextacwam_ros.model.checkpoint_meta import checkpoint_config
    from dextacwam_ros.model.config import load_model_config

    return checkpoint_config(resolve_package_file(src.checkpoint)) if src.has_checkpoint else load_model_config(src.model_config)


def set_torch_threads() -> None:
    """torch threads from $DEXTACWAM_TORCH_THREADS (the node table's torch_threads), where set."""
    import torch

    threads = int(os.environ.get("DEXTACWAM_TORCH_THREADS", "0"))
    if threads > 0:
        torch.set_num_threads(threads)


def compute_dtype(name: str, device: str) -> Any:
    """torch dtype for the model compute: 'float32', 'bfloat16', 'float16' or 'auto' (bf16 where the CPU has it)."""
    import torch

    if name == "auto":
        native = device == "cpu" and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        return torch.bfloat16 if native or device.startswith("cuda") else torch.float32
    try:
        return {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}[name]
    except KeyError:
        raise ValueError(f"dtype must be auto, float32, bfloat16 or float16, got {name!r}") from None


def load_world_action_model(src: ModelSource, keep_decoder: bool = False) -> tuple[Any, Any, str]:
    """(DexTacWAM without the tactile compressor and (unless keep_decoder) the VAE decoder, checkpoint stats
    or None, where it came from), on its device and compute dtype."""
    from dextacwam_ros.model import build_model, load_checkpoint, load_model_config
    from dextacwam_ros.model.checkpoint import skip_parts

    set_torch_threads()
    skips = tuple(p for p in INFERENCE_SKIPS if not (keep_decoder and p == "vae.decoder"))
    stats = None
    if src.has_checkpoint:
        path = resolve_package_file(src.checkpoint)
        model, stats, info = load_checkpoint(path, strict=True, skip=skips)
        source = f"checkpoint {src.checkpoint} ({path}; config {info.config_name}, {info.n_tensors} tensors)"
    else:
        model = build_model(load_model_config(src.model_config), seed=int(src.model_seed))
        skip_parts(model, skips)  # as load_checkpoint(skip=...) does
        source = (f"seeded model from config '{src.model_config}' (seed {src.model_seed}, "
                  "no checkpoint: untrained weights)")
    dtype = compute_dtype(src.dtype, src.device)
    model = model.to(src.device).set_compute_dtype(dtype)  # the VAE stays float32
    return model, stats, f"{source}, {str(dtype).replace('torch.', '')} on {src.device}"


def trim_heap() -> bool:
    """glibc: give the heaps' free pages back to the system now (after loading and warm-up, whose
    temporary buffers would otherwise stay in the process's RSS). True if done (False where the C
    library is not glibc). A fixed low mmap threshold would return every freed activation buffer
    instead, but its page faults and unmaps on each model call made the executor miss ticks."""
    import ctypes

    try:
        ctypes.CDLL(None).malloc_trim(0)
        return True
    except (OSError, AttributeError):
        return False
