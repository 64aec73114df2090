"""Key tables: upstream checkpoints (DexTacWAM stage 1, GE / DexTacWAM DiT, LTX VAE) -> this project's keys.

Stage 1 (DexTacWAM `VisualVAEAdapterModel`):

Upstream `model.pt["model"]` keys (listed in the upstream key lists, docs/model.md) map by prefix:

    adapter.*          -> compressor.*                   (TactileCompressor)
    modality_embed.*   -> compressor.modality_embed.*
    aux_flow_post.*    -> compressor.aux_flow_post.*
    aux_flow_pre.*     -> compressor.aux_flow_pre.*
    gray_to_rgb.*      -> gray_to_rgb.*                  (GrayToRGB, tactile_adapter: shared)
    vae.*              -> vae.*                          (diffusers AutoencoderKLLTXVideo, same names)

Everything after the prefix is unchanged. Keys of upstream options this project does not implement are
refused by name (`UNSUPPORTED_UPSTREAM_STAGE1`), any other unknown key is listed as unmapped; both raise
CheckpointError. Only names are mapped here: loading the result with `load_state_dict(strict=True)` is what
checks that every project key is present with the right shape.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import torch

from dextacwam_ros.model.errors import CheckpointError

UPSTREAM_STAGE1_PREFIXES: tuple[tuple[str, str], ...] = (
    ("adapter.", "compressor."),
    ("modality_embed.", "compressor.modality_embed."),
    ("aux_flow_post.", "compressor.aux_flow_post."),
    ("aux_flow_pre.", "compressor.aux_flow_pre."),
    ("gray_to_rgb.", "gray_to_rgb."),
    ("vae.", "vae."),
)

# Upstream options that exist as keys but have no counterpart here (prefix -> why).
UNSUPPORTED_UPSTREAM_STAGE1: dict[str, str] = {
    "adapter.mask_token": "training-time finger dropout (adapter_finger_dropout > 0) is not implemented",
    "aux_pose.": "the pose-regression head exists upstream only without pose injection (v0c); not implemented",
}


def map_key(key: str, rules: tuple[tuple[str, str], ...]) -> str | None:
    """Upstream key -> project key by a rule table, or None when no rule covers it.

    A rule's upstream prefix ending in "." maps a sub-tree; one without maps exactly that key.
    """
    for src, dst in rules:
        if src.endswith("."):
            if key.startswith(src):
                return dst + key[len(src):]
        elif key == src:
            return dst
    return None


def upstream_stage1_key(key: str) -> str | None:
    """Project key for one upstream stage-1 key, or None when the table has no rule for it."""
    for reason_prefix in UNSUPPORTED_UPSTREAM_STAGE1:
        if key.startswith(reason_prefix):
            return None
    return map_key(key, UPSTREAM_STAGE1_PREFIXES)


def map_upstream_stage1_keys(keys: Iterable[str], drop_prefixes: Iterable[str] = ()) -> dict[str, str]:
    """{upstream key: project key} for every key; keys under drop_prefixes (e.g. "vae.") are left out on purpose.

    Raises CheckpointError listing every unsupported or unmapped key.
    """
    drop = tuple(drop_prefixes)
    table: dict[str, str] = {}
    unsupported: list[str] = []
    unmapped: list[str] = []
    for key in keys:
        if drop and key.startswith(drop):
            continue
        ours = upstream_stage1_key(key)
        if ours is not None:
            table[key] = ours
        elif any(key.startswith(p) for p in UNSUPPORTED_UPSTREAM_STAGE1):
            unsupported.append(key)
        else:
            unmapped.append(key)
    if unsupported or unmapped:
        reasons = sorted(
            {why for p, why in UNSUPPORTED_UPSTREAM_STAGE1.items() if any(k.startswith(p) for k in unsupported)}
        )
        raise CheckpointError(
            f"upstream stage-1 keys without a project counterpart: unsupported {sorted(unsupported)} ({reasons}); "
            f"unmapped {sorted(unmapped)}"
        )
    targets = list(table.values())
    if len(set(targets)) != len(targets):
        raise CheckpointError("upstream stage-1 key table maps two upstream keys to one project key")
    return table


def convert_upstream_stage1_state_dict(
    state_dict: Mapping[str, torch.Tensor], drop_prefixes: Iterable[str] = ()
) -> dict[str, torch.Tensor]:
    """Rename an upstream stage-1 state dict (`model.pt["model"]`, already loaded) to project keys."""
    table = map_upstream_stage1_keys(state_dict.keys(), drop_prefixes)
    return {ours: state_dict[up] for up, ours in table.items()}


# GE / DexTacWAM DiT: video world model and action expert are one upstream module, two here.
# (upstream prefix, project prefix); the first matching rule wins. A prefix ending in "." maps a
# sub-tree, one without maps exactly that key.
DIT_RULES: tuple[tuple[str, str], ...] = (
    ("proj_in.", "world_model.proj_in."),
    ("time_embed.", "world_model.time_embed."),
    ("scale_shift_table", "world_model.scale_shift_table"),
    ("view_embed", "world_model.view_embed"),
    ("view_ada.", "world_model.view_ada."),
    ("caption_projection.", "world_model.caption_projection."),
    ("transformer_blocks.", "world_model.transformer_blocks."),
    ("proj_out.", "world_model.proj_out."),
    ("action_proj_in.", "action_expert.proj_in."),
    ("action_time_embed.", "action_expert.time_embed."),
    ("action_scale_shift_table", "action_expert.scale_shift_table"),
    ("action_blocks.", "action_expert.blocks."),
    ("action_proj_out.", "action_expert.proj_out."),
)


VAE_RULES: tuple[tuple[str, str], ...] = (
    ("encoder.", "vae.encoder."),
    ("decoder.", "vae.decoder."),
    ("latents_mean", "vae.latents_mean"),
    ("latents_std", "vae.latents_std"),
)


__all__ = [
    "DIT_RULES",
    "VAE_RULES",
    "map_key",
    "UNSUPPORTED_UPSTREAM_STAGE1",
    "UPSTREAM_STAGE1_PREFIXES",
    "convert_upstream_stage1_state_dict",
    "map_upstream_stage1_keys",
    "upstream_stage1_key",
]
