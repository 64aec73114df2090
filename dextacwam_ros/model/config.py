"""ModelConfig: the DexTacWAM model hyper-parameters, loaded from params/model_<name>.yaml."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from dextacwam_ros.layout import Layout, load_layout, params_dir
from dextacwam_ros.model.errors import ModelConfigError

COMPRESSOR_VARIANTS: dict[str, dict[str, Any]] = {
    # name in the paper's ablation table -> (pooling, pose injection, space-time refinement, finger ids).
    # A variant only switches parts off; the parts it keeps have the same key names as in "full".
    # "cross": one MHA of the hand query over the 5 finger tokens (q_norm, kv_norm, attn; the authors'
    # FingerAttentionAdapter); "self": the 6-token pre-LN set encoder (blocks, final_ln).
    "cross_attn": {"pooling": "cross", "pose": False, "temporal": False, "finger_id": True},
    "self_attn": {"pooling": "self", "pose": False, "temporal": False, "finger_id": True},
    "self_attn_pose": {"pooling": "self", "pose": True, "temporal": False, "finger_id": True},
    "self_attn_temporal": {"pooling": "self", "pose": False, "temporal": True, "finger_id": True},
    "full": {"pooling": "self", "pose": True, "temporal": True, "finger_id": True},
    "full_no_finger_id": {"pooling": "self", "pose": True, "temporal": True, "finger_id": False},
}


# tactile_mode -> what the world model's tactile views are (ModelConfig.num_tactile_views)
TACTILE_MODES = ("compressed", "uncompressed", "none")


@dataclass(frozen=True)
class VAEConfig:
    """LTX-Video VAE (diffusers AutoencoderKLLTXVideo) constructor fields, or a local weights path."""

    path: str | None = None  # local diffusers dir or .safetensors; None -> build from config + seed
    seed: int = 0
    block_out_channels: tuple[int, ...] = (128, 256, 512, 512)
    layers_per_block: tuple[int, ...] = (4, 3, 3, 3, 4)
    spatio_temporal_scaling: tuple[bool, ...] = (True, True, True, False)
    patch_size: int = 4
    patch_size_t: int = 1
    scaling_factor: float = 1.0


@dataclass(frozen=True)
class CompressorConfig:
    """Finger- and pose-aware tactile compressor + stage-1 flow heads (the authors' v0d stage-1 encoder).

    Defaults are the authors' (configs/stage1_visual_vae_adapter.yaml, v0d_full).
    """

    variant: str = "full"  # a key of COMPRESSOR_VARIANTS (paper ablation rows)
    heads: int = 8  # set-encoder / cross-attention heads
    set_layers: int = 3  # pre-LN set-encoder blocks
    ffn_dim: int = 1024  # set-encoder FFN width
    dropout: float = 0.0  # set-encoder attention + FFN dropout (authors: adapter_dropout 0.0)
    pose_hidden: int | None = None  # pose-encoder hidden width; None -> latent_channels (authors)
    st_blocks: int = 2  # TimeSformer refinement blocks
    st_heads: int = 8
    st_ffn_dim: int = 512
    flow_decoder_channels: int = 64  # width of both LTX-style flow heads (upstream fixes 64)
    flow_channels: int = 3  # dx, dy, divergence per finger
    flow_pre_head: bool = True  # build aux_flow_pre (stage 1 only; stage 2/3 drop it)

    @property
    def flags(self) -> dict[str, Any]:
        return COMPRESSOR_VARIANTS[self.variant]


@dataclass(frozen=True)
class DiTConfig:
    """Visuo-tactile world model: an LTX-Video transformer run over views (GE's multi-view layout)."""

    num_layers: int = 28
    heads: int = 32
    head_dim: int = 64
    caption_channels: int = 4096
    text_tokens: int = 64
    num_tasks: int = 8
    task_source: str = "learned"  # "learned": task_embed tokens per task id; "text": precomputed T5 embeddings
    max_views: int | None = None  # rows of view_embed (upstream max_view); None -> the config's view count
    cross_view_every: int = 3  # blocks with index % 3 == 0 attend across all views jointly
    tactile_future_input: str = "noise"  # "noise": tactile futures are co-denoised; "observed": clean

    @property
    def inner_dim(self) -> int:
        return self.heads * self.head_dim


@dataclass(frozen=True)
class ActionConfig:
    """Action expert: one block per DiT block, cross-attending that block's hidden states (width heads x head_dim)."""

    heads: int = 16
    head_dim: int = 32
    ffn_mult: int = 4
    kv_norm: bool = True  # per-modality parameter-free RMSNorm of the K/V sequence (paper Eq. 4)
    kv_norm_eps: float = 1e-6
    rope_theta: float = 10000.0
    rope_base_len: int = 57  # upstream ActionRotaryPosEmbed: positions are arange(1 + 54) / 57

    @property
    def inner_dim(self) -> int:
        """Width of the action tokens (attention and residual stream)."""
        return self.heads * self.head_dim


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (paper Eq. 3 and Table "Training configurations")."""

    lambda_v: float = 1.0
    lambda_tau: float = 1.0
    cond_noise: float = 0.1  # noise added to clean memory latents during training
    lambda_loc: float = 1.0  # stage 1, post-fusion flow head
    lambda_loc_pre: float = 0.3  # stage 1, pre-fusion flow head


@dataclass(frozen=True)
class InferenceConfig:
    """Chunk prediction defaults."""

    num_steps: int = 10
    sigma_shift: float = 1.0
    seed: int = 42
    noise_scale: float = 1.0  # scale of the initial action noise (1: the flow's prior; 0: deterministic from 0)


@dataclass(frozen=True)
class ModelConfig:
    """All DexTacWAM hyper-parameters; layout facts (sizes, widths, order) come from the layout file."""

    name: str = "unnamed"
    layout: str | None = None  # path to a layout YAML; None -> params/layout.yaml
    latent_channels: int = 128
    memory_frames: int = 4
    video_chunk_frames: int = 9
    num_visual_views: int = 3
    # "compressed": 2 hand views; "uncompressed": 10 fingertip views; "none": 0 tactile views (vision-only: no
    # gray->RGB adapter and no compressor are built, the `compressor` section and `tactile_adapter` are unused)
    tactile_mode: str = "compressed"
    tactile_adapter: str = "shared"  # gray->RGB 1x1 conv: "shared" (authors: one conv) or "per_finger" (one per slot)
    vae: VAEConfig = field(default_factory=VAEConfig)
    compressor: CompressorConfig = field(default_factory=CompressorConfig)
    dit: DiTConfig = field(default_factory=DiTConfig)
    action: ActionConfig = field(default_factory=ActionConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    inference: InferenceConfig = field(default_factory=InferenceConfig)

    # ---- derived facts -------------------------------------------------------------------
    @property
    def lay(self) -> Layout:
        return load_layout(self.layout)

    @property
    def image_hw(self) -> tuple[int, int]:
        return self.lay.image_hw

    @property
    def spatial_compression(self) -> int:
        return self.vae.patch_size * 2 ** sum(self.vae.spatio_temporal_scaling)

    @property
    def temporal_compression(self) -> int:
        return self.vae.patch_size_t * 2 ** sum(self.vae.spatio_temporal_scaling)

    @property
    def latent_hw(self) -> tuple[int, int]:
        h, w = self.image_hw
        return h // self.spatial_compression, w // self.spatial_compression

    @property
    def t_future(self) -> int:
        """Latent slots of the future video clip: chunk // 8 + 1 (the causal VAE's first frame is alone)."""
        return self.video_chunk_frames // self.temporal_compression + 1

    @property
    def t_lat(self) -> int:
        """T_lat = mem_size + floor(chunk / 8) + 1 (appendix, tactile encoder details)."""
        return self.memory_frames + self.t_future

    @property
    def tokens_per_view(self) -> int:
        h, w = self.latent_hw
        return self.t_lat * h * w

    @property
    def fingers_per_hand(self) -> int:
        return len(self.lay.fingers)

    @property
    def num_hands(self) -> int:
        return len(self.lay.hands)

    @property
    def num_tactile_views(self) -> int:
        """Tactile views of the world model: 2 hands (compressed), 10 fingertips (uncompressed) or 0 (none)."""
        per_mode = {"compressed": self.num_hands, "uncompressed": self.num_hands * self.fingers_per_hand, "none": 0}
        if self.tactile_mode not in per_mode:
            raise ModelConfigError(f"tactile_mode={self.tactile_mode!r}; expected one of {list(TACTILE_MODES)}")
        return per_mode[self.tactile_mode]

    @property
    def has_tactile(self) -> bool:
        """False for a vision-only model (tactile_mode "none"): no tactile input, adapter, compressor or stage 1."""
        return self.num_tactile_views > 0

    @property
    def num_views(self) -> int:
        return self.num_visual_views + self.num_tactile_views

    @property
    def max_views(self) -> int:
        """Rows of the view embedding: dit.max_views, or the number of views this config uses."""
        return self.dit.max_views if self.dit.max_views is not None else self.num_views

    @property
    def action_chunk(self) -> int:
        return self.lay.chunk_len

    @property
    def action_dim(self) -> int:
        return self.lay.action.width

    @property
    def state_dim(self) -> int:
        return self.lay.state.width

    @property
    def hand_pose_dim(self) -> int:
        return len(self.lay.joints[f"{self.lay.hands[0]}_hand"])

    # ---- (de)serialisation -----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def replace(self, **changes: Any) -> ModelConfig:
        """Copy with top-level fields replaced; nested sections may be given as dicts of changes."""
        out: dict[str, Any] = {}
        for k, v in changes.items():
            cur = getattr(self, k, None)
            if dataclasses.is_dataclass(cur) and isinstance(v, dict):
                out[k] = dataclasses.replace(cur, **v)
            else:
                out[k] = v
        cfg = dataclasses.replace(self, **out)
        validate_config(cfg)
        return cfg


_SECTIONS: dict[str, type] = {
    "vae": VAEConfig,
    "compressor": CompressorConfig,
    "dit": DiTConfig,
    "action": ActionConfig,
    "loss": LossConfig,
    "inference": InferenceConfig,
}


def _coerce(cls: type, data: dict[str, Any], where: str) -> Any:
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ModelConfigError(f"{where}: unknown field(s) {unknown}; known: {sorted(known)}")
    kwargs: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, list):
            v = tuple(v)
        kwargs[k] = v
    return cls(**kwargs)


def config_from_dict(data: dict[str, Any], where: str = "model config") -> ModelConfig:
    """Build and validate a ModelConfig from a plain dict (YAML or checkpoint metadata)."""
    if not isinstance(data, dict):
        raise ModelConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    top: dict[str, Any] = {}
    for k, v in data.items():
        if k in _SECTIONS:
            if not isinstance(v, dict):
                raise ModelConfigError(f"{where}: section {k!r} must be a mapping")
            top[k] = _coerce(_SECTIONS[k], v, f"{where}.{k}")
        else:
            top[k] = v
    cfg = _coerce(ModelConfig, top, where)
    validate_config(cfg)
    return cfg


def validate_config(cfg: ModelConfig) -> None:
    """Check the cross-field facts the model relies on; raise ModelConfigError naming the field."""
    if cfg.compressor.variant not in COMPRESSOR_VARIANTS:
        raise ModelConfigError(
            f"compressor.variant={cfg.compressor.variant!r}; expected one of {sorted(COMPRESSOR_VARIANTS)}"
        )
    if cfg.tactile_mode not in TACTILE_MODES:
        raise ModelConfigError(f"tactile_mode={cfg.tactile_mode!r}; expected one of {list(TACTILE_MODES)}")
    if cfg.tactile_adapter not in ("per_finger", "shared"):
        raise ModelConfigError(f"tactile_adapter={cfg.tactile_adapter!r}; expected 'per_finger' or 'shared'")
    if cfg.dit.task_source not in ("learned", "text"):
        raise ModelConfigError(f"dit.task_source={cfg.dit.task_source!r}; expected 'learned' or 'text'")
    if cfg.dit.max_views is not None and cfg.dit.max_views < cfg.num_views:
        raise ModelConfigError(f"dit.max_views={cfg.dit.max_views} < the {cfg.num_views} views this config uses")
    if cfg.dit.tactile_future_input not in ("noise", "observed"):
        raise ModelConfigError(
            f"dit.tactile_future_input={cfg.dit.tactile_future_input!r}; expected 'noise' or 'observed'"
        )
    if cfg.dit.tactile_future_input == "observed" and not cfg.has_tactile:
        raise ModelConfigError("dit.tactile_future_input='observed' needs tactile views; tactile_mode='none' has none "
                               "(set it to 'noise')")
    h, w = cfg.image_hw
    s = cfg.spatial_compression
    if h % s or w % s:
        raise ModelConfigError(f"image {h}x{w} is not divisible by the VAE spatial compression {s}")
    if (cfg.video_chunk_frames - 1) % cfg.temporal_compression:
        raise ModelConfigError(
            f"video_chunk_frames={cfg.video_chunk_frames} must be 1 + k*{cfg.temporal_compression} for the causal VAE"
        )
    _validate_compressor(cfg)
    if len(cfg.vae.layers_per_block) != len(cfg.vae.block_out_channels) + 1:
        raise ModelConfigError("vae.layers_per_block needs one entry per block plus one for the mid block")
    if cfg.action.head_dim % 2:
        raise ModelConfigError("action.head_dim must be even (rotary positions)")
    if cfg.action.inner_dim < cfg.action_dim:
        raise ModelConfigError(
            f"action.heads x action.head_dim = {cfg.action.inner_dim} < action_dim {cfg.action_dim}: the output "
            "projection could not span the flow velocity (noise in the missing directions would never be removed)"
        )
    if not 0.0 <= cfg.inference.noise_scale <= 1.0:
        raise ModelConfigError(f"inference.noise_scale={cfg.inference.noise_scale!r}; expected 0 .. 1")
    if cfg.inference.num_steps < 1:
        raise ModelConfigError("inference.num_steps must be >= 1")
    if cfg.num_visual_views < 1:
        raise ModelConfigError("num_visual_views must be >= 1")


def _validate_compressor(cfg: ModelConfig) -> None:
    """Compressor fields: sizes positive, heads dividing the latent width."""
    c = cfg.compressor
    for name in ("heads", "set_layers", "ffn_dim", "st_blocks", "st_heads", "st_ffn_dim", "flow_decoder_channels",
                 "flow_channels"):
        value = getattr(c, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ModelConfigError(f"compressor.{name}={value!r}; expected an integer >= 1")
    if c.pose_hidden is not None and (not isinstance(c.pose_hidden, int) or c.pose_hidden < 1):
        raise ModelConfigError(f"compressor.pose_hidden={c.pose_hidden!r}; expected null or an integer >= 1")
    if not 0.0 <= float(c.dropout) < 1.0:
        raise ModelConfigError(f"compressor.dropout={c.dropout!r}; expected 0 <= dropout < 1")
    if not isinstance(c.flow_pre_head, bool):
        raise ModelConfigError(f"compressor.flow_pre_head={c.flow_pre_head!r}; expected true or false")
    for name in ("heads", "st_heads"):
        if cfg.latent_channels % getattr(c, name):
            raise ModelConfigError(
                f"compressor.{name}={getattr(c, name)} does not divide latent_channels={cfg.latent_channels}"
            )


def load_model_config(name_or_path: str | Path) -> ModelConfig:
    """Load a model config: a name -> params/model_<name>.yaml, or a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        p = params_dir() / f"model_{name_or_path}.yaml"
    if not p.is_file():
        known = sorted(q.stem.removeprefix("model_") for q in params_dir().glob("model_*.yaml"))
        raise ModelConfigError(f"model config {str(name_or_path)!r}: no file {p}; known names: {known}")
    with open(p, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    return config_from_dict(data, where=str(p))
