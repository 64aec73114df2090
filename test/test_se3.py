import numpy as np
import pytest

from dextacwam_ros.core import se3


def _random_pose(rng):
    q = rng.normal(size=4)
    return se3.pose_to_matrix(rng.normal(size=3), q)


def test_rel9_roundtrip_and_anchor_composition():
    rng = np.random.default_rng(0)
    for _ in range(50):
        T_anchor = _random_pose(rng)
        T_target = _random_pose(rng)
        T_rel = se3.relative(T_anchor, T_target)
        rel9 = se3.matrix_to_rel9(T_rel)
        T_back = se3.compose(T_anchor, se3.rel9_to_matrix(rel9))
        assert np.abs(T_back - T_target).max() <= 1e-9
        assert se3.is_valid_se3(T_back, 1e-9)


def test_rot6d_gram_schmidt_repairs_noisy_input():
    rng = np.random.default_rng(1)
    R = se3.quat_to_matrix(rng.normal(size=4))
    r6 = se3.matrix_to_rot6d(R) + rng.normal(scale=0.05, size=6)
    assert se3.se3_error(se3.make_pose(se3.rot6d_to_matrix(r6), np.zeros(3))) < 1e-12


def test_quaternion_roundtrip():
    rng = np.random.default_rng(2)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[3] >= 0 else -q
        assert np.allclose(se3.matrix_to_quat(se3.quat_to_matrix(q)), q, atol=1e-12)


def test_interpolate_endpoints_and_step_towards_bounds():
    rng = np.random.default_rng(3)
    A, B = _random_pose(rng), _random_pose(rng)
    assert np.allclose(se3.interpolate(A, B, 0.0), A, atol=1e-9)
    assert np.allclose(se3.interpolate(A, B, 1.0), B, atol=1e-9)
    T, clamped = se3.step_towards(A, B, 0.01, 0.02)
    assert clamped
    assert np.linalg.norm(T[:3, 3] - A[:3, 3]) <= 0.01 + 1e-9
    assert se3.rotation_angle(A[:3, :3].T @ T[:3, :3]) <= 0.02 + 1e-9


def test_degenerate_inputs_raise_pose_error():
    with pytest.raises(se3.PoseError):
        se3.rel9_to_matrix(np.zeros(9))
    with pytest.raises(se3.PoseError):
        se3.rel9_to_matrix(np.full(9, np.nan))
    assert se3.se3_error(np.full((4, 4), np.nan)) == float("inf")
