"""dextacwam-convert-checkpoint: upstream artefacts -> one project checkpoint the nodes' `checkpoint` parameter loads.

    dextacwam-convert-checkpoint --config paper --dit STEP_DIR --stage1 model.pt \\
        --stats stats.json --out models/converted.safetensors
    dextacwam-convert-checkpoint --check-keys shared_keys.json [--config paper]

Sources (any combination; each fills the sub-modules its table covers):
  --dit     GE-base .safetensors, or a GE-Act / DexTacWAM stage-2/3 step dir (diffusion_pytorch_model.safetensors + config.json
            [+ projector.pt, read weights-only and ignored: never called when disable_projector is set])
  --stage1  DexTacWAM stage-1 model.pt (weights-only): LTX VAE + gray->RGB + compressor + flow heads
  --vae     a diffusers LTX-Video VAE directory
  --stats   the authors' stats JSON (mean/std/q01/q99 per key), mapped onto params/layout.yaml
Sub-modules no source fills are refused unless named with --init (they keep the seeded init, as the authors'
stage 3 starts a fresh action expert). Shapes must agree; --init-mismatched applies the authors' GE-base ->
stage-2 rule (ignore_mismatched_sizes: a mis-shaped tensor is dropped and keeps its init), listing each.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from dextacwam_ros.convert import keymaps
from dextacwam_ros.convert.errors import ConvertError
from dextacwam_ros.convert.sources import read_dit_step, read_stage1, read_stats_json, read_vae_dir
from dextacwam_ros.model import NormStats, build_model, load_model_config, save_checkpoint
from dextacwam_ros.model.errors import ModelError

PARTS = ("vae", "gray_to_rgb", "compressor", "world_model", "action_expert")
# Default config for a key list, by its file name (the project's paper config for DexTacWAM and GE alike).
DEFAULT_CONFIG = "paper"


# GE / DexTacWAM config.json field -> the project config value it must equal.
def _dit_config_expectations(cfg) -> dict[str, object]:
    return {
        "in_channels": cfg.latent_channels,
        "num_layers": cfg.dit.num_layers,
        "num_attention_heads": cfg.dit.heads,
        "attention_head_dim": cfg.dit.head_dim,
        "caption_channels": cfg.dit.caption_channels,
        "action_num_attention_heads": cfg.action.heads,
        "action_attention_head_dim": cfg.action.head_dim,
    }


def check_dit_config(path: Path, upstream: dict, cfg) -> None:
    """Refuse a step directory whose config.json disagrees with the project config, naming each field."""
    diffs = [
        f"{k}: checkpoint {upstream[k]!r} != config {v!r}"
        for k, v in _dit_config_expectations(cfg).items()
        if k in upstream and upstream[k] != v and not (k.startswith("action_") and not upstream.get("action_expert"))
    ]
    if upstream.get("action_expert") and bool(upstream.get("action_kv_rmsnorm", False)) != cfg.action.kv_norm:
        diffs.append(f"action_kv_rmsnorm: checkpoint {upstream.get('action_kv_rmsnorm')!r} != config {cfg.action.kv_norm!r}")
    if upstream.get("dual_cross_attn") or upstream.get("action_kv_rmsnorm_affine"):
        diffs.append("dual_cross_attn / action_kv_rmsnorm_affine: not supported by this project's action expert")
    if diffs:
        raise ConvertError(f"{path}/config.json does not match config {cfg.name!r}: " + "; ".join(diffs))


def _shapes(sd: dict[str, torch.Tensor]) -> dict[str, tuple[int, ...]]:
    return {k: tuple(v.shape) for k, v in sd.items()}


def check_keys(json_path: Path, config: str) -> keymaps.Coverage:
    """Key coverage of an upstream key/shape list against the project's model built on the meta device."""
    data = json.loads(Path(json_path).read_text())
    sd = data.get("state_dict") or {}
    upstream = {k: tuple(v["shape"]) for k, v in sd.items()}
    cfg = load_model_config(config)
    model = build_model(cfg, device="meta")
    project = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    kind = keymaps.detect_kind(upstream.keys())
    return keymaps.coverage(upstream, project, kind)


def _print_coverage(cov: keymaps.Coverage, out=None) -> None:
    out = out or sys.stdout
    for title, items in (("unmapped", cov.unmapped), ("unused", cov.unused), ("shape mismatches", cov.mismatched),
                         ("ignored", cov.ignored)):
        for it in items[:50]:
            print(f"  {title}: {it}", file=out)
        if len(items) > 50:
            print(f"  {title}: ... {len(items) - 50} more", file=out)
    print(f"source kind {cov.kind}", file=out)
    print(cov.summary(), file=out)


def convert(
    config: str,
    dit: Path | None = None,
    stage1: Path | None = None,
    vae: Path | None = None,
    stats: Path | None = None,
    init: tuple[str, ...] = (),
    init_mismatched: bool = False,
    ignore: tuple[str, ...] = (),
    std_floor: float = 1e-6,
    allow_constant_dims: bool = False,
    seed: int = 0,
) -> tuple[torch.nn.Module, NormStats | None, list[str]]:
    """Build the config's model, fill it from the sources by table, and return (model, stats, report lines)."""
    cfg = load_model_config(config)
    model = build_model(cfg, seed=seed)
    own = model.state_dict()
    own_shapes = _shapes(own)
    report: list[str] = []
    filled: dict[str, torch.Tensor] = {}
    covered: set[str] = set()
    sources: list[tuple[str, dict[str, torch.Tensor], keymaps.SourceKind]] = []
    if dit is not None:
        step = read_dit_step(dit)
        check_dit_config(dit, step.config, cfg)
        try:
            kind = keymaps.detect_kind(step.weights.keys())
        except ValueError as exc:
            raise ConvertError(f"{dit}: {exc}") from None
        sources.append((str(dit), step.weights, kind))
        if step.projector is not None:
            report.append(f"{dit}/projector.pt: {len(step.projector)} keys ignored ({keymaps.PROJECTOR_IGNORED_REASON})")
    if stage1 is not None:
        sources.append((str(stage1), read_stage1(stage1), keymaps.STAGE1))
    if vae is not None:
        sources.append((str(vae), read_vae_dir(vae), keymaps.VAE))
    kept: set[str] = set()  # project keys deliberately left at init (mismatched, ignored)
    for name, sd, kind in sources:
        cov = keymaps.coverage(_shapes(sd), own_shapes, kind, ignore)
        report.append(f"{name}: {kind.name}: {cov.summary()}")
        if cov.unmapped:
            raise ConvertError(f"{name}: {len(cov.unmapped)} unmapped key(s) (name them with --ignore): {cov.unmapped[:10]}")
        if cov.mismatched and not init_mismatched:
            raise ConvertError(
                f"{name}: {len(cov.mismatched)} shape mismatch(es): {cov.mismatched[:10]} "
                "(--init-mismatched keeps the seeded init for them, as the authors' ignore_mismatched_sizes does)"
            )
        for m in cov.mismatched:
            report.append(f"  kept at init (mismatched): {m}")
            kept.add(keymaps.map_key(m.split(":")[0], kind.rules) or "")
        kept.update(k for k in cov.ignored if k.split(".")[0] in PARTS)
        for src, dst in cov.mapped.items():
            t = sd[src]
            if not torch.isfinite(t.float()).all():
                raise ConvertError(f"{name}: tensor {src!r} has non-finite values")
            filled[dst] = t.to(own[dst].dtype)
        covered.update(kind.covers)
    for part in PARTS:
        part_keys = [k for k in own if k.split(".")[0] == part]
        missing = [k for k in part_keys if k not in filled and k not in kept]
        if not missing:
            continue
        if part in init:
            report.append(f"{part}: {len(missing)} tensor(s) keep the seeded init (--init {part})")
        elif part in covered:
            raise ConvertError(f"{part}: {len(missing)} project key(s) no source fills: {missing[:10]}")
        else:
            raise ConvertError(f"{part}: no source fills it ({len(part_keys)} tensors); give a source or --init {part}")
    result = model.load_state_dict(filled, strict=False)
    if result.unexpected_keys:
        raise ConvertError(f"unexpected keys after mapping: {result.unexpected_keys[:10]}")
    norm = None
    if stats is not None:
        st = read_stats_json(stats, cfg.lay, std_floor, allow_constant_dims)
        norm = NormStats(st["state"]["q01"], st["state"]["q99"], st["action"]["q01"], st["action"]["q99"])
        report.append(f"{stats}: state {norm.state_dim} / action {norm.action_dim} dims (q01/q99)")
    return model.eval(), norm, report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="dextacwam-convert-checkpoint", description=__doc__.splitlines()[0])
    ap.add_argument("--check-keys", type=Path, help="upstream key/shape list (JSON): report coverage and exit")
    ap.add_argument("--config", default=None, help=f"project model config (name or YAML); default {DEFAULT_CONFIG}")
    ap.add_argument("--dit", type=Path)
    ap.add_argument("--stage1", type=Path)
    ap.add_argument("--vae", type=Path)
    ap.add_argument("--stats", type=Path)
    ap.add_argument("--init", action="append", default=[], choices=PARTS, help="sub-module left at its seeded init")
    ap.add_argument("--init-mismatched", action="store_true")
    ap.add_argument("--ignore", action="append", default=[], help="fnmatch pattern of upstream keys to ignore")
    ap.add_argument("--std-floor", type=float, default=1e-6)
    ap.add_argument("--allow-constant-dims", action="store_true")
    ap.add_argument("--seed", type=int, default=0, help="seed of the init of parts no source fills (--init)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    config = args.config or DEFAULT_CONFIG
    try:
        if args.check_keys is not None:
            cov = check_keys(args.check_keys, config)
            _print_coverage(cov)
            return 0
        if args.out is None:
            ap.error("--out is required (or --check-keys)")
        model, norm, report = convert(
            config, args.dit, args.stage1, args.vae, args.stats, tuple(args.init), args.init_mismatched,
            tuple(args.ignore), args.std_floor, args.allow_constant_dims, args.seed,
        )
        for line in report:
            print(line)
        save_checkpoint(args.out, model, norm)
        n = sum(int(np.prod(t.shape)) for t in model.state_dict().values())
        print(f"wrote {args.out}: config {model.cfg.name}, {n:,} values, norm stats {'yes' if norm else 'no'}")
        return 0
    except (ConvertError, ModelError, ValueError) as exc:
        print(f"dextacwam-convert-checkpoint: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
