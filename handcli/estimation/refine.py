"""Least-squares refinement of the estimate over every observation so far.

Beyond the paper (docs/estimator.md, the reported estimate): a particle set cannot
resolve a likelihood much sharper than its own spacing, so once the particles agree on
a mode, the estimate is refined by Gauss-Newton (Levenberg-Marquardt) on the model of eq. 8-9
written for all observations at once (the same model as the Cramer-Rao bound of
:mod:`handcli.estimation.crlb`): the POM is fixed in the grasp frame (eq. 6), at an
unknown pose psi, so the perceived pose at step t is z_t = G(c_t) psi + noise with
c_t = Gamma(c_{t-1}, du_t) (eq. 7). The unknowns are the configuration c_0 at the first
observation and psi (6); every observation, the first included, contributes

    r_t = [ (p(G(c_t) psi) - p(z_t)) / s_p ;  log(R(z_t)^T R(G(c_t) psi)) / s_r ],

with s = sigma / sqrt(K_t) for K_t averaged frames, and the tendon prior adds
(r_p th_p + r_d th_d - r_m u_0) / (r_d slack) per finger. Unlike eq. 9 from the
perceived previous pose, each frame's noise enters once, so no information is lost
to the anchor's noise. The Laplace approximation (J^T J)^-1 at the optimum, carried
to c_T by L = dc_T/d(c_0, psi, theta) (psi, and the hand's parameters theta when they
are fitted, marginalised), L (J^T J)^-1 L^T, is the estimate's covariance. The
camera-to-hand calibration may be fitted as well: its error enters as
z_t = E G(c_t) psi, E = C exp(dcam) C^-1 with C the (reported) camera pose in the hand
frame and dcam the camera's pose error in its own frame, under the calibration's prior
(:func:`camera_error_pose`), and is marginalised the same way.
Jacobians are central finite differences through Gamma, batched (all perturbations
in one Gamma call per step, those of the hand's parameters too: one hand per
perturbation, :func:`handcli.model.motion.gamma_hands`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np
from numpy.typing import NDArray

from handcli.estimation.likelihood import Observation
from handcli.estimation.lm import Evaluation, levenberg_marquardt
from handcli.estimation.pose_residual import pose_of_offset, pose_residuals, psi_of
from handcli.model.compliance import MAX_TIP_FORCE, stretch_band
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.model.motion import DEFAULT_OPTIONS, HandRows, gamma, gamma_hands
from handcli.model.se3 import inv, pose_error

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


FIT_GATE = 10.0
"""Largest cost per residual (the whitened residuals' mean square) at which a
refinement is believed. Its noise model gives about 1; with the default mismatch the
fits of Table 1 (T42, 20 seeds per object, 518 refinements) reach 2.6 at most, while
the fits that had left the particles' mode (0.14-0.88 rad away, a history the fixed-psi
model of eq. 6 cannot explain) cost 4,000-20,000 per residual."""


def fit_limit(n_residuals: int, level: float) -> float:
    """The largest cost per residual at which a fit whose model holds is believed at
    ``level``: the ``level`` quantile of chi-square with ``n_residuals`` degrees of
    freedom, over ``n_residuals`` (inf for level 1 or no residuals). The whitened
    residuals of a model that holds are unit normal, so their sum of squares is
    chi-square; the parameters fitted lower it, so the test is conservative.

    The quantile is Wilson and Hilferty's, chi2_q / n = (1 - h + z sqrt(h))^3 with
    h = 2 / (9 n) and z the normal quantile: within 2 % of the exact one from 6
    residuals on (levels 0.5-0.9999; tests/test_refinement_status.py holds it to
    scipy's), and it needs no scipy.stats, whose import costs the command line half a
    second."""
    if level >= 1.0 or n_residuals <= 0:
        return float("inf")
    h = 2.0 / (9.0 * n_residuals)
    return (1.0 - h + NormalDist().inv_cdf(level) * math.sqrt(h)) ** 3


@dataclass
class Refined:
    """Result of :func:`refine`: c_T (2F,), its covariance (2F, 2F), c_0, the cost
    (sum of squared whitened residuals) and the number of residuals; when ``ok`` is
    False, ``reason`` says why (one line, e.g. which move's Gamma failed and why)."""

    c: Array
    cov: Array
    c0: Array
    cost: float
    ok: bool
    n_residuals: int = 0
    info: Array | None = None   # (n, n) J^T J at the optimum over (c_0, dpsi, theta, dcam)
    dcT_dc0: Array | None = None  # (2F, 2F) dc_T / dc_0 at the optimum
    psi0: Array | None = None   # (4, 4) the POM in the grasp frame the fit started from
    dpsi: Array | None = None   # (6,) the fitted offset: psi = psi0 [exp(dpsi[3:]), dpsi[:3]]
    #                             (with the drift, the walk's last: psi_T)
    theta: Array | None = None  # (P,) fitted hand parameters (with_model, then the log
    #                             transmission when fitted), else (0,)
    n_gain: int = 0             # 1 when theta's last entry is the log transmission
    dcT_dtheta: Array | None = None  # (2F, P) dc_T / dtheta at the optimum
    reason: str = ""            # why the refinement failed (ok False), else ""
    dcam: Array | None = None   # (Q,) fitted camera-to-hand error (Q = 6), else (0,)
    hand: HandModel | None = None  # the hand the fit started from (theta applies to it)
    camera: Array | None = None  # (4, 4) the camera pose dcam is taken in (None: the hand
    #                              frame), see camera_error_pose
    drift: tuple[float, float] | None = None  # the POM's drift in the grasp the fit took
    #                              (kappa_p, kappa_r), see drift_weights; None: eq. 6

    @property
    def std(self) -> Array:
        return np.sqrt(np.maximum(np.diag(self.cov), 0.0))

    @property
    def psi(self) -> Array | None:
        """(4, 4) the fitted POM pose in the grasp frame (eq. 6)."""
        if self.psi0 is None or self.dpsi is None:
            return None
        return psi_of(self.psi0, self.dpsi[None])[0]

    def transmission(self) -> tuple[float, float] | None:
        """The fitted transmission and the std of its log (marginal, from (J^T J)^-1),
        or None when the fit did not estimate it."""
        if not self.n_gain or self.theta is None or self.hand is None or self.info is None:
            return None
        k = self.hand.d_c + 6 + len(self.theta) - 1
        try:
            var = float(np.linalg.inv(self.info)[k, k])
        except np.linalg.LinAlgError:
            var = float("inf")
        value = float(np.mean(self.hand.transmission) * np.exp(self.theta[-1]))
        return value, float(np.sqrt(max(var, 0.0)))

    @property
    def cost_per_residual(self) -> float:
        """The residuals' mean square (about 1 when the model explains the data)."""
        return self.cost / self.n_residuals if self.n_residuals > 0 else float("inf")

    @property
    def fits(self) -> bool:
        """ok, and the cost is one the noise model can explain (:data:`FIT_GATE`)."""
        return self.ok and bool(np.isfinite(self.cost)) and \
            self.cost_per_residual <= FIT_GATE


def replay_backward(hand: HandModel, c_T: Array, du: list[Array]) -> tuple[Array, bool]:
    """c_0 from c_T by undoing the moves (Gamma with -du, the same continuous branch)."""
    c, failed_at = _replay(hand, c_T, du)
    return c, failed_at is None


def _replay(hand: HandModel, c_T: Array, du: list[Array]) -> tuple[Array, int | None]:
    """:func:`replay_backward`, and the index of the move whose undoing failed (None)."""
    c = np.asarray(c_T, dtype=float)[None]
    for k in range(len(du) - 1, -1, -1):
        c_new, failed = gamma(hand, c, -np.asarray(du[k]))
        if failed[0]:
            return c[0], k
        c = c_new
    return c[0], None


def gamma_failure(hand: HandModel, c: Array, du: Array) -> str:
    """Why Gamma (eq. 7) fails from configuration c (2F,) for the move du (F,): the joint
    (name, the angle it would reach, its limit) when only the joint limits stop it,
    else that the grasp would break."""
    c = np.asarray(c, dtype=float)
    relaxed = dataclasses.replace(DEFAULT_OPTIONS, limit_slack=np.inf)
    c_new, failed = gamma(hand, c[None], np.asarray(du, dtype=float), relaxed)
    if failed[0]:
        return ("the grasp would break (Gamma singular, not converging or jumping "
                "branch)")
    lo = np.tile(hand.limits[:, 0], hand.n_fingers)
    hi = np.tile(hand.limits[:, 1], hand.n_fingers)
    over = np.maximum(lo - c_new[0], c_new[0] - hi)
    j = int(np.argmax(over))
    if over[j] > 0:
        bound = lo[j] if c_new[0, j] < lo[j] else hi[j]
        return (f"{hand.joint_names[j]} would reach {c_new[0, j]:.4f} rad, beyond its "
                f"joint limit {bound:g} rad (from {c[j]:.4f})")
    # the move ends inside the limits: its path leaves them on the way (Gamma follows
    # the path in parts, each checked), or something else stops it
    parts = max(DEFAULT_OPTIONS.substeps, 1)
    x, worst = c[None].copy(), (0.0, -1, 0.0)
    for _ in range(parts):
        x, f = gamma(hand, x, np.asarray(du, dtype=float) / parts, relaxed)
        if f[0]:
            break
        o = np.maximum(lo - x[0], x[0] - hi)
        k = int(np.argmax(o))
        if o[k] > worst[0]:
            worst = (float(o[k]), k, float(x[0, k]))
    if worst[1] < 0:
        return "Gamma fails there, though neither its path nor its end leaves the limits"
    _, k, v = worst
    bound = lo[k] if v < lo[k] else hi[k]
    return (f"{hand.joint_names[k]} would pass {v:.4f} rad on the way, beyond its joint "
            f"limit {bound:g} rad (from {c[k]:.4f}; the move ends inside the limits)")


def _trajectory_failure(hand: HandModel, hist: History, c0: Array) -> str:
    """Where and why the trajectories from the rows of c0 (B, 2F) first fail Gamma."""
    c = np.asarray(c0, dtype=float)
    for k, du in enumerate(hist.du):
        c_new, failed = gamma(hand, c, du)
        if failed.any():
            i = int(np.flatnonzero(failed)[0])
            return f"move {k + 1} of {hist.steps}: {gamma_failure(hand, c[i], du)}"
        c = c_new
    return ("a hand whose parameters are moved by the finite-difference step (the "
            "nominal hand follows every move)")


def _trajectory(hand: HandModel, hist: History, c0: Array
                ) -> tuple[list[Array], Array, Array]:
    """The grasp frames at every observation of the history from the rows of c0 (B, 2F):
    a list of (B, 4, 4), the initial observation's first and one per observed step
    (eq. 5, c_t = Gamma(c_{t-1}, du_t) by eq. 7), plus c_T (B, 2F) and a failure mask
    (B,)."""
    c = np.array(c0, dtype=float)
    failed = np.zeros(len(c), dtype=bool)
    frames = [grasp_frames_of(hand, c)]
    for du, obs in zip(hist.du, hist.obs, strict=True):
        c, f = gamma(hand, c, du)
        failed |= f
        if obs is not None:
            frames.append(grasp_frames_of(hand, c))
    return frames, c, failed


def _trajectories(hands: list[HandModel], counts: list[int], hist: History, c0: Array
                  ) -> tuple[list[Array], Array, Array]:
    """:func:`_trajectory` of several hands at once: the first counts[0] rows of c0
    (B, 2F) under hands[0], the next counts[1] under hands[1], and so on; the same
    frames, c_T and failure mask, bit for bit, as :func:`_trajectory` of each hand on
    its rows, stacked. Gamma runs for every hand in one batch (:func:`gamma_hands`),
    the grasp frames (eq. 5) per hand."""
    if len(hands) == 1:
        return _trajectory(hands[0], hist, c0)
    c = np.array(c0, dtype=float)
    failed = np.zeros(len(c), dtype=bool)
    rows = HandRows(hands, counts)
    bounds = rows.starts.tolist()
    groups = [(h, a, b) for h, a, b in zip(hands, bounds[:-1], bounds[1:], strict=True)
              if b > a]

    def frames_of(c: Array) -> Array:
        return np.concatenate([grasp_frames_of(h, c[a:b]) for h, a, b in groups])

    frames = [frames_of(c)]
    for du, obs in zip(hist.du, hist.obs, strict=True):
        c, f = gamma_hands(rows, c, du)
        failed |= f
        if obs is not None:
            frames.append(frames_of(c))
    return frames, c, failed


def _observations(hist: History) -> list[Observation]:
    """The history's observations in the order of :func:`_trajectory`'s frames."""
    return [hist.initial] + [o for o in hist.obs if o is not None]


def camera_error_pose(dcam: Array, camera: Array | None) -> Array:
    """The camera-to-hand calibration's error E (B, 4, 4) in the hand frame, for errors
    dcam (B, 6) = [translation (m), rotation vector (rad)] of the camera's pose in its own
    frame: E = C exp(dcam) C^-1 with C = ``camera`` (4, 4), the reported camera pose in
    the hand frame; a perceived pose in the hand frame is then E times the true one.

    A calibration error is an error of the camera's pose: a rotation of 0.5 degree about
    the camera 0.3 m away moves the object, in the hand frame, by 2.6 mm. Taken as a
    rigid motion in the hand frame (``camera`` None: E = exp(dcam)), the same prior
    would allow that rotation only about the hand's origin."""
    T = pose_of_offset(np.asarray(dcam, dtype=float))
    if camera is None:
        return T
    C = np.asarray(camera, dtype=float)
    return C[None] @ T @ inv(C)[None]


def _pose_rows(frames: list[Array], observed: list[Observation], psi: Array, cam: Array,
               sigma_p: float, sigma_r: float) -> Array:
    """The whitened pose residuals (B, 6 K) of the module docstring at K observations:
    z_t = E G(c_t) psi against the perceived poses, with E = exp(dcam) the error of
    the camera-to-hand transform (the identity when it is not fitted). frames: K arrays
    (B, 4, 4) (or (1, 4, 4) shared); psi and cam: (4, 4) or (B, 4, 4) broadcast."""
    res = []
    for G, obs in zip(frames, observed, strict=True):
        k = np.sqrt(max(obs.frames, 1))
        res.append(pose_residuals(cam @ G @ psi, obs.pose[None], k / sigma_p, k / sigma_r))
    return np.concatenate(res, axis=1)


@dataclass(frozen=True)
class DriftFilter:
    """The Kalman filter of :func:`drift_weights` as linear maps of the measurements
    y (K, 6): W (K - 1, K) gives the whitened innovations, a (K,) the last mean
    (psi_T's offset from psi0), P its variance; _p for the position axes, _r for the
    rotation axes."""

    W_p: Array
    W_r: Array
    a_p: Array
    a_r: Array
    P_p: float
    P_r: float


def drift_weights(observed: list[Observation], sigma_p: float, sigma_r: float,
                  drift: tuple[float, float]) -> DriftFilter:
    """The Kalman filter of the POM drifting in the grasp frame, as two linear maps.

    The drift model: the POM's pose in the grasp frame is no longer one psi (eq. 6) but
    a random walk psi_t = psi_{t-1} exp(w_t), each axis of w_t of variance
    (kappa_p |dp_t|)^2 in position and (kappa_r |dth_t|)^2 in rotation, for the
    perceived POM's move (dp_t m, dth_t rad) between observations t-1 and t; each
    observation measures psi_t with the tag noise sigma^2 / K_t per axis. With a
    diffuse start, the scalar Kalman filter of one axis turns the K measurements y into
    the K - 1 whitened innovations W y (the first measurement only starts the filter):
    their sum of squares is the walk's marginal fit, the constant psi minimised out when
    kappa is 0. The variances do not depend on y, so W does not either.

    Args:
        observed: the K observations (poses (4, 4), frames).
        drift: (kappa_p, kappa_r), m per m moved and rad per rad turned.
    """
    K = len(observed)
    poses = np.array([o.pose for o in observed])
    moved_p, moved_r = pose_error(poses[1:], poses[:-1])                          # (K-1,)
    frames = np.array([max(o.frames, 1) for o in observed], dtype=float)
    out: list[tuple[Array, Array, float]] = []
    for sigma, kappa, moved in ((sigma_p, drift[0], moved_p), (sigma_r, drift[1], moved_r)):
        R = sigma**2 / frames                                  # measurement variances
        W = np.zeros((K - 1, K))
        a = np.zeros(K)                                        # the mean, as weights of y
        a[0], P = 1.0, R[0]
        for t in range(1, K):
            Pm = P + (kappa * moved[t - 1]) ** 2               # predict: the walk's step
            S = Pm + R[t]
            e = -a
            e[t] += 1.0                                        # innovation y_t - mean
            W[t - 1] = e / np.sqrt(S)
            gain = Pm / S
            a = a + gain * e
            P = (1.0 - gain) * Pm
        out.append((W, a, float(P)))
    (W_p, a_p, P_p), (W_r, a_r, P_r) = out
    return DriftFilter(W_p, W_r, a_p, a_r, P_p, P_r)


def _drift_measurements(frames: list[Array], observed: list[Observation], psi0: Array,
                        cam: Array) -> Array:
    """Each observation's measurement y_t (B, K, 6) of the POM in the grasp frame,
    linearised at psi0 on the right (psi_t = psi0 exp(y_t)), for the grasp frames of K
    observations (K arrays (B, 4, 4) or (1, 4, 4)) and the camera error cam:
    y_t = [-R^T (p(E G_t psi0) - p(z_t)), -log(R(z_t)^T R(E G_t psi0))] with R the
    rotation of E G_t psi0 (the position part exact, the rotation part to first order)."""
    preds = [cam @ G @ psi0 for G in frames]
    B = max(len(p) for p in preds)
    y = np.empty((B, len(frames), 6))
    for t, (pred, obs) in enumerate(zip(preds, observed, strict=True)):
        a = pose_residuals(pred, obs.pose[None], 1.0, 1.0)                 # (B', 6)
        y[:, t, :3] = -np.einsum("bji,bj->bi", pred[:, :3, :3], a[:, :3])
        y[:, t, 3:] = -a[:, 3:]
    return y


def _drift_rows(y: Array, kf: DriftFilter) -> Array:
    """The whitened innovations (B, 6 (K - 1)) of the drift model (:func:`drift_weights`)
    of the measurements y (B, K, 6) of :func:`_drift_measurements`: W y per axis."""
    rp = np.einsum("st,btj->bsj", kf.W_p, y[:, :, :3])
    rr = np.einsum("st,btj->bsj", kf.W_r, y[:, :, 3:])
    return np.concatenate([rp, rr], axis=2).reshape(len(y), -1)


def _drift_last(y: Array, kf: DriftFilter) -> Array:
    """The drift filter's last mean (B, 6) for the measurements y (B, K, 6):
    psi_T = psi0 exp(m_T)."""
    return np.concatenate([np.einsum("t,btj->bj", kf.a_p, y[:, :, :3]),
                           np.einsum("t,btj->bj", kf.a_r, y[:, :, 3:])], axis=1)


def _tendon_rows(hand: HandModel, c0: Array, prior_u: Array, slack: float,
                 stretch_max: float = 0.0) -> Array:
    """The tendon prior's residuals (B, F) at c_0 (B, 2F): (r_p th_p + r_d th_d - r_m u_0)
    / (r_d slack) per finger (eq. 16-18); with an elastic tendon only the part outside
    the stretch band of eq. C5, and with ``stretch_max`` (m) only the part outside a
    stretch in [0, stretch_max] (the tendon prior's band)."""
    tendon = hand.r_p * c0[:, 0::2] + hand.r_d * c0[:, 1::2] - hand.r_m * prior_u
    if stretch_max > 0 and not np.isfinite(hand.tendon_stiffness):
        tendon = tendon + np.clip(-tendon, 0.0, stretch_max)
    if np.isfinite(hand.tendon_stiffness):
        lo, hi = stretch_band(hand, c0, hand.tendon_stiffness, MAX_TIP_FORCE,
                              hand.spring_scale)
        tendon = tendon + np.clip(-tendon, lo, hi)
    return tendon / (hand.r_d * slack)


def _residuals(hand: HandModel, hist: History, x: Array, psi0: Array, sigma_p: float,
               sigma_r: float, prior_u: Array | None, slack: float,
               cam: Array | None = None) -> tuple[Array, Array, Array]:
    """Whitened residuals for a batch of parameters x = [c_0 (2F), dpsi (6)] (B, 2F+6)
    -> (B, R), plus c_T (B, 2F) and a failure mask (B,). psi = psi0 exp(dpsi), dpsi =
    [position offset (m), rotation vector (rad)] in the grasp frame; ``cam`` (4, 4) the
    camera-to-hand error E of :func:`_pose_rows` (None: exact)."""
    d = hand.d_c
    frames, cT, failed = _trajectory(hand, hist, x[:, :d])
    E = np.eye(4) if cam is None else cam
    r = _pose_rows(frames, _observations(hist), psi_of(psi0, x[:, d:]), E, sigma_p,
                   sigma_r)
    if prior_u is not None:
        r = np.concatenate([r, _tendon_rows(hand, x[:, :d], prior_u, slack)], axis=1)
    return r, cT, failed


def model_parameters(hand: HandModel, contact_prior: float = 0.001,
                     pulley_prior: float = 0.03, per_finger: bool = False
                     ) -> tuple[list[str], Array]:
    """The uncertain hand parameters that :func:`refine` can estimate with the grasp:
    names and prior standard deviations (P,).

    log r_m and log r_p (r_d fixes the scale: eq. 18 only depends on the ratios),
    prior ``pulley_prior`` (relative), one pair for the hand or, ``per_finger``, one
    per finger (F pairs: every finger's pulleys are machined and strung apart); every
    finger's contact point in its distal frame [along, inward], prior
    ``contact_prior`` (m): where the object touches a round fingertip is known to a
    few mm at best; and, with two fingers (the springs settle a free direction),
    log k_d, prior 20 %, for the hand or per finger.
    """
    fingers = list(hand.finger_names)
    pre = [f"{f}_" for f in fingers] if per_finger else [""]
    names = [f"{p}log_r_m" for p in pre] + [f"{p}log_r_p" for p in pre]
    std = [pulley_prior] * (2 * len(pre))
    for f in fingers:
        names += [f"{f}_contact_along", f"{f}_contact_inward"]
        std += [contact_prior, contact_prior]
    if hand.n_fingers == 2:
        names += [f"{p}log_k_d" for p in pre]
        std += [0.2] * len(pre)
    return names, np.array(std)


def hand_with(hand: HandModel, theta: Array) -> HandModel:
    """The hand with parameters theta (see :func:`model_parameters`, per hand or per
    finger: told apart by theta's length) applied."""
    F = hand.n_fingers
    theta = np.asarray(theta, dtype=float)
    k = F if len(theta) == (5 * F if F == 2 else 4 * F) else 1   # per finger: F each

    def factor(v: Array) -> float | Array:      # exp of a log parameter, per hand or finger
        return float(np.exp(v[0])) if k == 1 else np.exp(v)

    out = hand.replace(r_m=hand.r_m * factor(theta[:k]),
                       r_p=hand.r_p * factor(theta[k : 2 * k]),
                       contact_st=hand.contact_st +
                       np.asarray(theta[2 * k : 2 * k + 2 * F]).reshape(F, 2))
    if F == 2:
        out = out.replace(k_d=hand.k_d * factor(theta[2 * k + 2 * F :]))
    return out


def hand_of(hand: HandModel, theta: Array, n_gain: int = 0) -> HandModel:
    """The hand with a fit's parameters theta applied: :func:`hand_with` for the
    parameters of :func:`model_parameters`, and with ``n_gain`` (1) the last entry the
    log of a factor on the hand's transmission (the tendon's take-up per move)."""
    theta = np.asarray(theta, dtype=float)
    k = len(theta) - n_gain
    h = hand_with(hand, theta[:k]) if k else hand
    if n_gain:
        h = h.replace(transmission=h.transmission * float(np.exp(theta[k])))
    return h


def refine(hand: HandModel, hist: History, c_T_guess: Array, sigma_p: float, sigma_r: float,
           prior_u: Array | None = None, slack: float = 0.05, max_iter: int = 15,
           eps: float = 1e-6, with_model: bool = False, contact_prior: float = 0.001,
           pulley_prior: float = 0.03, c0_guess: Array | None = None,
           camera_prior: tuple[float, float] | None = None,
           per_finger: bool = False, transmission_prior: float | None = None,
           stretch_max: float = 0.0, camera: Array | None = None,
           drift: tuple[float, float] | None = None) -> Refined:
    """Levenberg-Marquardt on c_0 over the whole history; see the module docstring.

    Args:
        c_T_guess: (2F,) current estimate (e.g. the particle mean), rad.
        prior_u: (F,) absolute motor positions at step 0 for the tendon prior, or None.
        with_model: also estimate the uncertain hand parameters of
            :func:`model_parameters` (pulley ratios, contact points) under their priors
            (``contact_prior`` m, ``pulley_prior`` relative; ``per_finger``: the
            pulley ratios, and two fingers' springs, per finger);
            the reported covariance then includes their uncertainty.
        c0_guess: (2F,) a start for c_0 (e.g. the previous step's fitted c_0), used when
            undoing the moves from ``c_T_guess`` fails: the particles' mean of a hand
            near a joint limit can lie where no past under the model leads.
        camera_prior: (position m, rotation rad) std of the camera-to-hand calibration:
            also estimate its error E (6 parameters, z_t = E G(c_t) psi, under this
            prior), marginalised in the covariance; None: the calibration is exact.
        camera: (4, 4) the reported camera pose in the hand frame, the frame in which
            that error is taken (:func:`camera_error_pose`); None: the hand frame.
        stretch_max: the tendon prior's stretch band, m (``filter.tendon_stretch_max``).
        transmission_prior: std of the log of the hand's transmission (the tendon's
            take-up per move, ``hand.transmission`` the prior's centre): also estimate
            it, marginalised in the covariance; None: the hand's is exact.
        drift: (kappa_p, kappa_r), m per m and rad per rad of the POM's perceived move:
            the POM drifts in the grasp frame as a random walk of that size per step
            (:func:`drift_weights`) instead of sitting at one psi (eq. 6), and the walk
            is marginalised by its Kalman filter; None or (0, 0): eq. 6.
    """
    d = hand.d_c
    c0, failed_at = _replay(hand, c_T_guess, hist.du)
    if failed_at is not None and c0_guess is not None:
        c0, failed_at = np.asarray(c0_guess, dtype=float).copy(), None
    if failed_at is not None:
        # the estimate's own past does not exist under the model: undoing the moves from
        # it leaves the joint limits (a joint near its limit) or breaks the grasp
        why = gamma_failure(hand, c0, -np.asarray(hist.du[failed_at]))
        return Refined(np.asarray(c_T_guess, float), np.full((d, d), np.inf), c0, np.inf,
                       False, reason=f"undoing move {failed_at + 1} of {hist.steps} from the "
                       f"particles' mean: {why}")

    psi0 = inv(grasp_frames_of(hand, c0[None])[0]) @ hist.initial.pose
    observed = _observations(hist)
    kf = drift_weights(observed, sigma_p, sigma_r, drift) \
        if drift is not None and max(drift) > 0 and len(observed) > 1 else None
    npsi = 0 if kf is not None else 6            # the walk is marginalised, not fitted
    n_pose = 6 * (len(observed) - (npsi == 0))   # pose rows: one per observation (or step)
    n = d + npsi
    E = np.eye(d) * eps
    D = np.eye(6) * eps
    prior_std = model_parameters(hand, contact_prior, pulley_prior, per_finger)[1] \
        if with_model else np.zeros(0)
    n_gain = int(transmission_prior is not None)
    if n_gain:
        prior_std = np.append(prior_std, transmission_prior)
    P = len(prior_std)
    cam_std = np.zeros(0) if camera_prior is None else \
        np.repeat(np.asarray(camera_prior, dtype=float), 3)
    Q = len(cam_std)
    both = np.concatenate([D, -D])

    def pose_rows(frames: list[Array], psi: Array, cam: Array) -> tuple[Array, Array | None]:
        """The pose rows, and with the drift the walk's last mean m_T (B, 6) from the
        same measurements (None without it)."""
        if kf is not None:
            y = _drift_measurements(frames, observed, psi0, cam)
            return _drift_rows(y, kf), _drift_last(y, kf)
        return _pose_rows(frames, observed, psi, cam, sigma_p, sigma_r), None

    def evaluate(x: Array) -> Evaluation[tuple[Any, ...]] | None:
        """r, J and (c_T (2F,), dc_T/dc_0 (2F, 2F), dc_T/dtheta (2F, P), and with the
        drift the walk's last mean m_T (6,) and its Jacobian (6, 2F + P + Q), else None,
        None) at x, or None where Gamma fails (at x or a finite-difference neighbour).

        One batch of trajectories: c_0 = x's and its 2d neighbours on the hand of
        theta, then x's c_0 on the hands of theta +- eps along each of the P
        parameters (rows 2d+1+2j and 2d+2+2j), every row seeing the same psi and
        camera."""
        theta, dcam = x[n : n + P], x[n + P :]
        h = hand_of(hand, theta, n_gain) if P else hand
        rows = np.concatenate([x[:d][None], x[:d] + E, x[:d] - E])       # (2d+1, d)
        hands = [h]
        for j in range(P):
            e = np.zeros(P)
            e[j] = eps
            hands += [hand_of(hand, theta + e, n_gain), hand_of(hand, theta - e, n_gain)]
        counts = [len(rows)] + [1] * (2 * P)
        c0s = np.concatenate([rows, np.repeat(x[None, :d], 2 * P, axis=0)])
        frames, cT, failed = _trajectories(hands, counts, hist, c0s)
        psi = psi_of(psi0, x[d:n][None])[0] if npsi else psi0
        cam = camera_error_pose(dcam[None], camera)[0] if Q else np.eye(4)
        r, mT = pose_rows(frames, psi, cam)
        if prior_u is not None:
            tendon = [_tendon_rows(h, rows, prior_u, slack, stretch_max)] + [
                _tendon_rows(hj, x[None, :d], prior_u, slack, stretch_max)
                for hj in hands[1:]]
            r = np.concatenate([r, np.concatenate(tendon)], axis=1)
        m = len(rows)                         # the rows of the hand's parameters follow
        base = [f[:1] for f in frames]        # the trajectory of x itself
        cols = [((r[1 : d + 1] - r[d + 1 : m]) / (2 * eps)).T]          # (R, d) on c_0
        extra = r.shape[1] - n_pose           # the tendon rows, which psi does not move
        if npsi:
            rp = _pose_rows(base, observed, psi_of(psi0, x[d:n] + both), cam, sigma_p,
                            sigma_r)
            cols.append(np.pad(((rp[:6] - rp[6:]) / (2 * eps)).T, ((0, extra), (0, 0))))
        Th = np.zeros((d, P))                                            # dc_T / dtheta
        for j in range(P):
            plus, minus = m + 2 * j, m + 2 * j + 1
            cols.append(((r[plus] - r[minus]) / (2 * eps))[:, None])
            Th[:, j] = (cT[plus] - cT[minus]) / (2 * eps)
        mc = None
        if Q:
            rc, mc = pose_rows(base, psi, camera_error_pose(dcam + both, camera))
            cols.append(np.pad(((rc[:6] - rc[6:]) / (2 * eps)).T, ((0, extra), (0, 0))))
        m_last = J_last = None
        if mT is not None:   # the walk's last mean m_T (6,), its Jacobian (6, d + P + Q)
            jl = [((mT[1 : d + 1] - mT[d + 1 : m]) / (2 * eps)).T]
            jl += [((mT[m + 2 * j] - mT[m + 2 * j + 1]) / (2 * eps))[:, None]
                   for j in range(P)]
            if mc is not None:
                jl.append(((mc[:6] - mc[6:]) / (2 * eps)).T)
            m_last, J_last = mT[0], np.concatenate(jl, axis=1)
        if failed.any():
            return None
        J = np.concatenate(cols, axis=1)
        r0 = r[0]
        if P + Q:  # the Gaussian priors of the hand's parameters and the calibration
            std = np.concatenate([prior_std, cam_std])
            r0 = np.concatenate([r0, x[n:] / std])
            J = np.concatenate([J, np.concatenate([np.zeros((P + Q, n)), np.diag(1 / std)],
                                                  axis=1)])
        A = ((cT[1 : d + 1] - cT[d + 1 : m]) / (2 * eps)).T             # dc_T / dc_0
        return Evaluation(r0, J, (cT[0], A, Th, m_last, J_last))

    x0 = np.concatenate([c0, np.zeros(npsi + P + Q)])
    first = evaluate(x0)
    if first is None:
        # the trajectory from c_0 or one of its finite-difference neighbours (c_0 +- eps,
        # the hand's parameters +- eps) fails Gamma: say where
        where = _trajectory_failure(hand, hist, np.concatenate([c0[None], c0 + E, c0 - E]))
        return Refined(np.asarray(c_T_guess, float), np.full((d, d), np.inf), c0, np.inf,
                       False, reason=f"the trajectory from the starting c_0 (or its "
                       f"finite-difference neighbours) fails at {where}")
    fit = levenberg_marquardt(evaluate, x0, first, max_iter=max_iter, ftol=1e-10, xtol=1e-7)
    x, r, J, cost = fit.x, fit.at.r, fit.at.J, fit.cost
    cT, A, Th, m_last, J_last = fit.at.extra
    info = J.T @ J
    dpsi = x[d:n].copy()
    if kf is not None:
        # psi_T as a parameter beside (c_0, theta, dcam), in refine's usual layout: its
        # filtered Gaussian N(m_T(x), P_T) adds the rows (m - m_T(x)) / sqrt(P_T)
        s = 1.0 / np.sqrt(np.repeat([kf.P_p, kf.P_r], 3))
        Jm = np.concatenate([-J_last[:, :d], np.eye(6), -J_last[:, d:]], axis=1) * s[:, None]
        Jr = np.concatenate([J[:, :d], np.zeros((len(J), 6)), J[:, d:]], axis=1)
        info = Jr.T @ Jr + Jm.T @ Jm
        dpsi = m_last.copy()
    # c_T = c_T(c_0, theta): L (J^T J)^-1 L^T with L = [dc_T/dc_0, 0, dc_T/dtheta, 0]
    L = np.concatenate([A, np.zeros((d, 6)), Th, np.zeros((d, Q))], axis=1)
    reason = ""
    try:
        cov_T = L @ np.linalg.solve(info, L.T)   # psi, theta and the camera marginalised
    except np.linalg.LinAlgError:
        cov_T = np.full((d, d), np.inf)
        reason = "the information matrix J^T J at the optimum is singular"
    ok = bool(np.all(np.isfinite(cov_T)))
    if not ok and not reason:
        reason = "the covariance at the optimum is not finite"
    return Refined(cT, cov_T, x[:d], cost, ok,
                   n_residuals=len(r), info=info, dcT_dc0=A, psi0=psi0,
                   dpsi=dpsi, theta=x[n : n + P].copy(), dcT_dtheta=Th,
                   reason=reason, dcam=x[n + P :].copy(), n_gain=n_gain,
                   hand=hand, camera=None if camera is None else np.array(camera, float),
                   drift=None if kf is None else (float(drift[0]), float(drift[1])))


def max_variance_after(hand: HandModel, fit: Refined, moves: Array, sigma_p: float,
                       sigma_r: float, frames: float, kappa: float = 0.0,
                       kappa_r: float = 0.0, eps: float = 1e-6) -> Array:
    """The refinement's largest joint variance after one more move, predicted (K,), rad^2.

    The fit's information J^T J (over c_0, psi and, for a ``with_model`` fit, the hand
    parameters theta, and the camera-to-hand error when it was fitted, from
    :func:`refine`) gains the predicted observation after each candidate move,
    linearised at the fit: c_T -> c_new = Gamma(c_T, du) (eq. 7) and
    z_new = E G(c_new) psi (eq. 5-6), on the fitted hand, with ``frames`` averaged
    frames. The new residual's Jacobian is dr/dc_new dc_new/dc_T dc_T/dc_0 on c_0,
    dr/dpsi on psi, (with theta) the total derivative through the hand, dc_T/dtheta
    included, and dr/dE on the camera. The covariance of c_new is then
    L (J^T J + j^T j)^-1 L^T with L = [dc_new/dc_0, 0, dc_new/dtheta, 0] (to first
    order: what a refit with that observation reports). inf where Gamma fails.

    ``kappa`` and ``kappa_r`` add the model's own error to the new observation's noise:
    std kappa |t| in position and kappa_r |angle| in rotation for the POM's predicted
    move (t, angle) from c_T, so that a move whose prediction would be dominated by the
    hand's mis-description scores as carrying less. A fit with the POM's drift
    (``fit.drift``) adds the walk's next step the same way (psi is then the walk's last,
    psi_T, and the new observation sees psi_T exp(w)).

    Args:
        fit: a :class:`Refined` from :func:`refine` (``info``, ``dcT_dc0``, ``psi``, and
            ``theta`` / ``dcT_dtheta``).
        moves: (K, F) candidate finger-motor moves, rad.
    """
    d = hand.d_c
    hand = hand if fit.hand is None else fit.hand
    theta = np.zeros(0) if fit.theta is None else fit.theta
    P = len(theta)
    h = hand_of(hand, theta, fit.n_gain) if P else hand
    moves = np.asarray(moves, dtype=float)
    K = len(moves)
    E = np.eye(d) * eps
    rows = np.concatenate([fit.c[None], fit.c + E, fit.c - E])          # (2d+1, d)
    new, failed = gamma(h, np.tile(rows, (K, 1)), np.repeat(moves, len(rows), axis=0))
    new = new.reshape(K, len(rows), d)
    failed = failed.reshape(K, len(rows)).any(axis=1)
    B = np.swapaxes((new[:, 1 : d + 1] - new[:, d + 1 :]) / (2 * eps), 1, 2)  # (K, d, d)
    c_new = new[:, 0]
    # the residual's Jacobians at the predicted pose (residual 0 there), as _residuals
    cp = np.concatenate([c_new[:, None] + E[None], c_new[:, None] - E[None]], axis=1)
    dcam = np.zeros(0) if fit.dcam is None else fit.dcam
    Q = len(dcam)
    cam = camera_error_pose(dcam[None], fit.camera)[0] if Q else np.eye(4)
    G_raw = grasp_frames_of(h, np.concatenate([c_new, cp.reshape(-1, d)])).reshape(-1, 4, 4)
    psi = fit.psi                                    # (4, 4), made once
    G = cam @ G_raw                                  # as the camera sees them (eq. 5-6)
    z = G[:K] @ psi                                                       # (K, 4, 4)
    Gp = G[K:].reshape(K, 2 * d, 4, 4)
    D = np.eye(6) * eps          # the fit's own coordinates of psi (as refine's Jacobian)
    Tpsi = psi_of(fit.psi0, fit.dpsi + np.concatenate([D, -D]))          # (12, 4, 4)
    z_T = cam @ grasp_frames_of(h, fit.c[None])[0] @ psi
    moved_p, moved_r = pose_error(z, z_T)                                 # (K,) m, rad
    f = max(frames, 1.0)
    if fit.drift is not None:
        kappa, kappa_r = float(np.hypot(kappa, fit.drift[0])), float(np.hypot(kappa_r,
                                                                              fit.drift[1]))
    wp = 1.0 / np.sqrt(sigma_p**2 / f + (kappa * moved_p) ** 2)          # (K,) 1/m
    wr = 1.0 / np.sqrt(sigma_r**2 / f + (kappa_r * moved_r) ** 2)        # (K,) 1/rad

    def resid(pred: Array) -> Array:          # pred (K, m, 4, 4) -> (K, m, 6)
        return pose_residuals(pred, z[:, None], wp[:, None], wr[:, None])

    rc = resid(Gp @ psi)                                                # (K, 2d, 6)
    Hc = np.swapaxes((rc[:, :d] - rc[:, d:]) / (2 * eps), 1, 2)          # (K, 6, d)
    rpsi = resid(G[:K, None] @ Tpsi[None])                              # (K, 12, 6)
    Hpsi = np.swapaxes((rpsi[:, :6] - rpsi[:, 6:]) / (2 * eps), 1, 2)    # (K, 6, 6)
    Ht = np.zeros((K, 6, P))          # total d r_new / d theta (through c_T and the hand)
    Ct = np.zeros((K, d, P))          # total d c_new / d theta
    live = np.flatnonzero(~failed)    # a move that already fails scores inf: not needed
    if P and len(live):
        # every (theta_j + e, theta_j - e) hand's moves in one batch (gamma_hands)
        hands, starts = [], []
        for j in range(P):
            e = np.zeros(P)
            e[j] = eps
            for sgn in (1.0, -1.0):
                hands.append(hand_of(hand, theta + sgn * e, fit.n_gain))
                starts.append(fit.c + sgn * eps * fit.dcT_dtheta[:, j])
        L = len(live)
        c_all, f_all = gamma_hands(HandRows(hands, [L] * len(hands)),
                                   np.repeat(np.array(starts), L, axis=0),
                                   np.tile(moves[live], (len(hands), 1)))
        ends = c_all.reshape(len(hands), L, d)
        failed[live] |= f_all.reshape(len(hands), L).any(axis=0)
        poses = np.array([cam @ grasp_frames_of(hj, cj) @ psi for hj, cj in zip(hands, ends,
                                                                               strict=True)])
        r_theta = pose_residuals(poses, z[live], wp[live], wr[live])      # (2P, L, 6)
        for j in range(P):
            Ct[live, :, j] = (ends[2 * j] - ends[2 * j + 1]) / (2 * eps)
            Ht[live, :, j] = (r_theta[2 * j] - r_theta[2 * j + 1]) / (2 * eps)
    Hcam = np.zeros((K, 6, Q))        # d r_new / d dcam, the camera-to-hand error
    if Q:
        Tcam = camera_error_pose(dcam + np.concatenate([D, -D]), fit.camera)  # (12,4,4)
        raw = G_raw[:K] @ psi                                             # (K, 4, 4)
        rcam = resid(Tcam[None] @ raw[:, None])                           # (K, 12, 6)
        Hcam = np.swapaxes((rcam[:, :6] - rcam[:, 6:]) / (2 * eps), 1, 2)
    n = d + 6 + P + Q
    info = fit.info[:n, :n]
    out = np.full(K, np.inf)
    for i in np.flatnonzero(~failed):
        Phi = B[i] @ fit.dcT_dc0                                          # dc_new / dc_0
        j = np.concatenate([Hc[i] @ Phi, Hpsi[i], Ht[i], Hcam[i]], axis=1)  # (6, n)
        L = np.concatenate([Phi, np.zeros((d, 6)), Ct[i], np.zeros((d, Q))], axis=1)
        try:
            cov = L @ np.linalg.solve(info + j.T @ j, L.T)
        except np.linalg.LinAlgError:
            continue
        out[i] = float(np.max(np.diag(cov)))
    return out
