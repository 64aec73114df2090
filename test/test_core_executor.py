"""ChunkExecutor: latency matching, anchor composition, blending bounds, clamps, refusals, hold."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dextacwam_ros.core import se3
from dextacwam_ros.core.chunk import Chunk, RejectReason, chunk_from_action
from dextacwam_ros.core.errors import ParamError
from dextacwam_ros.core.executor import Accepted, ChunkExecutor, ExecStatus, ExecutorParams, Rejected
from dextacwam_ros.layout import load_layout

LAY = load_layout()
P = LAY.period_ns
L = LAY.chunk_len
NQ = len(LAY.hand_joint_names)
HANDS = LAY.hands
LOOSE = dict(max_trans_m_per_tick=10.0, max_rot_rad_per_tick=10.0, max_hand_rad_per_tick=10.0)


def rand_pose(rng: np.random.Generator, scale: float = 0.5) -> np.ndarray:
    return se3.pose_to_matrix(rng.normal(scale=scale, size=3), rng.normal(size=4))


def small_rel(rng: np.random.Generator, trans: float = 0.05, rot: float = 0.3) -> np.ndarray:
    return se3.make_pose(se3.so3_exp(rng.uniform(-rot, rot, size=3)), rng.uniform(-trans, trans, size=3))


def moving_chunk(t0_ns: int, chunk_id: int, offset_m: float = 0.0, rot_rad: float = 0.0, q0: float = 0.5) -> Chunk:
    """Relative poses moving 2 mm per step along x (plus a constant offset/rotation), hand ramp."""
    rel = np.zeros((L, len(HANDS), 4, 4))
    for k in range(L):
        for h in range(len(HANDS)):
            R = se3.so3_exp(np.array([0.0, 0.0, rot_rad + 0.002 * k]))
            rel[k, h] = se3.make_pose(R, np.array([offset_m + 0.002 * k, 0.0, 0.0]))
    q = np.tile(q0 + 0.001 * np.arange(L)[:, None], (1, NQ))
    return Chunk(t0_ns=t0_ns, rel_T=rel, hand_targets=q, chunk_id=chunk_id, received_ns=t0_ns)


def identity_anchors() -> dict[str, np.ndarray]:
    return {h: np.eye(4) for h in HANDS}


def test_executor_skips_steps_elapsed_during_inference() -> None:
    ex = ChunkExecutor(LAY, ExecutorParams(**LOOSE))
    ch = moving_chunk(0, 1)
    r = ex.offer(ch, identity_anchors(), now_ns=10 * P + 5_000_000)  # landed 338 ms after t0
    assert isinstance(r, Accepted) and r.first_step == 10
    cmd = ex.tick(11 * P)
    assert cmd.status == ExecStatus.PLAYING and cmd.step_index == 11 and cmd.skipped_steps == 11
    assert np.allclose(cmd.T_left, ch.rel_T[11, 0], atol=1e-12)  # step for now, not step 0
    cmd = ex.tick(12 * P)
    assert cmd.step_index == 12 and cmd.skipped_steps == 0
    cmd = ex.tick(15 * P)  # three ticks late: steps 13, 14 skipped, never replayed
    assert cmd.step_index == 15 and cmd.skipped_steps == 2
    assert ex.counters["skipped_steps_latency"] == 11
    assert ex.counters["skipped_steps_late"] == 2
    assert ex.counters["skipped_steps"] == 13


def test_step_is_rounded_to_the_nearest_step_time() -> None:
    ex = ChunkExecutor(LAY, ExecutorParams(**LOOSE))
    t0 = 1_000_000_000
    ex.offer(moving_chunk(t0, 1), identity_anchors(), t0)
    assert ex.tick(t0 + 5 * P + P // 2 - 1).step_index == 5
    assert ex.tick(t0 + 6 * P + (P + 1) // 2).step_index == 7


def test_anchor_composition_roundtrip_and_every_output_valid_se3() -> None:
    rng = np.random.default_rng(4)
    ex = ChunkExecutor(LAY, ExecutorParams(blend_steps=0, **LOOSE))
    worst_err, worst_se3 = 0.0, 0.0
    t = 0
    for cid in range(1, 9):
        anchors = {h: rand_pose(rng) for h in HANDS}
        targets = np.stack([np.stack([anchors[h] @ small_rel(rng) for h in HANDS]) for _ in range(L)])
        rel = np.stack([np.stack([se3.relative(anchors[h], targets[k, i]) for i, h in enumerate(HANDS)]) for k in range(L)])
        # through the wire format: rel9 (xyz + 6D) and back, as the chunk message carries it
        rel = se3.rel9_to_matrix(se3.matrix_to_rel9(rel))
        ch = Chunk(t, rel, np.zeros((L, NQ)), cid, t)
        assert isinstance(ex.offer(ch, anchors, t + 3 * P), Accepted)
        for k in range(3, L):
            cmd = ex.tick(t + k * P)
            assert cmd.chunk_id == cid and cmd.step_index == k
            for i, h in enumerate(HANDS):
                worst_err = max(worst_err, float(np.abs(cmd.T_ee[h] - targets[k, i]).max()))
                worst_se3 = max(worst_se3, se3.se3_error(cmd.T_ee[h]))
        t += L * P
    assert worst_err <= 1e-6
    assert worst_se3 <= 1e-6


def test_random_switches_with_blending_keep_outputs_valid_and_within_clamps() -> None:
    rng = np.random.default_rng(7)
    p = ExecutorParams(blend_steps=5, max_rel_trans_m=1.0)
    ex = ChunkExecutor(LAY, p)
    for h in HANDS:
        ex.set_measured(h, np.eye(4), 0)
    ex.set_measured_hand_q(np.zeros(NQ), 0)
    prev = None
    t0 = 0
    for tick in range(400):
        now = tick * P
        if tick % 17 == 0:  # a new, unrelated chunk every 17 ticks (0.57 s)
            t0 = now - int(rng.integers(0, 10)) * P
            anchors = {h: rand_pose(rng, 0.2) for h in HANDS}
            rel = np.stack([np.stack([small_rel(rng, 0.2, 1.0) for _ in HANDS]) for _ in range(L)])
            q = rng.uniform(-1, 1, size=(L, NQ))
            assert isinstance(ex.offer(Chunk(t0, rel, q, tick + 1, now), anchors, now), Accepted)
        cmd = ex.tick(now)
        assert cmd.has_command
        for h in HANDS:
            assert se3.se3_error(cmd.T_ee[h]) <= 1e-6
        if prev is not None:
            for h in HANDS:
                dT = np.linalg.inv(prev.T_ee[h]) @ cmd.T_ee[h]
                assert np.linalg.norm(cmd.T_ee[h][:3, 3] - prev.T_ee[h][:3, 3]) <= p.max_trans_m_per_tick + 1e-9
                assert float(se3.rotation_angle(dT[:3, :3])) <= p.max_rot_rad_per_tick + 1e-6
            assert np.abs(cmd.hand_q - prev.hand_q).max() <= p.max_hand_rad_per_tick + 1e-12
        prev = cmd
    assert ex.counters["clamped_ticks"] > 0 and ex.counters["blends"] > 10


def test_blend_never_jumps_across_a_chunk_switch_with_a_big_discontinuity() -> None:
    p = ExecutorParams(blend_steps=5)
    ex = ChunkExecutor(LAY, p)
    ex.offer(moving_chunk(0, 1), identity_anchors(), 2 * P)
    cmds = [ex.tick(k * P) for k in range(2, 20)]
    # the next chunk is 0.3 m and 1 rad away from the first, with hand targets 0.8 rad away
    ex.offer(moving_chunk(18 * P, 2, offset_m=0.3, rot_rad=1.0, q0=1.3), identity_anchors(), 20 * P)
    cmds += [ex.tick(k * P) for k in range(20, 60)]
    statuses = [c.status for c in cmds]
    assert ExecStatus.BLENDING in statuses
    for a, b in zip(cmds, cmds[1:], strict=False):
        for h in HANDS:
            assert np.linalg.norm(b.T_ee[h][:3, 3] - a.T_ee[h][:3, 3]) <= p.max_trans_m_per_tick + 1e-9
            ang = float(se3.rotation_angle(a.T_ee[h][:3, :3].T @ b.T_ee[h][:3, :3]))
            assert ang <= p.max_rot_rad_per_tick + 1e-6
        assert np.abs(b.hand_q - a.hand_q).max() <= p.max_hand_rad_per_tick + 1e-12
    assert ex.counters["clamp_pose"] > 0 and ex.counters["clamp_hand"] > 0 and ex.counters["blends"] == 1
    # the clamped command catches up with the new chunk and then plays it exactly
    last = cmds[-1]
    assert last.chunk_id == 2 and not last.clamped
    assert np.allclose(last.T_left, moving_chunk(18 * P, 2, 0.3, 1.0).rel_T[last.step_index, 0], atol=1e-9)


def test_blend_interpolates_from_the_old_chunk_to_the_new_one() -> None:
    p = ExecutorParams(blend_steps=4, **LOOSE)
    ex = ChunkExecutor(LAY, p)
    old, new = moving_chunk(0, 1), moving_chunk(5 * P, 2, offset_m=0.04, q0=0.9)
    ex.offer(old, identity_anchors(), 0)
    for k in range(0, 10):
        ex.tick(k * P)
    ex.offer(new, identity_anchors(), 9 * P + 1)
    alphas, xs = [], []
    for k in range(10, 16):
        c = ex.tick(k * P)
        alphas.append(c.blend_alpha)
        ko, kn = k, k - 5
        x_old, x_new = old.rel_T[ko, 0, 0, 3], new.rel_T[kn, 0, 0, 3]
        assert c.T_left[0, 3] == pytest.approx((1 - c.blend_alpha) * x_old + c.blend_alpha * x_new, abs=1e-12)
        q_old, q_new = old.hand_targets[ko, 0], new.hand_targets[kn, 0]
        assert c.hand_q[0] == pytest.approx((1 - c.blend_alpha) * q_old + c.blend_alpha * q_new)
        xs.append(c.T_left[0, 3])
    assert alphas == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert all(b > a for a, b in zip(xs, xs[1:], strict=False))


def test_blend_decays_the_switch_offset_and_never_waits_for_an_exhausted_old_chunk() -> None:
    """The blend carries the offset between the old motion and the new chunk at the switch and decays it to
    zero: the new chunk's motion is followed from the first blended tick, even when the old chunk has run out
    (here: 3 steps left at the switch, a 20-tick blend)."""
    p = ExecutorParams(blend_steps=20, **LOOSE)
    ex = ChunkExecutor(LAY, p)
    old = moving_chunk(0, 1)
    ex.offer(old, identity_anchors(), 0)
    for k in range(0, L - 3):
        ex.tick(k * P)
    t_new = (L - 10) * P
    new = moving_chunk(t_new, 2, offset_m=0.05, q0=0.8)
    ex.offer(new, identity_anchors(), (L - 3) * P - 1)
    k0 = L - 3
    x0_old, x0_new = old.rel_T[k0, 0, 0, 3], new.rel_T[k0 - (L - 10), 0, 0, 3]
    q0_old, q0_new = old.hand_targets[k0, 0], new.hand_targets[k0 - (L - 10), 0]
    xs = []
    for k in range(k0, k0 + 25):
        c = ex.tick(k * P)
        kn = k - (L - 10)
        f = 1.0 - c.blend_alpha
        assert c.chunk_id == 2
        assert c.T_left[0, 3] == pytest.approx(new.rel_T[kn, 0, 0, 3] + f * (x0_old - x0_new), abs=1e-12)
        assert c.hand_q[0] == pytest.approx(new.hand_targets[kn, 0] + f * (q0_old - q0_new), abs=1e-12)
        xs.append(c.T_left[0, 3])
    assert c.blend_alpha == 1.0 and c.status is ExecStatus.PLAYING
    # the old chunk ended 3 ticks in; the command keeps moving forward all the same
    assert all(b > a for a, b in zip(xs, xs[1:], strict=False))


def _bad_chunks(t0: int) -> dict[str, tuple[Chunk, int]]:
    """reason -> (chunk, offer time)."""
    out: dict[str, tuple[Chunk, int]] = {}
    out[RejectReason.TOO_OLD.value] = (moving_chunk(t0, 11), t0 + int(1.2e9))
    c = moving_chunk(t0, 12)
    out[RejectReason.INCOMPLETE.value] = (Chunk(t0, c.rel_T[:40], c.hand_targets[:40], 12, t0), t0 + P)
    c = moving_chunk(t0, 13)
    c.rel_T[7, 1, 0, 3] = np.nan
    out[RejectReason.NON_FINITE.value] = (c, t0 + P)
    c = moving_chunk(t0, 14)
    c.hand_targets[3, 5] = np.inf
    out[RejectReason.NON_FINITE.value + "_inf"] = (c, t0 + P)
    c = moving_chunk(t0, 15)
    c.rel_T[20, 0, 0, 3] = 0.9
    out[RejectReason.REL_TRANSLATION_OUT_OF_BOUNDS.value] = (c, t0 + P)
    c = moving_chunk(t0, 16)
    c.rel_T[9, 0, :3, :3] *= 1.1  # scaled rotation: not SE(3)
    out[RejectReason.INVALID_SE3.value] = (c, t0 + P)
    c = moving_chunk(t0, 17)
    c.hand_targets[4, 2] = 4.0
    out[RejectReason.HAND_OUT_OF_LIMITS.value] = (c, t0 + P)
    out[RejectReason.FROM_FUTURE.value] = (moving_chunk(t0 + int(0.5e9), 18), t0)
    return out


def test_refused_chunks_give_their_reason_and_change_no_command() -> None:
    p = ExecutorParams(max_chunk_age_s=1.0, max_rel_trans_m=0.5)
    p.max_rel_rot_rad = 1.5
    good_t0 = 0
    for key, (bad, t_offer) in _bad_chunks(good_t0 + 3 * P).items():
        reason = key.removesuffix("_inf")
        ref, ex = ChunkExecutor(LAY, p), ChunkExecutor(LAY, p)
        for e in (ref, ex):
            e.offer(moving_chunk(good_t0, 1), identity_anchors(), good_t0)
        t_first_tick = max(t_offer, 3 * P) + P
        for e in (ref, ex):
            e.tick(t_first_tick - P)
        r = ex.offer(bad, identity_anchors(), t_offer)
        assert isinstance(r, Rejected) and r.reason == reason, (key, r)
        assert ex.counters[f"rejected.{reason}"] == 1 and ex.counters["accepted"] == 1
        for k in range(5):
            a, b = ref.tick(t_first_tick + k * P), ex.tick(t_first_tick + k * P)
            assert a.status == b.status and a.chunk_id == b.chunk_id == 1
            assert np.array_equal(a.T_left, b.T_left) and np.array_equal(a.hand_q, b.hand_q)


def test_refuses_in_past_not_newer_and_bad_anchor() -> None:
    ex = ChunkExecutor(LAY, ExecutorParams(max_chunk_age_s=5.0))
    r = ex.offer(moving_chunk(0, 1), identity_anchors(), L * P)
    assert isinstance(r, Rejected) and r.reason == RejectReason.IN_PAST.value
    assert isinstance(ex.offer(moving_chunk(P, 2), identity_anchors(), 2 * P), Accepted)
    r = ex.offer(moving_chunk(P, 3), identity_anchors(), 2 * P)
    assert isinstance(r, Rejected) and r.reason == RejectReason.NOT_NEWER.value
    bad = identity_anchors()
    bad["right"] = np.full((4, 4), np.nan)
    r = ex.offer(moving_chunk(2 * P, 4), bad, 2 * P)
    assert isinstance(r, Rejected) and r.reason == RejectReason.BAD_ANCHOR.value
    r = ex.offer(moving_chunk(2 * P, 5), {"left": np.eye(4)}, 2 * P)
    assert isinstance(r, Rejected) and r.reason == RejectReason.BAD_ANCHOR.value and "right" in r.detail
    assert ex.counters["rejected"] == 4


def test_holds_last_command_when_exhausted_and_never_extrapolates() -> None:
    ex = ChunkExecutor(LAY, ExecutorParams(**LOOSE, warmup_chunks=0))
    ch = moving_chunk(0, 1)
    ex.offer(ch, identity_anchors(), P)
    last = None
    for k in range(1, L):
        last = ex.tick(k * P)
    assert last.step_index == L - 1 and last.status == ExecStatus.PLAYING
    for k in range(L, L + 30):
        ex.set_measured_hand_q(np.zeros(NQ), k * P)  # the robot is live: these holds are idle ticks
        c = ex.tick(k * P)
        assert c.status == ExecStatus.HOLDING_EXHAUSTED and c.chunk_id is None
        assert np.array_equal(c.T_left, last.T_left) and np.array_equal(c.T_right, last.T_right)
        assert np.array_equal(c.hand_q, last.hand_q)
    assert ex.counters["idle_ticks"] == 30 and ex.counters["exhausted"] == 1
    # a new chunk resumes commands, blended from the held pose
    ex.offer(moving_chunk((L + 29) * P, 2), identity_anchors(), (L + 30) * P)
    c = ex.tick((L + 30) * P)
    assert c.status == ExecStatus.BLENDING and c.chunk_id == 2


def test_a_hold_after_the_robot_state_stopped_is_not_an_idle_tick() -> None:
    """Idle ticks count latency misses while the robot is live; once its state stream has been
    silent for state_timeout_s (robot stopped, bag ended) the hold is counted apart."""
    ex = ChunkExecutor(LAY, ExecutorParams(**LOOSE, state_timeout_s=0.5, warmup_chunks=0))
    for h in HANDS:
        ex.set_measured(h, np.eye(4), 0)
    ex.set_measured_hand_q(np.zeros(NQ), 0)
    ex.offer(moving_chunk(0, 1), identity_anchors(), P)
    last_state = 0
    for k in range(1, L + 30):
        if k < L + 10:  # state arrives for the first 10 ticks after the chunk ran out, then stops
            last_state = k * P
            ex.set_measured_hand_q(np.zeros(NQ), last_state)
        ex.tick(k * P)
    stale_after = last_state + int(0.5e9)
    n_stopped = sum(1 for k in range(L, L + 30) if k * P - last_state > 0.5e9)
    assert n_stopped > 0 and stale_after < (L + 30) * P
    assert ex.counters["held_inputs_stopped"] == n_stopped
    assert ex.counters["idle_ticks"] == 30 - n_stopped
    with pytest.raises(ParamError):
        ExecutorParams(state_timeout_s=0.0).check()


def test_holds_before_the_warmup_chunks_are_counted_as_warmup() -> None:
    ex = ChunkExecutor(LAY, ExecutorParams(**LOOSE, warmup_chunks=2))
    t0 = 0
    for chunk_id in (1, 2):
        ex.offer(moving_chunk(t0, chunk_id), identity_anchors(), t0 + P)
        for k in range(1, L + 5):  # play it out, then 5 holds while the robot is live
            ex.set_measured_hand_q(np.zeros(NQ), t0 + k * P)
            ex.tick(t0 + k * P)
        t0 += (L + 5) * P
    # after chunk 1 only one chunk was accepted: warm-up; after chunk 2 the warm-up is over
    assert ex.counters["idle_ticks_warmup"] == 5 and ex.counters["idle_ticks"] == 5
    with pytest.raises(ParamError):
        ExecutorParams.from_dict({"warmup_chunks": 1.5})


def test_holds_measured_pose_before_the_first_chunk() -> None:
    ex = ChunkExecutor(LAY)
    assert ex.tick(0).status == ExecStatus.NOT_READY and not ex.tick(P).has_command
    T = se3.make_pose(np.eye(3), np.array([0.3, 0.1, 0.2]))
    for h in HANDS:
        ex.set_measured(h, T, 2 * P)
    ex.set_measured_hand_q(np.full(NQ, 0.2), 2 * P)
    c = ex.tick(2 * P)
    assert c.status == ExecStatus.HOLDING_NO_CHUNK and np.array_equal(c.T_left, T)
    assert ex.counters["idle_ticks"] == 0 and ex.counters["ticks_before_first_chunk"] == 3
    # the first chunk is blended in from the measured pose, within the clamps
    ex.offer(moving_chunk(2 * P, 1), identity_anchors(), 3 * P)
    c = ex.tick(3 * P)
    assert c.status == ExecStatus.BLENDING
    assert np.linalg.norm(c.T_left[:3, 3] - T[:3, 3]) <= ex.params.max_trans_m_per_tick + 1e-9


def test_clock_jumping_back_resets_and_accepts_new_chunks() -> None:
    ex = ChunkExecutor(LAY, ExecutorParams(**LOOSE))
    t_big = 100 * 10**9
    ex.offer(moving_chunk(t_big, 1), identity_anchors(), t_big + P)
    held = ex.tick(t_big + P)
    r = ex.offer(moving_chunk(P, 2), identity_anchors(), 2 * P)  # the bag restarted
    assert isinstance(r, Accepted) and ex.counters["time_resets"] == 1
    c = ex.tick(2 * P)
    assert c.chunk_id == 2 and c.status == ExecStatus.BLENDING
    assert held.chunk_id == 1


def test_executor_params_from_dict_validates() -> None:
    p = ExecutorParams.from_dict({"blend_steps": 3, "max_chunk_age_s": 0.5, "hand_q_min": [-1.0] * NQ})
    assert p.blend_steps == 3 and p.limits(LAY).max_age_ns == 500_000_000
    with pytest.raises(ParamError, match="unknown parameter"):
        ExecutorParams.from_dict({"blend_step": 3})
    with pytest.raises(ParamError, match="blend_steps"):
        ExecutorParams.from_dict({"blend_steps": 2.5})
    with pytest.raises(ParamError, match="max_trans_m_per_tick"):
        ExecutorParams.from_dict({"max_trans_m_per_tick": -1})
    with pytest.raises(ParamError, match="hand_q_min"):
        ChunkExecutor(LAY, ExecutorParams.from_dict({"hand_q_min": [0.0, 1.0]}))


def test_chunk_from_action_decodes_rel9_in_layout_order() -> None:
    rng = np.random.default_rng(2)
    a = rng.uniform(-0.2, 0.2, size=(L, LAY.action.width))
    rel = {h: np.stack([small_rel(rng) for _ in range(L)]) for h in HANDS}
    for h in HANDS:
        a[:, LAY.action.slice(f"{h}_rel_pose")] = se3.matrix_to_rel9(rel[h])
    ch = chunk_from_action(a, LAY, 5, 9, 6)
    assert ch.rel_T.shape == (L, 2, 4, 4) and ch.forces.shape == (L, LAY.n_fingers_total, 6)
    for i, h in enumerate(HANDS):
        assert np.abs(ch.rel_T[:, i] - rel[h]).max() < 1e-9
    assert np.array_equal(ch.hand_targets, a[:, LAY.action.slice("hand_targets")])
    a[3, 100] = math.nan
    with pytest.raises(Exception, match="NON_FINITE"):
        chunk_from_action(a, LAY, 5, 9, 6)


def test_snapshot_has_every_counter_and_queue_is_bounded() -> None:
    ex = ChunkExecutor(LAY, ExecutorParams(max_chunk_age_s=5.0))
    for i in range(10):
        assert isinstance(ex.offer(moving_chunk(i * P, i + 1), identity_anchors(), 10 * P), Accepted)
    snap = ex.snapshot()
    assert all(f"executor.rejected.{r.value}" in snap for r in RejectReason)
    assert snap["executor.accepted"] == 10.0 and snap["executor.dropped_unplayed"] == 6.0
    assert ex.tick(10 * P).chunk_id == 10 and ex.steps_left(10 * P) == L - 1


def test_no_rollback_at_chunk_switches_when_chunks_agree() -> None:
    """Chunks cut from one straight-line motion (anchors measured at each t0): the command never moves back."""
    v_m_s = 0.15
    ex = ChunkExecutor(LAY, ExecutorParams())

    def x_at(t_ns: int) -> float:
        return v_m_s * t_ns / 1e9

    def chunk_at(t0: int, cid: int) -> tuple[Chunk, dict[str, np.ndarray]]:
        anchors = {h: se3.make_pose(np.eye(3), np.array([x_at(t0), 0.0, 0.0])) for h in HANDS}
        rel = np.zeros((L, len(HANDS), 4, 4))
        rel[:] = np.eye(4)
        rel[:, :, 0, 3] = (v_m_s * np.arange(L) * P / 1e9)[:, None]
        return Chunk(t0, rel, np.zeros((L, NQ)), cid, t0), anchors

    xs, errs = [], []
    cid = 0
    for tick in range(300):
        now = tick * P
        if tick % 15 == 0:  # a chunk every 0.5 s, observed off the tick grid, landing ~0.3 s later
            cid += 1
            t0 = now - 9 * P - P // 3
            if t0 >= 0:
                ch, anchors = chunk_at(t0, cid)
                assert isinstance(ex.offer(ch, anchors, now), Accepted)
        cmd = ex.tick(now)
        if cmd.status in (ExecStatus.PLAYING, ExecStatus.BLENDING):
            xs.append(cmd.T_left[0, 3])
            errs.append(abs(cmd.T_left[0, 3] - x_at(now)))
    assert len(xs) > 250 and ex.counters["blends"] >= 18
    assert ex.counters["switches_in_blend"] >= 17  # a chunk every 15 ticks, a 20-tick blend: they overlap
    assert all(b >= a for a, b in zip(xs, xs[1:], strict=False))
    assert max(errs) <= v_m_s * P / 1e9 / 2 + 1e-9  # within half a step of "now"


@pytest.mark.parametrize("policy", ["naive", "blend"])
def test_a_switch_reports_how_far_the_chunks_disagree_and_the_command_jump(policy: str) -> None:
    from dextacwam_ros.core.executor import switch_values

    ex = ChunkExecutor(LAY, ExecutorParams(blend_steps=4, **LOOSE), switch_policy=policy)
    old, new = moving_chunk(0, 1), moving_chunk(5 * P, 2, offset_m=0.04, rot_rad=0.2, q0=0.9)
    ex.offer(old, identity_anchors(), 0)
    first = ex.tick(0)
    # the first chunk: nothing was commanded before it, so there is neither a gap nor a jump to measure
    assert first.switch is not None and first.switch.source == "frozen"
    assert first.switch.gap is None and first.switch.jump is None and switch_values(first.switch) == {}
    assert all(ex.tick(k * P).switch is None for k in range(1, 10))
    ex.offer(new, identity_anchors(), 9 * P + 1)
    c = ex.tick(10 * P)
    r = c.switch
    assert r is not None and r.source == "playing"
    # gap: the old chunk's step 10 against the new chunk's step 5 (x 0.02 vs 0.05, yaw 0.02 vs 0.21, q 0.51 vs 0.905)
    assert (r.gap.pos_m, r.gap.rot_rad, r.gap.hand_rad) == pytest.approx((0.03, 0.19, 0.395), abs=1e-9)
    # jump: this tick's command against the last one (the old chunk's step 9: x 0.018, yaw 0.018, q 0.509)
    if policy == "naive":
        assert (r.jump.pos_m, r.jump.rot_rad, r.jump.hand_rad) == pytest.approx((0.032, 0.192, 0.396), abs=1e-9)
    else:  # a quarter of the way into the blend
        assert r.jump.pos_m == pytest.approx(0.75 * 0.02 + 0.25 * 0.05 - 0.018, abs=1e-9)
        assert r.jump.pos_m < 0.35 * 0.032
    assert r.jump.pos_m == pytest.approx(float(np.linalg.norm(c.T_left[:3, 3] - np.array([0.018, 0.0, 0.0]))), abs=1e-9)
    assert set(switch_values(r)) == {f"switch.{a}_{b}" for a in ("gap", "jump") for b in ("pos_m", "rot_rad", "hand_rad")}
    assert ex.tick(11 * P).switch is None
