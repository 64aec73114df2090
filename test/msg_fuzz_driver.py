"""Drive a running stack with the seeded message fuzzer (benchmarks.msg_fuzz) and account for every message.

`FuzzProbe` is the test Probe that tells fuzzed messages (header.frame_id == FUZZ_FRAME) from what the
stack publishes on the same topics, survives malformed diagnostics and notes when each node last
reported on /dextacwam/latency. `FuzzDriver.run(waves)` publishes the waves group by group (no two
messages of a group are counted by the same counter of the same node) and, for every message, waits
until each consumer counted it and reported the component on /diagnostics.
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from stack_harness import Probe

import msg_adapters as ma
from benchmarks.msg_fuzz import FUZZ_FRAME, Case, MsgFuzzer, Target, build_rclpy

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
