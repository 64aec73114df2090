"""dextacwam-convert-checkpoint: key coverage of every upstream key list, a convert -> load -> predict round trip,
and the refusals (truncated file, shape and config mismatch, code-executing pickle, std below the floor)."""

from __future__ import annotations

import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import save_file
from upstream_files import UPSTREAM

from dextacwam_ros.convert import ConvertError, keymaps
from dextacwam_ros.convert.cli import check_keys, convert, main
from dextacwam_ros.convert.sources import read_stats_json, read_weights_only
from dextacwam_ros.layout import load_layout
from dextacwam_ros.model import ChunkPredictor, Observation, build_model, load_checkpoint, load_model_config, save_checkpoint


def _json(name: str) -> Path:
    p = UPSTREAM / name
    if not p.is_file():
        pytest.skip(f"{p} not present")
    return p


@pytest.mark.parametrize(
    "name", ["dextacwam_stage1_keys.json", "dextacwam_stage2_keys.json", "dextacwam_stage3_keys.json", "ltx_vae_keys.json"]
)
def test_dextacwam_stages_and_vae_090_map_completely(name: str) -> None:
    cov = check_keys(_json(name), "paper")
    n = len(json.loads(_json(name).read_text())["state_dict"])
    assert (len(cov.mapped), cov.unmapped, cov.unused, cov.mismatched) == (n, [], [], [])


def test_ge_keys_differ_only_where_the_authors_reinitialise() -> None:
    """GE-base has 3 view rows (DexTacWAM 5); GE-Act also a 14-D action. Everything else maps."""
    base = check_keys(_json("ge_base_video_keys.json"), "paper")
    assert (base.unmapped, base.unused) == ([], [])
    assert [m.split(":")[0] for m in base.mismatched] == ["view_embed"]
    act = check_keys(_json("ge_act_keys.json"), "paper")
    assert (act.unmapped, act.unused) == ([], [])
    assert sorted(m.split(":")[0] for m in act.mismatched) == [
        "action_proj_in.weight", "action_proj_out.bias", "action_proj_out.weight", "view_embed"
    ]


def test_vae_091_is_not_the_090_architecture() -> None:
    cov = check_keys(_json("ltx_vae_0.9.1_alternative_keys.json"), "paper")
    assert cov.unmapped and cov.mismatched  # the paper config is the 0.9.0 VAE; 0.9.1 needs its own config


def test_check_keys_cli_last_line(capsys) -> None:
    assert main(["--check-keys", str(_json("dextacwam_stage3_keys.json"))]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == "mapped 1429, unmapped 0, unused 0, shape mismatches 0"


# ---- round trip: the micro model written as upstream artefacts, converted, loaded, predicted ------------------
def _upstream_key(project_key: str, rules: keymaps.Rules) -> str:
    for src, dst in rules:
        if dst.endswith(".") and project_key.startswith(dst):
            return src + project_key[len(dst):]
        if project_key == dst:
            return src
    raise KeyError(project_key)


def _write_upstream(model, root: Path) -> dict[str, Path]:
    sd = model.state_dict()
    step = root / "step_00000010"
    step.mkdir(parents=True)
    dit = {_upstream_key(k, keymaps.DIT_RULES): v.contiguous() for k, v in sd.items()
           if k.split(".")[0] in ("world_model", "action_expert") and k != "world_model.task_embed"}
    save_file(dit, str(step / "diffusion_pytorch_model.safetensors"))
    cfg = model.cfg
    (step / "config.json").write_text(json.dumps({
        "in_channels": cfg.latent_channels, "num_layers": cfg.dit.num_layers, "num_attention_heads": cfg.dit.heads,
        "attention_head_dim": cfg.dit.head_dim, "caption_channels": cfg.dit.caption_channels, "action_expert": True,
        "action_num_attention_heads": cfg.action.heads, "action_attention_head_dim": cfg.action.head_dim,
        "action_kv_rmsnorm": True, "max_view": cfg.max_views,
    }))
    torch.save({"projector": {"alpha": torch.zeros(1)}, "step": 10}, step / "projector.pt")
    s1 = {_upstream_key(k, keymaps.STAGE1_RULES): v.contiguous() for k, v in sd.items()
          if k.split(".")[0] in ("vae", "gray_to_rgb", "compressor")}
    torch.save({"model": s1, "global_step": 10}, root / "model.pt")
    return {"dit": step, "stage1": root / "model.pt"}


def _stats_json(path: Path, std_zero_dim: int | None = None) -> Path:
    lay = load_layout()
    rng = np.random.default_rng(0)

    def entry(n):
        q01 = rng.normal(size=n)
        std = rng.uniform(0.1, 1.0, n)
        if std_zero_dim is not None and n == lay.state.width:
            std[std_zero_dim] = 0.0
        return {"mean": q01.tolist(), "std": std.tolist(), "q01": q01.tolist(), "q99": (q01 + 1).tolist()}

    data = {"task_relative_eef": entry(lay.action.width - lay.state.width), "task_state_eef": entry(lay.state.width),
            "task_eef": entry(lay.action.width - lay.state.width)}
    path.write_text(json.dumps(data))
    return path


def test_round_trip_convert_load_predict(tmp_path: Path) -> None:
    cfg = load_model_config("micro")
    ref = build_model(cfg, seed=7)
    src = _write_upstream(ref, tmp_path / "up")
    out = tmp_path / "converted.safetensors"
    code = main(["--config", "micro", "--dit", str(src["dit"]), "--stage1", str(src["stage1"]),
                 "--stats", str(_stats_json(tmp_path / "stats.json")), "--ignore", "world_model.task_embed",
                 "--out", str(out)])
    assert code == 0
    model, stats, info = load_checkpoint(out, config=cfg)  # what the nodes' loader does
    assert stats is not None and stats.action_dim == cfg.action_dim
    for k, v in ref.state_dict().items():
        if k != "world_model.task_embed":
            assert torch.equal(model.state_dict()[k], v), k
    g = torch.Generator().manual_seed(0)
    h, w = cfg.latent_hw
    obs = Observation(
        visual=torch.randn(cfg.num_visual_views, cfg.latent_channels, cfg.memory_frames, h, w, generator=g),
        tactile=torch.randn(cfg.num_tactile_views, cfg.latent_channels, cfg.t_lat, h, w, generator=g),
        state=torch.zeros(cfg.action_dim),
        task=torch.randn(cfg.dit.text_tokens, cfg.dit.caption_channels, generator=g),
    )
    a = ChunkPredictor(model).predict(obs).actions
    b = ChunkPredictor(ref).predict(obs).actions
    assert a.shape == (cfg.action_chunk, cfg.action_dim) and np.isfinite(a).all()
    np.testing.assert_array_equal(a, b)


def test_missing_part_and_unmapped_keys_are_refused(tmp_path: Path) -> None:
    cfg = load_model_config("micro")
    src = _write_upstream(build_model(cfg), tmp_path / "up")
    with pytest.raises(ConvertError, match="vae: no source fills it"):
        convert("micro", dit=src["dit"], ignore=("world_model.task_embed",))
    with pytest.raises(ConvertError, match=r"world_model: 1 project key\(s\) no source fills: \['world_model.task_embed'\]"):
        convert("micro", dit=src["dit"], stage1=src["stage1"])
    w = src["dit"] / "diffusion_pytorch_model.safetensors"
    from safetensors.torch import load_file

    t = load_file(str(w))
    t["mystery.weight"] = torch.zeros(2)
    save_file(t, str(w))
    with pytest.raises(ConvertError, match=r"1 unmapped key\(s\).*mystery.weight"):
        convert("micro", dit=src["dit"], stage1=src["stage1"], ignore=("world_model.task_embed",))


def test_truncated_and_misshaped_weights_are_refused_naming_the_key(tmp_path: Path) -> None:
    cfg = load_model_config("micro")
    src = _write_upstream(build_model(cfg), tmp_path / "up")
    w = src["dit"] / "diffusion_pytorch_model.safetensors"
    from safetensors.torch import load_file

    good = load_file(str(w))
    bad = dict(good)
    bad["proj_out.weight"] = torch.zeros(3, 3)
    save_file(bad, str(w))
    with pytest.raises(ConvertError, match=r"proj_out.weight: upstream \[3, 3\] vs project \[128, 128\]"):
        convert("micro", dit=src["dit"], stage1=src["stage1"], ignore=("world_model.task_embed",))
    save_file(good, str(w))
    data = w.read_bytes()
    w.write_bytes(data[: len(data) // 2])
    with pytest.raises(ConvertError, match=r"diffusion_pytorch_model.safetensors: truncated"):
        convert("micro", dit=src["dit"], stage1=src["stage1"], ignore=("world_model.task_embed",))


def test_config_that_does_not_match_the_weights_is_refused(tmp_path: Path) -> None:
    src = _write_upstream(build_model(load_model_config("micro")), tmp_path / "up")
    c = json.loads((src["dit"] / "config.json").read_text())
    c["num_layers"] = 28
    (src["dit"] / "config.json").write_text(json.dumps(c))
    with pytest.raises(ConvertError, match=r"config.json does not match config 'micro': num_layers: checkpoint 28 != config 2"):
        convert("micro", dit=src["dit"], stage1=src["stage1"], ignore=("world_model.task_embed",))


class _Exploit:
    def __reduce__(self):
        return (print, ("this would run code",))


def test_code_executing_pickle_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "model.pt"
    torch.save({"model": {"w": torch.zeros(1)}, "payload": _Exploit()}, p)
    with pytest.raises(ConvertError, match="needs full unpickling, which could execute code; refused"):
        read_weights_only(p)
    raw = tmp_path / "raw.pkl"
    raw.write_bytes(pickle.dumps({"w": 1}))
    assert not zipfile.is_zipfile(raw)
    with pytest.raises(ConvertError, match="refusing to unpickle"):
        read_weights_only(raw)


def test_stats_json_std_below_floor_is_refused_naming_the_key(tmp_path: Path) -> None:
    lay = load_layout()
    with pytest.raises(ConvertError, match=r"task_state_eef.std below the floor 1e-06 at dims \[5\]"):
        read_stats_json(_stats_json(tmp_path / "s.json", std_zero_dim=5), lay, 1e-6)
    ok = read_stats_json(_stats_json(tmp_path / "ok.json"), lay, 1e-6)
    assert ok["action"]["q01"].shape == (lay.action.width,) and ok["state"]["q99"].shape == (lay.state.width,)


def test_checkpoint_saved_by_project_is_not_mistaken_for_upstream(tmp_path: Path) -> None:
    """The project's own checkpoint is not a DiT step dir: the converter says what it expected."""
    p = tmp_path / "ckpt.safetensors"
    save_checkpoint(p, build_model(load_model_config("micro")))
    with pytest.raises(ConvertError, match=r"ckpt.safetensors: unrecognised state dict"):
        convert("micro", dit=p)
    with pytest.raises(ConvertError, match="expected a step directory"):
        convert("micro", dit=tmp_path / "nowhere")


def test_text_task_configs_run_from_a_precomputed_embedding_file(tmp_path: Path) -> None:
    """Configs with dit.task_source 'text' (the paper's) take the inference node's task_embedding file."""
    from dextacwam_ros.nodes.inference_node import load_task

    cfg = load_model_config("micro").replace(dit={"task_source": "text"})
    model = build_model(cfg)
    assert model.world_model.task_embed is None
    emb = torch.randn(3, cfg.dit.caption_channels)
    save_file({"text": emb}, str(tmp_path / "task.safetensors"))
    task = load_task(str(tmp_path / "task.safetensors"), 0)
    assert torch.equal(task, emb)
    h, w = cfg.latent_hw
    obs = Observation(visual=torch.zeros(cfg.num_visual_views, cfg.latent_channels, cfg.memory_frames, h, w),
                      tactile=torch.zeros(cfg.num_tactile_views, cfg.latent_channels, cfg.t_lat, h, w),
                      state=torch.zeros(cfg.action_dim), task=task)
    assert np.isfinite(ChunkPredictor(model, num_steps=2).predict(obs).actions).all()
    from dextacwam_ros.model import ObservationError

    with pytest.raises(ObservationError, match="takes text embeddings"):
        ChunkPredictor(model, num_steps=2).predict(Observation(obs.visual, obs.tactile, obs.state, task=0))
    save_file({"other": emb}, str(tmp_path / "bad.safetensors"))
    with pytest.raises(ValueError, match="no tensor 'text'"):
        load_task(str(tmp_path / "bad.safetensors"), 0)
