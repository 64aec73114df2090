"""MemoryWindow: the deployment memory rule picks the frames training picks (dataset.chunks.memory_indices)."""

from __future__ import annotations

import numpy as np
import pytest

from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.memory import MemoryWindow
from dextacwam_ros.dataset import memory_indices
from dextacwam_ros.dataset.config import WindowSpec

P = 33_333_333
C = 54 * P  # one chunk


def test_the_slots_are_the_items_nearest_t_minus_whole_chunks_and_the_start_is_repeated() -> None:
    m: MemoryWindow[str] = MemoryWindow(slots=4, spacing_ns=C)
    assert m.update(0, "f0") == ["f0"] * 4
    assert m.update(20 * P, "f20") == ["f0", "f0", "f0", "f20"]
    assert m.update(54 * P, "f54") == ["f0", "f0", "f0", "f54"]
    assert m.update(80 * P, "f80") == ["f0", "f0", "f20", "f80"]  # 26 is nearer 20 than 54
    assert m.update(108 * P, "f108") == ["f0", "f0", "f54", "f108"]
    assert m.update(135 * P, "f135") == ["f0", "f20", "f80", "f135"]  # targets -27, 27, 81: 20 and 80 are nearest
    assert m.update(162 * P, "f162") == ["f0", "f54", "f108", "f162"]
    assert m.stamps_ns() == [0, 54 * P, 108 * P, 162 * P]
    # a tie between two items takes the older one: target 216 - 54 = 162 is 27 from 135 and from 189
    m2: MemoryWindow[int] = MemoryWindow(slots=2, spacing_ns=C)
    for t in (0, 81, 135):
        m2.update(t * P, t)
    assert m2.update(189 * P, 189) == [135, 189] and m2.update(216 * P, 216) == [135, 216]


@pytest.mark.parametrize("cadence", [54, 27, 18])
def test_requests_at_a_divisor_of_the_chunk_hold_exactly_the_training_frames(cadence: int) -> None:
    m: MemoryWindow[int] = MemoryWindow(slots=4, spacing_ns=C)
    spec = WindowSpec()
    for t in range(0, 30 * 54, cadence):
        assert m.update(t * P, t) == memory_indices(t, spec).tolist(), t
    assert len(m._t) <= 3 * 54 // cadence + 2  # bounded: what the slots can still pick


def test_jittered_requests_stay_within_half_an_interval_of_the_training_frames() -> None:
    rng = np.random.default_rng(3)
    m: MemoryWindow[int] = MemoryWindow(slots=4, spacing_ns=C)
    spec, t, worst = WindowSpec(), 0, 0
    m.update(0, 0)  # the first request at the episode's first frame, as training's clamp assumes
    for _ in range(400):
        t += int(rng.integers(15, 31))  # the async scheduler: a request every 0.5-1 s
        held = np.array(m.update(t * P, t))
        worst = max(worst, int(np.abs(held - memory_indices(t, spec)).max()))
    assert 0 < worst <= 15  # half the longest interval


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
    assert m.update(100 * 10**9 + 10 * P, "again") == ["a", "a", "a", "b"]  # a repeated stamp: unchanged
    assert m.counts["ignored_backwards"] == 2
    assert m.update(3 * 10**9, "restart") == ["restart"] * 4
    assert m.counts["resets"] == 1
    m.reset()
    assert m.items() == [] and m.update(5, "x") == ["x"] * 4
    with pytest.raises(ParamError):
        MemoryWindow(0, C)
    with pytest.raises(ParamError):
        MemoryWindow(4, 0)
