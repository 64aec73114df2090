"""Visuo-tactile world model: the LTX-Video DiT run over V = visual + tactile latent views (paper §3.3).

The module tree and its forward follow Genie Envisioner's multi-view LTX transformer, which the
DexTacWAM authors patch (docs/model.md, "Where the paper is silent: the authors' choices"): parameter names are the
upstream state-dict keys, the view embedding drives the adaLN branch (`view_ada`) and the final
modulation, blocks with index % 3 == 0 attend across all views jointly, and tactile views go
through exactly the same path as camera views. The blocks themselves are diffusers' LTX blocks.
"""

from __future__ import annotations

import torch
from diffusers.models.embeddings import PixArtAlphaTextProjection
from diffusers.models.normalization import AdaLayerNormSingle
from diffusers.models.transformers.transformer_ltx import LTXVideoRotaryPosEmbed, LTXVideoTransformerBlock
from torch import nn
from torch.utils.checkpoint import checkpoint

from dextacwam_ros.model.config import ModelConfig

# LTX-Video RoPE bases (frames, height, width) and the caption-mask bias, as upstream.
ROPE_BASE = (20, 2048, 2048)
MASK_BIAS = -10000.0


class VisuoTactileWorldModel(nn.Module):
    """DiT over views on the batch axis (rows ordered (b, v): cameras first, then tactile hands)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.dit
        dim = d.inner_dim
        self.cfg = cfg
        self.inner_dim = dim
        self.cross_view_every = d.cross_view_every
        self.proj_in = nn.Linear(cfg.latent_channels, dim)
        self.scale_shift_table = nn.Parameter(torch.randn(2, dim) / dim**0.5)
        self.time_embed = AdaLayerNormSingle(dim, use_additional_conditions=False)
        self.view_embed = nn.Parameter(torch.randn(cfg.max_views, dim))  # upstream: a raw parameter, randn
        self.view_ada = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))  # view -> per-block adaLN offset
        self.caption_projection = PixArtAlphaTextProjection(in_features=d.caption_channels, hidden_size=dim)
        self.rope = LTXVideoRotaryPosEmbed(dim, *ROPE_BASE, patch_size=1, patch_size_t=1, theta=10000.0)
        self.transformer_blocks = nn.ModuleList(
            LTXVideoTransformerBlock(
                dim=dim,
                num_attention_heads=d.heads,
                attention_head_dim=d.head_dim,
                cross_attention_dim=dim,
                qk_norm="rms_norm_across_heads",
                activation_fn="gelu-approximate",
                attention_bias=True,
                attention_out_bias=True,
                eps=1e-6,
                elementwise_affine=False,
            )
            for _ in range(d.num_layers)
        )
        self.norm_out = nn.LayerNorm(dim, eps=1e-6, elementwise_affine=False)
        self.proj_out = nn.Linear(dim, cfg.latent_channels)
        # Project option: learned task tokens in place of precomputed T5 caption embeddings.
        self.task_embed = (
            nn.Parameter(torch.randn(d.num_tasks, d.text_tokens, d.caption_channels))
            if d.task_source == "learned"
            else None
        )
        # 1/latent frame rate and the spatial compression, as GE's forward_pass passes them.
        self.rope_scale = (cfg.temporal_compression / cfg.lay.rate_hz, cfg.spatial_compression, cfg.spatial_compression)
        self.gradient_checkpointing = False

    @property
    def num_layers(self) -> int:
        return len(self.transformer_blocks)

    def forward(
        self,
        latents: torch.Tensor,
        timestep: torch.Tensor,
        text: torch.Tensor,
        text_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """latents [B, V, C, T, h, w], timestep [B, V, T] per latent slot (sigma*1000), text [B, L, C_cap]
        -> (velocity [B, V, C, T, h, w], per-block hidden states, each [B, V*T*h*w, D])."""
        b, v, c, t, h, w = latents.shape
        x = latents.permute(0, 1, 3, 4, 5, 2).reshape(b * v, t * h * w, c)  # tokens in (t, h, w) order
        out, hidden = self.forward_tokens(x, timestep.reshape(b * v, t), text, (t, h, w), v, text_mask)
        return out.reshape(b, v, t, h, w, c).permute(0, 1, 5, 2, 3, 4), hidden

    def forward_tokens(
        self,
        x: torch.Tensor,
        timestep: torch.Tensor,
        text: torch.Tensor,
        grid: tuple[int, int, int],
        n_view: int,
        text_mask: torch.Tensor | None = None,
        rope_scale: tuple[float, float, float] | None = None,
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Upstream token layout: x [B*V, N, C_in] rows (b, v), timestep [B*V, N] per token or [B*V, T]
        per frame, text [B, L, C_cap], text_mask [B, L] (1 = keep) -> ([B*V, N, C_out], hidden states)."""
        bv, n_tok, _ = x.shape
        b, v, dim = bv // n_view, n_view, self.inner_dim
        t, h, w = grid
        x = self.proj_in(x)
        # adaLN conditioning: embed each distinct timestep entry once, spread over the cells it covers.
        per = n_tok // timestep.shape[1]
        temb, emb = self.time_embed(timestep.reshape(-1), batch_size=bv, hidden_dtype=x.dtype)
        view = self.view_embed[:v].to(x.dtype).repeat(b, 1)[:, None]  # [B*V, 1, D]
        temb = temb.view(bv, -1, 6 * dim) + self.view_ada(view)
        emb = emb.view(bv, -1, dim) + view
        if per > 1:
            temb = temb.repeat_interleave(per, dim=1)
            emb = emb.repeat_interleave(per, dim=1)

        enc = self.caption_projection(text)  # [B, L, D]
        bias = None
        if text_mask is not None:
            bias = ((1 - text_mask.to(x.dtype)) * MASK_BIAS)[:, None]  # [B, 1, L]
        enc_views = enc.repeat_interleave(v, dim=0)
        bias_views = bias.repeat_interleave(v, dim=0) if bias is not None else None
        cos, sin = self.rope(x[:1], t, h, w, rope_scale if rope_scale is not None else self.rope_scale)
        rope_views = (cos.expand(bv, -1, -1), sin.expand(bv, -1, -1))
        rope_joint = (cos.repeat(1, v, 1).expand(b, -1, -1), sin.repeat(1, v, 1).expand(b, -1, -1))
        temb_joint = temb.reshape(b, v * n_tok, 6 * dim)

        hidden: list[torch.Tensor] = []
        for i, blk in enumerate(self.transformer_blocks):
            if i % self.cross_view_every == 0:  # joint attention over all V*N tokens of a sample
                args = (x.reshape(b, v * n_tok, dim), enc, temb_joint, rope_joint, bias)
            else:  # attention within each view
                args = (x, enc_views, temb, rope_views, bias_views)
            if self.gradient_checkpointing and torch.is_grad_enabled():
                y = checkpoint(blk, *args, use_reentrant=False)
            else:
                y = blk(*args)
            x = y.reshape(bv, n_tok, dim)
            hidden.append(x.reshape(b, v * n_tok, dim))

        shift, scale = (self.scale_shift_table[None, None] + emb[:, :, None]).unbind(dim=2)
        out = self.proj_out(self.norm_out(x) * (1 + scale) + shift)
        return out, hidden
