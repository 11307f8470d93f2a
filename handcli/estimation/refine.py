"""Least-squares refinement of the estimate over every observation so far.

Beyond the paper (DESIGN.md section 8): a particle set cannot resolve a likelihood
much sharper than its own spacing, so once the particles agree on a mode, the
estimate is refined by Gauss-Newton (Levenberg-Marquardt) on the same model the
filter uses. The unknown is the configuration c_0 at the first observation; the
configuration after step t is c_t = Gamma(c_{t-1}, du_t) (eq. 7), and every
observed step t contributes the whitened eq. 9 residual

    r_t = [ (p(phi_t^pred) - p(phi_t^obs)) / sigma_p ;  log(R_t^obs^T R_t^pred) / sigma_r ],
    phi_t^pred = G(c_t) inv(G(c_a)) phi_a^obs,

with a the previous observed step (the anchor) and sigmas the effective ones of
:func:`~handcli.estimation.likelihood.effective_sigmas`; the tendon prior adds
(r_p th_p + r_d th_d - r_m u_0) / (r_d slack) per finger. The Laplace approximation
(J^T J)^-1 at the optimum, carried to c_T by dc_T/dc_0, is the estimate's covariance.
Jacobians are central finite differences through Gamma, batched (all 2 d_c
perturbations in one Gamma call per step).

The residuals of consecutive steps share the anchor's noise; like the filter, the
refinement treats them as independent (the effective sigmas account for the
variance, not the correlation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from handcli.estimation.likelihood import Observation, effective_sigmas
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.model.motion import gamma
from handcli.model.se3 import rotvec_from_matrix

Array = NDArray[np.float64]


@dataclass
class History:
    """Everything the estimator has seen: the first perceived POM and, per step, the
    motor move and the observation (None for a predict-only step)."""

    initial: Observation
    du: list[Array]
    obs: list[Observation | None]

    @property
    def steps(self) -> int:
        return len(self.du)


@dataclass
class Refined:
    """Result of :func:`refine`: c_T (2F,), its covariance (2F, 2F), c_0, the cost."""

    c: Array
    cov: Array
    c0: Array
    cost: float
    ok: bool

    @property
    def std(self) -> Array:
        return np.sqrt(np.maximum(np.diag(self.cov), 0.0))


def replay_backward(hand: HandModel, c_T: Array, du: list[Array]) -> tuple[Array, bool]:
    """c_0 from c_T by undoing the moves (Gamma with -du, the same continuous branch)."""
    c = np.asarray(c_T, dtype=float)[None]
    for d in reversed(du):
        c, failed = gamma(hand, c, -np.asarray(d))
        if failed[0]:
            return c[0], False
    return c[0], True


def _residuals(hand: HandModel, hist: History, c0: Array, sigma_p: float, sigma_r: float,
               prior_u: Array | None, slack: float) -> tuple[Array, Array, Array]:
    """Whitened residuals for a batch of c_0 (B, 2F) -> (B, R), plus c_T (B, 2F) and a
    failure mask (B,)."""
    c = np.array(c0, dtype=float)
    B = len(c)
    failed = np.zeros(B, dtype=bool)
    G_anchor = grasp_frames_of(hand, c)
    anchor = hist.initial
    res = []
    for du, obs in zip(hist.du, hist.obs, strict=True):
        c, f = gamma(hand, c, du)
        failed |= f
        if obs is None:
            continue
        G = grasp_frames_of(hand, c)
        pred = G @ np.linalg.inv(G_anchor) @ anchor.pose
        sp, sr = effective_sigmas(sigma_p, sigma_r, obs.frames, anchor.frames)
        dp = (pred[:, :3, 3] - obs.pose[:3, 3]) / sp
        dr = rotvec_from_matrix(np.swapaxes(obs.pose[:3, :3], -1, -2)[None] @ pred[:, :3, :3])
        res += [dp, dr / sr]
        G_anchor, anchor = G, obs
    if prior_u is not None:
        th = np.asarray(c0, dtype=float)
        tendon = hand.r_p * th[:, 0::2] + hand.r_d * th[:, 1::2] - hand.r_m * prior_u
        res.append(tendon / (hand.r_d * slack))
    r = np.concatenate(res, axis=1) if res else np.zeros((B, 0))
    return r, c, failed


def refine(hand: HandModel, hist: History, c_T_guess: Array, sigma_p: float, sigma_r: float,
           prior_u: Array | None = None, slack: float = 0.05, max_iter: int = 15,
           eps: float = 1e-6) -> Refined:
    """Levenberg-Marquardt on c_0 over the whole history; see the module docstring.

    Args:
        c_T_guess: (2F,) current estimate (e.g. the particle mean), rad.
        prior_u: (F,) absolute motor positions at step 0 for the tendon prior, or None.
    """
    d = hand.d_c
    c0, ok = replay_backward(hand, c_T_guess, hist.du)
    if not ok:
        return Refined(np.asarray(c_T_guess, float), np.full((d, d), np.inf), c0, np.inf, False)
    E = np.eye(d) * eps

    def evaluate(x: Array) -> tuple[Array, Array, Array, Array, bool]:
        batch = np.concatenate([x[None], x + E, x - E])
        r, cT, failed = _residuals(hand, hist, batch, sigma_p, sigma_r, prior_u, slack)
        if failed.any():
            return r[0], np.zeros((r.shape[1], d)), cT[0], np.zeros((d, d)), False
        J = ((r[1 : d + 1] - r[d + 1 :]) / (2 * eps)).T               # (R, d)
        A = ((cT[1 : d + 1] - cT[d + 1 :]) / (2 * eps)).T             # dc_T / dc_0
        return r[0], J, cT[0], A, True

    r, J, cT, A, good = evaluate(c0)
    if not good:
        return Refined(np.asarray(c_T_guess, float), np.full((d, d), np.inf), c0, np.inf, False)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(max_iter):
        H = J.T @ J
        g = J.T @ r
        step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), -g)
        r2, J2, cT2, A2, good2 = evaluate(c0 + step)
        cost2 = float(r2 @ r2) if good2 else np.inf
        if cost2 < cost:
            c0, r, J, cT, A = c0 + step, r2, J2, cT2, A2
            done = cost - cost2 < 1e-10 * max(cost, 1.0) and np.max(np.abs(step)) < 1e-7
            cost = cost2
            lam = max(lam / 10, 1e-9)
            if done:
                break
        else:
            lam *= 10
            if lam > 1e8:
                break
    H = J.T @ J
    try:
        cov0 = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        cov0 = np.full((d, d), np.inf)
    return Refined(cT, A @ cov0 @ A.T, c0, cost, bool(np.all(np.isfinite(cov0))))
