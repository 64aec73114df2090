"""Drive a running stack with the seeded message fuzzer (benchmarks.msg_fuzz) and account for every message.

`FuzzProbe` is the test Probe that tells fuzzed messages (header.frame_id == FUZZ_FRAME) from what the
stack publishes on the same topics, survives malformed diagnostics and notes when each node last
reported on /dextacwam/latency. `FuzzDriver.run(waves)` publishes the waves group by group (no two
messages of a group are counted by the same counter of the same node) and, for every message, waits
until each consumer counted it and reported the component on /diagnostics.

`fuzz_stopped_stack` and `resume_bag` are the phases the CI test (test_stack_msg_fuzz.py) and the
benchmark (benchmarks/bench_msg_fuzz.py) share: the demo bag plays until commands flow and stops, only
fuzzed input arrives, then the bag plays again. The test asserts on the `FuzzSession`, the benchmark
reports it.
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stack_harness import DEMO_BAG, Probe, model_ready, replay_args

import msg_adapters as ma
from benchmarks.msg_fuzz import FUZZ_FRAME, Case, MsgFuzzer, Target, build_rclpy

EXEC = "dextacwam/executor_node/executor"
INFER = "dextacwam/inference_node/inference"
NODES = ("camera_node", "tactile_node", "compressor_node", "inference_node", "executor_node", "monitor_node")
# a refused message's ERROR stays on /diagnostics this long (s), so an observer that drops a few
# /diagnostics messages under load still sees it
HEALTH_HOLD = {n: ["health_hold_s:=6.0"] for n in NODES}


class FuzzProbe(Probe):
    def __init__(self) -> None:
        self.latency_t: dict[str, float] = {}
        self.latency_stamp: dict[str, int] = {}  # node -> header stamp of its newest /dextacwam/latency report
        self.diag_stamped: list[tuple[int, str, int, str]] = []  # (header stamp, name, level, message)
        super().__init__()

    @staticmethod
    def _fuzzed(msg: Any) -> bool:
        return msg.header.frame_id == FUZZ_FRAME

    def _on_diag(self, msg: Any) -> None:
        if self._fuzzed(msg):
            return
        super()._on_diag(msg)
        stamp = ma.stamp_ns(msg)
        with self.lock:
            self.diag_stamped += [(stamp, st.name, ma.status_level(st), st.message) for st in msg.status]

    def _on_latency(self, msg: Any) -> None:
        if self._fuzzed(msg):
            return
        super()._on_latency(msg)
        now = time.monotonic()
        with self.lock:
            for st in msg.status:
                self.latency_t[st.hardware_id or st.name] = now
                self.latency_stamp[st.hardware_id or st.name] = ma.stamp_ns(msg)

    def _on_cmd(self, msg: Any) -> None:
        if not self._fuzzed(msg):
            super()._on_cmd(msg)

    def _on_target(self, hand: str, msg: Any) -> None:
        if not self._fuzzed(msg):
            super()._on_target(hand, msg)

    def _on_chunk(self, msg: Any) -> None:
        if not self._fuzzed(msg):
            super()._on_chunk(msg)

    def counter_sum(self, node: str, prefix: str) -> float:
        with self.lock:
            vals = self.latency.get(node, {})
            return sum(float(v) for k, v in vals.items() if k.startswith(prefix))

    def counter_state(self, node: str, prefix: str) -> tuple[float, int]:
        """(sum of the counters, stamp of the report that carried them)."""
        with self.lock:
            return self.counter_sum(node, prefix), self.latency_stamp.get(node, 0)

    def diag_after(self, name: str, stamp_ns: int) -> tuple[int, str, int, str] | None:
        """A WARN-or-worse status `name` its node published at or after stamp_ns (its own clock)."""
        with self.lock:
            for d in reversed(self.diag_stamped[-3000:]):  # arrival order, several nodes: no early stop
                if d[0] >= stamp_ns and d[1] == name and d[2] >= ma.WARN:
                    return d
        return None

    def counter_keys(self, node: str, prefix: str) -> dict[str, float]:
        with self.lock:
            return {k: float(v) for k, v in self.latency.get(node, {}).items() if k.startswith(prefix)}


@dataclass
class FuzzTally:
    """What a run sent and what the stack counted."""

    messages: int = 0
    cases: int = 0
    by_class: Counter = field(default_factory=Counter)  # cases per class
    by_node: Counter = field(default_factory=Counter)  # rejections counted and diagnosed, per node
    expected: Counter = field(default_factory=Counter)  # (node, counter prefix) -> messages it must count
    counted: dict[tuple[str, str], Counter] = field(default_factory=lambda: defaultdict(Counter))  # (node, class) -> counter keys
    texts: dict[tuple[str, str], str] = field(default_factory=dict)  # (node, class) -> a /diagnostics message
    failures: list[str] = field(default_factory=list)


def _qos() -> Any:
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)


def groups(wave: Sequence[tuple[Target, str]]) -> list[list[tuple[Target, str]]]:
    """Split a wave so no two of its messages are counted by the same (node, counter) pair: a node that
    keeps only the newest frame of a stream (camera raw and compressed share one) then counts each."""
    out: list[tuple[set[tuple[str, str]], list[tuple[Target, str]]]] = []
    for t, cls in wave:
        keys = {(c.node, c.counter) for c in t.consumers}
        for used, items in out:
            if not used & keys:
                used |= keys
                items.append((t, cls))
                break
        else:
            out.append((set(keys), [(t, cls)]))
    return [items for _, items in out]


class FuzzDriver:
    def __init__(self, probe: FuzzProbe, targets: Sequence[Target], fuzzer: MsgFuzzer) -> None:
        self.probe = probe
        self.fuzzer = fuzzer
        self.pubs: dict[str, Any] = {}
        from msg_adapters import RclpyFactory

        for t in targets:
            for topic, msgtype in zip(t.topics, t.msgtypes, strict=True):
                if topic not in self.pubs:
                    self.pubs[topic] = probe.node.create_publisher(RclpyFactory.msg_class(msgtype), topic, _qos())

    def wait_connected(self, timeout_s: float = 20.0) -> None:
        """Every publisher has matched its subscribers (the nodes), before anything is sent."""
        t0 = time.monotonic()
        while any(p.get_subscription_count() == 0 for p in self.pubs.values()):
            missing = [t for t, p in self.pubs.items() if p.get_subscription_count() == 0]
            assert time.monotonic() - t0 < timeout_s, f"no subscriber on {missing}"
            time.sleep(0.1)

    def run(self, waves: Sequence[Sequence[tuple[Target, str]]], tally: FuzzTally, timeout_s: float = 15.0) -> FuzzTally:
        for wave in waves:
            for group in groups(wave):
                self._run_group(group, tally, timeout_s)
        return tally

    def _run_group(self, group: list[tuple[Target, str]], tally: FuzzTally, timeout_s: float) -> None:
        probe = self.probe
        now = probe.now_ns()
        cases: list[tuple[Target, Case]] = [(t, self.fuzzer.case(t, cls, now)) for t, cls in group]
        base = {(c.node, c.counter): probe.counter_sum(c.node, c.counter) for t, _ in cases for c in t.consumers}
        keys0 = {(c.node, c.counter): probe.counter_keys(c.node, c.counter) for t, _ in cases for c in t.consumers}
        for _t, case in cases:
            for m in case.messages:
                self.pubs[m.topic].publish(build_rclpy(m.msgtype, m.fields))
                tally.messages += 1
            tally.cases += 1
            tally.by_class[case.cls] += 1
        pending = {(c.node, c.counter): (t, case, c) for t, case in cases for c in t.consumers}
        tally.expected.update(pending.keys())
        # the node publishes its counters and then its health in one call, under one stamp: the status
        # published with (or after) the report that carried the count shows the refusal
        counted_at: dict[tuple[str, str], int] = {}
        t0 = time.monotonic()
        while pending:
            for key, (_t, case, c) in list(pending.items()):
                total, stamp = probe.counter_state(*key)
                if key not in counted_at and total >= base[key] + 1:
                    counted_at[key] = stamp
                d = probe.diag_after(f"dextacwam/{c.node}/{c.component}", counted_at[key]) if key in counted_at else None
                if d is not None:
                    tally.texts.setdefault((c.node, case.cls), d[3])
                    moved = {k: v - keys0[key].get(k, 0.0) for k, v in probe.counter_keys(*key).items()
                             if v != keys0[key].get(k, 0.0)}
                    tally.counted[(c.node, case.cls)].update(moved)
                    tally.by_node[c.node] += 1
                    del pending[key]
            if time.monotonic() - t0 > timeout_s:
                for key, (t, case, c) in pending.items():
                    state = "counted, no /diagnostics entry" if key in counted_at else "not counted"
                    tally.failures.append(f"{t.name} {case.cls} ({case.detail}) -> {c.node} {c.counter}*: {state}")
                return
            time.sleep(0.05)

    def totals(self, keys: Sequence[tuple[str, str]]) -> dict[tuple[str, str], float]:
        return {k: self.probe.counter_sum(*k) for k in keys}

    def settle(self, t: float, nodes: Sequence[str] = NODES, timeout_s: float = 60.0) -> None:
        """Wait until every node reported on /dextacwam/latency after t (its counters are current)."""
        def missing() -> list[str]:
            return [n for n in nodes if self.probe.latency_t.get(n, 0.0) <= t]

        try:
            self.probe.wait_for(lambda: not missing(), timeout_s, "a /dextacwam/latency report from every node")
        except AssertionError as exc:
            raise AssertionError(f"no /dextacwam/latency report after the mark from {missing()}") from exc


@dataclass
class FuzzSession:
    """What one fuzz phase sent, what the stack counted and what it commanded meanwhile."""

    tally: FuzzTally
    keys: list[tuple[str, str]]  # (node, counter prefix) of every consumer
    before: dict[tuple[str, str], float]
    after: dict[tuple[str, str], float]
    t_stop_ns: int  # the bag stopped (probe clock)
    t_bad_ns: int  # the hold after the bag's last chunk was seen; from here only fuzzed input
    t_end: float  # monotonic, the fuzz done
    t_end_ns: int
    chunks_during: list[int]  # stamps of chunks computed after the bag stopped
    held: list[np.ndarray]  # hand commands ticked during the fuzz (by their tick stamps)
    held_stamps: list[int]
    dead: list[str]  # nodes dead at the end of the fuzz

    def miscounted(self) -> dict[tuple[str, str], tuple[float, int]]:
        """(node, counter): (counted, sent) where they differ."""
        return {k: (self.after[k] - self.before[k], self.tally.expected[k]) for k in self.keys
                if self.after[k] - self.before[k] != self.tally.expected[k]}

    def changed(self) -> list[tuple[int, float]]:
        """(index, ms after the hold) of held commands that differ from the first."""
        return [(i, (s - self.t_bad_ns) / 1e6) for i, (q, s) in enumerate(zip(self.held, self.held_stamps, strict=True))
                if not np.array_equal(self.held[0], q)]


def fuzz_stopped_stack(b: Any, probe: FuzzProbe, driver: FuzzDriver, targets: Sequence[Target], rounds: int,
                       ready_s: float = 150.0, flow_s: float = 90.0) -> FuzzSession:
    """Play the demo bag until commands flow, stop it, wait for the hold, then run `rounds` passes of the
    fuzzer over every class of `targets` while only fuzzed input arrives."""
    from benchmarks.msg_fuzz import plan

    lay = probe.lay
    probe.wait_for(model_ready(probe), ready_s, "inference node ready")
    b.start("bag_replay", replay_args(DEMO_BAG, "loop:=true"))
    probe.wait_for(lambda: len(probe.commands) > 30, flow_s, "commands flowing")
    driver.wait_connected()
    b.stop(names=["bag_replay"])
    t_stop_ns = probe.now_ns()
    # judged by the statuses' own stamps (this subscriber may take them in late, under load): a chunk plays
    # its steps at their observation time, so none computed from the bag plays past its last stamp plus
    # one chunk; a hold reported after that is the hold the fuzz must not move
    played_out_ns = t_stop_ns + lay.chunk_len * lay.period_ns

    def quiet() -> bool:
        return (any(n == EXEC and lv == ma.ERROR and s > played_out_ns for s, n, lv, _ in probe.diag_stamped)
                and any(n == INFER and lv == ma.STALE and s > played_out_ns for s, n, lv, _ in probe.diag_stamped))

    probe.wait_for(quiet, 60, "executor holding and inference refusing stale input after the bag stopped")
    t_bad, t_bad_ns = time.monotonic(), max(probe.now_ns(), played_out_ns)
    driver.settle(t_bad)
    keys = sorted({(c.node, c.counter) for t in targets for c in t.consumers})
    before = driver.totals(keys)
    tally = driver.run(plan(targets, rounds=rounds), FuzzTally())
    t_end, t_end_ns = time.monotonic(), probe.now_ns()
    driver.settle(t_end)
    after = driver.totals(keys)
    # nothing may be computed from the bad input: judged by the stack's own stamps (chunk t_obs, command
    # tick times), since this subscriber's arrival times lag under load
    with probe.lock:
        chunks_during = [s for s in probe.chunk_stamps if s > t_stop_ns]
        held_cmds = [(q, s) for (_, q), s in zip(probe.commands, probe.command_stamps, strict=True) if t_bad_ns < s <= t_end_ns]
    return FuzzSession(tally, keys, before, after, t_stop_ns, t_bad_ns, t_end, t_end_ns, chunks_during,
                       [q for q, _ in held_cmds], [s for _, s in held_cmds], [c.name for c in b.dead()])


def resume_bag(b: Any, probe: FuzzProbe, ok_s: float = 90.0, chunks_s: float = 60.0) -> float:
    """Play the demo bag again; wait for the executor's OK and two chunks from it. Returns the monotonic
    time the bag was started (AssertionError naming what did not come)."""
    t_resume = time.monotonic()
    b.start("bag_replay", replay_args(DEMO_BAG, "loop:=true"))
    probe.wait_for(lambda: any(d.name == EXEC and d.level == ma.OK and d.t > t_resume for d in probe.diag), ok_s,
                   "executor playing a chunk from the replayed bag after the fuzz")
    probe.wait_for(lambda: len([t for t in probe.chunks if t > t_resume]) >= 2, chunks_s, "chunks after the fuzz")
    return t_resume
