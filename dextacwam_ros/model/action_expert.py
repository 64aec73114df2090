"""Per-modality K/V-normalised action expert (paper §3.4, Eqs. 4-5): one block per DiT block."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from diffusers.models.attention import FeedForward
from diffusers.models.normalization import AdaLayerNormSingle, RMSNorm
from diffusers.models.transformers.transformer_ltx import LTXAttention
from torch import nn

from dextacwam_ros.model.config import ModelConfig

KVCache = list[tuple[torch.Tensor, torch.Tensor]]  # per block: K, V as [B, heads, S_kv, head_dim]


def kv_rms_split(x: torch.Tensor, n_visual: int, eps: float) -> torch.Tensor:
    """Eq. 4: [RMS_v(x[:, :V_v L]) || RMS_tau(x[:, V_v L:])], parameter-free RMSNorm over features."""
    d = x.shape[-1]
    vis = F.rms_norm(x[:, :n_visual], (d,), eps=eps)
    tac = F.rms_norm(x[:, n_visual:], (d,), eps=eps)
    return torch.cat([vis, tac], dim=1)


class ActionExpertBlock(nn.Module):
    """adaLN block: self-attention (1-D rotary) over state + action tokens, cross-attention to cached K/V, FFN."""

    def __init__(self, dim: int, heads: int, head_dim: int, kv_dim: int, ffn_mult: int) -> None:
        super().__init__()
        self.heads = heads
        self.norm1 = RMSNorm(dim, eps=1e-6, elementwise_affine=False)
        self.attn1 = LTXAttention(query_dim=dim, heads=heads, kv_heads=heads, dim_head=head_dim)  # dim -> H*hd -> dim
        self.attn2 = LTXAttention(
            query_dim=dim, heads=heads, kv_heads=heads, dim_head=head_dim, cross_attention_dim=kv_dim
        )
        self.norm2 = RMSNorm(dim, eps=1e-6, elementwise_affine=False)
        self.ff = FeedForward(dim, mult=ffn_mult, activation_fn="gelu-approximate")
        self.scale_shift_table = nn.Parameter(torch.randn(6, dim) / dim**0.5)

    def project_kv(self, x_kv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised DiT hidden states [B, S, D_wm] -> K, V [B, heads, S, head_dim] (the cacheable part)."""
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
        """x [B, S, D], temb [B, 1, 6D], rope cos/sin [1, S, H*hd], K/V [B, H, S_kv, hd] -> [B, S, D]."""
        b = x.shape[0]
        ada = self.scale_shift_table[None, None] + temb.reshape(b, temb.shape[1], 6, -1)
        shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp = ada.unbind(dim=2)
        h = self.norm1(x) * (1 + scale_msa) + shift_msa
        x = x + self.attn1(h, image_rotary_emb=rope) * gate_msa
        a = self.attn2
        q = a.norm_q(a.to_q(x)).unflatten(2, (self.heads, -1)).transpose(1, 2)
        ca = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).flatten(2)
        x = x + a.to_out[0](ca)
        h = self.norm2(x) * (1 + scale_mlp) + shift_mlp
        return x + self.ff(h) * gate_mlp


def rope_1d(
    n: int, heads: int, head_dim: int, theta: float, device: torch.device, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor]:
    """1-D rotary cos/sin [1, n, heads*head_dim] in LTX's interleaved-pair layout, same bands in every head."""
    inv = theta ** (-torch.arange(0, head_dim, 2, device=device, dtype=torch.float32) / head_dim)
    ang = torch.arange(n, device=device, dtype=torch.float32)[:, None] * inv[None]  # [n, hd/2]
    cos = ang.cos().repeat_interleave(2, dim=-1).repeat(1, heads)
    sin = ang.sin().repeat_interleave(2, dim=-1).repeat(1, heads)
    return cos[None].to(dtype), sin[None].to(dtype)


class ActionExpert(nn.Module):
    """v^a_theta(h, sigma): flow-matching velocity over the 54-step action chunk, conditioned on DiT layers."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        a = cfg.action
        self.cfg = cfg
        dim = a.model_dim
        self.dim = dim
        self.heads = a.heads
        self.head_dim = a.head_dim
        self.kv_norm = a.kv_norm
        self.kv_norm_eps = a.kv_norm_eps
        self.chunk = cfg.action_chunk
        self.state_in = nn.Linear(cfg.state_dim, dim)
        self.action_in = nn.Linear(cfg.action_dim, dim)
        self.time_embed = AdaLayerNormSingle(dim)
        self.blocks = nn.ModuleList(
            ActionExpertBlock(dim, a.heads, a.head_dim, cfg.dit.inner_dim, a.ffn_mult)
            for _ in range(cfg.dit.num_layers)
        )
        self.norm_out = nn.LayerNorm(dim, eps=1e-6, elementwise_affine=False)
        self.scale_shift_table = nn.Parameter(torch.randn(2, dim) / dim**0.5)
        self.proj_out = nn.Linear(dim, cfg.action_dim)

    def build_cache(self, hidden: list[torch.Tensor], n_visual_tokens: int) -> KVCache:
        """Per-block K/V from each DiT block's hidden states [B, V*L, D_wm] (computed once per chunk)."""
        cache: KVCache = []
        for blk, hs in zip(self.blocks, hidden, strict=True):
            x = kv_rms_split(hs, n_visual_tokens, self.kv_norm_eps) if self.kv_norm else hs
            cache.append(blk.project_kv(x))
        return cache

    def forward(
        self, noisy_actions: torch.Tensor, sigma: torch.Tensor, state: torch.Tensor, cache: KVCache
    ) -> torch.Tensor:
        """noisy_actions [B, 54, A], sigma [B] in [0, 1], state [B, S] -> velocity [B, 54, A]."""
        b = noisy_actions.shape[0]
        x = torch.cat([self.state_in(state)[:, None], self.action_in(noisy_actions)], dim=1)  # [B, 1+54, D]
        temb, emb = self.time_embed(sigma.reshape(-1).float() * 1000.0, batch_size=b, hidden_dtype=x.dtype)
        temb = temb.view(b, 1, -1)
        rope = rope_1d(x.shape[1], self.heads, self.head_dim, self.cfg.action.rope_theta, x.device, x.dtype)
        for blk, (k, v) in zip(self.blocks, cache, strict=True):
            x = blk(x, temb, rope, k, v)
        shift, scale = (self.scale_shift_table[None] + emb.view(b, 1, -1)).unbind(dim=1)
        x = self.norm_out(x[:, 1:]) * (1 + scale[:, None]) + shift[:, None]
        return self.proj_out(x)
