"""Visuo-tactile world model: the LTX-Video DiT run over V = visual + tactile latent views (paper §3.3)."""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from diffusers.models.transformers.transformer_ltx import LTXVideoTransformer3DModel
from safetensors.torch import load_file
from torch import nn

from dextacwam_ros.model.config import ModelConfig
from dextacwam_ros.model.errors import CheckpointError, ModelConfigError

log = logging.getLogger(__name__)


class VisuoTactileWorldModel(nn.Module):
    """DiT over views on the batch axis; every `cross_view_every`-th block attends jointly across views."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.dit
        self.cfg = cfg
        self.inner_dim = d.inner_dim
        # Upstream module: its parameter names are the LTX-Video checkpoint names (prefix `transformer.`).
        self.transformer = LTXVideoTransformer3DModel(
            in_channels=cfg.latent_channels,
            out_channels=cfg.latent_channels,
            num_attention_heads=d.heads,
            attention_head_dim=d.head_dim,
            cross_attention_dim=d.inner_dim,
            num_layers=d.num_layers,
            caption_channels=d.caption_channels,
        )
        n_views = cfg.num_views
        self.view_embed = nn.Parameter(torch.randn(n_views, d.inner_dim) * 0.02)
        self.view_adaln = nn.Parameter(torch.zeros(n_views, 6 * d.inner_dim))  # view -> adaLN modulation
        self.task_embed = nn.Parameter(torch.randn(d.num_tasks, d.text_tokens, d.caption_channels))
        self.rope_scale = (cfg.temporal_compression / cfg.lay.rate_hz, cfg.spatial_compression, cfg.spatial_compression)
        self.source = "built from config"
        if d.path is not None:
            self.source = load_pretrained_transformer(self.transformer, d.path)

    @property
    def num_layers(self) -> int:
        return len(self.transformer.transformer_blocks)

    def forward(
        self, latents: torch.Tensor, timestep: torch.Tensor, text: torch.Tensor
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """latents [B, V, C, T, h, w], timestep [B, V, T] (sigma*1000), text [B, L_txt, C_cap]
        -> (velocity [B, V, C, T, h, w], per-block hidden states, each [B, V*T*h*w, D])."""
        tr = self.transformer
        b, v, c, t, h, w = latents.shape
        n_tok = t * h * w
        dim = self.inner_dim
        x = latents.permute(0, 1, 3, 4, 5, 2).reshape(b * v, n_tok, c)  # tokens in (t, h, w) order
        x = tr.proj_in(x) + self.view_embed[:v].repeat(b, 1)[:, None]

        # adaLN with per-token timesteps: embed the B*V*T slot timesteps once, spread over the h*w cells.
        temb, emb = tr.time_embed(timestep.reshape(-1).float(), batch_size=b * v * t, hidden_dtype=x.dtype)
        temb = temb.view(b, v, t, 6 * dim) + self.view_adaln[:v].view(1, v, 1, 6 * dim)
        temb = temb.view(b * v, t, 1, 6 * dim).expand(b * v, t, h * w, 6 * dim).reshape(b * v, n_tok, 6 * dim)
        emb = emb.view(b * v, t, 1, dim).expand(b * v, t, h * w, dim).reshape(b * v, n_tok, dim)

        enc = tr.caption_projection(text)  # [B, L_txt, D]
        enc_views = enc.repeat_interleave(v, dim=0)
        cos, sin = tr.rope(x, t, h, w, self.rope_scale)
        rope_views = (cos, sin)
        rope_joint = (cos.reshape(b, v * n_tok, dim), sin.reshape(b, v * n_tok, dim))
        temb_joint = temb.reshape(b, v * n_tok, 6 * dim)

        hidden: list[torch.Tensor] = []
        every = self.cfg.dit.cross_view_every
        for i, blk in enumerate(tr.transformer_blocks):
            if i % every == 0:  # joint cross-view attention over all V*L tokens
                x = blk(x.reshape(b, v * n_tok, dim), enc, temb_joint, rope_joint).reshape(b * v, n_tok, dim)
            else:  # self-attention within each view
                x = blk(x, enc_views, temb, rope_views)
            hidden.append(x.reshape(b, v * n_tok, dim))

        shift, scale = (tr.scale_shift_table[None, None] + emb[:, :, None]).unbind(dim=2)
        out = tr.proj_out(tr.norm_out(x) * (1 + scale) + shift)
        vel = out.reshape(b, v, t, h, w, c).permute(0, 1, 5, 2, 3, 4)
        return vel, hidden


def load_pretrained_transformer(transformer: LTXVideoTransformer3DModel, path: str) -> str:
    """Load upstream LTX-Video transformer weights (local diffusers dir or .safetensors) by name."""
    p = Path(path).expanduser()
    if p.is_dir():
        files = sorted(p.glob("*.safetensors"))
        if not files:
            raise ModelConfigError(f"dit.path={path!r}: no .safetensors files in the directory")
    elif p.is_file() and p.suffix == ".safetensors":
        files = [p]
    else:
        raise ModelConfigError(f"dit.path={path!r}: expected a local diffusers dir or a .safetensors file")
    sd: dict[str, torch.Tensor] = {}
    for f in files:
        sd.update(load_file(str(f)))
    own = transformer.state_dict()
    missing = sorted(set(own) - set(sd))
    unexpected = sorted(set(sd) - set(own))
    shapes = sorted(k for k in set(sd) & set(own) if sd[k].shape != own[k].shape)
    if missing or unexpected or shapes:
        raise CheckpointError(
            f"LTX transformer weights {p}: {len(missing)} missing {missing[:8]}, {len(unexpected)} unexpected "
            f"{unexpected[:8]}, {len(shapes)} mis-shaped {shapes[:8]}"
        )
    transformer.load_state_dict(sd)
    source = f"loaded from {p}"
    log.info("LTX transformer %s", source)
    return source
