"""Gamma (eq. 7) of a hand whose pulley radii and springs differ per finger.

The simulator's true hand draws them per finger (``HandModel.r_p`` etc. of shape (F,)).
Oracles: the scalar hand (equal per-finger values give the same answer as one value),
the constraints (eq. 18 per finger with that finger's radii, eq. 6), and scipy's SLSQP
on eq. 15-18 written here independently with per-finger parameters.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.model.grasps import sample_grasps
from handcli.model.kinematics import fingertip_centres
from handcli.model.motion import energy, gamma, per_finger, rigidity_residual


def _slsqp(hand, c_prev, du, substeps=4):
    """argmin eq. 15 s.t. eq. 18 (per-finger r_m, r_p, r_d) and eq. 6, from c_prev, the
    move split in ``substeps`` (continuation: the branch the hand follows)."""
    c = np.asarray(c_prev, dtype=float)
    for _ in range(substeps):
        c = _slsqp_step(hand, c, np.asarray(du) / substeps)
    return c


def _slsqp_step(hand, c_prev, du):
    from scipy.optimize import minimize

    F = hand.n_fingers
    pairs = list(combinations(range(F), 2))

    def cen(c):
        return fingertip_centres(hand, c[None])[0]

    p0 = cen(c_prev)
    D = np.array([np.linalg.norm(p0[f] - p0[g]) for f, g in pairs])
    r_m, r_p, r_d = (np.broadcast_to(v, (F,)) for v in (hand.r_m, hand.r_p, hand.r_d))
    kvec = np.stack([np.broadcast_to(hand.k_p, (F,)), np.broadcast_to(hand.k_d, (F,))],
                    axis=1).ravel()
    A = np.zeros((F, 2 * F))
    for i in range(F):
        A[i, 2 * i], A[i, 2 * i + 1] = r_p[i], r_d[i]
    b = r_m * du
    cons = [{"type": "eq", "fun": lambda c: (np.array(
                [np.linalg.norm(cen(c)[f] - cen(c)[g]) for f, g in pairs]) - D) / D},
            {"type": "eq", "fun": lambda c: A @ (c - c_prev) - b, "jac": lambda c: A}]
    res = minimize(lambda c: 0.5 * kvec @ (c * c), c_prev, jac=lambda c: kvec * c,
                   method="SLSQP", constraints=cons, options={"ftol": 1e-14, "maxiter": 300})
    assert res.success, res.message
    return res.x


def _per_finger_hand(hand, rng):
    F = hand.n_fingers
    f = 1.0 + rng.normal(0.0, 0.05, (5, F))
    return hand.replace(r_m=hand.r_m * f[0], r_p=hand.r_p * f[1], r_d=hand.r_d * f[2],
                        k_p=hand.k_p * f[3], k_d=hand.k_d * f[4])


@pytest.mark.parametrize("hand_name", ["model_o", "t42"])
def test_equal_per_finger_values_are_the_scalar_hand(hand_name):
    hand = load_hand(hand_name)
    F = hand.n_fingers
    same = hand.replace(**{k: np.full(F, getattr(hand, k))
                           for k in ("r_m", "r_p", "r_d", "k_p", "k_d")})
    assert per_finger(same) and not per_finger(hand)
    rng = np.random.default_rng(0)
    c = sample_grasps(hand, rng, 40)
    du = rng.uniform(-0.15, 0.15, (40, F))
    a, fa = gamma(hand, c, du, compiled=False)
    b, fb = gamma(same, c, du, compiled=False)   # the numpy path, per finger
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-13)


@pytest.mark.parametrize("hand_name", ["model_o", "t42"])
def test_per_finger_gamma_against_slsqp(hand_name):
    hand = load_hand(hand_name)
    rng = np.random.default_rng(1)
    true = _per_finger_hand(hand, rng)
    c = sample_grasps(true, rng, 6)
    du = rng.uniform(-0.1, 0.1, (6, hand.n_fingers))
    new, failed = gamma(true, c, du)
    assert not failed.any()
    # eq. 18 per finger with its own radii, eq. 6
    dc = new - c
    tendon = true.r_p * dc[:, 0::2] + true.r_d * dc[:, 1::2] - true.r_m * du
    assert np.max(np.abs(tendon)) < 1e-12
    assert np.max(rigidity_residual(true, c, new)) < 1e-9
    # the scalar (nominal) hand moves differently: the per-finger values are used
    nominal, _ = gamma(hand, c, du)
    assert np.max(np.abs(nominal - new)) > 1e-4
    for i in range(len(c)):
        ref = _slsqp(true, c[i], du[i])
        np.testing.assert_allclose(new[i], ref, atol=2e-6)
        assert energy(true, new[i][None])[0] <= energy(true, ref[None])[0] + 1e-9


def test_energy_per_finger():
    hand = load_hand("t42")
    true = _per_finger_hand(hand, np.random.default_rng(2))
    c = np.array([[0.3, 0.4, 0.5, 0.6]])
    want = 0.5 * (true.k_p[0] * 0.09 + true.k_d[0] * 0.16 + true.k_p[1] * 0.25 +
                  true.k_d[1] * 0.36)
    assert energy(true, c)[0] == pytest.approx(want, rel=1e-14)
