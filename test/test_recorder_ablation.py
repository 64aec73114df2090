"""The touch ablation runner end to end on the micro config: 2 + 1 tiny handover_touch episodes, 2 steps a stage.

Checks the pipeline, not the figures: every variant (full, tactile_conditioning, vision_only) is trained and scored
on the held-out episodes with finite overall and contact-phase errors; vision_only trains without stage 1; the
runner's own window scoring reproduces dextacwam-eval's overall MSE; a variant the config refuses is reported with
the config's error, never silently dropped.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from benchmarks import ablation

pytestmark = pytest.mark.timeout(1800)  # ~2 CPU-minutes; the wall time depends on the load


def test_contact_onsets_and_phase():
    force = np.zeros((120, 60))
    force[30:60, 2] = -3.0  # left thumb fz: contact from 30
    force[63:70, 2] = -3.0  # back within FREE_FRAMES: no new onset
    force[90:, 32] = -1.0  # right thumb from 90
    force[50:, 38] = 0.4  # right index, below the 0.5 N threshold
    on = ablation.contact_onsets(force, 2, 5)
    assert on == {0: [30], 1: [90]}
    ph = ablation.contact_phase_anchors(list(range(0, 120, 9)), on, 54)
    assert ph["0"] == [36, 45, 54, 63, 72, 81] and ph["1"] == [90, 99, 108, 117]
    assert ph["any"] == sorted(set(ph["0"]) | set(ph["1"]))


def test_targets_say_why_they_are_not_measured():
    v = {"full": {"status": "trained", "contact_phase": {"any": {"mse": 0.2}}},
         "tactile_conditioning": {"status": "trained", "contact_phase": {"any": {"mse": 0.25}}},
         "vision_only": {"status": "not supported", "reason": "tactile_mode='none'"}}
    t = ablation.check_targets(v)
    assert t[ablation.TARGETS[0]] == "not measured: vision_only not supported (tactile_mode='none')"
    assert t[ablation.TARGETS[1]].startswith("met: 0.25 vs full 0.2")
    v["tactile_conditioning"]["contact_phase"]["any"]["mse"] = 0.19
    assert ablation.check_targets(v)[ablation.TARGETS[1]].startswith("NOT met")


def test_ablation_runs_end_to_end_on_micro(tmp_path, monkeypatch):
    recipe = yaml.safe_load((ablation.ROOT / "params" / "train_ablation_touch.yaml").read_text())
    recipe.update(model="micro", threads=2)
    recipe["episodes"].update(count=2, duration_s=3.0, camera_hw=[48, 64])  # small cameras, train and held-out
    recipe["dataset"].update(val_fraction=0.5, anchor_stride=54)
    for k in ("stage0", "stage1", "stage2", "stage3"):
        recipe[k].update(steps=2, batch_size=2)
    recipe["ablation"]["eval"].update(count=1, duration_s=3.0, stride=30, num_steps=2)
    run_dir = tmp_path / "run"
    path = tmp_path / "recipe.yaml"
    path.write_text(yaml.safe_dump(recipe))
    assert ablation.main(["--recipe", str(path), "--run-dir", str(run_dir)]) == 0
    rep = json.loads((run_dir / "ablation_report.json").read_text())
    assert list(rep["variants"]) == ["full", "tactile_conditioning", "vision_only"]
    for name in ("full", "tactile_conditioning", "vision_only"):
        e = rep["variants"][name]
        assert e["status"] == "trained" and e["windows"] > 0
        assert math.isfinite(e["overall"]["mse"])
        cp = e["contact_phase"]["any"]
        assert cp["windows"] > 0 and math.isfinite(cp["mse"]) and math.isfinite(cp["hand_mae_rad"])
        cfg = yaml.safe_load((run_dir / name / "model.yaml").read_text())
        assert cfg["name"] == f"micro_{name}"
    assert yaml.safe_load((run_dir / "tactile_conditioning" / "model.yaml").read_text())["dit"]["tactile_future_input"] == "observed"
    assert yaml.safe_load((run_dir / "vision_only" / "model.yaml").read_text())["tactile_mode"] == "none"
    for name in ("tactile_conditioning", "vision_only"):
        assert (run_dir / name / "dataset").resolve() == (run_dir / "full" / "dataset").resolve()
    steps = json.loads((run_dir / "vision_only" / "recipe_report.json").read_text())["steps"]
    assert steps["stage1"]["skipped"] and "tactile_mode 'none'" in steps["stage1"]["reason"]
    assert "wall_s" in steps["stage2"] and "wall_s" in steps["stage3"]
    # the runner's window scoring is dextacwam-eval's: on every evaluated window it gives eval's overall MSE
    e = rep["variants"]["full"]
    ev = json.loads((run_dir / "eval" / "full" / "report.json").read_text())
    anchors = {ep: w["evaluated"] for ep, w in ev["meta"]["windows"].items()}
    mine = ablation.score_windows(e["checkpoint"], run_dir / "eval" / "dataset", anchors, 2, 0.0)
    assert mine["overall"]["mse"] == pytest.approx(ev["actions"]["model"]["overall"]["mse"], rel=1e-9)
    text = ablation.section_text(rep)
    assert "| vision_only |" in text and "not supported" not in text and ablation.TARGETS[0] in text
    assert ablation.VISION_ONLY_NOTE in text
    assert not rep["targets"][ablation.TARGETS[0]].startswith("not measured: vision_only")
    # a rerun (after an interruption) trains and evaluates nothing again: the stages resume at their last step
    # and each variant's evaluation is read back for the unchanged checkpoint
    calls = []
    monkeypatch.setattr(ablation, "evaluate_variant", lambda *a, **k: calls.append(a[0]) or {})
    assert ablation.main(["--recipe", str(path), "--run-dir", str(run_dir)]) == 0
    again = json.loads((run_dir / "ablation_report.json").read_text())
    assert calls == []
    assert {n: v["contact_phase"] for n, v in again["variants"].items()} == \
        {n: v["contact_phase"] for n, v in rep["variants"].items()}
    ev2 = {**again["eval"], "stride": again["eval"]["stride"] + 1}  # other settings: evaluated again
    ablation.cached_evaluation("full", Path(e["checkpoint"]), run_dir / "eval" / "dataset", run_dir / "full" / "dataset",
                               ev2, run_dir)
    assert calls == ["full"]


def test_plan_says_which_variants_the_model_config_accepts(tmp_path):
    recipe = yaml.safe_load((ablation.ROOT / "params" / "train_ablation_touch.yaml").read_text())
    recipe["ablation"]["variants"]["touch_only"] = {"tactile_mode": "touch"}
    path = tmp_path / "recipe.yaml"
    path.write_text(yaml.safe_dump(recipe, sort_keys=False))
    rows = {line.split(" | ")[0].strip("| "): line for line in ablation.plan_text(path).splitlines()
            if line.startswith("| ") and "`" in line}
    for name in ("full", "tactile_conditioning", "vision_only"):
        assert rows[name].endswith("| yes |"), rows[name]
    assert "| no: tactile_mode='touch'; expected one of ['compressed', 'uncompressed', 'none']" in rows["touch_only"]
