"""The soak benchmark's ROS-free figures (benchmarks/bench_soak.py): growth, trend, counters, idle ticks, jitter windows."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks.bench_soak import bounded, counter_checks, idle_after, newest, proc_name, rss_growth, trend, window_p99s


def test_proc_name_from_the_module():
    assert proc_name(["/v/bin/python", "-m", "dextacwam_ros.nodes.executor_node", "--ros-args", "-r", "x"]) == "executor_node"
    assert proc_name(["/v/bin/python", "-m", "dextacwam_ros.bringup", "--bag", "b"]) == "bringup"
    assert proc_name(["/v/bin/python", "-m", "benchmarks.bench_soak", "--observe", "o.jsonl"]) == "observer"
    assert proc_name(["/usr/bin/ros2-daemon", "-m"]) == "ros2-daemon"  # -m without a module after it


def test_rss_growth_compares_the_windows_medians():
    t = np.arange(0, 601, 1.0)
    rss = np.where(t < 60, 500.0, 100.0) + np.where(t > 540, 6.0, 0.0)  # warm-up spike left out, +6 % at the end
    g = rss_growth(t, rss, warmup_s=60)
    assert g["window_s"] == 60 and g["warm_mib"] == 100.0 and g["end_mib"] == 106.0
    assert g["growth_pct"] == pytest.approx(6.0)
    assert rss_growth(t, np.full_like(t, 100.0), 60)["growth_pct"] == 0.0


def test_rss_growth_shrinks_the_window_on_a_short_run():
    t = np.arange(0, 91, 1.0)
    rss = 100.0 + np.where(t > 60, 10.0, 0.0)
    g = rss_growth(t, rss, warmup_s=30)  # 60 s after warm-up: two 30 s windows, not one 60 s window twice
    assert g["window_s"] == 30 and g["growth_pct"] == pytest.approx(10.0)


def test_trend_first_and_last_window():
    t = np.arange(0, 600, 0.5)
    v = 500 + t  # a latency that grows: a queue
    first, last, w = trend(t, v, warmup_s=60)
    assert w == 120 and first == pytest.approx(620, abs=1) and last == pytest.approx(1039.5, abs=1)
    assert not bounded(first, last) and bounded(first, first * 1.05) and bounded(1.0, 5.5)  # 5 ms floor
    assert all(math.isnan(x) for x in trend([], [], 60)[:2])


def _snap(t, idle, warm=0.0, count=None, p99=None):
    s = {"t": t, "executor.idle_ticks": float(idle), "executor.idle_ticks_warmup": float(warm)}
    if count is not None:
        s.update({"tick_jitter_ms.count": float(count), "tick_jitter_ms.p99": p99})
    return s


def test_idle_after_counts_only_after_the_warm_up():
    snaps = [_snap(10, 0, 5), _snap(59, 2, 7), _snap(61, 3, 7), _snap(300, 3, 7), _snap(599, 5, 7)]
    assert idle_after(snaps, 60) == 2
    assert idle_after(snaps[:3], 60) is None  # one snapshot after warm-up: nothing to difference
    final = {"executor.idle_ticks": "9", "executor.idle_ticks_warmup": "8"}  # the report's values are strings
    assert idle_after(snaps[:3], 60, final) == 7  # 9 + 8 at the end less 3 + 7 at t = 61


def test_window_p99s_takes_non_overlapping_windows_after_warm_up():
    snaps = [_snap(t, 0, count=30 * t, p99=float(t)) for t in np.arange(0, 100, 0.5)]  # 30 ticks/s, p99 = t
    p99s, covered = window_p99s(snaps, warmup_s=20, window=300)  # a 300-tick window every 10 s from t = 20
    assert p99s == [30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0] and covered == 1.0
    gappy = [s for s in snaps if not 40 <= s["t"] < 55]  # snapshots lost for 15 s: the window after 30 spans 25 s
    p99s, covered = window_p99s(gappy, warmup_s=20, window=300)
    assert p99s == [30.0, 55.0, 65.0, 75.0, 85.0, 95.0] and covered == pytest.approx(6 * 300 / (30 * (95 - 20)))


def _ticks(n: int, t0: int = 0) -> list[int]:
    return [t0 + k * 33_333_333 for k in range(n)]


TOPICS = {"hand": "/h", "chunk": "/c", "ee:left": "/l", "ee:right": "/r"}


def _run(commands: int, lost: int = 0, ee: dict | None = None, ee_lost: dict | None = None) -> dict:
    ee = ee or {"/l": commands, "/r": commands}
    return {"commands": commands, "chunks_received": 10, "recorded_messages": commands + sum(ee.values()) + 30,
            "commands_not_received": lost, "ee_targets": ee, "ee_targets_not_received": ee_lost or {"/l": lost, "/r": lost}}


def test_counter_checks_find_a_missing_command():
    ticks = _ticks(100)
    stamps = {"/h": ticks, "/l": ticks, "/r": ticks}
    counts = {"/h": 100, "/c": 10, "/l": 100, "/r": 100, "/lat": 20}
    win = {t: (100, 110) for t in stamps}
    ok = counter_checks(counts, stamps, _run(100), TOPICS, published=110, tol=30, windows=win)
    assert [r[3] for r in ok] == [True] * 8 + [None] * 3
    assert [r[1:3] for r in ok[8:10]] == [(100, 100), (100, 100)]  # every target at a hand command's stamp
    # one hand command lost from the bag (the monitor's count says 100); 41 more published than recorded, no gap seen
    bad = counter_checks({**counts, "/h": 99}, {**stamps, "/h": ticks[:50] + ticks[51:]}, _run(100), TOPICS,
                         published=140, tol=30, windows={t: (99 if t == "/h" else 100, 140) for t in stamps})
    assert [r[3] for r in bad[:8]] == [False, True, False, True, True, False, False, False]
    assert bad[8][1:3] == (99, 100)
    # a monitor that fell behind: 40 of each topic missing from the bag, all of them seen as gaps in the stamps
    behind = counter_checks(counts, stamps, _run(100, lost=40), TOPICS, published=140, tol=30,
                            windows={t: (100, 140) for t in stamps})
    assert [r[3] for r in behind[:8]] == [True] * 8


def test_counter_checks_count_each_target_topic_on_its_own():
    """The monitor loses messages of each topic on its own when it falls behind (their queues overflow at
    different moments): each EE topic is checked against its own count and its own losses, not the hand's."""
    ticks = _ticks(100)
    left = [t for k, t in enumerate(ticks) if not 20 <= k < 23]  # 3 left targets lost, the hand commands kept
    stamps = {"/h": ticks, "/l": left, "/r": ticks}
    counts = {"/h": 100, "/c": 10, "/l": 97, "/r": 100, "/lat": 20}
    run = _run(100, ee={"/l": 97, "/r": 100}, ee_lost={"/l": 3, "/r": 0})
    wins = {t: (len(v), 100) for t, v in stamps.items()}
    rows = counter_checks(counts, stamps, run, TOPICS, 100, 0, wins)
    assert [r[3] for r in rows[:8]] == [True] * 8
    assert rows[8][1:3] == (97, 100)  # the reference row shows the ticks that differ
    # the same bag without the monitor seeing the 3 lost: the left windowed check fails, and only that one
    rows = counter_checks(counts, stamps, {**run, "ee_targets_not_received": {"/l": 0, "/r": 0}}, TOPICS, 100, 0, wins)
    assert [r[3] for r in rows[5:8]] == [True, False, True]
    # a bag holding one target more than the monitor counted
    rows = counter_checks({**counts, "/r": 101}, stamps, run, TOPICS, 100, 0, wins)
    assert [r[3] for r in rows[3:5]] == [True, False]


def _ex(t_s: float, ticks: int, before: int = 10) -> dict:
    return {"kind": "executor_node", "wall_ns": int(t_s * 1e9), "executor.ticks": float(ticks),
            "executor.ticks_before_first_chunk": float(before)}


def test_counter_checks_compare_the_executor_within_the_bags_window():
    """The monitor stops 10 s before the executor: the executor's final count holds 300 commands the bag cannot
    have, in no gap of its stamps. Counted up to the executor's last snapshot inside the bag, the two agree."""
    from benchmarks.bench_soak import published_until

    stamps = [int(1e9 * (1 + k / 30)) for k in range(600)]  # commands at 30 Hz from t = 1 s to 21 s
    snaps = [_ex(t, 10 + int(30 * (t - 1))) for t in np.arange(0.5, 31, 0.5)]  # the executor runs on until 31 s
    in_bag, at_snap = published_until(snaps, stamps)
    assert (in_bag, at_snap) == (586, 585)  # the snapshot at 20.5 s (595 ticks, 10 before the chunk); k = 0..585
    topics = {"hand": "/h", "chunk": "/c"}
    run = {"commands": 600, "chunks_received": 20, "recorded_messages": 620, "commands_not_received": 0}
    bag = {"/h": 600, "/c": 20}
    rows = counter_checks(bag, {"/h": stamps}, run, topics, published=snaps[-1]["executor.ticks"] - 10, tol=30,
                          windows={"/h": (in_bag, at_snap)})
    assert rows[-2][3] is True and rows[-1][3] is None  # the windowed check passes; the whole-run row is no check
    # counted over the whole run instead, the executor's 300 later commands make it fail
    assert not counter_checks(bag, {"/h": stamps}, run, topics, None, 30, {"/h": (600, snaps[-1]["executor.ticks"] - 10)})[-2][3]
    # 50 commands missing in the window and not seen as gaps: the windowed check fails
    lossy = [t for k, t in enumerate(stamps) if not 100 <= k < 150]
    assert not counter_checks({"/h": 550, "/c": 20}, {"/h": lossy}, {**run, "commands": 550}, topics, None, 30,
                              {"/h": published_until(snaps, lossy)})[-2][3]
    assert published_until([], stamps) == (600, None) and published_until(snaps, []) == (0, None)


def test_newest_takes_the_snapshot_with_the_larger_count():
    report = {"executor.ticks": "900", "executor.idle_ticks": "3", "switch_policy": "blend"}  # the report's: strings
    observer = {"t": 12.0, "kind": "executor_node", "executor.ticks": 960.0, "executor.idle_ticks": 4.0}
    assert newest("executor_node", report, observer) == {"executor.ticks": 960.0, "executor.idle_ticks": 4.0}
    assert newest("executor_node", report, None) == {"executor.ticks": 900.0, "executor.idle_ticks": 3.0}
    assert newest("inference_node", {"obs_to_chunk_ms.p50": "5"}) == {}  # no count: not a snapshot to compare


def test_a_soak_whose_executor_commanded_nothing_is_invalid():
    from benchmarks.bench_soak import invalid_run

    assert invalid_run({"run": {"commands": 0, "chunks_received": 424}}) == "the executor published no hand command"
    assert invalid_run({"run": {}}) is not None
    assert invalid_run({"run": {"commands": 17868}}) is None


@pytest.mark.skipif(not Path("/proc/self/status").is_file() or not Path("/dev/shm").is_dir(), reason="Linux /proc and /dev/shm")
def test_shmem_mib_counts_touched_pages_of_a_shared_segment(tmp_path):
    """A mapped /dev/shm file shows in RssShmem only once its pages are touched, as a Fast DDS segment does."""
    import mmap
    import os
    import uuid

    from benchmarks.bench_soak import shmem_mib

    path = Path("/dev/shm") / f"dextacwam_test_{uuid.uuid4().hex}"
    size = 8 * 2**20
    try:
        with path.open("wb+") as fh:
            fh.truncate(size)
            m = mmap.mmap(fh.fileno(), size)
            before = shmem_mib(os.getpid())
            m[: size // 2] = b"\x01" * (size // 2)  # 4 MiB of the 8 touched
            after = shmem_mib(os.getpid())
            m.close()
    finally:
        path.unlink(missing_ok=True)
    assert 3.5 <= after - before <= 4.5
    assert shmem_mib(2**31 - 1) == 0.0  # no such process
