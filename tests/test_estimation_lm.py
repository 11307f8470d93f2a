"""The Levenberg-Marquardt routine (handcli.estimation.lm) against scipy's.

Oracle: scipy.optimize.least_squares (its own Levenberg-Marquardt, MINPACK) on small
nonlinear least-squares problems with a known minimum: the same optimum, the same
cost. Plus the routine's own contract: a model that fails at a trial point is a
rejected step, the caller's extra values ride along, and a failing start is refused.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from handcli.errors import InputError
from handcli.estimation.lm import Evaluation, levenberg_marquardt


def _exponential_fit(rng: np.random.Generator):
    """Residuals r_i = a exp(-b t_i) + c - y_i of a noisy decay, and their Jacobian."""
    t = np.linspace(0.0, 4.0, 25)
    y = 2.5 * np.exp(-1.3 * t) + 0.5 + rng.normal(0.0, 0.02, t.size)

    def fun(x):
        return x[0] * np.exp(-x[1] * t) + x[2] - y

    def jac(x):
        e = np.exp(-x[1] * t)
        return np.stack([e, -x[0] * t * e, np.ones_like(t)], axis=1)

    return fun, jac


def _rosenbrock():
    """Rosenbrock as least squares: r = [10 (x1 - x0^2), 1 - x0]; minimum (1, 1), cost 0."""

    def fun(x):
        return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])

    def jac(x):
        return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])

    return fun, jac


def _evaluate(fun, jac):
    return lambda x: Evaluation(fun(x), jac(x), None)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_exponential_fit_matches_scipy(seed):
    fun, jac = _exponential_fit(np.random.default_rng(seed))
    x0 = np.array([1.0, 0.5, 0.0])
    ours = levenberg_marquardt(_evaluate(fun, jac), x0, max_iter=100, ftol=1e-14)
    ref = least_squares(fun, x0, jac=jac, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    np.testing.assert_allclose(ours.x, ref.x, rtol=0.0, atol=1e-7)
    assert ours.cost == pytest.approx(2.0 * ref.cost, rel=1e-9)   # scipy: 0.5 |r|^2
    np.testing.assert_allclose(ours.at.r, fun(ours.x), rtol=0.0, atol=0.0)
    assert 0 < ours.iterations < 100


def test_rosenbrock_reaches_the_minimum_scipy_reaches():
    fun, jac = _rosenbrock()
    x0 = np.array([-1.2, 1.0])
    ours = levenberg_marquardt(_evaluate(fun, jac), x0, max_iter=200, ftol=1e-15, xtol=1e-12)
    ref = least_squares(fun, x0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(ref.x, [1.0, 1.0], atol=1e-8)
    np.testing.assert_allclose(ours.x, ref.x, rtol=0.0, atol=1e-8)
    assert ours.cost < 1e-16


def test_a_failing_trial_is_a_rejected_step_and_the_extra_rides_along():
    """A model that fails beyond x0 >= 1.5 (as Gamma past a joint limit): the minimum
    of (x - 2)^2 under it is approached from below, never stepped over; the extra of
    the final point is that point's."""
    seen: list[float] = []

    def evaluate(x):
        seen.append(float(x[0]))
        if x[0] >= 1.5:
            return None
        return Evaluation(np.array([x[0] - 2.0]), np.array([[1.0]]), float(x[0]) * 10.0)

    res = levenberg_marquardt(evaluate, np.array([0.0]), max_iter=60, ftol=1e-12)
    assert any(v >= 1.5 for v in seen)          # the full Gauss-Newton step was tried
    assert 1.4 < res.x[0] < 1.5
    assert res.at.extra == pytest.approx(res.x[0] * 10.0)
    assert res.cost == pytest.approx((res.x[0] - 2.0) ** 2)


def test_the_first_evaluation_is_reused_and_a_failing_start_refused():
    calls = []
    fun, jac = _rosenbrock()

    def evaluate(x):
        calls.append(x.copy())
        return Evaluation(fun(x), jac(x), None)

    x0 = np.array([0.5, 0.5])
    first = evaluate(x0)
    levenberg_marquardt(evaluate, x0, first, max_iter=1, ftol=0.0)
    assert len(calls) == 2                      # x0 once (by the caller), one trial
    with pytest.raises(InputError, match="x0"):
        levenberg_marquardt(lambda x: None, x0, max_iter=5, ftol=1e-9)
