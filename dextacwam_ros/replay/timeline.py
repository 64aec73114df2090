"""The replay timeline: when each bag message is due, and the replay clock its stamps are put on.

A message logged at bag time L in loop k is due at  start + ((L - L0) + k * loop_len) / rate,
where L0 is the first replayed log time (after the start offset) and loop_len is the replayed span
plus one message period, so a looping bag keeps moving forward in time. Restamped header stamps use
the same map on the original stamp (stamp S -> start + ((S - L0) + k * loop_len) / rate): every
sensor of one recorded frame keeps one common stamp, and the recorded stamp-to-log delay is kept
(scaled by 1/rate).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Timeline:
    """Bag time -> replay time (ns) for one replay run."""

    bag_t0_ns: int  # first replayed log time
    loop_len_ns: int  # replayed span + one period
    rate: float
    start_ns: int  # replay time at which bag_t0 is due (same clock as the stamps)

    def replay_ns(self, bag_ns: int, loop_index: int = 0) -> int:
        """Replay-clock time of a bag time in a given loop."""
        return self.start_ns + int(round(((bag_ns - self.bag_t0_ns) + loop_index * self.loop_len_ns) / self.rate))

    def bag_ns(self, replay_ns: int) -> tuple[int, int]:
        """(bag time, loop index) shown at a replay-clock time (the inverse map; for /clock)."""
        elapsed_bag = max(0.0, (replay_ns - self.start_ns) * self.rate)
        loop = int(elapsed_bag // self.loop_len_ns) if self.loop_len_ns > 0 else 0
        return self.bag_t0_ns + int(elapsed_bag - loop * self.loop_len_ns), loop

    def original_stamp_ns(self, restamped_ns: int, loop_index: int) -> int:
        """Recover the recorded stamp from a restamped one (the inverse of the stamp map)."""
        return self.bag_t0_ns + int(round((restamped_ns - self.start_ns) * self.rate)) - loop_index * self.loop_len_ns


def make_timeline(bag_start_ns: int, bag_end_ns: int, start_offset_s: float, rate: float, period_ns: int, start_ns: int) -> Timeline:
    """Timeline of a bag replayed from start_offset_s, starting at replay time start_ns."""
    t0 = bag_start_ns + int(round(start_offset_s * 1e9))
    span = max(0, bag_end_ns - t0)
    return Timeline(bag_t0_ns=t0, loop_len_ns=span + period_ns, rate=rate, start_ns=start_ns)
