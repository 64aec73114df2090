"""The paper's stages on a dataset built by `dextacwam-dataset`: batches, losses and what each stage trains.

Stage 0 (offline tiny configs only): the LTX-architecture VAE as an autoencoder on camera and fingertip
    frames (no pretrained LTX weights can be had offline); frozen afterwards.
Stage 1: gray->RGB adapter + compressor (pose encoder, TimeSformer, flow heads) on flow targets,
    lambda_loc 1.0 (post) + lambda_loc_pre 0.3 (pre), T in {1, 9}; the VAE is frozen. A vision-only model
    (tactile_mode "none") has no tactile encoder: the recipe skips stage 1 and its windows hold camera views only.
    An uncompressed model (tactile_mode "uncompressed") trains stage 1 alike (its flow heads and adapter), and
    its windows hold the 10 per-fingertip latents instead of the 2 compressed hand latents.
Stage 2: the DiT, visuo-tactile co-denoising (lambda_v = lambda_tau = 1), conditioning-frame noise 0.1,
    task dropout 0.06, 4 memory frames + 9-frame chunk; tactile encoder and VAE frozen.
Stage 3: DiT + a fresh action expert, action flow-matching loss only (54-step chunks); the DiT pass sees the
    future slots at sigma = 1, as the single-pass predictor does at deployment.

Stages 2 and 3 read a latent cache (`build_latent_cache`): the frozen VAE and compressor run once per
window, never per training step. Every sigma and noise tensor is drawn per step from the engine's generator.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from dextacwam_ros.core.norm_table import hand_pose_scale
from dextacwam_ros.core.preprocess import state_token_row
from dextacwam_ros.dataset import DatasetStore
from dextacwam_ros.model import NormStats
from dextacwam_ros.model.compressor import stage1_loss
from dextacwam_ros.model.dextacwam import DexTacWAM
from dextacwam_ros.model.losses import action_loss, world_model_loss, world_model_pass
from dextacwam_ros.model.vae import encode_mode
from dextacwam_ros.train.errors import TrainConfigError

CACHE_FORMAT = "dextacwam_ros.latent_windows/1"


def norm_stats(store: DatasetStore) -> NormStats:
    """The dataset's q01/q99 as the NormStats embedded in every checkpoint (what the nodes denormalise with);
    per chunk step when the dataset's action_norm is per_step."""
    return NormStats.from_arrays(store.norm_arrays())


# ---- stage 0: the VAE as an autoencoder ------------------------------------------------------------------
@dataclass
class FrameSampler:
    """Random camera and fingertip frames of the training episodes, as [B, 3, 1, H, W] in [-1, 1]."""

    store: DatasetStore
    batch_size: int
    split: str = "train"
    tactile_share: float = 0.5

    def sample(self, rng: np.random.Generator) -> torch.Tensor:
        eps = self.store.episodes_of(self.split)
        views = list(self.store.manifest.get("params", {}).get("cameras") or self.store.layout.cameras)
        out = []
        for _ in range(self.batch_size):
            ep = eps[int(rng.integers(len(eps)))]
            t = int(rng.integers(ep.n_frames))
            if rng.random() < self.tactile_share:
                fingers = ep.tactile(t)  # [10, H, W]
                g = fingers[int(rng.integers(fingers.shape[0]))]
                img = np.repeat(g[..., None], 3, axis=-1)
            else:
                img = ep.camera(views[int(rng.integers(len(views)))], t)
            out.append(torch.from_numpy(img))
        x = torch.stack(out).float() / 127.5 - 1.0
        return x.permute(0, 3, 1, 2)[:, :, None].contiguous()


def stage0_loss(model: DexTacWAM, batch: dict[str, torch.Tensor], generator: torch.Generator,
                kl_weight: float = 1e-4) -> dict[str, torch.Tensor]:
    """Reconstruction MSE of decode(sample(encode(x))) + a small KL term that keeps the latents near unit scale."""
    vae = model.vae
    x = batch["frames"]
    moments = vae.encoder(x)
    c = vae.config.latent_channels
    mean, logvar = moments[:, :c], moments[:, c:].clamp(-30.0, 20.0)
    z = mean + torch.exp(0.5 * logvar) * torch.randn(mean.shape, generator=generator).to(mean)
    rec = vae.decoder(z, None)
    mse = (rec - x).pow(2).mean()
    kl = 0.5 * (mean.pow(2) + logvar.exp() - 1.0 - logvar).mean()
    return {"mse": mse, "kl": kl, "total": mse + kl_weight * kl}


def psnr(model: DexTacWAM, frames: torch.Tensor) -> float:
    """Held-out reconstruction PSNR (dB) of [N, 3, 1, H, W] frames in [-1, 1], through the distribution mode."""
    with torch.no_grad():
        z = encode_mode(model.vae, frames, normalize=False)
        rec = model.vae.decoder(z, None).clamp(-1, 1)
    mse = float(((rec - frames) / 2).pow(2).mean())
    return 10 * math.log10(1.0 / max(mse, 1e-12))


# ---- stage 1: tactile encoder on flow targets ------------------------------------------------------------
@dataclass
class TactileClipSampler:
    """One hand's fingertip clip (T = 1 or 9 consecutive frames), its hand pose and z-scored flow targets."""

    store: DatasetStore
    batch_size: int
    clip_lengths: tuple[int, ...] = (1, 9)
    split: str = "train"

    def sample(self, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        lay = self.store.layout
        nf = len(lay.fingers)
        fs = self.store.stats.keys["tactile_flow"]
        f_mean, f_std = np.asarray(fs.mean, np.float32), np.asarray(fs.std, np.float32)
        pm, ps = hand_pose_scale()
        t_len = int(self.clip_lengths[int(rng.integers(len(self.clip_lengths)))])
        eps = self.store.episodes_of(self.split)
        gray, flow, pose = [], [], []
        for _ in range(self.batch_size):
            ep = eps[int(rng.integers(len(eps)))]
            t0 = int(rng.integers(0, ep.n_frames - t_len + 1))
            h = int(rng.integers(len(lay.hands)))
            idx = np.arange(t0, t0 + t_len)
            fingers = slice(h * nf, (h + 1) * nf)
            gray.append(ep.tactile(idx)[:, fingers])  # [T, 5, H, W]
            fl = ep.flow(idx)[:, fingers]  # [T, 5, 3, 24, 32]
            flow.append((fl.transpose(1, 0, 3, 4, 2) - f_mean) / f_std)  # [5, T, 24, 32, 3] z-scored
            pose.append((ep.hand_pose(idx)[:, h] - pm) / ps)  # [T, 22]
        g = torch.from_numpy(np.stack(gray)).float() / 127.5 - 1.0  # [B, T, 5, H, W]
        return {
            "gray": g.permute(0, 2, 1, 3, 4).contiguous(),  # [B, 5, T, H, W]
            "flow": torch.from_numpy(np.stack(flow)).float(),
            "pose": torch.from_numpy(np.stack(pose)).float(),
            "flow_mean": torch.from_numpy(f_mean),
            "flow_std": torch.from_numpy(f_std),
        }


def stage1_batch_loss(model: DexTacWAM, batch: dict[str, torch.Tensor], generator: torch.Generator,
                      ) -> dict[str, torch.Tensor]:
    """Stage-1 objective through the differentiable tactile path (gray->RGB -> frozen VAE -> compressor)."""
    del generator  # deterministic given the batch
    cfg = model.cfg
    fingers = model.tactile_latents(batch["gray"])  # [B, 5, C, T_lat, h, w]
    out = stage1_loss(
        model.compressor, fingers, batch["pose"], batch["flow"], cfg.loss.lambda_loc, cfg.loss.lambda_loc_pre,
        flow_mean=batch["flow_mean"][0], flow_std=batch["flow_std"][0],
    )
    out.pop("hand_latent")
    return out


# ---- the latent cache of stages 2 and 3 ------------------------------------------------------------------
def _anchors(store: DatasetStore, split: str, stride: int) -> list[tuple[int, int]]:
    out = []
    for ep in store.episodes_of(split):
        a = ep.anchors()
        out += [(ep.index, int(t)) for t in a[::stride]]
    return out


@torch.no_grad()
def window_latents(model: DexTacWAM, store: DatasetStore, ep_index: int, t: int, stats: NormStats,
                   pose_scale: tuple[float, float], memo: dict[Any, torch.Tensor] | None = None
                   ) -> dict[str, np.ndarray]:
    """One training window: clean latents with the true future (stage 2), with the deployment future (stage 3:
    the current tactile frame repeated, as the compressor node does), the state token and the action chunk.

    memo caches single-frame encodings across windows (memory frames recur in later windows)."""
    cfg, lay = model.cfg, store.layout
    memo = {} if memo is None else memo

    def frame_latent(kind: str, frame: int, encode: Any) -> torch.Tensor:
        key = (ep_index, kind, frame)
        if key not in memo:
            memo[key] = encode()
        return memo[key]

    ep = store.episode(ep_index)
    w = ep.window(t)
    views = lay.cameras[: cfg.num_visual_views]
    nf = len(lay.fingers)
    pm, ps = pose_scale
    vis_true, vis_mem = [], []
    for v in views:
        mem = torch.cat([frame_latent(v, int(f), lambda f=f, v=v: model.encode_visual(
            torch.from_numpy(ep.camera(v, int(f)))[None])) for f in w.memory])  # [4, C, 1, h, w]
        mem = mem.permute(1, 2, 0, 3, 4).reshape(cfg.latent_channels, cfg.memory_frames, *cfg.latent_hw)
        clip = torch.from_numpy(ep.camera(v, w.future)).float() / 127.5 - 1.0  # [9, H, W, 3]
        fut = encode_mode(model.vae, clip.permute(3, 0, 1, 2)[None].to(model.vae_dtype), normalize=True)[0]
        vis_true.append(torch.cat([mem, fut.to(mem)], dim=1))
        vis_mem.append(torch.cat([mem, mem.new_zeros(cfg.latent_channels, cfg.t_future, *cfg.latent_hw)], dim=1))
    tac_true, tac_deploy = [], []
    hands = range(len(lay.hands)) if cfg.has_tactile else range(0)  # vision-only: no tactile view to encode
    fut_frames = torch.from_numpy(ep.tactile(w.future)) if cfg.has_tactile else None  # [9, 10, H, W]
    for h in hands:
        fs = slice(h * nf, (h + 1) * nf)
        z_mem = torch.cat([frame_latent(f"tactile{h}", int(f), lambda f=f, fs=fs: model.encode_tactile_frames(
            torch.from_numpy(ep.tactile(int(f))[fs])[None])) for f in w.memory])  # [4, 5, C, 1, h, w]
        z_mem = z_mem.permute(1, 2, 0, 3, 4, 5).reshape(nf, cfg.latent_channels, cfg.memory_frames, *cfg.latent_hw)
        clip = fut_frames[:, fs]  # [9, 5, H, W]
        rgb = model.gray_to_rgb(clip.float().to(model.vae_dtype) / 127.5 - 1.0)  # [9, 5, 3, H, W]
        z_fut = encode_mode(model.vae, rgb.permute(1, 2, 0, 3, 4).contiguous(), normalize=False)  # [5, C, 2, h, w]
        z_now = z_mem[:, :, -1:].expand(-1, -1, cfg.t_future, -1, -1)  # deployment: current frame repeated
        fingers_true, fingers_deploy = torch.cat([z_mem, z_fut.to(z_mem)], dim=2), torch.cat([z_mem, z_now], dim=2)
        if cfg.tactile_mode == "uncompressed":  # one view per fingertip, hands in layout order (as eval.rollout)
            tac_true += list(fingers_true)
            tac_deploy += list(fingers_deploy)
            continue
        pose = torch.from_numpy(((w.hand_pose[h] - pm) / ps).astype(np.float32))
        tac_true.append(model.compress(h, fingers_true, pose))
        tac_deploy.append(model.compress(h, fingers_deploy, pose))
    token = stats.normalize_action(state_token_row(ep.state(t), lay)).astype(np.float32)
    actions = stats.normalize_chunk(w.chunk.actions).astype(np.float32)
    no_views = torch.zeros(0, cfg.latent_channels, cfg.t_lat, *cfg.latent_hw)  # the empty tactile segment
    return {
        "clean_true": torch.cat([torch.stack(vis_true), torch.stack(tac_true) if tac_true else no_views]).half().numpy(),
        "clean_deploy": torch.cat([torch.stack(vis_mem), torch.stack(tac_deploy) if tac_deploy else no_views]
                                  ).half().numpy(),
        "state_token": token,
        "actions": actions,
        "mask": np.asarray(w.chunk.mask, dtype=np.bool_),
    }


def build_latent_cache(model: DexTacWAM, store: DatasetStore, out: Path, split: str, stride: int,
                       progress: bool = True) -> Path:
    """Encode every `stride`-th window of a split once; one safetensors file (float16 latents)."""
    stats = norm_stats(store)
    pose_scale = hand_pose_scale()
    anchors = _anchors(store, split, stride)
    if not anchors:
        raise TrainConfigError(f"{store.root}: no {split} windows (episodes shorter than one window?)")
    it: Any = anchors
    if progress:
        try:
            from tqdm import tqdm

            it = tqdm(anchors, desc=f"latent cache ({split})", unit="win")
        except ImportError:
            pass
    memo: dict[Any, torch.Tensor] = {}
    rows = []
    for e, t in it:
        rows.append(window_latents(model, store, e, t, stats, pose_scale, memo))
        for key in [k for k in memo if k[0] != e]:  # one episode's frames at a time
            del memo[key]
    tensors = {k: torch.from_numpy(np.stack([r[k] for r in rows])) for k in rows[0]}
    tensors["anchor"] = torch.tensor(anchors, dtype=torch.int64)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(out), metadata={"format": CACHE_FORMAT, "config": model.cfg.to_json(), "split": split})
    return out


class LatentWindows:
    """The cached windows of one split, memory-mapped; random batches for stages 2 and 3."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        with safe_open(str(self.path), framework="pt") as fh:
            meta = fh.metadata() or {}
            if meta.get("format") != CACHE_FORMAT:
                raise TrainConfigError(f"{path}: not a latent window cache (format {meta.get('format')!r})")
            self.config_json = meta.get("config", "")
            self.t = {k: fh.get_tensor(k) for k in fh.keys()}
        self.n = int(self.t["anchor"].shape[0])

    def batch(self, rng: np.random.Generator, size: int, clean: str) -> dict[str, torch.Tensor]:
        idx = torch.from_numpy(rng.integers(0, self.n, size))
        return {
            "clean": self.t[clean][idx].float(),
            "state_token": self.t["state_token"][idx],
            "actions": self.t["actions"][idx],
            "mask": self.t["mask"][idx],
        }


def stage2_loss(model: DexTacWAM, batch: dict[str, torch.Tensor], generator: torch.Generator,
                task_dropout: float = 0.06) -> dict[str, torch.Tensor]:
    """Visuo-tactile co-denoising (Eq. 3) with 0.1 conditioning-frame noise and task dropout."""
    cfg = model.cfg
    clean = batch["clean"]
    b = clean.shape[0]
    h, w = cfg.latent_hw
    noise = torch.randn(b, clean.shape[1], cfg.latent_channels, cfg.t_future, h, w, generator=generator)
    mem_noise = cfg.loss.cond_noise * torch.randn(
        b, clean.shape[1], cfg.latent_channels, cfg.memory_frames, h, w, generator=generator
    )
    sigma = torch.rand(b, generator=generator).clamp(1e-3, 1.0)
    text = model.task_tokens(0, batch=b)
    keep = (torch.rand(b, generator=generator) >= task_dropout).to(text.dtype).view(b, 1, 1)
    vel, _ = world_model_pass(model, clean, noise.to(clean), sigma.to(clean), text * keep, mem_noise.to(clean))
    out = world_model_loss(model, clean, noise.to(clean), vel)
    out["total"] = out["wm"]
    return out


def stage3_loss(model: DexTacWAM, batch: dict[str, torch.Tensor], generator: torch.Generator,
                ) -> dict[str, torch.Tensor]:
    """Action flow matching only; the DiT sees memory slots clean and futures as pure noise (sigma 1)."""
    cfg = model.cfg
    clean = batch["clean"]
    b = clean.shape[0]
    h, w = cfg.latent_hw
    noise = torch.randn(b, clean.shape[1], cfg.latent_channels, cfg.t_future, h, w, generator=generator)
    text = model.task_tokens(0, batch=b)
    _, hidden = world_model_pass(model, clean, noise.to(clean), torch.ones(b).to(clean), text)
    acts = batch["actions"]
    noise_a = torch.randn(acts.shape, generator=generator).to(acts)
    sigma_a = torch.rand(b, generator=generator).clamp(1e-3, 1.0).to(acts)
    act = action_loss(model, hidden, batch["state_token"], acts, noise_a, sigma_a, batch["mask"])
    return {"act": act, "total": act}


def clip_targets(batch: dict[str, torch.Tensor], clip: float | None) -> dict[str, torch.Tensor]:
    """The batch with its normalised action targets clipped to +-clip (None: unchanged).

    Normalised with q01/q99 (to about [-1, 1]), a dimension that is almost always the same and rarely jumps (a
    fingertip force, 0 until a contact spike of -180 N) reaches thousands: in the sim push episodes 0.1 % of the
    target values, all beyond 5, held 99 % of the targets' squared sum with per-step stats (55 % with per-dimension
    stats), so they, not the motion, set the flow-matching loss. Deployment clips the model's output to
    +-action_clip (1.5) before denormalising, so a target beyond that is one the deployed model can never emit."""
    if clip is None:
        return batch
    return {**batch, "actions": batch["actions"].clamp(-float(clip), float(clip))}


def batches(sample_fn: Any, seed: int) -> Any:
    """Engine batch source: position -> an endless iterator of batches, deterministic in (seed, position)."""

    def source(position: int) -> Iterator[Any]:
        step = position
        while True:
            rng = np.random.default_rng([seed, step])
            yield sample_fn(rng)
            step += 1

    return source


__all__ = [
    "FrameSampler",
    "LatentWindows",
    "TactileClipSampler",
    "batches",
    "build_latent_cache",
    "clip_targets",
    "hand_pose_scale",
    "norm_stats",
    "psnr",
    "stage0_loss",
    "stage1_batch_loss",
    "stage2_loss",
    "stage3_loss",
    "window_latents",
]
