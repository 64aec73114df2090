"""Upstream checkpoints (GE, DexTacWAM stages 1-3, LTX-Video VAE, stats JSON) -> the project's safetensors checkpoint."""

from __future__ import annotations

from dextacwam_ros.convert.errors import ConvertError

__all__ = ["ConvertError"]
