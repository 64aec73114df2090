"""Real-time chunking: soft mask, delay, re-anchoring, parameters, guided sampling (sign convention), rtc_predict."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dextacwam_ros.core import se3
from dextacwam_ros.core.errors import InputError, ParamError
from dextacwam_ros.core.rtc import (
    RTCParamError,
    RTCParams,
    SwitchPolicy,
    delay_steps,
    mix_leftover,
    parse_switch_policy,
    reanchor_action_prefix,
    reanchor_prefix,
    rtc_target,
    soft_mask,
)
from dextacwam_ros.layout import load_layout
from dextacwam_ros.model import ChunkPredictor, Observation, build_model, load_model_config
from dextacwam_ros.model.rtc_sampler import guidance_weight, guided_sample, guided_velocity, inpaint_sample, rtc_predict

# ---------------------------------------------------------------- mask


def test_soft_mask_exp_values_at_the_boundaries():
    H, s, d = 54, 27, 8
    W = soft_mask(H, s, d)
    assert W.shape == (H,) and W.dtype == np.float64
    assert np.all(W[:d] == 1.0)
    c = (H - s - d) / (H - s - d + 1)  # i = d
    assert W[d] == pytest.approx(c * (math.exp(c) - 1) / (math.e - 1), abs=1e-15) and W[d] < 1.0
    c = 1 / (H - s - d + 1)  # i = H - s - 1
    assert W[H - s - 1] == pytest.approx(c * (math.exp(c) - 1) / (math.e - 1), abs=1e-15) and W[H - s - 1] > 0
    assert np.all(W[H - s:] == 0.0)
    band = W[d:H - s]
    assert np.all(np.diff(band) < 0) and np.all((band > 0) & (band < 1))
    assert np.all(np.diff(W) <= 0)  # monotone over the whole chunk


def test_soft_mask_edge_cases_and_schedules():
    W = soft_mask(54, 27, 0)  # no delay: the decay starts at step 0, below 1
    assert 0 < W[0] < 1 and np.all(W[27:] == 0)
    W = soft_mask(54, 27, 27)  # d = s = H - d: frozen prefix only
    assert np.all(W[:27] == 1) and np.all(W[27:] == 0)
    lin = soft_mask(10, 4, 2, schedule="linear")
    np.testing.assert_allclose(lin, [1, 1, 4 / 5, 3 / 5, 2 / 5, 1 / 5, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_array_equal(soft_mask(10, 4, 2, schedule="ones"), [1] * 6 + [0] * 4)
    np.testing.assert_array_equal(soft_mask(10, 4, 2, schedule="zeros"), [1] * 2 + [0] * 8)
    exp = soft_mask(10, 4, 2)
    assert np.all(exp[2:6] < lin[2:6])  # c·(e^c − 1)/(e − 1) < c for 0 < c < 1


@pytest.mark.parametrize(
    ("H", "s", "d", "msg"),
    [
        (54, 5, 6, r"d \(delay steps\) = 6 > s \(execution horizon\) = 5"),
        (54, 50, 5, r"s \(execution horizon\) = 50 > H - d = 54 - 5 = 49"),
        (54, 27, -1, r"d \(delay steps\) = -1; expected >= 0"),
        (54, 0, 0, r"s \(execution horizon\) = 0; expected >= 1"),
        (0, 1, 0, r"H \(chunk length\) = 0; expected >= 1"),
        (54, 27.0, 3, r"s \(execution horizon\): got float 27.0; expected an int"),
    ],
)
def test_soft_mask_constraint_errors_name_the_parameter(H, s, d, msg):
    with pytest.raises(RTCParamError, match=msg):
        soft_mask(H, s, d)


def test_soft_mask_bad_schedule_named():
    with pytest.raises(RTCParamError, match=r"schedule: 'cosine' is not a mask schedule"):
        soft_mask(54, 27, 8, schedule="cosine")
    assert issubclass(RTCParamError, ParamError)


# ---------------------------------------------------------------- delay and parameters


def test_delay_steps_from_measured_latency():
    P = 1 / 30
    assert delay_steps(0.45, P) == (14, 14, False)  # 13.5 periods -> 14
    assert delay_steps(0.1, P).steps == 3  # exactly 3 periods (float 3.0000000000000004) is 3, not 4
    assert delay_steps(0.0, P).steps == 0
    assert delay_steps(1.0, P, max_steps=20) == (20, 30, True)
    d, raw, clipped = RTCParams().delay(0.84, P)  # cold-start latency: 26 steps > max_delay 20
    assert (d, raw, clipped) == (20, 26, True)
    assert RTCParams().delay(0.3, P, s=10).steps == 9 and RTCParams().delay(0.5, P, s=10) == (10, 15, True)
    with pytest.raises(RTCParamError, match=r"latency_s_quantile = nan"):
        delay_steps(float("nan"), P)
    with pytest.raises(RTCParamError, match=r"latency_s_quantile = -0.1"):
        delay_steps(-0.1, P)
    with pytest.raises(RTCParamError, match=r"period_s = 0"):
        delay_steps(0.1, 0)
    with pytest.raises(RTCParamError, match=r"max_steps = -1"):
        delay_steps(0.1, P, max_steps=-1)
    with pytest.raises(RTCParamError, match=r"s \(execution horizon\) = 60 > chunk_len = 54"):
        RTCParams().delay(0.1, P, s=60)


def test_rtc_params_defaults_and_validation():
    p = RTCParams()
    assert (p.beta, p.execution_horizon, p.max_delay, p.schedule, p.chunk_len) == (5.0, 27, 20, "exp", 54)
    assert p.method == "inpaint" and RTCParams(method="guidance").method == "guidance"
    np.testing.assert_array_equal(p.mask(8), soft_mask(54, 27, 8))
    assert RTCParams(beta=0).beta == 0.0
    bad = [
        ({"beta": -1.0}, r"beta = -1.0; expected a finite value >= 0"),
        ({"beta": float("inf")}, r"beta = inf"),
        ({"beta": True}, r"beta: got bool"),
        ({"beta": "5"}, r"beta: got str"),
        ({"execution_horizon": 60}, r"execution_horizon = 60 > chunk_len = 54"),
        ({"execution_horizon": 0}, r"execution_horizon = 0; expected >= 1"),
        ({"max_delay": 28},
         r"max_delay = 28 > min\(execution_horizon, chunk_len - execution_horizon\) = min\(27, 27\)"),
        ({"execution_horizon": 40}, r"max_delay = 20 > .* = min\(40, 14\)"),
        ({"max_delay": -2}, r"max_delay = -2; expected >= 0"),
        ({"schedule": "poly"}, r"schedule: 'poly' is not a mask schedule"),
        ({"method": "vjp"}, r"method: 'vjp' is not an RTC method; expected one of \['inpaint', 'guidance'\]"),
        ({"chunk_len": 2.5}, r"chunk_len: got float"),
    ]
    for kw, msg in bad:
        with pytest.raises(RTCParamError, match=msg):
            RTCParams(**kw)


def test_switch_policy_parsing_names_bad_values():
    assert parse_switch_policy("rtc") is SwitchPolicy.RTC
    assert parse_switch_policy(" Blend ") is SwitchPolicy.BLEND
    assert parse_switch_policy(SwitchPolicy.NAIVE) is SwitchPolicy.NAIVE
    with pytest.raises(RTCParamError, match=r"switch_policy: 'smooth' is not a switch policy; "
                                            r"expected one of \['naive', 'blend', 'rtc'\]"):
        parse_switch_policy("smooth")
    with pytest.raises(RTCParamError, match=r"switch_policy: got NoneType None"):
        parse_switch_policy(None)
    with pytest.raises(RTCParamError, match=r"executor.switch_policy: got int 2"):
        parse_switch_policy(2, name="executor.switch_policy")


# ---------------------------------------------------------------- re-anchoring


def _pose(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    return se3.pose_to_matrix(rng.normal(scale=scale, size=3), rng.normal(size=4))


def _rel9(rng: np.random.Generator, k: int) -> np.ndarray:
    return se3.matrix_to_rel9(np.stack([_pose(rng, 0.1) for _ in range(k)]))


def test_reanchor_round_trip_identity_and_composition():
    rng = np.random.default_rng(0)
    for _ in range(20):
        Tp, Tn = _pose(rng), _pose(rng)
        rel = _rel9(rng, 7)
        out = reanchor_prefix(rel, Tp, Tn)
        assert out.shape == (7, 9)
        np.testing.assert_allclose(reanchor_prefix(out, Tn, Tp), rel, rtol=0, atol=1e-9)
        np.testing.assert_allclose(reanchor_prefix(rel, Tp, Tp), rel, rtol=0, atol=1e-12)
        T_abs = Tp @ se3.rel9_to_matrix(rel)
        np.testing.assert_allclose(Tn @ se3.rel9_to_matrix(out), T_abs, rtol=0, atol=1e-9)
        assert np.abs(out - rel).max() > 1e-3  # different anchors do change the prefix
    assert reanchor_prefix(np.zeros((0, 9)), Tp, Tn).shape == (0, 9)


def test_reanchor_refuses_bad_inputs():
    rng = np.random.default_rng(1)
    Tp = _pose(rng)
    with pytest.raises(InputError, match=r"prev_rel9: shape \(3, 8\)"):
        reanchor_prefix(np.zeros((3, 8)), Tp, Tp)
    bad = Tp.copy()
    bad[0, 0] += 0.1
    with pytest.raises(InputError, match=r"T_new_anchor: not a rigid transform"):
        reanchor_prefix(_rel9(rng, 2), Tp, bad)
    with pytest.raises(InputError, match=r"prev_rel9: 6D rotation: first column has zero norm"):
        reanchor_prefix(np.zeros((2, 9)), Tp, Tp)


def test_reanchor_action_prefix_touches_only_the_rel_pose_blocks():
    lay = load_layout()
    rng = np.random.default_rng(2)
    k, A = 9, lay.action.width
    a = rng.normal(size=(k, A))
    for h in lay.hands:
        a[:, lay.action.slice(f"{h}_rel_pose")] = _rel9(rng, k)
    Tp = np.stack([_pose(rng) for _ in lay.hands])
    Tn = np.stack([_pose(rng) for _ in lay.hands])
    out = reanchor_action_prefix(a, Tp, Tn, lay)
    pose_cols = np.zeros(A, dtype=bool)
    for i, h in enumerate(lay.hands):
        sl = lay.action.slice(f"{h}_rel_pose")
        pose_cols[sl] = True
        np.testing.assert_allclose(out[:, sl], reanchor_prefix(a[:, sl], Tp[i], Tn[i]), rtol=0, atol=0)
        np.testing.assert_allclose(Tn[i] @ se3.rel9_to_matrix(out[:, sl]), Tp[i] @ se3.rel9_to_matrix(a[:, sl]),
                                   rtol=0, atol=1e-9)
    for name in ("force", "arm_joints", "hand_targets", "state"):
        assert np.array_equal(out[:, lay.action.slice(name)], a[:, lay.action.slice(name)]), name
    assert np.abs(out[:, pose_cols] - a[:, pose_cols]).max() > 1e-3
    # each arm uses its own anchor: swapping the right arm's anchors changes only the right block
    Tn2 = Tn.copy()
    Tn2[1] = _pose(rng)
    out2 = reanchor_action_prefix(a, Tp, Tn2, lay)
    assert np.array_equal(out2[:, lay.action.slice("left_rel_pose")], out[:, lay.action.slice("left_rel_pose")])
    assert not np.allclose(out2[:, lay.action.slice("right_rel_pose")], out[:, lay.action.slice("right_rel_pose")])
    with pytest.raises(InputError, match=r"T_prev: shape \(4, 4\); expected \(2, 4, 4\)"):
        reanchor_action_prefix(a, Tp[0], Tn, lay)
    with pytest.raises(InputError, match=rf"prev_actions_raw: shape \(9, 225\); expected \[k, {A}\]"):
        reanchor_action_prefix(a[:, :-1], Tp, Tn, lay)


def test_rtc_target_shifts_reanchors_and_pads():
    lay = load_layout()
    rng = np.random.default_rng(3)
    H, A, s = lay.chunk_len, lay.action.width, 27
    prev = rng.normal(size=(H, A))
    for h in lay.hands:
        prev[:, lay.action.slice(f"{h}_rel_pose")] = _rel9(rng, H)
    T = np.stack([_pose(rng) for _ in lay.hands])
    y = rtc_target(prev, s, T, T, lay, normalize=lambda a: a)
    assert y.shape == (H, A) and y.dtype == np.float32
    np.testing.assert_allclose(y[: H - s], prev[s:], rtol=0, atol=1e-6)
    assert np.all(y[H - s:] == 0) and np.all(soft_mask(H, s, 8)[H - s:] == 0)
    Tn = np.stack([_pose(rng) for _ in lay.hands])
    y2 = rtc_target(prev, s, T, Tn, lay, normalize=lambda a: 2 * a - 1)
    np.testing.assert_allclose(y2[: H - s], 2 * reanchor_action_prefix(prev[s:], T, Tn, lay) - 1, rtol=0, atol=1e-5)
    # per-step stats: row i of the target is normalised as step i of the new chunk, not as the old chunk's row s + i
    y3 = rtc_target(prev, s, T, T, lay, normalize=lambda a: a + np.arange(a.shape[0])[:, None])
    np.testing.assert_allclose(y3[: H - s], prev[s:] + np.arange(H - s)[:, None], rtol=0, atol=1e-5)
    with pytest.raises(RTCParamError, match=r"s \(execution horizon\) = 55 > H = 54"):
        rtc_target(prev, 55, T, T, lay, normalize=lambda a: a)


# ---------------------------------------------------------------- guidance weight and sign convention


def test_guidance_weight_formula_and_ends():
    beta = 10.0
    assert guidance_weight(1.0, beta) == beta  # τ = 0: c = ∞
    assert guidance_weight(0.0, beta) == beta  # τ = 1: inv_r2 = ∞
    assert guidance_weight(0.5, beta) == pytest.approx(2.0)  # c = 1, inv_r2 = 2
    assert guidance_weight(0.25, beta) == pytest.approx(10 / 3)  # τ = .75: c = 1/3, inv_r2 = 10
    assert guidance_weight(0.5, 1.5) == 1.5  # clipped at β
    assert guidance_weight(0.3, 0.0) == 0.0
    for sigma in np.linspace(0.01, 0.99, 25):
        tau = 1 - sigma
        want = min(beta, (1 - tau) / tau * (tau**2 + (1 - tau) ** 2) / (1 - tau) ** 2)
        assert guidance_weight(float(sigma), beta) == pytest.approx(want, rel=1e-12)
    with pytest.raises(RTCParamError, match=r"beta = -1"):
        guidance_weight(0.5, -1)


def test_sign_convention_guided_velocity_moves_towards_target():
    """v(x, σ) = 0 gives x̂0 = x and J = I, so g = (Y − x)⊙W and the σ-convention velocity must be v − w·g:
    the Euler step (σ_next − σ < 0) then moves x by (σ − σ_next)·w·W·(Y − x), towards Y."""
    g = torch.Generator().manual_seed(0)
    H, A = 8, 3
    x = torch.randn(H, A, generator=g, dtype=torch.float64)
    Y = torch.randn(H, A, generator=g, dtype=torch.float64)
    W = torch.tensor(soft_mask(H, 3, 2))

    def zero(xs: torch.Tensor, sigma: float) -> torch.Tensor:
        return torch.zeros_like(xs)

    sigma, sigma_next = 0.6, 0.4
    v, w = guided_velocity(zero, x, sigma, Y, W[:, None], beta=10.0)
    assert w == pytest.approx(guidance_weight(sigma, 10.0))
    torch.testing.assert_close(v, -w * W[:, None] * (Y - x), rtol=0, atol=1e-15)
    x_next = x + (sigma_next - sigma) * v
    before = ((x - Y) * W[:, None]).norm()
    after = ((x_next - Y) * W[:, None]).norm()
    assert after < before
    flipped = x - (sigma_next - sigma) * v  # the τ-convention sign applied in σ would move away
    assert ((flipped - Y) * W[:, None]).norm() > before
    assert torch.equal(x_next[W == 0], x[W == 0])


# ---------------------------------------------------------------- toy flows with a known answer

H_T, A_T, S_T, D_T = 54, 3, 27, 8


def _gaussian_flow(K: torch.Tensor, mu: torch.Tensor):
    """Exact flow-matching velocity for data x0 ~ N(mu, K) (K over the time axis, channels independent)."""
    eye = torch.eye(K.shape[0], dtype=K.dtype)

    def v(x: torch.Tensor, sigma: float) -> torch.Tensor:
        if sigma >= 1.0:
            return x - mu  # x̂0 = E[x0] = mu
        M = (1 - sigma) ** 2 * K + sigma**2 * eye
        x0 = mu + (1 - sigma) * K @ torch.linalg.solve(M, x - (1 - sigma) * mu)
        return (x - x0) / sigma

    return v


def _smooth_prior() -> tuple[torch.Tensor, torch.Tensor]:
    t = torch.arange(H_T, dtype=torch.float64)
    K = torch.exp(-0.5 * (t[:, None] - t[None]) ** 2 / 6.0**2) + 1e-4 * torch.eye(H_T, dtype=torch.float64)
    return K, torch.zeros(H_T, A_T, dtype=torch.float64)


def _euler(v, x: torch.Tensor, sigmas: torch.Tensor) -> torch.Tensor:
    s = sigmas.tolist()
    for i in range(len(s) - 1):
        x = x + (s[i + 1] - s[i]) * v(x, s[i])
    return x


@pytest.fixture(scope="module")
def toy():
    K, mu = _smooth_prior()
    g = torch.Generator().manual_seed(0)
    Y = torch.linalg.cholesky(K) @ torch.randn(H_T, A_T, generator=g, dtype=torch.float64)  # a plausible chunk
    noise = torch.randn(H_T, A_T, generator=g, dtype=torch.float64)
    sigmas = torch.linspace(1, 0, 11, dtype=torch.float64)
    W = soft_mask(H_T, S_T, D_T)
    return _gaussian_flow(K, mu), Y, noise, sigmas, W


def test_guided_sample_matches_target_prefix_and_beta0_is_unguided(toy):
    v, Y, noise, sigmas, W = toy
    free = _euler(v, noise, sigmas)
    trace: list[float] = []
    guided = guided_sample(v, noise, sigmas, Y, W, beta=10.0, trace=trace)
    assert len(trace) == 10 and trace[0] == 10.0 and all(0 < w <= 10 for w in trace)
    assert float((free[:D_T] - Y[:D_T]).abs().max()) > 1.0  # unguided: far from the target
    assert float((guided[:D_T] - Y[:D_T]).abs().max()) < 0.1  # guided: on it (0.027 measured)
    assert torch.equal(guided_sample(v, noise, sigmas, Y, W, beta=0.0), free)  # β = 0: bit-identical
    # the prefix moves, the tail (W = 0) moves much less
    move = (guided - free).abs().mean(dim=1)
    assert float(move[H_T - S_T:].mean()) < 0.25 * float(move[:D_T].mean())
    # the soft band lands between: closer to Y than the free sample
    band = slice(D_T, H_T - S_T)
    assert float((guided[band] - Y[band]).abs().mean()) < float((free[band] - Y[band]).abs().mean())


def test_guided_sample_equals_the_tau_convention_reference(toy):
    """The σ-convention sampler equals RTC written in τ (Kinetix form: Â¹ = A + (1 − τ)·v_τ, v_τ += w·g,
    A += v_τ/n) with v_τ = −v_σ: this is the sign translation, checked end to end."""
    v, Y, noise, sigmas, W = toy
    n, beta = 10, 5.0
    Wt = torch.tensor(W)[:, None]
    A = noise.clone()
    for i in range(n):
        tau = i / n
        Ag = A.clone().requires_grad_(True)
        v_tau = -v(Ag, 1.0 - tau)
        A1 = Ag + (1 - tau) * v_tau
        (g,) = torch.autograd.grad(A1, Ag, grad_outputs=(Y - A1.detach()) * Wt)
        c = (1 - tau) / tau if tau > 0 else math.inf
        inv_r2 = (tau**2 + (1 - tau) ** 2) / (1 - tau) ** 2
        w = min(beta, c * inv_r2)
        A = (A + (v_tau.detach() + w * g) / n).detach()
    ours = guided_sample(v, noise, sigmas, Y, W, beta=beta)
    torch.testing.assert_close(ours, A, rtol=0, atol=1e-10)


def _independent_flow():
    """The exact flow of a Gaussian with independent rows and columns (diagonal prior), a noise draw and a target:
    (v, noise, Y, sigmas, W)."""
    g = torch.Generator().manual_seed(1)
    k = torch.rand(H_T, A_T, generator=g, dtype=torch.float64) + 0.5
    mu = torch.randn(H_T, A_T, generator=g, dtype=torch.float64)

    def v(x: torch.Tensor, sigma: float) -> torch.Tensor:
        x0 = mu + (1 - sigma) * k / ((1 - sigma) ** 2 * k + sigma**2) * (x - (1 - sigma) * mu)
        return (x - x0) / sigma

    noise = torch.randn(H_T, A_T, generator=g, dtype=torch.float64)
    Y = mu + torch.randn(H_T, A_T, generator=g, dtype=torch.float64)
    return v, noise, Y, torch.linspace(1, 0, 11, dtype=torch.float64), soft_mask(H_T, S_T, D_T)


def test_independent_prior_leaves_free_tail_bit_identical():
    """With a diagonal prior J is diagonal, so rows with W = 0 get no guidance at all: tail unchanged exactly."""
    v, noise, Y, sigmas, W = _independent_flow()
    free = _euler(v, noise, sigmas)
    guided = guided_sample(v, noise, sigmas, Y, W, beta=10.0)
    assert torch.equal(guided[H_T - S_T:], free[H_T - S_T:])
    assert float((guided[:D_T] - Y[:D_T]).abs().max()) < 0.1 < float((free[:D_T] - Y[:D_T]).abs().max())


def test_guided_sample_refuses_bad_arguments(toy):
    v, Y, noise, sigmas, W = toy
    with pytest.raises(InputError, match=r"weights: shape \[53\]; expected \[54\] or \[54, 3\]"):
        guided_sample(v, noise, sigmas, Y, W[:-1], beta=1.0)
    with pytest.raises(InputError, match=r"weights: expected finite values >= 0"):
        guided_sample(v, noise, sigmas, Y, -W, beta=1.0)
    with pytest.raises(InputError, match=r"target: shape \[54, 4\]; expected \[54, 3\]"):
        guided_sample(v, noise, sigmas, torch.zeros(54, 4), W, beta=1.0)
    with pytest.raises(RTCParamError, match=r"sigmas: expected strictly decreasing"):
        guided_sample(v, noise, sigmas.flip(0), Y, W, beta=1.0)
    with pytest.raises(RTCParamError, match=r"beta = nan"):
        guided_sample(v, noise, sigmas, Y, W, beta=float("nan"))
    with torch.inference_mode(), pytest.raises(RTCParamError, match=r"inference_mode"):
        guided_sample(v, noise, sigmas, Y, W, beta=1.0)


# ---------------------------------------------------------------- method inpaint


def test_inpaint_sample_holds_the_prefix_and_w0_is_the_plain_sample(toy):
    v, Y, noise, sigmas, W = toy
    free = _euler(v, noise, sigmas)
    assert torch.equal(inpaint_sample(v, noise, sigmas, Y, np.zeros(H_T)), free)  # W = 0: bit-identical
    out = inpaint_sample(v, noise, sigmas, Y, W)
    # the model's own last step, from a sample held on the target's noise path: on the frozen rows it lands near Y
    assert float((free[:D_T] - Y[:D_T]).abs().max()) > 1.0
    assert float((out[:D_T] - Y[:D_T]).abs().max()) < 0.1 * float((free[:D_T] - Y[:D_T]).abs().max())
    # the smooth prior carries the prefix into the free rows next to it: closer to Y than the free sample there
    band = slice(D_T, H_T - S_T)
    assert float((out[band] - Y[band]).abs().mean()) < float((free[band] - Y[band]).abs().mean())
    # the mix with the exact leftover makes the frozen rows Y exactly and leaves the free tail as sampled
    mixed = mix_leftover(out.numpy(), Y[: H_T - S_T].numpy(), W)
    np.testing.assert_array_equal(mixed[:D_T], Y[:D_T].numpy())
    np.testing.assert_array_equal(mixed[H_T - S_T:], out[H_T - S_T:].numpy())


def test_inpaint_with_an_independent_prior_leaves_the_free_tail_bit_identical():
    """Rows that do not interact (diagonal prior): replacing the prefix cannot move the W = 0 rows at all."""
    v, noise, Y, sigmas, W = _independent_flow()
    free, out = _euler(v, noise, sigmas), inpaint_sample(v, noise, sigmas, Y, W)
    assert torch.equal(out[H_T - S_T:], free[H_T - S_T:])
    err, err_free = float((out[:D_T] - Y[:D_T]).abs().max()), float((free[:D_T] - Y[:D_T]).abs().max())
    assert err < 0.25 * err_free and err_free > 1.0, (err, err_free)


def test_inpaint_sample_and_mix_refuse_bad_arguments(toy):
    v, Y, noise, sigmas, W = toy
    with pytest.raises(InputError, match=r"weights: expected values in \[0, 1\] for inpainting"):
        inpaint_sample(v, noise, sigmas, Y, 2 * W)
    with pytest.raises(InputError, match=r"target: contains non-finite values"):
        inpaint_sample(v, noise, sigmas, torch.full_like(Y, float("nan")), W)
    with pytest.raises(RTCParamError, match=r"sigmas: expected strictly decreasing"):
        inpaint_sample(v, noise, sigmas.flip(0), Y, W)
    a, left = np.zeros((H_T, A_T)), np.ones((H_T - S_T, A_T))
    np.testing.assert_allclose(mix_leftover(a, left, W)[:, 0], np.r_[W[: H_T - S_T], np.zeros(S_T)])
    with pytest.raises(InputError, match=r"0 from row 27 on"):
        mix_leftover(a, left, np.ones(H_T))
    with pytest.raises(InputError, match=r"expected \[H, A\] and \[k <= H, A\]"):
        mix_leftover(a, left[:, :2], W)


# ---------------------------------------------------------------- rtc_predict on the micro model


@pytest.fixture(scope="module")
def micro():
    cfg = load_model_config("micro")
    return cfg, build_model(cfg, seed=0)


def _obs(cfg, seed: int = 0) -> Observation:
    g = torch.Generator().manual_seed(seed)
    h, w = cfg.latent_hw
    return Observation(
        visual=torch.randn(cfg.num_visual_views, cfg.latent_channels, cfg.memory_frames, h, w, generator=g),
        tactile=torch.randn(cfg.num_tactile_views, cfg.latent_channels, cfg.t_lat, h, w, generator=g),
        state=torch.rand(cfg.action_dim, generator=g) * 2 - 1,
        task=1,
    )


def _count_world_model_calls(monkeypatch, model) -> list[int]:
    calls = [0]
    inner = model.world_model.forward

    def counting(*args, **kwargs):
        calls[0] += 1
        return inner(*args, **kwargs)

    monkeypatch.setattr(model.world_model, "forward", counting)
    return calls


def test_rtc_predict_beta0_equals_predict_and_runs_the_dit_once(micro, monkeypatch):
    cfg, m = micro
    pred = ChunkPredictor(m)
    obs = _obs(cfg)
    H, A = cfg.action_chunk, cfg.action_dim
    ref = pred.predict(obs)
    calls = _count_world_model_calls(monkeypatch, m)
    y = np.random.default_rng(0).normal(size=(H - 27, A)).astype(np.float32)
    W = soft_mask(H, 27, 8)
    out = rtc_predict(pred, obs, y, W, beta=0.0)
    assert calls[0] == 1
    assert out.actions.shape == (H, A) and out.actions.dtype == np.float32
    assert np.array_equal(out.actions, ref.actions)
    assert out.guidance_weights == [0.0] * pred.num_steps and out.seed == pred.seed
    assert set(out.timings_ms) == {"world_model", "action_steps", "total"}


def test_rtc_predict_guides_the_prefix_with_one_dit_pass(micro, monkeypatch):
    cfg, m = micro
    pred = ChunkPredictor(m)
    obs = _obs(cfg)
    H, A, s, d = cfg.action_chunk, cfg.action_dim, 27, 8
    prev = pred.predict(obs, seed=7).actions  # a chunk the model could have produced
    y = prev[s:]
    free = pred.predict(obs).actions
    calls = _count_world_model_calls(monkeypatch, m)
    W = soft_mask(H, s, d)
    out = rtc_predict(pred, obs, y, W, beta=10.0)
    assert calls[0] == 1  # guidance re-runs the action expert only
    assert out.actions.shape == (H, A) and np.isfinite(out.actions).all()
    assert len(out.guidance_weights) == pred.num_steps and out.guidance_weights[0] == 10.0
    err_guided = np.abs(out.actions[:d] - y[:d]).mean()
    err_free = np.abs(free[:d] - y[:d]).mean()
    assert err_guided < 0.5 * err_free, (err_guided, err_free)
    tail_move = np.abs(out.actions[H - s:] - free[H - s:]).mean()
    assert tail_move < 0.25 * np.abs(out.actions[:d] - free[:d]).mean()
    assert np.isfinite(out.prefix_err_rms)
    with pytest.raises(InputError, match=r"weights: non-zero weight on rows 20"):
        rtc_predict(pred, obs, y[:20], W, beta=1.0)
    with pytest.raises(RTCParamError, match=r"method: 'vjp'; expected one of \['inpaint', 'guidance'\]"):
        rtc_predict(pred, obs, y, W, beta=1.0, method="vjp")
    with pytest.raises(InputError, match=rf"prev_prefix_norm: shape \[27, 5\]; expected \[k <= {H}, {A}\]"):
        rtc_predict(pred, obs, y[:, :5], W, beta=1.0)


def test_rtc_predict_inpaint_holds_the_prefix_without_autograd(micro, monkeypatch):
    cfg, m = micro
    pred = ChunkPredictor(m)
    obs = _obs(cfg)
    H, s, d = cfg.action_chunk, 27, 8
    y = pred.predict(obs, seed=7).actions[s:]
    free = pred.predict(obs).actions
    calls = _count_world_model_calls(monkeypatch, m)
    W = soft_mask(H, s, d)
    with torch.inference_mode():  # no VJP: it runs where the guidance cannot
        out = rtc_predict(pred, obs, y, W, beta=5.0, method="inpaint")
    assert calls[0] == 1 and out.guidance_weights == []
    assert np.isfinite(out.actions).all()
    assert np.abs(out.actions[:d] - y[:d]).mean() < 0.5 * np.abs(free[:d] - y[:d]).mean()
