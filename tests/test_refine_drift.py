"""The whole-history fit with the POM drifting in the grasp frame
(``refine(..., drift=)``, ``handcli.estimation.refine.drift_weights``).

Oracles: the random walk's exact Gaussian posterior and marginal fit, written with dense
matrices (no Kalman recursion); the fit with one psi (eq. 6), which the drift fit must
equal as the walk vanishes; the refit with the predicted observation appended, which
the lookahead's predicted variance must equal; and runs whose POM does creep in the
grasp, where the drift fit's std must cover its error and the one-psi fit's does not.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from handcli.estimation.crlb import feasible_twiddles
from handcli.estimation.likelihood import Observation
from handcli.estimation.refine import (
    FIT_GATE,
    drift_weights,
    max_variance_after,
    refine,
)
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.se3 import make_pose, matrix_from_rotvec, rotvec_from_matrix

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _refine_runs import SP, SR, history_of, noisy, refit_variances, run_truth


def _observed(rng: np.random.Generator, K: int) -> list[Observation]:
    """K poses that move by a few mm and a few hundredths of a rad per step, with
    between 1 and 9 frames each."""
    p = np.cumsum(rng.normal(0.0, 0.002, (K, 3)), axis=0)
    w = np.cumsum(rng.normal(0.0, 0.02, (K, 3)), axis=0)
    return [Observation(make_pose(matrix_from_rotvec(w[t][None])[0], p[t]),
                        int(rng.integers(1, 10))) for t in range(K)]


def _moves(observed: list[Observation]) -> tuple[np.ndarray, np.ndarray]:
    poses = np.array([o.pose for o in observed])
    dp = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    dr = np.linalg.norm(rotvec_from_matrix(np.swapaxes(poses[:-1, :3, :3], 1, 2)
                                           @ poses[1:, :3, :3]), axis=1)
    return dp, dr


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_drift_filter_is_the_random_walks_exact_posterior(seed):
    """Per axis, y_t = m_t + v_t with m_t a random walk from a level mu: the filter's
    whitened innovations sum to the exact marginal fit y^T (S^-1 - S^-1 1 (1^T S^-1 1)^-1
    1^T S^-1) y (the level integrated out under a flat prior), and its last mean and
    variance are those of m_T given y, both from dense Gaussian algebra."""
    rng = np.random.default_rng(seed)
    K = 9
    observed = _observed(rng, K)
    kappa = (0.3, 0.5)
    kf = drift_weights(observed, SP, SR, kappa)
    dp, dr = _moves(observed)
    frames = np.array([o.frames for o in observed], dtype=float)
    for W, a, P, sigma, k, moved in ((kf.W_p, kf.a_p, kf.P_p, SP, kappa[0], dp),
                                      (kf.W_r, kf.a_r, kf.P_r, SR, kappa[1], dr)):
        R = np.diag(sigma**2 / frames)
        q = np.concatenate([[0.0], (k * moved) ** 2])          # step variances, (K,)
        C = np.cumsum(q)                                       # Var(m_t - mu)
        S = R + np.minimum.outer(C, C)                         # Cov(y) given mu
        Si = np.linalg.inv(S)
        one = np.ones(K)
        marg = Si - np.outer(Si @ one, Si @ one) / (one @ Si @ one)
        for _ in range(3):
            y = rng.normal(0.0, 3 * sigma, K)
            assert np.sum((W @ y) ** 2) == pytest.approx(y @ marg @ y, rel=1e-9)
        # m_T | y: the level's GLS estimate, then the walk's conditional mean
        mu = (one @ Si @ y) / (one @ Si @ one)
        cov_Ty = np.minimum(C[-1], C)                          # Cov(m_T, y) given mu
        mean_T = mu + cov_Ty @ Si @ (y - mu)
        g = one - cov_Ty @ Si @ one                            # the level's share
        var_T = C[-1] - cov_Ty @ Si @ cov_Ty + g**2 / (one @ Si @ one)
        assert a @ y == pytest.approx(mean_T, rel=1e-9, abs=1e-15)
        assert P == pytest.approx(var_T, rel=1e-9)


def test_a_vanishing_drift_is_the_fit_with_one_psi(model_o):
    """kappa -> 0: the same optimum, cost and covariance as eq. 6's fit, which fits psi
    as 6 parameters where the drift fit integrates it out (6 residuals fewer), up to
    the rotation's linearisation at psi0 (a second-order effect of the noise: a few
    percent of the std)."""
    cs, du, _, z = run_truth(model_o, seed=0, T=10)
    hist = history_of(noisy(z, np.random.default_rng(5)), du)
    guess = cs[-1] + 0.01
    one = refine(model_o, hist, guess, SP, SR)
    walk = refine(model_o, hist, guess, SP, SR, drift=(1e-9, 1e-9))
    assert one.ok and walk.ok
    assert walk.n_residuals == one.n_residuals - 6
    assert walk.cost == pytest.approx(one.cost, rel=1e-3)
    # the rotation's walk is linearised at psi0: equal to a hundredth of the std
    np.testing.assert_allclose(walk.c, one.c, atol=0.01 * one.std.min())
    np.testing.assert_allclose(walk.std, one.std, rtol=0.05)
    np.testing.assert_allclose(walk.psi, one.psi, atol=0.05 * SR)


def _creeping(hand, seed: int, kappa: float, T: int = 12):
    """A run whose POM creeps in the grasp: psi_t = psi_{t-1} exp(w_t) with w_t of std
    kappa times the POM's move in the hand frame, per axis (position and rotation),
    then the tag noise."""
    cs, du, psi, _ = run_truth(hand, seed=seed, T=T)
    rng = np.random.default_rng(100 + seed)
    G = grasp_frames_of(hand, cs)
    psis, z = [psi], [G[0] @ psi]
    for t in range(1, len(cs)):
        prev = G[t - 1] @ psis[-1]
        here = G[t] @ psis[-1]
        mp = np.linalg.norm(here[:3, 3] - prev[:3, 3])
        mr = np.linalg.norm(rotvec_from_matrix((prev[:3, :3].T @ here[:3, :3])[None])[0])
        w = make_pose(matrix_from_rotvec(rng.normal(0.0, kappa * mr, (1, 3)))[0],
                      rng.normal(0.0, kappa * mp, 3))
        psis.append(psis[-1] @ w)
        z.append(G[t] @ psis[-1])
    return cs, du, noisy(np.array(z), rng)


def test_a_creeping_pom_is_covered_by_the_drift_fit_and_not_by_one_psi(model_o):
    """Eight seeded runs whose POM creeps by 0.3 of its move per step: the drift fit
    (told that size) explains the data (cost per residual near 1) and its std covers
    its error (at least 0.85 of the joints within 2 std); the fit with one psi costs
    beyond the fit gate and covers few joints, its std too narrow for the creep."""
    kappa = 0.3
    z_one, z_walk, cost_one, cost_walk = [], [], [], []
    for seed in range(8):
        cs, du, z = _creeping(model_o, seed, kappa)
        hist = history_of(z, du)
        one = refine(model_o, hist, cs[-1], SP, SR)
        walk = refine(model_o, hist, cs[-1], SP, SR, drift=(kappa, kappa))
        assert one.ok and walk.ok
        z_one.append(np.abs(one.c - cs[-1]) / one.std)
        z_walk.append(np.abs(walk.c - cs[-1]) / walk.std)
        cost_one.append(one.cost_per_residual)
        cost_walk.append(walk.cost_per_residual)
    assert np.mean(np.array(z_walk) < 2.0) >= 0.85, z_walk
    assert np.mean(np.array(z_one) < 2.0) <= 0.6, z_one
    assert 0.5 < np.median(cost_walk) < 1.5, cost_walk
    assert np.median(cost_one) > FIT_GATE, cost_one


def test_variance_after_a_move_with_the_drift_is_the_refit(model_o):
    """max_variance_after of a drift fit (psi its walk's last, the next step's walk in
    the new observation's noise) equals the refit's Laplace variance with the
    observation the fit predicts after the move appended."""
    kappa = (0.05, 0.1)
    cs, du, z = _creeping(model_o, 3, 0.05, T=6)
    hist = history_of(z, du)
    fit = refine(model_o, hist, cs[-1], SP, SR, drift=kappa)
    assert fit.ok and fit.drift == kappa
    moves = np.array([feasible_twiddles(model_o, fit.c, 1, 0.2, np.random.default_rng(k))[0]
                      for k in range(3)])                 # each one from c_T
    pred = max_variance_after(model_o, fit, moves, SP, SR, frames=4)
    ref = refit_variances(model_o, hist, fit, moves, lambda h2, c: refine(
        model_o, h2, c, SP, SR, drift=kappa, max_iter=40))
    np.testing.assert_allclose(pred, ref, rtol=0.05)
