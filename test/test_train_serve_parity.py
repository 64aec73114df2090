"""Train/serve parity: the model inputs the deployed policy builds for an observation at frame t vs the stage-3
training window (the "clean_deploy" latent cache) of the same episode and anchor t.

Training side, as `dextacwam-train-recipe` runs it: a recorder bag -> `build_dataset` -> `stages.build_latent_cache`
(-> `window_latents`) -> `stages.LatentWindows` ("clean_deploy" [V, C, T_lat, h, w] float16, "state_token" [226]).

Deployment side, ROS-free, through the library calls the nodes make, fed the same bag's messages in log order up to
the observation's stamp: camera_node (`image_to_rgb`, `core.preprocess.to_model_image`), tactile_node
(`tactile_to_model`, `HandHealth`, `HandAssembler`, the 8UC5 stack message), compressor_node (`CaptureSelector`,
`policy.tactile.load_compression`, `TactileCompression.compress`, the 32FC latent message), inference_node
(`ObservationAssembler.assemble`, `ChunkPolicy.infer` -> the `model.Observation` that `ChunkPredictor.predict`
takes; `DexTacWAM.observation_latents` turns it into the clean latents the world model sees). One request per
chunk (every 54 frames from frame 0): the anchors of the stride-54 cache, where the deployment memory window
(core.memory.MemoryWindow) picks the training's memory frames t - 162, t - 108, t - 54, t exactly.

The weights are a seeded micro model (parity needs no training), written with `save_checkpoint` (float32), so the
first tests compare code paths only; the dtype tests then load it the other ways a deployment does.

Tolerance: the cache stores float16. Round-to-nearest to float16 is off by at most 2^-11 relative (normal range);
the bound used, |deploy - cache| <= 2^-10 |cache| + 2^-14, doubles that for float32 op-order noise and floors it
at the smallest normal float16. Observed at anchor 0: the deployment values rounded to float16 equal the cache bit for
bit (max |d| 4.8e-4, at |z| 1.02, within half a float16 ulp).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import torch

import msg_adapters as ma
from dextacwam_ros.bagio import open_bag
from dextacwam_ros.core.preprocess import tactile_to_model, to_model_image
from dextacwam_ros.core.sync import HandAssembler
from dextacwam_ros.core.tactile_health import HandHealth, HealthParamsS, TactileIngestParams
from dextacwam_ros.dataset import BuildParams, DatasetStore, build_dataset, memory_indices
from dextacwam_ros.layout import load_layout
from dextacwam_ros.model import build_model, load_model_config
from dextacwam_ros.model.checkpoint import save_checkpoint
from dextacwam_ros.policy import tactile as policy_tactile
from dextacwam_ros.policy.capture import CaptureParams, CaptureSelector
from dextacwam_ros.policy.chunk_policy import ChunkPolicy, PolicyParams
from dextacwam_ros.policy.loading import ModelSource
from dextacwam_ros.policy.observation import ObservationAssembler, ObservationParams
from dextacwam_ros.policy.tactile import load_compression
from dextacwam_ros.recorder.episode import make_episode_bag
from dextacwam_ros.train import stages as st
from dextacwam_ros.train.recipe import save_shipped

CHUNK = 54
ANCHORS = (0, 54, 108)  # the stride-54 cache of a 165-frame episode: one request per chunk from frame 0
CAMERAS = ["head"]
TS = ma.default_typestore()


def shortcut_checked(model: Any, layout: Any) -> tuple[bool, float]:
    """TactileCompression's start-up check (the 9-frame clip of a repeated frame = that frame's latent: a property of
    the causal VAE, ~4e-6 here), run for real by every fp32 deployment; the dtype tests skip its cost."""
    return True, 0.0


def fp16_excess(dep: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """|dep - ref| beyond the float16 bound (module docstring); > 0 where they differ."""
    ref = ref.float()
    return (dep.float() - ref).abs() - (2.0**-10 * ref.abs() + 2.0**-14)


def slot_report(dep: torch.Tensor, ref: torch.Tensor, views: list[str], label: str) -> list[str]:
    """One line per (view, slot) of [V, C, T, h, w] tensors whose values differ beyond the float16 bound."""
    out = []
    for v, name in enumerate(views):
        for j in range(ref.shape[2]):
            d, r = dep[v, :, j].float(), ref[v, :, j].float()
            bad = int((fp16_excess(d, r) > 0).sum())
            if bad:
                out.append(f"{label} {name} slot {j}: {bad}/{r.numel()} values off, max |d| {float((d - r).abs().max()):.4f}, "
                           f"rel L2 {float((d - r).norm() / r.norm().clamp_min(1e-12)):.3f} (max |z| {float(r.abs().max()):.3f})")
    return out


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """One intra-op thread: on a shared 2-core machine two threads spin against each other (the bf16 attention took
    40 s instead of 0.6 s). Both sides of every comparison run in this process, with the same setting."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def world(one_torch_thread, tmp_path_factory) -> dict[str, Any]:
    """Bag, dataset, seeded micro model, the stage-3 latent cache and the decoded bag messages."""
    root = tmp_path_factory.mktemp("parity")
    lay = load_layout()
    n_frames = ANCHORS[-1] + CHUNK + 3
    make_episode_bag(root / "bag", task="handover_touch", duration_s=n_frames / lay.rate_hz, seed=7001, camera_hw=(48, 64))
    build_dataset([root / "bag"], root / "ds", BuildParams(cameras=tuple(CAMERAS), val_fraction=0.0, flow=False), progress=False)
    store = DatasetStore(root / "ds")
    cfg = load_model_config("micro")
    model = build_model(cfg, seed=3)
    stats = st.norm_stats(store)
    cache = st.LatentWindows(st.build_latent_cache(model, store, root / "train.safetensors", "train", CHUNK, progress=False))
    assert cache.t["anchor"].tolist() == [[0, t] for t in ANCHORS]
    save_checkpoint(root / "fp32.safetensors", model, stats)
    save_shipped(root / "shipped.safetensors", model, stats, {})  # what the recipe ships (bf16 trained parts)
    # The bag's messages, each through the node's stateless conversion (the stateful steps run in `deploy`).
    tactile = {topic: hf for hf, topic in lay.tactile_topics().items()}
    camera = {lay.topic("camera_raw", view=v): v for v in CAMERAS}
    pose = {lay.topic("ee_pose", hand=h): h for h in lay.hands}
    joints = lay.topic("joint_states")
    events = []
    with open_bag(root / "bag") as bag:
        for m in bag.messages(set(tactile) | set(camera) | set(pose) | {joints}):
            msg = m.decode()
            t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if m.topic in camera:  # camera_node -> /dextacwam/vision/<view> rgb8 (inference_node reads it back)
                events.append((t, "camera", camera[m.topic], to_model_image(ma.image_to_rgb(msg, m.topic), lay.image_hw)))
            elif m.topic in tactile:
                events.append((t, "finger", tactile[m.topic], tactile_to_model(ma.image_to_array(msg), lay.image_hw)))
            elif m.topic in pose:
                events.append((t, "pose", pose[m.topic], ma.pose_to_matrix(msg)))
            else:
                events.append((t, "joints", None, (ma.joint_state_to_vector(msg, lay.all_joint_names),
                                                   ma.joint_state_to_vector(msg, lay.hand_joint_names))))
    return {"root": root, "lay": lay, "cfg": cfg, "store": store, "cache": cache, "events": events,
            "stamps": np.asarray(store.episode(0).array("stamp_ns"))}


def deploy(world: dict[str, Any], checkpoint: str, dtype: str, anchors: tuple[int, ...]) -> dict[int, dict[str, Any]]:
    """Replay the bag through fresh deployment objects; per anchor the model Observation's tensors and memory frames.

    ChunkPolicy.infer builds the Observation and hands it to predict_chunk; that call is replaced by a stub that
    keeps the Observation (the world-model pass and the action steps consume the inputs, they do not build them).
    The compressor's warm_up is left out: it passes t_ns None, which never touches the memory windows."""
    lay, cfg, stamps = world["lay"], world["cfg"], world["stamps"]
    src = ModelSource(model_config="micro", checkpoint=str(world["root"] / checkpoint), dtype=dtype)
    comp, _ = load_compression(src, lay)  # compressor_node._load
    assert comp.future_from_frame, f"the 9-frame future clip is not the repeated frame (error {comp.future_error})"
    captures = CaptureSelector(list(lay.hands), CaptureParams())
    # tactile_node
    health = {h: HandHealth(lay.fingers, HealthParamsS().to_params()) for h in lay.hands}
    hands = {h: HandAssembler(lay.fingers, capacity=6) for h in lay.hands}
    last_pub = dict.fromkeys(lay.hands, -1)
    sync_tol = int(TactileIngestParams().finger_sync_tol_s * 1e9)
    # inference_node (InferenceServer.load: ChunkPolicy; warm-up does not touch the memory window)
    policy = ChunkPolicy(lay, PolicyParams(num_steps=1, warmup_runs=0), src, CAMERAS)
    policy.predict_chunk = lambda model_obs, *a, **k: SimpleNamespace(model_obs=model_obs, timings_ms={})
    inputs = ObservationAssembler(lay, ObservationParams(cameras=CAMERAS), tactile=policy.has_tactile)

    def frame_of(stamps_ns: list[int]) -> list[int]:
        idx = np.searchsorted(stamps, stamps_ns)
        assert np.array_equal(stamps[idx], stamps_ns)
        return idx.tolist()

    out, i, events = {}, 0, world["events"]
    for t in anchors:
        t_obs = int(stamps[t])
        while i < len(events) and events[i][0] <= t_obs:  # everything stamped up to t_obs has arrived
            ts, kind, key, val = events[i]
            i += 1
            if kind == "camera":
                inputs.push_frame(key, ts, val)
            elif kind == "pose":
                inputs.push_pose(key, ts, val)
            elif kind == "joints":
                inputs.push_joints(ts, val[0])
                captures.push_joints(ts, val[1])
            else:  # TactileNode._handle
                h, f = key
                use, _ = health[h].update(f, ts, val)
                if use is None or hands[h].push(f, ts, use) != "ok":
                    continue
                got = hands[h].assemble(ts, sync_tol)
                if not got.ok or min(got.stamps_ns) <= last_pub[h]:
                    continue
                last_pub[h] = max(got.stamps_ns)
                msg = ma.fingers_to_image(np.stack(got.frames), last_pub[h], types=TS)
                captures.push_stack(h, last_pub[h], ma.image_to_fingers(msg, len(lay.fingers)))  # CompressorNode._on_stack
        request = t_obs + 1_000_000
        cap = captures.pick(request + 1_000_000, final=True)  # CompressorNode._answer
        assert cap.t_ns == t_obs
        z, _ = comp.compress(cap.stacks, cap.q_hands, cap.t_ns)
        captures.done(cap.t_ns)
        msg = ma.hand_latents_to_image(z, cap.t_ns, frame_id="tactile_latent", types=TS)
        z = ma.image_to_hand_latents(msg, len(lay.hands), int(cfg.t_lat), "tactile_latent")  # InferenceNode._on_latents
        recv = request + 2_000_000
        inputs.push_latents(cap.t_ns, z, recv)
        obs = inputs.assemble(request, recv + 1_000_000)  # InferenceServer.serve
        assert obs.t_obs == t_obs
        mo = policy.infer(obs, recv + 2_000_000).model_obs
        o = mo.validated(cfg)
        clean = policy.model.observation_latents(o.visual[None].float(), o.tactile[None].float())[0]  # ChunkPredictor._inputs
        out[t] = {"clean": clean, "state": o.state.float(), "task": o.task,
                  "visual_frames": frame_of(policy.memory.stamps_ns()),
                  "tactile_frames": {h: frame_of(comp.memory[h].stamps_ns()) for h in lay.hands}}
    return out


@pytest.fixture(scope="module")
def fp32_deploy(world) -> dict[int, dict[str, Any]]:
    return deploy(world, "fp32.safetensors", "float32", ANCHORS)


def views(world: dict[str, Any]) -> list[str]:
    return [f"camera/{v}" for v in CAMERAS] + [f"tactile/{h}" for h in world["lay"].hands]


def train_row(world: dict[str, Any], t: int) -> tuple[torch.Tensor, torch.Tensor]:
    k = ANCHORS.index(t)
    return world["cache"].t["clean_deploy"][k], world["cache"].t["state_token"][k]


def test_first_window_every_input_matches(world, fp32_deploy) -> None:
    """Anchor 0 (every memory slot is frame 0 on both sides): camera memory, the zero camera future, both hands'
    compressed latents (memory + current-frame future slots), the state token and the task agree within float16."""
    clean, token = train_row(world, 0)
    d = fp32_deploy[0]
    assert d["clean"].shape == clean.shape
    assert slot_report(d["clean"], clean, views(world), "t=0") == []
    assert float(clean[: len(CAMERAS), :, world["cfg"].memory_frames:].abs().max()) == 0.0
    assert float(d["clean"][: len(CAMERAS), :, world["cfg"].memory_frames:].abs().max()) == 0.0
    assert float(fp16_excess(d["state"], token).max()) <= 0
    assert d["task"] == 0  # stage3_loss: model.task_tokens(0); PolicyParams.task_id default 0


@pytest.mark.parametrize("t", ANCHORS)
def test_state_token_matches_at_every_anchor(world, fp32_deploy, t) -> None:
    """state_token_row(state at t) normalised with the checkpoint's stats = the cached token (joints by name, EE
    poses interpolated at t_obs)."""
    _, token = train_row(world, t)
    torch.testing.assert_close(fp32_deploy[t]["state"], token.float(), rtol=0, atol=1e-6)


def test_later_windows_memory_slots_match(world, fp32_deploy) -> None:
    lines = []
    spec = world["store"].window_spec
    for t in ANCHORS[1:]:
        clean, _ = train_row(world, t)
        d = fp32_deploy[t]
        want = memory_indices(t, spec).tolist()
        if d["visual_frames"] != want or any(f != want for f in d["tactile_frames"].values()):
            lines.append(f"t={t}: training memory frames {want}, deployment camera {d['visual_frames']}, "
                         f"tactile {d['tactile_frames']}")
        lines += slot_report(d["clean"], clean, views(world), f"t={t}")
    assert not lines, "deployment inputs differ from the stage-3 window:\n" + "\n".join(lines)


def deploy_first_window(world: dict[str, Any], checkpoint: str, dtype: str) -> torch.Tensor:
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(policy_tactile, "future_is_repeated_frame", shortcut_checked)
        return deploy(world, checkpoint, dtype, (0,))[0]["clean"]


@pytest.fixture(scope="module")
def shipped_first_window(world) -> torch.Tensor:
    """Anchor 0 from the checkpoint the recipe ships (save_shipped: the frozen encoders float32), float32 compute."""
    return deploy_first_window(world, "shipped.safetensors", "float32")


@pytest.fixture(scope="module")
def bf16_first_window(world) -> torch.Tensor:
    """Anchor 0 from the float32 checkpoint with ModelSource.dtype bfloat16 (what 'auto' picks on CUDA and on CPUs
    with native bf16; float32 on this AVX2 machine)."""
    return deploy_first_window(world, "fp32.safetensors", "bfloat16")


def test_shipped_checkpoint_first_window_matches(world, shipped_first_window) -> None:
    clean, _ = train_row(world, 0)
    lines = slot_report(shipped_first_window, clean, views(world), "t=0 shipped checkpoint")
    assert not lines, "\n".join(lines)


def test_bf16_compute_leaves_the_camera_latents_unchanged(world, bf16_first_window) -> None:
    """The VAE stays float32 whatever ModelSource.dtype says (DexTacWAM.set_compute_dtype, load_tactile_model)."""
    clean, _ = train_row(world, 0)
    v = len(CAMERAS)
    assert slot_report(bf16_first_window[:v], clean[:v], views(world)[:v], "t=0 bf16 compute") == []


def test_bf16_compute_tactile_latents_match(world, bf16_first_window) -> None:
    """The compressor computes in float32 under ModelSource.dtype bfloat16, as build_latent_cache compressed."""
    clean, _ = train_row(world, 0)
    v = len(CAMERAS)
    lines = slot_report(bf16_first_window[v:], clean[v:], views(world)[v:], "t=0 bf16 compute")
    assert not lines, "\n".join(lines)
