"""Frozen LTX-Video VAE encoder (diffusers) and the 1x1 gray->RGB tactile adapter (paper Eq. 1)."""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from diffusers import AutoencoderKLLTXVideo
from safetensors.torch import load_file
from torch import nn

from dextacwam_ros.model.config import ModelConfig
from dextacwam_ros.model.errors import CheckpointError, ModelConfigError, ObservationError

log = logging.getLogger(__name__)


def vae_kwargs(cfg: ModelConfig) -> dict[str, object]:
    """AutoencoderKLLTXVideo constructor arguments for this config (decoder mirrors the encoder)."""
    v = cfg.vae
    return {
        "in_channels": 3,
        "out_channels": 3,
        "latent_channels": cfg.latent_channels,
        "block_out_channels": tuple(v.block_out_channels),
        "decoder_block_out_channels": tuple(v.block_out_channels),
        "layers_per_block": tuple(v.layers_per_block),
        "decoder_layers_per_block": tuple(v.layers_per_block),
        "spatio_temporal_scaling": tuple(v.spatio_temporal_scaling),
        "decoder_spatio_temporal_scaling": tuple(v.spatio_temporal_scaling),
        "decoder_inject_noise": (False,) * (len(v.block_out_channels) + 1),
        "patch_size": v.patch_size,
        "patch_size_t": v.patch_size_t,
        "scaling_factor": v.scaling_factor,
    }


def build_vae(cfg: ModelConfig) -> tuple[AutoencoderKLLTXVideo, str]:
    """Build the VAE from config (seeded) or load it from cfg.vae.path; return it frozen + a source note."""
    path = cfg.vae.path
    if path is None:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.vae.seed)
            vae = AutoencoderKLLTXVideo(**vae_kwargs(cfg))
        source = f"built from config (seed {cfg.vae.seed}, block_out_channels {list(cfg.vae.block_out_channels)})"
    else:
        p = Path(path).expanduser()
        if p.is_dir():
            vae = AutoencoderKLLTXVideo.from_pretrained(str(p), use_safetensors=True, local_files_only=True)
            source = f"loaded from local diffusers dir {p}"
        elif p.is_file() and p.suffix == ".safetensors":
            vae = AutoencoderKLLTXVideo(**vae_kwargs(cfg))
            sd = load_file(str(p))
            res = vae.load_state_dict(sd, strict=False)
            if res.missing_keys or res.unexpected_keys:
                raise CheckpointError(
                    f"VAE weights {p}: missing {res.missing_keys[:10]} unexpected {res.unexpected_keys[:10]}"
                )
            source = f"loaded from safetensors {p}"
        else:
            raise ModelConfigError(f"vae.path={path!r}: expected a local diffusers dir or a .safetensors file")
        if vae.config.latent_channels != cfg.latent_channels:
            raise ModelConfigError(
                f"vae.path={path!r} has latent_channels={vae.config.latent_channels}, "
                f"config expects {cfg.latent_channels}"
            )
    log.info("LTX VAE %s", source)
    vae.requires_grad_(False)
    vae.eval()
    return vae, source


def encode_mode(vae: AutoencoderKLLTXVideo, video: torch.Tensor, normalize: bool) -> torch.Tensor:
    """[N, 3, T, H, W] in [-1, 1] -> latent distribution mode [N, C, 1 + (T-1)//8, h, w].

    normalize=True applies the LTX pipeline's (z - latents_mean) * scaling_factor / latents_std (camera
    views); the authors feed tactile latents raw (normalize=False), as their stage-1 encoder does.
    """
    moments = vae.encoder(video)  # [N, 2C, T', h, w]: mean | logvar (diffusers DiagonalGaussianDistribution)
    c = vae.config.latent_channels
    mean = moments[:, :c]
    if not normalize:
        return mean
    lm = vae.latents_mean.view(1, -1, 1, 1, 1).to(mean)
    ls = vae.latents_std.view(1, -1, 1, 1, 1).to(mean)
    return (mean - lm) * vae.config.scaling_factor / ls


class GrayToRGB(nn.Module):
    """1x1 conv gray -> pseudo-RGB, initialised to weight 1 / bias 0: an exact 3x channel repeat (paper Eq. 1).

    shared (default; the authors' `gray_to_rgb.conv`): one Conv2d(1, 3, 1) for every finger slot,
        conv.weight [3, 1, 1, 1], conv.bias [3].
    per_finger: one adapter per finger slot of a hand, a grouped Conv2d(F, 3F, 1, groups=F),
        conv.weight [3F, 1, 1, 1], conv.bias [3F] (rows 3f..3f+2 belong to finger f).
    """

    def __init__(self, n_fingers: int, per_finger: bool = False) -> None:
        super().__init__()
        self.n_fingers = n_fingers
        self.per_finger = per_finger
        n = n_fingers if per_finger else 1
        self.conv = nn.Conv2d(n, 3 * n, kernel_size=1, groups=n, bias=True)
        self.reset_to_replicate()

    def reset_to_replicate(self) -> None:
        with torch.no_grad():
            self.conv.weight.fill_(1.0)
            self.conv.bias.zero_()

    def forward(self, gray: torch.Tensor) -> torch.Tensor:
        """[N, F, H, W] gray (F = fingers of one hand, in layout order) -> [N, F, 3, H, W]; per frame."""
        n, f, h, w = gray.shape
        if self.per_finger:
            if f != self.n_fingers:
                raise ObservationError(f"gray: {f} finger slots; expected {self.n_fingers} (GrayToRGB per_finger)")
            return self.conv(gray).view(n, f, 3, h, w)
        return self.conv(gray.reshape(n * f, 1, h, w)).view(n, f, 3, h, w)
