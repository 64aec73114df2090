"""End to end: the bundled demo bag replayed through all five nodes (separate processes, real DDS),
exactly as the README's main command runs it, checked from the report and the output bag."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from dextacwam_ros.bagio import open_bag
from dextacwam_ros.core.executor import ExecutorParams
from dextacwam_ros.layout import load_layout
from stack_harness import DEMO_BAG

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    report, record = tmp / "report.json", tmp / "commands"
    cmd = [sys.executable, "-m", "dextacwam_ros.bringup", "--bag", str(DEMO_BAG), "--report", str(report),
           "--record", str(record), "--log-dir", str(tmp / "logs"), "--domain-id", os.environ["ROS_DOMAIN_ID"]]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=280)
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted((tmp / "logs").glob("*.log")))
    assert r.returncode == 0, f"bringup failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}\n{logs}"
    return json.loads(report.read_text()), record, r.stdout, logs


def test_executor_publishes_at_30hz_for_the_whole_run(demo_run):
    rep, _, out, logs = demo_run
    run = rep["run"]
    assert run["command_span_s"] > 5.0, out
    expected = run["command_span_s"] * 30.0
    assert abs(run["commands"] - 1 - expected) <= 0.02 * expected, run
    assert run["command_period_ms.p50"] == pytest.approx(33.33, abs=1.0), run


def test_chunks_arrive_every_replan_period_with_zero_idle_ticks(demo_run):
    rep, _, _, logs = demo_run
    run, s = rep["run"], rep["summary"]
    lay = load_layout()
    chunk_s = lay.chunk_len / lay.rate_hz
    assert run["chunks_received"] >= max(3, int(run["command_span_s"] / chunk_s)), run
    # a new chunk always lands before the current one runs out
    assert run["chunk_period_ms.max"] < chunk_s * 1000.0, run
    assert s["idle_ticks"] == 0, (s, logs)
    assert s["chunks_rejected"] == 0, s


def test_all_commands_finite_valid_and_within_the_clamps(demo_run):
    rep, _, _, _ = demo_run
    run = rep["run"]
    p = ExecutorParams()
    assert run["non_finite_commands"] == 0 and run["invalid_se3_commands"] == 0, run
    assert run["max_step_trans_m"] <= p.max_trans_m_per_tick + 1e-6, run
    assert run["max_step_rot_rad"] <= p.max_rot_rad_per_tick + 1e-6, run
    assert run["max_step_hand_rad"] <= p.max_hand_rad_per_tick + 1e-6, run


def test_every_latency_field_is_reported(demo_run):
    rep, _, _, _ = demo_run
    missing = [k for k, v in rep["summary"].items() if v is None]
    assert not missing, f"latency fields never reported: {missing}\n{rep['nodes']}"
    for node in ("camera_node", "tactile_node", "compressor_node", "inference_node", "executor_node"):
        assert node in rep["nodes"], sorted(rep["nodes"])


def test_output_bag_holds_the_executed_commands(demo_run):
    rep, record, _, _ = demo_run
    lay = load_layout()
    with open_bag(record) as bag:
        topics = bag.topics()
    n_cmd = topics[lay.topic("hand_joint_command")].count
    assert n_cmd == rep["run"]["commands"]
    for h in lay.hands:
        assert topics[lay.topic("ee_target", hand=h)].count >= n_cmd - 2
    assert topics[lay.topic("chunk_arms")].count == rep["run"]["chunks_received"]


def test_bringup_stops_every_process_cleanly(demo_run):
    _, _, out, _ = demo_run
    assert "unclean exits" not in out, out
    assert "terminate called" not in out
