"""Finger- and pose-aware tactile compressor A_theta and its stage-1 flow heads (the authors' v0d encoder).

Five per-finger LTX latents [B, 5, C, T, h, w] -> one hand latent [B, C, T, h, w]. The architecture and
the parameter names follow the authors' stage-1 model (DexTacWAM `VisualVAEAdapterModel`, v0d_full):
the project key of an upstream stage-1 key is the upstream key with `adapter.` replaced by `compressor.`,
and `modality_embed` / `aux_flow_post` / `aux_flow_pre` live inside the compressor as well (see
`dextacwam_ros.model.upstream_keys`). Numerical equivalence with the upstream forward is tested against
the fixture `dextacwam_stage1_tiny.safetensors` (test/test_upstream_stage1.py).

Per latent cell (b, t, h, w), "full" variant:
    tokens   = [hand_query + pos_embed[h, w] + alpha_pose * PoseEncoder(pose_t)] + [z_f + finger_embed[f]]_f
    hand_out = final_ln(SetEncoder(tokens))[slot 0]              (3 pre-LN blocks, exact-erf GELU FFN)
    out      = sum_f softmax(finger_logits)_f * z_f + alpha * hand_out        (raw z_f, no finger_embed)
then TimeSformer refinement over (T, h*w): out = out + alpha_temp * (refined - out), and the modality bias:
    z_hand   = out + modality_embed.bias.
All gains (alpha, alpha_pose, alpha_temp) start at 0 and finger_logits at 0, so at init the output is the
uniform finger mean plus the modality bias.

Stage-1 flow heads (LTX-style, diffusers' own LTX blocks so `.conv.` appears in the key names):
    causal conv k=1 -> 2 x [ResNet -> Upsampler stride (1,2,2)] -> [ResNet -> Upsampler stride (8,1,1)]
    -> ResNet -> causal conv k=3;   T_out = 8 * T_lat - 7, spatial x4, output channel-last
    aux_flow_pre  (per finger, shared weights): [B, 5, C, T, h, w] -> [B, 5, T_out, 4h, 4w, 3]
    aux_flow_post (from the hand latent, conv_out 5*3 channels split "(f c)"): [B, C, T, h, w] -> same shape.
diffusers 0.43's LTXVideoCausalConv3d / LTXVideoResnetBlock3d / LTXVideoUpsampler3d are line-for-line the
GE classes the authors instantiate (causal time padding by repeating the first frame, zero spatial padding;
ResNet = parameter-free RMSNorm(eps 1e-8) -> SiLU -> conv, twice, identity shortcut; upsampler without
residual, upscale_factor 1), checked numerically by the fixture test.
"""

from __future__ import annotations

from typing import Any

import torch
from diffusers.models.autoencoders.autoencoder_kl_ltx import (
    LTXVideoCausalConv3d,
    LTXVideoResnetBlock3d,
    LTXVideoUpsampler3d,
)
from torch import nn

from dextacwam_ros.model.config import COMPRESSOR_VARIANTS, ModelConfig
from dextacwam_ros.model.errors import ModelConfigError, ObservationError

# Authors' sqrt-magnitude-aware flow-loss constants (configs/stage1_visual_vae_adapter.yaml, flow_loss block).
FLOW_LOSS_LAMBDA_W = 2.0
FLOW_LOSS_W_MAX = 5.0
FLOW_LOSS_EPS = 1.0e-6
CONTACT_THRESHOLD = 0.5  # px / frame, physical units


# ---- compressor parts ---------------------------------------------------------------------------------
class SetEncoderBlock(nn.Module):
    """Pre-LN block over one 6-token set: x + MHA(ln1 x), then x + FFN(ln2 x); FFN = Linear-GELU(erf)-Linear."""

    def __init__(self, dim: int, heads: int, ffn_dim: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.ln2 = nn.LayerNorm(dim)
        # Indices 0 and 3 hold the Linears (upstream keys ffn.0.* / ffn.3.*).
        self.ffn = nn.Sequential(
            nn.Linear(dim, ffn_dim), nn.GELU(), nn.Dropout(dropout), nn.Linear(ffn_dim, dim), nn.Dropout(dropout)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[N, S, D] -> [N, S, D]."""
        h = self.ln1(x)
        x = x + self.attn(h, h, h, need_weights=False)[0]
        return x + self.ffn(self.ln2(x))


class PoseEncoder(nn.Module):
    """E_q: Linear(P->H) - LayerNorm - GELU - Dropout(0) - Linear(H->C) - LayerNorm; [..., P] -> [..., C]."""

    def __init__(self, pose_dim: int, hidden: int, dim: int) -> None:
        super().__init__()
        # Indices 0, 1, 4, 5 hold parameters (upstream keys pose_encoder.encoder.{0,1,4,5}.*).
        self.encoder = nn.Sequential(
            nn.Linear(pose_dim, hidden), nn.LayerNorm(hidden), nn.GELU(), nn.Dropout(0.0),
            nn.Linear(hidden, dim), nn.LayerNorm(dim),
        )

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        return self.encoder(pose)


class TimeSformerBlock(nn.Module):
    """Divided space-time block on [B, T, S, C]: temporal MHA over T per cell, spatial MHA over S, then FFN.

    Pre-LN, no positional parameters (the authors' _TimeSformerBlock).
    """

    def __init__(self, dim: int, heads: int, ffn_dim: int) -> None:
        super().__init__()
        self.norm_t = nn.LayerNorm(dim)
        self.temporal_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm_s = nn.LayerNorm(dim)
        self.spatial_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm_ffn = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(dim, ffn_dim), nn.GELU(), nn.Dropout(0.0), nn.Linear(ffn_dim, dim),
                                 nn.Dropout(0.0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[B, T, S, C] -> [B, T, S, C]."""
        b, t, s, c = x.shape
        h = self.norm_t(x).permute(0, 2, 1, 3).reshape(b * s, t, c)
        a = self.temporal_attn(h, h, h, need_weights=False)[0]
        x = x + a.reshape(b, s, t, c).permute(0, 2, 1, 3)
        h = self.norm_s(x).reshape(b * t, s, c)
        x = x + self.spatial_attn(h, h, h, need_weights=False)[0].reshape(b, t, s, c)
        return x + self.ffn(self.norm_ffn(x))


class ModalityEmbedding(nn.Module):
    """One learned bias per channel marking a latent as tactile: [B, C, T, h, w] -> same."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(dim))
        nn.init.trunc_normal_(self.bias, std=0.02)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.bias.view(1, -1, 1, 1, 1)


# ---- flow heads ---------------------------------------------------------------------------------------
class FlowUpStage(nn.Module):
    """LTX ResNet block then a pixel-shuffle LTX upsampler (no residual, upscale_factor 1), causal in time."""

    def __init__(self, channels: int, stride: tuple[int, int, int]) -> None:
        super().__init__()
        self.resnet = LTXVideoResnetBlock3d(in_channels=channels, out_channels=channels, is_causal=True)
        self.upsample = LTXVideoUpsampler3d(
            in_channels=channels, stride=stride, is_causal=True, residual=False, upscale_factor=1
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[N, D, T, H, W] -> [N, D, s_t*T - (s_t-1), s_h*H, s_w*W]."""
        return self.upsample(self.resnet(x))


class FlowUpsampleStack(nn.Module):
    """Latent grid -> flow grid: [N, C, T, h, w] -> [N, K, 8T-7, 4h, 4w] (channel-first)."""

    def __init__(self, latent_channels: int, decoder_channels: int, out_channels: int) -> None:
        super().__init__()
        d = decoder_channels
        self.conv_in = LTXVideoCausalConv3d(latent_channels, d, kernel_size=1, stride=1, is_causal=True)
        self.spatial_up_1 = FlowUpStage(d, (1, 2, 2))
        self.spatial_up_2 = FlowUpStage(d, (1, 2, 2))
        self.temporal_up = FlowUpStage(d, (8, 1, 1))
        self.resnet_out = LTXVideoResnetBlock3d(in_channels=d, out_channels=d, is_causal=True)
        self.conv_out = LTXVideoCausalConv3d(d, out_channels, kernel_size=3, stride=1, is_causal=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv_in(x)
        x = self.spatial_up_2(self.spatial_up_1(x))
        x = self.temporal_up(x)
        return self.conv_out(self.resnet_out(x))


class PostFuseFlowHead(FlowUpsampleStack):
    """aux_flow_post: hand latent [B, C, T, h, w] -> all fingers' flow [B, F, 8T-7, 4h, 4w, K] (channel-last)."""

    def __init__(self, latent_channels: int, decoder_channels: int, flow_channels: int, n_fingers: int) -> None:
        super().__init__(latent_channels, decoder_channels, n_fingers * flow_channels)
        self.n_fingers = n_fingers
        self.flow_channels = flow_channels

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        y = super().forward(z)  # [B, F*K, T', H', W'], channels ordered (f c)
        b, _, t, hh, ww = y.shape
        return y.view(b, self.n_fingers, self.flow_channels, t, hh, ww).permute(0, 1, 3, 4, 5, 2)


class PreFuseFlowHead(nn.Module):
    """aux_flow_pre: per-finger latents [B, F, C, T, h, w] -> [B, F, 8T-7, 4h, 4w, K]; one stack for all fingers."""

    def __init__(self, latent_channels: int, decoder_channels: int, flow_channels: int) -> None:
        super().__init__()
        self.stack = FlowUpsampleStack(latent_channels, decoder_channels, flow_channels)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        b, f = z.shape[:2]
        y = self.stack(z.reshape(b * f, *z.shape[2:]))  # [B*F, K, T', H', W']
        return y.view(b, f, *y.shape[1:]).permute(0, 1, 3, 4, 5, 2)


# ---- pose alignment -----------------------------------------------------------------------------------
def align_pose_to_latent(pose: torch.Tensor, t_lat: int) -> torch.Tensor:
    """[B, T_raw, P] -> [B, T_lat, P] (authors' _align_pose_to_lat).

    Identity if T_raw == T_lat, broadcast if T_raw == 1, else frames linspace(0, T_raw - 1, T_lat).round()
    (T = 9 clip, T_lat = 2 -> frames 0 and 8).
    """
    if pose.dim() != 3:
        raise ObservationError(f"hand_pose: shape {list(pose.shape)}; expected [B, T_raw, P]")
    if t_lat < 1:
        raise ObservationError(f"hand_pose: T_lat={t_lat}; expected >= 1")
    t_raw = pose.shape[1]
    if t_raw == t_lat:
        return pose
    if t_raw == 1:
        return pose.expand(pose.shape[0], t_lat, pose.shape[2])
    idx = torch.linspace(0, t_raw - 1, t_lat, device=pose.device).round().long()
    return pose.index_select(1, idx)


# ---- the compressor -----------------------------------------------------------------------------------
class TactileCompressor(nn.Module):
    """A_theta(Z, q): five finger latents (+ hand pose) -> hand latent; owns the stage-1 flow heads.

    One shared hand query serves both hands (the authors' design: the world model tells the two tactile
    views apart through its per-view embedding). Parts a variant switches off are absent (attribute None,
    no state-dict keys); the parts it keeps have the "full" key names.
    """

    def __init__(
        self,
        latent_channels: int | ModelConfig = 128,
        num_fingers: int = 5,
        latent_hw: tuple[int, int] = (6, 8),
        pose_dim: int = 22,
        variant: str = "full",
        heads: int = 8,
        set_layers: int = 3,
        ffn_dim: int = 1024,
        dropout: float = 0.0,
        pose_hidden: int | None = None,
        st_blocks: int = 2,
        st_heads: int = 8,
        st_ffn_dim: int = 512,
        flow_decoder_channels: int = 64,
        flow_channels: int = 3,
        flow_pre_head: bool = True,
    ) -> None:
        super().__init__()
        if variant not in COMPRESSOR_VARIANTS:
            raise ModelConfigError(f"compressor.variant={variant!r}; expected one of {sorted(COMPRESSOR_VARIANTS)}")
        for name, value in (("heads", heads), ("st_heads", st_heads)):
            if value < 1 or latent_channels % value:
                raise ModelConfigError(f"compressor.{name}={value} does not divide latent_channels={latent_channels}")
        if set_layers < 1 or st_blocks < 1:
            raise ModelConfigError(f"compressor.set_layers={set_layers}, st_blocks={st_blocks}; expected >= 1")
        flags = COMPRESSOR_VARIANTS[variant]
        d, (h, w), n_f = latent_channels, latent_hw, num_fingers
        self.variant = variant
        self.latent_channels = d
        self.n_fingers = n_f
        self.latent_hw = (h, w)
        self.pose_dim = pose_dim
        self.pooling: str = flags["pooling"]

        self.hand_query = nn.Parameter(torch.zeros(1, d))  # q_hand, shared by both hands
        self.pos_embed = nn.Parameter(torch.zeros(h, w, d))  # p_{h,w}
        nn.init.trunc_normal_(self.hand_query, std=0.02)
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        if flags["finger_id"]:
            self.finger_embed = nn.Parameter(torch.zeros(n_f, d))  # e_f
            nn.init.trunc_normal_(self.finger_embed, std=0.02)
        else:
            self.register_parameter("finger_embed", None)

        self.blocks: nn.ModuleList | None = None
        self.final_ln: nn.LayerNorm | None = None
        self.q_norm: nn.LayerNorm | None = None
        self.kv_norm: nn.LayerNorm | None = None
        self.attn: nn.MultiheadAttention | None = None
        if self.pooling == "self":
            self.blocks = nn.ModuleList(SetEncoderBlock(d, heads, ffn_dim, dropout) for _ in range(set_layers))
            self.final_ln = nn.LayerNorm(d)
        else:  # cross-attention pooling (the authors' FingerAttentionAdapter)
            self.q_norm = nn.LayerNorm(d)
            self.kv_norm = nn.LayerNorm(d)
            self.attn = nn.MultiheadAttention(d, heads, batch_first=True)

        self.finger_logits = nn.Parameter(torch.zeros(n_f))  # uniform finger mean at init
        self.alpha = nn.Parameter(torch.zeros(1))

        self.pose_encoder: PoseEncoder | None = None
        if flags["pose"]:
            self.pose_encoder = PoseEncoder(pose_dim, pose_hidden or d, d)
            self.alpha_pose = nn.Parameter(torch.zeros(1))
        else:
            self.register_parameter("alpha_pose", None)

        self.timesformer_blocks: nn.ModuleList | None = None
        if flags["temporal"]:
            self.timesformer_blocks = nn.ModuleList(TimeSformerBlock(d, st_heads, st_ffn_dim) for _ in range(st_blocks))
            self.alpha_temp = nn.Parameter(torch.zeros(1))
        else:
            self.register_parameter("alpha_temp", None)

        self.modality_embed = ModalityEmbedding(d)
        self.aux_flow_post = PostFuseFlowHead(d, flow_decoder_channels, flow_channels, n_f)
        self.aux_flow_pre: PreFuseFlowHead | None = (
            PreFuseFlowHead(d, flow_decoder_channels, flow_channels) if flow_pre_head else None
        )

    @classmethod
    def from_config(cls, cfg: ModelConfig) -> TactileCompressor:
        """Build from a ModelConfig: sizes from the layout (fingers, pose width, latent grid) + cfg.compressor."""
        return cls(**compressor_kwargs(cfg))

    # ---- forward ------------------------------------------------------------------------------------
    def _check_fingers(self, fingers: torch.Tensor) -> None:
        want = f"[B, {self.n_fingers}, {self.latent_channels}, T, {self.latent_hw[0]}, {self.latent_hw[1]}]"
        if not isinstance(fingers, torch.Tensor) or fingers.dim() != 6:
            got = list(fingers.shape) if isinstance(fingers, torch.Tensor) else type(fingers).__name__
            raise ObservationError(f"fingers: {got}; expected {want}")
        b, f, c, _, h, w = fingers.shape
        if (f, c, h, w) != (self.n_fingers, self.latent_channels, *self.latent_hw):
            raise ObservationError(f"fingers: shape {list(fingers.shape)}; expected {want}")

    def _pose_at_latent(self, hand_pose: torch.Tensor, b: int, t: int) -> torch.Tensor:
        """[B, P] or [B, T_raw, P] -> [B, T_lat, P]."""
        pose = hand_pose[:, None] if hand_pose.dim() == 2 else hand_pose
        if pose.dim() != 3 or pose.shape[0] != b or pose.shape[2] != self.pose_dim:
            raise ObservationError(
                f"hand_pose: shape {list(hand_pose.shape)}; expected [{b}, T_raw, {self.pose_dim}] or [{b}, "
                f"{self.pose_dim}]"
            )
        return align_pose_to_latent(pose, t)

    def forward(
        self,
        fingers: torch.Tensor,
        hand_pose: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """fingers [B, 5, C, T, h, w] (raw VAE modes), hand_pose [B, T_raw, P] or [B, P] -> [B, C, T, h, w].

        hand_pose is aligned to T by `align_pose_to_latent`. Without a pose the pose term is skipped (the
        authors raise instead). One shared query serves both hands (the world model's view embedding tells them apart).
        """
        self._check_fingers(fingers)
        b, n_f, c, t, h, w = fingers.shape
        n = b * t * h * w
        z = fingers.permute(0, 3, 4, 5, 1, 2).reshape(n, n_f, c)  # one 5-finger set per (b, t, h, w) cell
        kv = z + self.finger_embed.view(1, n_f, c) if self.finger_embed is not None else z

        q = self.hand_query.expand(n, c) + self.pos_embed.view(1, h * w, c).expand(b * t, h * w, c).reshape(n, c)
        if self.pose_encoder is not None and hand_pose is not None:
            pose = self._pose_at_latent(hand_pose.to(fingers), b, t)
            emb = self.pose_encoder(pose)  # [B, T, C]
            q = q + self.alpha_pose * emb.view(b, t, 1, c).expand(b, t, h * w, c).reshape(n, c)
        q = q.unsqueeze(1)

        if self.blocks is not None:
            tokens = torch.cat([q, kv], dim=1)  # [N, 1 + F, C]: hand slot first
            for blk in self.blocks:
                tokens = blk(tokens)
            hand_out = self.final_ln(tokens[:, 0])  # LayerNorm is per token: same as normalising all slots
        else:
            qn, kvn = self.q_norm(q), self.kv_norm(kv)
            hand_out = self.attn(qn, kvn, kvn, need_weights=False)[0][:, 0]

        weights = torch.softmax(self.finger_logits, dim=0)
        base = (z * weights.view(1, n_f, 1)).sum(dim=1)  # raw finger latents, no finger_embed
        out = (base + self.alpha * hand_out).view(b, t, h * w, c)

        if self.timesformer_blocks is not None:
            refined = out
            for blk in self.timesformer_blocks:
                refined = blk(refined)
            out = out + self.alpha_temp * (refined - out)
        out = out.view(b, t, h, w, c).permute(0, 4, 1, 2, 3)
        return self.modality_embed(out)

    def flow_pre(self, fingers: torch.Tensor) -> torch.Tensor:
        """Pre-fusion flow per finger: [B, 5, C, T, h, w] -> [B, 5, 8T-7, 4h, 4w, K] (channel-last)."""
        if self.aux_flow_pre is None:
            raise ModelConfigError("compressor.flow_pre_head=false: this compressor has no pre-fusion flow head")
        return self.aux_flow_pre(fingers)

    def flow_post(self, hand_latent: torch.Tensor) -> torch.Tensor:
        """Post-fusion flow of all fingers from the hand latent: [B, C, T, h, w] -> [B, 5, 8T-7, 4h, 4w, K]."""
        return self.aux_flow_post(hand_latent)


def compressor_kwargs(cfg: ModelConfig) -> dict[str, Any]:
    """TactileCompressor constructor arguments for a ModelConfig."""
    c = cfg.compressor
    return {
        "latent_channels": cfg.latent_channels,
        "num_fingers": cfg.fingers_per_hand,
        "latent_hw": cfg.latent_hw,
        "pose_dim": cfg.hand_pose_dim,
        "variant": c.variant,
        "heads": c.heads,
        "set_layers": c.set_layers,
        "ffn_dim": c.ffn_dim,
        "dropout": c.dropout,
        "pose_hidden": c.pose_hidden,
        "st_blocks": c.st_blocks,
        "st_heads": c.st_heads,
        "st_ffn_dim": c.st_ffn_dim,
        "flow_decoder_channels": c.flow_decoder_channels,
        "flow_channels": c.flow_channels,
        "flow_pre_head": c.flow_pre_head,
    }


def flow_time_steps(t_lat: int) -> int:
    """Frames of the flow heads' output for T_lat latent slots: 8 * T_lat - 7 (1 -> 1, 2 -> 9)."""
    return 8 * t_lat - 7


# ---- stage-1 losses and metrics -------------------------------------------------------------------------
def denormalize_flow(
    flow: torch.Tensor, mean: torch.Tensor | None = None, std: torch.Tensor | None = None
) -> torch.Tensor:
    """Normalised flow [..., K] -> physical units (px / frame): flow * std + mean; identity without stats."""
    if mean is None and std is None:
        return flow
    if mean is None or std is None:
        raise ValueError("denormalize_flow: give both flow mean and std, or neither")
    return flow * std.to(flow).clamp_min(1e-6) + mean.to(flow)


def _check_flow_pair(pred: torch.Tensor, target: torch.Tensor) -> None:
    if target.dim() != 6 or pred.shape != target.shape:
        raise ObservationError(
            f"flow_target: shape {list(target.shape)}, prediction {list(pred.shape)}; expected equal "
            "[B, fingers, T_out, H, W, K] (channel-last)"
        )


def flow_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    flow_mean: torch.Tensor | None = None,
    flow_std: torch.Tensor | None = None,
    lambda_w: float = FLOW_LOSS_LAMBDA_W,
    w_max: float = FLOW_LOSS_W_MAX,
    eps: float = FLOW_LOSS_EPS,
) -> torch.Tensor:
    """Authors' sqrt-magnitude-aware flow MSE on [B, F, T, H, W, K] (channel-last); scalar.

    rel = |target_phys| / mean_{T,H,W}|target_phys| per (sample, finger); w = min(1 + lambda_w * sqrt(rel), w_max)
    (no gradient); loss = sum(w * (pred - target)^2) / (sum(w) * K). All-zero targets give plain MSE.
    """
    _check_flow_pair(pred, target)
    with torch.no_grad():
        mag = torch.linalg.vector_norm(denormalize_flow(target, flow_mean, flow_std), dim=-1, keepdim=True)
        rel = mag / mag.mean(dim=(2, 3, 4), keepdim=True).clamp_min(eps)
        weight = (1.0 + lambda_w * rel.sqrt()).clamp(max=w_max)
    err = (pred - target).pow(2)
    return (err * weight).sum() / (weight.sum() * err.shape[-1]).clamp_min(eps)


def contact_counts(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    threshold: float = CONTACT_THRESHOLD,
    flow_mean: torch.Tensor | None = None,
    flow_std: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Per-finger contact sums of one batch (add them over batches, then `contact_metrics`); each [F] float64.

    A cell is active when |flow_phys| > threshold (physical units); errors are MSE over K in normalised space.
    """
    _check_flow_pair(pred, target)
    gt, pr = target.detach().float(), pred.detach().float()
    gt_active = torch.linalg.vector_norm(denormalize_flow(gt, flow_mean, flow_std), dim=-1) > threshold
    pr_active = torch.linalg.vector_norm(denormalize_flow(pr, flow_mean, flow_std), dim=-1) > threshold
    err = (pr - gt).pow(2).mean(dim=-1)  # [B, F, T, H, W]
    dims = (0, 2, 3, 4)
    act = gt_active.double()
    return {
        "active_sq": (err.double() * act).sum(dims),
        "inactive_sq": (err.double() * (1 - act)).sum(dims),
        "active": act.sum(dims),
        "inactive": (1 - act).sum(dims),
        "pred_active": pr_active.double().sum(dims),
        "true_positive": (gt_active & pr_active).double().sum(dims),
    }


def contact_metrics(counts: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Per-finger [F] metrics from (summed) `contact_counts`: active/inactive MSE, recall, precision, contact ratio.

    recall = TP / active cells (the authors' "active recall"), precision = TP / predicted-active cells.
    """
    one = torch.ones((), dtype=torch.float64)
    return {
        "flow_mse_active": counts["active_sq"] / counts["active"].clamp_min(one),
        "flow_mse_inactive": counts["inactive_sq"] / counts["inactive"].clamp_min(one),
        "recall": counts["true_positive"] / counts["active"].clamp_min(one),
        "precision": counts["true_positive"] / counts["pred_active"].clamp_min(one),
        "contact_ratio": counts["active"] / (counts["active"] + counts["inactive"]).clamp_min(one),
    }


def stage1_loss(
    compressor: TactileCompressor,
    fingers: torch.Tensor,
    hand_pose: torch.Tensor | None,
    flow_target: torch.Tensor,
    lambda_loc: float = 1.0,
    lambda_loc_pre: float = 0.3,
    **flow_kwargs: Any,
) -> dict[str, torch.Tensor]:
    """Stage-1 objective: lambda_loc * flow_loss(post) + lambda_loc_pre * flow_loss(pre).

    fingers [B, 5, C, T_lat, h, w], hand_pose [B, T_raw, P] / [B, P] / None,
    flow_target [B, 5, 8*T_lat-7, 4h, 4w, K]; flow_kwargs go to `flow_loss` (flow_mean, flow_std, ...).
    Returns post, pre (0 without a pre-fusion head), total and the hand latent.
    """
    hand_latent = compressor(fingers, hand_pose)
    post = flow_loss(compressor.flow_post(hand_latent), flow_target, **flow_kwargs)
    if compressor.aux_flow_pre is not None:
        pre = flow_loss(compressor.flow_pre(fingers), flow_target, **flow_kwargs)
    else:
        pre = post.new_zeros(())
    return {"post": post, "pre": pre, "total": lambda_loc * post + lambda_loc_pre * pre, "hand_latent": hand_latent}


__all__ = [
    "FlowUpsampleStack",
    "ModalityEmbedding",
    "PoseEncoder",
    "PostFuseFlowHead",
    "PreFuseFlowHead",
    "SetEncoderBlock",
    "TactileCompressor",
    "TimeSformerBlock",
    "align_pose_to_latent",
    "compressor_kwargs",
    "contact_counts",
    "contact_metrics",
    "denormalize_flow",
    "flow_loss",
    "flow_time_steps",
    "stage1_loss",
]
