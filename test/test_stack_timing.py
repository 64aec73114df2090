"""Timing benchmarks of the whole stack, with thresholds: the command rate, idle ticks, the chunk period,
the delay from a dead inference node to the executor's ERROR.

Marked `bench`: not part of the default suite (test/conftest.py skips them unless `-m bench` is given;
scripts/test.sh deselects them), because a rate or a delay depends on what else the machine runs. Each
prints its figures and keeps them in out/bench_timing/<name>.json. Run on a quiet machine:

    AMENT_PREFIX_PATH=$PWD/.venv .venv/bin/python -m pytest -m bench test/test_stack_timing.py -s
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from stack_harness import DEMO_BAG, Probe, model_ready, record_figures, replay_args, run_demo, start_stack
from test_stack_faults import _playing_since, kill_inference

from dextacwam_ros.layout import load_layout

pytestmark = [pytest.mark.bench, pytest.mark.timeout(900)]

LAY = load_layout()
CHUNK_S = LAY.chunk_len * LAY.period_s


def test_demo_run_commands_at_the_layout_rate_without_idle_ticks(tmp_path):
    rep, _, out, logs = run_demo(tmp_path)
    run, s = rep["run"], rep["summary"]
    expected = run["command_span_s"] * LAY.rate_hz
    fig = {"commands": run["commands"], "command_span_s": run["command_span_s"], "command_rate_hz": run["command_rate_hz"],
           "command_period_ms.p50": run["command_period_ms.p50"], "idle_ticks": s["idle_ticks"],
           "chunks_received": run["chunks_received"], "chunk_period_ms.max": run["chunk_period_ms.max"],
           "obs_to_chunk_ms.p95": s["obs_to_chunk_ms.p95"], "tick_jitter_ms.p99": s["tick_jitter_ms.p99"]}
    record_figures("demo_run", fig)
    assert run["command_span_s"] > 5.0, out
    assert abs(run["commands"] - 1 - expected) <= 0.02 * expected, fig
    assert run["command_period_ms.p50"] == pytest.approx(1000.0 * LAY.period_s, abs=1.0), fig
    assert run["chunks_received"] >= max(3, int(run["command_span_s"] / CHUNK_S)), fig
    assert run["chunk_period_ms.max"] < CHUNK_S * 1000.0, fig  # a new chunk lands before the current one runs out
    assert s["idle_ticks"] == 0, (fig, logs)


def test_dead_inference_node_is_an_error_within_a_chunk_and_commands_keep_the_rate(tmp_path):
    b = start_stack(tmp_path)
    probe = Probe()
    try:
        probe.wait_for(model_ready(probe), 300, "inference node ready")
        b.start("bag_replay", replay_args(DEMO_BAG, "loop:=true"))
        probe.wait_for(_playing_since(probe, 0), 120, "executor playing a chunk")
        time.sleep(2.0)
        k = kill_inference(b, probe)
        stamps = [s for s, _ in k.commands]
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
        fig = {"kill_to_error_s": round(k.t_err - k.t_kill, 3), "command_rate_across_fault_hz": round(rate, 2),
               "commands_after_kill": len(stamps)}
        record_figures("inference_kill", fig)
        assert k.t_err - k.t_kill <= CHUNK_S + 0.8, fig
        # the executor went on playing what was left of the newest chunk (it landed with steps to spare)
        playing = [T for s, T in k.poses if s < k.chunk_end_ns]
        assert any(not np.array_equal(a, b) for a, b in zip(playing, playing[1:], strict=False)), "commands froze at the kill"
        assert rate == pytest.approx(LAY.rate_hz, abs=2.0), fig
    finally:
        probe.close()  # before the stack leaves (stack_harness.teardown)
        b.stop(grace_s=5.0)
