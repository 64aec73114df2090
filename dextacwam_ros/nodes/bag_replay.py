"""bag_replay: publish a bag's messages at their recorded relative times (rate, loop, offset, remap, restamp, /clock).

    ros2 run dextacwam_ros bag_replay --ros-args -p bag:=bags/demo -p rate:=1.0
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from dextacwam_ros.bagio import BagError
from dextacwam_ros.core import realtime
from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.stack_params import ShmPrefaultParams
from dextacwam_ros.layout import load_layout
from dextacwam_ros.nodes.common import declare_configs, start_shm_prefault
from dextacwam_ros.nodes.runner import run_node
from dextacwam_ros.replay import (
    Player,
    Progress,
    ReplayConfigError,
    ReplayError,
    ReplayMessageError,
    ReplayParams,
    Timeline,
    qos_for,
)
from msg_adapters import RclpyFactory, ns_to_time


def _qos(topic: str, msgtype: str) -> QoSProfile:
    spec = qos_for(topic, msgtype)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == "transient_local" else DurabilityPolicy.VOLATILE,
    )


class BagReplayNode(Node):
    """Wires a ROS-free Player to one rclpy publisher per replayed topic; ends itself when done."""

    def __init__(self) -> None:
        super().__init__("bag_replay")
        configs = declare_configs(self, "bag_replay")
        self.p = p = configs[ReplayParams]
        start_shm_prefault(self, configs[ShmPrefaultParams])  # as every stack node (nodes/common.py)
        cfg = p.config()
        lay = load_layout(p.layout_file or None)
        bag = p.bag
        self.player = Player(bag, cfg, lay.period_ns, self._publish, late_threshold_ms=p.late_threshold_ms,
                             on_bad_message=self._on_bad_message)
        classes, no_class = {}, {}
        for t_in, mt in self.player.msgtypes.items():
            try:
                classes[t_in] = RclpyFactory.msg_class(mt)
            except (ImportError, AttributeError, ValueError):
                no_class[t_in] = mt
        if no_class:
            if cfg.topics:
                raise ReplayConfigError(f"no installed message package for requested topics {no_class}")
            self.get_logger().warning(f"skipping {len(no_class)} topics without an installed message package: {no_class}")
            self.player.drop_topics(set(no_class))
        self._pubs: dict[str, Any] = {}
        for t_in, t_out in self.player.topic_map.items():
            self._pubs[t_out] = self.create_publisher(classes[t_in], t_out, _qos(t_in, self.player.msgtypes[t_in]))
        self.cfg = cfg
        self._clock_pub = None
        if cfg.publish_clock:
            self._clock_pub = self.create_publisher(Clock, "/clock", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
            self.create_timer(1.0 / p.clock_rate_hz, self._publish_clock)
        b = self.player.bag
        skipped = f"; unknown types skipped: {sorted(b.unknown_topics)}" if b.unknown_topics else ""
        self.get_logger().info(
            f"replaying {bag}: {len(self._pubs)} topics, {self.player.per_loop} messages, {b.duration_ns / 1e9:.2f} s, "
            f"rate {cfg.rate:g}, loop {cfg.loop}, offset {cfg.start_offset_s:g} s, restamp {cfg.restamp}{skipped}"
        )
        self.finished = False
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="bag-replay", daemon=False)
        self._thread.start()

    def _wait_for_subscribers(self) -> bool:
        """Wait (bounded by wait_for_subscribers_s) until each replayed topic has a subscriber; False if stopped."""
        deadline = time.monotonic() + self.p.wait_for_subscribers_s
        while True:
            alone = [t for t, pub in self._pubs.items() if pub.get_subscription_count() == 0]
            if not alone or time.monotonic() >= deadline:
                break
            if self.player.stop_event.wait(0.05):
                return False
        if alone and self.p.wait_for_subscribers_s > 0:
            self.get_logger().warning(f"starting without subscribers on {len(alone)} topics: {alone[:5]}")
        return True

    def _drain(self) -> None:
        """Wait until subscribers acknowledged the last messages (reliable QoS), bounded by drain_timeout_s."""
        deadline = time.monotonic() + self.p.drain_timeout_s
        for pub in self._pubs.values():
            left = deadline - time.monotonic()
            if left <= 0 or not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                self.get_logger().warning("not every subscriber acknowledged the last messages in time")
                return

    def _publish(self, topic: str, data: bytes) -> None:
        self._pubs[topic].publish(data)  # serialized CDR goes out as is

    def _publish_clock(self) -> None:
        if self._clock_pub is not None:
            self._clock_pub.publish(Clock(clock=ns_to_time(self.player.clock_ns())))

    def _on_loop(self, loop: int, tl: Timeline) -> None:
        if self.cfg.restamp:
            self.get_logger().info(
                f"loop {loop}: header.stamp = {tl.start_ns} + (original - {tl.bag_t0_ns} + {loop} * {tl.loop_len_ns}) / {tl.rate:g} ns"
            )
        elif loop > 0:
            self.get_logger().info(f"loop {loop}: original stamps restart (time goes backwards by {tl.loop_len_ns / 1e9:.3f} s)")

    def _on_progress(self, pr: Progress) -> None:
        self.get_logger().info(pr.line())

    def _on_bad_message(self, topic: str, exc: ReplayMessageError) -> None:
        if self.player.bad_messages[topic] == 1:  # once per topic (a looping bag repeats it); all are counted
            self.get_logger().warning(f"not replayed (counted in the report): {exc}")

    def _run(self) -> None:
        prio, why = realtime.apply("thread")  # the publishing thread (stack.NodeSpec)
        self.get_logger().info(f"publishing thread: {why or f'SCHED_FIFO priority {prio}' if prio else 'normal scheduling'}")
        try:
            if self.player.stop_event.wait(self.p.start_delay_s) or not self._wait_for_subscribers():
                return
            stats = self.player.run(on_progress=self._on_progress, progress_period_s=self.p.progress_period_s, on_loop=self._on_loop)
            self._drain()
            self.get_logger().info(f"replay done ({self.player.loops_done} loop(s)): {stats.format()}")
            if self.p.report_path:
                Path(self.p.report_path).write_text(json.dumps(self.player.report(), indent=1), encoding="utf-8")
        except BaseException as exc:  # noqa: BLE001 - reported, then the process ends
            self.error = exc
            self.get_logger().error(f"replay failed: {type(exc).__name__}: {exc}")
        finally:
            self.finished = True

    def on_shutdown(self) -> None:
        if not self.finished:
            self.get_logger().warning("stopping before the end of the replay (signal or executor error)")
        self.player.stop()
        self._thread.join(timeout=3.0)
        self.player.close()


def main(args: list[str] | None = None) -> int:
    sys.setswitchinterval(0.0005)  # the prefetch thread must not hold the GIL across a due time (default 5 ms)
    holder: list[BagReplayNode] = []

    def factory() -> BagReplayNode:
        try:
            holder.append(BagReplayNode())
        except (BagError, ReplayError, ParamError) as exc:  # a clear one-line error instead of a traceback
            print(f"bag_replay: {type(exc).__name__}: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
        return holder[0]

    rc = run_node(factory, args)
    if holder and holder[0].error is not None:
        return 1
    return rc


if __name__ == "__main__":
    sys.exit(main())
