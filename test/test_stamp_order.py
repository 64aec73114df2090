from dextacwam_ros.core.stamp_order import StampOrder


def test_stamp_order_rejects_duplicates_and_small_backsteps_accepts_restart():
    s = StampOrder(restart_jump_ns=1_000_000_000)
    assert s.check(10_000_000_000) == "ok"
    assert s.check(10_033_000_000) == "ok"
    assert s.check(10_033_000_000) == "duplicate"
    assert s.check(10_000_000_000) == "out_of_order"
    assert s.check(10_066_000_000) == "ok"
    assert s.check(2_000_000_000) == "restart"   # bag looped: time went back 8 s
    assert s.check(2_033_000_000) == "ok"        # and the stream resumes from there
    assert s.counts == {"ok": 4, "duplicate": 1, "out_of_order": 1, "restart": 1}
