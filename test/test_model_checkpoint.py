"""Checkpoints: safetensors round trip, pickle refused, mismatches listed; NormStats."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from dextacwam_ros.model import (
    CheckpointError,
    ChunkPredictor,
    NormStats,
    NormStatsError,
    Observation,
    build_model,
    load_checkpoint,
    load_model_config,
    save_checkpoint,
)


@pytest.fixture(scope="module")
def micro():
    cfg = load_model_config("micro")
    return cfg, build_model(cfg, seed=7)


def _obs(cfg):
    g = torch.Generator().manual_seed(0)
    return Observation(
        visual=torch.randn(cfg.num_visual_views, 128, 4, 6, 8, generator=g),
        tactile=torch.randn(cfg.num_tactile_views, 128, 6, 6, 8, generator=g),
        state=torch.rand(226, generator=g) * 2 - 1,
        task=1,
    )


def _stats(cfg):
    rng = np.random.default_rng(0)
    lo_s, lo_a = rng.normal(size=cfg.state_dim), rng.normal(size=cfg.action_dim)
    return NormStats(lo_s, lo_s + rng.uniform(0.1, 2, cfg.state_dim), lo_a, lo_a + rng.uniform(0.1, 2, cfg.action_dim))


def test_round_trip_gives_identical_chunk_and_stats(micro, tmp_path):
    cfg, m = micro
    stats = _stats(cfg)
    path = tmp_path / "ckpt.safetensors"
    save_checkpoint(path, m, stats)
    m2, stats2, info = load_checkpoint(path)
    assert info.config_name == "micro" and info.has_norm_stats and not info.missing and not info.unexpected
    assert "checkpoint" in info.vae_source
    obs = _obs(cfg)
    a = ChunkPredictor(m).predict(obs).actions
    b = ChunkPredictor(m2).predict(obs).actions
    assert np.array_equal(a, b)
    for k in ("state_q01", "state_q99", "action_q01", "action_q99"):
        assert np.array_equal(getattr(stats, k), getattr(stats2, k))
    # A differently seeded model really is different (the round trip is not vacuous).
    assert not np.array_equal(a, ChunkPredictor(build_model(cfg, seed=8)).predict(obs).actions)


def test_no_stats_round_trip(micro, tmp_path):
    _, m = micro
    save_checkpoint(tmp_path / "a.safetensors", m)
    _, stats, info = load_checkpoint(tmp_path / "a.safetensors")
    assert stats is None and not info.has_norm_stats


def test_pickle_and_torch_save_files_are_refused(micro, tmp_path):
    _, m = micro
    p = tmp_path / "model.pkl"
    p.write_bytes(pickle.dumps({"weights": [1, 2, 3]}))
    with pytest.raises(CheckpointError, match="is a pickle file; refusing to unpickle"):
        load_checkpoint(p)
    t = tmp_path / "model.pt"
    torch.save({"x": torch.zeros(2)}, t)
    with pytest.raises(CheckpointError, match="torch.save zip .* refusing to unpickle"):
        load_checkpoint(t)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not json at all!")
    with pytest.raises(CheckpointError, match="not a safetensors file"):
        load_checkpoint(junk)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.safetensors")


def test_mismatched_expected_config_is_refused_with_the_fields(micro, tmp_path):
    cfg, m = micro
    path = tmp_path / "ckpt.safetensors"
    save_checkpoint(path, m)
    other = cfg.replace(dit={"num_layers": 3}, tactile_mode="uncompressed")
    with pytest.raises(CheckpointError, match=r"dit.num_layers: 2 != 3.*tactile_mode: 'compressed' != 'uncompressed'"):
        load_checkpoint(path, config=other)
    load_checkpoint(path, config=cfg.replace(inference={"num_steps": 3}))  # runtime-only field: fine


def _rewrite(path, out, edit):
    with safe_open(str(path), framework="pt") as fh:
        meta = fh.metadata()
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    tensors, meta = edit(tensors, meta)
    save_file(tensors, str(out), metadata=meta)


def test_missing_unexpected_and_misshaped_keys_are_listed(micro, tmp_path):
    _, m = micro
    path = tmp_path / "ckpt.safetensors"
    save_checkpoint(path, m)

    def edit(t, meta):
        del t["model.action_expert.proj_out.bias"]
        t["model.extra.weight"] = torch.zeros(3)
        t["model.world_model.view_embed"] = torch.zeros(7, 5)
        return t, meta

    bad = tmp_path / "bad.safetensors"
    _rewrite(path, bad, edit)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(bad)
    msg = str(err.value)
    assert "1 missing ['action_expert.proj_out.bias']" in msg
    assert "1 unexpected ['extra.weight']" in msg
    assert "world_model.view_embed: file [7, 5] vs model [3, 128]" in msg
    # Non-strict loads what matches and reports the rest.
    _, _, info = load_checkpoint(bad, strict=False)
    assert info.missing == ["action_expert.proj_out.bias"] and info.unexpected == ["extra.weight"]
    assert len(info.mismatched) == 1


def test_embedded_config_that_disagrees_with_the_tensors_is_refused(micro, tmp_path):
    _, m = micro
    path = tmp_path / "ckpt.safetensors"
    save_checkpoint(path, m)

    def edit(t, meta):
        c = json.loads(meta["config"])
        c["action"]["head_dim"] = 30  # action width 8 x 30 = 240 instead of 256
        meta["config"] = json.dumps(c)
        return t, meta

    bad = tmp_path / "bad.safetensors"
    _rewrite(path, bad, edit)
    with pytest.raises(CheckpointError,
                       match=r"\d+ mis-shaped .*'action_expert.blocks.0.attn1.to_q.weight: file \[256, 256\] vs model \[240, 240\]'"):
        load_checkpoint(bad)


def test_norm_stats_maths_and_validation(tmp_path):
    cfg = load_model_config("micro")
    stats = _stats(cfg)
    x = np.random.default_rng(1).normal(size=(5, cfg.state_dim))
    np.testing.assert_allclose(stats.denormalize_state(stats.normalize_state(x)), x, atol=1e-5)
    q01 = stats.state_q01
    np.testing.assert_allclose(stats.normalize_state(q01), -np.ones(cfg.state_dim), atol=1e-5)
    a = np.zeros((54, cfg.action_dim))
    raw = stats.denormalize_action(a)
    np.testing.assert_allclose(raw, np.broadcast_to((stats.action_q99 - stats.action_q01 + 1e-6) / 2 + stats.action_q01, raw.shape))
    p = tmp_path / "stats.safetensors"
    stats.save(p)
    assert np.array_equal(NormStats.load(p).action_q99, stats.action_q99)
    ident = NormStats.identity(cfg.state_dim, cfg.action_dim)
    np.testing.assert_allclose(ident.denormalize_action(a + 0.5), a + 0.5, atol=1e-5)
    with pytest.raises(NormStatsError, match=r"state: q99 < q01 at dims \[0\]"):
        NormStats(np.ones(3), np.array([0.0, 2, 2]), np.zeros(2), np.ones(2))
    with pytest.raises(NormStatsError, match="action_q01: 1 non-finite"):
        NormStats(np.zeros(3), np.ones(3), np.array([0.0, np.nan]), np.ones(2))
    with pytest.raises(NormStatsError, match=r"action: last axis \[54, 3\]; expected width 226"):
        stats.denormalize_action(np.zeros((54, 3)))
    with pytest.raises(NormStatsError, match="do not match the model"):
        save_checkpoint(tmp_path / "x.safetensors", build_model(cfg), NormStats.identity(45, 68))


def test_per_step_chunk_stats_round_trip_and_validation(tmp_path):
    cfg = load_model_config("micro")
    base = _stats(cfg)
    rng = np.random.default_rng(2)
    H, A = 54, cfg.action_dim
    lo = rng.normal(size=(H, A))
    hi = lo + rng.uniform(0.01, 2.0, size=(H, A))
    stats = NormStats(base.state_q01, base.state_q99, base.action_q01, base.action_q99, lo, hi)
    assert stats.per_step and not base.per_step
    x = rng.normal(size=(3, H, A))
    np.testing.assert_allclose(stats.denormalize_chunk(stats.normalize_chunk(x)), x, atol=1e-5)
    np.testing.assert_allclose(stats.normalize_chunk(lo), -1, atol=1e-5)  # row k uses step k's percentiles
    np.testing.assert_allclose(stats.normalize_chunk(hi), 1, atol=1e-3)  # the 1e-6 guard over a 0.01 spread
    np.testing.assert_allclose(base.normalize_chunk(x), base.normalize_action(x))  # per-dim stats: the same maths
    # the checkpoint carries the table, and the loader gives it back
    m = build_model(cfg)
    save_checkpoint(tmp_path / "m.safetensors", m, stats)
    _, back, _ = load_checkpoint(tmp_path / "m.safetensors")
    assert back is not None and back.per_step
    np.testing.assert_array_equal(back.chunk_q99, hi)
    with pytest.raises(NormStatsError, match=r"per-step stats need \[\.\.\., 54, "):
        stats.normalize_chunk(x[:, :10])
    with pytest.raises(NormStatsError, match="give both chunk_q01 and chunk_q99"):
        NormStats(base.state_q01, base.state_q99, base.action_q01, base.action_q99, lo)
    with pytest.raises(NormStatsError, match=r"chunk_q01: shape \[54, 3\]"):
        NormStats(base.state_q01, base.state_q99, base.action_q01, base.action_q99, lo[:, :3], hi[:, :3])
    with pytest.raises(NormStatsError, match=r"chunk: q99 < q01 at \[step, dim\] \[\[0, 0\]\]"):
        NormStats(base.state_q01, base.state_q99, base.action_q01, base.action_q99, lo, np.where(
            np.arange(H * A).reshape(H, A) == 0, lo - 1, hi))


def test_vae_loads_from_local_upstream_weights(micro, tmp_path):
    cfg, m = micro
    m.vae.save_pretrained(str(tmp_path / "vae_dir"), safe_serialization=True)
    save_file({k: v.contiguous() for k, v in m.vae.state_dict().items()}, str(tmp_path / "vae.safetensors"))
    frames = torch.randint(0, 256, (1, 192, 256, 3), dtype=torch.uint8)
    ref = m.encode_visual(frames)
    for vae_path in (tmp_path / "vae_dir", tmp_path / "vae.safetensors"):
        m2 = build_model(cfg.replace(vae={"path": str(vae_path), "seed": 123}), seed=99)
        assert m2.vae_source.startswith("loaded from") and str(vae_path) in m2.vae_source
        assert torch.equal(m2.encode_visual(frames), ref)
    seeded = build_model(cfg.replace(vae={"seed": 123}), seed=0)
    assert "built from config (seed 123" in seeded.vae_source
    assert not torch.equal(seeded.encode_visual(frames), ref)
