"""Fuzzed bags through every reading path (dextacwam_ros.bagio.fuzz), thousands of seeded cases.

    python -m benchmarks.bench_fuzz_bags [--cases 3000] [--seed 0] [--no-write]

Records the number of cases, the damage kinds, the outcome classes of each path (open_bag, recover=True,
replay Player, dataset builder on every 4th case of the recorder bag), hangs, rule violations and the
slowest case in its section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from benchmarks.report import DOCS, write_section
from dextacwam_ros.bagio import fuzz

PATHS = ("open", "recover", "replay", "dataset")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dataset-every", type=int, default=4, help="dataset builder on every k-th case of its bag")
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_fuzz_") as tmp:
        work = Path(tmp)
        bases = fuzz.make_bases(work / "bases")
        cases = fuzz.plan(bases, args.cases, args.seed)
        outcomes = {p: Counter() for p in PATHS}
        problems: list[str] = []
        slowest = (0.0, "")
        with fuzz.memory_cap() as cap:
            for i, r in enumerate(fuzz.run_all(bases, cases, work, dataset_every=args.dataset_every)):
                for p, o in r.outcomes.items():
                    outcomes[p][o] += 1
                problems += [f"{r.case.name}: {p}" for p in r.problems]
                slowest = max(slowest, (r.seconds, r.case.name))
                if (i + 1) % 250 == 0:
                    print(f"{i + 1}/{len(cases)} cases, {len(problems)} problems", file=sys.stderr)
        base_sizes = {b.name: (b.storage.stat().st_size, len(b.messages), len(b.records)) for b in bases.values()}
    wall = time.perf_counter() - t0
    hangs = sum(c["hang"] for c in outcomes.values())
    uncaught = sum(n for c in outcomes.values() for o, n in c.items() if o.startswith("uncaught"))
    kinds = Counter(c.kind for c in cases)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    lines = [
        f"`python -m benchmarks.bench_fuzz_bags --cases {args.cases} --seed {args.seed}`: {len(cases)} cases, "
        f"{wall:.0f} s on the 2-core machine (shared with other jobs), address space capped at {cap / 2**30:.2f} GiB "
        f"(present size + 1 GiB), peak RSS {rss_mb:.0f} MB.",
        "",
        f"- hangs: **{hangs}**; uncaught exceptions (anything but `Bag*Error` / `ReplayError` / `DatasetError`): "
        f"**{uncaught}**; rule violations (error not naming the file, MCAP damage without a byte offset, "
        f"recover=True not a prefix of the undamaged read): **{len(problems)}**",
        f"- slowest case: `{slowest[1]}`, {slowest[0]:.2f} s for all its paths",
        "- bases (storage bytes, messages, top-level MCAP records): "
        + ", ".join(f"{k} {s} B / {m} / {r}" for k, (s, m, r) in base_sizes.items()),
        "- damage kinds: " + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())),
        "",
        "| path | cases | outcomes |",
        "|---|---|---|",
    ]
    for p in PATHS:
        c = outcomes[p]
        lines.append(f"| {p} | {sum(c.values())} | " + ", ".join(f"{o} {n}" for o, n in c.most_common()) + " |")
    if problems:
        lines += ["", "Violations (first 10):", ""] + [f"- {p}" for p in problems[:10]]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section(DOCS / "benchmarks.md", "fuzz_bags", "## Fuzzed bags\n\n" + text)
    return 1 if hangs or uncaught or problems else 0


if __name__ == "__main__":
    sys.exit(main())
