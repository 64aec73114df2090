"""Shapes through every stage of DexTacWAM, the compressor (init identity, variants, flow heads, stage-1 loss)
and observation validation."""

from __future__ import annotations

import pytest
import torch

from dextacwam_ros.layout import load_layout
from dextacwam_ros.model import (
    COMPRESSOR_VARIANTS,
    ModelConfig,
    ModelConfigError,
    Observation,
    ObservationError,
    build_model,
    load_model_config,
)
from dextacwam_ros.model.compressor import (
    TactileCompressor,
    contact_counts,
    contact_metrics,
    flow_loss,
    flow_time_steps,
    stage1_loss,
)
from dextacwam_ros.model.vae import GrayToRGB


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
        state=torch.zeros(cfg.action_dim),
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
    with pytest.raises(ModelConfigError, match=r"action.heads x action.head_dim = 128 < action_dim 226"):
        load_model_config("tiny").replace(action={"heads": 4})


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


def test_encoding_in_smaller_vae_passes_gives_the_same_latents(tiny):
    """frames_per_pass / fingers_per_pass only bound the activation memory: every frame and clip is
    encoded alone by the VAE either way, so the latents agree with the all-at-once pass."""
    cfg, m = tiny
    g = torch.Generator().manual_seed(3)
    fingers = torch.randint(0, 256, (2, 5, 192, 256), dtype=torch.uint8, generator=g)
    with torch.inference_mode():
        whole = m.encode_tactile_frames(fingers)
        for k in (1, 3):
            torch.testing.assert_close(m.encode_tactile_frames(fingers, frames_per_pass=k), whole, rtol=1e-4, atol=1e-5)
        fut = m.encode_tactile_future(fingers[1])
        torch.testing.assert_close(m.encode_tactile_future(fingers[1], fingers_per_pass=2), fut, rtol=1e-4, atol=1e-5)
    assert not torch.equal(whole[0], whole[1])  # distinct inputs: the comparison is not of constants


def test_encoders_refuse_wrong_dtype_and_shape(tiny):
    _, m = tiny
    with pytest.raises(ObservationError, match=r"frames_u8: dtype torch.float32; expected torch.uint8"):
        m.encode_visual(torch.zeros(1, 192, 256, 3))
    with pytest.raises(ObservationError, match=r"frames_u8: shape \[1, 3, 192, 256\]; expected \['N', 192, 256, 3\]"):
        m.encode_visual(torch.zeros(1, 3, 192, 256, dtype=torch.uint8))
    with pytest.raises(ObservationError, match=r"fing_u8: shape \[4, 192, 256\]; expected \[5, 192, 256\]"):
        m.encode_tactile_future(torch.zeros(4, 192, 256, dtype=torch.uint8))


def _compressor(cfg, seed: int = 0, **changes) -> TactileCompressor:
    """The compressor alone (no world model), seeded, in eval mode; changes go to cfg.compressor."""
    c = cfg.replace(compressor=changes) if changes else cfg
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return TactileCompressor.from_config(c).eval()


def test_gray_to_rgb_defaults_to_the_authors_shared_conv():
    assert ModelConfig().tactile_adapter == "shared"
    for name in ("tiny", "tiny_head", "paper", "micro"):
        assert load_model_config(name).tactile_adapter == "shared"


@pytest.mark.parametrize("adapter", ["per_finger", "shared"])
def test_gray_to_rgb_is_an_exact_3x_repeat(adapter):
    g = GrayToRGB(5, per_finger=adapter == "per_finger")
    n = 15 if adapter == "per_finger" else 3
    assert {k: tuple(v.shape) for k, v in g.state_dict().items()} == {"conv.weight": (n, 1, 1, 1), "conv.bias": (n,)}
    gray = torch.rand(4, 5, 192, 256) * 2 - 1
    assert torch.equal(g(gray), gray[:, :, None].expand(4, 5, 3, 192, 256))
    with torch.no_grad():
        if adapter == "per_finger":  # each finger slot has its own adapter: finger 2's weights touch finger 2 only
            g.conv.weight[6:9] *= 2.0
        else:  # one adapter: its green weight scales the green channel of every finger
            g.conv.weight[1] *= 2.0
    out = g(gray)
    if adapter == "per_finger":
        assert torch.equal(out[:, [0, 1, 3, 4]], gray[:, [0, 1, 3, 4], None].expand(4, 4, 3, 192, 256))
        assert torch.equal(out[:, 2], 2.0 * gray[:, 2, None].expand(4, 3, 192, 256))
    else:
        assert torch.equal(out[:, :, 1], 2.0 * gray) and torch.equal(out[:, :, [0, 2]], gray[:, :, None].expand_as(
            out[:, :, [0, 2]]))


@pytest.mark.parametrize("variant", sorted(COMPRESSOR_VARIANTS))
def test_compressor_at_init_is_the_plain_finger_mean_plus_modality_bias(variant):
    cfg = load_model_config("tiny")
    comp = _compressor(cfg, seed=3, variant=variant)
    fingers = torch.randn(2, 5, 128, cfg.t_lat, 6, 8)
    pose = torch.randn(2, cfg.t_lat, cfg.hand_pose_dim)
    bias = comp.modality_embed.bias.detach()
    assert bias.abs().max() > 0  # the authors' trunc-normal init: a real tactile marker from the start
    with torch.no_grad():
        out = comp(fingers, pose)
        assert out.shape == (2, 128, cfg.t_lat, 6, 8)
        torch.testing.assert_close(out, fingers.mean(1) + bias.view(1, -1, 1, 1, 1), rtol=0, atol=1e-6)
        # The gain is what keeps it there: opening it changes the output.
        comp.alpha.fill_(1.0)
        assert (comp(fingers, pose) - out).abs().max() > 1e-3


def test_compressor_variants_switch_parts_off_without_renaming_the_rest():
    cfg = load_model_config("paper")
    parts, keys = {}, {}
    for v in COMPRESSOR_VARIANTS:
        with torch.device("meta"):
            c = TactileCompressor.from_config(cfg.replace(compressor={"variant": v}))
        parts[v] = (c.attn is not None, c.blocks is not None, c.pose_encoder is not None,
                    c.timesformer_blocks is not None, c.finger_embed is not None)
        keys[v] = {k: tuple(t.shape) for k, t in c.state_dict().items()}
    #                          cross  set    pose   time   finger ids
    assert parts["cross_attn"] == (True, False, False, False, True)
    assert parts["self_attn"] == (False, True, False, False, True)
    assert parts["self_attn_pose"] == (False, True, True, False, True)
    assert parts["self_attn_temporal"] == (False, True, False, True, True)
    assert parts["full"] == (False, True, True, True, True)
    assert parts["full_no_finger_id"] == (False, True, True, True, False)
    full = keys["full"]
    for v, k in keys.items():
        extra = {name for name in k if name not in full}
        assert all(name.startswith(("q_norm.", "kv_norm.", "attn.")) for name in extra), (v, extra)
        assert bool(extra) == (v == "cross_attn")
        assert all(k[name] == full[name] for name in k if name in full), v
    assert set(full) - set(keys["full_no_finger_id"]) == {"finger_embed"}
    assert {k.split(".")[0] for k in set(full) - set(keys["self_attn"])} == {
        "pose_encoder", "alpha_pose", "timesformer_blocks", "alpha_temp"}


def test_pose_and_refinement_gates_are_live_once_opened():
    cfg = load_model_config("tiny")
    comp = _compressor(cfg, seed=1)
    fingers = torch.randn(1, 5, 128, cfg.t_lat, 6, 8)
    pose = torch.randn(1, cfg.t_lat, cfg.hand_pose_dim)
    with torch.no_grad():
        for gain in (comp.alpha, comp.alpha_pose, comp.alpha_temp):
            gain.fill_(1.0)
        a = comp(fingers, pose)
        assert (a - comp(fingers, -pose)).abs().max() > 1e-4  # pose reaches the output
        # Without a pose the pose term is skipped: the same as a closed pose gain.
        no_pose = comp(fingers)
        comp.alpha_pose.zero_()
        torch.testing.assert_close(no_pose, comp(fingers, pose), rtol=0, atol=0)
        comp.alpha_pose.fill_(1.0)
        # Temporal refinement couples slots: changing only the last slot changes the first.
        f2 = fingers.clone()
        f2[:, :, :, -1] += torch.randn_like(f2[:, :, :, -1])
        assert (comp(f2, pose)[:, :, 0] - a[:, :, 0]).abs().max() > 1e-4
        # A per-frame pose of a 9-frame clip is aligned to the 2 latent slots at frames 0 and 8.
        z2, clip_pose = fingers[:, :, :, :2], torch.randn(1, 9, cfg.hand_pose_dim)
        torch.testing.assert_close(comp(z2, clip_pose), comp(z2, clip_pose[:, [0, 8]]), rtol=0, atol=0)
    with pytest.raises(ObservationError, match=r"hand_pose: shape \[1, 6, 21\]"):
        comp(fingers, torch.zeros(1, cfg.t_lat, 21))
    with pytest.raises(ObservationError, match=r"fingers: shape \[1, 4, 128, 6, 6, 8\]"):
        comp(fingers[:, :4])


def test_stage1_flow_heads_shapes_causality_and_loss():
    cfg = load_model_config("tiny")
    comp = _compressor(cfg).train()
    fingers = torch.randn(1, 5, 128, 2, 6, 8)  # a 9-frame clip -> 2 latent slots
    t_out = flow_time_steps(2)
    assert t_out == 9 and flow_time_steps(1) == 1
    target = torch.randn(1, 5, t_out, 24, 32, cfg.compressor.flow_channels)  # channel-last, like upstream
    out = stage1_loss(comp, fingers, torch.randn(1, 9, cfg.hand_pose_dim), target)
    assert out["hand_latent"].shape == (1, 128, 2, 6, 8)
    torch.testing.assert_close(out["total"], 1.0 * out["post"] + 0.3 * out["pre"])
    out["total"].backward()
    for p in (comp.aux_flow_pre.stack.conv_out.conv.weight, comp.aux_flow_post.conv_out.conv.weight, comp.alpha):
        assert p.grad is not None and p.grad.abs().sum() > 0
    comp.zero_grad()
    comp.eval()
    with torch.no_grad():
        hand = comp(fingers)
        post, pre = comp.flow_post(hand), comp.flow_pre(fingers)
        assert post.shape == pre.shape == target.shape
        assert comp.flow_pre(fingers[:, :, :, :1]).shape == (1, 5, 1, 24, 32, 3)
        # Causal in time: changing latent slot 1 leaves flow frame 0 (from slot 0) unchanged, frames 1.. change.
        h2 = hand.clone()
        h2[:, :, 1] += 1.0
        post2 = comp.flow_post(h2)
        assert torch.equal(post2[:, :, 0], post[:, :, 0]) and (post2[:, :, 1:] - post[:, :, 1:]).abs().max() > 1e-4
        # Pre-fusion head: shared weights per finger, so finger 2's flow depends on finger 2 only.
        f2 = fingers.clone()
        f2[:, 2] += 1.0
        pre2 = comp.flow_pre(f2)
        assert torch.equal(pre2[:, [0, 1, 3, 4]], pre[:, [0, 1, 3, 4]]) and (pre2[:, 2] - pre[:, 2]).abs().max() > 0
    with pytest.raises(ObservationError, match="flow_target"):
        stage1_loss(comp, fingers, None, target[:, :, :1])


def test_flow_loss_is_the_authors_sqrt_magnitude_weighting():
    # Finger 0 moves in one of its 4 cells (|flow| = 5): rel = 5 / (5/4) = 4 -> w = min(1 + 2*sqrt(4), 5) = 5;
    # its other 3 cells and all 4 of finger 1 have w = 1. Sum of weights x 3 channels = (5 + 3 + 4) * 3 = 36.
    target = torch.zeros(1, 2, 1, 2, 2, 3)
    target[0, 0, 0, 0, 0] = torch.tensor([3.0, 4.0, 0.0])
    hit_active, hit_still = target.clone(), target.clone()
    hit_active[0, 0, 0, 0, 0, 0] += 1.0
    hit_still[0, 1, 0, 1, 1, 2] += 1.0
    torch.testing.assert_close(flow_loss(hit_active, target), torch.tensor(5.0 / 36))
    torch.testing.assert_close(flow_loss(hit_still, target), torch.tensor(1.0 / 36))
    # Relative magnitudes: rescaling the flow (normalisation std) leaves the weights unchanged.
    std = torch.full((3,), 2.0)
    torch.testing.assert_close(flow_loss(hit_active, target, flow_mean=torch.zeros(3), flow_std=std),
                               torch.tensor(5.0 / 36))
    # No motion anywhere: plain MSE; and the weights carry no gradient into the target.
    pred, still = torch.randn(1, 5, 9, 24, 32, 3, requires_grad=True), torch.zeros(1, 5, 9, 24, 32, 3)
    torch.testing.assert_close(flow_loss(pred, still), (pred ** 2).mean())
    tgt = torch.randn(1, 5, 9, 24, 32, 3, requires_grad=True)
    flow_loss(pred, tgt).backward()
    d = (pred - tgt).detach()
    torch.testing.assert_close(tgt.grad, -pred.grad)  # only through (pred - target)^2
    assert (pred.grad * d).sum() > 0


def test_contact_recall_counts_active_cells_of_the_target():
    # Finger 0: cells 0 and 1 active in the target (|flow| 1 > 0.5); the prediction finds cell 0 and adds cell 3.
    target = torch.zeros(1, 1, 1, 2, 2, 3)
    target[0, 0, 0, 0, 0, 0] = 1.0
    target[0, 0, 0, 0, 1, 1] = 1.0
    pred = torch.zeros_like(target)
    pred[0, 0, 0, 0, 0, 0] = 1.0
    pred[0, 0, 0, 1, 1, 0] = 1.0
    m = contact_metrics(contact_counts(pred, target))
    assert m["recall"].tolist() == [0.5] and m["precision"].tolist() == [0.5] and m["contact_ratio"].tolist() == [0.5]
    # Errors: cell 1 (active, missed) costs 1/3, cell 3 (inactive, false alarm) costs 1/3; two cells of each kind.
    torch.testing.assert_close(m["flow_mse_active"], torch.tensor([1 / 6], dtype=torch.float64))
    torch.testing.assert_close(m["flow_mse_inactive"], torch.tensor([1 / 6], dtype=torch.float64))
    # The threshold is in physical units: with std 0.1 every motion is 0.1 px and nothing is in contact.
    small = contact_metrics(contact_counts(pred, target, flow_mean=torch.zeros(3), flow_std=torch.full((3,), 0.1)))
    assert small["contact_ratio"].tolist() == [0.0] and small["recall"].tolist() == [0.0]


def test_compressor_config_errors_name_the_field():
    cfg = load_model_config("tiny")
    with pytest.raises(ModelConfigError, match=r"compressor.heads=3 does not divide latent_channels=128"):
        cfg.replace(compressor={"heads": 3})
    with pytest.raises(ModelConfigError, match=r"compressor.flow_decoder_channels=0"):
        cfg.replace(compressor={"flow_decoder_channels": 0})
    with pytest.raises(ModelConfigError, match=r"compressor.dropout=1.5"):
        cfg.replace(compressor={"dropout": 1.5})
    no_pre = _compressor(cfg, flow_pre_head=False)
    assert not any(k.startswith("aux_flow_pre.") for k in no_pre.state_dict())
    with pytest.raises(ModelConfigError, match="compressor.flow_pre_head=false"):
        no_pre.flow_pre(torch.zeros(1, 5, 128, 1, 6, 8))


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
        (dict(state=torch.full((226,), float("nan"))), r"state: 226 non-finite value\(s\)"),
        (dict(state=torch.zeros(45)), r"state: shape \[45\]; expected \[226\]"),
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
    # The authors' stage-1 step: a 9-frame clip -> 2 latent slots -> flow of all 9 frames.
    out = stage1_loss(m.compressor, z, torch.randn(1, 9, cfg.hand_pose_dim), torch.randn(1, 5, 9, 24, 32, 3))
    out["total"].backward()
    assert m.gray_to_rgb.conv.weight.grad is not None and m.gray_to_rgb.conv.weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in m.vae.parameters())
