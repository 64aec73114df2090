"""Frame-clock alignment on synthetic stamp sequences: phase offsets, faster streams, skew, holds, gaps."""

from __future__ import annotations

import numpy as np

from dextacwam_ros.dataset.align import align_stream, frame_clock, order_stream, segments_between_gaps

P = 33_333_333  # ns, 30 Hz
MS = 1_000_000


def test_phase_offset_and_faster_streams_align_without_drops():
    cam = order_stream("/cam", np.arange(100) * P + 5 * MS)  # 30 Hz, 5 ms after the clock
    tac = order_stream("/tac", np.arange(1, 100) * P + 14 * MS)  # 30 Hz, 9 ms after the camera, starts a frame later
    js = order_stream("/js", np.arange(340) * 10 * MS)  # 100 Hz
    ticks = frame_clock([cam, tac, js], P, 15 * MS)  # phase of the first stream (the camera), once all have begun
    assert ticks[0] == cam.stamps[1] and (np.diff(ticks) == P).all() and ticks.size == 99
    for st in (cam, tac, js):
        al = align_stream(st, ticks, 15 * MS, 3)
        assert al.counts["dropped"] == 0 and al.max_abs_skew_ns <= 15 * MS and not al.filled.any()
        assert (np.abs(al.stamp - ticks) <= 15 * MS).all() and (np.diff(al.seq) > 0).all()
    al_js = align_stream(js, ticks, 15 * MS, 3)
    assert al_js.counts["unused"] == js.stamps.size - ticks.size  # every 100 Hz sample not nearest to a tick


def test_skew_beyond_the_limit_is_a_dropped_frame_held_from_the_previous_message():
    s = np.arange(60) * P
    s[20] += 16 * MS  # too far from its tick (and from the next one)
    s = np.delete(s, [30, 31, 32, 33])  # a 4-frame gap
    st = order_stream("/x", s)
    ticks = np.arange(60) * P
    al = align_stream(st, ticks, 15 * MS, 3)
    assert al.counts["dropped"] == 5 and al.longest_gap == 4 and al.gaps == [(30, 4)]
    assert np.flatnonzero(al.filled).tolist() == [20, 30, 31, 32, 33]
    assert al.stamp[20] == 19 * P and (al.stamp[30:34] == 29 * P).all()  # held: latest message stamped before
    assert al.counts["unused"] == 1  # the late frame-20 message is nearest to no tick within the skew
    assert segments_between_gaps(60, al.gaps) == [(0, 30), (34, 60)]


def test_duplicates_and_out_of_order_in_log_order():
    st = order_stream("/y", np.array([0, P, P, 3 * P, 2 * P, 4 * P, 4 * P]))
    assert (st.n_messages, st.duplicate, st.out_of_order) == (7, 2, 1)
    assert st.stamps.tolist() == [0, P, 2 * P, 3 * P, 4 * P] and st.seq.tolist() == [0, 1, 4, 3, 5]
