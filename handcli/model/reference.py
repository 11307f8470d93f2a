"""Scalar reference implementation of Gamma with scipy's SLSQP, one particle at a time.

This is the oracle for the batched :func:`handcli.model.motion.gamma` in the tests
and the baseline in ``benchmarks/bench_motion.py``. It states the problem of eq. 17
with eq. 18 and eq. 6 as written, with no elimination and no special cases:

    minimise  sum_i 0.5 (k_p th_pi^2 + k_d th_di^2)                      (eq. 15)
    s.t.      r_p (th_pi - th_pi') + r_d (th_di - th_di') = r_m du_i      (eq. 18)
              |p_f - p_g| = |p_f' - p_g'|  for every pair of fingers      (eq. 6)
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
from numpy.typing import NDArray

from handcli.model.hand import HandModel
from handcli.model.kinematics import contacts_jacobian

Array = NDArray[np.float64]


def _centres(hand: HandModel, c: Array) -> tuple[Array, Array]:
    """Per-finger contact centres (F, 3) and d/dc (F, 3, 2F) for one configuration."""
    centre_hand = hand.replace(contact_finger=np.arange(hand.n_fingers),
                               contact_lateral=np.zeros(hand.n_fingers))
    p, dp = contacts_jacobian(centre_hand, c[None])
    return p[0], dp[0]


def gamma_reference(hand: HandModel, c_prev: Array, du: Array, ftol: float = 1e-15,
                    substeps: int = 1) -> tuple[Array, bool]:
    """Gamma for one particle by SLSQP, started from ``c_prev``.

    Args:
        c_prev: (2F,) joint angles, rad.  du: (F,) motor increments, rad.
        substeps: split the move into this many parts, solving each from the last
            (continuation: follows the branch the hand follows as the motor turns).
    Returns:
        (c_new (2F,), success flag of the optimiser, all substeps).
    """
    c = np.asarray(c_prev, dtype=float)
    ok_all = True
    for _ in range(substeps):
        c, ok = _slsqp_step(hand, c, np.asarray(du, dtype=float) / substeps, ftol)
        ok_all &= ok
    return c, ok_all


def _slsqp_step(hand: HandModel, c_prev: Array, du: Array, ftol: float) -> tuple[Array, bool]:
    from scipy.optimize import minimize

    c_prev = np.asarray(c_prev, dtype=float)
    du = np.asarray(du, dtype=float)
    F = hand.n_fingers
    pairs = list(combinations(range(F), 2))
    p0, _ = _centres(hand, c_prev)
    D = np.array([np.linalg.norm(p0[f] - p0[g]) for f, g in pairs])
    kvec = np.tile([hand.k_p, hand.k_d], F)

    def rigid(c: Array) -> Array:
        p, _ = _centres(hand, c)
        return np.array([np.linalg.norm(p[f] - p[g]) for f, g in pairs]) - D

    def rigid_jac(c: Array) -> Array:
        p, dp = _centres(hand, c)
        rows = []
        for f, g in pairs:
            e = p[f] - p[g]
            rows.append(e @ (dp[f] - dp[g]) / np.linalg.norm(e))
        return np.array(rows)

    A = np.zeros((F, 2 * F))
    for i in range(F):
        A[i, 2 * i] = hand.r_p
        A[i, 2 * i + 1] = hand.r_d
    b = hand.r_m * du

    cons = [{"type": "eq", "fun": rigid, "jac": rigid_jac},
            {"type": "eq", "fun": lambda c: A @ (c - c_prev) - b, "jac": lambda c: A}]
    res = minimize(lambda c: 0.5 * kvec @ (c * c), c_prev, jac=lambda c: kvec * c,
                   method="SLSQP", constraints=cons,
                   options={"ftol": ftol, "maxiter": 200})
    return res.x, bool(res.success)
