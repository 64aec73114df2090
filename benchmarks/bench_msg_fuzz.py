"""Fuzzed messages into every node of the running stack, more of them than the CI test sends.

    python -m benchmarks.bench_msg_fuzz [--rounds 3] [--seed 0] [--no-write]

Starts the five nodes and the monitor (one process each, real DDS), plays the demo bag until commands
flow, stops it, then publishes `rounds` passes over every class of every subscribed input (all ten
fingertips, both transports) while only fuzzed input arrives; afterwards plays the bag again. Records
in the `msg_fuzz` section of docs/benchmarks.md: cases and messages per class and per node, the counters
that moved, messages not counted or not diagnosed, chunks and changed commands during the fuzz, nodes
that died, and whether commands resumed from good input.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from benchmarks.report import DOCS, write_section

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3, help="passes over the longest class list")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT / "test"))  # the stack harness and the fuzz driver are test tooling
    from dextacwam_ros.ros_env import configure_ros_env

    configure_ros_env(domain_id=int(os.environ.get("DEXTACWAM_TEST_DOMAIN", 1 + os.getpid() % 100)))
    from msg_fuzz_driver import HEALTH_HOLD, NODES, FuzzDriver, FuzzProbe, fuzz_stopped_stack, resume_bag
    from stack_harness import start_stack

    from benchmarks.msg_fuzz import LatentGeometry, MsgFuzzer, subscriptions
    from dextacwam_ros.model.config import load_model_config

    cfg = load_model_config("tiny_head")
    latent = LatentGeometry(cfg.latent_channels, cfg.t_lat, *cfg.latent_hw)
    t_wall = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_msg_fuzz_") as tmp:
        b = start_stack(Path(tmp), overrides=HEALTH_HOLD)
        b.start("monitor_node")
        probe = FuzzProbe()
        targets = subscriptions(probe.lay, ("head",), latent)
        driver = FuzzDriver(probe, targets, MsgFuzzer(probe.lay, latent, seed=args.seed))
        try:
            fz = fuzz_stopped_stack(b, probe, driver, targets, rounds=args.rounds, ready_s=300, flow_s=120)
            try:
                t_resume = resume_bag(b, probe, ok_s=120, chunks_s=120)
                resumed = True
            except AssertionError:
                t_resume, resumed = fz.t_end, False
            with probe.lock:
                cmds_after = [q for t, q in probe.commands if t > t_resume]
            alive_reporting = [n for n in NODES if probe.latency_t.get(n, 0.0) > fz.t_end]
        finally:
            b.stop(grace_s=5.0)
            probe.close()
    wall = time.perf_counter() - t_wall
    tally = fz.tally
    miscount = {f"{n} {c}*": v for (n, c), v in fz.miscounted().items()}
    chunks_during, held, changed, dead_fuzz = len(fz.chunks_during), fz.held, len(fz.changed()), fz.dead
    by_node_class: dict[str, Counter] = {}
    for (node, cls), moved in tally.counted.items():
        by_node_class.setdefault(node, Counter())[cls] += int(sum(moved.values()))
    topics = {t.topics[0] for t in targets} | {t.topics[-1] for t in targets}
    finite = all(np.all(np.isfinite(q)) for q in cmds_after)
    lines = [
        (f"`python -m benchmarks.bench_msg_fuzz --rounds {args.rounds} --seed {args.seed}`: the five nodes and the monitor "
         "(one process each, real DDS) on the 2-core machine (shared with other jobs); the demo bag plays until commands "
         f"flow, stops, then only fuzzed messages arrive; {wall:.0f} s in all."),
        "",
        (f"- **{len(tally.by_class)} classes**, {tally.cases} cases, **{tally.messages} messages** into {len(targets)} "
         f"subscribed inputs ({len(topics)} topics, every fingertip and both transports)."),
        (f"- not counted or not diagnosed: **{len(tally.failures)}**; counters that moved by other than the messages "
         f"sent: **{len(miscount)}**{' ' + str(miscount) if miscount else ''}."),
        (f"- chunks observed after the bag stopped (before it played again): **{chunks_during}**; commands ticked during "
         f"the fuzz: {len(held)}, of which differ from the held command: **{changed}**."),
        (f"- nodes dead after the fuzz: **{len(dead_fuzz)}**{' ' + str(dead_fuzz) if dead_fuzz else ''}; nodes reporting on "
         f"/dextacwam/latency afterwards: {len(alive_reporting)}/{len(NODES)}; chunks from the replayed bag afterwards: "
         f"{'yes' if resumed else '**no**'} ({len(cmds_after)} commands, {'all finite' if finite else '**non-finite**'})."),
        "",
        "Rejections counted per node (each also reported on /diagnostics):",
        "",
        "| node | messages | counters that moved |",
        "|---|---|---|",
    ]
    for node in NODES:
        moved = Counter()
        for (n, _cls), m in tally.counted.items():
            if n == node:
                moved.update({k: int(v) for k, v in m.items()})
        keys_txt = ", ".join(f"`{k}` {v}" for k, v in sorted(moved.items()))
        lines.append(f"| {node} | {tally.by_node[node]} | {keys_txt} |")
    lines += ["", "Cases per class (a case is one message, an action chunk two), and the nodes that counted them:", "",
              "| class | cases | counted by |", "|---|---|---|"]
    for cls, n in sorted(tally.by_class.items()):
        nodes = ", ".join(f"{node} {c[cls]}" for node, c in sorted(by_node_class.items()) if cls in c)
        lines.append(f"| `{cls}` | {n} | {nodes} |")
    if tally.failures:
        lines += ["", "Not counted or not diagnosed:", ""] + [f"- {f}" for f in tally.failures[:30]]
    text = "## Fuzzed messages into the running stack\n\n" + "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section(DOCS / "benchmarks.md", "msg_fuzz", text)
    ok = not (tally.failures or miscount or chunks_during or changed or dead_fuzz or not resumed)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
