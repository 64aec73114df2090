"""Tactile compression as its own small model: gray->RGB adapter, the frozen VAE's encoder, the compressor.

`TactileModel` holds only those three parts, read from the checkpoint by key (the world model, the
action expert and the VAE decoder are never read), and runs the same encode/compress methods as
DexTacWAM. `TactileCompression` applies the deployment memory rule per hand (core.memory, the rule
the inference node applies to the cameras) to the per-finger VAE encodings, so a memory frame is
encoded once, and builds the future slots from the current frame.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
from torch import nn

from dextacwam_ros.core.memory import MemoryWindow
from dextacwam_ros.layout import Layout, resolve_package_file
from dextacwam_ros.model.checkpoint import NotLoaded, read_parts
from dextacwam_ros.model.checkpoint_meta import checkpoint_config
from dextacwam_ros.model.config import ModelConfig, load_model_config
from dextacwam_ros.model.dextacwam import DexTacWAM, build_model
from dextacwam_ros.model.errors import CheckpointError
from dextacwam_ros.policy.loading import ModelSource, set_torch_threads, trim_heap

# the checkpoint's sub-modules this model reads
PARTS = ("gray_to_rgb", "vae.encoder", "vae.latents_mean", "vae.latents_std", "compressor")


def _refuse_vision_only(cfg: ModelConfig, where: str) -> None:
    if not cfg.has_tactile:
        raise CheckpointError(f"{where}: tactile_mode 'none' (vision-only): the model has no tactile views, so there "
                              "is nothing to compress; run the stack without the compressor node")


class TactileModel(nn.Module):
    """gray_to_rgb + vae (encoder only) + compressor, with DexTacWAM's tactile methods."""

    # one implementation: the methods only use cfg, vae, gray_to_rgb, compressor, device and the dtypes
    encode_tactile_frames = DexTacWAM.encode_tactile_frames
    encode_tactile_future = DexTacWAM.encode_tactile_future
    compress = DexTacWAM.compress

    def __init__(self, cfg: ModelConfig, vae: nn.Module, gray_to_rgb: nn.Module, compressor: nn.Module) -> None:
        super().__init__()
        _refuse_vision_only(cfg, f"config {cfg.name!r}")
        self.cfg = cfg
        self.vae = vae
        self.gray_to_rgb = gray_to_rgb
        self.compressor = compressor
        if not isinstance(getattr(vae, "decoder", None), NotLoaded):
            vae.decoder = NotLoaded("vae.decoder")

    @property
    def device(self) -> torch.device:
        return self.gray_to_rgb.conv.weight.device

    @property
    def dtype(self) -> torch.dtype:
        return next(self.compressor.parameters()).dtype

    @property
    def vae_dtype(self) -> torch.dtype:
        return self.gray_to_rgb.conv.weight.dtype


    @classmethod
    def from_model(cls, model: DexTacWAM) -> TactileModel:
        """The tactile parts of a whole model (shared, not copied)."""
        return cls(model.cfg, model.vae, model.gray_to_rgb, model.compressor)

    @classmethod
    def from_checkpoint(cls, path: str, config: ModelConfig | None = None) -> tuple[TactileModel, Any, Any]:
        """(model, stats or None, info): only the PARTS tensors are read from the file."""
        from dextacwam_ros.model.compressor import TactileCompressor
        from dextacwam_ros.model.vae import GrayToRGB, build_vae

        _refuse_vision_only(checkpoint_config(path), f"checkpoint {path}")
        cfg, tensors, stats, info = read_parts(path, PARTS, config)
        with torch.device("meta"):  # nothing allocated until the file's tensors are assigned
            vae, _ = build_vae(cfg)
            vae.decoder = NotLoaded("vae.decoder")
            model = cls(cfg, vae, GrayToRGB(cfg.fingers_per_hand, per_finger=cfg.tactile_adapter == "per_finger"),
                        TactileCompressor.from_config(cfg))
        own = model.state_dict()
        missing, extra = sorted(set(own) - set(tensors)), sorted(set(tensors) - set(own))
        bad = [f"{k}: file {list(t.shape)} vs model {list(own[k].shape)}" for k, t in tensors.items()
               if k in own and tuple(t.shape) != tuple(own[k].shape)]
        if missing or extra or bad:
            raise CheckpointError(f"{path}: tactile parts do not match the model: missing {missing[:10]}, "
                                  f"unexpected {extra[:10]}, mis-shaped {bad[:10]}")
        model.load_state_dict({k: t.to(own[k].dtype) for k, t in tensors.items()}, strict=True, assign=True)
        model.vae.requires_grad_(False)
        return model.eval(), stats, info


def load_tactile_model(src: ModelSource) -> tuple[TactileModel, Any, str]:
    """(TactileModel on its device and compute dtype, checkpoint stats or None, where it came from)."""
    set_torch_threads()
    stats = None
    if src.has_checkpoint:
        path = resolve_package_file(src.checkpoint)
        model, stats, info = TactileModel.from_checkpoint(str(path))
        source = f"checkpoint {src.checkpoint} ({path}; config {info.config_name}, {info.n_tensors} tactile tensors)"
    else:  # the seeded model's tactile parts, exactly as the whole seeded model has them
        model = TactileModel.from_model(build_model(load_model_config(src.model_config), seed=int(src.model_seed)))
        source = (f"seeded model from config '{src.model_config}' (seed {src.model_seed}, "
                  "no checkpoint: untrained weights)")
    # every tactile part computes in float32 whatever src.dtype says: the training stages cached the compressor's
    # float32 outputs, and the parts are small (docs/architecture.md decision 20)
    model = model.to(src.device).float()
    return model, stats, f"{source}, float32 on {src.device}"


def load_compression(src: ModelSource, layout: Layout) -> tuple[TactileCompression, str]:
    """The compressor node's TactileCompression for a model source, and where the model came from. The hand pose is
    z-scored with the checkpoint's scale where it has one, else with the `hand_pose` entry of the source's norm_stats
    table (default params/norm_stats_default.yaml), the entry the training stages read."""
    from dextacwam_ros.core.norm_table import load_norm_table
    from dextacwam_ros.layout import params_dir

    model, stats, source = load_tactile_model(src)
    if stats is not None and getattr(stats, "hand_pose_mean", None) is not None:
        mean, std = float(stats.hand_pose_mean), float(stats.hand_pose_std)
    else:
        t = load_norm_table(src.norm_stats or params_dir() / "norm_stats_default.yaml", layout)
        mean, std = t.hand_pose_mean, t.hand_pose_std
    return TactileCompression(model, layout, mean, std), source


def future_is_repeated_frame(model: Any, layout: Layout, tol: float = 1e-4) -> tuple[bool, float]:
    """At deployment the future clip is the current frame repeated 9 times. Through a causal VAE
    (replicate time padding, time-local ops) a constant clip encodes to the single-frame latent in
    every slot, so the 9-frame encode can be replaced by a copy. Checked on the loaded weights against
    the real 9-frame encode: (use the shortcut, max error)."""
    h, w = layout.image_hw
    g = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (len(layout.fingers), h, w), dtype=torch.uint8, generator=g)
    # one finger per VAE pass: the 9-frame clips of all five fingers at once set the compressor process's
    # peak memory (+70 MB on the tiny config, measured), for a check that runs once
    with torch.inference_mode():
        clip = model.encode_tactile_future(frames, fingers_per_pass=1)
        one = model.encode_tactile_frames(frames[None], frames_per_pass=1)[0]
    err = float((clip - one.expand_as(clip)).abs().max())
    return err <= tol * max(1.0, float(clip.abs().max())), err


class TactileCompression:
    """Both hands' tactile stacks of one capture -> the compressed hand latents [hands, C, T_lat, h, w]."""

    def __init__(self, model: Any, layout: Layout, pose_mean: float, pose_std: float, memory_slots: int = 4) -> None:
        self.model = model
        self.layout = layout
        self.hands = list(layout.hands)
        self.t_lat = int(model.cfg.t_lat)
        self.pose_mean, self.pose_std = float(pose_mean), float(pose_std)
        period = layout.chunk_len * layout.period_ns
        self.memory = {h: MemoryWindow(slots=memory_slots, spacing_ns=period) for h in self.hands}
        self.future_from_frame, self.future_error = future_is_repeated_frame(model, layout)
        self.n_hand_joints = len(layout.joints[f"{self.hands[0]}_hand"])

    def reset(self, hand: str) -> None:
        """The hand's source restarted: its memory starts again from the next capture."""
        self.memory[hand].reset()

    def warm_up(self) -> None:
        h, w = self.layout.image_hw
        zeros = np.zeros((len(self.layout.fingers), h, w), dtype=np.uint8)
        self.compress([zeros] * len(self.hands), np.zeros(self.n_hand_joints * len(self.hands)), None)
        trim_heap()  # what the weight loading and the shortcut check left in the heaps

    def compress(self, stacks: list[np.ndarray], q_hands: np.ndarray, t_ns: int | None) -> tuple[np.ndarray, float]:
        """(latents [hands, C, T_lat, h, w] float32, compute ms). stacks: per hand [5, H, W] uint8 in
        layout order; q_hands: the hands' joints (layout order, all hands); t_ns None: no memory update
        (warm-up: every slot is the current frame)."""
        t0 = time.perf_counter()
        n = self.n_hand_joints
        out = []
        with torch.inference_mode():
            for i, hand in enumerate(self.hands):  # one hand at a time: half the activation memory
                z = self.model.encode_tactile_frames(torch.from_numpy(np.ascontiguousarray(stacks[i][None])))[0]
                mem = [z] * self.memory[hand].slots if t_ns is None else self.memory[hand].update(t_ns, z)
                if self.future_from_frame:
                    future = z.expand(-1, -1, self.t_lat - len(mem), -1, -1)      # exact (checked)
                else:
                    future = self.model.encode_tactile_future(torch.from_numpy(np.ascontiguousarray(stacks[i])))
                fingers = torch.cat(list(mem) + [future], dim=2)                    # [5, C, T_lat, h, w]
                q = np.asarray(q_hands[i * n:(i + 1) * n], dtype=np.float64)
                pose = torch.from_numpy(((q - self.pose_mean) / self.pose_std).astype(np.float32))
                out.append(self.model.compress(i, fingers, pose).float().cpu().numpy())
        return np.stack(out), (time.perf_counter() - t0) * 1e3
