"""ROS-free bag player: streams a bag, waits for each message's due time, restamps, hands bytes to `publish`.

The bag is read by a prefetch thread into a bounded queue, so chunk decompression never sits between
two due times on the publishing thread.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dextacwam_ros.bagio import open_bag
from dextacwam_ros.core.timing import RollingStats
from dextacwam_ros.replay.config import ReplayConfig
from dextacwam_ros.replay.errors import ReplayConfigError, ReplayMessageError
from dextacwam_ros.replay.stamps import has_leading_header, read_stamp_ns, with_stamp_ns
from dextacwam_ros.replay.stats import LatenessStats
from dextacwam_ros.replay.timeline import Timeline, make_timeline

SPIN_NS = 50_000  # the last 50 us before a due time are waited by yielding, not sleeping
_END = object()


@dataclass(frozen=True)
class Progress:
    """Where the replay is: messages published, position in the bag, loop index, lateness so far."""

    published: int
    per_loop: int
    bag_pos_s: float
    bag_span_s: float
    loop: int
    stats: LatenessStats

    def line(self) -> str:
        """One progress log line."""
        pct = 100.0 * (self.published % max(self.per_loop, 1)) / max(self.per_loop, 1)
        s = self.stats.summary()
        return (f"loop {self.loop}: {pct:5.1f}% ({self.bag_pos_s:.1f}/{self.bag_span_s:.1f} s), {self.published} published, "
                f"lateness p50 {s['p50_ms']:.2f} ms p99 {s['p99_ms']:.2f} ms")


class Player:
    """Replays one bag through a `publish(topic_out, cdr_bytes)` callback on the replay timeline.

    A message that cannot be restamped (too short for its Header) is not published: ReplayMessageError
    naming the bag, topic and index, counted in `bad_messages` per topic, handed to `on_bad_message`.
    Every statistic is bounded (`stats_window` values) however long a looping replay runs.
    """

    def __init__(
        self,
        bag_path: str | Path,
        config: ReplayConfig,
        period_ns: int,
        publish: Callable[[str, bytes], None],
        mono_ns: Callable[[], int] = time.monotonic_ns,
        wall_ns: Callable[[], int] = time.time_ns,
        prefetch: int = 2000,
        late_threshold_ms: float = 5.0,
        stats_window: int = 100_000,
        on_bad_message: Callable[[str, ReplayMessageError], None] | None = None,
    ) -> None:
        self.cfg = config
        self.publish = publish
        self.mono_ns = mono_ns
        self.wall_ns = wall_ns
        self.period_ns = int(period_ns)
        self.bag_path = Path(bag_path)
        self.bag = open_bag(bag_path)
        self._span_ns = (self.bag.start_ns, self.bag.end_ns)  # for /clock, also once the bag is closed
        types = {t: i.msgtype for t, i in self.bag.topics().items() if t not in self.bag.unknown_topics}
        self.topic_map = config.select(types)  # input -> output topic
        self.msgtypes = {t: types[t] for t in self.topic_map}
        self.restamp_topics = {
            t for t in self.topic_map if config.restamp and has_leading_header(self.bag.typestore_of(t), types[t])
        }
        t_start = self.bag.start_ns + int(round(config.start_offset_s * 1e9))
        if config.start_offset_s > 0 and t_start > self.bag.end_ns:
            raise ReplayConfigError(f"start_offset_s {config.start_offset_s} is past the bag's end ({self.bag.duration_ns / 1e9:.3f} s)")
        self.per_loop = sum(self.bag.topics()[t].count for t in self.topic_map)
        self.timeline: Timeline | None = None
        self._mono_start = 0
        self.stats = LatenessStats(stats_window, late_threshold_ms)
        self.publish_ms = RollingStats(stats_window)  # duration of the publish() call
        self.bad_messages: Counter[str] = Counter()
        self.on_bad_message = on_bad_message
        self.loops_done = 0
        self.stop_event = threading.Event()
        self._q: queue.Queue[Any] = queue.Queue(maxsize=prefetch)
        self._reader_error: list[BaseException] = []

    def drop_topics(self, topics: set[str]) -> None:
        """Leave these input topics out (e.g. no message class to publish them with); call before run()."""
        for t in topics:
            self.per_loop -= self.bag.topics()[t].count
            self.topic_map.pop(t, None)
            self.msgtypes.pop(t, None)
            self.restamp_topics.discard(t)
        if not self.topic_map:
            raise ReplayConfigError("no replayable topics left")

    # -- reading --------------------------------------------------------------------------------
    def _iter_bag(self) -> Iterator[tuple[int, int, Any]]:
        """(loop, index of the message on its topic in the bag, message)."""
        t0 = self.bag.start_ns + int(round(self.cfg.start_offset_s * 1e9))
        loop = 0
        while not self.stop_event.is_set():
            n = 0
            index: Counter[str] = Counter()
            for m in self.bag.messages(list(self.topic_map)):
                index[m.topic] += 1
                if m.log_time_ns < t0:
                    continue
                n += 1
                yield loop, index[m.topic] - 1, m
            if not self.cfg.loop or n == 0 or (self.cfg.loops and loop + 1 >= self.cfg.loops):
                return
            loop += 1

    def _prefetch(self) -> None:
        try:
            for item in self._iter_bag():
                while not self.stop_event.is_set():
                    try:
                        self._q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self.stop_event.is_set():
                    return
        except BaseException as exc:  # noqa: BLE001 - re-raised on the publishing thread
            self._reader_error.append(exc)
        finally:
            self._put_end()

    def _put_end(self) -> None:
        """Put the end marker for the publishing thread: retried while the queue is full, given up once stopped."""
        while True:
            try:
                self._q.put(_END, timeout=0.1)
                return
            except queue.Full:
                if self.stop_event.is_set():
                    return

    # -- clocks ---------------------------------------------------------------------------------
    def replay_now_ns(self) -> int:
        """Current replay-clock time (the clock restamped headers are on)."""
        assert self.timeline is not None
        return self.timeline.start_ns + (self.mono_ns() - self._mono_start)

    def clock_ns(self) -> int:
        """Time for /clock: the replay clock when restamping, else the bag time being played."""
        if self.timeline is None:
            return self._span_ns[0] if not self.cfg.restamp else self.wall_ns()
        now = self.replay_now_ns()
        if self.cfg.restamp:
            return now
        t, loop = self.timeline.bag_ns(now)
        last = 0 if not self.cfg.loop else self.cfg.loops - 1  # the last pass; -1: a loop without end
        if last >= 0 and (loop > last or (loop == last and t > self._span_ns[1])):
            return self._span_ns[1]  # played out: the clock stays at the end instead of wrapping to the start
        return t

    def _wait_until(self, due_mono: int) -> bool:
        """Sleep until due_mono; False once stopped (also when the message is already due: nothing is
        published after stop())."""
        while not self.stop_event.is_set():
            left = due_mono - self.mono_ns()
            if left <= 0:
                return True
            if left > SPIN_NS:
                time.sleep(min(left - SPIN_NS, 50_000_000) / 1e9)
            else:
                time.sleep(0)
        return False

    def _restamped(self, m: Any, index: int, loop: int, tl: Timeline) -> bytes | None:
        """The bytes to publish: header.stamp on the replay clock for a restamped topic; None (counted) when
        the message cannot be restamped."""
        if m.topic not in self.restamp_topics:
            return m.rawdata
        where = f"{self.bag_path}: {m.topic} message {index} (log time {m.log_time_ns} ns)"
        try:
            orig = read_stamp_ns(m.rawdata, where)
            return with_stamp_ns(m.rawdata, tl.replay_ns(orig if orig > 0 else m.log_time_ns, loop), where)
        except ReplayMessageError as exc:
            self.bad_messages[m.topic] += 1
            if self.on_bad_message is not None:
                self.on_bad_message(m.topic, exc)
            return None

    # -- main loop ------------------------------------------------------------------------------
    def run(self, lead_s: float = 0.05, on_progress: Callable[[Progress], None] | None = None,
            progress_period_s: float = 1.0, on_loop: Callable[[int, Timeline], None] | None = None) -> LatenessStats:
        """Replay until the end (or forever with loop, until stop()); returns the lateness statistics."""
        reader = threading.Thread(target=self._prefetch, name="bag-prefetch", daemon=True)
        reader.start()
        first = self._q.get()
        if first is _END:
            reader.join()
            if self._reader_error:
                raise self._reader_error[0]
            return self.stats
        t_fill = time.monotonic() + 2.0  # let the prefetch queue fill before the clock starts
        while reader.is_alive() and self._q.qsize() < self._q.maxsize * 0.9 and time.monotonic() < t_fill:
            time.sleep(0.01)
        lead_ns = int(lead_s * 1e9)
        self._mono_start = self.mono_ns() + lead_ns
        self.timeline = make_timeline(self.bag.start_ns, self.bag.end_ns, self.cfg.start_offset_s, self.cfg.rate,
                                      self.period_ns, self.wall_ns() + lead_ns)
        tl = self.timeline
        next_progress = self._mono_start + int(progress_period_s * 1e9)
        published = 0
        loop_seen = -1
        item = first
        try:
            while item is not _END:
                loop, index, m = item
                if loop != loop_seen:
                    loop_seen = loop
                    if on_loop is not None:
                        on_loop(loop, tl)
                due_mono = self._mono_start + (tl.replay_ns(m.log_time_ns, loop) - tl.start_ns)
                if not self._wait_until(due_mono):
                    break
                data = self._restamped(m, index, loop, tl)
                if data is None:
                    item = self._q.get()
                    continue
                t_pub = self.mono_ns()
                self.publish(self.topic_map[m.topic], data)
                self.publish_ms.add((self.mono_ns() - t_pub) / 1e6)
                self.stats.add(m.topic, t_pub - due_mono)
                published += 1
                if on_progress is not None and t_pub >= next_progress:
                    next_progress = t_pub + int(progress_period_s * 1e9)
                    on_progress(Progress(published, self.per_loop, (m.log_time_ns - tl.bag_t0_ns) / 1e9,
                                         (tl.loop_len_ns - self.period_ns) / 1e9, loop, self.stats))
                item = self._q.get()
            self.loops_done = loop_seen + 1 if item is _END else loop_seen
        finally:
            self.stop_event.set()
            reader.join(timeout=2.0)
        if self._reader_error:
            raise self._reader_error[0]
        return self.stats

    def report(self) -> dict[str, Any]:
        """The end-of-replay report: lateness summary, rate, per-topic counts, loops, publish() call times,
        messages refused per topic."""
        pub = self.publish_ms
        return {**self.stats.summary(), "rate": self.cfg.rate, "per_topic": dict(self.stats.per_topic),
                "loops": self.loops_done, "publish_call_p50_ms": 0.0 if not len(pub) else pub.p50,
                "publish_call_p99_ms": 0.0 if not len(pub) else pub.p99, "bad_messages": dict(self.bad_messages)}

    def stored_items(self) -> int:
        """How many values the player's statistics hold (bounded by stats_window and the topic count)."""
        return len(self.stats) + len(self.publish_ms) + len(self.stats.per_topic) + len(self.bad_messages)

    def stop(self) -> None:
        """Ask run() to return (thread-safe)."""
        self.stop_event.set()

    def close(self) -> None:
        self.stop()
        self.bag.close()
