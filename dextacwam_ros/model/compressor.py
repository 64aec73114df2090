"""Finger- and pose-aware tactile compressor A_theta: five finger latents -> one hand latent (appendix)."""

from __future__ import annotations

import torch
from torch import nn

from dextacwam_ros.model.config import ModelConfig


class PreLNBlock(nn.Module):
    """Pre-LN transformer block over a token set: x + MHA(LN x), then x + FFN(LN x)."""

    def __init__(self, dim: int, heads: int, ffn_dim: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(dim)
        self.ff = nn.Sequential(nn.Linear(dim, ffn_dim), nn.GELU(), nn.Linear(ffn_dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[S, N, D] -> [S, N, D]."""
        h = self.norm1(x)
        x = x + self.attn(h, h, h, need_weights=False)[0]
        return x + self.ff(self.norm2(x))


class PoseEncoder(nn.Module):
    """E_q: Linear(22->128)-LN-GELU-Linear(128->C)-LN (authors' sizes)."""

    def __init__(self, pose_dim: int, hidden: int, dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(pose_dim, hidden), nn.LayerNorm(hidden), nn.GELU(), nn.Linear(hidden, dim), nn.LayerNorm(dim)
        )

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        return self.net(pose)


class SpaceTimeBlock(nn.Module):
    """Divided space-time attention: temporal attention over T_lat per cell, then spatial over h*w, then FFN."""

    def __init__(self, dim: int, heads: int, ffn_dim: int, t_max: int, hw: int) -> None:
        super().__init__()
        self.t_pos = nn.Parameter(torch.randn(t_max, dim) * 0.02)
        self.s_pos = nn.Parameter(torch.randn(hw, dim) * 0.02)
        self.norm_t = nn.LayerNorm(dim)
        self.attn_t = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm_s = nn.LayerNorm(dim)
        self.attn_s = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm_ff = nn.LayerNorm(dim)
        self.ff = nn.Sequential(nn.Linear(dim, ffn_dim), nn.GELU(), nn.Linear(ffn_dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[B, T, HW, D] -> [B, T, HW, D]."""
        b, t, hw, d = x.shape
        xt = x.permute(0, 2, 1, 3).reshape(b * hw, t, d)
        h = self.norm_t(xt + self.t_pos[:t])
        xt = xt + self.attn_t(h, h, h, need_weights=False)[0]
        xs = xt.reshape(b, hw, t, d).permute(0, 2, 1, 3).reshape(b * t, hw, d)
        h = self.norm_s(xs + self.s_pos)
        xs = xs + self.attn_s(h, h, h, need_weights=False)[0]
        xs = xs + self.ff(self.norm_ff(xs))
        return xs.reshape(b, t, hw, d)


class FlowHead(nn.Module):
    """Stage-1 auxiliary head: latent grid [.., C, T, h, w] -> marker flow [.., K, T, up*h, up*w]."""

    def __init__(self, in_dim: int, hidden: int, out_channels: int, upsample: int) -> None:
        super().__init__()
        self.out_channels = out_channels
        self.upsample = upsample
        self.net = nn.Sequential(
            nn.Conv2d(in_dim, hidden, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(hidden, out_channels * upsample * upsample, 1),
            nn.PixelShuffle(upsample),
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        lead, (c, t, h, w) = z.shape[:-4], z.shape[-4:]
        x = z.reshape(-1, c, t, h, w).permute(0, 2, 1, 3, 4).reshape(-1, c, h, w)
        y = self.net(x)  # [N*T, K, up*h, up*w]
        y = y.reshape(-1, t, self.out_channels, h * self.upsample, w * self.upsample).permute(0, 2, 1, 3, 4)
        return y.reshape(*lead, self.out_channels, t, h * self.upsample, w * self.upsample)


class TactileCompressor(nn.Module):
    """A_theta(Z, q): per-cell 6-token set encoding + softmax finger average + pose + space-time refinement."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.compressor
        flags = c.flags
        d = cfg.latent_channels
        h, w = cfg.latent_hw
        n_f = cfg.fingers_per_hand
        self.pooling: str = flags["pooling"]
        self.use_pose: bool = flags["pose"]
        self.use_temporal: bool = flags["temporal"]
        self.use_finger_id: bool = flags["finger_id"]
        self.n_fingers = n_f
        self.t_max = cfg.t_lat

        self.hand_query = nn.Parameter(torch.randn(cfg.num_hands, d) * 0.02)  # q_hand (one per hand)
        self.spatial_bias = nn.Parameter(torch.randn(h * w, d) * 0.02)  # p_{h,w}
        self.finger_embed = nn.Parameter(torch.randn(n_f, d) * 0.02) if self.use_finger_id else None  # e_i
        self.finger_logits = nn.Parameter(torch.zeros(n_f))  # l: uniform finger average at init
        self.alpha = nn.Parameter(torch.zeros(()))  # residual gain of the set/pool output
        if self.pooling == "self":
            self.set_encoder = nn.ModuleList(PreLNBlock(d, c.heads, c.ffn_dim) for _ in range(c.set_layers))
            self.pool_attn = None
        else:
            self.set_encoder = None
            self.pool_attn = nn.MultiheadAttention(d, c.heads, batch_first=True)
        if self.use_pose:
            self.pose_encoder = PoseEncoder(cfg.hand_pose_dim, c.pose_hidden, d)
            self.alpha_pose = nn.Parameter(torch.zeros(()))  # alpha_q
        else:
            self.pose_encoder = None
            self.alpha_pose = None
        if self.use_temporal:
            self.refine = nn.ModuleList(
                SpaceTimeBlock(d, c.st_heads, c.st_ffn_dim, cfg.t_lat, h * w) for _ in range(c.st_blocks)
            )
            self.alpha_time = nn.Parameter(torch.zeros(()))  # alpha_t
        else:
            self.refine = None
            self.alpha_time = None
        # Stage-1 heads (training only): pre-fusion per finger, post-fusion all fingers from the hand latent.
        self.flow_head_pre = FlowHead(d, c.flow_hidden, c.flow_channels, c.flow_upsample)
        self.flow_head_post = FlowHead(d, c.flow_hidden, c.flow_channels * n_f, c.flow_upsample)

    def forward(
        self, fingers: torch.Tensor, hand: torch.Tensor | int, hand_pose: torch.Tensor | None = None
    ) -> torch.Tensor:
        """fingers [B, 5, C, T, h, w], hand [B] (0 left / 1 right), hand_pose [B, T, P] or [B, P] -> [B, C, T, h, w]."""
        b, n_f, d, t, h, w = fingers.shape
        hand_idx = torch.as_tensor(hand, device=fingers.device).long().reshape(-1).expand(b)
        z = fingers.permute(0, 3, 4, 5, 1, 2).reshape(b, t, h * w, n_f, d)  # per cell: 5 finger tokens

        # Softmax-weighted finger average (exactly the uniform mean at init).
        weights = torch.softmax(self.finger_logits, dim=0)
        avg = torch.einsum("bthfd,f->bthd", z, weights)

        query = self.hand_query[hand_idx].view(b, 1, 1, d) + self.spatial_bias.view(1, 1, h * w, d)
        if self.use_pose and hand_pose is not None:
            pose = hand_pose if hand_pose.dim() == 3 else hand_pose[:, None].expand(b, t, hand_pose.shape[-1])
            query = query + self.alpha_pose * self.pose_encoder(pose).view(b, t, 1, d)
        query = query.expand(b, t, h * w, d)
        tokens = z + self.finger_embed.view(1, 1, 1, n_f, d) if self.finger_embed is not None else z

        q = query.reshape(-1, 1, d)
        kv = tokens.reshape(-1, n_f, d)
        if self.set_encoder is not None:
            x = torch.cat([q, kv], dim=1)  # the 6-token set S_{t,h,w}
            for blk in self.set_encoder:
                x = blk(x)
            fused = x[:, 0]
        else:
            fused = self.pool_attn(q, kv, kv, need_weights=False)[0][:, 0]
        z_tilde = avg + self.alpha * fused.view(b, t, h * w, d)

        if self.refine is not None:
            refined = z_tilde
            for blk in self.refine:
                refined = blk(refined)
            z_tilde = z_tilde + self.alpha_time * (refined - z_tilde)
        return z_tilde.reshape(b, t, h, w, d).permute(0, 4, 1, 2, 3).contiguous()

    def flow_pre(self, fingers: torch.Tensor) -> torch.Tensor:
        """Pre-fusion flow: [B, 5, C, T, h, w] -> [B, 5, K, T, 4h, 4w]."""
        return self.flow_head_pre(fingers)

    def flow_post(self, hand_latent: torch.Tensor) -> torch.Tensor:
        """Post-fusion flow of all five fingers from the hand latent: [B, C, T, h, w] -> [B, 5, K, T, 4h, 4w]."""
        y = self.flow_head_post(hand_latent)
        b, _, t, hh, ww = y.shape
        return y.view(b, self.n_fingers, -1, t, hh, ww)


def flow_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Square-root-magnitude-aware flow MSE: weight 1 + sqrt(|flow|) per cell (channel axis = -4)."""
    mag = target.pow(2).sum(dim=-4, keepdim=True).sqrt()
    weight = 1.0 + mag.sqrt()
    return (weight * (pred - target).pow(2)).mean() / weight.mean()


def stage1_loss(
    compressor: TactileCompressor,
    fingers: torch.Tensor,
    hand: torch.Tensor | int,
    hand_pose: torch.Tensor | None,
    flow_target: torch.Tensor,
    lambda_loc: float = 1.0,
    lambda_loc_pre: float = 0.3,
) -> dict[str, torch.Tensor]:
    """Stage-1 objective: lambda_loc * post-fusion + lambda_loc_pre * pre-fusion flow losses."""
    hand_latent = compressor(fingers, hand, hand_pose)
    pre = flow_loss(compressor.flow_pre(fingers), flow_target)
    post = flow_loss(compressor.flow_post(hand_latent), flow_target)
    return {"pre": pre, "post": post, "total": lambda_loc * post + lambda_loc_pre * pre}


__all__ = ["TactileCompressor", "FlowHead", "flow_loss", "stage1_loss"]
