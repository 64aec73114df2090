"""Evaluation metrics against hand-computed values on tiny arrays, edge cases included (no trained models here)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dextacwam_ros.core import se3
from dextacwam_ros.core.preprocess import state_token_row
from dextacwam_ros.eval import metrics as M
from dextacwam_ros.layout import load_layout

LAY = load_layout()


# ---- latent ---------------------------------------------------------------------------------------------------
def test_latent_cosine_and_nmse_hand_computed():
    assert M.latent_cosine([1.0, 0.0], [1.0, 1.0]) == pytest.approx(1 / math.sqrt(2))
    assert M.latent_nmse([1.0, 0.0], [1.0, 1.0]) == pytest.approx(0.5)  # ||(0,-1)||^2 / ||(1,1)||^2
    assert M.latent_nmse([[2.0, 0.0]], [[1.0, 0.0]]) == pytest.approx(1.0)
    x = np.arange(12.0).reshape(3, 4) - 5
    assert M.latent_cosine(x, x) == pytest.approx(1.0)
    assert M.latent_nmse(x, x) == 0.0
    assert M.latent_cosine(-x, x) == pytest.approx(-1.0)
    assert math.isnan(M.latent_nmse([1.0, 2.0], [0.0, 0.0]))  # all-zero truth: undefined
    assert math.isnan(M.latent_cosine([0.0, 0.0], [1.0, 2.0]))
    with pytest.raises(M.MetricInputError, match="shape"):
        M.latent_nmse(np.zeros(3), np.zeros(4))
    with pytest.raises(M.MetricInputError, match="non-finite"):
        M.latent_cosine([np.nan, 1.0], [1.0, 1.0])


def test_copy_last_and_error_ratio():
    mem = np.arange(1.0, 4.0).reshape(1, 1, 3, 1, 1)  # [V, C, T_mem=3, h, w] = 1, 2, 3
    cl = M.copy_last_latents(mem, 2)
    assert cl.shape == (1, 1, 2, 1, 1) and np.all(cl == 3.0)
    acc = M.LatentAccumulator()
    true = np.array([4.0, 4.0]).reshape(1, 1, 2, 1, 1)
    acc.add(true.copy(), true, cl, "ep0")  # perfect model
    acc.add(true + 1.0, true, cl, "ep0")  # nmse (1+1)/(16+16) = 1/16; copy nmse 2/32 = 1/16 too
    s = acc.summary()
    assert s["n_windows"] == 2 and s["cosine"] == pytest.approx(1.0)
    assert s["nmse"] == pytest.approx((0 + 1 / 16) / 2)
    assert s["copy_last_nmse"] == pytest.approx(1 / 16)
    assert s["error_ratio_vs_copy_last"] == pytest.approx(0.5)


# ---- contact --------------------------------------------------------------------------------------------------
def _flow(mags):
    """[F, cells] magnitudes -> [F, cells, 3] flows along dx."""
    m = np.asarray(mags, dtype=np.float64)
    out = np.zeros((*m.shape, 3))
    out[..., 0] = m
    return out


def test_contact_threshold_is_strict_and_uses_all_three_channels():
    f = np.array([[0.3, 0.4, 0.0], [0.3, 0.4, 0.01], [0.0, 0.0, 0.6], [0.0, 0.0, -0.6], [0.49, 0.0, 0.0]])
    assert M.contact_mask(f).tolist() == [False, True, True, True, False]  # |(0.3, 0.4, 0)| = 0.5 is not > 0.5
    assert M.CONTACT_THRESHOLD_PX == 0.5
    with pytest.raises(M.MetricInputError, match="dx, dy, div"):
        M.contact_mask(np.zeros((4, 2)))


def test_contact_scores_hand_computed_and_no_contact_finger():
    truth = _flow([[1, 0, 1, 0], [0, 0, 0, 0]])  # finger 1 never in contact
    pred = _flow([[1, 1, 0, 0], [1, 0, 0, 0]])
    s = M.contact_scores(pred, truth)
    assert s["recall_per_finger"][0] == pytest.approx(0.5) and math.isnan(s["recall_per_finger"][1])
    assert s["precision_per_finger"] == pytest.approx([0.5, 0.0])
    assert s["recall_mean"] == pytest.approx(0.5)  # undefined finger excluded
    assert s["precision_mean"] == pytest.approx(0.25)
    assert s["f1"] == pytest.approx(2 * 0.25 * 0.5 / 0.75)
    assert s["recall_mean_authors"] == pytest.approx(0.25)  # authors: undefined finger scores 0, / 2 fingers
    assert s["fingers_with_contact"] == 1 and s["contact_ratio"] == pytest.approx(2 / 8)


def test_contact_edge_cases_no_contact_at_all_and_all_contact():
    zeros = _flow(np.zeros((5, 6)))
    s = M.contact_scores(zeros, zeros)
    assert math.isnan(s["recall_mean"]) and math.isnan(s["precision_mean"]) and math.isnan(s["f1"])
    assert s["recall_mean_authors"] == 0.0 and s["fingers_with_contact"] == 0
    ones = _flow(np.ones((5, 6)))
    s = M.contact_scores(ones, ones)
    assert s["recall_mean"] == 1.0 and s["precision_mean"] == 1.0 and s["f1"] == 1.0
    assert s["recall_mean_authors"] == 1.0 and s["contact_ratio"] == 1.0
    s = M.contact_scores(zeros, ones)  # predicts nothing: recall 0, precision undefined
    assert s["recall_mean"] == 0.0 and math.isnan(s["precision_mean"]) and math.isnan(s["f1"])
    assert s["f1_authors"] == 0.0


def test_contact_counts_pool_over_batches_and_finger_axis():
    c = M.ContactCounts(2)
    c.add(_flow([[1, 0], [0, 0]]), _flow([[1, 1], [0, 1]]))
    c.add(_flow([[0, 0], [1, 1]]), _flow([[0, 1], [1, 1]]))
    s = c.scores()
    # finger 0: TP 1 of 3 true; finger 1: TP 2 of 3 true; pooled, not averaged per batch
    assert s["recall_per_finger"] == pytest.approx([1 / 3, 2 / 3])
    t = np.moveaxis(_flow([[1, 0, 1, 0], [0, 1, 1, 1]]), 0, 1)  # [cells, F, 3]: fingers on axis 1
    assert M.contact_scores(t, t, finger_axis=1)["recall_per_finger"] == [1.0, 1.0]
    with pytest.raises(M.MetricInputError, match="fingers"):
        c.add(_flow(np.ones((3, 2))), _flow(np.ones((3, 2))))


def test_f1_and_retention():
    assert M.f1_score(0.749, 0.725) == pytest.approx(0.737, abs=5e-4)  # the paper's table
    assert M.f1_score(0.0, 0.0) == 0.0
    assert M.retention(0.7, 0.8) == pytest.approx(0.875)
    assert math.isnan(M.retention(0.5, 0.0))  # undefined, never 0 or inf
    assert math.isnan(M.retention(0.5, float("nan")))
    assert M.retention(0.0, 0.5) == 0.0


# ---- video ----------------------------------------------------------------------------------------------------
def test_psnr_hand_computed_and_cap():
    assert M.psnr(np.full((4, 4), 0.5), np.full((4, 4), 0.6)) == pytest.approx(20.0)  # mse 0.01
    assert M.psnr(np.zeros((2, 2), np.uint8), np.full((2, 2), 255, np.uint8)) == pytest.approx(0.0)  # mse 1
    a = np.random.default_rng(0).integers(0, 256, (3, 16, 16, 3), dtype=np.uint8)
    assert M.psnr(a, a) == M.PSNR_CAP_DB == 99.0  # identical: capped, not infinite
    with pytest.raises(M.MetricInputError, match="expected uint8"):
        M.psnr(np.full((2, 2), 3.0), np.zeros((2, 2)))


def test_ssim_constant_and_identical_images():
    c = np.full((16, 16), 0.4)
    assert M.ssim(c, c) == pytest.approx(1.0)
    a, b = np.full((16, 16), 0.2), np.full((16, 16), 0.6)
    c1 = (0.01) ** 2
    assert M.ssim(a, b) == pytest.approx((2 * 0.2 * 0.6 + c1) / (0.2**2 + 0.6**2 + c1))  # sigma terms cancel
    x = np.random.default_rng(1).integers(0, 256, (2, 20, 24, 3), dtype=np.uint8)
    assert M.ssim(x, x) == pytest.approx(1.0)
    assert M.ssim(x, 255 - x) < 0.5
    with pytest.raises(M.MetricInputError, match="smaller than"):
        M.ssim(np.zeros((8, 8)), np.zeros((8, 8)))


def test_ssim_matches_brute_force_gaussian_window():
    rng = np.random.default_rng(2)
    x, y = rng.random((13, 14)), rng.random((13, 14))
    g = M.gaussian_window(11, 1.5)
    assert g.sum() == pytest.approx(1.0) and g[5] == g.max()
    w2 = np.outer(g, g)
    vals = []
    for i in range(13 - 10):
        for j in range(14 - 10):
            px, py = x[i : i + 11, j : j + 11], y[i : i + 11, j : j + 11]
            mx, my = (w2 * px).sum(), (w2 * py).sum()
            vx, vy = (w2 * (px - mx) ** 2).sum(), (w2 * (py - my) ** 2).sum()
            cxy = (w2 * (px - mx) * (py - my)).sum()
            c1, c2 = 0.01**2, 0.03**2
            vals.append((2 * mx * my + c1) * (2 * cxy + c2) / ((mx**2 + my**2 + c1) * (vx + vy + c2)))
    assert M.ssim(x, y) == pytest.approx(np.mean(vals), rel=1e-10)


def test_video_quality_gray_clip():
    clip = np.random.default_rng(3).integers(0, 256, (2, 12, 12), dtype=np.uint8)
    q = M.video_quality(clip, clip)
    assert q == {"psnr": 99.0, "ssim": pytest.approx(1.0)}


def test_paired_difference_and_t_quantiles():
    d = M.paired_difference({"a": 3.0, "b": 5.0, "c": 1.0}, {"a": 1.0, "b": 2.0})  # c has no pair
    assert d["n_episodes"] == 2 and d["episodes"] == ["a", "b"]
    assert d["mean_diff"] == pytest.approx(2.5) and d["std_diff"] == pytest.approx(math.sqrt(0.5))
    half = 12.706 * math.sqrt(0.5) / math.sqrt(2)
    assert d["ci95"] == pytest.approx([2.5 - half, 2.5 + half])
    one = M.paired_difference({"a": 1.0}, {"a": 0.0})
    assert one["mean_diff"] == 1.0 and math.isnan(one["ci95"][0])
    assert M.t_quantile_975(30) == 2.042
    assert M.t_quantile_975(60) == pytest.approx(2.0003, abs=1e-3)
    assert M.t_quantile_975(120) == pytest.approx(1.9799, abs=1e-3)
    assert M.episode_means([1.0, 3.0, 5.0], ["x", "x", "y"]) == {"x": 2.0, "y": 5.0}


# ---- actions --------------------------------------------------------------------------------------------------
def _state() -> np.ndarray:
    s = np.zeros(LAY.state.width)
    s[LAY.state.slice("left_arm_joints")] = 0.1
    s[LAY.state.slice("right_hand_joints")] = 0.2
    for h in LAY.hands:
        s[LAY.state.slice(f"{h}_ee_pose")] = np.eye(4).reshape(-1)
    return s


def test_hold_last_is_state_token_row_and_horizon_windows():
    s = _state()
    hold = M.hold_last_chunk(s, LAY)
    assert hold.shape == (54, 226)
    assert np.array_equal(hold[0], state_token_row(s, LAY)) and np.array_equal(hold[53], hold[0])
    assert hold[0, LAY.action.slice("left_rel_pose")].tolist() == [0, 0, 0, 1, 0, 0, 0, 1, 0]  # identity
    assert np.array_equal(hold[0, LAY.action.slice("hand_targets")][22:], np.full(22, 0.2))
    assert M.horizon_windows(54) == ((0, 1), (1, 9), (9, 25), (25, 54))
    assert M.horizon_windows(20) == ((0, 1), (1, 9), (9, 20))


def test_action_step_errors_hand_computed():
    true = M.hold_last_chunk(_state(), LAY)
    pred = true.copy()
    pred[:, LAY.action.slice("left_rel_pose")][:, 0:3] += [0.003, 0.004, 0.0]  # 5 mm
    rz = se3.make_pose(se3.so3_exp(np.array([0.0, 0.0, np.radians(10.0)])), np.zeros(3))
    pred[:, LAY.action.slice("right_rel_pose")] = se3.matrix_to_rel9(rz)  # 10 deg
    pred[:, LAY.action.slice("hand_targets")] += 0.1
    true_n = np.zeros_like(true)
    pred_n = np.zeros_like(true)
    pred_n[:, LAY.action.slice("force")] = 1.0  # 60 of the 136 action dims off by 1
    e = M.action_step_errors(pred, true, pred_n, true_n, LAY)
    assert e["pos_err_mm/left"] == pytest.approx(np.full(54, 5.0))
    assert e["pos_err_mm/right"] == pytest.approx(np.zeros(54), abs=1e-9)
    assert e["rot_err_deg/right"] == pytest.approx(np.full(54, 10.0))
    assert e["rot_err_deg/left"] == pytest.approx(np.zeros(54), abs=1e-6)
    assert e["hand_mae_rad"] == pytest.approx(np.full(54, 0.1))
    assert e["mse"] == pytest.approx(np.full(54, 60 / 136))
    assert e["mse_block/force"] == pytest.approx(np.ones(54)) and np.all(e["mse_state_echo"] == 0)
    assert e["pose_decode_failures"] == 0


def test_action_identical_prediction_and_undecodable_rotation():
    true = M.hold_last_chunk(_state(), LAY)
    z = np.zeros_like(true)
    e = M.action_step_errors(true, true, z, z, LAY)
    for k, v in e.items():
        if k != "pose_decode_failures":
            assert np.allclose(v, 0.0, atol=1e-6), k
    bad = true.copy()
    bad[7, LAY.action.slice("left_rel_pose")][3:9] = 0.0  # zero 6D rotation at step 7
    e = M.action_step_errors(bad, true, z, z, LAY)
    assert e["pose_decode_failures"] == 1
    assert math.isnan(e["pos_err_mm/left"][7]) and math.isnan(e["rot_err_deg/left"][7])
    assert np.isfinite(np.delete(e["pos_err_mm/left"], 7)).all()
    with pytest.raises(M.MetricInputError, match="expected"):
        M.action_step_errors(true[:, :10], true[:, :10], z[:, :10], z[:, :10], LAY)


def test_action_accumulator_pools_steps_per_horizon_window_with_mask():
    acc = M.ActionAccumulator(54)
    k = np.arange(54.0)
    acc.add({"mse": k, "pose_decode_failures": 2}, np.ones(54, bool), "ep0")
    mask = np.arange(54) < 50
    acc.add({"mse": k + 100.0 * ~mask, "pose_decode_failures": 0}, mask, "ep1")  # padded steps carry junk
    s = acc.summary()
    bh = s["by_horizon"]
    assert bh["[0,1)"]["mse"] == 0.0 and bh["[1,9)"]["mse"] == pytest.approx(4.5)
    assert bh["[9,25)"]["mse"] == pytest.approx(16.5)
    assert bh["[25,54)"]["mse"] == pytest.approx((np.arange(25, 54).sum() + np.arange(25, 50).sum()) / (29 + 25))
    assert s["per_step"]["mse"][53] == 53.0 and s["per_step"]["mse"][10] == 10.0
    assert s["per_episode"]["ep1"]["mse"] == pytest.approx(np.arange(50).mean())
    assert s["n_chunks"] == 2 and s["pose_decode_failures"] == 2
