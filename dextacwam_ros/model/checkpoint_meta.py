"""What a checkpoint file says about itself, without torch: the safetensors check and the embedded config.

The bring-up reads a checkpoint's config to decide which nodes to start; importing torch for that cost its
process about 300 MiB (the RSS of a supervisor that otherwise holds rclpy alone)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

from dextacwam_ros.model.config import ModelConfig, config_from_dict
from dextacwam_ros.model.errors import CheckpointError, ModelConfigError

FORMAT = "dextacwam_ros.model/1"


def refuse_non_safetensors(path: Path) -> None:
    """Raise CheckpointError for a missing file, a pickle / torch.save file, or anything not safetensors."""
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    with open(path, "rb") as fh:
        head = fh.read(16)
    if len(head) >= 9:
        (n_header,) = struct.unpack("<Q", head[:8])
        if head[8:9] == b"{" and 8 + n_header <= path.stat().st_size:
            return  # safetensors: u64 header length, then the JSON header (checked before the pickle
            # magic, because a header length whose low byte is 0x80 looks like a pickle opcode)
    if head[:1] == b"\x80" or head[:4] == b"PK\x03\x04":
        kind = "a pickle" if head[:1] == b"\x80" else "a torch.save zip (pickle inside)"
        raise CheckpointError(
            f"{path}: is {kind} file; refusing to unpickle it (code execution risk). "
            "Convert it to safetensors in a trusted environment."
        )
    if len(head) < 9:
        raise CheckpointError(f"{path}: too short to be a safetensors file ({len(head)} bytes)")
    raise CheckpointError(f"{path}: not a safetensors file (bad header)")


def embedded_config(p: Path, meta: dict[str, str]) -> ModelConfig:
    """The validated config in a checkpoint's safetensors metadata."""
    if meta.get("format") != FORMAT or "config" not in meta:
        raise CheckpointError(f"{p}: not a dextacwam_ros checkpoint (metadata format={meta.get('format')!r})")
    try:
        return config_from_dict(json.loads(meta["config"]), where=f"{p} embedded config")
    except (ModelConfigError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{p}: embedded config is invalid: {exc}") from None


def checkpoint_config(path: str | Path) -> ModelConfig:
    """The config embedded in a checkpoint (validated), without reading any tensor or importing torch."""
    from safetensors import safe_open

    p = Path(path)
    refuse_non_safetensors(p)
    try:
        with safe_open(str(p), framework="numpy") as fh:
            meta = fh.metadata() or {}
    except Exception as exc:  # noqa: BLE001 - safetensors raises several types for corrupt files
        raise CheckpointError(f"{p}: cannot be read as safetensors ({exc})") from None
    return embedded_config(p, meta).replace(vae={"path": None})  # the weights come from this file
