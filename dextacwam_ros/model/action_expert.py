"""Per-modality K/V-normalised action expert (paper §3.4, Eqs. 4-5): one block per DiT block.

Follows the authors' action expert (GE-Act patched by DexTacWAM): the state token is a row of the
action layout, projected by the same `proj_in` as the noisy actions, prepended at timestep 0 and
dropped before `proj_out`; 1-D rotary positions over the full width at arange(L)/57; each block
cross-attends the same-layer DiT hidden states of all views, whose visual and tactile segments are
RMS-normalised separately (Eq. 4). Submodule names are the upstream `action_*` keys without the
prefix (see dextacwam_ros/convert/keymaps.py).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from diffusers.models.attention import FeedForward
from diffusers.models.normalization import AdaLayerNormSingle, RMSNorm
from diffusers.models.transformers.transformer_ltx import LTXAttention, apply_rotary_emb
from torch import nn
from torch.utils.checkpoint import checkpoint

from dextacwam_ros.model.config import ModelConfig

KVCache = list[tuple[torch.Tensor, torch.Tensor]]  # per block: K, V as [B, heads, S_kv, head_dim]


def kv_rms_split(x: torch.Tensor, n_visual: int, eps: float) -> torch.Tensor:
    """Eq. 4: [RMS_v(x[:, :V_v L]) || RMS_tau(x[:, V_v L:])], parameter-free RMSNorm over features.

    n_visual = 0 means no visual segment is given: as upstream (called without n_view_visual), no norm. An empty
    tactile segment (n_visual = S, tactile_mode "none") is Eq. 4 without its tactile half: RMS_v over every token,
    so a vision-only model keeps the visual K/V norm of the visuo-tactile one.
    """
    if n_visual <= 0:
        return x
    d = x.shape[-1]
    vis = F.rms_norm(x[:, :n_visual], (d,), eps=eps)
    if n_visual >= x.shape[1]:
        return vis
    tac = F.rms_norm(x[:, n_visual:], (d,), eps=eps)
    return torch.cat([vis, tac], dim=1)


def action_rope(
    n: int, dim: int, base_len: int, theta: float, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """1-D rotary cos/sin [1, n, dim] over the full width: positions arange(n)/base_len mapped to
    (2p - 1)·π/2 times dim/2 frequencies theta**linspace(0, 1), each repeated for its channel pair."""
    p = torch.arange(n, dtype=torch.float32, device=device)[None, :, None] / base_len
    freqs = theta ** torch.linspace(0.0, 1.0, dim // 2, device=device, dtype=torch.float32)
    ang = freqs * math.pi / 2.0 * (p * 2 - 1)
    cos, sin = ang.cos().repeat_interleave(2, dim=-1), ang.sin().repeat_interleave(2, dim=-1)
    if dim % 2:
        cos = torch.cat([torch.ones_like(cos[..., :1]), cos], dim=-1)
        sin = torch.cat([torch.zeros_like(sin[..., :1]), sin], dim=-1)
    return cos, sin


class ActionExpertBlock(nn.Module):
    """adaLN block: self-attention (1-D rotary) over state + action tokens, cross-attention to cached K/V, FFN."""

    def __init__(self, dim: int, heads: int, head_dim: int, kv_dim: int, ffn_mult: int) -> None:
        super().__init__()
        self.heads = heads
        self.norm1 = RMSNorm(dim, eps=1e-6, elementwise_affine=False)
        self.attn1 = LTXAttention(query_dim=dim, heads=heads, kv_heads=heads, dim_head=head_dim)
        self.norm2 = RMSNorm(dim, eps=1e-6, elementwise_affine=False)
        self.attn2 = LTXAttention(
            query_dim=dim, heads=heads, kv_heads=heads, dim_head=head_dim, cross_attention_dim=kv_dim
        )
        self.ff = FeedForward(dim, mult=ffn_mult, activation_fn="gelu-approximate")
        self.scale_shift_table = nn.Parameter(torch.randn(6, dim) / dim**0.5)

    def project_kv(self, x_kv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """K/V source [B, S, D_wm] (already K/V-normalised) -> K, V [B, heads, S, head_dim] (cacheable)."""
        a = self.attn2
        k = a.norm_k(a.to_k(x_kv)).unflatten(2, (self.heads, -1)).transpose(1, 2)
        v = a.to_v(x_kv).unflatten(2, (self.heads, -1)).transpose(1, 2)
        return k, v

    def forward(
        self,
        x: torch.Tensor,
        temb: torch.Tensor,
        rope: tuple[torch.Tensor, torch.Tensor],
        k: torch.Tensor,
        v: torch.Tensor,
    ) -> torch.Tensor:
        """x [B, S, D], temb [B, S, 6D], rope cos/sin [1, S, D], K/V [B, H, S_kv, hd] -> [B, S, D]."""
        b, s = x.shape[:2]
        ada = self.scale_shift_table[None, None] + temb.reshape(b, s, 6, -1)
        shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp = ada.unbind(dim=2)
        h = self.norm1(x) * (1 + scale_msa) + shift_msa
        x = x + self.attn1(h, image_rotary_emb=(rope[0].expand(b, -1, -1), rope[1].expand(b, -1, -1))) * gate_msa
        a = self.attn2  # input not normed, residual ungated (upstream)
        q = a.norm_q(a.to_q(x)).unflatten(2, (self.heads, -1)).transpose(1, 2)
        ca = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).flatten(2)
        x = x + a.to_out[0](ca)
        h = self.norm2(x) * (1 + scale_mlp) + shift_mlp
        return x + self.ff(h) * gate_mlp


class ActionExpert(nn.Module):
    """v^a_theta(h, sigma): flow-matching velocity over the 54-step action chunk, conditioned on DiT layers."""

    def __init__(self, cfg: ModelConfig, action_dim: int | None = None) -> None:
        """action_dim overrides the layout's action width (upstream checkpoints of other robots, e.g. GE-Act's 14)."""
        super().__init__()
        a = cfg.action
        dim = a.inner_dim
        n_act = cfg.action_dim if action_dim is None else int(action_dim)
        self.cfg = cfg
        self.dim = dim
        self.kv_norm = a.kv_norm
        self.kv_norm_eps = a.kv_norm_eps
        self.proj_in = nn.Linear(n_act, dim)  # noisy actions and the state token alike
        self.scale_shift_table = nn.Parameter(torch.randn(2, dim) / dim**0.5)
        self.time_embed = AdaLayerNormSingle(dim, use_additional_conditions=False)
        self.blocks = nn.ModuleList(
            ActionExpertBlock(dim, a.heads, a.head_dim, cfg.dit.inner_dim, a.ffn_mult) for _ in range(cfg.dit.num_layers)
        )
        self.norm_out = nn.LayerNorm(dim, eps=1e-6, elementwise_affine=False)
        self.proj_out = nn.Linear(dim, n_act)
        self.gradient_checkpointing = False

    def build_cache(self, hidden: list[torch.Tensor], n_visual_tokens: int) -> KVCache:
        """Per-block K/V from each DiT block's output [B, V*L, D_wm] (computed once per chunk)."""
        cache: KVCache = []
        for blk, hs in zip(self.blocks, hidden, strict=True):
            x = kv_rms_split(hs, n_visual_tokens, self.kv_norm_eps) if self.kv_norm else hs
            cache.append(blk.project_kv(x))
        return cache

    def forward(
        self,
        noisy_actions: torch.Tensor,
        timestep: torch.Tensor,
        state_token: torch.Tensor | None,
        cache: KVCache,
    ) -> torch.Tensor:
        """noisy_actions [B, 54, A], timestep [B] (sigma in [0, 1]) or [B, 54] (sigma*1000 per token, upstream),
        state_token [B, A] or [B, 1, A] in the action layout (None: no state token) -> velocity [B, 54, A]."""
        b, n = noisy_actions.shape[:2]
        ts = timestep.float()
        if ts.dim() == 1:
            ts = (ts * 1000.0)[:, None].expand(b, n)
        x = noisy_actions
        if state_token is not None:
            st = state_token.reshape(b, 1, -1).to(x.dtype)
            x = torch.cat([st, x], dim=1)
            ts = torch.cat([torch.zeros_like(ts[:, :1]), ts], dim=1)  # the state token is clean
        x = self.proj_in(x)
        s = x.shape[1]
        temb, emb = self.time_embed(ts.reshape(-1), batch_size=b, hidden_dtype=x.dtype)
        temb, emb = temb.view(b, s, -1), emb.view(b, s, -1)
        a = self.cfg.action
        rope = action_rope(s, self.dim, a.rope_base_len, a.rope_theta, x.device)
        for blk, (k, v) in zip(self.blocks, cache, strict=True):
            if self.gradient_checkpointing and torch.is_grad_enabled():
                x = checkpoint(blk, x, temb, rope, k, v, use_reentrant=False)
            else:
                x = blk(x, temb, rope, k, v)
        shift, scale = (self.scale_shift_table[None, None] + emb[:, :, None]).unbind(dim=2)
        x = self.norm_out(x) * (1 + scale) + shift
        if state_token is not None:
            x = x[:, 1:]
        return self.proj_out(x)


__all__ = ["ActionExpert", "ActionExpertBlock", "KVCache", "action_rope", "apply_rotary_emb", "kv_rms_split"]
