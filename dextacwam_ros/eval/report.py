"""Evaluation outputs: report.json (NaN written as null), a markdown summary and PNG figures (matplotlib)."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dextacwam_ros.eval.metrics import horizon_windows, window_label


def jsonable(x: Any) -> Any:
    """Plain JSON types: numpy scalars/arrays converted, NaN / inf -> None, tuples -> lists."""
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        f = float(x)
        return f if math.isfinite(f) else None
    return x


def write_json(path: Path, doc: Mapping[str, Any]) -> None:
    """Write atomically (tmp + rename); strict JSON (no NaN tokens)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(jsonable(doc), indent=1, sort_keys=False, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


# ---- figures -------------------------------------------------------------------------------------------------
def line_plot(
    path: Path,
    series: Mapping[str, Sequence[float]],
    title: str,
    xlabel: str,
    ylabel: str,
    x: Sequence[float] | Mapping[str, Sequence[float]] | None = None,
    vlines: Mapping[str, float] | None = None,
) -> None:
    """Write a line chart (matplotlib, Agg). x: one x axis for every series, or one per series name (default:
    the sample index); NaN points leave gaps. vlines: labelled vertical dashed lines (e.g. the end of a warm-up)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5.6), dpi=100)
    for name, ys in series.items():
        xs = x.get(name) if isinstance(x, Mapping) else x
        ax.plot(np.arange(len(ys)) if xs is None else np.asarray(xs, float), np.asarray(ys, float), label=name)
    for k, (label, xv) in enumerate((vlines or {}).items()):
        ax.axvline(xv, color=f"C{len(series) + k}", linestyle="--", linewidth=1, label=label)
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def action_figures(out: Path, methods: Mapping[str, Mapping[str, Any]], hands: Sequence[str]) -> dict[str, str]:
    """Action error against horizon step: normalised MSE, EE position / rotation error (mean over arms)."""
    figs: dict[str, str] = {}
    per = {m: s.get("per_step", {}) for m, s in methods.items() if s.get("per_step")}
    if not per:
        return figs
    specs = [
        ("action_mse_vs_horizon.png", lambda p: p.get("mse"), "Open-loop action MSE (normalised) vs horizon", "MSE"),
        (
            "ee_pos_err_vs_horizon.png",
            lambda p: _arm_mean(p, "pos_err_mm", hands),
            "EE position error vs horizon",
            "mm",
        ),
        (
            "ee_rot_err_vs_horizon.png",
            lambda p: _arm_mean(p, "rot_err_deg", hands),
            "EE rotation error vs horizon",
            "deg",
        ),
        ("hand_mae_vs_horizon.png", lambda p: p.get("hand_mae_rad"), "Hand joint MAE vs horizon", "rad"),
    ]
    for name, get, title, unit in specs:
        series = {m: v for m, p in per.items() if (v := get(p)) is not None}
        if series:
            line_plot(out / name, series, title, "chunk step (1/30 s)", unit)
            figs[name] = title
    return figs


def _arm_mean(per_step: Mapping[str, Sequence[float]], key: str, hands: Sequence[str]) -> list[float] | None:
    rows = [np.asarray(per_step[f"{key}/{h}"], float) for h in hands if f"{key}/{h}" in per_step]
    if not rows:
        return None
    with np.errstate(invalid="ignore"):
        return np.nanmean(np.stack(rows), axis=0).tolist() if np.isfinite(np.stack(rows)).any() else None


# ---- markdown ------------------------------------------------------------------------------------------------
def fmt_value(v: Any, digits: int = 4) -> str:
    """A number for a markdown table: `digits` significant digits, "n/a" for None or a non-finite float."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def markdown_summary(report: Mapping[str, Any]) -> str:
    """Human-readable summary of a report dict (the same numbers as report.json)."""
    meta = report.get("meta", {})
    lines = [
        "# dextacwam-eval report",
        "",
        f"- checkpoint: `{meta.get('checkpoint')}` (config `{meta.get('config')}`)",
        f"- dataset: `{meta.get('dataset')}`, split `{meta.get('split')}`, episodes {meta.get('episodes')}",
        (
            f"- windows evaluated: {meta.get('windows_evaluated')}, skipped (too short for the horizon): "
            f"{meta.get('windows_skipped_short')}"
        ),
        (
            f"- denoising steps {meta.get('num_steps')}, seed {meta.get('seed')}, cameras {meta.get('cameras')}, "
            f"norm stats: {meta.get('norm_stats_source')}"
        ),
        "",
    ]
    for note in meta.get("notes", []):
        lines.append(f"> {note}")
    if meta.get("notes"):
        lines.append("")
    act = report.get("actions", {})
    if act:
        chunk = int(meta.get("chunk_len", 54))
        wins = [window_label(a, b) for a, b in horizon_windows(chunk)]
        hands = meta.get("hands", ["left", "right"])
        lines += [
            "## Open-loop actions",
            "",
            "Normalised-space MSE (action blocks, state echo excluded) per horizon window:",
            "",
        ]
        lines += ["| method | " + " | ".join(wins) + " | all |", "|---" * (len(wins) + 2) + "|"]
        for m, s in act.items():
            bh = s.get("by_horizon", {})
            row = [fmt_value(bh.get(w, {}).get("mse")) for w in wins] + [fmt_value(s.get("overall", {}).get("mse"))]
            lines.append(f"| {m} | " + " | ".join(row) + " |")
        lines += ["", "Whole chunk, raw units:", ""]
        cols = [f"pos {h} (mm)" for h in hands] + [f"rot {h} (deg)" for h in hands] + ["hand MAE (rad)", "decode fails"]
        lines += ["| method | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
        for m, s in act.items():
            o = s.get("overall", {})
            row = [fmt_value(o.get(f"pos_err_mm/{h}")) for h in hands] + [fmt_value(o.get(f"rot_err_deg/{h}")) for h in hands]
            row += [fmt_value(o.get("hand_mae_rad")), str(s.get("pose_decode_failures", 0))]
            lines.append(f"| {m} | " + " | ".join(row) + " |")
        lines.append("")
    lines += _world_model_lines(report.get("world_model") or {})
    lines += _tactile_lines(report.get("tactile_encoder") or {})
    figs = report.get("figures", {})
    if figs:
        lines += ["## Figures", ""] + [f"![{t}]({n})" for n, t in figs.items()] + [""]
    lines += [
        "Definitions: `dextacwam_ros/eval/metrics.py` (module docstring); every number above is in report.json.",
        "",
    ]
    return "\n".join(lines)


def _world_model_lines(wm: Mapping[str, Any]) -> list[str]:
    if not wm:
        return []
    lines = ["## World-model rollout", ""]
    lat = wm.get("latent", {})
    if lat:
        lines += ["Future latents (per window, averaged over windows):", ""]
        lines += ["| views | windows | cosine | NMSE | copy-last cosine | copy-last NMSE | error ratio vs copy-last |"]
        lines += ["|---|---|---|---|---|---|---|"]
        for g, v in lat.items():
            keys = ("cosine", "nmse", "copy_last_cosine", "copy_last_nmse", "error_ratio_vs_copy_last")
            lines.append(f"| {g} | {v.get('n_windows')} | " + " | ".join(fmt_value(v.get(k)) for k in keys) + " |")
        lines.append("")
    con = wm.get("contact_flow_space", {})
    if con:
        lines += [
            "Predicted tactile futures in flow space (post-fusion flow head, contact: |(dx, dy, div)| > 0.5 px):",
            "",
        ]
        lines += ["| source | precision | recall | F1 | fingers with contact | P / R / F1 (authors' convention) |"]
        lines += ["|---|---|---|---|---|---|"]
        for k, v in con.items():
            auth = " / ".join(fmt_value(v.get(x)) for x in ("precision_mean_authors", "recall_mean_authors", "f1_authors"))
            lines.append(
                f"| {k} | {fmt_value(v.get('precision_mean'))} | {fmt_value(v.get('recall_mean'))} | {fmt_value(v.get('f1'))} | "
                f"{v.get('fingers_with_contact')}/{v.get('fingers')} | {auth} |"
            )
        lines.append("")
    vid = wm.get("video", {})
    if vid:
        lines += ["Decoded camera futures (PSNR dB, SSIM), per view, and paired per episode (model - copy-last):", ""]
        lines += ["| metric | source | per view | paired mean diff | 95 % CI | episodes |", "|---|---|---|---|---|---|"]
        for metric, v in vid.items():
            pair = v.get("paired_model_minus_copy_last", {})
            ci = pair.get("ci95") or [None, None]
            for src, per_view in v.get("per_view", {}).items():
                views = ", ".join(f"{c} {fmt_value(x)}" for c, x in per_view.items())
                tail = (
                    f"{fmt_value(pair.get('mean_diff'))} | [{fmt_value(ci[0])}, {fmt_value(ci[1])}] | {pair.get('n_episodes')}"
                    if src == "model"
                    else " | | "
                )
                lines.append(f"| {metric} | {src} | {views} | {tail} |")
        lines.append("")
    return lines


def _tactile_lines(tac: Mapping[str, Any]) -> list[str]:
    if not tac:
        return []
    lines = ["## Tactile encoder (stage-1 flow heads)", "", f"Clips: {tac.get('clip_frames', '')}.", ""]
    lines += [
        "| clip | pre-fusion recall | post-fusion recall | retention | post precision | post F1 | "
        "recall pre / post (authors) | retention (authors) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key in ("@1", "@9"):
        v = tac.get(key)
        if not v:
            continue
        pre, post = v.get("pre_fusion") or {}, v.get("post_fusion") or {}
        auth = f"{fmt_value(pre.get('recall_mean_authors'))} / {fmt_value(post.get('recall_mean_authors'))}"
        cells = [
            fmt_value(pre.get("recall_mean")),
            fmt_value(post.get("recall_mean")),
            fmt_value(v.get("retention")),
            fmt_value(post.get("precision_mean")),
            fmt_value(post.get("f1")),
            auth,
            fmt_value(v.get("retention_authors")),
        ]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines


def write_report(out_dir: str | Path, report: dict[str, Any], figures: bool = True) -> Path:
    """report.json + summary.md (+ PNG figures) under out_dir; returns the report.json path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if figures and report.get("actions"):
        report["figures"] = action_figures(
            out, report["actions"], report.get("meta", {}).get("hands", ["left", "right"])
        )
    path = out / "report.json"
    write_json(path, report)
    (out / "summary.md").write_text(markdown_summary(jsonable(report)), encoding="utf-8")
    return path
