"""Why the executor clamps: the shape of predicted chunks against recorded ones, on held-out episodes.

    python -m benchmarks.chunk_shape --checkpoint NAME=PATH [--checkpoint NAME=PATH ...] \
        [--dataset runs/eval/dataset] [--stride 27] [--noise-scale 0 1] [--no-write]

For every window of the validation episodes (anchors every `stride` frames whose 54 action rows all lie
inside the episode) and every checkpoint and initial-noise scale, the chunk is predicted as the nodes do
(ChunkPredictor, the checkpoint's statistics, its inference seed) and denormalised. Reported, next to the
recorded chunk of the same window:

- first-step offset: |translation| of step 0 of each arm's relative pose (the anchor is the identity, so
  this is the jump the executor must make when the chunk starts);
- per-step excess: the share of consecutive steps whose change exceeds the executor's per-tick limits
  (`ExecutorParams`: translation, rotation, hand joints), i.e. steps that would be clamped if played;
- hand step-0 offset: max |hand target[0] - measured hand joints| over the joints.

The recorded chunks never exceed the limits; a predicted chunk that does is what the clamped-tick share of
the demo counts. Regenerates the `chunk-shape` section of docs/results.md.
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import numpy as np
import torch

from benchmarks.report import DOCS, write_section
from dextacwam_ros.core import se3
from dextacwam_ros.core.executor import ExecutorParams
from dextacwam_ros.dataset import DatasetStore
from dextacwam_ros.eval.rollout import observation_from_window
from dextacwam_ros.model import ChunkPredictor, load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
ARMS = ("left_rel_pose", "right_rel_pose")


def chunk_shape(actions: np.ndarray, q_now: np.ndarray, lay, lim: ExecutorParams) -> dict[str, list[float]]:
    """Per-window figures of one raw chunk [54, A] (see the module docstring)."""
    A = lay.action
    out: dict[str, list[float]] = {"tr0": [], "dtr": [], "drot": [], "dq": [], "q0": []}
    for arm in ARMS:
        v = actions[:, A.slice(arm)]
        out["tr0"].append(float(np.linalg.norm(v[0, :3])))
        out["dtr"] += list(np.linalg.norm(np.diff(v[:, :3], axis=0), axis=1))
        R = se3.rel9_to_matrix(v)[:, :3, :3]
        out["drot"] += list(se3.rotation_angle(np.einsum("kji,kjl->kil", R[:-1], R[1:])))
    q = actions[:, A.slice("hand_targets")]
    out["dq"] += list(np.abs(np.diff(q, axis=0)).max(axis=1))
    out["q0"].append(float(np.abs(q[0] - q_now).max()))
    return out


def measure(model, stats, store: DatasetStore, stride: int, noise: float | None, lim: ExecutorParams) -> dict:
    """Figures over all windows for one checkpoint at one noise scale (None: the recorded chunks)."""
    lay = store.layout
    pred = None if noise is None else ChunkPredictor(model, num_steps=model.cfg.inference.num_steps,
                                                     seed=model.cfg.inference.seed, noise_scale=noise)
    acc: dict[str, list[float]] = {}
    windows = 0
    for ep in store.episodes_of("val"):
        for t in ep.anchors()[::stride]:
            w = ep.window(int(t), mode="uniform")
            if int(np.asarray(w.chunk.mask).sum()) < lay.chunk_len:
                continue
            st = ep.state(int(t))
            q_now = np.concatenate([st[lay.state.slice(f"{h}_hand_joints")] for h in lay.hands])
            if pred is None:
                a = np.asarray(w.chunk.actions, dtype=np.float64)
            else:
                obs = observation_from_window(model, ep, int(t), norm_stats=stats, window=w)
                an = np.asarray(pred.predict(obs).actions, dtype=np.float64).reshape(lay.chunk_len, -1)
                a = stats.denormalize_chunk(an)
            for k, v in chunk_shape(a, q_now, lay, lim).items():
                acc.setdefault(k, []).extend(v)
            windows += 1
    x = {k: np.asarray(v) for k, v in acc.items()}
    return {
        "windows": windows,
        "tr0_mm": 1000 * float(x["tr0"].mean()),
        "tr0_over": float((x["tr0"] > lim.max_trans_m_per_tick).mean()),
        "dtr_over": float((x["dtr"] > lim.max_trans_m_per_tick).mean()),
        "drot_over": float((x["drot"] > lim.max_rot_rad_per_tick).mean()),
        "dq_over": float((x["dq"] > lim.max_hand_rad_per_tick).mean()),
        "q0_rad": float(x["q0"].mean()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", action="append", required=True, metavar="NAME=PATH")
    ap.add_argument("--dataset", type=Path, default=ROOT / "runs" / "eval" / "dataset")
    ap.add_argument("--stride", type=int, default=27)
    ap.add_argument("--noise-scale", type=float, nargs="+", default=[0.0, 1.0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    lim = ExecutorParams()
    rows, store = [], None
    for spec in a.checkpoint:
        name, _, path = spec.partition("=")
        if not path:
            raise SystemExit(f"--checkpoint {spec!r}: expected NAME=PATH")
        model, stats, _ = load_checkpoint(path)
        if stats is None:
            raise SystemExit(f"{path}: no normalisation statistics embedded; cannot denormalise its chunks")
        store = DatasetStore(a.dataset, layout=model.cfg.lay)
        if not rows:
            rows.append(("recorded chunks", "-", measure(model, stats, store, a.stride, None, lim)))
        for ns in a.noise_scale:
            rows.append((f"{name} (`{path}`)", f"{ns:g}", measure(model, stats, store, a.stride, ns, lim)))
    assert store is not None
    seeds = store.manifest.get("params", {}).get("seed")
    ds_name = a.dataset.relative_to(ROOT) if a.dataset.is_relative_to(ROOT) else a.dataset
    lines = [
        "## Chunk shape: why the executor clamps",
        "",
        f"Generated by `python -m benchmarks.chunk_shape`: dataset `{ds_name}` "
        f"(validation episodes {[e.id for e in store.episodes_of('val')]}, dataset seed {seeds}), an anchor every "
        f"{a.stride} frames, {platform.machine()} CPU. Limits from `ExecutorParams`: "
        f"{lim.max_trans_m_per_tick} m, {lim.max_rot_rad_per_tick} rad, {lim.max_hand_rad_per_tick} rad per tick.",
        "",
        "| chunks | noise scale | windows | step-0 offset (mm) | step 0 over limit | steps over trans. limit "
        "| steps over rot. limit | steps over hand limit | hand step-0 offset (rad) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, ns, r in rows:
        lines.append(f"| {name} | {ns} | {r['windows']} | {r['tr0_mm']:.1f} | {100 * r['tr0_over']:.1f} % | "
                     f"{100 * r['dtr_over']:.1f} % | {100 * r['drot_over']:.1f} % | {100 * r['dq_over']:.1f} % | "
                     f"{r['q0_rad']:.3f} |")
    lines += [
        "",
        "Step 0 of a relative chunk is one tick from the anchor, so its offset should be a few mm, as recorded. "
        "The hand targets lead the measured joints (they are commands), so even the recorded hand step-0 "
        "offset is above the per-tick limit; the executor compares against its previous command, not the "
        "measured joints, once it plays.",
    ]
    text = "\n".join(lines)
    print(text)
    if not a.no_write:
        write_section(DOCS / "results.md", "chunk-shape", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
