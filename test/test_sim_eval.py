"""dextacwam-sim-eval end to end: the stack's real nodes over real DDS against sim_node, one episode each.

The expert episode must succeed (the harness's known-good reference); the model episode is not judged on
success (the shipped model is not trained on sim data), only on producing a report whose counts come from
the nodes. No wall-clock rate or latency is checked: the episode limit is in simulated time and every wait
has a generous deadline.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

pytest.importorskip("mujoco")

from dextacwam_ros.sim import eval_report as R  # noqa: E402
from dextacwam_ros.sim.evaluate import main  # noqa: E402

pytestmark = pytest.mark.timeout(300)  # liveness bound only: a loaded machine starts nodes slowly

SMALL_CAMERA = ["-p", "sim_node:camera_height:=96", "-p", "sim_node:camera_width:=128"]
COUNTS = ("drops", "clamped_ticks", "idle_ticks", "idle_ticks_warmup", "commands", "chunks")


def _report(out: Path) -> dict:
    report = json.loads((out / "report.json").read_text())
    assert (out / "summary.md").read_text().startswith("# dextacwam-sim-eval")
    for key in ("episodes", "successes", "success_rate", "success_ci95", "time_to_success_s", "drops", "clamped_ticks",
                "idle_ticks", "statuses"):
        assert key in report["summary"], key
    return report


def _finite_counts(ep: dict) -> None:
    for k in COUNTS:
        assert isinstance(ep[k], int) and ep[k] >= 0, (k, ep[k])
    assert all(isinstance(v, int) and v >= 0 for v in ep["sim"].values()), ep["sim"]
    assert ep["drops"] == sum(sum(v.values()) for v in ep["drops_by_node"].values())


def test_an_expert_push_through_the_stack_succeeds_and_is_reported(tmp_path: Path) -> None:
    out = tmp_path / "expert"
    rc = main(["--expert", "--task", "push", "--episodes", "1", "--seed", "7", "--out", str(out), "--max-s", "8", *SMALL_CAMERA])
    report = _report(out)
    (ep,) = report["episodes"]
    assert ep["status"] == "success", ep
    assert rc == 0
    s = report["summary"]
    assert s["episodes"] == 1 and s["successes"] == 1 and s["success_rate"] == 1.0
    assert report["meta"]["task_settle_s"] == 0.5  # sim_node's default rule: the goal held 0.5 s at rest
    lo, hi = s["success_ci95"]
    assert lo == pytest.approx(R.wilson(1, 1)[0]) and hi == pytest.approx(1.0)
    assert 0 < ep["time_to_success_s"] <= 8 and math.isfinite(ep["time_to_success_s"])
    assert ep["chunks"] >= 1 and ep["commands"] >= 1  # the expert's chunks went through the executor
    assert ep["goal_error_m"] is not None and ep["goal_error_m"] <= 0.02
    _finite_counts(ep)
    # the executor's switch series reached the report: the expert's chunks are one plan, so they agree at a switch
    jump, gap = ep["switch"]["jump_pos_m"], ep["switch"]["gap_pos_m"]
    assert 1 <= gap["count"] <= ep["chunks"] - 1 and jump["count"] == gap["count"], ep["switch"]
    assert 0.0 <= gap["mean"] <= gap["max"] < 0.01 and jump["max"] < 0.02, ep["switch"]
    assert s["switch"]["jump_pos_m"]["count"] == jump["count"]
    assert (out / "contact_sheet.png").stat().st_size > 0
    assert (out / "episodes" / "ep_00007" / "frames.npz").is_file()


def test_an_expert_handover_on_simulated_time_at_half_speed_succeeds(tmp_path: Path) -> None:
    """Both hands through the executor (make_plan's chunks), with every stack node on use_sim_time driven by
    sim_node's /clock at real_time_factor 0.5: the episode's limits and times are simulated seconds."""
    out = tmp_path / "handover"
    rc = main(["--expert", "--task", "handover", "--episodes", "1", "--seed", "2", "--out", str(out), "--max-s", "12",
               "--sim-time", "-p", "sim_node:real_time_factor:=0.5", *SMALL_CAMERA])
    report = _report(out)
    (ep,) = report["episodes"]
    assert ep["status"] == "success" and rc == 0, ep
    assert 0 < ep["time_to_success_s"] <= 12 and ep["chunks"] >= 1
    _finite_counts(ep)
    logs = out / "episodes" / "ep_00002" / "logs"
    params = {f.name.split(".")[0]: f.read_text() for f in logs.glob("*.params.yaml")}
    assert {"executor_node", "camera_node", "tactile_node", "sim_node"} <= set(params), sorted(params)
    for node, text in params.items():  # the clock's source runs on the wall clock, every other node on /clock
        assert ("use_sim_time: true" in text) == (node != "sim_node"), node
    assert "real_time_factor: 0.5" in params["sim_node"]


def test_a_short_model_episode_produces_the_nodes_counts(tmp_path: Path) -> None:
    out = tmp_path / "model"
    main(["--task", "push", "--episodes", "1", "--seed", "3", "--out", str(out), "--max-s", "1.5", *SMALL_CAMERA])
    report = _report(out)
    (ep,) = report["episodes"]
    assert ep["status"] in ("success", "timeout"), ep  # the stack came up and the model's commands reached the sim
    assert ep["first_command_s"] is not None and ep["chunks"] >= 1 and ep["commands"] >= 1, ep
    _finite_counts(ep)
    assert report["meta"]["checkpoint"] and report["meta"]["variant"] == "async"
    nodes = json.loads((out / "episodes" / "ep_00003" / "latency_values.json").read_text())
    for node in ("executor_node", "inference_node", "compressor_node", "camera_node", "tactile_node", "sim_node"):
        assert node in nodes, sorted(nodes)  # every node of the stack reported
    assert ep["idle_ticks"] == int(float(nodes["executor_node"]["executor.idle_ticks"]))


def test_a_lockstep_model_episode_plays_every_chunk_exactly_the_set_latency_after_its_observation(tmp_path: Path) -> None:
    """--lockstep 0.2: the world waits for the stack at each frame, so each chunk's first command is 6 frames
    (200 ms of simulated time) after its observation, every one of them, and nothing stalled."""
    out = tmp_path / "lockstep"
    main(["--task", "push", "--episodes", "1", "--seed", "3", "--out", str(out), "--max-s", "2.0", "--lockstep", "0.2",
          *SMALL_CAMERA])
    report = _report(out)
    (ep,) = report["episodes"]
    assert ep["status"] in ("success", "timeout"), ep
    assert report["meta"]["variant"] == "async, lock-step 200 ms"
    nodes = json.loads((out / "episodes" / "ep_00003" / "latency_values.json").read_text())
    ex, sim = nodes["executor_node"], nodes["sim_node"]
    assert float(ex["obs_to_command_ms.count"]) >= 2, ex
    # mean == max: every value is the max, and it is 6 frames
    assert float(ex["obs_to_command_ms.max"]) == pytest.approx(200.0, abs=0.01), ex
    assert float(ex["obs_to_command_ms.mean"]) == pytest.approx(200.0, abs=0.01), ex
    assert int(sim["lockstep_stalls"]) == 0 and float(sim["lockstep_wait_s"]) > 0, sim
    for node in ("executor_node", "inference_node", "tactile_node", "sim_node"):
        assert "lockstep.stalls" not in nodes[node] and "lockstep.rejected_grants" not in nodes[node], (node, nodes[node])
    assert "missed_ticks" not in ex, ex  # every frame of the world got its tick


def test_wilson_interval_and_drop_counters() -> None:
    lo, hi = R.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = R.wilson(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    assert R.wilson(10, 10)[1] == pytest.approx(1.0) and all(math.isnan(x) for x in R.wilson(0, 0))
    nodes = {
        "camera_node": {"head.dropped": "3", "dropped_messages": "4", "head.rejected_stamp": "1", "camera_to_ingest_ms.p50": "2.0"},
        "executor_node": {"rejected.TOO_OLD": "2.000", "executor.rejected": "2", "executor.rejected.TOO_OLD": "2"},
        "sim_node": {"refused.left_ee_target": "5.000", "refused_workspace": "5"},
        "inference_node": {"refused.tactile_latent.STALE": "1.000", "refused.tactile_latent": "1", "chunks": "9"},
    }
    assert R.drop_counters(nodes) == {"camera_node": {"dropped_messages": 4}, "executor_node": {"rejected.TOO_OLD": 2},
                                      "inference_node": {"refused.tactile_latent.STALE": 1},
                                      "sim_node": {"refused.left_ee_target": 5}}
    assert R.episode_seeds(100, 3) == [100, 101, 102]
    assert R.pick_frames([-0.3, 0.0, 0.4, 1.0, 1.6, 2.0], 2.0, 3) == [1, 3, 5]


def test_ingestion_missing_names_each_silent_ingestion_node() -> None:
    started = ["camera_node", "tactile_node", "executor_node"]
    ok = {"camera_node": {"head.published": "12.000"}, "tactile_node": {"left.published": "3.000", "right.published": "3"}}
    assert R.ingestion_missing(ok, started, ["left", "right"]) == []
    assert R.ingestion_missing({}, started, ["left", "right"]) == [
        "camera_node published no frame (no latency report from it)",
        "tactile_node published no left stack (no latency report from it)",
        "tactile_node published no right stack (no latency report from it)"]
    half = {"camera_node": {"head.published": "0.000", "head.received": "5"}, "tactile_node": {"left.published": "2"}}
    assert R.ingestion_missing(half, started, ["left", "right"]) == ["camera_node published no frame",
                                                                    "tactile_node published no right stack"]
    # a vision-only stack has no tactile node to wait for
    assert R.ingestion_missing({"camera_node": {"head.published": "1"}}, ["camera_node"], ["left", "right"]) == []


def test_an_episode_whose_stack_did_not_come_up_is_run_again_and_counted(tmp_path: Path, monkeypatch) -> None:
    """The evaluator's bookkeeping around run_episode (the stack itself is exercised by the tests above): an
    ingestion failure is retried on a fresh stack, up to --ingest-retries times, and counted, never scored as the
    policy's failure; any other error is kept as it is."""
    from dextacwam_ros.sim import evaluate as E

    calls: list[int] = []
    script = {30: ["ingestion", "success"], 31: ["ingestion", "ingestion", "ingestion"], 32: ["crash"],
              33: ["stalled", "success"]}

    def fake(a, camera, index, seed, ep_dir):
        k = sum(1 for s in calls if s == seed)
        calls.append(seed)
        (ep_dir / "logs").mkdir(exist_ok=True)
        kind = script[seed][k]
        status, note = {"ingestion": ("error", f"{R.INGESTION_FAILED}: tactile_node published no left stack"),
                        "success": ("timeout", ""), "crash": ("error", "executor_node exited with -11"),
                        "stalled": ("error", f"{R.LOCKSTEP_STALLED}: sim_node went on without a node's grants")}[kind]
        frames = {"sim_node": {"frames": 60, "first_command_frame": 3, "task_success_frame": 30 if kind == "success" else -1}}
        return R.episode_from_counters(index, seed, frames, 30.0, status, 1.0, note), []

    monkeypatch.setattr(E, "run_episode", fake)
    out = tmp_path / "retry"
    E.main(["--checkpoint", "none", "--episodes", "4", "--seed", "30", "--out", str(out), "--camera", "head",
            "--ingest-retries", "2"])
    report = json.loads((out / "report.json").read_text())
    eps = {e["seed"]: e for e in report["episodes"]}
    assert calls == [30, 30, 31, 31, 31, 32, 33, 33]
    assert eps[30]["status"] == "success" and eps[30]["restarts"] == 1 and "restart 1: ingestion" in eps[30]["note"]
    assert eps[31]["status"] == "error" and eps[31]["restarts"] == 2  # retries spent: the error stands
    assert eps[32]["status"] == "error" and eps[32]["restarts"] == 0 and eps[32]["note"].startswith("executor_node")
    assert eps[33]["status"] == "success" and eps[33]["restarts"] == 1 and "lock-step stalled" in eps[33]["note"]
    assert report["summary"]["stack_restarts"] == 4 and report["summary"]["successes"] == 2
    assert (out / "episodes" / "ep_00030" / "logs_restart1").is_dir()


def test_only_a_lockstep_stall_after_the_first_command_ends_an_episode() -> None:
    w = R.StallWatch()
    assert w.after_start(-1, 1) == 0 and w.after_start(-1, 2) == 0  # waiting for subscribers at the start
    assert w.after_start(40, 2) == 0 and w.after_start(70, 2) == 0
    assert w.after_start(100, 3) == 1 and w.after_start(130, 5) == 3


def test_the_report_names_the_success_rule_of_the_run(tmp_path: Path) -> None:
    from dextacwam_ros.sim.evaluate import parse_args, stack_overrides, task_settle_s

    for extra, want in (([], 0.5), (["-p", "sim_node:task_settle_s:=0"], 0.0), (["-p", "sim_node:task_settle_s:=1.5"], 1.5)):
        a = parse_args(["--expert", "--task", "push", "--out", str(tmp_path), *extra])
        assert task_settle_s(a, stack_overrides(a, tmp_path / "r.json")) == want
