"""The bring-up with a vision-only checkpoint (tactile_mode none): it reads the checkpoint's config (no weights)
and starts no tactile node and no compressor, which would refuse the checkpoint; it says so, and the stack comes
up and stops cleanly."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import yaml

from dextacwam_ros import stack
from dextacwam_ros.bringup import TACTILE_NODES, node_names, vision_only
from dextacwam_ros.layout import params_dir
from dextacwam_ros.model import build_model, load_model_config, save_checkpoint

pytestmark = pytest.mark.timeout(600)

PARAMS = params_dir() / "stack.yaml"


@pytest.fixture(scope="module")
def vision_only_ckpt(tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "micro_vision_only.safetensors"
    save_checkpoint(path, build_model(load_model_config("micro").replace(tactile_mode="none"), seed=0))
    return path


def test_vision_only_is_read_from_the_inference_nodes_model(vision_only_ckpt, tmp_path, capsys):
    assert not vision_only(PARAMS, {})  # the shipped checkpoint has touch
    assert vision_only(PARAMS, {"inference_node": [f"checkpoint:={vision_only_ckpt}"]})
    assert not vision_only(PARAMS, {"compressor_node": [f"checkpoint:={vision_only_ckpt}"]})  # the inference node's says
    cfg = tmp_path / "micro_vision_only.yaml"
    cfg.write_text(yaml.safe_dump(load_model_config("micro").replace(tactile_mode="none").to_dict()))
    assert vision_only(PARAMS, {"inference_node": ["checkpoint:=none", f"model_config:={cfg}"]})
    assert not vision_only(PARAMS, {"inference_node": ["checkpoint:=none", "model_config:=micro"]})
    # a model that cannot be read: every node starts (and the model nodes report why), the bring-up says so
    assert not vision_only(PARAMS, {"inference_node": [f"checkpoint:={tmp_path / 'missing.safetensors'}"]})
    assert "cannot read the inference node's model config" in capsys.readouterr().out


def test_node_names_by_side_and_model(vision_only_ckpt):
    core = [s.name for s in stack.core_nodes()]
    assert node_names(PARAMS, {}) == (core + ["monitor_node"], [])
    assert node_names(PARAMS, {}, monitor=False) == (core, [])
    vo = {"inference_node": [f"checkpoint:={vision_only_ckpt}"]}
    names, skipped = node_names(PARAMS, vo)
    assert skipped == [n for n in core if n in TACTILE_NODES] and names == [n for n in core if n not in TACTILE_NODES] + ["monitor_node"]
    # each side of a split leaves out its own tactile node; the GPU side has no monitor
    assert node_names(PARAMS, vo, split="robot") == (
        [n for n in stack.SPLIT["robot"] if n != "tactile_node"] + ["monitor_node"], ["tactile_node"])
    assert node_names(PARAMS, vo, split="gpu") == ([n for n in stack.SPLIT["gpu"] if n != "compressor_node"], ["compressor_node"])
    # the sim's scripted expert: no model nodes, and no model to ask about
    names, skipped = node_names(PARAMS, vo, without=("inference_node", "compressor_node"), check_model=False)
    assert skipped == [] and names == [n for n in core if n not in ("inference_node", "compressor_node")] + ["monitor_node"]


def test_the_bringup_reads_the_model_without_importing_torch(vision_only_ckpt):
    """The supervisor decides which nodes to start from the checkpoint's header: torch (and diffusers) would
    add ~300 MiB to a process that otherwise holds rclpy alone."""
    code = ("import sys; from pathlib import Path; from dextacwam_ros.bringup import node_names; "
            f"r = node_names(Path({str(PARAMS)!r}), {{'inference_node': ['checkpoint:={vision_only_ckpt}']}}); "
            "print(r[1], sorted(m for m in ('torch', 'diffusers', 'safetensors.torch') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True).stdout
    tactile = [s.name for s in stack.core_nodes() if s.name in TACTILE_NODES]
    assert tactile and out.strip() == f"{tactile} []", out  # the vision-only model read, and none of the three loaded


def test_bringup_with_a_vision_only_checkpoint_starts_no_tactile_node(vision_only_ckpt, tmp_path):
    logs = tmp_path / "logs"
    cmd = [sys.executable, "-m", "dextacwam_ros.bringup", "--checkpoint", str(vision_only_ckpt), "--no-monitor",
           "--duration", "1", "--log-dir", str(logs), "--domain-id", os.environ["ROS_DOMAIN_ID"],
           "-p", "inference_node:warmup_runs:=1"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=500)
    out = r.stdout + r.stderr
    why = out + "\n".join(p.read_text()[-2000:] for p in logs.glob("*.log"))
    assert "inference node ready" in out and "during start-up" not in out and " died " not in out, why
    # a node that needed SIGKILL after the stop's grace period (a loaded machine) is the only other failure allowed
    assert r.returncode == 0 or "unclean exits" in out, why
    started = next(line for line in out.splitlines() if line.startswith("[bringup] started"))
    assert "vision-only model (tactile_mode none): not starting" in out
    assert "inference_node" in started and "executor_node" in started and "camera_node" in started
    for name in TACTILE_NODES:
        assert name not in started and not (logs / f"{name}.log").exists()
