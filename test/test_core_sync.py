"""StampBuffer ordering rules, nearest lookup, 5-finger hand assembly, latest-only slot."""

from __future__ import annotations

from dextacwam_ros.core.mailbox import Mailbox
from dextacwam_ros.core.sync import HandAssembler, StampBuffer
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


def test_mailbox_keeps_the_newest_item_per_key_and_counts_what_it_superseded() -> None:
    box = Mailbox(["head", "wrist"])
    for i in range(4):
        assert box.put("head", i) == (i == 0)
    box.put("wrist", "w")
    assert box.take(timeout_s=0.0) == [("head", 3), ("wrist", "w")] and box.take(timeout_s=0.0) == []
    assert box.pushed_out == {"head": 3, "wrist": 0} and box.received == {"head": 4, "wrist": 1}
    deep = Mailbox({"chunk": 3})
    for i in range(5):
        deep.put("chunk", i)
    assert deep.take(timeout_s=0.0) == [("chunk", 2), ("chunk", 3), ("chunk", 4)] and deep.pushed_out["chunk"] == 2
    box.close()
    assert box.closed and box.take(timeout_s=5.0) == []  # closed: no wait
