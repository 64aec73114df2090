"""Latent cache: frozen-encoder outputs computed once per episode, stored as memory-mappable safetensors.

    compute_latents(root, "tactile_vae", encoder_id=ckpt_sha256, encode=fn, source="tactile", batch_size=16)
    cache = load_latents(root, "tactile_vae", encoder_id=ckpt_sha256)   # StaleLatentCacheError if it differs
    z = cache.episode("ep_00000")        # np.memmap [N, ...]; cache.frame_index("ep_00000") -> [N, T] frames

`encode` maps a uint8 torch tensor batch [B, *item] to a tensor [B, *latent] (any float dtype). An item is one
frame of `source` (a shard tensor with a leading frame axis, e.g. "tactile" [n, 10, H, W] or "camera.head"
[n, H, W, 3]), or, with `clips`, a clip [T, *frame] of frames picked by a function of the episode (e.g. 9-frame
future clips for a causal video VAE). Files: `latents/<name>/<episode>.safetensors` with tensors `latents`
[N, *latent] and `frame_index` [N, T] (T = 1 for single frames). The manifest's `latents[name]` records the
encoder identity, the source, the shapes and each episode's content id, so a cache is refused when the encoder
or the episode content changed.
"""

from __future__ import annotations

import re
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dextacwam_ros.dataset.errors import LatentCacheError, StaleLatentCacheError
from dextacwam_ros.dataset.manifest import MANIFEST_NAME, read_manifest, write_json_atomic
from dextacwam_ros.dataset.shards import ShardReader, ShardWriter
from dextacwam_ros.dataset.store import DatasetStore, EpisodeView
from dextacwam_ros.layout import Layout

_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_TORCH_TO_NUMPY = {"float32": np.float32, "float16": np.float16, "float64": np.float64, "bfloat16": np.float32}


def _check_name(name: str) -> None:
    if not _NAME.match(name):
        raise LatentCacheError(f"cache name {name!r}: use 1-64 letters, digits, '_', '-', '.'")


def compute_latents(
    root: str | Path,
    name: str,
    encoder_id: str,
    encode: Callable[[Any], Any],
    source: str = "tactile",
    batch_size: int = 16,
    clips: Callable[[EpisodeView], np.ndarray] | None = None,
    layout: Layout | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Run `encode` over every episode of the dataset and store the latents; returns the manifest entry.

    Rows: one per frame of `source` (frame_index [n, 1]), or one per clip when `clips(episode)` returns an int array
    [N, T] of frame indices. bfloat16 outputs are stored as float32. Refuses to replace an existing cache unless
    overwrite.
    """
    import torch

    _check_name(name)
    if not encoder_id:
        raise LatentCacheError("encoder_id must identify the encoder (e.g. the checkpoint's sha256)")
    store = DatasetStore(root, layout)
    if name in store.manifest.get("latents", {}) and not overwrite:
        raise LatentCacheError(
            f"{store.root}: latent cache {name!r} exists (encoder "
            f"{store.manifest['latents'][name]['encoder_id']!r}); pass overwrite=True to recompute"
        )
    out_dir = store.root / "latents" / name
    partial = out_dir.with_name(name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    t0 = time.perf_counter()
    plans = []
    for ep in store.episodes:
        if source not in ep.names:
            raise LatentCacheError(f"{ep.id}: no source array {source!r} (have {sorted(ep.names)})")
        idx = (
            np.arange(ep.n_frames, dtype=np.int64)[:, None] if clips is None else np.asarray(clips(ep), dtype=np.int64)
        )
        if idx.ndim != 2 or (idx.size and (idx.min() < 0 or idx.max() >= ep.n_frames)):
            raise LatentCacheError(
                f"{ep.id}: clips() must return int [N, T] frame indices in [0, {ep.n_frames - 1}], "
                f"got shape {idx.shape}"
            )
        plans.append((ep, idx))
    total = sum(idx.shape[0] for _, idx in plans)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc=f"latents {name}", unit="item", file=sys.stderr)
    latent_shape: list[int] | None = None
    dtype_name = ""
    files: dict[str, dict[str, Any]] = {}
    try:
        for ep, idx in plans:
            src = ep.array(source)
            writer: ShardWriter | None = None
            for i in range(0, idx.shape[0], batch_size):
                sel = idx[i : i + batch_size]
                frames = np.asarray(src[sel.reshape(-1)])
                batch = frames.reshape(sel.shape + frames.shape[1:])
                if clips is None:
                    batch = batch[:, 0]
                with torch.no_grad():
                    z = encode(torch.from_numpy(np.ascontiguousarray(batch)))
                if not isinstance(z, torch.Tensor) or z.shape[0] != sel.shape[0]:
                    raise LatentCacheError(
                        f"{ep.id}: encode() must return a tensor with {sel.shape[0]} rows, got "
                        f"{type(z).__name__} {tuple(getattr(z, 'shape', ()))}"
                    )
                tname = str(z.dtype).replace("torch.", "")
                if tname not in _TORCH_TO_NUMPY:
                    raise LatentCacheError(f"{ep.id}: encode() returned dtype {tname}; expected a float tensor")
                zn = z.detach().to("cpu", torch.float32 if tname == "bfloat16" else z.dtype).numpy()
                if not np.all(np.isfinite(zn)):
                    raise LatentCacheError(
                        f"{ep.id}: encode() returned non-finite latents for frames {sel[:, 0].tolist()}"
                    )
                if latent_shape is None:
                    latent_shape, dtype_name = list(zn.shape[1:]), zn.dtype.name
                if list(zn.shape[1:]) != latent_shape or zn.dtype.name != dtype_name:
                    raise LatentCacheError(
                        f"{ep.id}: encode() output {zn.dtype.name} {list(zn.shape[1:])} differs from "
                        f"the first batch's {dtype_name} {latent_shape}"
                    )
                if writer is None:
                    writer = ShardWriter(
                        partial / f"{ep.id}.safetensors",
                        {"latents": (zn.dtype, (idx.shape[0], *latent_shape)), "frame_index": (np.int64, idx.shape)},
                        {
                            "cache": name,
                            "encoder_id": encoder_id,
                            "episode": ep.id,
                            "content_id": ep.entry["content_id"],
                        },
                    )
                    writer.array("frame_index")[:] = idx
                writer.array("latents")[i : i + sel.shape[0]] = zn
                if bar is not None:
                    bar.update(sel.shape[0])
            if writer is None:  # an episode with no items
                raise LatentCacheError(f"{ep.id}: no items to encode")
            writer.close()
            files[ep.id] = {
                "file": f"latents/{name}/{ep.id}.safetensors",
                "rows": int(idx.shape[0]),
                "content_id": ep.entry["content_id"],
            }
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    finally:
        if bar is not None:
            bar.close()
    shutil.rmtree(out_dir, ignore_errors=True)
    partial.rename(out_dir)
    entry = {
        "encoder_id": encoder_id,
        "source": source,
        "clips": clips is not None,
        "clip_len": int(plans[0][1].shape[1]) if plans else 1,
        "latent_shape": latent_shape,
        "dtype": dtype_name,
        "episodes": files,
        "created_unix_s": round(time.time(), 3),
        "compute_s": round(time.perf_counter() - t0, 3),
    }
    doc = read_manifest(store.root, store.layout)
    doc.setdefault("latents", {})[name] = entry
    write_json_atomic(store.root / MANIFEST_NAME, doc)
    return entry


@dataclass
class LatentCache:
    """A checked latent cache: per-episode memmaps."""

    root: Path
    name: str
    entry: dict[str, Any]

    def __post_init__(self) -> None:
        self._readers: dict[str, ShardReader] = {}

    def _reader(self, episode: str) -> ShardReader:
        if episode not in self._readers:
            try:
                f = self.entry["episodes"][episode]["file"]
            except KeyError as exc:
                raise LatentCacheError(f"{self.root}: cache {self.name!r} has no episode {episode!r}") from exc
            self._readers[episode] = ShardReader(self.root / f)
        return self._readers[episode]

    def episode(self, episode: str) -> np.ndarray:
        """Read-only memmap [N, *latent_shape] of one episode's latents."""
        return self._reader(episode).array("latents")

    def frame_index(self, episode: str) -> np.ndarray:
        """[N, T] frame indices each latent row was computed from."""
        return self._reader(episode).array("frame_index")


def load_latents(root: str | Path, name: str, encoder_id: str, layout: Layout | None = None) -> LatentCache:
    """Open a latent cache, refusing it (StaleLatentCacheError) when its encoder identity or episode content differs."""
    store = DatasetStore(root, layout)
    caches = store.manifest.get("latents", {})
    if name not in caches:
        raise LatentCacheError(
            f"{store.root}: no latent cache {name!r} (have {sorted(caches)}); compute it with "
            "dextacwam_ros.dataset.latents.compute_latents"
        )
    entry = caches[name]
    if entry["encoder_id"] != encoder_id:
        raise StaleLatentCacheError(
            f"{store.root}: latent cache {name!r} was computed by encoder {entry['encoder_id']!r}, not {encoder_id!r}; "
            "recompute it (compute_latents(..., overwrite=True))"
        )
    for ep in store.episodes:
        rec = entry["episodes"].get(ep.id)
        if rec is None or rec["content_id"] != ep.entry["content_id"]:
            raise StaleLatentCacheError(
                f"{store.root}: latent cache {name!r} does not match episode {ep.id} "
                "(episode rebuilt or added since); recompute it"
            )
        meta = ShardReader(store.root / rec["file"]).metadata
        if meta.get("encoder_id") != encoder_id or meta.get("content_id") != ep.entry["content_id"]:
            raise StaleLatentCacheError(
                f"{store.root / rec['file']}: file written by encoder "
                f"{meta.get('encoder_id')!r} for content {meta.get('content_id')!r}; recompute"
            )
    return LatentCache(store.root, name, entry)
