"""Resident memory of the two model processes: the compressor node's and the inference node's.

    python -m benchmarks.bench_memory [--no-write]

Each role runs in a fresh interpreter (`--role`), as its node does without ROS traffic: it imports what
the node imports, loads its model from the shipped checkpoint (the compressor only the tactile parts,
the inference node everything but the compressor and the VAE decoder), warms it up and runs requests.
RSS is read from /proc after each step, peak RSS from getrusage. The `imports` role loads no model: it
is the floor every model process pays (Python, torch, diffusers, rclpy, OpenCV). Model weights per
process are counted for every model config on the meta device (no allocation), at the deployed dtypes
(VAE and gray->RGB adapter float32, the rest bfloat16), so the paper-scale split is exact for the
weights even though this machine cannot run that model. Writes the `memory` section of
docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.report import DOCS, write_section

ROOT = Path(__file__).resolve().parents[1]
ROLES = ("imports", "compressor", "inference")
CONFIGS = ("micro", "tiny_head", "paper")
REQUESTS = 10


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def measure_role(role: str) -> dict[str, Any]:
    """In this process: RSS (MiB) after each step of `role`."""
    import numpy as np

    from dextacwam_ros.ros_env import configure_ros_env

    configure_ros_env()
    steps: dict[str, float] = {"python": _rss_mib()}
    if role == "imports":  # the floor, library by library in the order that isolates each one's share
        import cv2  # noqa: F401
        import rclpy  # noqa: F401
        import sensor_msgs.msg  # noqa: F401
        steps["numpy_rclpy_opencv"] = _rss_mib()
        import torch  # noqa: F401
        steps["torch"] = _rss_mib()
        import diffusers.models.autoencoders.autoencoder_kl_ltx  # noqa: F401
        steps["diffusers"] = _rss_mib()
    import dextacwam_ros.model  # noqa: F401  (torch, diffusers: what loading either model imports first)
    import dextacwam_ros.nodes.compressor_node  # noqa: F401  (every model node imports rclpy, OpenCV, ...)
    import dextacwam_ros.nodes.inference_node  # noqa: F401
    from dextacwam_ros.layout import load_layout
    from dextacwam_ros.policy.loading import ModelSource

    lay = load_layout()
    src = ModelSource()
    if role == "imports":
        from dextacwam_ros.policy import chunk_policy, tactile  # noqa: F401
        steps["imports"] = _rss_mib()  # what each model role has imported before it loads its model
    elif role == "compressor":
        from dextacwam_ros.policy.tactile import TactileCompression, load_tactile_model

        steps["imports"] = _rss_mib()
        model, _, _ = load_tactile_model(src)
        steps["loaded"] = _rss_mib()
        tc = TactileCompression(model, lay, 0.0, 1.0)
        tc.warm_up()
        steps["warmed_up"] = _rss_mib()
        h, w = lay.image_hw
        rng = np.random.default_rng(0)
        stacks = [rng.integers(0, 256, (len(lay.fingers), h, w), dtype=np.uint8) for _ in lay.hands]
        for i in range(REQUESTS):
            tc.compress(stacks, np.zeros(tc.n_hand_joints * len(lay.hands)), i * lay.period_ns)
        steps["requests"] = _rss_mib()
    elif role == "inference":
        from dextacwam_ros.policy.chunk_policy import ChunkPolicy, PolicyParams
        from dextacwam_ros.policy.tactile import TactileModel  # noqa: F401  (imports as the compressor's role)

        steps["imports"] = _rss_mib()
        pol = ChunkPolicy(lay, PolicyParams(warmup_runs=REQUESTS), src, ["head"])
        steps["loaded"] = _rss_mib()
        pol.warm_up()  # REQUESTS full chunk predictions (camera encodes, world model, action steps)
        steps["requests"] = _rss_mib()
    else:
        raise SystemExit(f"unknown role {role!r} (one of {ROLES})")
    return {"steps": {k: round(v, 1) for k, v in steps.items()}, "peak": round(_peak_mib(), 1)}


def weights_mib(config: str) -> dict[str, float]:
    """Weights each model process holds for `config`, MiB at the deployed dtypes (meta device)."""
    from dextacwam_ros.model import load_model_config
    from dextacwam_ros.model.dextacwam import build_model
    from dextacwam_ros.policy.loading import INFERENCE_SKIPS
    from dextacwam_ros.policy.tactile import PARTS

    cfg = load_model_config(config)
    sd = build_model(cfg, device="meta").state_dict()

    def under(k: str, parts: tuple[str, ...]) -> bool:
        return any(k == p or k.startswith(p + ".") for p in parts)

    def mib(keys: list[str]) -> float:
        return sum(sd[k].numel() * (4 if under(k, ("vae", "gray_to_rgb")) else 2) for k in keys) / 2**20

    comp = [k for k in sd if under(k, PARTS)] if cfg.has_tactile else []
    inf = [k for k in sd if not under(k, INFERENCE_SKIPS)]
    return {"compressor": round(mib(comp), 1), "inference": round(mib(inf), 1)}


def run_role(role: str) -> dict[str, Any]:
    out = subprocess.run([sys.executable, "-m", "benchmarks.bench_memory", "--role", role], cwd=ROOT,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def section_text(roles: dict[str, Any], weights: dict[str, dict[str, float]], wall_s: float) -> str:
    f = roles["imports"]["steps"]
    floor = f["imports"]
    comp, inf = roles["compressor"], roles["inference"]
    c_end, i_end = comp["steps"]["requests"], inf["steps"]["requests"]
    lines = [
        "## Process memory (compressor and inference)",
        "",
        (f"Measured by `python -m benchmarks.bench_memory` on {platform.machine()} ({wall_s:.0f} s): each role in a "
         f"fresh interpreter with the node's imports and the shipped checkpoint (`tiny_head`), {REQUESTS} requests "
         "after the warm-up, no ROS traffic (the nodes' executors and message buffers add to this in the stack: "
         "\"Stack\" above has their peak RSS)."),
        "",
        "| process | after imports (MiB) | model loaded | after warm-up | after requests | peak |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name in ROLES:
        s = roles[name]["steps"]
        lines.append(f"| {name} | {s['imports']} | {s.get('loaded', '')} | {s.get('warmed_up', '')} | "
                     f"{s.get('requests', '')} | {roles[name]['peak']} |")
    lines += [
        "",
        (f"Compressor / inference RSS after requests: **{c_end / i_end:.2f}** ({c_end} / {i_end} MiB); the target "
         f"is <= 0.5. The floor both processes pay before any weight is {floor} MiB: the interpreter "
         f"{f['python']}, numpy + rclpy + OpenCV +{f['numpy_rclpy_opencv'] - f['python']:.0f}, torch "
         f"+{f['torch'] - f['numpy_rclpy_opencv']:.0f}, the diffusers modules the LTX VAE and blocks come from "
         f"+{f['diffusers'] - f['torch']:.0f} (diffusers imports `torch._dynamo`, and with it sympy and "
         f"torch.distributed, at module level), the project's modules +{floor - f['diffusers']:.0f}. That floor is by "
         f"itself {floor / i_end:.2f} x the inference process, so at this scale the ratio cannot reach 0.5 "
         f"whatever the compressor holds; above the floor the compressor adds {c_end - floor:.0f} MiB and the "
         f"inference process {i_end - floor:.0f} MiB."),
        "",
        "Weights each process holds, by model config (exact, counted on the meta device at the deployed dtypes):",
        "",
        "| config | compressor process (MiB) | inference process (MiB) | ratio |",
        "|---|---:|---:|---:|",
    ]
    for name, w in weights.items():
        ratio = f"{w['compressor'] / w['inference']:.3f}" if w["inference"] else "n/a"
        lines.append(f"| {name} | {w['compressor']} | {w['inference']} | {ratio} |")
    p = weights.get("paper")
    if p:
        lines += ["", (f"At paper scale the weights alone put the compressor at {p['compressor'] / p['inference']:.2f} "
                       f"x the inference process; with the measured floor added to both, "
                       f"({floor} + {p['compressor']}) / ({floor} + {p['inference']}) = "
                       f"{(floor + p['compressor']) / (floor + p['inference']):.2f}: a projection from weights and "
                       "floor, not a measurement (activations are not included).")]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_memory", description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=ROLES, help="measure one role in this process and print JSON (internal)")
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    a = ap.parse_args(argv)
    if a.role:
        print(json.dumps(measure_role(a.role)))
        return 0
    t0 = time.perf_counter()
    roles = {r: run_role(r) for r in ROLES}
    weights = {c: weights_mib(c) for c in CONFIGS}
    text = section_text(roles, weights, time.perf_counter() - t0)
    print(text)
    if not a.no_write:
        write_section(DOCS / "benchmarks.md", "memory", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
