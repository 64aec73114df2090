"""Model passes for evaluation: world-model rollout, VAE decoding, window observations, stage-1 flows.

World-model rollout (`rollout_world_model`): multi-step flow-matching denoising of the future video and tactile
latents, the same conventions as training (`model.losses`, `DexTacWAM.noised_latents`) and the same schedule as
the chunk predictor (`model.predictor.flow_sigmas`):

    x_sigma = (1 - sigma) x0 + sigma eps,   velocity target v = eps - x0,   sigmas = flow_sigmas(N, shift)
    memory slots: the clean observation at timestep 0;  future slots: seeded noise at sigma_0 = 1
    step i:   v = world_model(cat(memory, x), timesteps(sigma_i), text)
              x <- x + (sigma_{i+1} - sigma_i) * v[future slots]          (future slots only; sigma_N = 0)

The noise is drawn on the CPU from torch.Generator().manual_seed(seed) with the shape and order the chunk
predictor uses for its future noise, so a rollout with the predictor's seed starts from the predictor's noise.
With dit.tactile_future_input "observed" the tactile futures are inputs, not predictions: they stay at the given
clean values (timestep 0) and only the camera futures are denoised.

Decoding: camera latents were normalised in `encode_visual` with (z - latents_mean) * scaling_factor /
latents_std; `decode_visual` inverts that before `vae.decode(z).sample`. Tactile latents are raw VAE modes; the
decoded 3-channel image is the gray -> RGB adapter's output space, turned back to gray by averaging the three
channels (method "mean", exact for the adapter's replicate init w = 1, b = 0) or by the least-squares inverse of
the shared adapter, g = sum_c w_c (rgb_c - b_c) / sum_c w_c^2 (method "lstsq", equal to "mean" at init). A
compressed hand latent is a fusion of five fingers, so its decoded image is a visualisation, not any finger's image.

Observations (`observation_from_window`) are built the way the deployed stack builds them (inference and
compressor nodes), from dataset frames instead of topics: camera memory frames encoded one frame per slot
(`encode_visual`), tactile memory frames one frame per slot (`encode_tactile_frames`), the tactile future slots
from the current (anchor) frame repeated 9x as one clip (`encode_tactile_future`: the future is unknown at
decision time, so the true future frames never enter an action observation), the hand latent from
`model.compress(hand, fingers, pose)` with the anchor's hand pose (z-scored as below),
and the state token `norm_stats.normalize_action(state_token_row(state[t]))`. The hand pose is z-scored with the
scalar (mean, std) of params/norm_stats_default.yaml, as the compressor node and the training stages
(`train.stages.hand_pose_scale`) do. Cameras: `--cameras`, else the layout's first num_visual_views cameras
(the training stages' rule). The tactile future slots go through the full 9-frame encode of the repeated frame
(`encode_tactile_future`); the compressor node and the stage-3 cache copy the single-frame latent instead,
which the node uses only after checking it equals this encode on the loaded weights. A vision-only model
(tactile_mode "none") reads no fingertip frame: its tactile segment is empty ([0, C, T_lat, h, w]).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dextacwam_ros.core.norm_table import hand_pose_scale
from dextacwam_ros.core.preprocess import state_token_row
from dextacwam_ros.dataset.store import EpisodeView, Window
from dextacwam_ros.eval.metrics import EvalError
from dextacwam_ros.model import DexTacWAM, NormStats, Observation, flow_sigmas
from dextacwam_ros.model.compressor import denormalize_flow
from dextacwam_ros.model.vae import encode_mode


class RolloutError(EvalError, ValueError):
    """A rollout / decoding / observation input is inconsistent with the model; the message names it."""


class RolloutCancelled(EvalError):
    """rollout_world_model's `cancel` said stop (checked before each denoising step)."""


def hand_pose_input(hand_pose: Any, scale: tuple[float, float]) -> torch.Tensor:
    """Raw hand joints (rad) [..., 22] -> the compressor's pose input (q - mean) / std, float32."""
    m, sd = scale
    return torch.from_numpy(((np.asarray(hand_pose, dtype=np.float64) - m) / sd).astype(np.float32))


def _u8_to_unit(x: np.ndarray | torch.Tensor, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    t = torch.from_numpy(np.ascontiguousarray(x)) if isinstance(x, np.ndarray) else x
    if t.dtype != torch.uint8:
        raise RolloutError(f"frames: dtype {t.dtype}; expected uint8")
    return t.to(device=device, dtype=dtype) / 127.5 - 1.0


# ---- world-model rollout -----------------------------------------------------------------------------------
@torch.no_grad()
def rollout_world_model(
    model: DexTacWAM,
    clean: torch.Tensor,
    task: int | torch.Tensor = 0,
    num_steps: int | None = None,
    seed: int | None = None,
    sigma_shift: float | None = None,
    cancel: Callable[[], bool] | None = None,
) -> torch.Tensor:
    """Denoise the future latents: clean [V, C, T_lat, h, w] (or [B, V, ...]) -> future [V, C, T_fut, h, w] float32.

    Only the memory slots of `clean` are read (and, with tactile_future_input "observed", the tactile future
    slots, returned unchanged). num_steps / seed / sigma_shift default to cfg.inference. `cancel` is asked
    before each denoising step; True raises RolloutCancelled (a node stopping does not wait for the rollout).
    """
    cfg = model.cfg
    inf = cfg.inference
    n = int(inf.num_steps if num_steps is None else num_steps)
    if n < 1:
        raise RolloutError(f"num_steps: {n}; expected >= 1")
    seed = int(inf.seed if seed is None else seed)
    sigmas = flow_sigmas(n, float(inf.sigma_shift if sigma_shift is None else sigma_shift))
    squeeze = clean.dim() == 5
    c = clean[None] if squeeze else clean
    h, w = cfg.latent_hw
    want = (cfg.num_views, cfg.latent_channels, cfg.t_lat, h, w)
    if c.dim() != 6 or tuple(c.shape[1:]) != want:
        raise RolloutError(f"clean: shape {list(clean.shape)}; expected [{', '.join(map(str, want))}] (optional batch)")
    dev, dt = model.device, model.dtype
    c = c.to(dev, dt)
    b, v = c.shape[:2]
    tm = cfg.memory_frames
    gen = torch.Generator(device="cpu").manual_seed(seed)
    x = torch.randn(b, v, cfg.latent_channels, cfg.t_future, h, w, generator=gen).to(dev, torch.float32)
    noised = torch.ones(v, dtype=torch.bool, device=dev)
    if cfg.dit.tactile_future_input == "observed":
        noised[cfg.num_visual_views :] = False
        x = torch.where(noised.view(1, v, 1, 1, 1, 1), x, c[:, :, :, tm:].float())
    upd_mask = noised.view(1, v, 1, 1, 1, 1).float()
    text = model.task_tokens(task, batch=b)
    memory = c[:, :, :, :tm]
    for i in range(n):
        if cancel is not None and cancel():
            raise RolloutCancelled(f"cancelled before denoising step {i + 1} of {n}")
        s, s_next = float(sigmas[i]), float(sigmas[i + 1])
        _, ts = model.noised_latents(c, x.to(dt), s)  # per-slot timesteps exactly as in training
        latents = torch.cat([memory, x.to(dt)], dim=3)
        vel, _ = model.world_model(latents, ts, text)
        x = x + (s_next - s) * vel[:, :, :, tm:].float() * upd_mask
    return x[0] if squeeze else x


# ---- VAE encoding of clips and decoding ----------------------------------------------------------------------
@torch.no_grad()
def encode_visual_clip(model: DexTacWAM, frames_u8: np.ndarray | torch.Tensor) -> torch.Tensor:
    """RGB uint8 [N, T, H, W, 3] -> normalised camera latents [N, C, 1 + (T-1)//8, h, w] (a 9-frame clip -> 2)."""
    hh, ww = model.cfg.image_hw
    if tuple(frames_u8.shape[-3:]) != (hh, ww, 3) or len(frames_u8.shape) != 5:
        raise RolloutError(f"frames_u8: shape {list(frames_u8.shape)}; expected [N, T, {hh}, {ww}, 3]")
    x = _u8_to_unit(frames_u8, model.device, model.vae_dtype).permute(0, 4, 1, 2, 3).contiguous()
    return encode_mode(model.vae, x, normalize=True)


@torch.no_grad()
def encode_tactile_clip(model: DexTacWAM, gray_u8: np.ndarray | torch.Tensor) -> torch.Tensor:
    """Gray uint8 [5, T, H, W] of one hand -> raw finger latents [5, C, 1 + (T-1)//8, h, w], one clip per finger."""
    hh, ww = model.cfg.image_hw
    nf = model.cfg.fingers_per_hand
    if len(gray_u8.shape) != 4 or tuple(gray_u8.shape[-2:]) != (hh, ww) or gray_u8.shape[0] != nf:
        raise RolloutError(f"gray_u8: shape {list(gray_u8.shape)}; expected [{nf}, T, {hh}, {ww}]")
    return model.tactile_latents(_u8_to_unit(gray_u8, model.device, model.vae_dtype)[None])[0]


@torch.no_grad()
def decode_latents(model: DexTacWAM, z: torch.Tensor, normalized: bool) -> torch.Tensor:
    """[N, C, T, h, w] -> decoded [N, 3, 1 + 8 (T-1), H, W] float in about [-1, 1]; normalized: camera latents."""
    vae = model.vae
    if z.dim() != 5 or z.shape[1] != vae.config.latent_channels:
        raise RolloutError(f"z: shape {list(z.shape)}; expected [N, {vae.config.latent_channels}, T, h, w]")
    zz = z.to(model.device, model.vae_dtype)
    if normalized:
        lm = vae.latents_mean.view(1, -1, 1, 1, 1).to(zz)
        ls = vae.latents_std.view(1, -1, 1, 1, 1).to(zz)
        zz = zz * ls / vae.config.scaling_factor + lm
    return vae.decode(zz).sample.float()


def to_uint8(x: torch.Tensor) -> np.ndarray:
    """Float in [-1, 1] -> uint8 round((clamp(x) + 1) * 127.5)."""
    return ((x.clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8).cpu().numpy()


def decode_visual(model: DexTacWAM, z: torch.Tensor) -> np.ndarray:
    """Normalised camera latents [N, C, T, h, w] -> RGB uint8 [N, frames, H, W, 3]."""
    return to_uint8(decode_latents(model, z, normalized=True).permute(0, 2, 3, 4, 1))


def gray_from_adapter_rgb(model: DexTacWAM, rgb: torch.Tensor, method: str = "mean") -> torch.Tensor:
    """[N, 3, T, H, W] in the adapter's output space -> gray [N, T, H, W] (see the module docstring)."""
    if method == "mean":
        return rgb.mean(dim=1)
    if method == "lstsq":
        if model.gray_to_rgb.per_finger:
            raise RolloutError("gray method 'lstsq' needs the shared adapter (tactile_adapter: shared)")
        wgt = model.gray_to_rgb.conv.weight.detach().reshape(3).to(rgb)
        bias = model.gray_to_rgb.conv.bias.detach().reshape(3).to(rgb)
        return ((rgb - bias.view(1, 3, 1, 1, 1)) * wgt.view(1, 3, 1, 1, 1)).sum(dim=1) / wgt.pow(2).sum().clamp_min(
            1e-12
        )
    raise RolloutError(f"gray method {method!r}; expected 'mean' or 'lstsq'")


def decode_tactile(model: DexTacWAM, z: torch.Tensor, method: str = "mean") -> np.ndarray:
    """Raw tactile latents [N, C, T, h, w] -> gray uint8 [N, frames, H, W]."""
    return to_uint8(gray_from_adapter_rgb(model, decode_latents(model, z, normalized=False), method))


# ---- observations from dataset windows -----------------------------------------------------------------------
@dataclass
class WindowLatents:
    """Latents of one window. visual_future / tactile_true are None unless asked for (with_future)."""

    visual_memory: torch.Tensor  # [V_v, C, T_mem, h, w]
    tactile_obs: torch.Tensor  # [V_t, C, T_lat, h, w]: memory + current frame repeated (deployment input); V_t may be 0
    visual_future: torch.Tensor | None = None  # [V_v, C, T_fut, h, w]: the true 9 future frames as one clip
    tactile_true: torch.Tensor | None = None  # [V_t, C, T_lat, h, w]: memory + the true future clip

    def clean(self, true_future: bool) -> torch.Tensor:
        """[V, C, T_lat, h, w]: visual memory (+ true visual future or zeros), then tactile."""
        vm = self.visual_memory
        if true_future:
            if self.visual_future is None or self.tactile_true is None:
                raise RolloutError("clean(true_future=True) needs window_latents(..., with_future=True)")
            vf, tac = self.visual_future, self.tactile_true
        else:
            vf, tac = (
                vm.new_zeros(*vm.shape[:2], self.tactile_obs.shape[2] - vm.shape[2], *vm.shape[3:]),
                self.tactile_obs,
            )
        return torch.cat([torch.cat([vm, vf.to(vm)], dim=2), tac.to(vm)], dim=0)


def model_cameras(model: DexTacWAM, ep: EpisodeView, cameras: list[str] | None = None) -> list[str]:
    """The camera views the model reads, in model order: `cameras`, else the layout's first num_visual_views."""
    have = [n[len("camera.") :] for n in ep.names if n.startswith("camera.")]
    cams = list(cameras) if cameras else list(ep.store.layout.cameras[: model.cfg.num_visual_views])
    missing = [c for c in cams if c not in have]
    if missing:
        raise RolloutError(f"{ep.id}: cameras {missing} are not in the dataset (it has {have}); pass --cameras")
    if len(cams) != model.cfg.num_visual_views:
        raise RolloutError(
            f"{ep.id}: the model takes {model.cfg.num_visual_views} camera view(s), got {len(cams)} {cams} "
            f"(the dataset has {have})"
        )
    return cams


@torch.no_grad()
def window_latents(
    model: DexTacWAM,
    ep: EpisodeView,
    w: Window,
    cameras: list[str],
    with_future: bool = False,
    pose_scale: tuple[float, float] | None = None,
) -> WindowLatents:
    """Encode one window's camera and tactile frames (see the module docstring for the rules)."""
    cfg = model.cfg
    scale = pose_scale or hand_pose_scale(ep.store.layout)
    if w.memory.size != cfg.memory_frames:
        raise RolloutError(f"{ep.id} t={w.anchor}: {w.memory.size} memory frames; the model takes {cfg.memory_frames}")
    if w.future.size != cfg.video_chunk_frames:
        raise RolloutError(
            f"{ep.id} t={w.anchor}: {w.future.size} future frames; the model takes {cfg.video_chunk_frames}"
        )
    nm, nf = cfg.memory_frames, cfg.fingers_per_hand
    frames = np.concatenate([ep.camera(v, w.memory) for v in cameras])  # [V*n_mem, H, W, 3]
    z = model.encode_visual(torch.from_numpy(frames))  # [V*n_mem, C, 1, h, w]
    visual_memory = z[:, :, 0].reshape(len(cameras), nm, *z.shape[1:2], *z.shape[3:]).permute(0, 2, 1, 3, 4)
    visual_future = None
    if with_future:
        clips = np.stack([ep.camera(v, w.future) for v in cameras])  # [V, 9, H, W, 3]
        visual_future = encode_visual_clip(model, clips)
    if not cfg.has_tactile:  # vision-only: the empty tactile segment, no fingertip frame is read
        none = visual_memory.new_zeros(0, cfg.latent_channels, cfg.t_lat, *cfg.latent_hw)
        return WindowLatents(visual_memory.float(), none, visual_future, none if with_future else None)
    tac_mem = ep.tactile(w.memory)  # [n_mem, 10, H, W]
    tac_now = ep.tactile(int(w.anchor))  # [10, H, W]
    tac_fut = ep.tactile(w.future) if with_future else None  # [9, 10, H, W]
    obs_views, true_views = [], []
    per_hand_obs, per_hand_true = [], []
    for hi in range(cfg.num_hands):
        sl = slice(hi * nf, (hi + 1) * nf)
        zm = model.encode_tactile_frames(
            torch.from_numpy(np.ascontiguousarray(tac_mem[:, sl]))
        )  # [n_mem, 5, C, 1, h, w]
        mem = zm[:, :, :, 0].permute(1, 2, 0, 3, 4)  # [5, C, n_mem, h, w]
        fut_obs = model.encode_tactile_future(torch.from_numpy(np.ascontiguousarray(tac_now[sl])))  # [5, C, 2, h, w]
        fingers_obs = torch.cat([mem, fut_obs.to(mem)], dim=2)
        fingers_true = None
        if tac_fut is not None:
            clip = np.ascontiguousarray(np.moveaxis(tac_fut[:, sl], 0, 1))  # [5, 9, H, W]
            fingers_true = torch.cat([mem, encode_tactile_clip(model, clip).to(mem)], dim=2)
        per_hand_obs.append(fingers_obs)
        per_hand_true.append(fingers_true)
        if cfg.tactile_mode == "compressed":
            pose = hand_pose_input(w.hand_pose[hi], scale)
            obs_views.append(model.compress(hi, fingers_obs, pose)[None])
            if fingers_true is not None:
                true_views.append(model.compress(hi, fingers_true, pose)[None])
    if cfg.tactile_mode == "compressed":
        tactile_obs = torch.cat(obs_views)
        tactile_true = torch.cat(true_views) if true_views else None
    else:  # uncompressed: one view per fingertip, hands in layout order
        tactile_obs = torch.cat(per_hand_obs)
        tactile_true = torch.cat([t for t in per_hand_true if t is not None]) if with_future else None
    return WindowLatents(visual_memory.float(), tactile_obs.float(), visual_future, tactile_true)


def state_token(norm_stats: NormStats, ep: EpisodeView, t: int) -> np.ndarray:
    """The action expert's state token at frame t: normalize_action(state_token_row(state[t]))."""
    return norm_stats.normalize_action(state_token_row(ep.state(int(t)), ep.store.layout))


def observation_from_window(
    model: DexTacWAM,
    ep: EpisodeView,
    t: int,
    *,
    cameras: list[str] | None = None,
    norm_stats: NormStats | None = None,
    task: int | torch.Tensor = 0,
    window: Window | None = None,
    latents: WindowLatents | None = None,
) -> Observation:
    """The Observation a deployed stack would feed the predictor at anchor frame t of episode ep.

    norm_stats: the checkpoint's (what the nodes use); default: the dataset's action quantiles.
    """
    w = window if window is not None else ep.window(int(t), mode="uniform")
    stats = norm_stats or NormStats.from_arrays(ep.store.stats.norm_arrays())
    lat = latents if latents is not None else window_latents(model, ep, w, model_cameras(model, ep, cameras))
    return Observation(
        visual=lat.visual_memory,
        tactile=lat.tactile_obs,
        state=torch.from_numpy(state_token(stats, ep, int(t))),
        task=task,
    )


# ---- stage-1 flow heads (contact recall @T) ----------------------------------------------------------------
@torch.no_grad()
def stage1_flows(
    model: DexTacWAM, gray_u8: np.ndarray | torch.Tensor, pose: Any = None
) -> tuple[torch.Tensor | None, torch.Tensor]:
    """One hand's clip gray uint8 [5, T, H, W] -> (pre-fusion, post-fusion) flow [5, 8T'-7, gh, gw, 3], normalised.

    pose: the compressor's pose input for the clip, [T, 22] or [22] (`hand_pose_input`), or None.

    T = 1 -> one latent slot -> 1 flow frame; T = 9 -> 2 slots -> 9 frames. Pre-fusion is None when the
    checkpoint has no pre-fusion head (compressor.flow_pre_head false).
    """
    fingers = encode_tactile_clip(model, gray_u8)[None].to(model.dtype)  # [1, 5, C, T', h, w]
    p = None
    if pose is not None:
        p = torch.as_tensor(np.asarray(pose, dtype=np.float32)).to(model.device, model.dtype)[None]
    comp = model.compressor
    post = comp.flow_post(comp(fingers, p))[0].float()
    pre = comp.flow_pre(fingers)[0].float() if comp.aux_flow_pre is not None else None
    return pre, post


def true_flow_of_hand(ep: EpisodeView, frames: Any, hand: int) -> np.ndarray:
    """Dataset flow of one hand at the given frames: [5, T, gh, gw, 3] physical (native px)."""
    nf = len(ep.store.layout.fingers)
    f = ep.flow(frames)  # [T, 10, 3, gh, gw]
    return np.ascontiguousarray(f[:, hand * nf : (hand + 1) * nf].transpose(1, 0, 3, 4, 2))


def flow_to_physical(flow: torch.Tensor, mean: Any, std: Any) -> np.ndarray:
    """Normalised head output [..., 3] -> physical units with the dataset's tactile-flow mean / std."""
    m = torch.as_tensor(np.asarray(mean, dtype=np.float32))
    s = torch.as_tensor(np.asarray(std, dtype=np.float32))
    return denormalize_flow(flow.float().cpu(), m, s).numpy().astype(np.float64)


__all__ = [
    "RolloutError",
    "WindowLatents",
    "decode_latents",
    "decode_tactile",
    "decode_visual",
    "encode_tactile_clip",
    "encode_visual_clip",
    "flow_to_physical",
    "gray_from_adapter_rgb",
    "hand_pose_input",
    "hand_pose_scale",
    "model_cameras",
    "observation_from_window",
    "rollout_world_model",
    "stage1_flows",
    "state_token",
    "to_uint8",
    "true_flow_of_hand",
    "window_latents",
]
