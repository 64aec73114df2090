"""How closely RTC's guidance pins a new chunk to the previous chunk's leftover prefix, by flow steps and beta.

    python -m benchmarks.rtc_probe --checkpoint C --dataset D [--episodes 4] [--s 27] [--d 11]
                                   [--steps 5 10 20] [--betas 0 1 2 5 10]

For anchor frames t of the dataset's episodes (every 18th, as training samples them): the inference node's
ChunkPolicy predicts chunk A from the observation at t (plain), then chunk B from the observation at t + s, once
unguided and once RTC-guided against A's leftover (A's steps s.., re-anchored onto the measured poses at t + s,
the delay d steps), for each number of flow steps and beta. Printed per (steps, beta), means over the pairs:
the largest hand-position gap in metres between B's first d steps and A's steps s..s+d-1 in the world frame (what
the executor's switch gap measures; beta 0 is the unguided chunk), and RTC's weighted prefix error in normalised
units. ROS-free; the observations are the deployed rule's (eval.rollout.observation_from_window). Prints only.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.rtc_probe", description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--stride", type=int, default=18)
    ap.add_argument("--s", type=int, default=27, help="steps between the two chunks' origins (the 0.9 s cadence)")
    ap.add_argument("--d", type=int, default=11, help="delay in steps (about 0.34 s obs -> chunk)")
    ap.add_argument("--steps", type=int, nargs="+", default=[5, 10, 20])
    ap.add_argument("--betas", type=float, nargs="+", default=[0.0, 1.0, 2.0, 5.0, 10.0])
    a = ap.parse_args(argv)

    import torch

    from benchmarks.bench_switch import measured
    from dextacwam_ros.core.rtc import RTCParams, SwitchParams
    from dextacwam_ros.dataset.store import DatasetStore
    from dextacwam_ros.eval.rollout import observation_from_window
    from dextacwam_ros.layout import load_layout
    from dextacwam_ros.model import load_checkpoint
    from dextacwam_ros.policy.chunk_policy import ChunkPolicy, PolicyParams
    from dextacwam_ros.policy.loading import ModelSource

    torch.set_num_threads(2)
    lay = load_layout()
    P = lay.period_ns
    store = DatasetStore(a.dataset)
    full = load_checkpoint(str(a.checkpoint))[0]
    src = ModelSource(checkpoint=str(a.checkpoint))
    cams = list(lay.cameras[: full.cfg.num_visual_views])
    eps = store.episodes_of(a.split)[: a.episodes]
    pairs = [(ep, t) for ep in eps for t in range(0, ep.n_frames - a.s - lay.chunk_len, a.stride)]
    stats = ChunkPolicy(lay, PolicyParams(warmup_runs=0), src, cams).stats  # the checkpoint's, as the node has them
    obs: dict[tuple[str, int], object] = {}
    for ep, t in pairs:
        for f in (t, t + a.s):
            if (ep.id, f) not in obs:
                obs[(ep.id, f)] = observation_from_window(full, ep, f, norm_stats=stats)
    print(f"{len(pairs)} pairs from {len(eps)} {a.split} episodes; s = {a.s}, d = {a.d}")
    print("| flow steps | beta | position gap over the first d steps, m (mean of pairs) | prefix error (normalised) | "
          "ms per guided chunk |")
    print("|---:|---:|---:|---:|---:|")
    for n in a.steps:
        pp = PolicyParams(warmup_runs=0, num_steps=n)
        for beta in a.betas:
            pol = ChunkPolicy(lay, pp, src, cams, SwitchParams("rtc"), RTCParams(beta=beta))
            gaps, errs, ms = [], [], []
            for ep, t in pairs:
                Ta, _ = measured(ep, lay, t)
                Tb, _ = measured(ep, lay, t + a.s)
                pol.guide.reset()  # A: nothing to guide against (a plain chunk, which the guide remembers)
                A = pol.predict_chunk(obs[(ep.id, t)], t * P, Ta, t * P, a.d * P / 1e9)
                t0 = time.perf_counter()
                # half a step under d periods, so that RTCParams.delay's ceil gives exactly d
                B = pol.predict_chunk(obs[(ep.id, t + a.s)], (t + a.s) * P, Tb, (t + a.s) * P, (a.d - 0.5) * P / 1e9)
                ms.append((time.perf_counter() - t0) * 1e3)
                ga = np.einsum("hij,khjl->khil", Ta, A.chunk.rel_T)  # world-frame targets [L, hands, 4, 4]
                gb = np.einsum("hij,khjl->khil", Tb, B.chunk.rel_T)
                gap = np.linalg.norm(ga[a.s:a.s + a.d, :, :3, 3] - gb[: a.d, :, :3, 3], axis=-1).max(axis=1)
                gaps.append(float(gap.mean()))
                if B.rtc is not None and B.rtc.guided:
                    errs.append(float(B.rtc.prefix_err_rms))
            err = f"{np.mean(errs):.3f}" if errs else "n/a"
            print(f"| {n} | {beta:g} | {np.mean(gaps):.4f} | {err} | {np.median(ms):.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
