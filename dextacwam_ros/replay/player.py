"""ROS-free bag player: streams a bag, waits for each message's due time, restamps, hands bytes to `publish`.

The bag is read by a prefetch thread into a bounded queue, so chunk decompression never sits between
two due times on the publishing thread.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dextacwam_ros.bagio import open_bag
from dextacwam_ros.replay.config import ReplayConfig
from dextacwam_ros.replay.errors import ReplayConfigError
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


class Player:
    """Replays one bag through a `publish(topic_out, cdr_bytes)` callback on the replay timeline."""

    def __init__(
        self,
        bag_path: str | Path,
        config: ReplayConfig,
        period_ns: int,
        publish: Callable[[str, bytes], None],
        mono_ns: Callable[[], int] = time.monotonic_ns,
        wall_ns: Callable[[], int] = time.time_ns,
        prefetch: int = 2000,
    ) -> None:
        self.cfg = config
        self.publish = publish
        self.mono_ns = mono_ns
        self.wall_ns = wall_ns
        self.period_ns = int(period_ns)
        self.bag = open_bag(bag_path)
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
        self.stats = LatenessStats()
        self.publish_ns: list[int] = []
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
    def _iter_bag(self) -> Iterator[tuple[int, Any]]:
        t0 = self.bag.start_ns + int(round(self.cfg.start_offset_s * 1e9))
        loop = 0
        while not self.stop_event.is_set():
            n = 0
            for m in self.bag.messages(list(self.topic_map)):
                if m.log_time_ns < t0:
                    continue
                n += 1
                yield loop, m
            if not self.cfg.loop or n == 0:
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
            return self.bag.start_ns if not self.cfg.restamp else self.wall_ns()
        now = self.replay_now_ns()
        if self.cfg.restamp:
            return now
        return self.timeline.bag_ns(now)[0]

    def _wait_until(self, due_mono: int) -> bool:
        """Sleep until due_mono; False if stopped meanwhile."""
        while True:
            left = due_mono - self.mono_ns()
            if left <= 0:
                return True
            if self.stop_event.is_set():
                return False
            if left > SPIN_NS:
                time.sleep(min(left - SPIN_NS, 50_000_000) / 1e9)
            else:
                time.sleep(0)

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
                loop, m = item
                if loop != loop_seen:
                    loop_seen = loop
                    if on_loop is not None:
                        on_loop(loop, tl)
                due_mono = self._mono_start + (tl.replay_ns(m.log_time_ns, loop) - tl.start_ns)
                if not self._wait_until(due_mono):
                    break
                data = m.rawdata
                if m.topic in self.restamp_topics:
                    orig = read_stamp_ns(data)
                    data = with_stamp_ns(data, tl.replay_ns(orig if orig > 0 else m.log_time_ns, loop))
                t_pub = self.mono_ns()
                self.publish(self.topic_map[m.topic], data)
                self.publish_ns.append(self.mono_ns() - t_pub)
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

    def stop(self) -> None:
        """Ask run() to return (thread-safe)."""
        self.stop_event.set()

    def close(self) -> None:
        self.stop()
        self.bag.close()
