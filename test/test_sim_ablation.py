"""benchmarks.sim_ablation's verdict on the closed-loop target (visuo-tactile success >= 2 x vision-only): met,
NOT met, or why it is not measured, from the variants' dextacwam-sim-eval summaries."""

from __future__ import annotations

from benchmarks.sim_ablation import check_async, check_target
from dextacwam_ros.sim import eval_report as R


def _summary(k: int, n: int) -> dict:
    return {"successes": k, "episodes": n, "success_rate": k / n, "success_ci95": list(R.wilson(k, n))}


def test_the_target_needs_twice_the_vision_only_success_rate() -> None:
    assert check_target({"full": {"summary": _summary(12, 20)}, "vision_only": {"summary": _summary(6, 20)}}).startswith("met")
    assert check_target({"full": {"summary": _summary(11, 20)}, "vision_only": {"summary": _summary(6, 20)}}).startswith("NOT met")
    # vision-only never succeeding: met only if the full model succeeds at all
    assert check_target({"full": {"summary": _summary(1, 20)}, "vision_only": {"summary": _summary(0, 20)}}).startswith("met")
    assert check_target({"full": {"summary": _summary(0, 20)}, "vision_only": {"summary": _summary(0, 20)}}).startswith("NOT met")


def test_a_variant_without_a_closed_loop_run_is_not_measured() -> None:
    verdict = check_target({"full": {"summary": _summary(5, 20)}, "vision_only": {"status": "not supported"}})
    assert verdict.startswith("not measured") and "vision_only not supported" in verdict
    assert "full not in this run" in check_target({"vision_only": {"summary": _summary(5, 20)}})


def test_the_asynchronous_stack_must_succeed_at_least_as_often_as_the_synchronous_client() -> None:
    def sync(k: int, n: int) -> dict:
        return {"full_synchronous": {"variant": "full", "flags": ["--synchronous"], "summary": _summary(k, n)}}

    variants = {"full": {"summary": _summary(7, 20)}}
    assert check_async(variants, sync(7, 20)).startswith("full met")
    assert check_async(variants, sync(8, 20)).startswith("full NOT met")
    # no success either way is not a success of the asynchronous stack
    assert "trivially" in check_async({"full": {"summary": _summary(0, 20)}}, sync(0, 20))
    # only a --synchronous stack variant is the synchronous client
    rtc = {"full_rtc": {"variant": "full", "flags": ["--switch-policy", "rtc"], "summary": _summary(9, 20)}}
    assert check_async(variants, rtc).startswith("not measured")
    assert check_async({}, sync(1, 20)) == "full not measured"


def test_each_real_time_factor_is_a_condition_with_its_own_cache_key_and_directory() -> None:
    import pytest

    from benchmarks.sim_ablation import at_factor, loop_dir, real_time_factors, sv_factors

    cl = {"task": "push_hidden", "episodes": 20, "seed": 30000, "max_s": 12.0, "real_time_factor": [1.0, 0.3]}
    assert real_time_factors(cl) == [1.0, 0.3]
    assert real_time_factors({"real_time_factor": 0.5}) == [0.5] and real_time_factors({}) == [1.0]
    # real time keeps the key and directory of a recipe that never named a factor, so its runs are reused
    assert at_factor(cl, 1.0) == {"task": "push_hidden", "episodes": 20, "seed": 30000, "max_s": 12.0}
    assert at_factor(cl, 0.3)["real_time_factor"] == 0.3
    assert (loop_dir("full", 1.0), loop_dir("full", 0.3)) == ("full", "full@rtf0.3")
    # a stack variant runs under every condition unless it names its own, which must be one of them
    assert sv_factors({"variant": "full"}, cl) == [1.0, 0.3]
    assert sv_factors({"variant": "full", "real_time_factor": 1.0}, cl) == [1.0]
    with pytest.raises(SystemExit, match=r"real_time_factor \[0.5\] is not a closed_loop factor"):
        sv_factors({"variant": "full", "real_time_factor": 0.5}, cl)
    for bad in (0.0, 1.5, []):
        with pytest.raises(SystemExit, match="real_time_factor must be"):
            real_time_factors({"real_time_factor": bad})


def episodes_summary(n: int, successes: int = 1) -> dict:
    """A closed-loop entry of n episodes from seed 30000, the first `successes` a success at frame 60, the others
    timeouts."""
    eps = [R.episode_from_counters(i, 30000 + i, {"sim_node": {"frames": 90, "first_command_frame": 3,
                                                               "task_success_frame": 60 if i < successes else -1}},
                                   30.0, "timeout", 20.0) for i in range(n)]
    return {"summary": R.summarise(eps)}


def test_the_doc_has_one_table_per_condition_and_reads_a_report_of_one_factor() -> None:
    from benchmarks.sim_ablation import section_text

    s = episodes_summary(3)
    head = {"recipe": "r.yaml", "model": "tiny_head", "task": "push_hidden", "train_seeds": "1..2", "machine": "x86_64",
            "wall_s": 60.0, "closed_loop": {"task": "push_hidden", "episodes": 20, "seed": 30000, "max_s": 12.0}}
    old = {**head, "expert": s, "variants": {"full": {"overrides": {}, "status": "trained", **s}}, "target": "T1"}
    text = section_text(old)
    assert text.count("### ") == 1 and "### Real time" in text and "T1" in text
    new = {**head, "variants": {}, "conditions": [
        {"real_time_factor": 1.0, "expert": s, "variants": {}, "stack_variants": {}, "target": "T1", "target_async": "A1"},
        {"real_time_factor": 0.3, "expert": s, "variants": {}, "stack_variants": {}, "target": "T2", "target_async": "A2"}]}
    text = section_text(new)
    assert text.count("### ") == 2 and "real_time_factor:=0.3" in text
    assert text.index("T1") < text.index("A1") < text.index("T2") < text.index("A2")


def test_switch_series_are_read_from_the_executor_and_pooled_exactly() -> None:
    def ep(i: int, count: int, mean: float, mx: float) -> R.Episode:
        ex = {f"switch.jump_pos_m.{k}": f"{v:.3f}" for k, v in (("count", count), ("mean", mean), ("max", mx))}
        return R.episode_from_counters(i, i, {"executor_node": ex, "sim_node": {"frames": 30}}, 30.0, "timeout", 1.0)

    a, b = ep(0, 2, 0.010, 0.015), ep(1, 6, 0.002, 0.004)
    assert a.switch == {"jump_pos_m": {"count": 2, "mean": 0.01, "max": 0.015}}
    pooled = R.summarise([a, b])["switch"]
    assert pooled == {"jump_pos_m": {"count": 8, "mean": 0.004, "max": 0.015}}  # (2 x 0.010 + 6 x 0.002) / 8
    # an executor that reported no switch (or a report from before the series): no entry, "n/a" in the table
    none = R.episode_from_counters(2, 2, {"executor_node": {}}, 30.0, "timeout", 1.0)
    assert none.switch == {} and R.summarise([none])["switch"] == {}
    assert R.table_row("x", R.summarise([none])).endswith("| n/a | n/a |")
    assert "| 4 (15) | n/a |" in R.table_row("x", R.summarise([a, b]))


def test_a_lockstep_latency_is_a_condition_of_its_own_and_leaves_the_timed_keys_alone() -> None:
    import pytest

    from benchmarks.sim_ablation import at_factor, at_lockstep, lockstep_latencies, loop_dir, run_conditions, sv_lockstep

    cl = {"task": "push_hidden", "episodes": 20, "seed": 30000, "max_s": 12.0, "real_time_factor": [1.0, 0.3],
          "lockstep_s": 0.3}
    assert lockstep_latencies(cl) == [0.3] and lockstep_latencies({}) == []
    # the timed conditions keep the keys they had before the recipe named a latency, so their runs are reused
    assert at_factor(cl, 1.0) == {"task": "push_hidden", "episodes": 20, "seed": 30000, "max_s": 12.0}
    assert at_lockstep(cl, 0.3) == {**at_factor(cl, 1.0), "lockstep_s": 0.3}
    assert loop_dir("full", 0.0, 0.3) == "full@lockstep0.3" and loop_dir("full", 1.0) == "full"
    assert run_conditions(cl) == [("rtf", 1.0), ("rtf", 0.3), ("lockstep", 0.3)]
    assert run_conditions(cl, "lockstep") == [("lockstep", 0.3)]
    assert run_conditions(cl, "timed") == [("rtf", 1.0), ("rtf", 0.3)]
    # a stack variant runs in lock-step only where it names the latency, which must be the recipe's
    assert sv_lockstep({"variant": "v"}, cl) == [] and sv_lockstep({"variant": "v", "lockstep_s": 0.3}, cl) == [0.3]
    with pytest.raises(SystemExit, match=r"lockstep_s \[0.2\] is not a closed_loop latency"):
        sv_lockstep({"variant": "v", "lockstep_s": 0.2}, cl)
    for bad in (0.0, 2.0, [-1.0]):
        with pytest.raises(SystemExit, match="lockstep_s must be"):
            lockstep_latencies({"lockstep_s": bad})


def test_a_lockstep_run_keeps_the_earlier_timed_conditions_and_each_kind_has_its_section() -> None:
    from benchmarks.sim_ablation import merged_conditions, section_text

    s = episodes_summary(2)
    head = {"recipe": "r.yaml", "model": "tiny_head", "task": "push_hidden", "train_seeds": "1..2", "machine": "x86_64",
            "closed_loop": {"task": "push_hidden", "episodes": 2, "seed": 30000, "max_s": 12.0}}
    timed = [{"real_time_factor": f, "expert": s, "variants": {}, "stack_variants": {}, "target": f"T{f:g}"}
             for f in (1.0, 0.3)]
    lock = {"lockstep_s": 0.3, "expert": {"status": "not run", "reason": "no frames"}, "variants": {},
            "stack_variants": {}, "target": "L", "target_async": "LA"}
    old = {**head, "conditions": timed + [{**lock, "target": "stale"}]}
    new = {**head, "conditions": [lock]}
    conds = merged_conditions(old, new)
    assert [c["target"] for c in conds[:2]] == ["T1", "T0.3"]  # the timed conditions kept as they were
    assert conds[2]["target"].startswith("not measured")  # judged again over the (empty) merged rows
    assert merged_conditions({**old, "train_seeds": "5..6"}, new) == [lock]  # another training: nothing kept
    # a later run of one variant in the same condition keeps the other variant's rows and judges the targets again
    vo = {"overrides": {"tactile_mode": "none"}, "status": "trained", **episodes_summary(2, successes=1)}
    full = {"overrides": {}, "status": "trained", **episodes_summary(2, successes=2)}
    sync = {"variant": "vision_only", "flags": ["--synchronous"], **episodes_summary(2, successes=2)}
    first = {**head, "conditions": [{**lock, "variants": {"vision_only": vo}, "stack_variants": {"vo_sync": sync}}]}
    second = {**head, "conditions": [{**lock, "variants": {"full": full}}]}
    (both,) = merged_conditions(first, second)
    assert list(both["variants"]) == ["vision_only", "full"] and list(both["stack_variants"]) == ["vo_sync"]
    assert both["target"].startswith("met: full 2/2 against vision_only 1/2")
    assert both["target_async"].startswith("vision_only NOT met")
    rep = {**head, "conditions": conds}
    lock_text, timed_text = section_text(rep, "lockstep"), section_text(rep, "rtf")
    assert lock_text.count("### ") == 1 and "`--lockstep 0.3`" in lock_text and "300 ms" in lock_text
    assert "| expert (scripted, no model) | not run: no frames |" in lock_text
    assert "asynchronous success >= synchronous): not measured: no variant run synchronously" in lock_text
    assert timed_text.count("### ") == 2 and "T0.3" in timed_text and "lock-step" not in timed_text.lower()


def test_rows_judged_by_another_success_rule_are_not_merged_and_each_table_names_its_rule() -> None:
    from benchmarks.sim_ablation import merged_conditions, section_text, settle_s
    from dextacwam_ros.sim.config import SimParams

    assert settle_s({}) == SimParams().task_settle_s > 0 and settle_s({"settle_s": 0}) == 0.0
    head = {"recipe": "r.yaml", "model": "tiny_head", "task": "push_hidden", "train_seeds": "1..2", "machine": "x86_64",
            "closed_loop": {"task": "push_hidden", "episodes": 2, "seed": 30000, "max_s": 12.0}}
    vo = {"overrides": {"tactile_mode": "none"}, "status": "trained", **episodes_summary(2, successes=2)}
    full = {"overrides": {}, "status": "trained", **episodes_summary(2, successes=1)}
    lock = {"lockstep_s": 0.3, "expert": {"status": "not run", "reason": "no frames"}, "stack_variants": {}}
    # an earlier report without the rule (first frame at the goal) and a timed condition it alone has
    timed = {"real_time_factor": 1.0, "expert": episodes_summary(2), "variants": {"vision_only": vo}, "stack_variants": {},
             "target": "T1"}
    old = {**head, "conditions": [timed, {**lock, "variants": {"vision_only": vo}, "target": "old"}]}
    new = {**head, "conditions": [{**lock, "variants": {"full": full}, "settle_s": 0.5, "target": "new"}]}
    conds = merged_conditions(old, new)
    (lock_now,) = [c for c in conds if "lockstep_s" in c]
    assert list(lock_now["variants"]) == ["full"]  # the first-frame vision_only rows are not this rule's
    assert [c.get("target") for c in conds if "real_time_factor" in c] == ["T1"]  # kept, under its own rule
    rep = {**head, "conditions": conds}
    assert "held 0.5 s at rest" in section_text(rep, "lockstep")
    assert "a push that passes through the 2 cm goal window counts" in section_text(rep, "rtf")


def test_a_report_of_another_training_is_not_merged_and_the_section_names_the_training() -> None:
    from benchmarks.sim_ablation import merged_conditions, section_text, training_summary

    recipe = {"dataset": {"action_norm": "per_step", "anchor_stride": 3}, "stage3": {"steps": 1200, "target_clip": 1.5}}
    assert training_summary(recipe) == ("action stats per_step, a training window every 3 frames, 1200 stage-3 steps, "
                                        "stage-3 targets clipped to +-1.5")
    assert training_summary({"stage3": {"steps": 800}}) == ("action stats per_dim, a training window every 6 frames, "
                                                           "800 stage-3 steps, stage-3 targets not clipped")
    head = {"recipe": "r.yaml", "model": "tiny_head", "task": "push_hidden", "train_seeds": "1..2", "machine": "x86_64",
            "closed_loop": {"task": "push_hidden", "episodes": 2, "seed": 30000, "max_s": 12.0}}
    lock = {"lockstep_s": 0.3, "expert": {"status": "not run", "reason": "no frames"}, "stack_variants": {},
            "settle_s": 0.5}
    vo = {"overrides": {"tactile_mode": "none"}, "status": "trained", **episodes_summary(2, successes=2)}
    full = {"overrides": {}, "status": "trained", **episodes_summary(2, successes=1)}
    old = {**head, "conditions": [{**lock, "variants": {"vision_only": vo}, "target": "old"}]}  # the file, trained before
    new = {**head, "training": training_summary(recipe), "run_dir": "runs/x",
           "conditions": [{**lock, "variants": {"full": full}, "target": "new"}]}
    (cond,) = merged_conditions(old, new)
    assert list(cond["variants"]) == ["full"]  # vision_only's rows came from another training of that file
    text = section_text({**new, "conditions": [cond]}, "lockstep")
    assert "--run-dir runs/x --conditions lockstep" in text
    assert "the same recipe (action stats per_step, a training window every 3 frames, 1200" in text
