"""The ROS-free model side of the nodes: the tactile model read by key, partial loading, capture
selection, observation assembly, the request gate, the chunk policy, node parameters from dataclasses."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import msg_adapters as ma
from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.observation import ObservationIncomplete
from dextacwam_ros.core.params import build, fields_of
from dextacwam_ros.core.scheduler import InferenceScheduler, SchedulerParams
from dextacwam_ros.layout import load_layout, resolve_package_file
from dextacwam_ros.model import ChunkPredictor, Observation, load_checkpoint
from dextacwam_ros.model.checkpoint import NotLoaded
from dextacwam_ros.model.errors import ModelError
from dextacwam_ros.policy.capture import CaptureParams, CaptureRefused, CaptureSelector
from dextacwam_ros.policy.gate import GateParams, RequestGate
from dextacwam_ros.policy.loading import INFERENCE_SKIPS, ModelSource
from dextacwam_ros.policy.observation import ObservationAssembler, ObservationParams
from dextacwam_ros.policy.tactile import PARTS, TactileCompression, TactileModel

LAY = load_layout()
MS = 1_000_000
P = LAY.period_ns
CKPT = str(resolve_package_file(ModelSource().checkpoint))


@pytest.fixture(scope="module")
def full():
    return load_checkpoint(CKPT)[0]


@pytest.fixture(scope="module")
def tactile():
    return TactileModel.from_checkpoint(CKPT)


def test_tactile_model_reads_only_its_parts_and_matches_the_whole_model(full, tactile) -> None:
    model, stats, info = tactile
    n_parts = sum(1 for k in full.state_dict() if any(k == p or k.startswith(p + ".") for p in PARTS))
    assert info.n_tensors == n_parts and stats is not None
    assert not hasattr(model, "world_model") and not hasattr(model, "action_expert")
    assert isinstance(model.vae.decoder, NotLoaded)
    with pytest.raises(ModelError, match="vae.decoder is not loaded"):
        model.vae.decoder(torch.zeros(1))
    n_full = sum(p.numel() for p in full.parameters())
    assert sum(p.numel() for p in model.parameters()) < 0.35 * n_full
    g = torch.Generator().manual_seed(1)
    fr = torch.randint(0, 256, (2, 5, *LAY.image_hw), dtype=torch.uint8, generator=g)
    z, z_full = model.encode_tactile_frames(fr), full.encode_tactile_frames(fr)
    torch.testing.assert_close(z, z_full, rtol=0, atol=0)
    f = torch.cat([z[1]] * 4 + [z[1].expand(-1, -1, 2, -1, -1)], dim=2)
    pose = torch.linspace(-1, 1, 22)
    torch.testing.assert_close(model.compress(1, f, pose), full.compress(1, f, pose), rtol=0, atol=0)


def test_inference_skips_the_tactile_modules_and_predicts_the_same_chunk(full) -> None:
    part, _, info = load_checkpoint(CKPT, skip=INFERENCE_SKIPS)
    assert isinstance(part.compressor, NotLoaded) and isinstance(part.vae.decoder, NotLoaded)
    assert info.n_tensors < len(full.state_dict())
    with pytest.raises(ModelError, match="compressor is not loaded"):
        part.compressor(torch.zeros(1))
    cfg = full.cfg
    c, (h, w) = cfg.latent_channels, cfg.latent_hw
    g = torch.Generator().manual_seed(2)
    obs = Observation(visual=torch.randn(1, c, 4, h, w, generator=g), tactile=torch.randn(2, c, cfg.t_lat, h, w, generator=g),
                      state=torch.zeros(cfg.action_dim))
    a = ChunkPredictor(part, num_steps=2, seed=3).predict(obs).actions
    b = ChunkPredictor(full, num_steps=2, seed=3).predict(obs).actions
    np.testing.assert_array_equal(a, b)


def test_tactile_compression_memory_per_hand_and_restart(tactile) -> None:
    comp = TactileCompression(tactile[0], LAY, 0.0, 1.0)
    assert comp.future_from_frame
    stacks = [np.full((5, *LAY.image_hw), v, np.uint8) for v in (10, 200)]
    q = np.zeros(2 * comp.n_hand_joints)
    z, ms = comp.compress(stacks, q, 0)
    assert z.shape == (2, tactile[0].cfg.latent_channels, comp.t_lat, *tactile[0].cfg.latent_hw) and ms > 0
    assert np.all(np.isfinite(z)) and not np.allclose(z[0], z[1])
    comp.compress(stacks, q, 60 * P)  # a chunk later: the slot a chunk back (t = 6) is nearest frame 0
    assert comp.memory["left"].stamps_ns() == [0, 0, 0, 60 * P]
    comp.compress(stacks, q, 110 * P)  # targets -52, 2, 56, 110: frames 0, 0, 60, 110
    assert comp.memory["left"].stamps_ns() == [0, 0, 60 * P, 110 * P]
    comp.reset("left")
    comp.compress(stacks, q, 120 * P)
    assert comp.memory["left"].stamps_ns() == [120 * P] * 4
    assert comp.memory["right"].stamps_ns() == [0, 0, 60 * P, 120 * P]  # targets -42, 12, 66, 120


def test_capture_retries_then_refuses_with_the_reason_and_never_repeats_a_capture() -> None:
    sel = CaptureSelector(list(LAY.hands), CaptureParams())
    now = 10_000 * MS
    assert sel.pick(now, final=False) is None
    with pytest.raises(CaptureRefused) as e:
        sel.pick(now, final=True)
    assert e.value.counter == "left.no_data"
    stack = np.zeros((5, *LAY.image_hw), np.uint8)
    sel.push_stack("left", now - 50 * MS, stack)
    sel.push_stack("right", now - 45 * MS, stack)
    with pytest.raises(CaptureRefused) as e:
        sel.pick(now, final=True)
    assert e.value.counter == "no_hand_pose"
    sel.push_joints(now - 48 * MS, np.arange(44.0))
    cap = sel.pick(now, final=True)
    assert cap.t_ns == now - 45 * MS and len(cap.stacks) == 2 and cap.q_hands[3] == 3.0
    sel.done(cap.t_ns)
    assert sel.pick(now, final=False) is None
    with pytest.raises(CaptureRefused) as e:
        sel.pick(now, final=True)
    assert e.value.counter == "no_new_stacks"
    sel.push_stack("left", now - 10 * MS, stack)
    sel.push_stack("right", now - 10 * MS, stack)
    with pytest.raises(CaptureRefused) as e:
        sel.pick(now + 400 * MS, final=True)
    assert e.value.counter == "stale"


def _assembler(**kw) -> ObservationAssembler:
    a = ObservationAssembler(LAY, ObservationParams(**kw))
    return a


def _feed(a: ObservationAssembler, t_end: int, cameras: bool = True) -> None:
    T = np.eye(4)
    for t in range(t_end - 20 * P, t_end + 1, P):
        if cameras:
            a.push_frame("head", t, np.zeros((*LAY.image_hw, 3), np.uint8))
        a.push_joints(t, np.zeros(len(LAY.all_joint_names)))
        for h in LAY.hands:
            a.push_pose(h, t, T)


def test_assembly_waits_for_the_answer_and_for_inputs_in_flight_then_refuses_naming_the_stream() -> None:
    a = _assembler()
    t_obs = 5_000 * P
    z = np.zeros((2, 128, 6, 6, 8), np.float32)
    _feed(a, t_obs - 3 * P)
    a.push_latents(t_obs, z, recv_ns=t_obs + 200 * MS)
    with pytest.raises(ObservationIncomplete, match="tactile_latent: WAITING"):
        a.assemble(request_ns=t_obs + 250 * MS, now_ns=t_obs + 260 * MS)  # answered before the request
    with pytest.raises(ObservationIncomplete) as e:
        a.assemble(request_ns=t_obs + 100 * MS, now_ns=t_obs + 250 * MS)  # camera up to t_obs still in flight
    assert e.value.reason == "WAITING"
    with pytest.raises(ObservationIncomplete) as e:
        a.assemble(request_ns=t_obs + 100 * MS, now_ns=t_obs + 400 * MS)  # waited input_wait_s: refused
    assert (e.value.stream, e.value.reason) == ("camera/head", "NOT_SYNCHRONISED")
    with pytest.raises(ObservationIncomplete, match="WAITING"):  # the refused latents were consumed
        a.assemble(request_ns=t_obs + 100 * MS, now_ns=t_obs + 410 * MS)
    _feed(a, t_obs + 3 * P)
    a.push_latents(t_obs, z, recv_ns=t_obs + 200 * MS)
    obs = a.assemble(request_ns=t_obs + 100 * MS, now_ns=t_obs + 420 * MS)
    assert obs.t_obs == t_obs and obs.latents is z and len(obs.frames) == 1 and obs.q.shape == (len(LAY.all_joint_names),)
    with pytest.raises(ObservationIncomplete, match="STALE"):
        a.push_latents(t_obs, z, recv_ns=t_obs + 200 * MS)
        a.assemble(request_ns=t_obs, now_ns=t_obs + 900 * MS)


def test_gate_one_request_in_flight_timeout_and_the_synchronous_baseline() -> None:
    sched = InferenceScheduler(LAY, SchedulerParams())
    g = RequestGate(LAY, sched, GateParams())
    t = 1_000 * P
    assert g.decide(t) == "request" and g.pending() == t
    assert g.decide(t + 10 * MS) is None                     # in flight
    assert g.decide(t + 1001 * MS) == "timeout" and g.pending() is None
    assert g.decide(t + 1400 * MS) == "request"
    g.start()
    assert g.decide(t + 3000 * MS) is None                   # busy: one inference at a time
    g.finished(t + 1400 * MS, t + 2000 * MS)
    s = RequestGate(LAY, InferenceScheduler(LAY, SchedulerParams()), GateParams(mode="synchronous"))
    assert s.decide(t) == "request"
    s.start()
    s.finished(t, t + 500 * MS)
    end = t + 500 * MS + LAY.chunk_len * P
    assert s.decide(end - MS) is None and s.decide(end) == "request"  # only after the whole chunk played


def test_params_from_dataclasses_name_bad_values() -> None:
    names = [n for n, _, _ in fields_of(SchedulerParams, "scheduler.")]
    assert "scheduler.margin_steps" in names and all(d for _, _, d in fields_of(SchedulerParams))
    assert build(GateParams, {"mode": "synchronous"}).mode == "synchronous"
    with pytest.raises(ParamError, match=r"GateParams.mode: 'sync' is not one of \['async', 'synchronous'\]"):
        build(GateParams, {"mode": "sync"})
    with pytest.raises(ParamError, match="CaptureParams.max_age_s: expected a finite number"):
        build(CaptureParams, {"max_age_s": "x"})
    with pytest.raises(ParamError, match="unknown parameter"):
        build(CaptureParams, {"max_age": 1.0})
    with pytest.raises(ParamError, match="scheduler.margin_steps: expected an integer"):
        build(SchedulerParams, {"scheduler.margin_steps": 1.5}, "scheduler.")
    assert dataclasses.asdict(ObservationParams())["cameras"] == ["head"]


def test_hand_latents_travel_as_one_image() -> None:
    z = np.random.default_rng(0).standard_normal((2, 128, 6, 6, 8)).astype(np.float32)
    msg = ma.hand_latents_to_image(z, 123, frame_id="tactile_latent")
    np.testing.assert_array_equal(ma.image_to_hand_latents(msg, 2, 6), z)
    with pytest.raises(ma.ImageFormatError, match="not 5 hands"):
        ma.image_to_hand_latents(msg, 5, 6)


# ---- vision-only (tactile_mode none): no latents to wait for, a tactile input refused -------------------------
def test_vision_only_assembly_takes_the_camera_stamp_and_still_refuses_stale_or_missing_inputs() -> None:
    a = ObservationAssembler(LAY, ObservationParams(), tactile=False)
    t = 5_000 * P
    with pytest.raises(ObservationIncomplete, match="tactile_latent: NOT_USED"):
        a.push_latents(t, np.zeros((2, 128, 6, 6, 8), np.float32), recv_ns=t)
    with pytest.raises(ObservationIncomplete, match="camera/head: WAITING"):  # nothing yet, within input_wait_s
        a.assemble(request_ns=t, now_ns=t + 10 * MS)
    with pytest.raises(ObservationIncomplete, match="camera/head: NO_DATA"):
        a.assemble(request_ns=t, now_ns=t + 200 * MS)
    _feed(a, t)
    obs = a.assemble(request_ns=t + 5 * MS, now_ns=t + 10 * MS)  # no compressor round trip: at once
    assert obs.t_obs == t and obs.latents is None and len(obs.frames) == 1 and obs.latents_recv_ns == t + 10 * MS
    # the same frames never make two observations: wait for a newer one, then refuse naming the camera
    with pytest.raises(ObservationIncomplete, match="camera/head: WAITING"):
        a.assemble(request_ns=t + 20 * MS, now_ns=t + 30 * MS)
    with pytest.raises(ObservationIncomplete, match="camera/head: NO_NEW_FRAME"):
        a.assemble(request_ns=t + 20 * MS, now_ns=t + 200 * MS)
    # a camera frame without its joint state: waited for, then refused as with touch
    a.push_frame("head", t + 2 * P, np.zeros((*LAY.image_hw, 3), np.uint8))  # 2 periods > sync_tol_s after the joints
    with pytest.raises(ObservationIncomplete, match="joint_states: WAITING"):
        a.assemble(request_ns=t + 2 * P, now_ns=t + 2 * P + 10 * MS)
    with pytest.raises(ObservationIncomplete) as e:
        a.assemble(request_ns=t + 2 * P, now_ns=t + 2 * P + 200 * MS)
    assert (e.value.stream, e.value.reason) == ("joint_states", "NOT_SYNCHRONISED")
    # a camera stream that stopped: STALE, every time it is asked
    _feed(a, t + 3 * P)
    for _ in range(2):
        with pytest.raises(ObservationIncomplete, match="observation: STALE"):
            a.assemble(request_ns=t + 900 * MS, now_ns=t + 1000 * MS)


def test_vision_only_policy_infers_without_latents_and_refuses_them(tmp_path) -> None:
    import yaml

    from dextacwam_ros.model import load_model_config
    from dextacwam_ros.model.errors import ObservationError
    from dextacwam_ros.policy.chunk_policy import ChunkPolicy, PolicyParams
    from dextacwam_ros.policy.observation import RawObservation

    cfg_path = tmp_path / "model_micro_vision_only.yaml"
    cfg_path.write_text(yaml.safe_dump(load_model_config("micro").replace(tactile_mode="none").to_dict()))
    pol = ChunkPolicy(LAY, PolicyParams(num_steps=2, warmup_runs=1),
                      ModelSource(model_config=str(cfg_path), checkpoint="none", dtype="float32"), ["head"])
    assert not pol.has_tactile and pol.model.compressor is None
    assert len(pol.warm_up()) == 1
    T = {h: np.eye(4) for h in LAY.hands}
    raw = RawObservation(10 * P, None, [np.zeros((*LAY.image_hw, 3), np.uint8)], np.zeros(len(LAY.all_joint_names)),
                         T, 10 * P)
    out = pol.infer(raw, 10 * P)
    assert out.chunk.rel_T.shape[0] == LAY.chunk_len and np.isfinite(out.chunk.hand_targets).all()
    raw.latents = np.zeros((2, 128, 6, 6, 8), np.float32)
    with pytest.raises(ObservationError, match="no tactile views"):
        pol.infer(raw, 11 * P)
