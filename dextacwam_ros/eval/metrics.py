"""Evaluation metrics (numpy only, no ROS, no torch): every definition and where it comes from.

Sources: "paper" = the DexTacWAM paper (tables "Tactile world-model prediction quality", "Tactile-encoder
component ablations", "Visual prediction retention"); "authors" = the authors' public evaluation code
(DexTacWAM `scripts/eval_wm_contact_recall.py`, `runner/visual_vae_adapter_trainer.py::_V4BAccumulator`,
`scripts/eval_wm_video_quality.py`); "GE" = Genie Envisioner's open-loop `act_metric`. Where the sources are silent
the choice made here is said so, with the reason.

Latent prediction (paper, table "Tactile world-model prediction quality"):
    cosine  cos(p, t) = <p, t> / (||p|| ||t||) over the flattened future latents of one window (all future slots,
            channels and cells of the views asked for), then averaged over windows.
    NMSE    ||p - t||^2 / ||t||^2 over the same flattened latents (sum over elements / sum over elements, no mean;
            a window whose true latents are all zero has NMSE undefined: NaN), then averaged over windows.
    copy-last baseline: the last memory slot repeated over every future slot.
    error ratio = mean NMSE(model) / mean NMSE(copy-last) over the same windows (ratio of the means, not the mean
            of per-window ratios: it stays finite when one window's copy-last error is near zero).

Contact (paper + REFERENCE "Contact recall"; authors' `_V4BAccumulator`):
    a flow cell is in contact when the Euclidean norm of its (dx, dy, div) vector in physical units (native px;
    div in native px per grid cell) exceeds CONTACT_THRESHOLD_PX = 0.5. Counts are pooled over every cell and
    frame of every window (per finger), then per finger: recall = TP / true-contact cells, precision = TP /
    predicted-contact cells. recall_mean / precision_mean average over fingers; F1 = 2 P R / (P + R) of those
    two means (this reproduces the paper's table: P 0.749, R 0.725 -> F1 0.737).
    Fingers with no true contact (recall) or no predicted contact (precision): the ratio is undefined. The
    headline `recall_mean` / `precision_mean` average over the fingers where it is defined (NaN when no finger
    has one). The authors' code divides by max(count, 1) and then by the number of fingers, which scores such a
    finger 0 and so pulls the mean down when a finger never touches; that number is reported beside it as
    `recall_mean_authors` / `precision_mean_authors` / `f1_authors` (comparable with the paper's figures).
    Recall @1 / @9 (paper, table "Tactile-encoder component ablations"; REFERENCE): recall of the stage-1 flow
    heads for tactile clips of T = 1 and T = 9 frames (clip length, not top-k).
    Retention = post-fusion recall / pre-fusion recall (paper Eq. "Retention"); NaN when the pre-fusion recall
    is 0 or undefined (the ratio does not exist; it is never reported as 0 or infinity).

Video (authors' `eval_wm_video_quality.py`; SSIM of Wang et al. 2004):
    images are scaled to [0, 1] (uint8 / 255). PSNR = 10 log10(1 / MSE) with the MSE over a whole clip of one
    view (frames, pixels, channels), capped at PSNR_CAP_DB = 99 dB (the authors return 99 dB for an MSE <= 1e-12;
    the cap is applied as a ceiling here, so identical clips give 99 dB rather than infinity).
    SSIM: 11 x 11 Gaussian window (sigma 1.5, normalised to sum 1), K1 = 0.01, K2 = 0.03, L = 1, biased local
    (co)variances, evaluated on the valid region only (no padding), mean over the map, per channel, then averaged
    over channels and frames. skimage / torchmetrics are not dependencies: written here in numpy.
    Paired per-episode comparison (paper appendix "Visual prediction retention protocol"): per episode the value
    is averaged over its windows and views (views of one episode are not independent), then differences
    model - baseline over the episodes both have: mean, sample std, and a two-sided 95 % Student-t interval.

Open-loop actions (GE `act_metric`; authors' open-loop metrics):
    MSE per horizon window [0, 1), [1, 9), [9, 25), [25, 54) of the chunk, in the model's normalised action space
    (every dimension quantile-normalised to about [-1, 1], so metres, radians and newtons weigh alike), over the
    action dimensions the robot uses (every block except the state echo; the echo is reported separately).
    Steps are pooled within a window over every evaluated chunk (each valid step weighs the same; padded steps,
    mask False, are excluded).
    EE position error (mm) per arm: || t_pred - t_true || of the decoded rel9 poses (relative to the same anchor,
    so it equals the base-frame distance of the two targets); rotation error (deg): geodesic angle of
    R_pred^T R_true (rel9 decoded by `core.se3.rel9_to_matrix`, Gram-Schmidt); a predicted 6D rotation that
    cannot be decoded (zero or parallel columns) makes that step NaN and is counted in `pose_decode_failures`.
    Hand joint MAE (rad): mean |pred - true| over the 44 hand targets, raw units.
Baselines:
    hold_last ("zero motion"): every step equals the anchor state's own targets, `core.preprocess.state_token_row`
        of the anchor state: relative pose identity, joint targets = the measured joints, forces 0, state echo =
        the anchor state. The robot stays where it is.
    mid_range: the zero vector in normalised space (every dimension at the middle of its q01..q99 range), what a
        model that collapsed onto the normalisation centre would output.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dextacwam_ros.core import se3
from dextacwam_ros.core.preprocess import state_token_row
from dextacwam_ros.layout import Layout

F64 = NDArray[np.float64]

CONTACT_THRESHOLD_PX = 0.5  # |(dx, dy, div)| in native px; paper / REFERENCE "Contact recall"
PSNR_CAP_DB = 99.0  # authors' eval_wm_video_quality.py
HORIZON_WINDOWS: tuple[tuple[int, int], ...] = ((0, 1), (1, 9), (9, 25), (25, 54))  # GE act_metric
SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
SSIM_K1 = 0.01
SSIM_K2 = 0.03


class EvalError(Exception):
    """Base class of every error raised by dextacwam_ros.eval."""


class MetricInputError(EvalError, ValueError):
    """A metric got arrays of the wrong shape, dtype or range; the message names the argument."""


def _pair(name: str, pred: Any, true: Any) -> tuple[F64, F64]:
    p, t = np.asarray(pred, dtype=np.float64), np.asarray(true, dtype=np.float64)
    if p.shape != t.shape:
        raise MetricInputError(f"{name}: prediction shape {list(p.shape)} != truth shape {list(t.shape)}")
    if p.size == 0:
        raise MetricInputError(f"{name}: empty arrays")
    if not (np.isfinite(p).all() and np.isfinite(t).all()):
        raise MetricInputError(
            f"{name}: non-finite values (prediction {int((~np.isfinite(p)).sum())}, "
            f"truth {int((~np.isfinite(t)).sum())})"
        )
    return p, t


def _nanmean(values: Iterable[float]) -> float:
    a = np.asarray(list(values), dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


# ---- latent prediction -------------------------------------------------------------------------------------
def latent_cosine(pred: Any, true: Any, eps: float = 1e-12) -> float:
    """cos(p, t) over every element (flattened); NaN when either vector is zero."""
    p, t = _pair("latent_cosine", pred, true)
    den = float(np.linalg.norm(p) * np.linalg.norm(t))
    return float(np.dot(p.ravel(), t.ravel()) / den) if den > eps else float("nan")


def latent_nmse(pred: Any, true: Any, eps: float = 1e-12) -> float:
    """||p - t||^2 / ||t||^2 (sums over every element); NaN when the truth is all zero."""
    p, t = _pair("latent_nmse", pred, true)
    den = float(np.sum(t * t))
    return float(np.sum((p - t) ** 2) / den) if den > eps else float("nan")


def copy_last_latents(memory: Any, t_future: int, time_axis: int = -3) -> F64:
    """The copy-last-frame forecast: the last memory slot repeated t_future times along time_axis.

    memory [..., T_mem, h, w] (time_axis -3 by default, e.g. [V, C, T_mem, h, w]) -> [..., t_future, h, w].
    """
    m = np.asarray(memory, dtype=np.float64)
    if m.ndim < 1 or m.shape[time_axis] < 1:
        raise MetricInputError(f"copy_last_latents: memory shape {list(m.shape)} has no slot on axis {time_axis}")
    last = np.take(m, [m.shape[time_axis] - 1], axis=time_axis)
    reps = [1] * m.ndim
    reps[time_axis] = int(t_future)
    return np.tile(last, reps)


@dataclass
class LatentAccumulator:
    """Per-window latent cosine / NMSE of a model and of the copy-last baseline; `summary()` aggregates."""

    cosine: list[float] = field(default_factory=list)
    nmse: list[float] = field(default_factory=list)
    copy_cosine: list[float] = field(default_factory=list)
    copy_nmse: list[float] = field(default_factory=list)
    episodes: list[str] = field(default_factory=list)

    def add(self, pred: Any, true: Any, copy_last: Any, episode: str = "") -> None:
        self.cosine.append(latent_cosine(pred, true))
        self.nmse.append(latent_nmse(pred, true))
        self.copy_cosine.append(latent_cosine(copy_last, true))
        self.copy_nmse.append(latent_nmse(copy_last, true))
        self.episodes.append(episode)

    def summary(self) -> dict[str, Any]:
        nm, cn = _nanmean(self.nmse), _nanmean(self.copy_nmse)
        return {
            "n_windows": len(self.nmse),
            "cosine": _nanmean(self.cosine),
            "nmse": nm,
            "copy_last_cosine": _nanmean(self.copy_cosine),
            "copy_last_nmse": cn,
            "error_ratio_vs_copy_last": nm / cn if np.isfinite(cn) and cn > 0 else float("nan"),
        }


# ---- contact in flow space ---------------------------------------------------------------------------------
def contact_mask(flow: Any, threshold: float = CONTACT_THRESHOLD_PX) -> NDArray[np.bool_]:
    """[..., 3] physical (dx, dy, div) -> bool [...]: || (dx, dy, div) || > threshold."""
    f = np.asarray(flow, dtype=np.float64)
    if f.ndim < 1 or f.shape[-1] != 3:
        raise MetricInputError(f"contact_mask: flow shape {list(f.shape)}; expected [..., 3] (dx, dy, div)")
    return np.linalg.norm(f, axis=-1) > threshold


@dataclass
class ContactCounts:
    """Per-finger contact counts pooled over everything added (authors' accumulator); `scores()` -> metrics."""

    n_fingers: int
    threshold: float = CONTACT_THRESHOLD_PX
    true_positive: F64 = field(init=False)
    true_contact: F64 = field(init=False)
    pred_contact: F64 = field(init=False)
    cells: F64 = field(init=False)

    def __post_init__(self) -> None:
        z = np.zeros(int(self.n_fingers), dtype=np.float64)
        self.true_positive, self.true_contact, self.pred_contact, self.cells = z.copy(), z.copy(), z.copy(), z.copy()

    def add(self, pred_flow: Any, true_flow: Any, finger_axis: int = 0) -> None:
        """pred/true physical flow [..., F, ..., 3] with the fingers on finger_axis (channels last)."""
        p, t = _pair("contact", pred_flow, true_flow)
        if p.ndim < 2 or p.shape[-1] != 3:
            raise MetricInputError(f"contact: flow shape {list(p.shape)}; expected [..., 3] with a finger axis")
        ax = finger_axis % (p.ndim - 1)
        if p.shape[ax] != self.n_fingers:
            raise MetricInputError(f"contact: {p.shape[ax]} fingers on axis {finger_axis}; expected {self.n_fingers}")
        pa = np.moveaxis(contact_mask(p, self.threshold), ax, 0).reshape(self.n_fingers, -1)
        ta = np.moveaxis(contact_mask(t, self.threshold), ax, 0).reshape(self.n_fingers, -1)
        self.true_positive += (pa & ta).sum(axis=1)
        self.true_contact += ta.sum(axis=1)
        self.pred_contact += pa.sum(axis=1)
        self.cells += ta.shape[1]

    def scores(self) -> dict[str, Any]:
        """Per-finger recall / precision (NaN where undefined) and their means; see the module docstring."""
        with np.errstate(invalid="ignore", divide="ignore"):
            recall = np.where(self.true_contact > 0, self.true_positive / self.true_contact, np.nan)
            precision = np.where(self.pred_contact > 0, self.true_positive / self.pred_contact, np.nan)
        r, p = _nanmean(recall), _nanmean(precision)
        r_a = float(np.nan_to_num(recall, nan=0.0).mean())
        p_a = float(np.nan_to_num(precision, nan=0.0).mean())
        return {
            "threshold_px": self.threshold,
            "recall_per_finger": recall.tolist(),
            "precision_per_finger": precision.tolist(),
            "recall_mean": r,
            "precision_mean": p,
            "f1": f1_score(p, r),
            "fingers_with_contact": int((self.true_contact > 0).sum()),
            "fingers": int(self.n_fingers),
            "contact_ratio": float(self.true_contact.sum() / max(self.cells.sum(), 1.0)),
            "recall_mean_authors": r_a,
            "precision_mean_authors": p_a,
            "f1_authors": f1_score(p_a, r_a),
        }


def f1_score(precision: float, recall: float) -> float:
    """2 P R / (P + R); NaN when either is NaN, 0 when both are 0."""
    if not (np.isfinite(precision) and np.isfinite(recall)):
        return float("nan")
    s = precision + recall
    return float(2 * precision * recall / s) if s > 0 else 0.0


def contact_scores(
    pred_flow: Any, true_flow: Any, finger_axis: int = 0, threshold: float = CONTACT_THRESHOLD_PX
) -> dict[str, Any]:
    """One-shot ContactCounts(...).add(...).scores() for physical flows [..., F, ..., 3]."""
    t = np.asarray(true_flow)
    ax = finger_axis % max(t.ndim - 1, 1)
    c = ContactCounts(int(t.shape[ax]), threshold)
    c.add(pred_flow, true_flow, finger_axis)
    return c.scores()


def retention(post_recall: float, pre_recall: float) -> float:
    """Post-fusion recall / pre-fusion recall (paper); NaN when pre is 0, NaN or infinite (undefined)."""
    if not (np.isfinite(post_recall) and np.isfinite(pre_recall)) or pre_recall <= 0:
        return float("nan")
    return float(post_recall / pre_recall)


# ---- video -------------------------------------------------------------------------------------------------
def to_unit_range(img: Any) -> F64:
    """uint8 [0, 255] -> float [0, 1]; float input must already lie in [0, 1]."""
    a = np.asarray(img)
    if a.dtype == np.uint8:
        return a.astype(np.float64) / 255.0
    f = a.astype(np.float64)
    if f.size and (f.min() < -1e-6 or f.max() > 1 + 1e-6):
        raise MetricInputError(f"image values in [{f.min():.3g}, {f.max():.3g}]; expected uint8 or floats in [0, 1]")
    return f


def psnr(pred: Any, true: Any, cap_db: float = PSNR_CAP_DB) -> float:
    """10 log10(1 / MSE) over every element, images in [0, 1] (uint8 is scaled), capped at cap_db."""
    p, t = _pair("psnr", to_unit_range(pred), to_unit_range(true))
    mse = float(np.mean((p - t) ** 2))
    if mse <= 0:
        return float(cap_db)
    return float(min(10.0 * math.log10(1.0 / mse), cap_db))


def gaussian_window(size: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> F64:
    """1-D Gaussian of `size` taps, normalised to sum 1 (the 2-D window is its outer product)."""
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2.0
    g = np.exp(-(x**2) / (2 * sigma**2))
    return g / g.sum()


def _filter_valid(img: F64, g: F64) -> F64:
    """Separable 'valid' filtering of [H, W] with the outer product of g."""
    k = g.size
    rows = np.lib.stride_tricks.sliding_window_view(img, k, axis=0) @ g  # [H-k+1, W]
    return np.lib.stride_tricks.sliding_window_view(rows, k, axis=1) @ g  # [H-k+1, W-k+1]


def ssim_2d(
    pred: F64, true: F64, window: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA, data_range: float = 1.0
) -> float:
    """SSIM of one single-channel image pair [H, W] (Wang et al. 2004), valid region, mean of the map."""
    if pred.shape != true.shape or pred.ndim != 2:
        raise MetricInputError(f"ssim: expected two [H, W] images of one shape, got {pred.shape} and {true.shape}")
    if min(pred.shape) < window:
        raise MetricInputError(f"ssim: image {list(pred.shape)} is smaller than the {window}x{window} window")
    g = gaussian_window(window, sigma)
    c1, c2 = (SSIM_K1 * data_range) ** 2, (SSIM_K2 * data_range) ** 2
    mx, my = _filter_valid(pred, g), _filter_valid(true, g)
    sxx = _filter_valid(pred * pred, g) - mx * mx
    syy = _filter_valid(true * true, g) - my * my
    sxy = _filter_valid(pred * true, g) - mx * my
    num = (2 * mx * my + c1) * (2 * sxy + c2)
    den = (mx * mx + my * my + c1) * (sxx + syy + c2)
    return float(np.mean(num / den))


def ssim(pred: Any, true: Any) -> float:
    """SSIM averaged over channels and frames: [H, W], [H, W, C] or [T, H, W, C] (uint8, or floats in [0, 1])."""
    p, t = _pair("ssim", to_unit_range(pred), to_unit_range(true))
    if p.ndim == 2:
        return ssim_2d(p, t)
    if p.ndim == 3:
        p, t = p[None], t[None]
    if p.ndim != 4:
        raise MetricInputError(f"ssim: shape {list(p.shape)}; expected [H, W], [H, W, C] or [T, H, W, C]")
    vals = [ssim_2d(p[i, :, :, c], t[i, :, :, c]) for i in range(p.shape[0]) for c in range(p.shape[3])]
    return float(np.mean(vals))


def video_quality(pred: Any, true: Any) -> dict[str, float]:
    """PSNR and SSIM of one view's clip [T, H, W, C] (or [T, H, W] gray)."""
    p, t = np.asarray(pred), np.asarray(true)
    if p.ndim == 3:
        p, t = p[..., None], t[..., None]
    return {"psnr": psnr(p, t), "ssim": ssim(p, t)}


# Two-sided 95 % Student-t quantiles t_{0.975, df} for df = 1..30 (standard table values).
_T975 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)


def t_quantile_975(df: int) -> float:
    """t_{0.975, df}: the table for df <= 30, the Cornish-Fisher expansion about z = 1.95996 beyond (error < 1e-3)."""
    if df < 1:
        return float("nan")
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def paired_difference(model: Mapping[str, float], baseline: Mapping[str, float]) -> dict[str, Any]:
    """Paired per-episode differences model - baseline over the episodes both have finite values for."""
    keys = sorted(k for k in model if k in baseline and np.isfinite(model[k]) and np.isfinite(baseline[k]))
    d = np.asarray([model[k] - baseline[k] for k in keys], dtype=np.float64)
    n = int(d.size)
    out: dict[str, Any] = {"n_episodes": n, "episodes": keys, "mean_diff": float(d.mean()) if n else float("nan")}
    if n >= 2:
        sd = float(d.std(ddof=1))
        half = t_quantile_975(n - 1) * sd / math.sqrt(n)
        out.update(std_diff=sd, ci95=[out["mean_diff"] - half, out["mean_diff"] + half])
    else:
        out.update(std_diff=float("nan"), ci95=[float("nan"), float("nan")])
    return out


def episode_means(values: Sequence[float], episodes: Sequence[str]) -> dict[str, float]:
    """Mean of the finite values of each episode (windows and views of one episode averaged together)."""
    acc: dict[str, list[float]] = {}
    for v, e in zip(values, episodes, strict=True):
        acc.setdefault(e, []).append(float(v))
    return {e: _nanmean(v) for e, v in acc.items()}


# ---- open-loop actions -------------------------------------------------------------------------------------
def hold_last_chunk(state: Any, layout: Layout, chunk_len: int | None = None) -> F64:
    """Raw [L, action_width]: every step = state_token_row(anchor state) (pose identity, joints = measured)."""
    row = state_token_row(np.asarray(state, dtype=np.float64), layout)
    return np.repeat(row[None], int(chunk_len or layout.chunk_len), axis=0)


def horizon_windows(chunk_len: int) -> tuple[tuple[int, int], ...]:
    """GE's act_metric windows, clipped to the chunk (the last window ends at the chunk length)."""
    out = tuple((a, min(b, chunk_len)) for a, b in HORIZON_WINDOWS if a < chunk_len)
    if out and out[-1][1] < chunk_len:
        out = (*out[:-1], (out[-1][0], chunk_len))
    return out


def window_label(a: int, b: int) -> str:
    return f"[{a},{b})"


def _decode_poses(v9: F64) -> tuple[F64, NDArray[np.bool_]]:
    """[L, 9] rel9 -> ([L, 4, 4] with NaN where undecodable, ok [L])."""
    ok = np.ones(v9.shape[0], dtype=bool)
    try:
        return se3.rel9_to_matrix(v9), ok
    except se3.PoseError:
        out = np.full((v9.shape[0], 4, 4), np.nan)
        for i in range(v9.shape[0]):
            try:
                out[i] = se3.rel9_to_matrix(v9[i])
            except se3.PoseError:
                ok[i] = False
        return out, ok


def action_step_errors(pred_raw: Any, true_raw: Any, pred_norm: Any, true_norm: Any, layout: Layout) -> dict[str, Any]:
    """Per-step errors of one chunk: every value is an [L] array (see the module docstring for definitions).

    pred/true_raw: [L, A] raw units (rel9 poses); pred/true_norm: the same normalised with ONE set of stats.
    Keys: mse (normalised, action blocks without the state echo), mse_state_echo, mse_block/<name>,
    pos_err_mm/<hand>, rot_err_deg/<hand>, hand_mae_rad, and pose_decode_failures (int).
    """
    pr, tr = _pair("actions (raw)", pred_raw, true_raw)
    pn, tn = _pair("actions (normalised)", pred_norm, true_norm)
    a_w = layout.action.width
    if pr.ndim != 2 or pr.shape[1] != a_w or pn.shape != pr.shape:
        raise MetricInputError(
            f"actions: shapes raw {list(pr.shape)} / normalised {list(pn.shape)}; expected [L, {a_w}]"
        )
    sq = (pn - tn) ** 2
    names = [n for n, _ in layout.action.blocks]
    act_cols = np.concatenate([np.arange(a_w)[layout.action.slice(n)] for n in names if n != "state"])
    out: dict[str, Any] = {"mse": sq[:, act_cols].mean(axis=1)}
    if "state" in names:
        out["mse_state_echo"] = sq[:, layout.action.slice("state")].mean(axis=1)
    for n in names:
        out[f"mse_block/{n}"] = sq[:, layout.action.slice(n)].mean(axis=1)
    failures = 0
    for h in layout.hands:
        sl = layout.action.slice(f"{h}_rel_pose")
        Tp, okp = _decode_poses(pr[:, sl])
        Tt, okt = _decode_poses(tr[:, sl])
        if not okt.all():
            raise MetricInputError(f"true {h}_rel_pose: {int((~okt).sum())} step(s) are not a decodable rotation")
        failures += int((~okp).sum())
        pos = np.linalg.norm(Tp[:, :3, 3] - Tt[:, :3, 3], axis=-1) * 1e3
        with np.errstate(invalid="ignore"):
            rot = np.degrees(se3.rotation_angle(np.swapaxes(Tp[:, :3, :3], -1, -2) @ Tt[:, :3, :3]))
        out[f"pos_err_mm/{h}"] = np.where(okp, pos, np.nan)
        out[f"rot_err_deg/{h}"] = np.where(okp, rot, np.nan)
    out["hand_mae_rad"] = np.abs(
        pr[:, layout.action.slice("hand_targets")] - tr[:, layout.action.slice("hand_targets")]
    ).mean(axis=1)
    out["pose_decode_failures"] = failures
    return out


@dataclass
class ActionAccumulator:
    """Collects action_step_errors of many chunks; summary() pools steps per horizon window and per step."""

    chunk_len: int
    steps: dict[str, list[F64]] = field(default_factory=dict)
    masks: list[NDArray[np.bool_]] = field(default_factory=list)
    episodes: list[str] = field(default_factory=list)
    pose_decode_failures: int = 0

    def add(self, errors: Mapping[str, Any], mask: Any, episode: str) -> None:
        m = np.asarray(mask, dtype=bool).reshape(-1)
        if m.size != self.chunk_len:
            raise MetricInputError(f"mask: {m.size} steps; expected {self.chunk_len}")
        for k, v in errors.items():
            if k == "pose_decode_failures":
                self.pose_decode_failures += int(v)
                continue
            a = np.asarray(v, dtype=np.float64)
            if a.shape != (self.chunk_len,):
                raise MetricInputError(f"{k}: shape {list(a.shape)}; expected [{self.chunk_len}]")
            self.steps.setdefault(k, []).append(a)
        self.masks.append(m)
        self.episodes.append(episode)

    @property
    def n_chunks(self) -> int:
        return len(self.masks)

    def _pooled(self, key: str, lo: int, hi: int, rows: Sequence[int] | None = None) -> float:
        idx = range(self.n_chunks) if rows is None else rows
        vals = [self.steps[key][i][lo:hi][self.masks[i][lo:hi]] for i in idx]
        flat = np.concatenate(vals) if vals else np.zeros(0)
        flat = flat[np.isfinite(flat)]
        return float(flat.mean()) if flat.size else float("nan")

    def summary(self) -> dict[str, Any]:
        L = self.chunk_len
        wins = horizon_windows(L)
        out: dict[str, Any] = {"n_chunks": self.n_chunks, "pose_decode_failures": self.pose_decode_failures}
        if not self.n_chunks:
            return out
        out["by_horizon"] = {
            window_label(a, b): {k: self._pooled(k, a, b) for k in sorted(self.steps)} for a, b in wins
        }
        out["overall"] = {k: self._pooled(k, 0, L) for k in sorted(self.steps)}
        stack = {k: np.stack(v) for k, v in self.steps.items()}
        mask = np.stack(self.masks)
        per_step: dict[str, list[float]] = {}
        for k, a in stack.items():
            with np.errstate(invalid="ignore"):
                ok = mask & np.isfinite(a)
                cnt = ok.sum(axis=0)
                s = np.where(ok, a, 0.0).sum(axis=0)
                per_step[k] = np.where(cnt > 0, s / np.maximum(cnt, 1), np.nan).tolist()
        out["per_step"] = per_step
        by_ep: dict[str, list[int]] = {}
        for i, e in enumerate(self.episodes):
            by_ep.setdefault(e, []).append(i)
        out["per_episode"] = {
            e: {k: self._pooled(k, 0, L, rows) for k in sorted(self.steps)} for e, rows in by_ep.items()
        }
        return out
