"""Shapes through every stage of DexTacWAM, the compressor's init identity and observation validation."""

from __future__ import annotations

import pytest
import torch

from dextacwam_ros.layout import load_layout
from dextacwam_ros.model import (
    COMPRESSOR_VARIANTS,
    ModelConfigError,
    Observation,
    ObservationError,
    build_model,
    load_model_config,
)
from dextacwam_ros.model.compressor import stage1_loss


@pytest.fixture(scope="module")
def tiny():
    cfg = load_model_config("tiny")
    return cfg, build_model(cfg, seed=0)


def _obs(cfg, **over):
    h, w = cfg.latent_hw
    g = torch.Generator().manual_seed(0)
    d = dict(
        visual=torch.randn(cfg.num_visual_views, 128, cfg.memory_frames, h, w, generator=g),
        tactile=torch.randn(cfg.num_tactile_views, 128, cfg.t_lat, h, w, generator=g),
        state=torch.zeros(cfg.state_dim),
        task=0,
    )
    d.update(over)
    return Observation(**d)


def test_configs_keep_the_paper_structure():
    lay = load_layout()
    for name in ("tiny", "paper", "micro"):
        cfg = load_model_config(name)
        assert cfg.image_hw == (192, 256)
        assert cfg.latent_channels == 128 and cfg.latent_hw == (6, 8)
        assert cfg.memory_frames == 4 and cfg.video_chunk_frames == 9
        assert cfg.t_lat == 6 and cfg.t_future == 2
        assert cfg.tokens_per_view == 288
        assert cfg.action_chunk == lay.chunk_len == 54
        assert cfg.action_dim == lay.action.width == 226 and cfg.state_dim == lay.state.width == 90
    paper = load_model_config("paper")
    assert (paper.dit.num_layers, paper.dit.heads, paper.dit.head_dim) == (28, 32, 64)


def test_config_errors_name_the_field(tmp_path):
    with pytest.raises(ModelConfigError, match="no file"):
        load_model_config("does_not_exist")
    p = tmp_path / "bad.yaml"
    p.write_text("name: x\ndit: {num_layerz: 3}\n")
    with pytest.raises(ModelConfigError, match="num_layerz"):
        load_model_config(p)
    p.write_text("name: x\ncompressor: {variant: fancy}\n")
    with pytest.raises(ModelConfigError, match="compressor.variant"):
        load_model_config(p)
    with pytest.raises(ModelConfigError, match="action width 128 < action_dim 226"):
        load_model_config("tiny").replace(action={"width": 128})


def test_encoders_shapes_one_slot_per_memory_frame_two_per_future_clip(tiny):
    cfg, m = tiny
    frames = torch.randint(0, 256, (3, 192, 256, 3), dtype=torch.uint8)
    assert m.encode_visual(frames).shape == (3, 128, 1, 6, 8)
    fingers = torch.randint(0, 256, (2, 5, 192, 256), dtype=torch.uint8)
    assert m.encode_tactile_frames(fingers).shape == (2, 5, 128, 1, 6, 8)
    fut = m.encode_tactile_future(fingers[0])
    assert fut.shape == (5, 128, 2, 6, 8)
    assert torch.isfinite(fut).all()
    assert not any(p.requires_grad for p in m.vae.parameters())  # frozen


def test_encoders_refuse_wrong_dtype_and_shape(tiny):
    _, m = tiny
    with pytest.raises(ObservationError, match=r"frames_u8: dtype torch.float32; expected torch.uint8"):
        m.encode_visual(torch.zeros(1, 192, 256, 3))
    with pytest.raises(ObservationError, match=r"frames_u8: shape \[1, 3, 192, 256\]; expected \['N', 192, 256, 3\]"):
        m.encode_visual(torch.zeros(1, 3, 192, 256, dtype=torch.uint8))
    with pytest.raises(ObservationError, match=r"fing_u8: shape \[4, 192, 256\]; expected \[5, 192, 256\]"):
        m.encode_tactile_future(torch.zeros(4, 192, 256, dtype=torch.uint8))


@pytest.mark.parametrize("adapter", ["per_finger", "shared"])
def test_gray_to_rgb_is_an_exact_3x_repeat(tiny, adapter):
    cfg, _ = tiny
    m = build_model(cfg.replace(tactile_adapter=adapter), seed=0)
    assert m.gray_to_rgb.proj.weight.shape[0] == (15 if adapter == "per_finger" else 3)
    gray = torch.rand(4, 5, 192, 256) * 2 - 1
    assert torch.equal(m.gray_to_rgb(gray), gray[:, :, None].expand(4, 5, 3, 192, 256))
    # Each finger slot has its own adapter: changing finger 2's weights touches finger 2 only.
    if adapter == "per_finger":
        with torch.no_grad():
            m.gray_to_rgb.proj.weight[6:9] *= 2.0
        out = m.gray_to_rgb(gray)
        assert torch.equal(out[:, [0, 1, 3, 4]], gray[:, [0, 1, 3, 4], None].expand(4, 4, 3, 192, 256))
        assert torch.equal(out[:, 2], 2.0 * gray[:, 2, None].expand(4, 3, 192, 256))


@pytest.mark.parametrize("variant", sorted(COMPRESSOR_VARIANTS))
def test_compressor_at_init_is_the_plain_finger_mean(tiny, variant):
    cfg, _ = tiny
    m = build_model(cfg.replace(compressor={"variant": variant}), seed=3)
    fingers = torch.randn(5, 128, cfg.t_lat, 6, 8)
    pose = torch.randn(cfg.t_lat, cfg.hand_pose_dim)
    for hand in (0, 1):
        out = m.compress(hand, fingers, pose)
        assert out.shape == (128, cfg.t_lat, 6, 8)
        torch.testing.assert_close(out, fingers.mean(0), rtol=0, atol=1e-6)
    # The gains are what keep it at the mean: opening them changes the output.
    with torch.no_grad():
        m.compressor.alpha.fill_(1.0)
    assert (m.compress(0, fingers, pose) - fingers.mean(0)).abs().max() > 1e-3


def test_compressor_variants_have_the_ablation_parts(tiny):
    cfg, _ = tiny
    parts = {}
    for v in COMPRESSOR_VARIANTS:
        c = build_model(cfg.replace(compressor={"variant": v}), seed=0).compressor
        parts[v] = (c.pool_attn is not None, c.pose_encoder is not None, c.refine is not None, c.finger_embed is not None)
    assert parts["cross_attn"] == (True, False, False, True)
    assert parts["self_attn"] == (False, False, False, True)
    assert parts["self_attn_pose"] == (False, True, False, True)
    assert parts["self_attn_temporal"] == (False, False, True, True)
    assert parts["full"] == (False, True, True, True)
    assert parts["full_no_finger_id"] == (False, True, True, False)


def test_pose_and_refinement_gates_are_live_once_opened(tiny):
    cfg, _ = tiny
    m = build_model(cfg, seed=1)
    fingers = torch.randn(5, 128, cfg.t_lat, 6, 8)
    pose = torch.randn(cfg.t_lat, cfg.hand_pose_dim)
    with torch.no_grad():
        m.compressor.alpha.fill_(1.0)
        m.compressor.alpha_pose.fill_(1.0)
        m.compressor.alpha_time.fill_(1.0)
    a = m.compress(0, fingers, pose)
    b = m.compress(0, fingers, -pose)
    assert (a - b).abs().max() > 1e-4  # pose reaches the output
    # Temporal refinement couples slots: changing only the last slot changes the first.
    f2 = fingers.clone()
    f2[:, :, -1] += torch.randn_like(f2[:, :, -1])
    assert (m.compress(0, f2, pose)[:, 0] - a[:, 0]).abs().max() > 1e-4


def test_stage1_flow_heads_and_loss(tiny):
    cfg, m = tiny
    comp = m.compressor.train()
    fingers = torch.randn(2, 5, 128, cfg.t_lat, 6, 8)
    target = torch.randn(2, 5, 3, cfg.t_lat, 24, 32)
    out = stage1_loss(comp, fingers, torch.tensor([0, 1]), torch.randn(2, cfg.t_lat, 22), target)
    assert comp.flow_pre(fingers).shape == target.shape
    assert torch.isfinite(out["total"])
    out["total"].backward()
    assert comp.alpha.grad is not None and comp.alpha.grad.abs() > 0
    comp.zero_grad()
    comp.eval()


@pytest.mark.parametrize(
    ("visual_views", "mode", "tokens"),
    [(1, "compressed", 864), (1, "uncompressed", 3168), (3, "compressed", 1440)],
)
def test_world_model_token_counts(tiny, visual_views, mode, tokens):
    cfg, _ = tiny
    c = cfg.replace(num_visual_views=visual_views, tactile_mode=mode)
    m = build_model(c, seed=0)
    assert c.num_views * c.tokens_per_view == tokens
    clean = torch.randn(1, c.num_views, 128, c.t_lat, 6, 8)
    noise = torch.randn(1, c.num_views, 128, c.t_future, 6, 8)
    lat, ts = m.noised_latents(clean, noise, 1.0)
    assert ts.shape == (1, c.num_views, 6)
    assert torch.all(ts[..., :4] == 0) and torch.all(ts[..., 4:] == 1000.0)  # memory clean, futures at sigma 1
    with torch.no_grad():
        vel, hidden = m.world_model(lat, ts, m.task_tokens(0))
    assert vel.shape == lat.shape
    assert len(hidden) == c.dit.num_layers
    assert all(h.shape == (1, tokens, c.dit.inner_dim) for h in hidden)


def test_block_zero_attends_jointly_across_views(tiny):
    cfg, m = tiny
    clean = torch.randn(1, cfg.num_views, 128, 6, 6, 8)
    noise = torch.randn(1, cfg.num_views, 128, 2, 6, 8)
    lat, ts = m.noised_latents(clean, noise, 0.5)
    lat2 = lat.clone()
    lat2[:, -1] += torch.randn_like(lat2[:, -1])  # change only the last (tactile) view
    text = m.task_tokens(0)
    with torch.no_grad():
        _, h1 = m.world_model(lat, ts, text)
        _, h2 = m.world_model(lat2, ts, text)
    n0 = cfg.tokens_per_view  # tokens of view 0
    assert (h1[0][:, :n0] - h2[0][:, :n0]).abs().max() > 1e-5  # block 0 attends across views


def test_observation_validation_names_field_and_shape(tiny):
    cfg, _ = tiny
    _obs(cfg).validated(cfg)
    cases = [
        (dict(visual=torch.zeros(3, 128, 3, 6, 8)), r"visual: shape \[3, 128, 3, 6, 8\]; expected \[3, 128, 4, 6, 8\]"),
        (dict(tactile=torch.zeros(1, 128, 6, 6, 8)), r"tactile: shape \[1, 128, 6, 6, 8\]; expected \[2, 128, 6, 6, 8\]"),
        (dict(tactile=None), r"tactile: missing; expected float tensor of shape \[2, 128, 6, 6, 8\]"),
        (dict(visual=torch.zeros(3, 128, 4, 6, 8, dtype=torch.uint8)), r"visual: dtype torch.uint8; expected a float"),
        (dict(state=torch.full((90,), float("nan"))), r"state: 90 non-finite value\(s\)"),
        (dict(state=torch.zeros(45)), r"state: shape \[45\]; expected \[90\]"),
        (dict(task=99), r"task: id 99 out of range \[0, 8\)"),
        (dict(task=torch.zeros(4, 7)), r"task: shape \[4, 7\]; expected \[4, 64\]"),
    ]
    for over, msg in cases:
        with pytest.raises(ObservationError, match=msg):
            _obs(cfg, **over).validated(cfg)


def test_precomputed_text_embedding_is_accepted(tiny):
    cfg, m = tiny
    o = _obs(cfg, task=torch.randn(7, cfg.dit.caption_channels)).validated(cfg)
    assert m.task_tokens(o.task).shape == (1, 7, cfg.dit.caption_channels)


def test_compress_refuses_bad_inputs(tiny):
    cfg, m = tiny
    z = torch.randn(5, 128, cfg.t_lat, 6, 8)
    with pytest.raises(ObservationError, match=r"hand: 2; expected 0 \(left\) .. 1"):
        m.compress(2, z, None)
    with pytest.raises(ObservationError, match=r"finger_latents: shape \[4, 128, 6, 6, 8\]; expected \[5, 128, 6, 6, 8\]"):
        m.compress(0, z[:4], None)
    with pytest.raises(ObservationError, match=r"finger_latents: T=7; expected 1..6"):
        m.compress(0, torch.randn(5, 128, 7, 6, 8), None)
    with pytest.raises(ObservationError, match=r"hand_pose: shape \[21\]; expected \[22\]"):
        m.compress(0, z, torch.zeros(21))
    assert m.compress(1, z[:, :, :1], torch.zeros(22)).shape == (128, 1, 6, 8)  # one memory slot alone


def test_observed_tactile_futures_are_clean_inputs(tiny):
    cfg, _ = tiny
    m = build_model(cfg.replace(dit={"tactile_future_input": "observed"}), seed=0)
    clean = torch.randn(1, cfg.num_views, 128, 6, 6, 8)
    lat, ts = m.noised_latents(clean, torch.randn(1, cfg.num_views, 128, 2, 6, 8), 1.0)
    vv = cfg.num_visual_views
    assert torch.all(ts[:, :vv, 4:] == 1000.0) and torch.all(ts[:, vv:] == 0)
    assert torch.equal(lat[:, vv:], clean[:, vv:])


def test_stage1_gradient_reaches_the_gray_to_rgb_adapter_not_the_vae(tiny):
    cfg, _ = tiny
    m = build_model(cfg.replace(vae={"block_out_channels": [8, 8, 8, 8]}), seed=0).train()
    gray = torch.rand(1, 5, 9, 192, 256) * 2 - 1
    z = m.tactile_latents(gray)
    assert z.shape == (1, 5, 128, 2, 6, 8)
    # Same maths as the no-grad deployment encoder on a repeated uint8 frame.
    u8 = torch.randint(0, 256, (5, 192, 256), dtype=torch.uint8)
    clip = (u8.float() / 127.5 - 1)[None, :, None].expand(1, 5, 9, 192, 256)
    with torch.no_grad():
        torch.testing.assert_close(m.tactile_latents(clip)[0], m.encode_tactile_future(u8), rtol=1e-5, atol=1e-5)
    fingers = torch.cat([m.tactile_latents(gray[:, :, :1]).expand(-1, -1, -1, 4, -1, -1), z], dim=3)
    out = stage1_loss(m.compressor, fingers, 0, None, torch.randn(1, 5, 3, cfg.t_lat, 24, 32))
    out["total"].backward()
    assert m.gray_to_rgb.proj.weight.grad is not None and m.gray_to_rgb.proj.weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in m.vae.parameters())
