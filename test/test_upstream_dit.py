"""The world model and action expert reproduce the upstream GE-Act and DexTacWAM stage-3 forwards.

Fixtures (shared/upstream/fixtures): tiny upstream models with their weights, inputs and outputs,
produced by the upstream code. Tolerance from the fixtures' README: max abs diff <= 1e-4 in float32.
"""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from safetensors import safe_open
from upstream_files import UPSTREAM

from dextacwam_ros.convert.keymaps import DIT_RULES, map_key
from dextacwam_ros.model import load_model_config
from dextacwam_ros.model.action_expert import ActionExpert
from dextacwam_ros.model.config import ActionConfig, DiTConfig
from dextacwam_ros.model.world_model import VisuoTactileWorldModel

FIXTURES = UPSTREAM / "fixtures"
TOL = 1e-4


def _fixture(name: str) -> tuple[dict[str, torch.Tensor], dict]:
    path = FIXTURES / f"{name}.safetensors"
    if not path.is_file():
        pytest.skip(f"upstream fixture {path} not present")
    with safe_open(str(path), framework="pt") as fh:
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}
        meta = json.loads(fh.metadata()["fixture_json"])
    return tensors, meta


class _DiT(torch.nn.Module):
    """world_model + action_expert under the project's key names, sized like the fixture."""

    def __init__(self, kw: dict) -> None:
        super().__init__()
        base = load_model_config("micro")
        cfg = dataclasses.replace(
            base,
            latent_channels=kw["in_channels"],
            dit=DiTConfig(
                num_layers=kw["num_layers"],
                heads=kw["num_attention_heads"],
                head_dim=kw["attention_head_dim"],
                caption_channels=kw["caption_channels"],
                task_source="text",
                max_views=kw.get("max_view", 3),
            ),
            action=ActionConfig(
                heads=kw["action_num_attention_heads"],
                head_dim=kw["action_attention_head_dim"],
                kv_norm=bool(kw.get("action_kv_rmsnorm", False)),
            ),
        )
        self.world_model = VisuoTactileWorldModel(cfg)
        self.action_expert = ActionExpert(cfg, action_dim=kw["action_in_channels"])


def _load(model: torch.nn.Module, tensors: dict[str, torch.Tensor]) -> None:
    sd, unmapped = {}, []
    for k, v in tensors.items():
        if not k.startswith("weights."):
            continue
        dst = map_key(k[len("weights."):], DIT_RULES)
        if dst is None:
            unmapped.append(k)
        else:
            sd[dst] = v
    assert not unmapped, f"upstream keys without a mapping: {unmapped}"
    missing, unexpected = model.load_state_dict(sd, strict=True), None
    del missing, unexpected


def _run(model: _DiT, t: dict[str, torch.Tensor], meta: dict, n_view_visual: int | None):
    st = meta["forward_call"]["static_args"]
    grid = (st["num_frames"], st["height"], st["width"])
    n_view = st["n_view"]
    wm, ae = model.world_model, model.action_expert
    with torch.no_grad():
        video, hidden = wm.forward_tokens(
            t["inputs.hidden_states"],
            t["inputs.timestep"],
            t["inputs.encoder_hidden_states"],
            grid,
            n_view,
            text_mask=t["inputs.encoder_attention_mask"],
            rope_scale=tuple(st["rope_interpolation_scale"]),
        )
        n_tok = t["inputs.hidden_states"].shape[1]
        n_vis = n_view_visual * n_tok if n_view_visual is not None else 0
        cache = ae.build_cache(hidden, n_vis)
        action = ae(t["inputs.action_states"], t["inputs.action_timestep"], t["inputs.history_action_state"], cache)
    return video, hidden, action


def _max_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    assert a.shape == b.shape, (a.shape, b.shape)
    return float((a - b).abs().max())


@pytest.mark.parametrize("name,n_view_visual", [("ge_act_tiny", None), ("dextacwam_stage3_tiny", 3)])
def test_dit_matches_upstream_fixture(name: str, n_view_visual: int | None) -> None:
    t, meta = _fixture(name)
    torch.manual_seed(0)
    model = _DiT(meta["constructor_kwargs"]).eval()
    _load(model, t)
    video, hidden, action = _run(model, t, meta, n_view_visual)
    n_view = meta["forward_call"]["static_args"]["n_view"]
    for i, h in enumerate(hidden):
        ref = t[f"intermediates.video_states_buffer.{i}"]
        assert _max_diff(h.reshape(ref.shape[0] // n_view * n_view, -1, ref.shape[-1]), ref) <= TOL, f"block {i}"
    assert _max_diff(video, t["outputs.video"]) <= TOL
    assert _max_diff(action, t["outputs.action"]) <= TOL
    assert _max_diff(video.double(), t["outputs_float64.video"].double()) <= TOL
    assert _max_diff(action.double(), t["outputs_float64.action"].double()) <= TOL


def test_stage3_kv_norm_is_what_changes_the_action() -> None:
    """Without the visual/tactile split the K/V norm is off: the action then matches the upstream
    variant output and not the normal one (so the fixture check can fail)."""
    t, meta = _fixture("dextacwam_stage3_tiny")
    model = _DiT(meta["constructor_kwargs"]).eval()
    _load(model, t)
    video, _, action = _run(model, t, meta, None)
    assert _max_diff(action, t["outputs_variant_without_n_view_visual.action"]) <= TOL
    assert _max_diff(video, t["outputs_variant_without_n_view_visual.video"]) <= TOL
    assert _max_diff(action, t["outputs.action"]) > 100 * TOL


def test_caption_mask_matters() -> None:
    """Dropping the caption mask moves the video output well past the tolerance."""
    t, meta = _fixture("ge_act_tiny")
    model = _DiT(meta["constructor_kwargs"]).eval()
    _load(model, t)
    t2 = dict(t)
    t2["inputs.encoder_attention_mask"] = torch.ones_like(t["inputs.encoder_attention_mask"])
    video, _, _ = _run(model, t2, meta, None)
    assert _max_diff(video, t["outputs.video"]) > 100 * TOL
