"""End to end: the bundled demo bag replayed through all five nodes (separate processes, real DDS),
as the README's main command runs it but on simulated time at half rate (`--sim-time --rate 0.5`), checked
from the report and the output bag.

These check what the stack did (events, order, counts, finiteness), never how fast: rates, idle ticks
and latencies are benchmark figures (test_stack_timing.py, `-m bench`; benchmarks/bench_stack.py). Half rate
on simulated time gives the stack twice the wall time per simulated second, so what is checked does not depend
on the CPU: on a 2-core CPU without native bf16 (AVX2 only, float32 compute) the shipped model's obs -> chunk
at real time is about 1.7 s, above the executor's max_chunk_age_s (1.5 s), and every chunk is refused
(docs/benchmarks.md, "Stack"). The real-time path is what the other stack tests run."""

from __future__ import annotations

import pytest
from stack_harness import header_stamps, on_tick_grid, run_demo

from dextacwam_ros.bagio import open_bag
from dextacwam_ros.core.chunk import RejectReason
from dextacwam_ros.core.executor import ExecutorParams
from dextacwam_ros.core.run_report import command_gap_ticks
from dextacwam_ros.layout import load_layout

pytestmark = pytest.mark.timeout(600)

# a chunk of the model may be refused for its age on a loaded machine; any other refusal is a bug
AGE_REASONS = {RejectReason.TOO_OLD.value, RejectReason.IN_PAST.value}


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    return run_demo(tmp_path_factory.mktemp("e2e"), "--sim-time", "--rate", "0.5")


def test_commands_lie_on_the_tick_grid_and_start_only_after_the_first_chunk(demo_run):
    rep, record, out, _ = demo_run
    lay = load_layout()
    stamps = header_stamps(record, lay.topic("hand_joint_command"))
    chunk_t0 = header_stamps(record, lay.topic("chunk_arms"))
    assert len(stamps) == rep["run"]["commands"] and len(stamps) > lay.chunk_len, out
    assert on_tick_grid(stamps, lay.period_ns), "command stamps are not on the executor's tick grid"
    # nothing is commanded before the first chunk covers the tick (step k = round((t - t0) / period) >= 0),
    # judged when the recording holds every chunk the executor was offered: a monitor starved by an
    # overloaded machine loses chunks and commands from its keep-last queues
    ex = rep["nodes"]["executor_node"]
    assert chunk_t0
    if len(chunk_t0) == float(ex["executor.accepted"]) + float(ex["executor.rejected"]):
        assert stamps[0] >= chunk_t0[0] - lay.period_ns // 2
    # the ticks between received commands that brought none, counted by the monitor as the bag holds them
    gaps = sum(command_gap_ticks(a, b, lay.period_ns) for a, b in zip([None, *stamps[:-1]], stamps, strict=True))
    assert rep["run"]["command_gap_ticks"] == gaps, (rep["run"], gaps)
    assert isinstance(rep["run"]["commands_not_received"], int) and 0 <= rep["run"]["commands_not_received"] <= gaps
    for h in lay.hands:  # the arms are commanded on the same grid
        arm = header_stamps(record, lay.topic("ee_target", hand=h))
        assert on_tick_grid(arm, lay.period_ns) and all((s - stamps[0]) % lay.period_ns == 0 for s in arm)
        assert len(arm) == rep["run"]["ee_targets"][lay.topic("ee_target", hand=h)], rep["run"]
        # the monitor is stopped after the executor: the recording ends with a whole tick, its hand command included
        assert max(arm) <= stamps[-1], (max(arm), stamps[-1])


def test_chunks_are_ordered_and_every_refusal_is_counted_with_its_reason(demo_run):
    rep, record, _, logs = demo_run
    lay = load_layout()
    chunk_t0 = header_stamps(record, lay.topic("chunk_arms"))
    assert len(chunk_t0) >= 2 and all(b > a for a, b in zip(chunk_t0, chunk_t0[1:], strict=False)), chunk_t0
    ex = rep["nodes"]["executor_node"]
    by_reason = {r.value: float(ex.get(f"executor.rejected.{r.value}", 0)) for r in RejectReason}
    assert sum(by_reason.values()) == float(ex["executor.rejected"]), ex
    assert not {r: n for r, n in by_reason.items() if n and r not in AGE_REASONS}, (by_reason, logs)
    assert float(ex["executor.accepted"]) >= 1, ex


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


def test_every_process_reports_cpu_peak_rss_and_private_memory(demo_run):
    """RSS counts shared libraries in every process; USS (private) and PSS (share) come with it, and
    for a process both lie between 0 and its peak RSS."""
    rep, _, _, _ = demo_run
    procs = rep["processes"]
    for node in ("camera_node", "tactile_node", "compressor_node", "inference_node", "executor_node", "bag_replay"):
        assert node in procs, sorted(procs)
    for name, r in procs.items():
        assert r["cpu_s"] > 0 and r["rss_peak_mb"] > 0, (name, r)
        if name != "bag_replay":  # the replay has exited before the final sample; the nodes have not
            assert 0 < r["uss_end_mb"] <= r["pss_end_mb"] <= r["rss_peak_mb"] + 1, (name, r)
