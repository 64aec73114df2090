"""Explicit key tables, one per upstream source, and which project sub-modules each source fills.

A rule maps an upstream prefix to a project prefix (a prefix ending in "." maps a sub-tree; one
without maps exactly that key). Keys no rule covers are *unmapped*; project keys of the covered
sub-modules that no upstream key fills are *unused* (they would keep their seeded init). Both make
a conversion fail unless named ignorable.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field

from dextacwam_ros.model.upstream_keys import DIT_RULES, UPSTREAM_STAGE1_PREFIXES, VAE_RULES, map_key

Rules = tuple[tuple[str, str], ...]

STAGE1_RULES: Rules = UPSTREAM_STAGE1_PREFIXES

# DexTacWAM's TactileProjector (projector.pt): cube_handover sets tactile_vae.config.disable_projector,
# so it is built and saved but never called in the forward; it has no counterpart here.
PROJECTOR_IGNORED_REASON = "TactileProjector from projector.pt: saved but never called (disable_projector: true)"


@dataclass(frozen=True)
class SourceKind:
    """One kind of upstream artefact: its key table and the project sub-modules it fills."""

    name: str
    rules: Rules
    covers: tuple[str, ...]


DIT_ACTION = SourceKind("dit+action", DIT_RULES, ("world_model", "action_expert"))
DIT_VIDEO = SourceKind("dit", DIT_RULES, ("world_model",))
STAGE1 = SourceKind("stage1", STAGE1_RULES, ("vae", "gray_to_rgb", "compressor"))
VAE = SourceKind("vae", VAE_RULES, ("vae",))


def detect_kind(keys: set[str] | list[str]) -> SourceKind:
    """Which table applies to a state dict, from its key names."""
    ks = set(keys)
    if any(k.startswith("adapter.") for k in ks):
        return STAGE1
    if any(k.startswith("transformer_blocks.") for k in ks):
        return DIT_ACTION if any(k.startswith("action_blocks.") for k in ks) else DIT_VIDEO
    if any(k.startswith("encoder.") for k in ks) and any(k.startswith("decoder.") for k in ks):
        return VAE
    raise ValueError("unrecognised state dict: no transformer_blocks.*, adapter.* or encoder./decoder.* keys")


@dataclass
class Coverage:
    """How one upstream state dict lines up with the project's model."""

    kind: str
    mapped: dict[str, str] = field(default_factory=dict)  # upstream key -> project key (shapes agree)
    unmapped: list[str] = field(default_factory=list)  # upstream keys no rule covers
    unused: list[str] = field(default_factory=list)  # project keys of covered modules nothing fills
    mismatched: list[str] = field(default_factory=list)  # "key: upstream [..] vs project [..]"
    ignored: list[str] = field(default_factory=list)  # keys named ignorable

    def summary(self) -> str:
        return (
            f"mapped {len(self.mapped)}, unmapped {len(self.unmapped)}, unused {len(self.unused)}, "
            f"shape mismatches {len(self.mismatched)}"
        )


def coverage(
    upstream_shapes: dict[str, tuple[int, ...]],
    project_shapes: dict[str, tuple[int, ...]],
    kind: SourceKind,
    ignore: tuple[str, ...] = (),
) -> Coverage:
    """Map every upstream key, compare shapes, and list what is left on either side."""
    cov = Coverage(kind=kind.name)
    filled: set[str] = set()
    for key in sorted(upstream_shapes):
        if any(fnmatch.fnmatchcase(key, p) for p in ignore):
            cov.ignored.append(key)
            continue
        dst = map_key(key, kind.rules)
        if dst is None or dst not in project_shapes:
            cov.unmapped.append(key if dst is None else f"{key} -> {dst} (no such project key)")
            continue
        filled.add(dst)
        src_shape, dst_shape = tuple(upstream_shapes[key]), tuple(project_shapes[dst])
        if src_shape != dst_shape:
            cov.mismatched.append(f"{key}: upstream {list(src_shape)} vs project {list(dst_shape)}")
        else:
            cov.mapped[key] = dst
    for dst in sorted(project_shapes):
        if dst.split(".")[0] in kind.covers and dst not in filled:
            if any(fnmatch.fnmatchcase(dst, p) for p in ignore):
                cov.ignored.append(dst)
            else:
                cov.unused.append(dst)
    return cov
