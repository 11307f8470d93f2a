"""Resampling schemes, one signature: ``(weights (M,), rng, n) -> indices (n,)``.

Weights must be normalised (sum 1, non-negative). Systematic is the default: one
uniform draw, lowest variance of the common schemes (Douc, Cappe, Moulines 2005).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

Indices = NDArray[np.int64]


def _last_positive(weights: NDArray[np.float64]) -> int:
    pos = np.flatnonzero(weights > 0)
    return int(pos[-1]) if len(pos) else len(weights) - 1


def _searchsorted(weights: NDArray[np.float64], points: NDArray[np.float64]) -> Indices:
    """Inverse-CDF lookup that never returns a zero-weight index: a point at the top of
    [0, 1) can land past the round-off-short cumulative sum; it goes to the last index
    of positive weight, not to a trailing zero-weight one (a failed particle)."""
    cdf = np.cumsum(weights)
    idx = np.searchsorted(cdf, points * cdf[-1], side="right")
    return np.minimum(idx, _last_positive(weights))


def systematic(weights: NDArray[np.float64], rng: np.random.Generator, n: int) -> Indices:
    """Systematic resampling: points (u + k) / n for one u ~ U[0, 1)."""
    return _searchsorted(weights, (rng.random() + np.arange(n)) / n)


def stratified(weights: NDArray[np.float64], rng: np.random.Generator, n: int) -> Indices:
    """Stratified resampling: one uniform draw in each of n strata."""
    return _searchsorted(weights, (rng.random(n) + np.arange(n)) / n)


def multinomial(weights: NDArray[np.float64], rng: np.random.Generator, n: int) -> Indices:
    """Multinomial resampling (Algorithm 2 as written): n independent draws."""
    return _searchsorted(weights, np.sort(rng.random(n)))


def residual(weights: NDArray[np.float64], rng: np.random.Generator, n: int) -> Indices:
    """Residual resampling: floor(n w) copies, the rest multinomially."""
    counts = np.floor(n * weights).astype(np.int64)
    rest = n - int(counts.sum())
    idx = np.repeat(np.arange(len(weights)), counts)
    if rest > 0:
        r = n * weights - counts
        idx = np.concatenate([idx, multinomial(r / r.sum(), rng, rest)])
    return idx


SCHEMES: dict[str, Callable[[NDArray[np.float64], np.random.Generator, int], Indices]] = {
    "systematic": systematic,
    "stratified": stratified,
    "multinomial": multinomial,
    "residual": residual,
}


def normalise_log_weights(log_w: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Normalised weights from log-weights by max-subtraction, and log of their sum.

    -inf entries get weight 0. If every entry is -inf, returns zeros and -inf (the
    caller must recover). Never overflows.
    """
    m = np.max(log_w)
    if not np.isfinite(m):
        return np.zeros_like(log_w), -np.inf
    w = np.exp(log_w - m)
    s = w.sum()
    return w / s, float(m + np.log(s))


def ess(weights: NDArray[np.float64]) -> float:
    """Effective sample size 1 / sum w^2 of normalised weights."""
    s = float(np.dot(weights, weights))
    return 1.0 / s if s > 0 else 0.0


# --------------------------------------------------------------------------- compiled
# Faster equivalents for the filter's inner loop (numba, in handcli.estimation._lik_kernels;
# imported on first use). Same results as the numpy code they replace.


def systematic_compiled(weights: NDArray[np.float64], rng: np.random.Generator, n: int
                        ) -> Indices:
    """:func:`systematic` by one compiled merge pass instead of a binary search: the same
    draw from ``rng`` and the same indices (n,), about ten times faster for M = 10,000."""
    from handcli.estimation import _lik_kernels

    u = rng.random()
    w = np.ascontiguousarray(weights, dtype=np.float64)
    return np.minimum(_lik_kernels.systematic_indices(w, u, int(n)), _last_positive(w))


def tempered_ess(log_w: NDArray[np.float64], ll: NDArray[np.float64], beta: float) -> float:
    """``ess(normalise_log_weights(log_w + beta * ll)[0])`` in one compiled pass, without
    the (M,) temporaries (a NaN or +inf anywhere, or every entry -inf, gives 0)."""
    from handcli.estimation import _lik_kernels

    return float(_lik_kernels._ess_full(np.ascontiguousarray(log_w, dtype=np.float64),
                                        np.ascontiguousarray(ll, dtype=np.float64),
                                        float(beta)))


def next_tempering_exponent(log_w: NDArray[np.float64], ll: NDArray[np.float64],
                            beta_left: float, target_ess: float, iterations: int = 30,
                            min_fraction: float = 1e-3, last: bool = False,
                            method: str = "bisection", rel_tol: float = 1e-3) -> float:
    """The tempering exponent of one stage: the largest b <= beta_left keeping
    ``ess(normalise_log_weights(log_w + b ll))`` >= target_ess.

    Returns beta_left when ``last`` or when beta_left already keeps the target; else
    bisection on [0, beta_left] with ``iterations`` halvings, at least
    ``beta_left * min_fraction``: the rule of ``ParticleFilter._next_beta``, compiled,
    with particles of zero weight (log_w or ll = -inf) dropped once before the search.

    ``method="newton"`` finds the same exponent by safeguarded Newton steps on
    log ESS(b) instead (at most ``iterations`` passes, typically 3-6), to an ESS within
    a factor (1 + rel_tol) of the target: the filter's choice, about four times faster.

    Args:
        log_w: (M,) log-weights before the stage.  ll: (M,) the step's log-likelihoods.
        target_ess: effective sample size to keep (e.g. 0.5 M).
    """
    if last:
        return float(beta_left)
    from handcli.estimation import _lik_kernels

    if method == "newton":
        return float(_lik_kernels.next_beta_newton(
            np.ascontiguousarray(log_w, dtype=np.float64),
            np.ascontiguousarray(ll, dtype=np.float64), float(beta_left),
            float(target_ess), int(iterations), float(min_fraction), float(rel_tol)))
    if method != "bisection":
        raise ValueError(f"method: expected 'newton' or 'bisection', found {method!r}")

    return float(_lik_kernels.next_beta(np.ascontiguousarray(log_w, dtype=np.float64),
                                        np.ascontiguousarray(ll, dtype=np.float64),
                                        float(beta_left), float(target_ess), int(iterations),
                                        float(min_fraction), True))


# the compiled pass draws the same indices as :func:`systematic`, ten times faster
SCHEMES["systematic"] = systematic_compiled
