"""The monitor's run report and the executor node's bookkeeping (ROS-free): per-tick checks by stamp,
and every store bounded however long a looping replay runs."""

from __future__ import annotations

import numpy as np

from dextacwam_ros.core import se3
from dextacwam_ros.core.chunk_intake import ERROR, OK, WARN, ChunkPairer, FirstCommandLatency, HoldHealth
from dextacwam_ros.core.executor import ExecStatus
from dextacwam_ros.core.run_report import RunReport
from dextacwam_ros.layout import load_layout

LAY = load_layout()
P = LAY.period_ns


def _pose(x: float) -> np.ndarray:
    return se3.make_pose(np.eye(3), np.array([x, 0.0, 0.0]))


def test_a_change_over_missed_commands_is_judged_per_tick_of_the_executor():
    r = RunReport(P)
    r.target("/left", 0, _pose(0.0))
    r.target("/left", 4 * P, _pose(0.04))  # 4 ticks apart (3 not received here): 1 cm per tick
    assert abs(r.max_step["trans_m"] - 0.01) < 1e-12
    r.hand_command(0, np.zeros(3))
    r.hand_command(2 * P, np.full(3, 0.2))
    assert abs(r.max_step["hand_rad"] - 0.1) < 1e-12
    assert not r.hand_command(3 * P, np.array([0.0, np.nan, 0.0])) and r.bad_commands == 1
    rep = r.report()["run"]
    assert rep["commands"] == 2 and rep["command_span_s"] == round(2 * P / 1e9, 3) and rep["non_finite_commands"] == 1


def test_commands_not_received_are_the_stamp_gaps_the_executor_did_not_make():
    r = RunReport(P)
    for k in (0, 1, 2, 5, 6, 9):  # ticks 3, 4, 7, 8 brought no command here
        r.hand_command(k * P, np.zeros(3))
    run = r.report()["run"]
    assert run["command_gap_ticks"] == 4 and run["commands_not_received"] is None  # the executor has not reported
    r.latency_values("executor_node", {"executor.ticks": "12", "command_gap_ticks": "1"})  # it skipped one of them
    assert r.report()["run"]["commands_not_received"] == 3
    r.latency_values("executor_node", {"executor.ticks": "12"})  # no gap of its own: every gap is a loss here
    assert r.report()["run"]["commands_not_received"] == 4
    r.hand_command(2 * P, np.zeros(3))  # a clock that went back (a looped bag on simulated time): no gap
    r.hand_command(3 * P, np.zeros(3))
    assert r.report()["run"]["command_gap_ticks"] == 4


def test_ee_targets_are_counted_per_topic_with_their_own_losses():
    r = RunReport(P)
    for k in range(10):
        r.hand_command(k * P, np.zeros(3))
        if k not in (4, 5):  # two left targets not received, the hand commands of those ticks were
            r.target("/left", k * P, np.eye(4))
        r.target("/right", k * P, np.eye(4))
    r.latency_values("executor_node", {"executor.ticks": "10", "command_gap_ticks": "0"})
    run = r.report()["run"]
    assert run["ee_targets"] == {"/left": 8, "/right": 10} and run["commands"] == 10
    assert run["ee_targets_not_received"] == {"/left": 2, "/right": 0} and run["commands_not_received"] == 0


def test_the_run_report_stays_bounded_over_a_long_run():
    r = RunReport(P, window=100, max_changes=5)
    sizes = []
    for k in range(6_000):  # over 3 minutes of 30 Hz commands, chunks and diagnostics
        r.hand_command(k * P, np.zeros(3))
        r.target("/left", k * P, _pose(0.0))
        if k % 10 == 0:
            r.chunk(k * P)
            r.status("dextacwam/executor_node/executor", "OK" if k % 20 else "WARN", f"playing chunk {k}", k / 30)
            r.latency_values("executor_node", {"a": "1", "b": "2"})
        sizes.append(r.stored_items())
    assert max(sizes) <= 100 + 100 + 5 + 2 and sizes[-1] == max(sizes)
    assert r.report()["run"]["commands"] == 6_000 and r.report()["run"]["chunks_received"] == 600
    assert len(r.report()["health"]["dextacwam/executor_node/executor"]["changes"]) == 5


def test_chunk_parts_pair_by_stamp_and_a_missing_partner_is_forgotten_and_counted():
    p = ChunkPairer(max_pending=2)
    assert p.offer("arms", 10, "a10") is None
    assert p.offer("hands", 10, "h10") == {"arms": "a10", "hands": "h10"} and len(p) == 0
    for t in (20, 30, 40, 50):  # arms whose hands never come
        p.offer("arms", t, "a")
    assert len(p) == 2 and p.unpaired == 2
    assert p.offer("hands", 50, "h50") == {"arms": "a", "hands": "h50"}


def test_first_command_latency_once_per_chunk_and_superseded_chunks_are_forgotten():
    f = FirstCommandLatency(max_kept=3)
    f.accepted(1, received_ns=100_000_000, t0_ns=0)
    assert f.played(1, 120_000_000) == (20.0, 120.0)
    assert f.played(1, 150_000_000) is None  # only the first tick of a chunk
    for cid in range(2, 50):  # a long run: chunks accepted, most superseded before they play
        f.accepted(cid, cid, cid)
        if cid % 5 == 0:
            assert f.played(cid, cid + 1) is not None
        assert len(f) <= 3
    assert f.never_played > 0


def test_holding_after_playing_turns_error_after_error_after_s():
    h = HoldHealth(error_after_s=0.2)
    assert h.status(ExecStatus.PLAYING, 3, 0)[0] == OK
    assert h.status(ExecStatus.HOLDING_EXHAUSTED, None, P)[0] == WARN
    assert h.status(ExecStatus.HOLDING_EXHAUSTED, None, P + 200_000_000)[0] == ERROR
    assert h.status(ExecStatus.PLAYING, 4, 2 * 10**9)[0] == OK
    assert h.status(ExecStatus.HOLDING_EXHAUSTED, None, 2 * 10**9 + P)[0] == WARN  # the hold timer restarted


def test_advice_names_a_run_whose_every_chunk_was_refused_as_too_old() -> None:
    from dextacwam_ros.core.run_report import advice

    report = {"summary": {"chunks_published": 4.0, "chunks_rejected": 4.0, "obs_to_chunk_ms.p50": 1731.8},
              "run": {"commands": 0}, "nodes": {"executor_node": {"rejected.TOO_OLD": "4.000"}}}
    (line,) = advice(report)
    assert "refused every chunk (4 of 4)" in line and "4 of them as older than max_chunk_age_s" in line
    assert "1731.8 ms" in line and "--sim-time --rate 0.5" in line
    assert advice({**report, "run": {"commands": 12}}) == []  # commands went out: nothing to say
    assert advice({**report, "summary": {**report["summary"], "chunks_rejected": 1.0}}) == []
    assert advice({"summary": {}, "run": {}}) == []  # a run that published no chunk says so elsewhere
