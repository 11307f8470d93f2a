"""Least-squares refinement over the whole history (handcli.estimation.refine).

Synthetic runs from the exact model: truth c_0 from sample_grasps, moves by Gamma,
perceived POM z_t = G(c_t) psi (psi: the POM fixed in the grasp frame, eq. 6).
Oracles: the noise-free truth (refinement must land on it), and the Cramer-Rao bound
of handcli.estimation.crlb for the same moves (an ML / MAP estimator's spread over
seeded noise realisations must sit near it, and its Laplace covariance at the truth
must equal it).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.estimation.crlb import crlb, feasible_twiddles
from handcli.estimation.likelihood import Observation
from handcli.estimation.refine import FIT_GATE, History, refine, replay_backward
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.grasps import sample_grasps
from handcli.model.motion import gamma
from handcli.model.se3 import make_pose, matrix_from_rotvec

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _refine_runs import SP, SR, history_of, noisy, refit_variances, run_truth


@pytest.fixture(scope="module")
def run8(model_o):
    return run_truth(model_o, seed=0, T=8)


def test_replay_backward_undoes_the_moves(model_o, run8):
    cs, du, _, _ = run8
    c0, ok = replay_backward(model_o, cs[-1], list(du))
    assert ok
    np.testing.assert_allclose(c0, cs[0], atol=1e-8)
    _, ok = replay_backward(model_o, cs[-1], [np.full(3, 5.0)])   # absurd move
    assert not ok


@pytest.mark.parametrize("hand_name,perturb", [("model_o", 0.02), ("model_o", 0.05),
                                               ("t42", 0.02)])
def test_noise_free_refine_recovers_the_truth(hand_name, perturb):
    hand = load_hand(hand_name)
    cs, du, _, z = run_truth(hand, seed=3, T=8)
    rng = np.random.default_rng(1)
    guess = cs[-1] + rng.normal(0.0, perturb, hand.d_c)
    r = refine(hand, history_of(z, du), guess, SP, SR)
    assert r.ok
    assert np.max(np.abs(r.c - cs[-1])) < 1e-5, r.c - cs[-1]
    assert np.max(np.abs(r.c0 - cs[0])) < 1e-5
    assert r.cost < 1e-8
    assert np.max(np.abs(guess - cs[-1])) > 100 * np.max(np.abs(r.c - cs[-1]))


def test_cost_per_residual_tells_a_fit_from_a_slipped_pom(model_o):
    """Under the declared noise the residuals' mean square is about 1 (fits); when the
    POM slips 2 cm and turns 0.3 rad in the grasp frame halfway (eq. 6 broken), no c_0
    and psi explain the history, and the cost per residual exceeds the gate by far
    (a 5 mm slip alone is absorbed: 4.5 per residual)."""
    cs, du, psi, z = run_truth(model_o, seed=5, T=10)
    zn = noisy(z, np.random.default_rng(6))
    r = refine(model_o, history_of(zn, du), cs[-1], SP, SR)
    assert r.ok and r.fits
    assert r.n_residuals == 6 * 11
    assert 0.3 < r.cost_per_residual < 2.0, r.cost_per_residual
    slip = make_pose(matrix_from_rotvec(np.array([0.0, 0.3, 0.0])),
                     np.array([0.02, 0.0, 0.0]))
    zs = zn.copy()
    zs[6:] = grasp_frames_of(model_o, cs[6:]) @ (psi @ slip)
    zs[6:] = noisy(zs[6:], np.random.default_rng(7))
    bad = refine(model_o, history_of(zs, du), cs[-1], SP, SR)
    assert bad.ok and not bad.fits
    assert bad.cost_per_residual > 4 * FIT_GATE, bad.cost_per_residual


def test_noise_free_refine_with_predict_only_steps(model_o, run8):
    cs, du, _, z = run8
    guess = cs[-1] + np.random.default_rng(2).normal(0.0, 0.02, 6)
    r = refine(model_o, history_of(z, du, skip=(2, 5)), guess, SP, SR)
    assert r.ok and np.max(np.abs(r.c - cs[-1])) < 1e-5


def test_refine_with_a_failing_replay_reports_not_ok(model_o, run8):
    cs, du, _, z = run8
    hist = history_of(z, du)
    hist.du[0] = np.full(3, 5.0)   # cannot be undone from the guess
    r = refine(model_o, hist, cs[-1], SP, SR)
    assert not r.ok
    assert np.all(np.isinf(r.std))
    np.testing.assert_array_equal(r.c, cs[-1])


def test_laplace_covariance_at_the_truth_is_the_crlb(model_o, run8):
    cs, du, _, z = run8
    r = refine(model_o, history_of(z, du), cs[-1], SP, SR)
    bound = crlb(model_o, cs[0], z[0], du, SP, SR, prior="none")
    np.testing.assert_allclose(r.std, bound.std[-1], rtol=2e-3)


def test_noisy_refine_spread_near_the_crlb(model_o, run8):
    """ML over (c_0, psi): empirical std over 30 noise realisations within x[0.6, 1.6]
    of the bound on every joint (measured 0.93-1.21)."""
    cs, du, _, z = run8
    rng = np.random.default_rng(10)
    est = []
    for _ in range(30):
        r = refine(model_o, history_of(noisy(z, rng), du), cs[-1], SP, SR)
        assert r.ok
        est.append(r.c)
    est = np.array(est)
    bound = crlb(model_o, cs[0], z[0], du, SP, SR, prior="none").std[-1]
    ratio = est.std(axis=0, ddof=1) / bound
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio
    # unbiased to within its spread
    assert np.all(np.abs(est.mean(axis=0) - cs[-1]) < 4 * bound / np.sqrt(len(est)))


def test_noisy_refine_with_tendon_prior_near_the_crlb(model_o):
    """MAP with the tendon prior: the motor positions it is given are drawn so that the
    eq. 16 residual is N(0, slack) (the prior the bound assumes); spread over 50
    realisations within x[0.6, 1.6] of the bound with the same (tendon only, no box)
    prior (measured 0.9-1.1 over 120)."""
    cs, du, _, z = run_truth(model_o, seed=4, T=5)
    slack = 0.05
    rng = np.random.default_rng(11)
    u_true = model_o.tendon_motor(cs[0])
    est = []
    for _ in range(50):
        u_seen = u_true + rng.normal(0.0, 1.0, 3) * slack * model_o.r_d / model_o.r_m
        r = refine(model_o, history_of(noisy(z, rng), du), cs[-1], SP, SR, prior_u=u_seen,
                   slack=slack)
        assert r.ok
        est.append(r.c)
    est = np.array(est)
    bound = crlb(model_o, cs[0], z[0], du, SP, SR, prior="tendon",
                 prior_params={"width": None, "slack": slack}).std[-1]
    no_prior = crlb(model_o, cs[0], z[0], du, SP, SR, prior="none").std[-1]
    assert np.max(bound) < np.max(no_prior)          # the prior does add information
    ratio = est.std(axis=0, ddof=1) / bound
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio


def test_averaged_frames_weigh_in_as_the_bound_says(model_o, run8):
    """Observations that average K = 9 frames: the Laplace std at the truth equals the
    bound with frames_per_step = 9 (1/3 of the single-frame one without a prior)."""
    cs, du, _, z = run8
    hist = History(Observation(z[0], 9), list(du), [Observation(p, 9) for p in z[1:]])
    r = refine(model_o, hist, cs[-1], SP, SR)
    bound9 = crlb(model_o, cs[0], z[0], du, SP, SR, frames_per_step=9, prior="none")
    np.testing.assert_allclose(r.std, bound9.std[-1], rtol=2e-3)
    bound1 = crlb(model_o, cs[0], z[0], du, SP, SR, prior="none")
    np.testing.assert_allclose(r.std, bound1.std[-1] / 3, rtol=2e-3)


def test_hand_with_zero_parameters_is_the_hand(model_o, run8):
    from handcli.estimation.refine import hand_with, model_parameters

    names, std = model_parameters(model_o)
    assert len(names) == len(std) == 2 + 2 * model_o.n_fingers and np.all(std > 0)
    cs, du, _, _ = run8
    same = hand_with(model_o, np.zeros(len(std)))
    a, _ = gamma(model_o, cs[:-1], du)
    b, _ = gamma(same, cs[:-1], du)
    np.testing.assert_array_equal(a, b)


def test_fitting_the_hand_reduces_the_bias_of_a_mis_described_one(model_o):
    """Noise-free data from hands whose pulley ratios and contact points differ from
    the description (drawn at 0.7 of the prior std, seeded): over 8 runs the fit with
    the parameters lands closer to the truth on average than the fixed-hand fit, its
    std (carrying the parameters' uncertainty) is the wider one, and it covers the
    error (within 3 std on every joint of every run)."""
    from handcli.estimation.refine import hand_with, model_parameters

    _, std = model_parameters(model_o)
    rng = np.random.default_rng(0)
    e_plain, e_fit = [], []
    for seed in range(8):
        true_hand = hand_with(model_o, rng.normal(0.0, 1.0, len(std)) * std * 0.7)
        cs, du, _, z = run_truth(true_hand, seed=seed, T=10, amplitude=0.3)
        hist = history_of(z, du)
        guess = cs[-1] + rng.normal(0.0, 0.01, 6)
        # where undoing the moves from the guess leaves the joint limits (a joint near
        # its limit), a start near c_0, as the estimator gives the previous fit's
        start = cs[0] + np.random.default_rng(100 + seed).normal(0.0, 0.005, 6)
        plain = refine(model_o, hist, guess, SP, SR, c0_guess=start)
        fitted = refine(model_o, hist, guess, SP, SR, with_model=True, c0_guess=start)
        assert plain.ok and fitted.ok
        e_plain.append(np.max(np.abs(plain.c - cs[-1])))
        e_fit.append(np.max(np.abs(fitted.c - cs[-1])))
        assert np.all(fitted.std >= plain.std - 1e-12)
        assert np.all(np.abs(fitted.c - cs[-1]) < 3 * fitted.std)
    assert np.mean(e_fit) < 0.85 * np.mean(e_plain), (e_fit, e_plain)


@pytest.mark.parametrize("hand_name", ["model_o", "t42"])
def test_variance_after_a_move_is_the_refit_with_that_observation(hand_name):
    """Oracle: refine the (noisy) history with the observation the fit predicts after
    the move appended; the optimum stays put, so the refit's Laplace covariance is the
    prediction's, up to the finite differences (both take psi in the fit's own
    coordinates, which a noisy fit moves away from zero)."""
    from handcli.estimation.refine import max_variance_after

    hand = load_hand(hand_name)
    cs, du, _, z = run_truth(hand, seed=3, T=5)
    hist = history_of(noisy(z, np.random.default_rng(4)), du)
    fit = refine(hand, hist, cs[-1], SP, SR)
    assert fit.ok and fit.info is not None and np.max(np.abs(fit.dpsi)) > 1e-5
    moves = feasible_twiddles(hand, fit.c, 4, 0.2, np.random.default_rng(1))
    pred = max_variance_after(hand, fit, moves, SP, SR, frames=4)
    ref = refit_variances(hand, hist, fit, moves,
                          lambda h2, c: refine(hand, h2, c, SP, SR))
    np.testing.assert_allclose(pred, ref, rtol=1e-4)


def test_variance_after_counts_the_model_error_of_large_moves(model_o):
    """kappa > 0 only ever removes information, more for the larger moves; a move that
    Gamma cannot follow scores inf."""
    from handcli.estimation.refine import max_variance_after

    cs, du, _, z = run_truth(model_o, seed=4, T=4)
    fit = refine(model_o, history_of(z, du), cs[-1], SP, SR)
    rng = np.random.default_rng(2)
    small = feasible_twiddles(model_o, cs[-1], 1, 0.05, rng)[0]
    moves = np.array([small, 4.0 * small, [40.0, 40.0, 40.0]])
    plain = max_variance_after(model_o, fit, moves, SP, SR, frames=9)
    worse = max_variance_after(model_o, fit, moves, SP, SR, frames=9, kappa=0.05,
                               kappa_r=0.2)
    assert np.isinf(plain[2]) and np.isinf(worse[2])
    assert np.all(worse[:2] >= plain[:2])
    assert worse[1] / plain[1] > worse[0] / plain[0]


def test_variance_after_with_the_hand_fitted_is_the_refit_with_that_observation(model_o):
    """The same oracle for a fit that also estimates the hand's parameters: after the
    observation the fitted model predicts exactly, the refit stays at the optimum and
    its covariance L (J^T J)^-1 L^T (L = dc_T/d(c_0, psi, theta)) is the prediction."""
    from handcli.estimation.refine import hand_with, max_variance_after

    cs, du, _, z = run_truth(model_o, seed=5, T=5)
    hist = history_of(noisy(z, np.random.default_rng(7)), du)
    fit = refine(model_o, hist, cs[-1], SP, SR, with_model=True)
    assert fit.ok and len(fit.theta) > 0 and np.any(fit.theta != 0)
    moves = feasible_twiddles(model_o, fit.c, 3, 0.2, np.random.default_rng(3))
    pred = max_variance_after(model_o, fit, moves, SP, SR, frames=9)
    ref = refit_variances(hand_with(model_o, fit.theta), hist, fit, moves,
                          lambda h2, c: refine(model_o, h2, c, SP, SR, with_model=True),
                          frames=9)
    np.testing.assert_allclose(pred, ref, rtol=1e-4)


def test_the_fitted_hand_std_carries_the_parameters_effect_on_the_motion(model_o):
    """With the hand fitted, c_T depends on theta through every Gamma step: the
    reported covariance must be L (J^T J)^-1 L^T with dc_T/dtheta in L (checked by
    finite differences of the whole replay), not the c_0 block carried alone."""
    from handcli.estimation.refine import _residuals, hand_with

    cs, du, _, z = run_truth(model_o, seed=6, T=6)
    hist = history_of(noisy(z, np.random.default_rng(8)), du)
    fit = refine(model_o, hist, cs[-1], SP, SR, with_model=True)
    x = np.concatenate([fit.c0, fit.dpsi])[None]
    eps = 1e-6
    for j in range(len(fit.theta)):
        e = np.zeros(len(fit.theta))
        e[j] = eps
        _, cp, _ = _residuals(hand_with(model_o, fit.theta + e), hist, x, fit.psi0, SP, SR,
                              None, 0.05)
        _, cm, _ = _residuals(hand_with(model_o, fit.theta - e), hist, x, fit.psi0, SP, SR,
                              None, 0.05)
        np.testing.assert_allclose(fit.dcT_dtheta[:, j], (cp[0] - cm[0]) / (2 * eps),
                                   atol=1e-6)
    d = model_o.d_c
    L = np.concatenate([fit.dcT_dc0, np.zeros((d, 6)), fit.dcT_dtheta], axis=1)
    np.testing.assert_allclose(fit.cov, L @ np.linalg.inv(fit.info) @ L.T, rtol=1e-9,
                               atol=1e-15)
    # the theta path matters: a carry of the c_0 block alone differs from it
    c0_only = fit.dcT_dc0 @ np.linalg.inv(fit.info)[:d, :d] @ fit.dcT_dc0.T
    assert np.max(np.abs(np.diag(fit.cov) / np.diag(c0_only) - 1)) > 0.01


CAM = (0.001, np.radians(0.5))       # a lab's camera-to-hand calibration: 1 mm, 0.5 deg


def _camera_error(rng: np.random.Generator, pos: float, rot: float) -> np.ndarray:
    """A rigid error E (4, 4) of the camera-to-hand transform: pos m in a random
    direction, rot rad about a random axis."""
    a, b = rng.normal(size=3), rng.normal(size=3)
    return make_pose(matrix_from_rotvec(rot * b / np.linalg.norm(b)),
                     pos * a / np.linalg.norm(a))


def _fit_through_a_camera_error(hand, cs, du, z, rng: np.random.Generator):
    """The noisy history of a run seen through a camera-to-hand error drawn at the prior
    (CAM), and its fit with the hand's parameters and the camera's error."""
    hist = history_of(noisy(_camera_error(rng, *CAM)[None] @ z, rng), du)
    fit = refine(hand, hist, cs[-1], SP, SR, with_model=True, camera_prior=CAM,
                 max_iter=40)
    assert fit.ok and np.max(np.abs(fit.dcam)) > 1e-5
    return hist, fit


def test_a_negligible_camera_prior_is_the_exact_calibration(model_o, run8):
    """With a prior std of 1e-9 the six camera parameters cannot move: the fit, its
    cost and its covariance are those of the fit that takes the calibration as exact."""
    cs, du, _, z = run8
    hist = history_of(noisy(z, np.random.default_rng(5)), du)
    plain = refine(model_o, hist, cs[-1], SP, SR, with_model=True)
    cam = refine(model_o, hist, cs[-1], SP, SR, with_model=True, camera_prior=(1e-9, 1e-9))
    assert plain.ok and cam.ok and cam.dcam is not None and len(cam.dcam) == 6
    assert np.max(np.abs(cam.dcam)) < 1e-12
    np.testing.assert_allclose(cam.c, plain.c, atol=1e-9)
    np.testing.assert_allclose(cam.cov, plain.cov, rtol=1e-5, atol=1e-14)
    assert cam.cost == pytest.approx(plain.cost, rel=1e-6, abs=1e-9)


def test_fitting_the_camera_answers_a_calibration_error(model_o):
    """Noise-free data seen through a camera-to-hand error drawn at the prior (1 mm,
    0.5 degree), 8 seeded runs: the fit that also estimates the camera's error costs
    less than the one that takes the calibration as exact, reports a std at least as
    wide on every joint (one more nuisance parameter marginalised), covers its error
    within 3 std on every joint of every run, and lands closer to the truth on average."""
    rng = np.random.default_rng(11)
    e_plain, e_cam = [], []
    for seed in range(8):
        cs, du, _, z = run_truth(model_o, seed=20 + seed, T=10, amplitude=0.3)
        Ecam = _camera_error(rng, *CAM)
        hist = history_of(Ecam[None] @ z, du)
        guess = cs[-1] + rng.normal(0.0, 0.01, 6)
        plain = refine(model_o, hist, guess, SP, SR, with_model=True)
        cam = refine(model_o, hist, guess, SP, SR, with_model=True, camera_prior=CAM)
        assert plain.ok and cam.ok
        assert cam.cost < plain.cost
        assert np.all(cam.std >= plain.std * (1 - 1e-9))
        err = np.abs(cam.c - cs[-1])
        assert np.all(err < 3 * cam.std), (seed, err, cam.std)
        e_plain.append(np.max(np.abs(plain.c - cs[-1])))
        e_cam.append(np.max(err))
    assert np.mean(e_cam) < np.mean(e_plain), (e_cam, e_plain)


def test_the_fitted_camera_error_minimises_the_whole_cost(model_o, run8):
    """Oracle: the cost recomputed from the residual function itself (the poses seen
    through E = exp(dcam), the priors of the hand's parameters and of the camera)
    equals the fit's at its optimum, and along each camera coordinate a Newton step
    from central differences of that cost moves dcam by under 1 % of its prior std:
    the fit stopped at the minimum over the camera as well."""
    from handcli.estimation.pose_residual import pose_of_offset
    from handcli.estimation.refine import _residuals, hand_with, model_parameters

    cs, du, _, z = run8
    hist, fit = _fit_through_a_camera_error(model_o, cs, du, z, np.random.default_rng(8))
    h = hand_with(model_o, fit.theta)
    x = np.concatenate([fit.c0, fit.dpsi])[None]
    std = np.repeat(np.asarray(CAM), 3)
    theta_cost = float(np.sum((fit.theta / model_parameters(model_o)[1]) ** 2))

    def cost(dcam: np.ndarray) -> float:
        r, _, failed = _residuals(h, hist, x, fit.psi0, SP, SR, None, 0.05,
                                  pose_of_offset(dcam[None])[0])
        assert not failed[0]
        return float(np.sum(r**2) + np.sum((dcam / std) ** 2)) + theta_cost

    c0 = cost(fit.dcam)
    assert c0 == pytest.approx(fit.cost, rel=1e-9)
    for k in range(6):
        e = np.zeros(6)
        e[k] = 1e-2 * std[k]
        up, down = cost(fit.dcam + e), cost(fit.dcam - e)
        curvature = up - 2 * c0 + down
        assert curvature > 0
        newton = -0.5 * (up - down) / curvature * e[k]
        assert abs(newton) < 1e-2 * std[k], (k, newton, std[k])


def test_variance_after_a_move_with_the_camera_fitted_is_the_refit(model_o):
    """The lookahead's oracle of the test above for a fit of the hand's parameters and
    the camera-to-hand error: the observation predicted after the move (on the fitted
    hand, through the fitted camera error) appended, the refit's Laplace covariance
    is the prediction's."""
    cs, du, _, z = run_truth(model_o, seed=3, T=5)
    hist, fit = _fit_through_a_camera_error(model_o, cs, du, z, np.random.default_rng(4))
    _assert_variance_after_is_the_refit(model_o, hist, fit, None)


def _assert_variance_after_is_the_refit(hand, hist: History, fit, camera) -> None:
    """max_variance_after of ``fit`` (the hand's parameters and the camera's error
    fitted, that error taken in the frame of ``camera``) equals, for 3 seeded moves,
    the refit's Laplace variance with the observation the fitted model predicts after
    the move (seen through the fitted camera error) appended."""
    from handcli.estimation.refine import camera_error_pose, hand_with, max_variance_after

    h = hand_with(hand, fit.theta)
    E = camera_error_pose(fit.dcam[None], camera)[0]
    moves = feasible_twiddles(hand, fit.c, 3, 0.2, np.random.default_rng(1))
    pred = max_variance_after(hand, fit, moves, SP, SR, frames=4)
    ref = refit_variances(h, hist, fit, moves, lambda h2, c: refine(
        hand, h2, c, SP, SR, with_model=True, camera_prior=CAM, camera=camera,
        max_iter=40), camera_error=E)
    np.testing.assert_allclose(pred, ref, rtol=2e-3)


@pytest.mark.parametrize("hand_name", ["model_o", "t42"])
def test_per_finger_ratios_answer_fingers_strung_apart(hand_name):
    """Noise-free data from hands whose every finger has its own pulley ratios (and, on
    two fingers, springs) and contact points, drawn at 0.7 of the per-finger prior
    (seeded, 6 runs): the fit with per-finger parameters covers its error within 3 std
    on every joint of every run and lands closer to the truth on average than the fit
    with one ratio for the hand."""
    from handcli.estimation.refine import hand_with, model_parameters

    hand = load_hand(hand_name)
    names, std = model_parameters(hand, per_finger=True)
    F = hand.n_fingers
    assert len(names) == len(set(names)) == (5 * F if F == 2 else 4 * F)
    rng = np.random.default_rng(2)
    e_hand, e_finger = [], []
    for seed in range(6):
        true_hand = hand_with(hand, rng.normal(0.0, 1.0, len(std)) * std * 0.7)
        assert np.ndim(true_hand.r_m) == 1 and len(true_hand.r_m) == F
        cs, du, _, z = run_truth(true_hand, seed=40 + seed, T=10, amplitude=0.2)
        hist = history_of(z, du)
        guess = cs[-1] + rng.normal(0.0, 0.01, hand.d_c)
        start = cs[0] + rng.normal(0.0, 0.005, hand.d_c)   # where undoing the moves fails
        one = refine(hand, hist, guess, SP, SR, with_model=True, c0_guess=start)
        per = refine(hand, hist, guess, SP, SR, with_model=True, per_finger=True,
                     c0_guess=start)
        assert one.ok and per.ok and len(per.theta) == len(std)
        err = np.abs(per.c - cs[-1])
        assert np.all(err < 3 * per.std), (seed, err, per.std)
        e_hand.append(np.max(np.abs(one.c - cs[-1])))
        e_finger.append(np.max(err))
    assert np.mean(e_finger) < np.mean(e_hand), (e_finger, e_hand)


CAMERA = make_pose(matrix_from_rotvec(np.array([2.4, 0.3, -0.2])),
                   np.array([0.05, -0.12, 0.27]))   # a camera 0.3 m from the hand's origin


def test_the_camera_error_pose_is_the_worlds_calibration_error_in_the_hand_frame(model_o):
    """Oracle: the simulator's reported camera is the true one times an error in the
    camera's own frame; camera_error_pose of that error's offsets, taken at the reported
    camera, is the motion in the hand frame from what the camera really sees to what
    the estimator is told (reported camera times the true one's inverse)."""
    from handcli.estimation.refine import camera_error_pose
    from handcli.model.se3 import inv, rotvec_from_matrix
    from handcli.sim.world import SimWorld

    for seed in range(3):
        w = SimWorld(model_o, seed=seed)
        err = w.camera_error
        assert np.linalg.norm(err[:3, 3]) > 1e-4           # the lab's error is on
        d = np.concatenate([err[:3, 3], rotvec_from_matrix(err[:3, :3])])
        E = camera_error_pose(d[None], w.camera_in_hand)[0]
        np.testing.assert_allclose(E, w.camera_in_hand @ inv(w.camera_in_hand_true),
                                   atol=1e-12)
        # the same offsets taken in the hand frame are another motion: millimetres apart
        # where the object is
        E_hand = camera_error_pose(d[None], None)[0]
        p = np.array([0.0, 0.0, 0.1, 1.0])
        assert np.linalg.norm((E - E_hand) @ p) > 1e-4


def test_fitting_the_camera_in_its_own_frame_answers_a_camera_pose_error(model_o):
    """Noise-free data seen through an error of the camera's pose (1 mm, 0.5 degree in
    its own frame, the camera 0.3 m away), 6 seeded runs: the fit whose camera error is
    taken in the camera's frame covers its error within 3 std on every joint of every
    run, costs less than the fit that takes the same prior in the hand frame, and lands
    closer to the truth on average."""
    from handcli.estimation.refine import camera_error_pose

    rng = np.random.default_rng(12)
    e_hand, e_cam = [], []
    for seed in range(6):
        cs, du, _, z = run_truth(model_o, seed=50 + seed, T=10, amplitude=0.3)
        a, b = rng.normal(size=3), rng.normal(size=3)
        d = np.concatenate([CAM[0] * a / np.linalg.norm(a), CAM[1] * b / np.linalg.norm(b)])
        hist = history_of(camera_error_pose(d[None], CAMERA)[0][None] @ z, du)
        guess = cs[-1] + rng.normal(0.0, 0.01, 6)
        hand_frame = refine(model_o, hist, guess, SP, SR, with_model=True, camera_prior=CAM,
                            max_iter=40)
        cam_frame = refine(model_o, hist, guess, SP, SR, with_model=True, camera_prior=CAM,
                           camera=CAMERA, max_iter=40)
        assert hand_frame.ok and cam_frame.ok
        np.testing.assert_allclose(cam_frame.camera, CAMERA)
        assert cam_frame.cost < hand_frame.cost, (seed, cam_frame.cost, hand_frame.cost)
        err = np.abs(cam_frame.c - cs[-1])
        assert np.all(err < 3 * cam_frame.std), (seed, err, cam_frame.std)
        e_hand.append(np.max(np.abs(hand_frame.c - cs[-1])))
        e_cam.append(np.max(err))
    assert np.mean(e_cam) < np.mean(e_hand), (e_cam, e_hand)


def test_variance_after_a_move_with_the_camera_in_its_own_frame_is_the_refit(model_o):
    """The lookahead's oracle for a fit whose camera error is taken in the camera's
    frame: the predicted observation seen through that fitted error appended, the
    refit's Laplace covariance is the prediction's."""
    from handcli.estimation.refine import camera_error_pose

    cs, du, _, z = run_truth(model_o, seed=3, T=5)
    rng = np.random.default_rng(4)
    d = np.concatenate([rng.normal(0.0, CAM[0], 3), rng.normal(0.0, CAM[1], 3)])
    hist = history_of(noisy(camera_error_pose(d[None], CAMERA)[0][None] @ z, rng), du)
    fit = refine(model_o, hist, cs[-1], SP, SR, with_model=True, camera_prior=CAM,
                 camera=CAMERA, max_iter=40)
    assert fit.ok
    _assert_variance_after_is_the_refit(model_o, hist, fit, CAMERA)


def test_gamma_failure_names_a_joint_only_beyond_its_limit(model_o):
    """Seeded grasps and moves of up to 0.6 rad that Gamma refuses: wherever the reason
    names a joint, the angle it gives lies beyond the limit it gives. A move whose end
    is inside the limits but whose path passes one is said to pass it on the way (the
    reason named a joint inside its limits before)."""
    import re

    from handcli.estimation.refine import gamma_failure

    rng = np.random.default_rng(0)
    c = sample_grasps(model_o, rng, 1500)
    du = rng.uniform(-0.6, 0.6, (len(c), 3))
    _, failed = gamma(model_o, c, du)
    on_the_way = 0
    for m in np.flatnonzero(failed):
        why = gamma_failure(model_o, c[m], du[m])
        hit = re.search(r"(?:reach|pass) (-?[\d.]+) rad.*?joint limit (-?[\d.]+) rad", why)
        if hit is None:
            assert "grasp would break" in why or "neither" in why, why
            continue
        angle, limit = float(hit.group(1)), float(hit.group(2))
        lower = np.isclose(limit, model_o.limits[:, 0], atol=1e-6).any()
        upper = np.isclose(limit, model_o.limits[:, 1], atol=1e-6).any()
        assert (lower and angle < limit) or (upper and angle > limit), why
        on_the_way += "on the way" in why
    assert on_the_way >= 1
