"""DexTacWAM: tactile encoder + compressor, visuo-tactile world model and action expert in one module.

A vision-only config (tactile_mode "none") builds the same model with an empty tactile segment: no gray->RGB
adapter and no compressor (`gray_to_rgb` and `compressor` are None, so the state dict has no tactile keys), the
world model and the action expert over the camera views alone, and every tactile method refuses its input.
"""

from __future__ import annotations

import torch
from torch import nn

from dextacwam_ros.model.action_expert import ActionExpert
from dextacwam_ros.model.compressor import TactileCompressor
from dextacwam_ros.model.config import ModelConfig
from dextacwam_ros.model.errors import ObservationError
from dextacwam_ros.model.observation import as_float_tensor, as_uint8_tensor
from dextacwam_ros.model.vae import GrayToRGB, build_vae, encode_mode
from dextacwam_ros.model.world_model import VisuoTactileWorldModel


def require_tactile(model: nn.Module, name: str) -> None:
    """Refuse a tactile input given to a vision-only model (tactile_mode "none"), naming the input."""
    if not model.cfg.has_tactile:
        raise ObservationError(f"{name}: this model has no tactile views (tactile_mode 'none'); it takes no tactile "
                               "input")


def _to_unit(x_u8: torch.Tensor, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """uint8 [0, 255] -> float [-1, 1] (x / 127.5 - 1)."""
    return x_u8.to(device=device, dtype=dtype) / 127.5 - 1.0


class DexTacWAM(nn.Module):
    """The full model; sub-modules: vae (frozen), gray_to_rgb, compressor, world_model, action_expert.

    gray_to_rgb and compressor are None in a vision-only config (tactile_mode "none")."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.vae, self.vae_source = build_vae(cfg)
        self.gray_to_rgb: GrayToRGB | None = None
        self.compressor: TactileCompressor | None = None
        if cfg.has_tactile:
            self.gray_to_rgb = GrayToRGB(cfg.fingers_per_hand, per_finger=cfg.tactile_adapter == "per_finger")
            self.compressor = TactileCompressor.from_config(cfg)
        self.world_model = VisuoTactileWorldModel(cfg)
        self.action_expert = ActionExpert(cfg)

    # ---- bookkeeping -------------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return self.action_expert.proj_out.weight.device

    @property
    def dtype(self) -> torch.dtype:
        """Compute dtype of the compressor, world model and action expert."""
        return self.action_expert.proj_out.weight.dtype

    @property
    def vae_dtype(self) -> torch.dtype:
        if self.gray_to_rgb is not None:
            return self.gray_to_rgb.conv.weight.dtype
        return next(self.vae.encoder.parameters()).dtype

    def set_compute_dtype(self, dtype: torch.dtype, vae_dtype: torch.dtype | None = None) -> DexTacWAM:
        """Cast world model and action expert to dtype; the VAE (+ adapter) to vae_dtype. The compressor stays
        float32: the training stages cache its float32 outputs (docs/architecture.md decision 20), and it is small
        (6.9 M parameters at paper scale)."""
        for part in (self.world_model, self.action_expert):
            if part is not None:
                part.to(dtype)
        if self.compressor is not None:
            self.compressor.float()
        if vae_dtype is not None:
            self.vae.to(vae_dtype)
            if self.gray_to_rgb is not None:
                self.gray_to_rgb.to(vae_dtype)
        return self

    def train(self, mode: bool = True) -> DexTacWAM:
        super().train(mode)
        self.vae.eval()  # frozen: always in eval mode
        return self

    # ---- encoders (no grad) ---------------------------------------------------------------------
    @torch.no_grad()
    def encode_visual(self, frames_u8: torch.Tensor) -> torch.Tensor:
        """RGB uint8 [N, H, W, 3] -> latents [N, C, 1, h, w]; one frame = one latent slot."""
        hh, ww = self.cfg.image_hw
        frames_u8 = as_uint8_tensor("frames_u8", frames_u8, (-1, hh, ww, 3))
        x = _to_unit(frames_u8, self.device, self.vae_dtype).permute(0, 3, 1, 2)[:, :, None]
        return encode_mode(self.vae, x, normalize=True)

    @torch.no_grad()
    def encode_tactile_frames(self, fing_u8: torch.Tensor, frames_per_pass: int | None = None) -> torch.Tensor:
        """Gray uint8 [N, 5, H, W] -> [N, 5, C, 1, h, w]; each frame encoded alone (memory frames).

        frames_per_pass: at most this many frames per VAE encoder pass (None: all at once). The
        encoder's full-resolution activations scale with it; on a CPU, smaller passes are slower
        (one frame per pass: 2x the time of one hand's five frames at once on the tiny config)."""
        require_tactile(self, "fing_u8")
        hh, ww = self.cfg.image_hw
        nf = self.cfg.fingers_per_hand
        fing_u8 = as_uint8_tensor("fing_u8", fing_u8, (-1, nf, hh, ww))
        n = fing_u8.shape[0]
        rgb = self.gray_to_rgb(_to_unit(fing_u8, self.device, self.vae_dtype)).reshape(n * nf, 3, hh, ww)
        step = n * nf if frames_per_pass is None else max(1, int(frames_per_pass))
        z = torch.cat([encode_mode(self.vae, rgb[i:i + step, :, None], normalize=False)
                       for i in range(0, n * nf, step)])
        return z.reshape(n, nf, *z.shape[1:])

    @torch.no_grad()
    def encode_tactile_future(self, fing_u8: torch.Tensor, fingers_per_pass: int | None = None) -> torch.Tensor:
        """Gray uint8 [5, H, W] -> [5, C, 2, h, w]: the current frame repeated 9x, encoded as ONE clip
        per finger (fingers_per_pass: at most this many fingers' clips per VAE pass; None: all)."""
        require_tactile(self, "fing_u8")
        hh, ww = self.cfg.image_hw
        nf = self.cfg.fingers_per_hand
        fing_u8 = as_uint8_tensor("fing_u8", fing_u8, (nf, hh, ww))
        rgb = self.gray_to_rgb(_to_unit(fing_u8, self.device, self.vae_dtype)[None])[0]  # [5, 3, H, W]
        step = nf if fingers_per_pass is None else max(1, int(fingers_per_pass))
        t = self.cfg.video_chunk_frames
        return torch.cat([encode_mode(self.vae, rgb[i:i + step, :, None].expand(-1, 3, t, hh, ww).contiguous(),
                                      normalize=False) for i in range(0, nf, step)])

    def tactile_latents(self, gray: torch.Tensor) -> torch.Tensor:
        """Differentiable stage-1 path: gray [N, 5, T, H, W] in [-1, 1] -> adapter -> frozen VAE.

        Returns [N, 5, C, T', h, w] (T = 1 -> 1 slot, T = 9 -> 2 slots); gradients reach gray_to_rgb
        through the frozen encoder.
        """
        require_tactile(self, "gray")
        n, nf, t, hh, ww = gray.shape
        x = gray.to(self.device, self.vae_dtype).permute(0, 2, 1, 3, 4).reshape(n * t, nf, hh, ww)
        rgb = self.gray_to_rgb(x).view(n, t, nf, 3, hh, ww).permute(0, 2, 3, 1, 4, 5)
        rgb = rgb.reshape(n * nf, 3, t, hh, ww)
        z = encode_mode(self.vae, rgb.contiguous(), normalize=False)
        return z.reshape(n, nf, *z.shape[1:])

    @torch.no_grad()
    def compress(self, hand: int, finger_latents: torch.Tensor, hand_pose: torch.Tensor | None) -> torch.Tensor:
        """Five finger latents [5, C, T, h, w] + z-scored hand pose [T, 22] or [22] -> hand latent [C, T, h, w]."""
        require_tactile(self, "finger_latents")
        cfg = self.cfg
        if hand not in range(cfg.num_hands):
            raise ObservationError(f"hand: {hand!r}; expected 0 (left) .. {cfg.num_hands - 1}")
        h, w = cfg.latent_hw
        if not isinstance(finger_latents, torch.Tensor) or finger_latents.dim() != 5:
            got = list(finger_latents.shape) if isinstance(finger_latents, torch.Tensor) else type(finger_latents)
            want = f"[{cfg.fingers_per_hand}, {cfg.latent_channels}, T, {h}, {w}]"
            raise ObservationError(f"finger_latents: {got}; expected {want}")
        t = finger_latents.shape[2]
        if not 1 <= t <= cfg.t_lat:
            raise ObservationError(f"finger_latents: T={t}; expected 1..{cfg.t_lat} latent slots")
        z = as_float_tensor("finger_latents", finger_latents, (cfg.fingers_per_hand, cfg.latent_channels, t, h, w))
        cdt = next(self.compressor.parameters()).dtype  # float32 after set_compute_dtype
        pose = None
        if hand_pose is not None:
            p = cfg.hand_pose_dim
            hp = torch.as_tensor(hand_pose)
            pose = as_float_tensor("hand_pose", hp, (t, p) if hp.dim() == 2 else (p,))
            pose = pose.to(self.device, cdt)[None]
        out = self.compressor(z.to(self.device, cdt)[None], pose)
        return out[0].to(z.dtype)

    # ---- world-model inputs -------------------------------------------------------------------------
    def task_tokens(self, task: int | torch.Tensor | list, batch: int = 1) -> torch.Tensor:
        """Task id(s) -> learned tokens (dit.task_source "learned"), or a precomputed text embedding
        [L_txt, C_cap] / [B, L_txt, C_cap] -> [B, L_txt, C_cap]."""
        if isinstance(task, torch.Tensor) and task.is_floating_point():
            t = task.to(self.device, self.dtype)
            return t[None].expand(batch, *t.shape) if t.dim() == 2 else t
        if self.world_model.task_embed is None:
            raise ObservationError("task: this config takes text embeddings (dit.task_source 'text'), got a task id")
        idx = torch.as_tensor(task, device=self.device).long().reshape(-1)
        if idx.numel() == 1:
            idx = idx.expand(batch)
        return self.world_model.task_embed[idx]

    def noised_latents(
        self,
        clean: torch.Tensor,
        future_noise: torch.Tensor,
        sigma: float | torch.Tensor = 1.0,
        memory_noise: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """World-model input: memory slots clean (timestep 0), future slots (1-sigma)*z + sigma*eps.

        clean [B, V, C, T_lat, h, w] (visual views first; unknown futures may be zeros),
        future_noise [B, V, C, T_fut, h, w], sigma scalar or [B] in (0, 1],
        memory_noise: optional [B, V, C, T_mem, h, w] already scaled (training adds 0.1 noise)
        -> (latents [B, V, C, T_lat, h, w], timesteps [B, V, T_lat] = sigma * 1000 on noised slots).
        """
        cfg = self.cfg
        b, v = clean.shape[:2]
        vv, tm = cfg.num_visual_views, cfg.memory_frames
        sig = torch.as_tensor(sigma, device=clean.device, dtype=clean.dtype).reshape(-1).expand(b)
        s6 = sig.view(b, 1, 1, 1, 1, 1)
        memory = clean[:, :, :, :tm]
        if memory_noise is not None:
            memory = memory + memory_noise
        future = (1 - s6) * clean[:, :, :, tm:] + s6 * future_noise
        noised_views = torch.ones(v, dtype=torch.bool, device=clean.device)
        if cfg.dit.tactile_future_input == "observed":
            noised_views[vv:] = False
            future = torch.where(noised_views.view(1, v, 1, 1, 1, 1), future, clean[:, :, :, tm:])
        latents = torch.cat([memory, future], dim=3)
        ts = torch.zeros(b, v, cfg.t_lat, device=clean.device, dtype=torch.float32)
        ts[:, :, tm:] = sig.view(b, 1, 1).float() * 1000.0 * noised_views.view(1, v, 1).float()
        return latents, ts

    def observation_latents(self, visual_memory: torch.Tensor, tactile: torch.Tensor) -> torch.Tensor:
        """[B, V_v, C, T_mem, h, w] + [B, V_t, C, T_lat, h, w] -> clean [B, V, C, T_lat, h, w] (visual future 0).

        V_t = 0 (vision-only): tactile is the empty [B, 0, C, T_lat, h, w] segment and V = V_v."""
        b, vv, c, _, h, w = visual_memory.shape
        pad = visual_memory.new_zeros(b, vv, c, self.cfg.t_future, h, w)
        return torch.cat([torch.cat([visual_memory, pad], dim=3), tactile], dim=1)


def build_model(
    cfg: ModelConfig,
    seed: int = 0,
    device: str | torch.device = "cpu",
    dtype: torch.dtype | None = None,
    vae_dtype: torch.dtype | None = None,
) -> DexTacWAM:
    """Build DexTacWAM deterministically from cfg (eval mode); device="meta" allocates nothing.

    dtype (e.g. torch.bfloat16) casts the world model and action expert after the seeded fp32 init (the
    compressor stays float32); vae_dtype does the same for the frozen VAE (default: left in float32).
    """
    dev = torch.device(device)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        if dev.type == "meta":
            with torch.device("meta"):
                model = DexTacWAM(cfg)
        else:
            model = DexTacWAM(cfg).to(dev)
    if dtype is not None or vae_dtype is not None:
        model.set_compute_dtype(dtype or model.dtype, vae_dtype)
    return model.eval()
