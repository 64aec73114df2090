"""Seeded fuzzing: damaged copies of real bags through open_bag, recover=True, the replay Player and the dataset builder.

Each path must end in a result or one of the project's errors naming the file (and, for damaged MCAP bytes,
the byte offset); never hang, never raise anything else (MemoryError included: the address space is capped);
recover=True must return a prefix of the undamaged read.
"""

from __future__ import annotations

from collections import Counter

import pytest

from dextacwam_ros.bagio import fuzz

N_CASES = 300
SEED = 20250101
pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    return fuzz.make_bases(tmp_path_factory.mktemp("fuzz_bases"), demo=True)


def test_plan_is_deterministic_and_covers_every_kind(bases):
    a, b = fuzz.plan(bases, N_CASES, SEED), fuzz.plan(bases, N_CASES, SEED)
    assert a == b and len(a) == N_CASES
    assert a != fuzz.plan(bases, N_CASES, SEED + 1)
    kinds = Counter(c.kind for c in a)
    assert set(kinds) == {"truncate_at", *fuzz.WEIGHTS}, kinds
    full = fuzz.plan(bases, 2000, SEED)  # a larger run truncates at every record boundary of the small bags
    at = {(c.base, c.args[0]) for c in full if c.kind == "truncate_at"}
    assert at == {(b.name, off) for b in bases.values() if b.name in ("tiny", "demo_small") for off, _, _ in b.records}


def test_fuzzed_bags_end_in_specific_errors_or_prefix_reads(bases, tmp_path):
    cases = fuzz.plan(bases, N_CASES, SEED)
    outcomes: Counter[tuple[str, str]] = Counter()
    problems = []
    with fuzz.memory_cap():
        for r in fuzz.run_all(bases, cases, tmp_path, dataset_every=4):
            outcomes.update(r.outcomes.items())
            problems += [f"{r.case.name}: {p}" for p in r.problems]
    assert not problems, "\n".join(problems[:20])
    assert not [k for k in outcomes if k[1] == "hang" or k[1].startswith("uncaught")]
    # the cases are not all refused at open: recovery, replay and the dataset builder all get work
    assert outcomes[("recover", "ok")] > N_CASES // 2
    assert outcomes[("open", "BagCorruptError")] > N_CASES // 3
    assert outcomes[("replay", "ok")] > 0 and outcomes[("dataset", "ok")] > 0
    assert outcomes[("open", "ok")] > 0 and outcomes[("open", "BagFormatError")] > 0


def test_recover_returns_the_messages_before_a_truncation(bases, tmp_path):
    base = bases["demo_small"]
    chunk = [off for off, op, _ in base.records if op == fuzz.Opcode.CHUNK][5]
    target = fuzz.apply(fuzz.Case("demo_small", "truncate_at", (chunk + 40,)), base, tmp_path / "cut")
    got, stats = fuzz._read(target, True)
    assert 0 < len(got) < len(base.messages) and got == base.messages[: len(got)]
    assert stats["defects"] and f"at byte offset {chunk}" in stats["defects"][0]
