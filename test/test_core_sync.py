"""StampBuffer ordering rules, nearest lookup, 5-finger hand assembly, latest-only slot."""

from __future__ import annotations

from dextacwam_ros.core.sync import HandAssembler, LatestSlot, StampBuffer
from dextacwam_ros.layout import load_layout

P = 33_333_333
LAY = load_layout()


def test_stamp_buffer_rejects_out_of_order_and_duplicates_and_counts_them() -> None:
    b: StampBuffer[str] = StampBuffer(capacity=5)
    assert b.push(10 * P, "a") == "ok"
    assert b.push(10 * P, "dup") == "duplicate"
    assert b.push(9 * P, "old") == "out_of_order"
    assert b.push(11 * P, "b") == "ok"
    assert len(b) == 2 and b.latest() == (11 * P, "b")
    assert b.counts == {"ok": 2, "duplicate": 1, "out_of_order": 1, "restart": 0}
    for k in range(12, 20):
        b.push(k * P, str(k))
    assert len(b) == 5


def test_stamp_buffer_clears_on_a_bag_restart() -> None:
    b: StampBuffer[str] = StampBuffer(capacity=5, restart_jump_ns=10**9)
    for k in range(100, 105):
        b.push(k * P, str(k))
    assert b.push(P, "restart") == "restart"
    assert len(b) == 1 and b.nearest(P, 0) == (P, "restart")
    assert b.nearest(100 * P, P) is None


def test_nearest_respects_the_tolerance() -> None:
    b: StampBuffer[int] = StampBuffer(10)
    for k in range(5):
        b.push(k * P, k)
    assert b.nearest(2 * P + 10, P) == (2 * P, 2)
    assert b.nearest(3 * P - 10, P) == (3 * P, 3)
    assert b.nearest(4 * P + P, P) == (4 * P, 4)  # inclusive
    assert b.nearest(4 * P + P + 1, P) is None


def test_hand_assembler_needs_every_finger_within_one_frame_period() -> None:
    h: HandAssembler[str] = HandAssembler(LAY.fingers)
    t_cam = 100 * P
    for i, f in enumerate(LAY.fingers):
        h.push(f, t_cam + (i - 2) * 5_000_000, f)  # skew up to 10 ms
    r = h.assemble(t_cam, tol_ns=P)
    assert r.ok and r.frames == LAY.fingers and r.max_skew_ns == 20_000_000
    h.push("ring", t_cam + 2 * P, "ring_late")  # newer ring frame; the old one is still nearest
    assert h.assemble(t_cam, P).frames[3] == "ring"
    r = h.assemble(t_cam + 3 * P, tol_ns=P)
    assert not r.ok and r.reason == "OUT_OF_TOLERANCE" and set(r.missing) == {"thumb", "index", "middle", "pinky"}
    r = HandAssembler[str](LAY.fingers).assemble(0, P)
    assert not r.ok and r.reason == "NO_DATA"


def test_latest_slot_drops_and_counts_frames_not_taken_in_time() -> None:
    s: LatestSlot[int] = LatestSlot()
    for i in range(4):
        s.put(i)
    assert s.take() == 3 and s.take() is None
    assert s.dropped == 3 and s.puts == 4
