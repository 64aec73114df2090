"""switch_policy (naive | blend | rtc): one parameter for the stack, the executor's switch per policy, the
inference side's RTC chunk on a real model, and the latency-aware start rule with its late-chunk count."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from dextacwam_ros.core import se3
from dextacwam_ros.core.chunk import Chunk
from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.executor import ChunkExecutor, ExecStatus, ExecutorParams
from dextacwam_ros.core.params import build
from dextacwam_ros.core.rtc import PrefixGuide, RTCParamError, RTCParams, SwitchParams, SwitchPolicy
from dextacwam_ros.core.scheduler import InferenceScheduler, SchedulerParams
from dextacwam_ros.layout import load_layout, params_dir
from dextacwam_ros.node_configs import NODE_CONFIGS

LAY = load_layout()
P = LAY.period_ns
L = LAY.chunk_len
NQ = len(LAY.hand_joint_names)


# ---------------------------------------------------------------- one parameter, validated


def test_switch_policy_is_one_validated_parameter_both_nodes_read() -> None:
    assert build(SwitchParams, {"switch_policy": "rtc"}).policy is SwitchPolicy.RTC
    assert SwitchParams().policy is SwitchPolicy.BLEND
    with pytest.raises(ParamError, match=r"SwitchParams.switch_policy: 'smooth' is not one of \['naive', 'blend', 'rtc'\]"):
        build(SwitchParams, {"switch_policy": "smooth"})
    with pytest.raises(ParamError, match=r"SwitchParams.switch_policy: expected a string, got 3"):
        build(SwitchParams, {"switch_policy": 3})
    with pytest.raises(RTCParamError, match=r"switch_policy: 'fast' is not a switch policy"):
        ChunkExecutor(LAY, switch_policy="fast")
    with pytest.raises(ParamError, match=r"RTCParams.rtc.schedule: 'cosine' is not one of"):
        build(RTCParams, {"rtc.schedule": "cosine"}, "rtc.")
    with pytest.raises(RTCParamError, match=r"max_delay = 30 > min\(execution_horizon, chunk_len - execution_horizon\)"):
        build(RTCParams, {"rtc.max_delay": 30}, "rtc.")
    # both nodes declare it from the same dataclass; params/stack.yaml sets it once, for every node
    assert (SwitchParams, "") in NODE_CONFIGS["inference_node"] and (SwitchParams, "") in NODE_CONFIGS["executor_node"]
    data = yaml.safe_load((params_dir() / "stack.yaml").read_text(encoding="utf-8"))
    assert data["/**"]["ros__parameters"]["switch_policy"] == SwitchParams().switch_policy
    assert [n for n, sec in data.items() if "switch_policy" in sec.get("ros__parameters", {})] == ["/**"]


# ---------------------------------------------------------------- the executor's switch per policy


def line_chunk(t0_ns: int, cid: int, x0: float) -> Chunk:
    """Left and right hands move along x from x0 at 5 mm per step; hand joints ramp."""
    rel = np.tile(np.eye(4), (L, 2, 1, 1))
    rel[:, :, 0, 3] = x0 + 0.005 * np.arange(L)[:, None]
    q = np.tile(0.1 + 0.01 * np.arange(L)[:, None], (1, NQ))
    return Chunk(t0_ns, rel, q, cid, t0_ns)


def run_switches(policy: str) -> tuple[dict[str, int], list[ExecStatus]]:
    ex = ChunkExecutor(LAY, ExecutorParams(blend_steps=5, max_trans_m_per_tick=10.0, max_hand_rad_per_tick=10.0),
                       switch_policy=policy)
    anchors = {h: np.eye(4) for h in LAY.hands}
    for h in LAY.hands:
        ex.set_measured(h, np.eye(4), 0)
    ex.set_measured_hand_q(np.zeros(NQ), 0)
    status = []
    offers = {0: (0, 0.0), 27: (20 * P, 0.05), 54: (47 * P, 0.05), 140: (130 * P, 0.0)}  # the last after a hold
    for k in range(180):
        if k in offers:
            t0, x0 = offers[k]
            ex.offer(line_chunk(t0, k + 1, x0), anchors, k * P)
        for h in LAY.hands:
            ex.set_measured(h, np.eye(4), k * P)
        status.append(ex.tick(k * P).status)
    return ex.counters, status


def test_bringup_switch_policy_flag_sets_the_one_key_for_every_node_that_reads_it(capsys) -> None:
    from dextacwam_ros.bringup import merge_overrides, node_overrides, parse_args

    readers = {n for n, c in NODE_CONFIGS.items() if any(cls is SwitchParams for cls, _ in c)}
    assert readers == {"inference_node", "executor_node"}
    ov = node_overrides(parse_args(["--switch-policy", "rtc", "--no-monitor"]))
    assert {n for n, kvs in ov.items() if "switch_policy:=rtc" in kvs} == readers
    for n in readers:  # each node's own params copy: node section and the stack-wide section agree
        d = merge_overrides(params_dir() / "stack.yaml", n, ov[n])
        assert d[n]["ros__parameters"]["switch_policy"] == "rtc"
        assert d["/**"]["ros__parameters"]["switch_policy"] == "rtc"
    assert not any("switch_policy" in kv for kv in node_overrides(parse_args(["--no-monitor"])).get("executor_node", []))
    with pytest.raises(SystemExit):
        parse_args(["--switch-policy", "smooth"])
    assert "invalid choice: 'smooth'" in capsys.readouterr().err


def test_executor_blends_per_switch_policy() -> None:
    c_blend, st_blend = run_switches("blend")
    c_naive, st_naive = run_switches("naive")
    c_rtc, st_rtc = run_switches("rtc")
    for c in (c_blend, c_naive, c_rtc):
        assert c["chunk_switches"] == 4 and c["exhausted"] == 1  # the first chunk, two switches, one after a hold
    assert (c_blend["blends"], c_blend["switches_unblended"]) == (4, 0)
    assert (c_naive["blends"], c_naive["switches_unblended"]) == (0, 4)
    assert ExecStatus.BLENDING not in st_naive
    # rtc: chunk -> chunk switches are not blended (the new chunk was guided towards the playing one); from the
    # measured hold pose (first chunk) and after running out (frozen command) there was no guidance: blended
    assert (c_rtc["blends"], c_rtc["switches_unblended"]) == (2, 2)
    assert [k for k in (27, 54) if st_rtc[k] is ExecStatus.BLENDING] == []
    assert st_rtc[1] is ExecStatus.BLENDING and st_rtc[141] is ExecStatus.BLENDING
    assert st_blend[28] is ExecStatus.BLENDING and st_blend[55] is ExecStatus.BLENDING


# ---------------------------------------------------------------- PrefixGuide (numpy)


def test_prefix_guide_targets_the_leftover_and_says_why_not() -> None:
    g = PrefixGuide(LAY, RTCParams(), normalize=lambda a: a / 10.0)
    T = np.stack([np.eye(4)] * 2)
    assert g.guidance(0, T, 0.5) is None and g.last_reason == "no_previous"
    rng = np.random.default_rng(0)
    prev = rng.normal(size=(L, LAY.action.width))
    for h in LAY.hands:  # valid rel9 rows (identity rotation) so re-anchoring is exact
        sl = LAY.action.slice(f"{h}_rel_pose")
        prev[:, sl] = np.concatenate([rng.normal(scale=0.05, size=(L, 3)), np.tile([1, 0, 0, 0, 1, 0], (L, 1))], axis=1)
    g.remember(prev, 10 * P, T)
    out = g.guidance(10 * P + 26 * P + P // 3, T, 0.62)  # s = 26 (nearest step), d = ceil(0.62 s / P) = 19
    assert out is not None and (out.s, out.delay.steps, out.delay.clipped) == (26, 19, False)
    assert out.target.shape == (L - 26, LAY.action.width) and out.weights.shape == (L,)
    np.testing.assert_allclose(out.target, prev[26:] / 10.0, atol=1e-6)  # same anchors: shifted and normalised
    assert np.all(out.weights[:19] == 1) and np.all(out.weights[L - 26:] == 0)
    out = g.guidance(10 * P + 40 * P, T, 0.62)  # s = 40: d clipped to H - s = 14
    assert (out.delay.steps, out.delay.raw, out.delay.clipped) == (14, 19, True) and g.counters["delay_clipped"] == 1
    assert g.guidance(10 * P + L * P, T, 0.62) is None and g.last_reason == "no_leftover"
    assert g.guidance(5 * P, T, 0.62) is None and g.last_reason == "restart"
    assert g.guidance(100 * P, T, 0.62) is None and g.last_reason == "no_previous"  # the restart forgot it
    assert g.counters["guided"] == 2


def test_prefix_guide_clips_the_target_to_the_policy_output_range() -> None:
    """A dimension at the stats' spread floor turns a small re-anchoring change into a huge normalised value;
    with target_clip the target stays within what the policy can output, and the rest is untouched."""
    scale = np.full(LAY.action.width, 10.0)
    scale[LAY.action.slice("force")] = 1e-3  # a near-constant dimension: tiny spread, huge normalised values
    norm = lambda a: a / scale  # noqa: E731 - a one-line normaliser
    T = np.stack([np.eye(4)] * 2)
    rng = np.random.default_rng(1)
    prev = rng.normal(scale=0.05, size=(L, LAY.action.width))
    for h in LAY.hands:
        sl = LAY.action.slice(f"{h}_rel_pose")
        prev[:, sl] = np.concatenate([rng.normal(scale=0.05, size=(L, 3)), np.tile([1, 0, 0, 0, 1, 0], (L, 1))], axis=1)
    free, clipped = PrefixGuide(LAY, RTCParams(), norm), PrefixGuide(LAY, RTCParams(), norm, target_clip=1.5)
    for g in (free, clipped):
        g.remember(prev, 0, T)
    y_free, y_clip = free.guidance(26 * P, T, 0.62).target, clipped.guidance(26 * P, T, 0.62).target
    f = LAY.action.slice("force")
    assert np.abs(y_free[:, f]).max() > 10  # the unclipped target would ask for tens of normalised units
    assert np.abs(y_clip).max() <= 1.5 + 1e-6
    inside = np.abs(y_free) <= 1.5
    np.testing.assert_array_equal(y_clip[inside], y_free[inside])


# ---------------------------------------------------------------- latency-aware start rule (no wall clock)


def run_scheduler(latencies_s: list[float], params: SchedulerParams) -> tuple[InferenceScheduler, list[bool]]:
    """Camera frames every P; the scheduler starts an inference (obs = that frame), which lands latency later."""
    sch = InferenceScheduler(LAY, params)
    t, newest_t0, in_flight, i, late = 0, None, None, 0, []
    while i < len(latencies_s) or in_flight is not None:
        if in_flight is not None and in_flight[1] <= t:
            late.append(sch.record_chunk(*in_flight))
            newest_t0, in_flight = in_flight[0], None
        if in_flight is None and i < len(latencies_s) and sch.should_start(t, newest_t0, busy=False):
            in_flight = (t, t + int(latencies_s[i] * 1e9))
            i += 1
        t += P
    return sch, late


def test_estimate_is_the_recent_p90_of_obs_to_chunk_plus_the_margin() -> None:
    s = InferenceScheduler(LAY, SchedulerParams(window=10, percentile=90.0, min_samples=3, margin_steps=4))
    for ms in [400.0] * 10:
        s.record_latency(ms)
    assert s.latency_estimate_ns() == 400_000_000
    assert s.start_deadline_ns(0) == (L - 4) * P - 400_000_000
    for ms in [800.0] * 2:  # a slow phase: 2 of the last 10 already move the p90
        s.record_latency(ms)
    est = s.latency_estimate_ns()
    assert 400_000_000 < est <= 800_000_000 and est == pytest.approx(np.percentile([400] * 8 + [800] * 2, 90) * 1e6)
    for ms in [800.0] * 8:
        s.record_latency(ms)
    assert s.latency_estimate_ns() == 800_000_000 and s.start_deadline_ns(0) == (L - 4) * P - 800_000_000


def test_a_slow_phase_moves_the_start_earlier_instead_of_starving_the_executor() -> None:
    lat = [0.35] * 15 + [0.8] * 20 + [0.35] * 10  # a slow phase of the machine in the middle
    deadline_only = dict(max_replan_period_s=0.0, min_replan_period_s=0.3, margin_steps=4, cold_start_latency_s=0.35)
    adaptive, late_a = run_scheduler(lat, SchedulerParams(**deadline_only))
    fixed, late_f = run_scheduler(lat, SchedulerParams(**deadline_only, min_samples=999, window=999))  # stays at cold start
    assert fixed.counters["chunks_late"] == sum(late_f) >= 15  # the fixed margin starves for the whole slow phase
    # late only while the p90 of the last 20 catches up (the first 3 slow chunks), never later
    assert adaptive.counters["chunks_late"] == sum(late_a) > 0
    assert [i for i, x in enumerate(late_a) if x] == [15, 16, 17][: sum(late_a)]
    assert adaptive.counters["chunks"] == len(lat)


def test_record_chunk_counts_late_arrivals_and_forgets_across_a_restart() -> None:
    s = InferenceScheduler(LAY, SchedulerParams())
    assert s.record_chunk(0, 600_000_000) is False  # the first chunk: nothing to run out of
    edge = ((2 * L - 1) * P + 1) // 2  # the previous chunk covers up to t0 + (L - 1/2) * P
    assert s.record_chunk(900_000_000, edge - 1) is False
    assert s.record_chunk(1_800_000_000, 900_000_000 + edge) is True
    assert s.record_chunk(100, 600_000_100) is False  # clock went back: not late against the old clock
    assert (s.counters["chunks"], s.counters["chunks_late"]) == (4, 1)
    assert s.snapshot()["scheduler.chunks_late"] == 1.0
    with pytest.raises(Exception, match=r"before the chunk's origin"):
        s.record_chunk(10, 5)


# ---------------------------------------------------------------- rtc on a real model


@pytest.mark.parametrize("method", ["inpaint", "guidance"])
def test_rtc_policy_chunk_matches_the_previous_prefix_on_the_real_model(method: str) -> None:
    """ChunkPolicy with switch_policy rtc (seeded micro model): a second chunk, s steps after the first and with a
    moved anchor, plays the first chunk's leftover for its first d steps (absolute poses and hand targets): exactly
    with method inpaint (the mix), closer than an unguided chunk with guidance."""
    import torch

    from dextacwam_ros.model import Observation
    from dextacwam_ros.policy.chunk_policy import ChunkPolicy, PolicyParams
    from dextacwam_ros.policy.loading import ModelSource

    pol = ChunkPolicy(LAY, PolicyParams(num_steps=5, warmup_runs=0), ModelSource(model_config="micro", checkpoint="none"),
                      ["head"], SwitchParams("rtc"), RTCParams(beta=5.0, method=method))
    cfg = pol.cfg
    g = torch.Generator().manual_seed(0)
    h, w = cfg.latent_hw

    def obs() -> Observation:
        return Observation(
            visual=torch.randn(cfg.num_visual_views, cfg.latent_channels, cfg.memory_frames, h, w, generator=g),
            tactile=torch.randn(cfg.num_tactile_views, cfg.latent_channels, cfg.t_lat, h, w, generator=g),
            state=torch.rand(cfg.action_dim, generator=g) * 2 - 1, task=0)

    A1 = np.stack([se3.make_pose(se3.so3_exp(np.array([0.0, 0.0, 0.2 * i])), np.array([0.4, 0.3 - 0.6 * i, 0.3]))
                   for i in range(2)])
    s, delay_s = 27, 0.62  # d = 19 steps
    first = pol.predict_chunk(obs(), 0, A1, 0, delay_s)
    assert first.rtc is not None and first.rtc.reason == "no_previous"
    abs1 = np.einsum("hij,khjl->khil", A1, first.chunk.rel_T)
    A2 = abs1[s - 2].copy()  # measured pose at the new origin: near where the first chunk commanded
    o2 = obs()
    out = pol.predict_chunk(o2, s * P, A2, s * P, delay_s)
    assert out.rtc.guided and (out.rtc.s, out.rtc.d) == (s, 19)
    pol.switch = SwitchPolicy.BLEND  # the same observation without guidance
    free = pol.predict_chunk(o2, s * P, A2, s * P, delay_s)
    d = out.rtc.d

    def errors(chunk: Chunk) -> tuple[float, float]:
        abs2 = np.einsum("hij,khjl->khil", A2, chunk.rel_T)
        pos = np.linalg.norm(abs2[:d, :, :3, 3] - abs1[s:s + d, :, :3, 3], axis=-1).max()
        hand = np.abs(chunk.hand_targets[:d] - first.chunk.hand_targets[s:s + d]).mean()
        return float(pos), float(hand)

    (pos, hand), (pos_free, hand_free) = errors(out.chunk), errors(free.chunk)
    if method == "inpaint":
        assert pos < 1e-5 and hand < 1e-5 < pos_free, (pos, hand, pos_free)  # float32 chunk arithmetic
    assert pos < 0.5 * pos_free, (pos, pos_free)  # m, worst arm and step
    assert hand < 0.5 * hand_free, (hand, hand_free)  # rad, mean over joints and steps


# ---------------------------------------------------------------- the running stack (real nodes, real DDS)


@pytest.mark.timeout(900)
def test_rtc_from_the_one_stack_key_reaches_both_nodes_of_the_running_stack(tmp_path) -> None:
    """`/**: switch_policy: rtc` in the params file: both nodes report rtc, the inference node guides chunks and
    the executor blends only switches from a frozen command or a blend (checked by counters, never timing)."""
    import os

    from stack_harness import DEMO_BAG, Probe, model_ready, replay_args

    from dextacwam_ros.bringup import Bringup

    data = yaml.safe_load((params_dir() / "stack.yaml").read_text(encoding="utf-8"))
    data["/**"]["ros__parameters"]["switch_policy"] = "rtc"
    params = tmp_path / "stack_rtc.yaml"
    params.write_text(yaml.safe_dump(data), encoding="utf-8")
    b = Bringup(params, tmp_path / "logs", {}, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    for name in ["executor_node", "inference_node", "compressor_node", "tactile_node", "camera_node"]:
        b.start(name)
    probe = Probe()

    def value(node: str, key: str) -> float:
        return float(probe.latency.get(node, {}).get(key, "0") or 0)

    try:
        probe.wait_for(model_ready(probe), 300, "inference node ready")
        b.start("bag_replay", replay_args(DEMO_BAG, "loop:=true"))
        probe.wait_for(lambda: value("inference_node", "rtc.guided") >= 2
                       and value("executor_node", "executor.chunk_switches") >= 3, 400, "guided chunks played")
        with probe.lock:
            inf, exe = dict(probe.latency["inference_node"]), dict(probe.latency["executor_node"])
        assert inf["switch_policy"] == "rtc" and exe["switch_policy"] == "rtc"
        assert float(inf.get("rtc.no_previous", 0)) >= 1  # the first chunk had nothing to guide against
        # blended only from a frozen command or a blend under way: the first chunk, each switch after running out
        # and each switch during a blend (on a machine that keeps up, every other switch is played at once;
        # under load chunks may run out, then they blend)
        assert int(exe["executor.blends"]) <= 1 + int(exe["executor.exhausted"]) + int(exe["executor.switches_in_blend"])
        assert int(exe["executor.chunk_switches"]) == int(exe["executor.blends"]) + int(exe["executor.switches_unblended"])
        assert "chunks_late" in inf
        assert not [c.name for c in b.dead() if c.name != "bag_replay"]
    finally:
        probe.close()
        b.stop()
