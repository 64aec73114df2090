"""The inference node's ROS-free logic (policy.server.InferenceServer) on the real micro model: requests,
assembly, one chunk served and accounted, refusals, the vision-only path, and the latency arithmetic."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import yaml

from dextacwam_ros.core.chunk import Chunk
from dextacwam_ros.core.rtc import RTCParams, SwitchParams
from dextacwam_ros.core.scheduler import SchedulerParams
from dextacwam_ros.core.timing import LatencyMonitor
from dextacwam_ros.layout import load_layout
from dextacwam_ros.model import load_model_config
from dextacwam_ros.policy.chunk_policy import PolicyOutput, PolicyParams, RTCInfo
from dextacwam_ros.policy.gate import GateParams
from dextacwam_ros.policy.loading import ModelSource
from dextacwam_ros.policy.observation import ObservationAssembler, ObservationParams, RawObservation
from dextacwam_ros.policy.server import InferenceServer, LatentShapeError, chunk_latency_values, rtc_accounting

pytestmark = pytest.mark.timeout(300)

LAY = load_layout()
MS = 1_000_000


class Health:
    """set_health as the node has it: the newest (level, message) per component."""

    def __init__(self) -> None:
        self.last: dict[str, tuple[int, str]] = {}

    def __call__(self, component: str, level: int, message: str, sticky: bool = False) -> None:
        self.last[component] = (level, message)


class Clock:
    def __init__(self) -> None:
        self.t = 1_000_000 * MS

    def __call__(self) -> int:
        return self.t


def configs(model_config: str, **policy) -> dict[type, object]:
    return {ModelSource: ModelSource(model_config=model_config, checkpoint="none"),
            PolicyParams: PolicyParams(warmup_runs=1, num_steps=2, **policy), ObservationParams: ObservationParams(),
            GateParams: GateParams(), SchedulerParams: SchedulerParams(), SwitchParams: SwitchParams(),
            RTCParams: RTCParams()}


def make_server(model_config: str) -> tuple[InferenceServer, LatencyMonitor, Health, Clock]:
    lat, health, clock = LatencyMonitor(100), Health(), Clock()
    server = InferenceServer(LAY, configs(model_config), lat, health, clock)
    assert health.last["model"][1] == "loading" and not server.tick(clock())  # nothing before the model is loaded
    errors: list[str] = []
    assert server.load(threading.Event(), lambda _s: None, errors.append), errors
    assert server.ready and health.last["model"][1].startswith("ready")
    return server, lat, health, clock


def feed(server: InferenceServer, t_obs: int, latents: np.ndarray | None = None, recv: int | None = None) -> None:
    """Camera frame, joint state and poses at t_obs (and the latents of that capture)."""
    for v in server.obs_params.cameras:
        assert server.inputs.push_frame(v, t_obs, np.zeros((*LAY.image_hw, 3), np.uint8)) == "ok"
    assert server.inputs.push_joints(t_obs, np.zeros(len(LAY.all_joint_names))) == "ok"
    T = np.eye(4)
    for h in LAY.hands:
        for dt in (-50 * MS, 0, 50 * MS):
            server.inputs.push_pose(h, t_obs + dt, T)
    if latents is not None:
        server.push_latents(t_obs, latents, recv if recv is not None else t_obs)


def serve_one(server: InferenceServer) -> list[PolicyOutput]:
    """Run serve() on a thread until one chunk was published (or 120 s passed)."""
    stop, got = threading.Event(), []

    def publish(out: PolicyOutput) -> None:
        got.append(out)
        stop.set()

    t = threading.Thread(target=server.serve, args=(stop, publish))
    t.start()
    t.join(120)
    stop.set()
    t.join(5)
    return got


def test_server_requests_latents_serves_a_chunk_and_accounts_for_it() -> None:
    server, lat, health, clock = make_server("micro")
    cfg = server.policy.cfg
    z = np.zeros((len(LAY.hands), cfg.latent_channels, cfg.t_lat, *cfg.latent_hw), np.float32)
    with pytest.raises(LatentShapeError, match="the model takes"):
        server.check_latents(z[:, :, :2])
    assert server.refuse_latents() is None and server.check_latents(z) is z
    assert server.tick(clock())  # the first decision: ask the compressor
    assert not server.tick(clock())  # one request in flight
    request = clock()
    clock.t += 40 * MS
    t_obs = clock.t - 20 * MS
    feed(server, t_obs, z, recv=clock.t)
    clock.t += 10 * MS
    got = serve_one(server)
    assert len(got) == 1, health.last
    c = got[0].chunk
    assert c.t0_ns == t_obs and c.rel_T.shape == (LAY.chunk_len, len(LAY.hands), 4, 4)
    assert got[0].model_obs is not None  # what a rollout (policy.prediction) starts from
    snap = lat.snapshot()
    assert lat.counter("chunks_published") == 1 and server.latency_values()["chunks"] == 1
    assert snap["obs_to_chunk_ms.count"] == 1 and snap["request_to_latents_ms.count"] == 1
    assert snap["request_to_chunk_ms.max"] == pytest.approx((clock.t - request) / 1e6)
    assert health.last["inference"][0] == 0 and f"chunk {c.chunk_id}" in health.last["inference"][1]
    # an unanswered request times out: counted, refused as STALE naming the latents
    clock.t += int(server.scheduler.params.max_replan_period_s * 1e9) + 10 * MS  # the next request is due by now
    assert server.tick(clock())
    clock.t += int((server.gate_params.latent_timeout_s + 0.1) * 1e9)
    assert not server.tick(clock())
    assert lat.counter("latent_request_timeouts") == 1 and lat.counter("refused.tactile_latent.STALE") == 1
    assert health.last["inference"][0] == 3 and "no latents" in health.last["inference"][1]
    # the camera's newest frame is older than max_obs_age_s by now: the refusal names it too
    assert "; also camera/head: STALE: newest frame" in health.last["inference"][1], health.last["inference"]
    # a camera with a fresh frame is not named; one never heard from is
    feed(server, clock.t)
    assert server.inputs.stale_cameras(clock.t) == []
    assert server.inputs.stale_cameras(clock.t + int(server.obs_params.max_obs_age_s * 1e9) + MS) == [
        f"camera/head: STALE: newest frame {server.obs_params.max_obs_age_s * 1e3 + 1:.0f} ms old"]
    empty = ObservationAssembler(LAY, ObservationParams())
    assert empty.stale_cameras(clock.t) == ["camera/head: NO_DATA: nothing received yet"]


def test_vision_only_server_refuses_latents_and_takes_the_cameras(tmp_path) -> None:
    path = tmp_path / "micro_vision_only.yaml"
    path.write_text(yaml.safe_dump(load_model_config("micro").replace(tactile_mode="none").to_dict()))
    server, lat, health, clock = make_server(str(path))
    assert not server.has_tactile
    refused = server.refuse_latents()
    assert refused is not None and refused.reason == "NOT_USED"
    assert not server.tick(clock())  # due, but nothing to ask the compressor: the worker is woken instead
    assert server.wake.is_set() and server.gate.pending() is not None
    feed(server, clock.t - 10 * MS)
    got = serve_one(server)
    assert len(got) == 1 and got[0].chunk.t0_ns == clock.t - 10 * MS
    assert "request_to_latents_ms.count" not in lat.snapshot()  # no compressor share


def test_chunk_latency_values_and_rtc_accounting() -> None:
    chunk = Chunk(100 * MS, np.zeros((LAY.chunk_len, 2, 4, 4)), np.zeros((LAY.chunk_len, 44)), 7, 0)
    out = PolicyOutput(chunk, 0, 300.0, {"visual_encode": 10.0, "world_model": 200.0, "action_steps": 90.0})
    obs = RawObservation(100 * MS, np.zeros(1), [], np.zeros(1), {}, latents_recv_ns=250 * MS)
    v = dict(chunk_latency_values(out, obs, request_ns=50 * MS, pub_ns=600 * MS))
    assert v == {"obs_to_chunk_ms": 500.0, "request_to_chunk_ms": 550.0, "model_compute_ms": 300.0,
                 "visual_encode_ms": 10.0, "world_model_ms": 200.0, "action_steps_ms": 90.0,
                 "non_model_after_latents_ms": 50.0, "request_to_latents_ms": 200.0, "tactile_to_latent_ms": 150.0}
    obs.latents = None  # vision-only: no compressor share
    assert "request_to_latents_ms" not in dict(chunk_latency_values(out, obs, 50 * MS, 600 * MS))
    assert rtc_accounting(out) == ([], [])
    out.rtc = RTCInfo(True, "guided", s=20, d=20, d_raw=23, prefix_err_rms=0.5)
    assert rtc_accounting(out) == (["rtc.guided", "rtc.delay_clipped"], [("rtc.delay_steps", 20), ("rtc.prefix_err_rms", 0.5)])
    out.rtc = RTCInfo(False, "no_previous")
    assert rtc_accounting(out) == (["rtc.no_previous"], [])


def test_a_stop_during_warm_up_leaves_the_server_not_ready() -> None:
    stop = threading.Event()
    stop.set()
    lat, health = LatencyMonitor(10), Health()
    server = InferenceServer(LAY, configs("micro"), lat, health, time.monotonic_ns)
    assert not server.load(stop, lambda _s: None, lambda _s: None) and not server.ready
