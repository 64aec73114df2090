"""MemoryWindow: the deployment memory rule."""

from __future__ import annotations

import pytest

from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.memory import MemoryWindow

P = 33_333_333
C = 54 * P  # one chunk


def test_first_call_fills_all_slots_then_only_the_newest_is_overwritten() -> None:
    m: MemoryWindow[str] = MemoryWindow(slots=4, commit_period_ns=C)
    assert m.update(0, "f0") == ["f0"] * 4
    assert m.update(20 * P, "f20") == ["f0", "f0", "f0", "f20"]
    assert m.update(40 * P, "f40") == ["f0", "f0", "f0", "f40"]
    # a full chunk since the last commit: the current frame is committed
    assert m.update(54 * P, "f54") == ["f0", "f0", "f54", "f54"]
    assert m.update(70 * P, "f70") == ["f0", "f0", "f54", "f70"]
    assert m.update(107 * P, "f107") == ["f0", "f0", "f54", "f107"]
    assert m.update(108 * P, "f108") == ["f0", "f54", "f108", "f108"]
    assert m.update(170 * P, "f170") == ["f54", "f108", "f170", "f170"]
    assert m.stamps_ns() == [54 * P, 108 * P, 170 * P, 170 * P]
    assert m.counts["commits"] == 3


def test_two_windows_fed_the_same_stamps_hold_the_same_slots() -> None:
    a: MemoryWindow[int] = MemoryWindow(4, C)
    b: MemoryWindow[str] = MemoryWindow(4, C)
    for i, t in enumerate(range(0, 400 * P, 17 * P)):
        a.update(t, i)
        b.update(t, f"latent{i}")
        assert a.stamps_ns() == b.stamps_ns()


def test_time_going_backwards_resets_or_is_ignored() -> None:
    m: MemoryWindow[str] = MemoryWindow(4, C, restart_jump_ns=10**9)
    m.update(100 * 10**9, "a")
    m.update(100 * 10**9 + 10 * P, "b")
    assert m.update(100 * 10**9 + 5 * P, "late") == ["a", "a", "a", "b"]  # small step back: unchanged
    assert m.counts["ignored_backwards"] == 1
    assert m.update(3 * 10**9, "restart") == ["restart"] * 4
    assert m.counts["resets"] == 1
    with pytest.raises(ParamError):
        MemoryWindow(0, C)
