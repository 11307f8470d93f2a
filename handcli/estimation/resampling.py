"""Resampling schemes, one signature: ``(weights (M,), rng, n) -> indices (n,)``.

Weights must be normalised (sum 1, non-negative). Systematic is the default: one
uniform draw, lowest variance of the common schemes (Douc, Cappe, Moulines 2005).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

Indices = NDArray[np.int64]


def _searchsorted(weights: NDArray[np.float64], points: NDArray[np.float64]) -> Indices:
    cdf = np.cumsum(weights)
    cdf[-1] = 1.0  # guard against round-off
    return np.minimum(np.searchsorted(cdf, points, side="right"), len(weights) - 1)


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
