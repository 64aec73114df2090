"""Paper-scale parameter counts, built on the meta device (nothing allocated)."""

from __future__ import annotations

from dextacwam_ros.model import build_model, load_model_config


def _count(module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_paper_config_world_model_and_action_expert_sizes():
    cfg = load_model_config("paper")
    m = build_model(cfg, device="meta")
    assert all(p.device.type == "meta" for p in m.parameters())
    wm = _count(m.world_model)
    ae = _count(m.action_expert)
    assert 1.9e9 <= wm <= 2.1e9, wm
    assert 150e6 <= ae <= 170e6, ae
    assert len(m.action_expert.blocks) == len(m.world_model.transformer_blocks) == 28
    # Upstream parameter names (GE / DexTacWAM DiT) under the world_model prefix, so checkpoints map by table.
    names = {n for n, _ in m.world_model.named_parameters()}
    for key in ("proj_in.weight", "time_embed.linear.weight", "caption_projection.linear_1.weight",
                "transformer_blocks.27.attn1.to_q.weight", "transformer_blocks.0.ff.net.2.weight",
                "scale_shift_table", "proj_out.weight", "view_embed", "view_ada.1.weight"):
        assert key in names, key
    assert m.world_model.view_embed.shape == (5, 2048)  # upstream max_view 5: 3 cameras + 2 tactile hands
    assert m.world_model.task_embed is None  # the paper config takes T5 caption embeddings
    assert m.world_model.inner_dim == 2048
