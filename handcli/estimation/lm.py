"""Levenberg-Marquardt: damped least squares over a residual and its Jacobian.

The one minimiser behind the refinement (:func:`handcli.estimation.refine.refine`) and
the fit from motion (:func:`handcli.estimation.motion_fit.fit_motion`). Both minimise
a cost |r(x)|^2 of whitened residuals r (R,) over parameters x (n,), with the Jacobian
J = dr/dx (R, n) computed by the caller (there by central finite differences through
Gamma). Each pass solves Marquardt's scaled normal equations

    (J^T J + lam (diag(J^T J) + 1e-12 I)) s = -J^T r

and tries x + s: a step that lowers the cost is taken and lam shrinks tenfold (to
``lam_min`` at the least); otherwise lam grows tenfold and the pass is repeated from
the same x. The loop stops after ``max_iter`` passes, when lam passes ``lam_max`` (no
damping helps: a minimum, or a model that fails in every direction), or when a taken
step lowered the cost by less than ``ftol * max(cost, 1)`` (and, with ``xtol``, moved
no parameter by more than ``xtol``). A singular system (np.linalg.LinAlgError) counts
as a rejected step.

The model may fail at a point (Gamma leaves the joint limits, the grasp breaks): the
caller's ``evaluate`` then returns None, which is a rejected step. Whatever else the
model computes at a point (the configurations along the run, their derivatives) rides
along in :attr:`Evaluation.extra`, so the caller gets it for the point it ends at.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError

Array = NDArray[np.float64]
T = TypeVar("T")


@dataclass
class Evaluation(Generic[T]):
    """The model at one point: residuals r (R,), Jacobian J = dr/dx (R, n), and what
    else the caller computed there (``extra``)."""

    r: Array
    J: Array
    extra: T


@dataclass
class LMResult(Generic[T]):
    """Where :func:`levenberg_marquardt` ended: x (n,), the evaluation there, its cost
    |r|^2 and the passes made (taken and rejected steps)."""

    x: Array
    at: Evaluation[T]
    cost: float
    iterations: int


def levenberg_marquardt(evaluate: Callable[[Array], Evaluation[T] | None], x0: Array,
                        first: Evaluation[T] | None = None, *, max_iter: int,
                        ftol: float, xtol: float | None = None, lam0: float = 1e-3,
                        lam_min: float = 1e-9, lam_max: float = 1e8) -> LMResult[T]:
    """Minimise |r(x)|^2 from x0; see the module docstring.

    Args:
        evaluate: x (n,) -> :class:`Evaluation` at x, or None where the model fails.
        x0: (n,) the start, where the model must not fail.
        first: ``evaluate(x0)`` when the caller has it already (it is not repeated).
        max_iter: passes at most (taken and rejected steps alike).
        ftol: stop once a taken step lowers the cost by less than ftol * max(cost, 1).
        xtol: with it, stop only when that step also moved no parameter by more than
            xtol (in x's units).
        lam0, lam_min, lam_max: the damping's start, floor and give-up value.
    Returns:
        :class:`LMResult`.
    """
    x = np.asarray(x0, dtype=float)
    at = evaluate(x) if first is None else first
    if at is None:
        raise InputError("x0: expected a start where the model can be evaluated, found "
                         "one where it fails")
    cost = float(at.r @ at.r)
    lam = lam0
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        H = at.J.T @ at.J
        g = at.J.T @ at.r
        try:
            step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), -g)
        except np.linalg.LinAlgError:
            lam *= 10
            continue
        trial = evaluate(x + step)
        cost2 = float(trial.r @ trial.r) if trial is not None else np.inf
        if trial is not None and cost2 < cost:
            done = cost - cost2 < ftol * max(cost, 1.0) and (
                xtol is None or float(np.max(np.abs(step))) < xtol)
            x, at, cost = x + step, trial, cost2
            lam = max(lam / 10, lam_min)
            if done:
                break
        else:
            lam *= 10
            if lam > lam_max:
                break
    return LMResult(x, at, cost, it)
