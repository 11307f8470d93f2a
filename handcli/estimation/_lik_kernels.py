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
NaN out, as numpy does. One compiled loop over a range of particles
(:func:`_ll_rows`), on the calling thread for small batches (tracking), split over the
cores from :data:`PARALLEL_MIN` particles on (:func:`handcli._jit.run_rows`).

Layering: only the hand-object likelihood is here; the generic weighting kernels (ESS,
tempering exponent, systematic resampling, the Liu-West move) are the SMC core's, in
:mod:`handcli.smc._kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from handcli import _jit
from handcli._jit import run_rows

# Split over the cores from this many particles on (as the Gamma kernels; measured in
# handcli.model._frame_kernels).
PARALLEL_MIN = _jit.PARALLEL_MIN


@njit(cache=True)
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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, nogil=True, error_model="numpy")
def _ll_rows(lo: int, hi: int, anchor_G: np.ndarray, G_new: np.ndarray, k: np.ndarray,
             ip2: float, ir2: float, out: np.ndarray) -> None:
    """out[lo:hi] = eq. 9 then eq. 11 for the particles lo..hi-1 (k: :func:`_constants`,
    ip2, ir2: 1 / sigma^2)."""
    for m in range(lo, hi):
        out[m] = _one(anchor_G, G_new, m, k, ip2, ir2)


def _ll(anchor_G: np.ndarray, G_new: np.ndarray, anchor_pose: np.ndarray,
        obs_pose: np.ndarray, sigma_p: float, sigma_r: float, split: bool) -> np.ndarray:
    _jit.start()
    M = anchor_G.shape[0]
    out = np.empty(M)
    k = _constants(anchor_pose, obs_pose)
    ip2 = 1.0 / (sigma_p * sigma_p)
    ir2 = 1.0 / (sigma_r * sigma_r)
    if split:
        run_rows(_ll_rows, M, anchor_G, G_new, k, ip2, ir2, out)
    else:
        _ll_rows(0, M, anchor_G, G_new, k, ip2, ir2, out)
    return out


def predict_ll_parallel(anchor_G: np.ndarray, G_new: np.ndarray, anchor_pose: np.ndarray,
                        obs_pose: np.ndarray, sigma_p: float, sigma_r: float) -> np.ndarray:
    """Eq. 9 then eq. 11 for every particle, split over the cores from
    :data:`PARALLEL_MIN` particles on.

    Args:
        anchor_G, G_new: (M, 4, 4) grasp_in_hand at the anchor and now (C-contiguous
            float64).
        anchor_pose, obs_pose: (4, 4) perceived POM then and now, hand frame.
        sigma_p, sigma_r: effective residual noise, m and rad.
    Returns:
        (M,) log-likelihoods.
    """
    return _ll(anchor_G, G_new, anchor_pose, obs_pose, sigma_p, sigma_r, True)


def predict_ll_serial(anchor_G: np.ndarray, G_new: np.ndarray, anchor_pose: np.ndarray,
                      obs_pose: np.ndarray, sigma_p: float, sigma_r: float) -> np.ndarray:
    """As :func:`predict_ll_parallel`, on the calling thread."""
    return _ll(anchor_G, G_new, anchor_pose, obs_pose, sigma_p, sigma_r, False)


def predict_ll(anchor_G: np.ndarray, G_new: np.ndarray, anchor_pose: np.ndarray,
               obs_pose: np.ndarray, sigma_p: float, sigma_r: float) -> np.ndarray:
    """:func:`predict_ll_parallel` of the arrays as float64, C-contiguous."""
    return predict_ll_parallel(np.ascontiguousarray(anchor_G, dtype=np.float64),
                               np.ascontiguousarray(G_new, dtype=np.float64),
                               np.ascontiguousarray(anchor_pose, dtype=np.float64),
                               np.ascontiguousarray(obs_pose, dtype=np.float64),
                               float(sigma_p), float(sigma_r))
