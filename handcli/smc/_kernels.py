"""Compiled (numba) kernels of the generic SMC core: tempered ESS, the tempering
exponent's search, systematic resampling and the Liu-West shrinkage move.

Knows no model: every function takes plain arrays (log-weights (M,), log-likelihoods
(M,), particle vectors (M, d)). The numpy-level wrappers, with the semantics each
kernel must match, are in :mod:`handcli.smc.weights`, :mod:`handcli.smc.resampling` and
:mod:`handcli.smc.moves`; ``tests/test_kernels_weights.py`` checks them against numpy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _ess_from_max(lw: np.ndarray, ll: np.ndarray, b: float, m: float) -> float:
    """(sum e)^2 / sum e^2 with e = exp(lw + b ll - m): the ESS once the max m is known."""
    s1 = 0.0
    s2 = 0.0
    for i in range(lw.shape[0]):
        e = math.exp(lw[i] + b * ll[i] - m)
        s1 += e
        s2 += e * e
    return s1 * s1 / s2


@njit(cache=True)
def _ess_compact(lw: np.ndarray, ll: np.ndarray, b: float) -> float:
    """ESS of normalise(lw + b ll) for finite lw, ll (no -inf, NaN or inf)."""
    n = lw.shape[0]
    if n == 0:
        return 0.0
    m = -np.inf
    for i in range(n):
        x = lw[i] + b * ll[i]
        if x > m:
            m = x
    return _ess_from_max(lw, ll, b, m)


@njit(cache=True)
def _ess_full(lw: np.ndarray, ll: np.ndarray, b: float) -> float:
    """ESS of normalise(lw + b ll) with numpy's rules: a NaN or +inf anywhere, or every
    entry -inf, gives 0 (normalise_log_weights then returns zeros)."""
    n = lw.shape[0]
    m = -np.inf
    for i in range(n):
        x = lw[i] + b * ll[i]
        if math.isnan(x) or x == np.inf:
            return 0.0
        if x > m:
            m = x
    if m == -np.inf:
        return 0.0
    return _ess_from_max(lw, ll, b, m)


@njit(cache=True)
def _finite_pairs(log_w: np.ndarray, ll: np.ndarray) -> tuple[bool, np.ndarray, np.ndarray]:
    """(clean, lw, lk): the entries where both log_w and ll are > -inf (particles of
    zero weight dropped), or the inputs themselves with clean False when a NaN or +inf
    is anywhere (the numpy rules then apply)."""
    n = log_w.shape[0]
    keep = 0
    for i in range(n):
        a = log_w[i]
        c = ll[i]
        if math.isnan(a) or math.isnan(c) or a == np.inf or c == np.inf:
            return False, log_w, ll
        if a > -np.inf and c > -np.inf:
            keep += 1
    lw = np.empty(keep)
    lk = np.empty(keep)
    j = 0
    for i in range(n):
        if log_w[i] > -np.inf and ll[i] > -np.inf:
            lw[j] = log_w[i]
            lk[j] = ll[i]
            j += 1
    return True, lw, lk


@njit(cache=True)
def next_beta(log_w: np.ndarray, ll: np.ndarray, beta_left: float, target: float,
              iterations: int, min_fraction: float, check_first: bool) -> float:
    """Largest exponent b <= beta_left with ESS(normalise(log_w + b ll)) >= target, by
    bisection (``iterations`` halvings from [0, beta_left]), at least
    ``beta_left * min_fraction``; beta_left itself when ``check_first`` and it already
    passes. Particles with log_w or ll = -inf weigh nothing at every b > 0 and are
    dropped once before the search; with a NaN or +inf anywhere the numpy rules apply.
    """
    clean, lw, lk = _finite_pairs(log_w, ll)
    if check_first:
        e = _ess_compact(lw, lk, beta_left) if clean else _ess_full(lw, lk, beta_left)
        if e >= target:
            return beta_left
    lo = 0.0
    hi = beta_left
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        e = _ess_compact(lw, lk, mid) if clean else _ess_full(lw, lk, mid)
        if e >= target:
            lo = mid
        else:
            hi = mid
    return max(lo, beta_left * min_fraction)


@njit(cache=True)
def _log_ess_and_slope(lw: np.ndarray, ll: np.ndarray, b: float) -> tuple[float, float]:
    """log ESS(b) and d log ESS / db for finite lw, ll, in two passes (max, then sums).

    With e_i = exp(lw_i + b ll_i - m): ESS = S1^2 / S2, S1 = sum e, S2 = sum e^2, and
    d log ESS / db = 2 sum(ll e) / S1 - 2 sum(ll e^2) / S2 (m cancels)."""
    m = -np.inf
    for i in range(lw.shape[0]):
        x = lw[i] + b * ll[i]
        if x > m:
            m = x
    s1 = 0.0
    s2 = 0.0
    a1 = 0.0
    a2 = 0.0
    for i in range(lw.shape[0]):
        e = math.exp(lw[i] + b * ll[i] - m)
        e2 = e * e
        s1 += e
        s2 += e2
        a1 += ll[i] * e
        a2 += ll[i] * e2
    return 2.0 * math.log(s1) - math.log(s2), 2.0 * a1 / s1 - 2.0 * a2 / s2


@njit(cache=True)
def next_beta_newton(log_w: np.ndarray, ll: np.ndarray, beta_left: float, target: float,
                     evaluations: int, min_fraction: float, rel_tol: float) -> float:
    """:func:`next_beta`'s rule by safeguarded Newton steps on log ESS(b) = log target:
    the largest b <= beta_left with ESS >= target, found to ESS within a factor
    (1 + rel_tol) of the target, in at most ``evaluations`` passes (typically 3-6
    against bisection's 20). Each Newton step that would leave the bracket [lo, hi]
    (ESS(lo) >= target > ESS(hi)) is replaced by the bracket's midpoint, so the search
    never does worse than bisection. Same handling of -inf, NaN and +inf as
    :func:`next_beta` (non-finite inputs other than -inf go to bisection).
    """
    clean, lw, lk = _finite_pairs(log_w, ll)
    if not clean:
        return next_beta(log_w, ll, beta_left, target, evaluations, min_fraction, True)
    if lw.shape[0] == 0:
        return beta_left * min_fraction
    goal = math.log(target)
    f, g = _log_ess_and_slope(lw, lk, beta_left)
    if f >= goal:
        return beta_left
    floor = beta_left * min_fraction
    if _log_ess_and_slope(lw, lk, floor)[0] < goal:
        return floor       # even the smallest stage allowed loses the target
    lo = floor
    hi = beta_left
    b = beta_left
    tol = math.log1p(rel_tol)
    for _ in range(evaluations):
        # Newton from the last point, kept strictly inside the bracket
        nb = b - (f - goal) / g if g < 0.0 else -1.0
        if not (lo < nb < hi):
            nb = 0.5 * (lo + hi)
        b = nb
        f, g = _log_ess_and_slope(lw, lk, b)
        if f >= goal:
            lo = b
            if f - goal <= tol:
                break
        else:
            hi = b
        if hi - lo <= 1e-12 * beta_left:
            break
    return lo


@njit(cache=True)
def systematic_indices(weights: np.ndarray, u: float, n: int) -> np.ndarray:
    """Systematic resampling indices (n,) for points (u + k) / n, by one merge pass over
    the cumulative weights (numpy's cumsum order, last entry set to 1, side="right"
    search, clipped to M - 1: the same indices as :func:`handcli.smc.resampling.systematic`)."""
    M = weights.shape[0]
    cdf = np.empty(M)
    acc = 0.0
    for i in range(M):
        acc += weights[i]
        cdf[i] = acc
    if M > 0:
        cdf[M - 1] = 1.0
    out = np.empty(n, dtype=np.int64)
    j = 0
    for k in range(n):
        p = (u + k) / n
        while j < M and cdf[j] <= p:
            j += 1
        out[k] = min(j, M - 1)
    return out


# --------------------------------------------------------------------------- kernel move (Liu-West)


@njit(cache=True)
def weighted_mean_cov(c: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean (d,) and covariance sum_i w_i (c_i - mu)(c_i - mu)^T (d, d) of
    c (M, d) under normalised weights w (M,), in two passes without temporaries."""
    M, d = c.shape
    mu = np.zeros(d)
    for i in range(M):
        for j in range(d):
            mu[j] += w[i] * c[i, j]
    cov = np.zeros((d, d))
    e = np.empty(d)
    for i in range(M):
        if w[i] == 0.0:
            continue
        for j in range(d):
            e[j] = c[i, j] - mu[j]
        for j in range(d):
            wj = w[i] * e[j]
            for k in range(j + 1):
                cov[j, k] += wj * e[k]
    for j in range(d):
        for k in range(j):
            cov[k, j] = cov[j, k]
    return mu, cov


@njit(cache=True)
def shrink_move(c: np.ndarray, idx: np.ndarray, mu: np.ndarray, L: np.ndarray,
                z: np.ndarray, a: float) -> np.ndarray:
    """The Liu-West move a c[idx] + (1 - a) mu + sqrt(1 - a^2) z L^T in one pass.

    c (M, d) particles, idx (n,) ancestors, mu (d,), L (d, d) lower Cholesky factor of
    the covariance, z (n, d) standard normal draws; returns (n, d)."""
    n = idx.shape[0]
    d = c.shape[1]
    s = math.sqrt(1.0 - a * a)
    out = np.empty((n, d))
    for i in range(n):
        src = idx[i]
        for j in range(d):
            acc = 0.0
            for k in range(j + 1):
                acc += z[i, k] * L[j, k]
            out[i, j] = a * c[src, j] + (1.0 - a) * mu[j] + s * acc
    return out
