"""PoseHistory: interpolation at a past time, gaps, range, ordering and bag restarts."""

from __future__ import annotations

import numpy as np
import pytest

from dextacwam_ros.core import se3
from dextacwam_ros.core.errors import InputError, PoseUnavailable
from dextacwam_ros.core.pose_history import PoseHistory

P = 33_333_333


def pose(x: float, yaw: float) -> np.ndarray:
    return se3.make_pose(se3.so3_exp(np.array([0.0, 0.0, yaw])), np.array([x, 0.2, 0.3]))


def test_interpolates_translation_linearly_and_rotation_by_slerp() -> None:
    h = PoseHistory(max_age_ns=10**9)
    h.add(0, pose(0.0, 0.0))
    h.add(P, pose(0.03, 0.3))
    T = h.at(P // 4, max_gap_ns=2 * P)
    assert T[0, 3] == pytest.approx(0.03 * (P // 4) / P)
    assert float(se3.rotation_angle(T[:3, :3])) == pytest.approx(0.3 * (P // 4) / P, abs=1e-9)
    assert se3.se3_error(T) < 1e-12
    assert np.array_equal(h.at(P, P), pose(0.03, 0.3))  # exact stamp: the sample itself


def test_unavailable_reasons() -> None:
    h = PoseHistory()
    with pytest.raises(PoseUnavailable) as e:
        h.at(0, P)
    assert e.value.reason == "NO_DATA"
    h.add(0, pose(0, 0))
    h.add(5 * P, pose(0.1, 0))
    with pytest.raises(PoseUnavailable) as e:
        h.at(2 * P, max_gap_ns=2 * P)
    assert e.value.reason == "GAP_TOO_LARGE"
    with pytest.raises(PoseUnavailable) as e:
        h.at(6 * P, max_gap_ns=10 * P)
    assert e.value.reason == "OUTSIDE_RANGE"  # never extrapolated
    assert np.array_equal(h.at(5 * P + 1000, P, edge_tol_ns=2000), pose(0.1, 0))


def test_rejects_duplicates_out_of_order_and_resets_on_a_backwards_jump() -> None:
    h = PoseHistory(max_age_ns=10**9, restart_jump_ns=10**9)
    t0 = 50 * 10**9
    assert h.add(t0, pose(0, 0)) == "ok"
    assert h.add(t0, pose(1, 0)) == "duplicate"
    assert h.add(t0 + P, pose(0.01, 0)) == "ok"
    assert h.add(t0 + P // 2, pose(9, 0)) == "out_of_order"
    assert h.at(t0 + P // 2, P)[0, 3] == pytest.approx(0.005)
    assert h.add(P, pose(0.5, 0)) == "restart"  # the bag restarted
    assert len(h) == 1 and h.latest() == (P, pytest.approx(pose(0.5, 0)))
    assert h.counts["restart"] == 1 and h.counts["duplicate"] == 1 and h.counts["out_of_order"] == 1


def test_invalid_poses_are_refused_and_counted_and_old_samples_pruned() -> None:
    h = PoseHistory(max_age_ns=10 * P)
    bad = pose(0, 0)
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="SE\\(3\\)"):
        h.add(0, bad)
    with pytest.raises(InputError, match="4x4"):
        h.add(0, np.eye(3))
    assert h.counts["invalid"] == 2 and len(h) == 0
    for k in range(100):
        h.add(k * P, pose(k * 0.001, 0))
    assert len(h) <= 12
    assert h.at(95 * P, P)[0, 3] == pytest.approx(0.095)
