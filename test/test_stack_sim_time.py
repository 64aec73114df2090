"""Simulated time: `dextacwam-stack --sim-time` replays the demo bag with /clock from the bag's own stamps and
every node on use_sim_time. The executor ticks at 30 Hz of simulated time, whatever the replay rate: at 0.5x
the commands are 30 Hz apart in their stamps (not 15); at 2x the tick grid covers the simulated span of the
passes played, twice what the wall time holds; a looped bag's clock goes back and the executor resets, counted.
Counts from the bring-up's report, no wall-clock rates."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from stack_harness import DEMO_BAG

from dextacwam_ros.bagio import open_bag
from dextacwam_ros.layout import load_layout

pytestmark = pytest.mark.timeout(600)


def _run(tmp, rate: float, *extra: str) -> dict:
    import os

    rep = tmp / f"report_{rate:g}.json"
    cmd = [sys.executable, "-m", "dextacwam_ros.bringup", "--bag", str(DEMO_BAG), "--sim-time", "--rate", f"{rate:g}",
           "--report", str(rep), "--log-dir", str(tmp / f"logs_{rate:g}"), "--domain-id", os.environ["ROS_DOMAIN_ID"], *extra]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    # the bring-up's own lines first (which process died or exited uncleanly, with its log tail): the report it prints
    # last would otherwise push them out of the message
    marks = [r.stdout.rfind("\n", 0, i) + 1 for i in (r.stdout.find("died (exit"), r.stdout.find("[bringup] stopped"))
             if i >= 0]
    own = r.stdout[min(marks):][:4000] if marks else ""
    assert r.returncode == 0 and rep.exists(), own + "\n...\n" + r.stdout[-1500:] + r.stderr[-2000:]
    return json.loads(rep.read_text())


def _executor(report: dict, key: str) -> float:
    return float(report["nodes"]["executor_node"][key])


def test_half_speed_replay_commands_at_30_hz_of_simulated_time(tmp_path):
    lay = load_layout()
    with open_bag(DEMO_BAG) as bag:
        bag_s = (bag.end_ns - bag.start_ns) / 1e9
    rep = _run(tmp_path, 0.5)
    run = rep["run"]
    assert run["chunks_received"] >= 2 and run["commands"] >= 30, run
    # stamps are simulated time: one tick period apart (15 Hz apart would be the wall clock at 0.5x)
    assert run["command_period_ms.p50"] == pytest.approx(lay.period_ns / 1e6, abs=0.01), run
    # on the grid and never faster than it (a gap while no chunk was ready, on a loaded machine, lowers the rate)
    assert 0 < run["command_rate_hz"] <= lay.rate_hz * 1.02, run
    # the grid covers the bag's simulated span once: ~30 Hz x its length, not 30 Hz x the 2x longer wall time
    slots = _executor(rep, "executor.ticks") + float(rep["nodes"]["executor_node"].get("missed_ticks", 0))
    assert 0.8 * lay.rate_hz * bag_s <= slots <= lay.rate_hz * bag_s + 3, (slots, bag_s)
    assert _executor(rep, "executor.time_resets") == 0  # the clock stays at the bag's end once it is played out
    assert run["non_finite_commands"] == 0 and run["invalid_se3_commands"] == 0


def test_double_speed_looped_replay_ticks_on_simulated_time_and_resets_at_each_loop(tmp_path):
    lay = load_layout()
    with open_bag(DEMO_BAG) as bag:
        bag_s = (bag.end_ns - bag.start_ns) / 1e9
    passes = 3  # the replay stops by itself after three passes, however long a loaded machine takes for them
    rep = _run(tmp_path, 2.0, "--loops", str(passes))
    ex = rep["nodes"]["executor_node"]
    # each loop sends /clock back to the bag's start: only a node on simulated time sees time go back
    assert _executor(rep, "executor.time_resets") >= passes - 1, ex
    # the grid covers three passes of simulated time at 30 Hz (about 900 slots), whatever the wall time; on the
    # wall clock the 2x replay would hold half as many (or, lagging under load, a count unrelated to the bag)
    slots = _executor(rep, "executor.ticks") + float(ex.get("missed_ticks", 0))
    assert 0.8 * lay.rate_hz * passes * bag_s <= slots <= passes * (lay.rate_hz * bag_s + 3), (slots, bag_s, ex)
    assert rep["run"]["non_finite_commands"] == 0 and rep["run"]["invalid_se3_commands"] == 0
