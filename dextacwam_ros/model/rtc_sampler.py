"""Real-time chunking (Black et al. 2025, arXiv 2506.07339): guided Euler sampling of the action expert.

Project convention (predictor.py): σ runs from 1 (noise) to 0 (data), x_σ = (1 − σ)·x0 + σ·ε, the
model predicts v_σ ≈ ε − x0 = dx/dσ, and an Euler step is x ← x + (σ_next − σ)·v_σ. RTC is written
in flow time τ = 1 − σ (0 noise, 1 data) with v_τ = dx/dτ = −v_σ. Per step:

  x̂0 = x − σ·v_σ(x, σ)                      (RTC: Â¹ = A + (1 − τ)·v_τ, the same quantity)
  g  = Jᵀ[(Y − x̂0) ⊙ W],  J = ∂x̂0/∂x          (one vector-Jacobian product)
  w  = min(β, c·inv_r2),  c = (1 − τ)/τ,  inv_r2 = (τ² + (1 − τ)²)/(1 − τ)²
  v_σ ← v_σ − w·g                            (RTC: v_τ ← v_τ + w·g, and v_σ = −v_τ)

so that the Euler step x + (σ_next − σ)·(v_σ − w·g) = x + (σ − σ_next)·w·g moves x along +g,
towards the target prefix Y. Everything happens in normalised action space.

Method inpaint (`inpaint_sample`, the default; docs/executor.md §14.6) replaces the guidance by soft-mask
replacement: after each Euler step to a noise level σ' > 0, x ← W⊙x_Y(σ') + (1 − W)⊙x with
x_Y(σ') = (1 − σ')·Y + σ'·x_init, the target on the same noise path as the sample. The model sees the leftover
prefix at every step and samples the rest to fit it; no VJP runs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from dextacwam_ros.core.errors import InputError
from dextacwam_ros.core.rtc import RTC_METHODS, RTCParamError
from dextacwam_ros.model.observation import Observation
from dextacwam_ros.model.predictor import ChunkPredictor, ChunkResult

VelocityFn = Callable[[torch.Tensor, float], torch.Tensor]  # (x [..., H, A], sigma) -> v_sigma [..., H, A]


def guidance_weight(sigma: float, beta: float) -> float:
    """w = min(β, c·inv_r2) at noise level σ (τ = 1 − σ); β at the ends τ → 0 and τ → 1, where c·inv_r2 → ∞."""
    b = float(beta)
    if not math.isfinite(b) or b < 0:
        raise RTCParamError(f"beta = {beta!r}; expected a finite value >= 0 (0 disables guidance)")
    if b == 0.0:
        return 0.0
    tau = 1.0 - float(sigma)
    if not 0.0 < tau < 1.0:
        return b  # τ = 0: c = ∞; τ = 1: inv_r2 = ∞ (c·inv_r2 = (τ² + (1−τ)²)/(τ(1−τ)) → ∞ at both ends)
    c = (1.0 - tau) / tau
    inv_r2 = (tau * tau + (1.0 - tau) ** 2) / (1.0 - tau) ** 2
    raw = c * inv_r2
    return b if not math.isfinite(raw) else min(b, raw)


def _weights_like(weights: torch.Tensor | np.ndarray | Sequence[float], x: torch.Tensor) -> torch.Tensor:
    w = torch.as_tensor(np.asarray(weights, dtype=np.float64) if not isinstance(weights, torch.Tensor) else weights)
    H, A = x.shape[-2:]
    if w.dim() == 1:
        if w.shape[0] != H:
            raise InputError(f"weights: shape {list(w.shape)}; expected [{H}] or [{H}, {A}]")
        w = w[:, None]
    elif tuple(w.shape) != (H, A):
        raise InputError(f"weights: shape {list(w.shape)}; expected [{H}] or [{H}, {A}]")
    if not torch.isfinite(w).all() or (w < 0).any():
        raise InputError("weights: expected finite values >= 0")
    return w.to(device=x.device, dtype=x.dtype)


def _sigma_list(sigmas: torch.Tensor | Sequence[float]) -> list[float]:
    s = [float(v) for v in (sigmas.tolist() if isinstance(sigmas, torch.Tensor) else sigmas)]
    if len(s) < 2:
        raise RTCParamError(f"sigmas: {len(s)} value(s); expected >= 2 (N steps need N + 1 noise levels)")
    if not all(math.isfinite(v) for v in s) or s[0] > 1.0 or s[-1] < 0.0:
        raise RTCParamError(f"sigmas: expected finite values in [0, 1], got first {s[0]}, last {s[-1]}")
    if any(b >= a for a, b in zip(s[:-1], s[1:], strict=True)):
        raise RTCParamError("sigmas: expected strictly decreasing noise levels (1 = noise, 0 = data)")
    return s


def _sampler_args(x_init: torch.Tensor, sigmas: torch.Tensor | Sequence[float], target: torch.Tensor | np.ndarray,
                  weights: torch.Tensor | np.ndarray | Sequence[float]) -> tuple[list[float], torch.Tensor, torch.Tensor]:
    """Both samplers' checked arguments: (σ list, target expanded to x_init's shape, weights [..., H, 1 or A])."""
    if not isinstance(x_init, torch.Tensor) or not x_init.is_floating_point() or x_init.dim() < 2:
        raise InputError("x_init: expected a float tensor [..., H, A]")
    s = _sigma_list(sigmas)
    y = torch.as_tensor(target).to(device=x_init.device, dtype=x_init.dtype)
    if y.dim() > x_init.dim() or tuple(y.shape[-2:]) != tuple(x_init.shape[-2:]):
        raise InputError(f"target: shape {list(y.shape)}; expected [{x_init.shape[-2]}, {x_init.shape[-1]}]")
    if not torch.isfinite(y).all():
        raise InputError("target: contains non-finite values")
    return s, y.expand_as(x_init), _weights_like(weights, x_init)


def guided_velocity(
    velocity_fn: VelocityFn,
    x: torch.Tensor,
    sigma: float,
    target: torch.Tensor,
    weights: torch.Tensor,
    beta: float,
) -> tuple[torch.Tensor, float]:
    """(v_σ − w·g, w) at (x, σ); g from one VJP through x̂0 = x − σ·v(x, σ). w = 0 (β = 0) skips the VJP and
    returns velocity_fn(x, σ) evaluated without autograd, bit-identical to the unguided sampler."""
    w = guidance_weight(sigma, beta)
    if w == 0.0:
        with torch.no_grad():
            return velocity_fn(x, sigma), 0.0
    with torch.enable_grad():
        xg = x.detach().requires_grad_(True)
        v = velocity_fn(xg, sigma)
        x0_hat = xg - sigma * v
        err = (target - x0_hat.detach()) * weights
        (g,) = torch.autograd.grad(x0_hat, xg, grad_outputs=err.to(x0_hat.dtype))
    return v.detach() - w * g.to(v.dtype), w


def guided_sample(
    velocity_fn: VelocityFn,
    x_init: torch.Tensor,
    sigmas: torch.Tensor | Sequence[float],
    target: torch.Tensor | np.ndarray,
    weights: torch.Tensor | np.ndarray | Sequence[float],
    beta: float,
    trace: list[float] | None = None,
) -> torch.Tensor:
    """RTC-guided Euler sampling from x_init (noise at sigmas[0]) down the schedule `sigmas` (σ = 1 noise → 0 data).

    x_init [..., H, A]; target Y [H, A] or x_init's shape (normalised actions; rows with weight 0 are ignored);
    weights W [H] or [H, A] (core.rtc.soft_mask); beta β ≥ 0 (0: plain Euler, exactly the unguided sample).
    `trace`, if given, receives the guidance weight w of each step. Do not call under torch.inference_mode.
    """
    if torch.is_inference_mode_enabled():
        raise RTCParamError("guided_sample: called under torch.inference_mode; the guidance needs autograd")
    s, y, w_mask = _sampler_args(x_init, sigmas, target, weights)
    guidance_weight(s[0], beta)  # validates beta
    x = x_init.detach()
    for i in range(len(s) - 1):
        v, w = guided_velocity(velocity_fn, x, s[i], y, w_mask, beta)
        x = x + (s[i + 1] - s[i]) * v
        if trace is not None:
            trace.append(w)
    return x


def inpaint_sample(
    velocity_fn: VelocityFn,
    x_init: torch.Tensor,
    sigmas: torch.Tensor | Sequence[float],
    target: torch.Tensor | np.ndarray,
    weights: torch.Tensor | np.ndarray | Sequence[float],
) -> torch.Tensor:
    """Soft-mask inpainting Euler sampling (method inpaint): the plain Euler step, then, at every intermediate noise
    level σ' > 0, x ← W⊙((1 − σ')·Y + σ'·x_init) + (1 − W)⊙x. The last step (σ' = 0) is the model's own: the
    caller mixes the exact leftover in (core.rtc.mix_leftover), in raw action space. Shapes as guided_sample;
    W = 0 everywhere gives exactly the unguided sample."""
    s, y, w_mask = _sampler_args(x_init, sigmas, target, weights)
    if (w_mask > 1).any():
        raise InputError("weights: expected values in [0, 1] for inpainting")
    x0 = x_init.detach()
    x = x0
    with torch.no_grad():
        for i in range(len(s) - 1):
            x = x + (s[i + 1] - s[i]) * velocity_fn(x, s[i])
            if s[i + 1] > 0.0:
                x = w_mask * ((1.0 - s[i + 1]) * y + s[i + 1] * x0) + (1.0 - w_mask) * x
    return x


@dataclass
class RTCChunkResult(ChunkResult):
    """A guided chunk: ChunkResult plus the per-step guidance weights and the weighted prefix error."""

    guidance_weights: list[float] = field(default_factory=list)
    prefix_err_rms: float = float("nan")  # sqrt(Σ W·(a − Y)² / (A·Σ W)), normalised units; NaN when Σ W = 0


def rtc_predict(
    predictor: ChunkPredictor,
    obs: Observation,
    prev_prefix_norm: torch.Tensor | np.ndarray,
    weights: torch.Tensor | np.ndarray | Sequence[float],
    beta: float,
    seed: int | None = None,
    method: str = "guidance",
) -> RTCChunkResult:
    """ChunkPredictor.predict with RTC: the DiT runs once (the predictor's cached K/V), then every Euler step runs
    the action expert on the cache, plus, with method "guidance", one VJP through it where the guidance weight is
    > 0; method "inpaint" runs inpaint_sample instead (beta unused; the caller mixes the leftover in).

    prev_prefix_norm: [k, A] (k ≤ H) normalised target rows, row i for the new chunk's step i (core.rtc.rtc_target);
    rows k … H−1 are taken as 0 and must have weight 0. weights: [H] or [H, A]. beta = 0 gives exactly
    predictor.predict(obs, seed).
    """
    cfg, m = predictor.cfg, predictor.model
    H, A = cfg.action_chunk, cfg.action_dim
    y = torch.as_tensor(np.asarray(prev_prefix_norm, dtype=np.float32)
                        if not isinstance(prev_prefix_norm, torch.Tensor) else prev_prefix_norm).float()
    if y.dim() != 2 or y.shape[0] > H or y.shape[1] != A:
        raise InputError(f"prev_prefix_norm: shape {list(y.shape)}; expected [k <= {H}, {A}]")
    k = int(y.shape[0])
    w_host = torch.as_tensor(np.asarray(weights, dtype=np.float64) if not isinstance(weights, torch.Tensor)
                             else weights).double()
    if w_host.dim() not in (1, 2) or w_host.shape[0] != H:
        raise InputError(f"weights: shape {list(w_host.shape)}; expected [{H}] or [{H}, {A}]")
    if k < H and (w_host[k:] != 0).any():
        raise InputError(f"weights: non-zero weight on rows {k} … {H - 1}, which prev_prefix_norm ({k} rows) does not "
                         "cover")
    target = torch.zeros(H, A)
    target[:k] = y
    seed = predictor.seed if seed is None else int(seed)

    t0 = time.perf_counter()
    with torch.no_grad():
        clean, fut, x, state, text = predictor._inputs(obs, seed)
        cache = predictor._world_model_cache(clean, fut, text)
    predictor._sync()
    t1 = time.perf_counter()

    def velocity(xs: torch.Tensor, sigma: float) -> torch.Tensor:
        sig = torch.full((xs.shape[0],), sigma, device=xs.device, dtype=torch.float32)
        return m.action_expert(xs.to(state.dtype), sig, state, cache).float()

    ws: list[float] = []
    if method == "inpaint":
        x = inpaint_sample(velocity, x, predictor.sigmas, target.to(x.device), w_host)
    elif method == "guidance":
        x = guided_sample(velocity, x, predictor.sigmas, target.to(x.device), w_host, beta, trace=ws)
    else:
        raise RTCParamError(f"method: {method!r}; expected one of {list(RTC_METHODS)}")
    predictor._sync()
    t2 = time.perf_counter()
    actions = x[0].detach().float().cpu().numpy().astype(np.float32)
    wm = (w_host[:, None] if w_host.dim() == 1 else w_host).expand(H, A).numpy()
    tot = float(wm.sum())
    err = float(np.sqrt((wm * (actions - target.numpy()) ** 2).sum() / tot)) if tot > 0 else float("nan")
    timings = {"world_model": (t1 - t0) * 1e3, "action_steps": (t2 - t1) * 1e3, "total": (t2 - t0) * 1e3}
    return RTCChunkResult(actions=actions, timings_ms=timings, seed=seed, num_steps=predictor.num_steps,
                          guidance_weights=ws, prefix_err_rms=err)


__all__ = ["RTCChunkResult", "VelocityFn", "guidance_weight", "guided_sample", "guided_velocity", "inpaint_sample",
           "rtc_predict"]
