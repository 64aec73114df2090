"""Image resizing (antialiased), tactile resizing, joint picking and the 90-D state vector."""

from __future__ import annotations

import numpy as np
import pytest

from dextacwam_ros.core import se3
from dextacwam_ros.core.errors import InputError
from dextacwam_ros.core.preprocess import joints_by_group, normalize_u8, state_vector, tactile_to_model, to_model_image
from dextacwam_ros.layout import load_layout

LAY = load_layout()


def test_downscaling_is_antialiased() -> None:
    # a 1-pixel checkerboard must average to mid-gray, not alias to black/white stripes
    yy, xx = np.mgrid[0:1080, 0:1920]
    board = (((yy + xx) % 2) * 255).astype(np.uint8)
    rgb = np.repeat(board[..., None], 3, axis=2)
    out = to_model_image(rgb, LAY.image_hw)
    assert out.shape == (*LAY.image_hw, 3) and out.dtype == np.uint8
    assert np.abs(out.astype(int) - 127).max() <= 2


def test_upscaling_and_mixed_scaling_keep_content() -> None:
    small = np.zeros((96, 128, 3), np.uint8)
    small[:, 64:] = 200
    up = to_model_image(small, (192, 256))
    assert up.shape == (192, 256, 3) and up[:, :120].max() == 0 and up[:, 136:].min() == 200
    mixed = to_model_image(np.full((400, 100, 3), 77, np.uint8), (192, 256))
    assert mixed.shape == (192, 256, 3) and np.all(mixed == 77)


def test_tactile_resize_and_normalisation() -> None:
    g = np.full((240, 320), 255, np.uint8)
    t = tactile_to_model(g[..., None], LAY.image_hw)
    assert t.shape == LAY.image_hw and np.all(t == 255)
    n = normalize_u8(np.array([0, 255], np.uint8))
    assert n.dtype == np.float32 and n[0] == -1.0 and n[1] == 1.0


def test_bad_images_raise_specific_errors() -> None:
    with pytest.raises(InputError, match="uint8"):
        to_model_image(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(InputError, match="HxWx3"):
        to_model_image(np.zeros((10, 10, 4), np.uint8))
    with pytest.raises(InputError, match="HxWx3"):
        to_model_image(np.zeros((0, 10, 3), np.uint8))
    with pytest.raises(InputError, match="mono"):
        tactile_to_model(np.zeros((10, 10, 3), np.uint8))


def test_state_vector_follows_the_layout_order() -> None:
    names = list(LAY.all_joint_names)[::-1] + ["extra_joint"]
    pos = [float(i) for i in range(len(names))]
    q = joints_by_group(names, pos, LAY)
    T_l = se3.make_pose(se3.so3_exp(np.array([0.1, 0.2, 0.3])), np.array([0.4, 0.5, 0.6]))
    T_r = se3.make_pose(np.eye(3), np.array([-0.4, 0.5, 0.6]))
    s = state_vector(q, T_l, T_r, LAY)
    assert s.shape == (LAY.state.width,)
    by_name = dict(zip(names, pos, strict=True))
    assert np.array_equal(s[LAY.state.slice("left_arm_joints")], [by_name[n] for n in LAY.joints["left_arm"]])
    assert np.array_equal(s[LAY.state.slice("right_hand_joints")], [by_name[n] for n in LAY.joints["right_hand"]])
    assert np.array_equal(s[LAY.state.slice("left_ee_pose")], T_l.reshape(-1))  # row-major 4x4
    assert np.array_equal(s[LAY.state.slice("right_ee_pose")], T_r.reshape(-1))


def test_joint_state_problems_raise_specific_errors() -> None:
    names = list(LAY.all_joint_names)
    with pytest.raises(InputError, match="missing joints"):
        joints_by_group(names[1:], [0.0] * (len(names) - 1), LAY)
    with pytest.raises(InputError, match="names but"):
        joints_by_group(names, [0.0], LAY)
    pos = [0.0] * len(names)
    pos[3] = float("nan")
    with pytest.raises(InputError, match="non-finite"):
        joints_by_group(names, pos, LAY)
    q = joints_by_group(names, [0.0] * len(names), LAY)
    q["left_arm"] = q["left_arm"][:5]
    with pytest.raises(InputError, match="left_arm"):
        state_vector(q, np.eye(4), np.eye(4), LAY)
    q = joints_by_group(names, [0.0] * len(names), LAY)
    with pytest.raises(InputError, match="SE\\(3\\)"):
        state_vector(q, np.eye(4) * 2, np.eye(4), LAY)
