"""The active move choice computes only what decides the move (handcli.run.active).

Its speed-ups (particles propagated only until a move's safety is decided, the
lookahead's particle checks made lazily, best-scored move first, the candidates'
posterior variances stacked, Gamma's continuation skipping rows that already failed)
must leave every choice and every generator draw as they were. Oracles, written
plainly here: the predicted posterior variance per candidate from ``np.cov`` of the
joint (joints, whitened POM pose) sample, one candidate at a time; the choice of the
straightforward implementation (every candidate's every particle propagated, scored
and checked, one loop per candidate) on states of a seeded online run; Gamma's
continuation solving every hard row through every part.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

import handcli.run.active as active
import handcli.run.online as online_mod
from handcli.description import load_hand
from handcli.estimation import resampling
from handcli.estimation.filter import FilterSettings, ParticleFilter
from handcli.estimation.likelihood import Observation, effective_sigmas
from handcli.estimation.refine import History, max_variance_after, refine
from handcli.model import motion
from handcli.model.gamma_options import DEFAULT_OPTIONS
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.motion import gamma
from handcli.model.se3 import rotvec_from_matrix
from handcli.run.active import (
    candidate_moves,
    choose_move,
    expected_max_variance,
    failure_fraction,
)
from handcli.run.config import load_config
from handcli.run.policy import TwiddleSettings, random_twiddle
from handcli.run.recorder import NullRecorder
from handcli.run.worlds import make_world
from handcli.sim.world import Mismatch, SimWorld

pytestmark = pytest.mark.long

# ------------------------------------------------------------------ plain reference


def _ref_predict(pf, moves, n_sub):
    """The subsample, its predicted POM poses (K, n, 4, 4) and failures (K, n): one
    Gamma call per candidate, one grasp-frame inverse per row."""
    idx = resampling.systematic(pf.weights, pf.rng, min(n_sub, len(pf.weights)))
    sub = pf.particles[idx]
    anchor = pf.anchor.pose if pf.anchor is not None else np.eye(4)
    G0 = grasp_frames_of(pf.hand, sub)
    poses, fails = [], []
    for du in moves:
        new, failed = gamma(pf.hand, sub, du)
        G1 = grasp_frames_of(pf.hand, new)
        poses.append([G1[i] @ np.linalg.inv(G0[i]) @ anchor for i in range(len(sub))])
        fails.append(failed)
    return sub, np.array(poses), np.array(fails)


def _ref_variance(pf, moves, frames, n_sub=256):
    """Per candidate: the largest joint variance of the linear-Gaussian update of the
    ensemble, from the sample covariance of [c, y] (np.cov), and the failure fraction."""
    s = pf.settings
    sp, sr = effective_sigmas(s.sigma_p, s.sigma_r, frames, frames)
    sub, poses, fails = _ref_predict(pf, moves, n_sub)
    n, d = len(sub), sub.shape[1]
    out = np.full(len(moves), np.inf)
    for k in range(len(moves)):
        ok = ~fails[k]
        if ok.sum() < max(8, n // 4):
            continue
        P = poses[k][ok]
        ref = P[0]
        y = np.array([np.concatenate([(p[:3, 3] - ref[:3, 3]) / sp,
                                      rotvec_from_matrix(ref[:3, :3].T @ p[:3, :3]) / sr])
                      for p in P])
        C = np.cov(np.concatenate([sub[ok], y], axis=1).T)      # ddof 1
        Ccc, Ccy, Cyy = C[:d, :d], C[:d, d:], C[d:, d:] + np.eye(6)
        post = Ccc - Ccy @ np.linalg.inv(Cyy) @ Ccy.T
        out[k] = np.max(np.diag(post))
    return out, fails.mean(axis=1)


def _ref_choose(pf, rng, u0, u_now, amplitude, window, u_range, frames,
                late_amplitude=0.0, fit=None, policy=TwiddleSettings()):
    """choose_move as a straightforward implementation: every score, every check."""
    n_sub = policy.scoring_particles
    moves = candidate_moves(rng, u0, u_now, amplitude, window, u_range, policy.candidates)
    score, fail = _ref_variance(pf, moves, frames, n_sub)
    score = np.where(fail > 0.5, np.inf, score)
    if not np.any(np.isfinite(score)):
        return random_twiddle(rng, u0, u_now, amplitude, window, u_range)
    best = int(np.argmin(score))
    if late_amplitude <= amplitude and fit is None:
        return moves[best]
    worst_var = float(np.max(pf.std())) ** 2
    if worst_var < policy.late_std ** 2 and score[best] > policy.late_need * worst_var:
        if fit is not None and fit.info is not None:
            sets = [(moves, 0.5)]
            if late_amplitude > amplitude:
                sets.append((candidate_moves(rng, u0, u_now, late_amplitude,
                                             max(window, 2.0 * late_amplitude), u_range,
                                             len(moves)), 0.0))
            s = pf.settings
            pick, pick_score = None, np.inf
            for cand, max_fail in sets:
                sc = max_variance_after(pf.hand, fit, cand, s.sigma_p, s.sigma_r, frames)
                ff = _ref_predict(pf, cand, n_sub)[2].mean(axis=1)
                sc = np.where(ff > max_fail, np.inf, sc)
                k = int(np.argmin(sc))
                if sc[k] < pick_score:
                    pick, pick_score = cand[k], float(sc[k])
            if pick is None:
                return random_twiddle(rng, u0, u_now, amplitude, window, u_range)
            return pick
        if late_amplitude > amplitude:
            big = candidate_moves(rng, u0, u_now, late_amplitude,
                                  max(window, 2.0 * late_amplitude), u_range,
                                  policy.candidates)
            s_big, f_big = _ref_variance(pf, big, frames, n_sub)
            s_big = np.where(f_big > 0.0, np.inf, s_big)
            if np.any(np.isfinite(s_big)):
                return big[int(np.argmin(s_big))]
    return moves[best]


# ------------------------------------------------------------------------- tests


def test_scores_equal_the_per_candidate_covariance_of_the_ensemble(model_o):
    """expected_max_variance against np.cov of the joint sample, one candidate at a
    time, to 1e-12 relative; the failure fractions exactly; on a seeded filter with
    moves large enough that some candidates fail for part of the particles."""
    world = SimWorld(model_o, "C", seed=4, mismatch=Mismatch.none())
    rng = np.random.default_rng(4)
    pf = ParticleFilter(model_o, FilterSettings(n_particles=2000), rng, motor_u=world.u0)
    moves = candidate_moves(np.random.default_rng(5), world.u0, world.u0, 0.3, 0.6, None,
                            16)
    ref_pf = copy.deepcopy(pf)
    var, fail = expected_max_variance(pf, moves, frames=9)
    ref_var, ref_fail = _ref_variance(ref_pf, moves, frames=9)
    assert np.array_equal(fail, ref_fail)
    assert 0 < np.sum(fail > 0) and np.sum(np.isfinite(ref_var)) >= 4   # both kinds
    assert np.array_equal(np.isfinite(var), np.isfinite(ref_var))
    ok = np.isfinite(ref_var)
    np.testing.assert_allclose(var[ok], ref_var[ok], rtol=1e-12, atol=0)
    # the same draw from the filter's generator
    assert pf.rng.bit_generator.state == ref_pf.rng.bit_generator.state
    assert np.array_equal(failure_fraction(pf, moves),
                          _ref_predict(ref_pf, moves, 256)[2].mean(axis=1))


@pytest.fixture(scope="module")
def run_states():
    """Every choose_move call of a seeded online run (Model O, 2,000 particles; seed 1
    converges in 16 twiddles, 11 of them with the lookahead): (args, kwargs) copied
    before the call."""
    cfg = load_config(None, {})
    hand = load_hand("model_o")
    settings = dataclasses.replace(cfg.filter_for(hand), n_particles=2000)
    world = make_world(hand, cfg.world, 1)
    calls = []
    chooser = online_mod.choose_move

    def keep(*a, **k):
        calls.append(copy.deepcopy((a, k)))
        return chooser(*a, **k)

    online_mod.choose_move = keep
    try:
        online_mod.estimate_online(world, settings, np.random.default_rng(1), NullRecorder(),
                                   twiddle=cfg.twiddle, estimation=cfg.estimation)
    finally:
        online_mod.choose_move = chooser
    return calls


def _same_choice(a, k, chooser_kwargs=None):
    """The move and both generators' states after choose_move and the reference."""
    mine, ref = copy.deepcopy((a, k)), copy.deepcopy((a, k))
    extra = chooser_kwargs or {}
    du = choose_move(*mine[0], **{**mine[1], **extra})
    k_ref = {key: v for key, v in {**ref[1], **extra}.items() if key != "seen"}
    du_ref = _ref_choose(*ref[0][1:], **k_ref)
    assert np.array_equal(du, du_ref)
    assert mine[0][1].rng.bit_generator.state == ref[0][1].rng.bit_generator.state
    assert mine[0][2].bit_generator.state == ref[0][2].bit_generator.state


def test_the_choices_of_a_run_are_the_straightforward_ones(run_states):
    """Every move of a seeded run, the lookahead's included, is the one the plain
    implementation chooses from the same state, with the same generator draws."""
    looked = 0
    for a, k in run_states:
        pf, fit = a[1], k.get("fit")
        late = np.max(pf.std()) < k["policy"].late_std
        looked += bool(late and fit is not None and fit.info is not None)
        _same_choice(a, k)
    assert looked >= 2


def test_the_lookahead_passes_over_best_scored_moves_the_particles_reject(run_states,
                                                                         monkeypatch):
    """The run's lookahead states with the particles moved off the fit (+0.08 rad, and
    0.01 rad of spread): the refinement's best-scored moves now break the grasp for
    more than half of the particles, and the choice is still the plain one."""
    verdicts = []
    holds = active._Screen.holds

    def counted(self, k):
        verdicts.append(holds(self, k))
        return verdicts[-1]

    monkeypatch.setattr(active._Screen, "holds", counted)
    looks = [(a, k) for a, k in run_states
             if np.max(a[1].std()) < k["policy"].late_std and k.get("fit") is not None]
    for i, (a, k) in enumerate(looks):
        a = copy.deepcopy(a)
        pf = a[1]
        pf.particles = pf.particles + 0.08 + np.random.default_rng(i).normal(
            0.0, 0.01, pf.particles.shape)
        assert np.max(pf.std()) < k["policy"].late_std
        _same_choice(a, k)
    assert verdicts.count(False) >= 3 and verdicts.count(True) >= 1


def test_the_larger_moves_without_a_fit_are_the_straightforward_ones(run_states):
    """The larger-move rule without a refinement (every particle must hold) on the
    run's states where the particles agree, forced by late_need 0."""
    agree = [(a, k) for a, k in run_states if np.max(a[1].std()) < k["policy"].late_std]
    assert agree
    for a, k in agree[:2]:
        policy = dataclasses.replace(k["policy"], late_need=0.0)
        _same_choice(a, k, {"fit": None, "policy": policy})


def test_a_view_sees_every_score_and_the_same_move(run_states):
    """With a live view's list, every candidate is scored (inf where unsafe) and the
    move is the one chosen without it."""
    for a, k in run_states[-2:]:
        seen = []
        du_seen = choose_move(*copy.deepcopy(a), **{**copy.deepcopy(k), "seen": seen})
        du = choose_move(*copy.deepcopy(a), **copy.deepcopy(k))
        assert np.array_equal(du, du_seen)
        assert seen and all(len(m) == len(s) for m, s in seen)


def test_variance_after_a_move_is_the_same_whichever_moves_it_is_scored_with(model_o):
    """max_variance_after per move does not depend on the other moves of the call (the
    lookahead scores subsets), with the hand's parameters fitted too; moves that
    Gamma cannot follow from the fit score inf."""
    rng = np.random.default_rng(5)
    world = SimWorld(model_o, "C", seed=5, mismatch=Mismatch.none())
    c0 = world.truth()
    du = candidate_moves(rng, world.u0, world.u0, 0.1, 0.2, None, 4)
    cs = [c0]
    for d in du:
        c, failed = gamma(model_o, cs[-1][None], d)
        assert not failed[0]
        cs.append(c[0])
    psi = np.eye(4)
    psi[:3, 3] = [0.003, -0.002, 0.02]
    z = grasp_frames_of(model_o, np.array(cs)) @ psi
    hist = History(Observation(z[0]), list(du), [Observation(p) for p in z[1:]])
    fit = refine(model_o, hist, cs[-1], 5e-4, 0.01, with_model=True)
    assert fit.ok and len(fit.theta) > 0
    moves = np.concatenate([candidate_moves(rng, world.u0, world.u0, 0.3, 0.6, None, 6),
                            [[40.0, 40.0, 40.0]]])
    whole = max_variance_after(model_o, fit, moves, 5e-4, 0.01, 9)
    assert np.isinf(whole[-1]) and np.isfinite(whole).sum() >= 2
    for i in range(len(moves)):
        assert np.array_equal(max_variance_after(model_o, fit, moves[i:i + 1], 5e-4, 0.01,
                                                 9), whole[i:i + 1])


def test_the_continuation_skipping_failed_rows_is_the_plain_continuation(model_o):
    """Gamma on three fingers with moves of the active choice's larger size (most rows
    take the continuation, many fail part-way) equals, to the bit, the continuation that
    solves every hard row through every part."""
    rng = np.random.default_rng(4)
    world = SimWorld(model_o, "C", seed=4, mismatch=Mismatch.none())
    c_prev = world.truth() + rng.normal(0.0, 0.02, (400, 6))
    du = candidate_moves(rng, world.u0, world.u0, 0.6, 1.2, None, 400)   # the larger size
    c_new, failed = gamma(model_o, c_prev, du)
    o = DEFAULT_OPTIONS
    ref, ref_failed, curv, _, _ = motion._gamma_once(model_o, c_prev, du, o, True)
    hard = (ref_failed | (curv > o.continuation_curvature)) & np.isfinite(curv)
    idx = np.flatnonzero(hard)
    c, part = c_prev[idx], du[idx] / o.substeps
    bad = np.zeros(len(idx), dtype=bool)
    first = np.full(len(idx), o.substeps)        # the part a row first failed
    for k in range(o.substeps):
        opts = o if k == o.substeps - 1 else dataclasses.replace(o, check_minimum=False)
        c, f, _, _, _ = motion._gamma_once(model_o, c, part, opts, True)
        first[f & ~bad] = k
        bad |= f
    ref[idx] = np.where(bad[:, None], c_prev[idx], c)
    ref_failed[idx] = bad
    assert hard.sum() > 100 and np.sum(first < o.substeps - 1) > 50   # skipped later
    assert np.array_equal(c_new, ref) and np.array_equal(failed, ref_failed)


def test_candidate_moves_are_the_moves_drawn_one_at_a_time():
    """candidate_moves draws its n moves at once: the same numbers as n random twiddles
    in a row, each pushed to full amplitude and kept in bounds (some clipped by the
    safe range here), and the generator left in the same state."""
    u0 = np.array([1.0, 1.2, 0.9])
    u_now = u0 + np.array([0.25, -0.1, 0.0])
    u_range = np.stack([u0 - 0.5, u0 + 0.3], axis=1)
    lo, hi = np.maximum(u0 - 0.6, u_range[:, 0]), np.minimum(u0 + 0.6, u_range[:, 1])
    rng, ref_rng = np.random.default_rng(3), np.random.default_rng(3)
    moves = candidate_moves(rng, u0, u_now, 0.3, 0.6, u_range, 16)
    ref = []
    for _ in range(16):
        du = random_twiddle(ref_rng, u0, u_now, 0.3, 0.6, u_range)
        if np.max(np.abs(du)) > 1e-9:
            du = du * (0.3 / np.max(np.abs(du)))
        ref.append(np.clip(u_now + du, lo, hi) - u_now)
    assert np.array_equal(moves, np.array(ref))
    assert rng.bit_generator.state == ref_rng.bit_generator.state
    assert np.any(np.isclose(u_now + moves, hi)) and moves.shape == (16, 3)
