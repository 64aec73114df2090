"""Touch in the closed loop, one command: train every variant of a recipe on the sim expert's episodes, then run each
one closed loop against the MuJoCo robot on the same seeds, with the scripted expert as the reference.

    python -m benchmarks.sim_ablation --recipe params/train_sim_push_hidden.yaml --run-dir runs/sim_push_hidden [--doc]
    python -m benchmarks.sim_ablation --run-dir runs/sim_push_hidden --from-report     # only regenerate the doc
    python -m benchmarks.sim_ablation --recipe params/train_sim_push_hidden.yaml --conditions lockstep --doc

The recipe is a `dextacwam-train-recipe` file whose episodes come from the sim (`episodes.source: sim`), plus an
`ablation:` section: `variants` maps a variant name to its model-config overrides (as in benchmarks/ablation.py,
whose training step this reuses: every variant on the same episodes and dataset, with the recipe's budget and
seeds), `closed_loop` gives the evaluation (task, episodes, seed, max_s, and optionally real_time_factor, one factor
or a list of them: below 1 the whole stack runs on sim_node's simulated time, `--sim-time`, so that a model that is
slow on this CPU gets the latency of a faster machine; every factor is a condition of its own, with its own table
and verdicts, run into RUN/closed_loop/<name>@rtf<F>/, and 1 into RUN/closed_loop/<name>/; `lockstep_s`, one latency
or a list of them, adds a lock-step condition per latency, `dextacwam-sim-eval --lockstep L`, where the sim steps
only when the stack is done with each frame, so that the result is the same on any machine, run into
RUN/closed_loop/<name>@lockstep<L>/), and `stack_variants` runs a trained variant again with other
`dextacwam-sim-eval` flags (e.g. `--synchronous`, the authors' infer-then-play client, or `--switch-policy rtc`;
`real_time_factor` restricts one to some of the factors; it runs in a lock-step condition only where its own
`lockstep_s` names it). Each trained variant, each stack variant and the expert then run `dextacwam-sim-eval` (every
node of the stack, real DDS, sim_node judging the task) into RUN/closed_loop/<name>/. A variant's closed-loop report
is reused while its checkpoint's content and the settings are unchanged
(RUN/closed_loop/<variant>/ablation_key.json), so a rerun after an interruption redoes only what did not finish.
Writes RUN/sim_ablation_report.json and, with --doc, the `sim-ablation` section of docs/results.md (the timed
conditions) and the `sim-ablation-lockstep` section (the lock-step ones), each for the conditions of the run
(`--conditions`).
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from benchmarks.ablation import checkpoint_digest, same_key, train_variants
from benchmarks.report import DOCS, write_section
from dextacwam_ros.sim import eval_report as R

ROOT = Path(__file__).resolve().parents[1]
TARGET = ("full", "vision_only", 2.0)  # the target: visuo-tactile success >= 2 x vision-only
log = logging.getLogger("benchmarks.sim_ablation")


def real_time_factors(cl: dict[str, Any]) -> list[float]:
    """The recipe's `closed_loop.real_time_factor`: one factor or a list of them (default 1, real time)."""
    f = cl.get("real_time_factor", 1.0)
    out = [float(x) for x in (f if isinstance(f, list) else [f])]
    if not out or any(not 0.0 < x <= 1.0 for x in out):
        raise SystemExit(f"closed_loop.real_time_factor must be a factor in (0, 1] or a list of them, got {f!r}")
    return out


def lockstep_latencies(cl: dict[str, Any]) -> list[float]:
    """The recipe's `closed_loop.lockstep_s` (or a stack variant's): one latency in seconds or a list (default none)."""
    v = cl.get("lockstep_s", [])
    out = [float(x) for x in (v if isinstance(v, list) else [v])]
    if any(not 0.0 < x < 1.8 for x in out):  # below the chunk's 54 steps at 30 Hz
        raise SystemExit(f"lockstep_s must be a latency in (0, 1.8) s or a list of them, got {v!r}")
    return out


def _settings(cl: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in cl.items() if k not in ("real_time_factor", "lockstep_s")}


def at_factor(cl: dict[str, Any], factor: float) -> dict[str, Any]:
    """The closed-loop settings of one timed condition, as its cache key holds them (no factor key at real time)."""
    out = _settings(cl)
    if factor != 1.0:
        out["real_time_factor"] = factor
    return out


def at_lockstep(cl: dict[str, Any], latency_s: float) -> dict[str, Any]:
    """The closed-loop settings of one lock-step condition, as its cache key holds them."""
    return {**_settings(cl), "lockstep_s": latency_s}


def sv_factors(sv: dict[str, Any], cl: dict[str, Any]) -> list[float]:
    """The conditions a stack variant runs under: its own `real_time_factor` (one or a list), else all of them."""
    own = real_time_factors(sv) if "real_time_factor" in sv else real_time_factors(cl)
    extra = [f for f in own if f not in real_time_factors(cl)]
    if extra:
        raise SystemExit(f"stack variant {sv.get('variant')!r}: real_time_factor {extra} is not a closed_loop factor "
                         f"{real_time_factors(cl)}")
    return own


def sv_lockstep(sv: dict[str, Any], cl: dict[str, Any]) -> list[float]:
    """The lock-step conditions a stack variant runs under: those its own `lockstep_s` names (default none)."""
    own = lockstep_latencies(sv)
    extra = [x for x in own if x not in lockstep_latencies(cl)]
    if extra:
        raise SystemExit(f"stack variant {sv.get('variant')!r}: lockstep_s {extra} is not a closed_loop latency "
                         f"{lockstep_latencies(cl)}")
    return own


def settle_s(cl: dict[str, Any]) -> float:
    """The success rule of a condition: sim_node's task_settle_s, the recipe's closed_loop `settle_s` or the node's
    default (the goal held this long with the cube at rest; 0: the first frame at the goal)."""
    from dextacwam_ros.sim.config import SimParams

    return float(cl.get("settle_s", SimParams().task_settle_s))


def loop_dir(name: str, factor: float, lockstep_s: float = 0.0) -> str:
    if lockstep_s:
        return f"{name}@lockstep{lockstep_s:g}"
    return name if factor == 1.0 else f"{name}@rtf{factor:g}"


def run_conditions(cl: dict[str, Any], which: str = "all") -> list[tuple[str, float]]:
    """The conditions to run: ("rtf", factor) for each real-time factor, then ("lockstep", latency) for each lock-step
    latency; `which` "timed" or "lockstep" keeps one kind."""
    out = [("rtf", f) for f in real_time_factors(cl)] if which in ("all", "timed") else []
    return out + ([("lockstep", x) for x in lockstep_latencies(cl)] if which in ("all", "lockstep") else [])


def closed_loop(name: str, checkpoint: Path | None, cl: dict[str, Any], run_dir: Path,
                flags: list[str] | None = None) -> dict[str, Any]:
    """dextacwam-sim-eval of one checkpoint (None: the scripted expert) under one condition (`cl`: at_factor), reused
    when already run alike; `flags`: further sim-eval arguments (a stack variant, e.g. ["--synchronous"])."""
    from dextacwam_ros.sim.evaluate import main as sim_eval

    factor, lockstep_s = float(cl.get("real_time_factor", 1.0)), float(cl.get("lockstep_s", 0.0))
    out = run_dir / "closed_loop" / loop_dir(name, factor, lockstep_s)
    key = {"checkpoint_sha256": checkpoint_digest(checkpoint) if checkpoint else "expert", "closed_loop": cl,
           "settle_s": settle_s(cl)}
    if flags:
        key["flags"] = list(flags)
    key_path, report_path = out / "ablation_key.json", out / "report.json"
    if key_path.is_file() and report_path.is_file() and same_key(json.loads(key_path.read_text()), key):
        log.info("%s: closed-loop report reused from %s", name, report_path)
    else:
        args = ["--task", str(cl["task"]), "--episodes", str(cl["episodes"]), "--seed", str(cl["seed"]),
                "--max-s", str(cl.get("max_s", 10.0)), "--out", str(out), "-p", f"sim_node:task_settle_s:={settle_s(cl):g}"]
        args += ["--checkpoint", str(checkpoint)] if checkpoint else ["--expert"]
        if factor != 1.0:  # a slower world on simulated time: a faster machine
            args += ["--sim-time", "-p", f"sim_node:real_time_factor:={factor:g}"]
        if lockstep_s:  # the world waits for the stack: every chunk plays lockstep_s after its observation
            args += ["--lockstep", f"{lockstep_s:g}"]
        args += [*cl.get("flags", []), *(flags or [])]  # the recipe's closed_loop flags (every run), then the variant's
        t0 = time.perf_counter()
        code = sim_eval(args)
        if code != 0 or not report_path.is_file():
            raise RuntimeError(f"dextacwam-sim-eval {' '.join(args)} exited {code}")
        log.info("%s: closed loop %.0f s", name, time.perf_counter() - t0)
        key_path.write_text(json.dumps(key, indent=1))
    rep = json.loads(report_path.read_text())
    return {"closed_loop_dir": str(out), "summary": rep["summary"], "wall_s": rep["meta"].get("wall_s")}


def check_target(variants: dict[str, Any]) -> str:
    full, vo, factor = TARGET
    missing = [n for n in (full, vo) if "summary" not in variants.get(n, {})]
    if missing:
        return "not measured: " + ", ".join(f"{n} {variants.get(n, {}).get('status', 'not in this run')}" for n in missing)
    a, b = (variants[n]["summary"] for n in (full, vo))
    ra, rb = a["success_rate"], b["success_rate"]
    met = ra >= factor * rb and a["successes"] > 0
    ratio = f"{ra / rb:.2f} x" if rb else "vision_only 0 successes"
    return (f"{'met' if met else 'NOT met'}: {full} {a['successes']}/{a['episodes']} against {vo} "
            f"{b['successes']}/{b['episodes']} ({ratio}; {a['episodes']} episodes each, Wilson 95 % intervals "
            f"{a['success_ci95'][0]:.2f}-{a['success_ci95'][1]:.2f} and {b['success_ci95'][0]:.2f}-{b['success_ci95'][1]:.2f})")


def check_async(variants: dict[str, Any], stack_variants: dict[str, Any]) -> str:
    """The issue's second target: the asynchronous stack's success >= the synchronous infer-then-play client's, for
    every trained variant also run with `--synchronous` (a stack variant)."""
    sync = {name: e for name, e in stack_variants.items() if e.get("flags") == ["--synchronous"]}
    if not sync:
        return "not measured: no variant run synchronously"
    out = []
    for s in sync.values():
        a = variants.get(s["variant"], {}).get("summary")
        if a is None or "summary" not in s:
            out.append(f"{s['variant']} not measured")
            continue
        b = s["summary"]
        verdict = ("NOT met" if a["success_rate"] < b["success_rate"]
                   else "met" if a["successes"] else "met only trivially (no success either way)")
        out.append(f"{s['variant']} {verdict}: asynchronous {a['successes']}/{a['episodes']} against "
                   f"synchronous {b['successes']}/{b['episodes']}")
    return "; ".join(out)


def run(recipe_path: Path, run_dir: Path, variants: list[str] | None = None, stack_variants_on: bool = True,
        which: str = "all") -> dict[str, Any]:
    recipe = yaml.safe_load(Path(recipe_path).read_text())
    ab = recipe.get("ablation") or {}
    if recipe.get("episodes", {}).get("source") != "sim" or not isinstance(ab.get("variants"), dict) \
            or not isinstance(ab.get("closed_loop"), dict):
        raise SystemExit(f"{recipe_path}: needs episodes.source sim and an `ablation:` section with `variants` and "
                         "`closed_loop` mappings")
    names = variants or list(ab["variants"])
    stack_variants = (ab.get("stack_variants") or {}) if stack_variants_on else {}
    unknown = [n for n in names + [sv.get("variant") for sv in stack_variants.values()] if n not in ab["variants"]]
    if unknown:
        raise SystemExit(f"variants {unknown} are not in {recipe_path} (it has {list(ab['variants'])})")
    bad = [n for n, sv in stack_variants.items() if not isinstance(sv.get("flags"), list) or not sv["flags"]]
    if bad:
        raise SystemExit(f"{recipe_path}: stack_variants {bad} need `flags`, a non-empty list of sim-eval arguments")
    cl = {"max_s": 10.0, **ab["closed_loop"]}
    for sv in stack_variants.values():
        sv_factors(sv, cl), sv_lockstep(sv, cl)  # a bad factor or latency stops the run before any training
    if not run_conditions(cl, which):
        raise SystemExit(f"{recipe_path}: closed_loop has no {which} condition")
    run_dir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    e = recipe["episodes"]
    report: dict[str, Any] = {
        "recipe": str(recipe_path), "model": recipe["model"], "task": e["task"], "closed_loop": cl,
        "train_seeds": f"{e['seed0']}..{e['seed0'] + e['count'] - 1}", "machine": platform.machine(),
        "training": training_summary(recipe), "run_dir": str(run_dir),
    }
    trained, _ = train_variants(recipe, names, run_dir)
    report["variants"] = trained
    report["conditions"] = []
    for kind, value in run_conditions(cl, which):
        if kind == "rtf":
            factor, c = value, at_factor(cl, value)
            cond: dict[str, Any] = {"real_time_factor": value, "expert": closed_loop("expert", None, c, run_dir)}
        else:  # the scripted expert grants no frames: dextacwam-sim-eval --lockstep needs the inference node
            factor, c = 0.0, at_lockstep(cl, value)
            cond = {"lockstep_s": value, "expert": {"status": "not run", "reason": "no lock-step run of the scripted "
                                                    "expert (it grants no frames)"}}
        cond.update(variants={}, stack_variants={}, settle_s=settle_s(c))
        for name, entry in trained.items():
            cond["variants"][name] = dict(entry)
            if entry["status"] == "trained":
                cond["variants"][name].update(closed_loop(name, Path(entry["checkpoint"]), c, run_dir))
        # a trained checkpoint under another stack setting (the synchronous client, a switch policy): same seeds
        for name, sv in stack_variants.items():
            entry = trained.get(sv["variant"], {})
            runs_here = factor in sv_factors(sv, cl) if kind == "rtf" else value in sv_lockstep(sv, cl)
            if entry.get("status") == "trained" and runs_here:
                cond["stack_variants"][name] = {"variant": sv["variant"], "flags": list(sv["flags"]), **closed_loop(
                    name, Path(entry["checkpoint"]), c, run_dir, flags=sv["flags"])}
        cond["target"] = check_target(cond["variants"])
        cond["target_async"] = check_async(cond["variants"], cond["stack_variants"])
        report["conditions"].append(cond)
    report["wall_s"] = round(time.perf_counter() - t_all, 1)
    path = run_dir / "sim_ablation_report.json"
    report["conditions"] = merged_conditions(json.loads(path.read_text()) if path.is_file() else None, report)
    path.write_text(json.dumps(report, indent=2))
    return report


def condition_id(cond: dict[str, Any]) -> tuple[str, float]:
    return ("lockstep", float(cond["lockstep_s"])) if "lockstep_s" in cond else ("rtf", float(cond["real_time_factor"]))


def merged_conditions(old: dict[str, Any] | None, new: dict[str, Any]) -> list[dict[str, Any]]:
    """The new report's conditions, plus what an earlier report of the same recipe, training and model has that this run did not
    redo: its other conditions (e.g. the timed ones, after `--conditions lockstep`) and, within a condition both ran,
    its other variants and stack variants (e.g. vision_only's rows, after `--variants full`), the targets judged
    again over the merged rows. Timed conditions first."""
    conds = [dict(c) for c in new["conditions"]]
    if old is not None and all(old.get(k) == new.get(k) for k in ("recipe", "model", "task", "train_seeds", "training")):
        earlier = {condition_id(c): c for c in conditions(old)}
        for c in conds:
            prev = earlier.pop(condition_id(c), None)
            if prev is None or prev.get("settle_s", 0.0) != c.get("settle_s", 0.0):
                continue  # rows judged by another success rule are not this condition's
            c["variants"] = {**prev.get("variants", {}), **c["variants"]}
            c["stack_variants"] = {**prev.get("stack_variants", {}), **c.get("stack_variants", {})}
            c["target"] = check_target(c["variants"])
            c["target_async"] = check_async(c["variants"], c["stack_variants"])
        conds += list(earlier.values())
    return sorted(conds, key=lambda c: (condition_id(c)[0] == "lockstep", -condition_id(c)[1]))


def conditions(rep: dict[str, Any]) -> list[dict[str, Any]]:
    """The report's conditions (one per real-time factor); a report of one factor without them is one condition."""
    if "conditions" in rep:
        return rep["conditions"]
    return [{"real_time_factor": float(rep["closed_loop"].get("real_time_factor", 1.0)), "expert": rep["expert"],
             "variants": rep["variants"], "stack_variants": rep.get("stack_variants", {}), "target": rep["target"],
             **({"target_async": rep["target_async"]} if "target_async" in rep else {})}]


def of_kind(conds: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [c for c in conds if condition_id(c)[0] == kind]


def loop_wall_s(conds: list[dict[str, Any]]) -> float:
    """Wall seconds of every closed-loop run of the report (each run's own figure, reused runs included)."""
    runs = [c["expert"] for c in conds] + [e for c in conds for e in c["variants"].values()]
    runs += [e for c in conds for e in c.get("stack_variants", {}).values()]
    return float(sum(e.get("wall_s") or 0.0 for e in runs))


def condition_text(cond: dict[str, Any]) -> list[str]:
    kind, value = condition_id(cond)
    if kind == "lockstep":
        head = f"### Lock-step, every chunk {value * 1e3:.0f} ms after its observation (`--lockstep {value:g}`)"
    elif value == 1.0:
        head = "### Real time (real_time_factor 1)"
    else:
        head = f"### Simulated time at {value:g} x real time (`--sim-time -p sim_node:real_time_factor:={value:g}`)"
    ex = cond["expert"]
    rule = f"Success: the cube at the goal, on the table and upright, {R.success_rule(float(cond.get('settle_s', 0.0)))}."
    lines = [head, "", rule, "", R.TABLE_HEAD, R.table_row("expert (scripted, no model)", ex["summary"]) if "summary" in ex
             else f"| expert (scripted, no model) | {ex['status']}: {ex.get('reason', '')} | | | | | | | | | | |"]
    for name, e in cond["variants"].items():
        ov = json.dumps(e["overrides"]) if e["overrides"] else "none"
        if "summary" not in e:
            lines.append(f"| {name} (`{ov}`) | {e['status']}: {e.get('reason', '')} | | | | | | | | | | |")
        else:
            lines.append(R.table_row(f"{name} (`{ov}`)", e["summary"]))
    for name, e in cond.get("stack_variants", {}).items():
        lines.append(R.table_row(f"{name} ({e['variant']}, `{' '.join(e['flags'])}`)", e["summary"]))
    lines += ["", f"Target (visuo-tactile success >= 2 x vision-only): {cond['target']}."]
    if "target_async" in cond:
        lines += ["", f"Target (asynchronous success >= synchronous): {cond['target_async']}."]
    return lines + [""]


def training_summary(recipe: dict[str, Any]) -> str:
    """The recipe settings that tell its trainings apart, in words: action stats, training-window stride, stage-3
    steps and target clip."""
    s3 = recipe.get("stage3") or {}
    dp = recipe.get("dataset") or {}
    clip = s3.get("target_clip")
    return (f"action stats {dp.get('action_norm', 'per_dim')}, a training window every {dp.get('anchor_stride', 6)} "
            f"frames, {s3.get('steps')} stage-3 steps, stage-3 targets "
            f"{'clipped to +-' + format(clip, 'g') if clip else 'not clipped'}")


SECTIONS = {"rtf": "sim-ablation", "lockstep": "sim-ablation-lockstep"}  # docs/results.md section per kind


def section_text(rep: dict[str, Any], kind: str = "rtf") -> str:
    """The doc section of the report's conditions of one kind: "rtf" (real and simulated time) or "lockstep"."""
    cl = rep["closed_loop"]
    conds = of_kind(conditions(rep), kind)
    how = f" ({rep['training']})" if rep.get("training") else ""
    flags = "".join(" " + shlex.quote(str(x)) for x in cl.get("flags", []))  # the recipe's, for every run
    trained = (f"model `{rep['model']}`, trained on the sim expert's `{rep['task']}` episodes (seeds {rep['train_seeds']}, "
               f"`dextacwam-sim-record`'s format), the same recipe{how}, budget and seeds for every variant; then "
               f"`dextacwam-sim-eval --task {cl['task']} --episodes {cl['episodes']} --seed {cl['seed']} --max-s "
               f"{cl['max_s']:g}{flags}` for each (the same sim seeds for every variant, every node of the stack, real DDS)")
    wall = f"the closed-loop runs took {loop_wall_s(conds) / 60:.0f} min of wall time in all"
    rd = Path(rep["run_dir"]) if rep.get("run_dir") else None
    run_dir = f" --run-dir {rd.relative_to(ROOT) if rd.is_absolute() and rd.is_relative_to(ROOT) else rd}" if rd else ""
    if kind == "lockstep":
        lat = ", ".join(f"{c['lockstep_s'] * 1e3:.0f} ms" for c in conds)
        lines = [f"## Touch in the closed loop in lock-step ({rep['task']})", "",
                 (f"Generated by `python -m benchmarks.sim_ablation --recipe {rep['recipe']}{run_dir} --conditions "
                  f"lockstep --doc`: {trained} with `--lockstep`, at a latency of {lat}, {rep['machine']} CPU; {wall}. In "
                  "lock-step sim_node steps only when every node of the stack is done with the frame, and every "
                  "chunk's first command comes exactly the latency after its observation (docs/sim.md, \"Lock-step\"), "
                  "so neither the machine's speed nor its load is part of these results, unlike those of the section "
                  "above. The scripted expert has no lock-step run (it grants no frames); its rows are above.")]
    else:
        factors = ", ".join(f"{c['real_time_factor']:g}" for c in conds)
        lines = [f"## Touch in the closed loop ({rep['task']})", "",
                 (f"Generated by `python -m benchmarks.sim_ablation --recipe {rep['recipe']}{run_dir} --doc`: {trained} at "
                  f"real-time factor {factors}, {rep['machine']} CPU; {wall}.")]
    lines.append("")
    for cond in conds:
        lines += condition_text(cond)
    return "\n".join(lines).rstrip()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.sim_ablation", description=__doc__.splitlines()[0])
    ap.add_argument("--recipe", type=Path, default=ROOT / "params" / "train_sim_push_hidden.yaml")
    ap.add_argument("--run-dir", type=Path, default=ROOT / "runs" / "sim_push_hidden")
    ap.add_argument("--variants", nargs="+", default=None, help="a subset of the recipe's variants (default: all)")
    ap.add_argument("--no-stack-variants", action="store_true", help="skip the recipe's stack_variants (their runs "
                    "are kept and reused by a later run with them)")
    ap.add_argument("--conditions", choices=("all", "timed", "lockstep"), default="all",
                    help="run the recipe's timed conditions (real_time_factor), its lock-step ones (lockstep_s) or all; "
                    "the report keeps an earlier run's others")
    ap.add_argument("--doc", action="store_true", help="write the sim-ablation sections of docs/results.md (one for "
                    "the timed conditions, one for the lock-step ones)")
    ap.add_argument("--from-report", action="store_true", help="only regenerate the doc from RUN_DIR's report")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    rep = (json.loads((a.run_dir / "sim_ablation_report.json").read_text()) if a.from_report
           else run(a.recipe, a.run_dir, a.variants, stack_variants_on=not a.no_stack_variants, which=a.conditions))
    ran = {condition_id(c)[0] for c in conditions(rep)} if a.from_report else \
        {k for k, _ in run_conditions(rep["closed_loop"], a.conditions)}
    for kind in [k for k in SECTIONS if k in ran]:
        text = section_text(rep, kind).replace(str(ROOT) + "/", "")
        if a.doc or a.from_report:
            write_section(DOCS / "results.md", SECTIONS[kind], text)
        print(text + "\n")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
