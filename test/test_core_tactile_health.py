"""Tactile health state machine (REFERENCE §A) and the hand's worst-finger rule."""

from __future__ import annotations

import numpy as np
import pytest

from dextacwam_ros.core.errors import InputError
from dextacwam_ros.core.tactile_health import FingerHealth, FingerHealthParams, HandHealth, HealthState, diagnostic_level
from dextacwam_ros.layout import load_layout

P = 33_333_333
LAY = load_layout()
BLANK = np.zeros((24, 32), np.uint8)


class Frames:
    """Distinct live frames (a counter pattern), so the frozen detector stays quiet."""

    def __init__(self) -> None:
        self.i = 0

    def __call__(self) -> np.ndarray:
        self.i += 1
        f = np.full((24, 32), 60, np.uint8)
        f.flat[self.i % f.size] = 200
        return f


def feed(fh: FingerHealth, frames: list[np.ndarray], t0: int = 0) -> list[tuple[np.ndarray | None, HealthState]]:
    return [fh.update(t0 + i * P, f) for i, f in enumerate(frames)]


def test_short_blank_run_is_filled_with_the_last_good_frame_and_degraded() -> None:
    live = Frames()
    fh = FingerHealth(FingerHealthParams(max_fill=5))
    good = [live() for _ in range(3)]
    out = feed(fh, good + [BLANK] * 5 + [live()])
    assert [s for _, s in out[:3]] == [HealthState.OK] * 3
    for f, s in out[3:8]:
        assert s == HealthState.DEGRADED and np.array_equal(f, good[-1])
    assert out[8][1] == HealthState.OK
    assert fh.counts["filled"] == 5


def test_long_blank_run_makes_the_finger_unavailable_until_three_live_frames() -> None:
    live = Frames()
    fh = FingerHealth(FingerHealthParams(max_fill=5, recover_frames=3))
    out = feed(fh, [live(), live()] + [BLANK] * 6 + [live(), live(), live(), live()])
    assert out[7] == (None, HealthState.UNAVAILABLE)  # the 6th blank
    assert [s for _, s in out[8:10]] == [HealthState.UNAVAILABLE] * 2 and out[8][0] is None
    assert out[10][1] == HealthState.OK and out[10][0] is not None  # 3rd consecutive live frame
    # a blank in the middle of the recovery restarts the count
    fh2 = FingerHealth(FingerHealthParams(max_fill=2))
    out2 = feed(fh2, [live()] + [BLANK] * 3 + [live(), live(), BLANK, live(), live(), live()])
    assert [s.name for _, s in out2] == ["OK", "DEGRADED", "DEGRADED", "UNAVAILABLE", "UNAVAILABLE", "UNAVAILABLE",
                                         "UNAVAILABLE", "UNAVAILABLE", "UNAVAILABLE", "OK"]


def test_blanks_before_the_first_good_frame() -> None:
    live = Frames()
    fh = FingerHealth(FingerHealthParams(max_blank_before_first=15))
    out = feed(fh, [BLANK] * 15 + [live()])
    assert all(s == HealthState.WAITING and f is None for f, s in out[:15])
    assert out[15][1] == HealthState.OK
    fh = FingerHealth(FingerHealthParams(max_blank_before_first=15))
    out = feed(fh, [BLANK] * 16 + [live(), live(), live()])
    assert out[15][1] == HealthState.UNAVAILABLE
    assert [s for _, s in out[16:]] == [HealthState.UNAVAILABLE, HealthState.UNAVAILABLE, HealthState.OK]


def test_frozen_stream_detected_and_recovers_after_distinct_frames() -> None:
    live = Frames()
    fh = FingerHealth(FingerHealthParams(frozen_frames=10))
    same = live()
    out = feed(fh, [same] * 12 + [live(), live(), live()])
    assert [s for _, s in out[:10]] == [HealthState.OK] * 10
    assert out[10] == (None, HealthState.FROZEN)  # 11 identical frames = 10 repeats
    assert out[11][1] == HealthState.FROZEN
    assert [s for _, s in out[12:]] == [HealthState.FROZEN, HealthState.FROZEN, HealthState.OK]
    assert fh.counts["frozen"] == 1


def test_stale_after_timeout_and_recovery() -> None:
    live = Frames()
    fh = FingerHealth(FingerHealthParams(stale_timeout_ns=200_000_000))
    feed(fh, [live(), live()])
    assert fh.state_at(P + 100_000_000) == HealthState.OK
    assert fh.state_at(P + 300_000_000) == HealthState.STALE
    out = feed(fh, [live(), live(), live()], t0=P + 400_000_000)
    assert [s for _, s in out] == [HealthState.STALE, HealthState.STALE, HealthState.OK]
    assert diagnostic_level(HealthState.STALE) == 3 and diagnostic_level(HealthState.DEGRADED) == 1


def test_worst_finger_decides_the_hand_state_with_per_finger_fill() -> None:
    live = Frames()
    params = {"thumb": FingerHealthParams(max_fill=10), "index": FingerHealthParams(max_fill=2)}
    hh = HandHealth(LAY.fingers, params)
    t = 0
    for i in range(3):
        t = i * P
        for f in LAY.fingers:
            hh.update(f, t, live())
    assert hh.state(t) == HealthState.OK and hh.usable(t)
    for i in range(3, 7):  # 4 blanks on thumb and index
        t = i * P
        for f in LAY.fingers:
            hh.update(f, t, BLANK if f in ("thumb", "index") else live())
    assert hh.finger["thumb"].state_at(t) == HealthState.DEGRADED
    assert hh.finger["index"].state_at(t) == HealthState.UNAVAILABLE
    assert hh.state(t) == HealthState.UNAVAILABLE and hh.worst_finger(t) == "index" and not hh.usable(t)
    d = hh.detail(t)
    assert d["state"] == "UNAVAILABLE" and d["index.state"] == "UNAVAILABLE" and d["thumb.blank_run"] == "4"


def test_bad_frames_raise_specific_errors() -> None:
    fh = FingerHealth()
    with pytest.raises(InputError, match="HxW"):
        fh.update(0, np.zeros(5, np.uint8))
    with pytest.raises(InputError, match="non-finite"):
        fh.update(0, np.full((4, 4), np.nan))
    with pytest.raises(InputError, match="unknown finger"):
        HandHealth(LAY.fingers).update("toe", 0, BLANK)


def test_stale_timeout_uses_the_arrival_clock_when_given() -> None:
    live = Frames()
    fh = FingerHealth(FingerHealthParams(stale_timeout_ns=200_000_000))
    bag_t = 1_600_000_000 * 10**9  # recorded stamps, far from the node clock
    for i in range(3):
        fh.update(bag_t + i * P, live(), rx_ns=5 * 10**9 + i * P)
    assert fh.state_at(5 * 10**9 + 3 * P) == HealthState.OK
    assert fh.state_at(5 * 10**9 + 2 * P + 250_000_000) == HealthState.STALE
