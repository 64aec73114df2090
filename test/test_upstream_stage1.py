"""The stage-1 tactile encoder (gray_to_rgb + frozen LTX VAE + compressor + flow heads) reproduces upstream.

Fixture (shared/upstream/fixtures/dextacwam_stage1_tiny.safetensors, README section 3): the authors'
VisualVAEAdapterModel (v0d) at tiny sizes with its weights, inputs and outputs. Tolerance from the fixture
README: max abs diff <= 1e-4 in float32. The paper-scale key list is dextacwam_stage1_keys.json.
"""

from __future__ import annotations

import json
from collections.abc import Callable

import pytest
import torch
from diffusers import AutoencoderKLLTXVideo
from safetensors import safe_open
from torch import nn
from upstream_files import UPSTREAM

from dextacwam_ros.model import CheckpointError, load_model_config
from dextacwam_ros.model.compressor import TactileCompressor, align_pose_to_latent, flow_time_steps
from dextacwam_ros.model.upstream_keys import convert_upstream_stage1_state_dict, map_upstream_stage1_keys
from dextacwam_ros.model.vae import GrayToRGB

FIXTURE = UPSTREAM / "fixtures" / "dextacwam_stage1_tiny.safetensors"
TOL = 1e-4
COMPARED = (
    "intermediates.z_per_finger",
    "outputs.z_per_hand",
    "outputs.flow_pred_post",
    "outputs.flow_pred_pre",
    "outputs.encode_per_hand",
)


class _Stage1(nn.Module):
    """gray_to_rgb + compressor under the project's key names (the VAE is loaded separately)."""

    def __init__(self, kw: dict, decoder_channels: int) -> None:
        super().__init__()
        self.gray_to_rgb = GrayToRGB(kw["num_fingers"], per_finger=False)
        self.compressor = TactileCompressor(
            latent_channels=kw["latent_channels"],
            num_fingers=kw["num_fingers"],
            latent_hw=(kw["spatial_h"], kw["spatial_w"]),
            pose_dim=kw["adapter_pose_dim"],
            variant="full",
            heads=kw["num_heads"],
            set_layers=kw["adapter_n_layers"],
            ffn_dim=kw["adapter_ffn_dim"],
            dropout=kw["adapter_dropout"],
            st_blocks=kw["adapter_timesformer_num_blocks"],
            st_heads=kw["adapter_timesformer_num_heads"],
            st_ffn_dim=kw["adapter_timesformer_ffn_dim"],
            flow_decoder_channels=decoder_channels,
            flow_pre_head=kw["enable_pre_fuse"],
        )


@pytest.fixture(scope="module")
def fixture() -> dict:
    if not FIXTURE.is_file():
        pytest.skip(f"upstream fixture {FIXTURE} not present")
    with safe_open(str(FIXTURE), framework="pt") as fh:
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}
        meta = json.loads(fh.metadata()["fixture_json"])
    kw = meta["constructor_kwargs"]
    assert kw["adapter_kind"] == "finger_set_transformer" and kw["adapter_residual"] == "weighted_mean"
    assert kw["use_finger_embed"] and kw["use_pos_query"] and kw["adapter_finger_dropout"] == 0.0

    vae_kw = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["vae_constructor_kwargs"].items()}
    vae = AutoencoderKLLTXVideo(**vae_kw)
    vae.load_state_dict({k[len("weights.vae."):]: v for k, v in tensors.items() if k.startswith("weights.vae.")},
                        strict=True)
    vae.requires_grad_(False).eval()

    model = _Stage1(kw, meta["aux_head_decoder_channels"])
    upstream = {k[len("weights."):]: v for k, v in tensors.items() if k.startswith("weights.")}
    model.load_state_dict(convert_upstream_stage1_state_dict(upstream, drop_prefixes=("vae.",)), strict=True)
    model.eval()
    return {"t": tensors, "meta": meta, "vae": vae, "model": model}


def _encode(model: _Stage1, vae: AutoencoderKLLTXVideo, tactile: torch.Tensor) -> torch.Tensor:
    """(B, F, 1, T, H, W) gray -> per-finger raw VAE modes (B, F, C, T_lat, h, w); gray_to_rgb per frame."""
    b, f, _, t, h, w = tactile.shape
    gray = tactile[:, :, 0].permute(0, 2, 1, 3, 4).reshape(b * t, f, h, w)
    rgb = model.gray_to_rgb(gray).view(b, t, f, 3, h, w).permute(0, 2, 3, 1, 4, 5).reshape(b * f, 3, t, h, w)
    z = vae.encode(rgb).latent_dist.mode()  # no latents_mean / latents_std normalisation
    return z.reshape(b, f, *z.shape[1:])


@torch.no_grad()
def _run(fx: dict) -> dict[str, torch.Tensor]:
    model, vae, t = fx["model"], fx["vae"], fx["t"]
    tactile, pose = t["inputs.tactile"], t["inputs.hand_pose"]
    z = _encode(model, vae, tactile)
    hand = model.compressor(z, pose)
    # encode_per_hand: (B=1, V_hand=2, F, T, H, W) with (1, 2, T, P) poses, hands folded into the batch.
    b, f, _, tt, h, w = tactile.shape
    tac_vh = tactile.reshape(1, b, f, tt, h, w).reshape(b, f, 1, tt, h, w)
    pose_vh = pose.reshape(1, b, tt, -1).reshape(b, tt, -1)
    per_hand = model.compressor(_encode(model, vae, tac_vh), pose_vh).reshape(1, b, *hand.shape[1:])
    return {
        "intermediates.z_per_finger": z,
        "outputs.z_per_hand": hand,
        "outputs.flow_pred_post": model.compressor.flow_post(hand),
        "outputs.flow_pred_pre": model.compressor.flow_pre(z),
        "outputs.encode_per_hand": per_hand,
    }


def _max_diffs(fx: dict, out: dict[str, torch.Tensor]) -> dict[str, float]:
    diffs = {}
    for name in COMPARED:
        ref = fx["t"][name]
        assert out[name].shape == ref.shape, f"{name}: {tuple(out[name].shape)} vs upstream {tuple(ref.shape)}"
        diffs[name] = float((out[name] - ref).abs().max())
    return diffs


def test_stage1_forward_matches_upstream_fixture(fixture):
    t = fixture["t"]
    out = _run(fixture)
    diffs = _max_diffs(fixture, out)
    assert all(d <= TOL for d in diffs.values()), diffs
    # The comparison is not vacuous: the references are large next to the tolerance, the flow heads give
    # 8*T_lat-7 frames at 4x the latent grid, and the gains are open (the set encoder and refinement count).
    assert all(float(t[name].abs().max()) > 1000 * TOL for name in COMPARED)
    assert t["outputs.flow_pred_post"].shape[2] == flow_time_steps(t["outputs.z_per_hand"].shape[2])
    c = fixture["model"].compressor
    assert min(float(g.detach().abs()) for g in (c.alpha, c.alpha_pose, c.alpha_temp)) > 0.1


def _drop_final_ln(fx: dict) -> None:
    fx["model"].compressor.final_ln = nn.Identity()


def _drop_modality_bias(fx: dict) -> None:
    with torch.no_grad():
        fx["model"].compressor.modality_embed.bias.zero_()


def _tanh_gelu(fx: dict) -> None:
    for blk in fx["model"].compressor.blocks:
        blk.ffn[1] = nn.GELU(approximate="tanh")


def _first_frames_pose(fx: dict) -> None:
    """Pose frames 0, 1 (a `[:T_lat]` alignment) instead of linspace(0, T_raw-1, T_lat).round() = 0, 8."""
    pose = fx["t"]["inputs.hand_pose"].clone()
    pose[:, 8] = pose[:, 1]
    fx["t"]["inputs.hand_pose"] = pose


@pytest.mark.parametrize(
    "breakage", [_drop_final_ln, _drop_modality_bias, _tanh_gelu, _first_frames_pose], ids=lambda f: f.__name__
)
def test_breaking_one_part_exceeds_the_tolerance(fixture, breakage: Callable[[dict], None]):
    """The check can fail: one wrong detail moves the hand latent by more than the tolerance."""
    fx = {**fixture, "t": dict(fixture["t"])}
    state = {k: v.clone() for k, v in fixture["model"].state_dict().items()}
    blocks_ffn = [blk.ffn[1] for blk in fixture["model"].compressor.blocks]
    final_ln = fixture["model"].compressor.final_ln
    try:
        breakage(fx)
        diffs = _max_diffs(fx, _run(fx))
    finally:
        c = fixture["model"].compressor
        c.final_ln = final_ln
        for blk, act in zip(c.blocks, blocks_ffn, strict=True):
            blk.ffn[1] = act
        fixture["model"].load_state_dict(state)
    assert diffs["outputs.z_per_hand"] > TOL, diffs
    assert diffs["outputs.flow_pred_post"] > TOL, diffs
    assert diffs["intermediates.z_per_finger"] <= TOL  # the VAE path is untouched by these breakages


def test_key_table_refuses_unmapped_and_unsupported_keys(fixture):
    upstream = [k[len("weights."):] for k in fixture["t"] if k.startswith("weights.")]
    table = map_upstream_stage1_keys(upstream)
    assert table["adapter.blocks.0.ln1.weight"] == "compressor.blocks.0.ln1.weight"
    assert table["modality_embed.bias"] == "compressor.modality_embed.bias"
    assert table["aux_flow_post.conv_in.conv.weight"] == "compressor.aux_flow_post.conv_in.conv.weight"
    assert table["aux_flow_pre.stack.conv_out.conv.bias"] == "compressor.aux_flow_pre.stack.conv_out.conv.bias"
    assert table["gray_to_rgb.conv.weight"] == "gray_to_rgb.conv.weight"
    assert all(v.startswith("vae.") for k, v in table.items() if k.startswith("vae."))
    with pytest.raises(CheckpointError, match=r"unsupported \['adapter.mask_token'\].*unmapped \['projector.alpha'\]"):
        map_upstream_stage1_keys([*upstream, "adapter.mask_token", "projector.alpha"])
    with pytest.raises(CheckpointError, match=r"aux_pose.proj.0.weight"):
        map_upstream_stage1_keys(["aux_pose.proj.0.weight"])


def test_pose_alignment_to_latent_slots():
    pose = torch.arange(2 * 9 * 3, dtype=torch.float32).view(2, 9, 3)
    assert torch.equal(align_pose_to_latent(pose, 9), pose)
    assert torch.equal(align_pose_to_latent(pose, 2), pose[:, [0, 8]])  # clip start + clip end
    assert torch.equal(align_pose_to_latent(pose, 3), pose[:, [0, 4, 8]])
    assert torch.equal(align_pose_to_latent(pose[:, 4:5], 2), pose[:, [4, 4]])  # one frame -> broadcast


def _upstream_paper_keys() -> tuple[dict[str, list[int]], dict]:
    path = UPSTREAM / "dextacwam_stage1_keys.json"
    if not path.is_file():
        pytest.skip(f"upstream key list {path} not present")
    data = json.loads(path.read_text())
    return {k: v["shape"] for k, v in data["non_vae_state_dict"].items()}, data


def test_paper_scale_compressor_has_the_upstream_keys_and_shapes():
    upstream, data = _upstream_paper_keys()
    cfg = load_model_config("paper")
    with torch.device("meta"):
        model = nn.Module()
        model.gray_to_rgb = GrayToRGB(cfg.fingers_per_hand, per_finger=cfg.tactile_adapter == "per_finger")
        model.compressor = TactileCompressor.from_config(cfg)
    ours = {k: list(v.shape) for k, v in model.state_dict().items()}
    table = map_upstream_stage1_keys(upstream)
    expected = {table[k]: shape for k, shape in upstream.items()}
    assert sorted(set(expected) - set(ours)) == [] and sorted(set(ours) - set(expected)) == []
    wrong = {k: (ours[k], expected[k]) for k in expected if ours[k] != expected[k]}
    assert not wrong, wrong
    assert sum(p.numel() for p in model.parameters()) == data["non_vae_parameters"]
