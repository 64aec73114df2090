"""The touch ablation, one command: train every variant with the same recipe, evaluate them on the same held-out
handover_touch episodes, write RUN/ablation_report.json and the ablation section of docs/results.md.

    python -m benchmarks.ablation --recipe params/train_ablation_touch.yaml --run-dir runs/ablation [--doc]

The recipe is a `dextacwam-train-recipe` file plus an `ablation:` section: `variants` maps a variant name to the
model-config keys it overrides (nested sections as mappings), `eval` gives the held-out episodes (count,
duration_s, seed0, task) and the evaluation (stride, noise_scale, num_steps). Each variant gets a config YAML
(the recipe's model config with its overrides) and a recipe pointing to it under RUN/<variant>/; every variant
trains on the same episodes and dataset (the first variant's, shared by link), with the recipe's budget and seeds.
A variant whose config the model does not accept is reported as not supported, with the config error.

Evaluation: `dextacwam-eval` on the held-out dataset (every episode in the validation split, refused if one is a
training bag) for the overall figures, and the same predictor and metrics (`eval.metrics.action_step_errors`) on
the windows whose anchor lies in a contact phase (`contact_phase_anchors`).

Rerunning the same command after an interruption redoes nothing that finished: the recipe resumes every stage
from its last checkpoint, and a variant's evaluation is read back from RUN/eval/<variant>/ablation_entry.json
while its checkpoint's content and the evaluation settings are unchanged (`cached_evaluation`).
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import logging
import math
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from benchmarks.report import DOCS, write_section
from dextacwam_ros.dataset import BuildParams, DatasetStore, build_dataset
from dextacwam_ros.eval import metrics as M
from dextacwam_ros.eval.cli import main as eval_main
from dextacwam_ros.eval.rollout import model_cameras, observation_from_window, window_latents
from dextacwam_ros.model import ChunkPredictor, NormStats, load_checkpoint, load_model_config
from dextacwam_ros.model.config import config_from_dict
from dextacwam_ros.model.errors import ModelConfigError
from dextacwam_ros.train.recipe import generate_episodes, run_recipe

ROOT = Path(__file__).resolve().parents[1]
CONTACT_FORCE_N = 0.5  # a fingertip touches when |F| > 0.5 N
FREE_FRAMES = 10  # an onset is preceded by this many frames with every fingertip of the hand free
METRICS = ("mse", "pos_err_mm/right", "hand_mae_rad")  # reported per phase (mse: normalised, action blocks)
TARGETS = ("vision_only contact-phase MSE >= 1.5 x full", "tactile_conditioning contact-phase MSE > full")

CONTACT_PHASE = (f"windows whose anchor frame lies within one chunk (54 frames) after a contact onset: a hand's largest "
                 f"fingertip force |F| rising above {CONTACT_FORCE_N} N after {FREE_FRAMES} frames below it (recorded "
                 "wrench); reported for either hand and per hand (the receiving hand's onset is the one only touch shows)")
MSE_DEF = "dextacwam-eval's normalised action MSE over the chunk (action blocks, state echo excluded)"
# What the vision_only variant is (the code it runs, not guessed).
VISION_ONLY_NOTE = """`vision_only` (`tactile_mode: none`): the same model with an empty tactile segment: no gray->RGB adapter,
no compressor and no tactile view rows (`model/dextacwam.py`), so the world model and the action expert run over
the head camera alone, and the action expert's K/V norm is Eq. 4's visual half over every token (`kv_rms_split`).
The recipe skips stage 1, which has nothing to train (`recipe_report.json`, `steps.stage1`: skipped, with the
reason), and trains stage 0 on the same camera and fingertip frames with the same seeds, so every variant encodes
the camera with the same VAE; its latent windows and evaluation observations read no fingertip frame. Deployed, the
inference node takes the observation time from the camera frames and asks the compressor for nothing; tactile
latents sent to it are refused."""
OBSERVED_NOTE = """`tactile_conditioning` (`dit.tactile_future_input: observed`): the tactile future slots are clean inputs at
timestep 0, never noised and never in the loss (`DexTacWAM.noised_latents`, `world_model_loss`), so touch reaches
the action expert through the DiT's hidden states but the world model does not predict it. Its stage 2 trains on
`clean_true` latents, whose tactile future is the true 9-frame clip, while stage 3 and deployment feed the current
frame repeated (`clean_deploy`)."""
# What the full-budget command costs, estimated from measured parts (the doc says so; replaced by the run's own
# wall time once it has run).
ESTIMATE = """Estimated time on the 2-core CPU, unloaded: about 100 min for `full` and `tactile_conditioning`, at most
~47 min more for `vision_only`. Training: ~37 min per variant (the shipped tiny_head recipe,
`runs/tiny_head/recipe_report.json`: 2208 s), ~3 min less for each variant after the first (they reuse the episodes
and dataset). `vision_only` skips stage 1 (302 s of that recipe, docs/benchmarks.md "Training") and the tactile
encoding of the latent cache, and its world model attends over 1 view instead of 3, so its ~34 min is an upper
bound (not measured). Evaluation: per variant 224 windows (8 episodes, anchors every 9 frames) plus ~96
contact-phase windows scored again (2 onsets x 6 anchors per episode), at <= 2.5 s each (the shipped model's
dextacwam-eval took 265 s for 56 windows with world-model rollout, tactile metrics and an untrained baseline, all
skipped here), ~13 min per variant. The micro pipeline check (`test/test_recorder_ablation.py`: 2 + 1 episodes
of 3 s, 2 steps per stage, 3 variants) took 70 CPU-s (58 s user + 11 s system)."""

log = logging.getLogger("benchmarks.ablation")


# ---- contact phase ---------------------------------------------------------------------------------------------
def contact_onsets(force: np.ndarray, n_hands: int, fingers: int) -> dict[int, list[int]]:
    """hand -> frames where the hand's largest fingertip force |F| rises above CONTACT_FORCE_N after FREE_FRAMES
    frames below it. force: [n, n_hands * fingers * 6] (the dataset's `force` array, wrench per finger)."""
    f = np.linalg.norm(np.asarray(force, dtype=np.float64).reshape(len(force), n_hands, fingers, 6)[..., :3], axis=-1)
    touching = f.max(axis=2) > CONTACT_FORCE_N  # [n, hands]
    out: dict[int, list[int]] = {}
    for h in range(n_hands):
        on = touching[:, h]
        out[h] = [int(t) for t in range(FREE_FRAMES, len(on)) if on[t] and not on[t - FREE_FRAMES:t].any()]
    return out


def contact_phase_anchors(anchors: list[int], onsets: dict[int, list[int]], chunk_len: int) -> dict[str, list[int]]:
    """Anchors in a contact phase: within one chunk (chunk_len frames) after an onset, per hand and for any hand."""
    per = {h: sorted(t for t in anchors if any(o <= t < o + chunk_len for o in ons)) for h, ons in onsets.items()}
    return {**{str(h): v for h, v in per.items()}, "any": sorted({t for v in per.values() for t in v})}


def score_windows(checkpoint: Path, dataset: Path, anchors: dict[str, list[int]], num_steps: int | None,
                  noise_scale: float, seed: int | None = None) -> dict[str, Any]:
    """ActionAccumulator summary of the checkpoint's chunks at the given anchors ({episode id: [t, ...]}), scored
    as dextacwam-eval scores its windows (same predictor seed, observation, norm stats and metrics)."""

    model, stats, _ = load_checkpoint(checkpoint)
    store = DatasetStore(dataset, layout=model.cfg.lay, check_layout=False)
    stats = stats or NormStats.from_arrays(store.stats.norm_arrays())
    lay = store.layout
    pred = ChunkPredictor(model, num_steps=num_steps or model.cfg.inference.num_steps,
                          seed=int(model.cfg.inference.seed if seed is None else seed), noise_scale=noise_scale)
    acc = M.ActionAccumulator(lay.chunk_len)
    with torch.no_grad():
        for ep in store.episodes_of("val"):
            cams = model_cameras(model, ep)
            for t in anchors.get(ep.id, []):
                w = ep.window(int(t), mode="uniform")
                lat = window_latents(model, ep, w, cams)
                obs = observation_from_window(model, ep, int(t), cameras=cams, norm_stats=stats, window=w, latents=lat)
                a_norm = pred.predict(obs).actions.astype(np.float64)
                true_raw = w.chunk.actions
                acc.add(M.action_step_errors(stats.denormalize_chunk(a_norm), true_raw, a_norm,
                                             stats.normalize_chunk(true_raw), lay), w.chunk.mask, ep.id)
    return acc.summary()


# ---- variants --------------------------------------------------------------------------------------------------
def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def variant_config(base_model: str, name: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """The variant's model config as a plain dict (validated; raises ModelConfigError)."""

    base = json.loads(load_model_config(base_model).to_json())
    data = _merge(base, overrides or {})
    data["name"] = f"{base['name']}_{name}"
    config_from_dict(data, where=f"ablation variant {name!r} ({base_model} + {overrides})")
    return data


def _link(dst: Path, src: Path) -> None:
    if not dst.exists() and not dst.is_symlink():
        dst.symlink_to(src.resolve(), target_is_directory=True)


def train_variant(recipe: dict[str, Any], name: str, cfg: dict[str, Any], run_dir: Path,
                  share_from: Path | None) -> dict[str, Any]:
    """Write RUN/<name>/{model.yaml, recipe.yaml} and run the training recipe; bags and dataset are shared."""

    vdir = run_dir / name
    vdir.mkdir(parents=True, exist_ok=True)
    (vdir / "model.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    r = {k: v for k, v in recipe.items() if k != "ablation"}
    r["model"] = str((vdir / "model.yaml").resolve())
    (vdir / "recipe.yaml").write_text(yaml.safe_dump(r, sort_keys=False))
    if share_from is not None:
        _link(vdir / "bags", share_from / "bags")
        _link(vdir / "dataset", share_from / "dataset")
    t0 = time.perf_counter()
    rep = run_recipe(vdir / "recipe.yaml", vdir, vdir / "model.safetensors")
    return {"checkpoint": str(vdir / "model.safetensors"), "train_wall_s": round(time.perf_counter() - t0, 1),
            "recipe_total_wall_s": rep.get("total_wall_s"), "val_losses": rep.get("val_losses")}


def train_variants(recipe: dict[str, Any], names: list[str], run_dir: Path) -> tuple[dict[str, Any], Path | None]:
    """Train each named variant of recipe["ablation"]["variants"] (train_variant), the first one's episodes and
    dataset shared by the others: ({name: entry with status "trained" or "not supported" and why}, the first
    trained variant's directory or None)."""
    variants: dict[str, Any] = {}
    shared: Path | None = None
    for name in names:
        entry: dict[str, Any] = {"overrides": recipe["ablation"]["variants"][name] or {}}
        variants[name] = entry
        try:
            cfg = variant_config(recipe["model"], name, entry["overrides"])
        except ModelConfigError as exc:
            entry.update(status="not supported", reason=str(exc))
            log.warning("variant %s: not supported: %s", name, exc)
            continue
        entry.update(status="trained", **train_variant(recipe, name, cfg, run_dir, shared))
        shared = shared or run_dir / name
    return variants, shared


def held_out_dataset(run_dir: Path, ev: dict[str, Any], cameras: list[str], workers: int) -> Path:
    """Recorder episodes with the eval seeds, every one in the validation split."""

    bags = generate_episodes(run_dir / "eval" / "bags", ev, workers)
    ds = run_dir / "eval" / "dataset"
    if not (ds / "manifest.json").is_file():
        build_dataset(bags, ds, BuildParams(cameras=tuple(cameras), eval_only=True), progress=False)
    return ds


def evaluate_variant(name: str, checkpoint: Path, ds: Path, train_ds: Path, ev: dict[str, Any],
                     run_dir: Path) -> dict[str, Any]:
    """dextacwam-eval (overall figures) + the contact-phase windows scored alike."""

    out = run_dir / "eval" / name
    args = ["--checkpoint", str(checkpoint), "--dataset", str(ds), "--out", str(out), "--stride", str(ev["stride"]),
            "--noise-scale", str(ev["noise_scale"]), "--train-dataset", str(train_ds), "--no-untrained", "--no-figures"]
    if ev.get("num_steps"):
        args += ["--num-steps", str(ev["num_steps"])]
    t0 = time.perf_counter()
    code = eval_main(args)
    if code != 0:
        raise RuntimeError(f"dextacwam-eval {' '.join(args)} exited {code}")
    rep = json.loads((out / "report.json").read_text())
    store = DatasetStore(ds)
    lay = store.layout
    phases: dict[str, dict[str, list[int]]] = {}
    for ep in store.episodes_of("val"):
        onsets = contact_onsets(ep.array("force"), len(lay.hands), len(lay.fingers))
        for k, v in contact_phase_anchors(rep["meta"]["windows"][ep.id]["evaluated"], onsets, lay.chunk_len).items():
            phases.setdefault(k, {})[ep.id] = v
    contact = {}
    for k, anchors in phases.items():
        hand = "any" if k == "any" else lay.hands[int(k)]
        n = sum(len(v) for v in anchors.values())
        contact[hand] = {"windows": n, **(score_windows(checkpoint, ds, anchors, ev.get("num_steps"),
                                                        float(ev["noise_scale"]))["overall"] if n else {})}
    acts = rep["actions"]
    return {"eval_dir": str(out), "windows": rep["meta"]["windows_evaluated"], "overall": acts["model"]["overall"],
            "hold_last_overall": acts["hold_last"]["overall"], "contact_phase": contact,
            "eval_wall_s": round(time.perf_counter() - t0, 1)}


def checkpoint_digest(path: Path) -> str:
    """SHA-256 of a safetensors file's content (metadata, tensor names, dtypes, shapes and bytes), not of its
    bytes: the writer orders the header's metadata differently from one save to the next."""
    from safetensors import safe_open

    h = hashlib.sha256()
    with safe_open(str(path), framework="pt") as f:
        h.update(json.dumps(f.metadata() or {}, sort_keys=True).encode())
        for k in sorted(f.keys()):
            t = f.get_tensor(k).contiguous().reshape(-1)
            h.update(f"{k} {t.dtype} {list(f.get_slice(k).get_shape())}".encode())
            h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def same_key(stored: Any, key: dict[str, Any]) -> bool:
    """Whether a key read back from JSON is `key` (compared as JSON: tuples written as lists, and so on)."""
    return stored == json.loads(json.dumps(key))


def cached_evaluation(name: str, checkpoint: Path, ds: Path, train_ds: Path, ev: dict[str, Any],
                      run_dir: Path) -> dict[str, Any]:
    """evaluate_variant, reused from RUN/eval/<name>/ablation_entry.json when that was written for the same
    checkpoint content (`checkpoint_digest`) and evaluation settings: a rerun after an interruption (the recipe
    resumes each stage and writes the same checkpoint again) evaluates only what it has not."""

    key = {"checkpoint_sha256": checkpoint_digest(checkpoint), "eval": ev}
    path = run_dir / "eval" / name / "ablation_entry.json"
    if path.is_file():
        old = json.loads(path.read_text())
        if same_key(old.get("key"), key):
            log.info("variant %s: evaluation reused from %s", name, path)
            return old["entry"]
        log.info("variant %s: evaluated again: %s changed since %s", name,
                 [k for k in key if old.get("key", {}).get(k) != json.loads(json.dumps(key))[k]], path)
    entry = evaluate_variant(name, checkpoint, ds, train_ds, ev, run_dir)
    path.write_text(json.dumps({"key": key, "entry": entry}, indent=2))
    return entry


def run(recipe_path: Path, run_dir: Path, variants: list[str] | None = None, workers: int = 2) -> dict[str, Any]:

    recipe = yaml.safe_load(Path(recipe_path).read_text())
    ab = recipe.get("ablation")
    if not isinstance(ab, dict) or not isinstance(ab.get("variants"), dict) or not isinstance(ab.get("eval"), dict):
        raise SystemExit(f"{recipe_path}: needs an `ablation:` section with `variants` and `eval` mappings")
    names = variants or list(ab["variants"])
    unknown = [n for n in names if n not in ab["variants"]]
    if unknown:
        raise SystemExit(f"variants {unknown} are not in {recipe_path} (it has {list(ab['variants'])})")
    ev = {"task": recipe["episodes"].get("task", "handover"), "duration_s": recipe["episodes"]["duration_s"],
          "stride": 9, "noise_scale": 0.0, **ab["eval"]}
    run_dir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    report: dict[str, Any] = {
        "recipe": str(recipe_path), "model": recipe["model"], "task": recipe["episodes"].get("task", "handover"),
        "train_seeds": f"{recipe['episodes']['seed0']}..{recipe['episodes']['seed0'] + recipe['episodes']['count'] - 1}",
        "eval": ev, "machine": platform.machine(), "variants": {},
        "definitions": {"contact_phase": CONTACT_PHASE, "mse": MSE_DEF},
    }
    report["variants"], shared = train_variants(recipe, names, run_dir)
    if shared is not None:  # at least one variant trained
        cams = list(recipe.get("dataset", {}).get("cameras", ["head"]))
        ep = {k: ev[k] for k in ("count", "duration_s", "seed0", "task")}
        if "camera_hw" in recipe["episodes"]:  # held-out episodes rendered as the training ones
            ep["camera_hw"] = recipe["episodes"]["camera_hw"]
        ds = held_out_dataset(run_dir, ep, cams, workers)
        for name, entry in report["variants"].items():
            if entry["status"] == "trained":
                entry.update(cached_evaluation(name, Path(entry["checkpoint"]), ds, shared / "dataset", ev, run_dir))
    report["targets"] = check_targets(report["variants"])
    report["wall_s"] = round(time.perf_counter() - t_all, 1)
    (run_dir / "ablation_report.json").write_text(json.dumps(report, indent=2))
    return report


def _contact_mse(entry: dict[str, Any]) -> float:
    return float(entry.get("contact_phase", {}).get("any", {}).get("mse", math.nan))


def check_targets(variants: dict[str, Any]) -> dict[str, str]:
    """The paper's expected direction on the contact-phase MSE: met, NOT met, or why it is not measured."""
    out = {}
    for target, name, factor in zip(TARGETS, ("vision_only", "tactile_conditioning"), (1.5, None), strict=True):
        missing = [n for n in ("full", name) if variants.get(n, {}).get("status") != "trained"]
        if missing:
            out[target] = "not measured: " + "; ".join(
                f"{n} {variants.get(n, {}).get('status', 'not in this run')}"
                + (f" ({variants[n]['reason']})" if variants.get(n, {}).get("reason") else "") for n in missing)
            continue
        val, full = _contact_mse(variants[name]), _contact_mse(variants["full"])
        if not (math.isfinite(val) and math.isfinite(full)):
            out[target] = "not measured: no contact-phase window"
            continue
        met = val >= factor * full if factor else val > full
        out[target] = f"{'met' if met else 'NOT met'}: {val:.4g} vs full {full:.4g} ({val / full:.3g} x)"
    return out


# ---- the doc section -------------------------------------------------------------------------------------------
def _f(x: Any) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.4g}"


def section_text(rep: dict[str, Any]) -> str:
    ev = rep["eval"]
    lines = [
        "## Touch ablation (handover_touch)",
        "",
        (f"Generated by `python -m benchmarks.ablation --recipe {rep['recipe']} --doc`: model `{rep['model']}`, task "
        f"`{rep['task']}`, training episodes seeds {rep['train_seeds']}, the same recipe, budget and seeds for every "
        f"variant; held-out episodes seeds {ev['seed0']}..{ev['seed0'] + ev['count'] - 1} ({ev['duration_s']} s), "
        f"windows every {ev['stride']} frames, initial action noise scale {ev['noise_scale']}, {rep['machine']} CPU; "
        f"the command's last run took {rep['wall_s'] / 60:.1f} min (a rerun resumes what earlier runs trained)."),
        "",
        f"Contact phase: {rep['definitions']['contact_phase']}. MSE: {rep['definitions']['mse']}.",
        "",
        ("| variant | overrides | status | windows (all / contact: any, left, right) | contact-phase MSE (any / left / right) "
        "| overall MSE | contact MSE / full | right EE pos err, contact (mm) | hand MAE, contact (rad) |"),
        "|---|---|---|---|---|---|---|---|---|",
    ]
    full = _contact_mse(rep["variants"].get("full", {}))
    for name, e in rep["variants"].items():
        ov = json.dumps(e["overrides"]) if e["overrides"] else "none"
        if e["status"] != "trained" or "contact_phase" not in e:
            lines.append(f"| {name} | `{ov}` | {e['status']}: {e.get('reason', '')} | | | | | | |")
            continue
        cp = e["contact_phase"]
        wins = " / ".join(str(cp.get(k, {}).get("windows", 0)) for k in ("any", "left", "right"))
        mse = " / ".join(_f(cp.get(k, {}).get("mse")) for k in ("any", "left", "right"))
        ratio = _contact_mse(e) / full if math.isfinite(full) and full > 0 else math.nan
        lines.append(f"| {name} | `{ov}` | trained | {e['windows']} / {wins} | {mse} | {_f(e['overall'].get('mse'))} | "
                     f"{_f(ratio)} | {_f(cp['any'].get('pos_err_mm/right'))} | {_f(cp['any'].get('hand_mae_rad'))} |")
    hold = next((e["hold_last_overall"] for e in rep["variants"].values() if "hold_last_overall" in e), None)
    if hold:
        lines += ["", f"Reference: hold-last (the robot stays where it is) overall MSE {_f(hold.get('mse'))}."]
    lines += ["", "Paper's expected direction (contact-phase MSE), as measured:", ""]
    lines += [f"- {t}: {v}" for t, v in rep["targets"].items()]
    lines += ["", OBSERVED_NOTE]
    if "vision_only" in rep["variants"]:
        lines += ["", VISION_ONLY_NOTE]
    return "\n".join(lines)


def plan_text(recipe_path: Path) -> str:
    """The section before a full-budget run: what the command measures, which variants the model accepts."""

    r = yaml.safe_load(Path(recipe_path).read_text())
    ev, e = r["ablation"]["eval"], r["episodes"]
    rel = Path(recipe_path).resolve().relative_to(ROOT) if Path(recipe_path).resolve().is_relative_to(ROOT) else recipe_path
    lines = [
        "## Touch ablation (handover_touch)",
        "",
        (f"Not run at full budget yet. `python -m benchmarks.ablation --recipe {rel} --run-dir runs/ablation --doc` "
        f"trains every variant with the recipe (model `{r['model']}`, {e['count']} `{e['task']}` episodes of "
        f"{e['duration_s']} s, seeds {e['seed0']}..{e['seed0'] + e['count'] - 1}, the shipped model's stage budget "
        f"and seeds), evaluates each with `dextacwam-eval` on {ev['count']} held-out episodes (seeds "
        f"{ev['seed0']}..{ev['seed0'] + ev['count'] - 1}) every {ev['stride']} frames and replaces this section "
        "with the measured table."),
        "",
        (f"Contact phase: {CONTACT_PHASE}. Error: {MSE_DEF}, the right EE position error and the hand-target MAE; "
        "overall: every evaluated window."),
        "",
        "| variant | model-config overrides | accepted by the model config |",
        "|---|---|---|",
    ]
    for name, ov in r["ablation"]["variants"].items():
        try:
            variant_config(r["model"], name, ov or {})
            ok = "yes"
        except ModelConfigError as exc:
            ok = f"no: {exc}"
        lines.append(f"| {name} | `{json.dumps(ov or {})}` | {ok} |")
    lines += ["", "Expected direction (paper), to be reported as measured: " + "; ".join(TARGETS) + ".", "",
              ESTIMATE, "", OBSERVED_NOTE, "", VISION_ONLY_NOTE]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.ablation", description=__doc__.splitlines()[0])
    ap.add_argument("--recipe", type=Path, default=ROOT / "params" / "train_ablation_touch.yaml")
    ap.add_argument("--run-dir", type=Path, default=ROOT / "runs" / "ablation")
    ap.add_argument("--variants", nargs="+", default=None, help="a subset of the recipe's variants (default: all)")
    ap.add_argument("--workers", type=int, default=2, help="recorder processes for the episodes")
    ap.add_argument("--doc", action="store_true", help="write the ablation section of docs/results.md")
    ap.add_argument("--from-report", action="store_true", help="only regenerate the doc from RUN_DIR's report")
    ap.add_argument("--plan", action="store_true", help="train nothing: print (with --doc: write) the plan section")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if a.plan:
        text = plan_text(a.recipe)
        if a.doc:
            write_section(DOCS / "results.md", "ablation", text)
        print(text)
        return 0
    if a.from_report:
        rep = json.loads((a.run_dir / "ablation_report.json").read_text())
    else:
        rep = run(a.recipe, a.run_dir, a.variants, a.workers)
    if a.doc or a.from_report:
        write_section(DOCS / "results.md", "ablation", section_text(rep).replace(str(ROOT) + "/", ""))
    json.dump({"variants": {k: {kk: v.get(kk) for kk in ("status", "reason", "windows", "contact_phase", "overall")}
                            for k, v in rep["variants"].items()}, "targets": rep["targets"]}, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
