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
