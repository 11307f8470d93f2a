"""Compiled (numba) kernel behind
:func:`handcli.estimation.likelihood.predict_log_likelihood`.

Why: eq. 9 then eq. 11 in numpy build five (M, 4, 4) temporaries (an inverse, two
products, the relative rotation) and take about 4 ms for 10,000 particles on this
machine; one compiled pass over the particles needs none.

The maths is exactly that of :func:`handcli.model.pom.propagate_pom` followed by
:func:`handcli.estimation.likelihood.log_likelihood`, per particle m:

    pred = G_new[m] inv(anchor_G[m]) anchor_pose                       (eq. 8-9)
         (R_pred = R_new R_a^T R_anchor, p_pred = R_new R_a^T (p_anchor - p_a) + p_new)
    dp   = |p_pred - p_obs|
    ang  = atan2(|vee(R_rel - R_rel^T)| / 2, clip((trace R_rel - 1) / 2, -1, 1)),
           R_rel = R_pred^T R_obs                                       (geodesic angle)
    ll   = -0.5 (dp^2 / sigma_p^2 + ang^2 / sigma_r^2)                  (eq. 11, log)

``inv`` is the rigid inverse (R^T), as :func:`handcli.model.se3.inv`. NaN in gives
NaN out, as numpy does. A serial driver for small batches (tracking) and a parallel
one (prange) from :data:`PARALLEL_MIN` particles on.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# The parallel driver from this many particles on (as the Gamma kernels). Measured on
# the 2-core machine (benchmarks/bench_filter.py, components, OpenMP layer with passive
# waiting): at 10,000 particles the serial loop takes 1.22 ms (frames) / 0.47 ms
# (likelihood) and the parallel one 0.55 / 0.22 ms; a whole filter iteration went from
# 21.0 to 19.2 ms (p90 19.6). With the work-queue layer the parallel launches had
# 3-10x slower outliers, which is why this was once serial up to 200,000.
PARALLEL_MIN = 2_000


@njit(cache=True, inline="always")
def _mm(a: tuple, b: tuple) -> tuple:
    """Product of two 3x3 matrices given as row-major 9-tuples."""
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6],
            a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[3] + a[5] * b[6],
            a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
            a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6],
            a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


@njit(cache=True, inline="always", error_model="numpy")
def _one(aG: np.ndarray, Gn: np.ndarray, m: int, k: np.ndarray, ip2: float, ir2: float
         ) -> float:
    """Log-likelihood of particle m (see the module docstring); k (24,) holds R_anchor
    (row-major), p_anchor, R_obs^T (row-major), p_obs."""
    Ra = (k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8])
    pa = (k[9], k[10], k[11])
    RoT = (k[12], k[13], k[14], k[15], k[16], k[17], k[18], k[19], k[20])
    po = (k[21], k[22], k[23])
    # B = R_a^T; W = B R_anchor; w = B (p_anchor - p_a)
    B = (aG[m, 0, 0], aG[m, 1, 0], aG[m, 2, 0],
         aG[m, 0, 1], aG[m, 1, 1], aG[m, 2, 1],
         aG[m, 0, 2], aG[m, 1, 2], aG[m, 2, 2])
    d0 = pa[0] - aG[m, 0, 3]
    d1 = pa[1] - aG[m, 1, 3]
    d2 = pa[2] - aG[m, 2, 3]
    w0 = B[0] * d0 + B[1] * d1 + B[2] * d2
    w1 = B[3] * d0 + B[4] * d1 + B[5] * d2
    w2 = B[6] * d0 + B[7] * d1 + B[8] * d2
    W = _mm(B, Ra)
    # prediction: R_pred = R_new W, p_pred = R_new w + p_new
    Rn = (Gn[m, 0, 0], Gn[m, 0, 1], Gn[m, 0, 2],
          Gn[m, 1, 0], Gn[m, 1, 1], Gn[m, 1, 2],
          Gn[m, 2, 0], Gn[m, 2, 1], Gn[m, 2, 2])
    e0 = Rn[0] * w0 + Rn[1] * w1 + Rn[2] * w2 + Gn[m, 0, 3] - po[0]
    e1 = Rn[3] * w0 + Rn[4] * w1 + Rn[5] * w2 + Gn[m, 1, 3] - po[1]
    e2 = Rn[6] * w0 + Rn[7] * w1 + Rn[8] * w2 + Gn[m, 2, 3] - po[2]
    P = _mm(Rn, W)
    # R_rel^T = R_obs^T R_pred has the same trace and the opposite skew part
    Q = _mm(RoT, P)
    c = ((Q[0] + Q[4] + Q[8]) - 1.0) * 0.5
    if c > 1.0:
        c = 1.0
    elif c < -1.0:
        c = -1.0
    v0 = Q[7] - Q[5]
    v1 = Q[2] - Q[6]
    v2 = Q[3] - Q[1]
    s = 0.5 * math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    ang = math.atan2(s, c)
    return -0.5 * ((e0 * e0 + e1 * e1 + e2 * e2) * ip2 + ang * ang * ir2)


@njit(cache=True)
def _constants(anchor_pose: np.ndarray, obs_pose: np.ndarray) -> np.ndarray:
    """(24,): R_anchor row-major, p_anchor, R_obs^T row-major, p_obs."""
    k = np.empty(24)
    for i in range(3):
        k[9 + i] = anchor_pose[i, 3]
        k[21 + i] = obs_pose[i, 3]
        for j in range(3):
            k[3 * i + j] = anchor_pose[i, j]
            k[12 + 3 * i + j] = obs_pose[j, i]
    return k


@njit(cache=True, parallel=True, error_model="numpy")
def predict_ll_parallel(anchor_G: np.ndarray, G_new: np.ndarray, anchor_pose: np.ndarray,
                        obs_pose: np.ndarray, sigma_p: float, sigma_r: float) -> np.ndarray:
    """Eq. 9 then eq. 11 for every particle, in parallel.

    Args:
        anchor_G, G_new: (M, 4, 4) grasp_in_hand at the anchor and now (C-contiguous).
        anchor_pose, obs_pose: (4, 4) perceived POM then and now, hand frame.
        sigma_p, sigma_r: effective residual noise, m and rad.
    Returns:
        (M,) log-likelihoods.
    """
    M = anchor_G.shape[0]
    out = np.empty(M)
    k = _constants(anchor_pose, obs_pose)
    ip2 = 1.0 / (sigma_p * sigma_p)
    ir2 = 1.0 / (sigma_r * sigma_r)
    for m in prange(M):
        out[m] = _one(anchor_G, G_new, m, k, ip2, ir2)
    return out


@njit(cache=True, error_model="numpy")
def predict_ll_serial(anchor_G: np.ndarray, G_new: np.ndarray, anchor_pose: np.ndarray,
                      obs_pose: np.ndarray, sigma_p: float, sigma_r: float) -> np.ndarray:
    """As :func:`predict_ll_parallel`, on one thread (small M)."""
    M = anchor_G.shape[0]
    out = np.empty(M)
    k = _constants(anchor_pose, obs_pose)
    ip2 = 1.0 / (sigma_p * sigma_p)
    ir2 = 1.0 / (sigma_r * sigma_r)
    for m in range(M):
        out[m] = _one(anchor_G, G_new, m, k, ip2, ir2)
    return out


def predict_ll(anchor_G: np.ndarray, G_new: np.ndarray, anchor_pose: np.ndarray,
               obs_pose: np.ndarray, sigma_p: float, sigma_r: float) -> np.ndarray:
    """Dispatch on M (parallel from :data:`PARALLEL_MIN` particles on); arrays as in
    :func:`predict_ll_parallel`, float64."""
    fn = predict_ll_parallel if anchor_G.shape[0] >= PARALLEL_MIN else predict_ll_serial
    return fn(np.ascontiguousarray(anchor_G, dtype=np.float64),
              np.ascontiguousarray(G_new, dtype=np.float64),
              np.ascontiguousarray(anchor_pose, dtype=np.float64),
              np.ascontiguousarray(obs_pose, dtype=np.float64),
              float(sigma_p), float(sigma_r))


# --------------------------------------------------------------------------- weights
# Compiled helpers for the weighting that follows the likelihood (wrapped, with the
# numpy semantics documented, in handcli.estimation.resampling).


@njit(cache=True, inline="always")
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
    search, clipped to M - 1: the same indices as resampling.systematic)."""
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


# --------------------------------------------------------------------------- kernel move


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
