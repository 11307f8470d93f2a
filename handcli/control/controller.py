"""Algorithm 3 (manipulation planning and control) as a pure loop over injected callables.

One waypoint::

    perceive phi_{t-1}; track c_{t-1}; phi_diff = phi_goal - phi_{t-1}
    if |phi_diff| < E: success
    J = Jacobian(Lambda) (eq. 13); du = step(J, phi_diff); Hand.Execute(du); repeat

at most ``max_iter`` times (10 in the paper). The camera, the tracker and the hand
are passed in as callables, so the same loop drives the simulator, the hardware
and the tests (see :class:`ModelPlant` for a perfect-knowledge plant).

Steps:
    transpose_step: the paper's du = J^T phi_diff (Algorithm 3, line 9) times a gain;
        with ``gain=None`` the gain is the one that minimises the linearised error along
        J^T e (Buss's choice, alpha = <e, J J^T e> / |J J^T e|^2), so one setting works
        for Jacobians whose scale varies by 100x between grasps.
    dls_step (the default): damped least squares du = J^T (J J^T + lambda^2 I)^-1 e.
        Differs from the paper; it is Newton-like where J is well conditioned (a
        waypoint in 2-3 steps) and bounded near singular grasps.
Both steps are then scaled down to at most ``max_step`` rad on any motor, and every
commanded move is clipped so that the absolute motor positions stay inside the safe
window.

SE(3) error (6 rows): ``[p_goal - p (m); w * log(R_goal R^T) (rad)]`` with the
rotation vector in the hand frame, matching the Jacobian's rotation rows, and
``w = ROT_WEIGHT = 0.02`` m/rad: 1 rad of orientation error weighs as much as 20 mm
of position error (0.01 rad ~ 0.2 mm, the position tolerance), which puts the
paper's SE(3) test ranges (+-5 mm, +-0.2 rad ~ 4 mm) on the same footing.

Reachability (before moving): the same model, Gamma from the current estimate, is
rolled out open loop with the damped least-squares step inside the window; if the
model cannot bring the POM within ``unreachable_factor`` tolerances of the goal
(the window clips it, Gamma fails, or the step stalls at a singular grasp), the
waypoint is reported unreachable with a reason and nothing is moved.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from handcli.control.jacobian import n_rows, pom_jacobian_batch
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.model.motion import DEFAULT_OPTIONS, GammaOptions, gamma
from handcli.model.pom import lambda_pom
from handcli.model.se3 import geodesic_angle, inv, rotvec_from_matrix
from handcli.settings import setting

Array = NDArray[np.float64]

ROT_WEIGHT = 0.02          # m/rad: 1 rad of orientation error counts as 20 mm
DEFAULT_DAMPING = 5e-4     # m/rad: lambda of the damped least-squares step
DEFAULT_MAX_STEP = 0.5     # rad of motor shaft, largest move of any motor per iteration
WRITE_TOL = 3e-4           # m: a waypoint of `write` is reached when the fused POM is this close
CONTROLLERS = ("dls", "transpose")


@dataclass(frozen=True)
class ControlSettings:
    """Algorithm 3's settings (``control.*`` in a configuration file).

    tol: position tolerance, m, on the fused POM (0.3 mm: one step's perception, 9
        frames of 0.5 mm noise averaged, is ~0.27 mm off in norm; the POM filter's fused
        pose ~0.17 mm near a waypoint, docs/control.md).
    fuse_pom: act on the perceived POM fused with the model's prediction of each move
        (:class:`~handcli.control.pom_filter.PomFilter`) instead of the raw perception.
    min_gain: :func:`model_step` stops refining a move on the model once a step lowers
        the predicted error by less than this fraction (1 %: near the least-squares
        compromise of a goal the hand cannot reach, refining buys nothing).

    Every function of the loop (:func:`reach`, :func:`model_step`,
    :func:`predict_reach`, :mod:`.placement`) takes these settings as one object; what
    varies per call (the goal, its rows, the state) is passed beside it.
    """

    controller: str = setting("dls", choices=("dls", "transpose"),
                              doc="damped least squares, or the paper's J^T step")
    max_iter: int = setting(10, lo=1, hi=1000, integer=True,
                            doc="moves per waypoint at most (the paper: 10)")
    tol: float = setting(WRITE_TOL, lo=1e-6, hi=0.05,
                         doc="a waypoint is reached within this distance, m")
    tol_rot: float = setting(0.01, lo=0.0, hi=3.2, lo_open=True,
                             doc="angle tolerance of SE(3) goals, rad")
    rot_weight: float = setting(ROT_WEIGHT, lo=0.0, hi=10.0,
                                doc="metres one radian of orientation error counts as")
    damping: float = setting(DEFAULT_DAMPING, lo=0.0, hi=10.0,
                             doc="lambda of the damped least-squares step, m/rad")
    gain: float | None = setting(None, lo=0.0, hi=1e6, lo_open=True, optional=True,
                                 doc="the J^T step's gain (none: chosen per step)")
    max_step: float = setting(DEFAULT_MAX_STEP, lo=0.0, hi=3.0, lo_open=True,
                              doc="largest move of any motor per iteration, rad")
    eps: float = setting(1e-4, lo=1e-7, hi=0.1,
                         doc="finite-difference step of the Jacobian, rad")
    unreachable_factor: float = setting(5.0, lo=1.0, hi=1e6,
                                        doc="a goal predicted to end this many tolerances "
                                        "away is unreachable")
    fuse_pom: bool = setting(True, doc="steer on the POM fused with the model's "
                             "prediction")
    inner: int | None = setting(None, lo=1, hi=100, integer=True, optional=True,
                                doc="steps on the model per commanded move (none: 3 for "
                                "dls, 1 for transpose)")
    min_gain: float = setting(0.01, lo=0.0, hi=1.0,
                              doc="refining on the model stops once a step gains less "
                              "than this fraction of the error")
    halvings: int = setting(4, lo=0, hi=30, integer=True,
                            doc="halvings of a step the model's line search tries")
    refuse_retries: int = setting(2, lo=0, hi=30, integer=True,
                                  doc="halved retries of a move the hand refuses")
    predict_iter: int = setting(25, lo=1, hi=1000, integer=True,
                                doc="steps of the model rollout that predicts "
                                "reachability")

    def inner_steps(self) -> int:
        """Steps on the model per commanded move: ``inner``, or 3 for "dls" and 1 for
        "transpose" (the paper's step, one per move)."""
        if self.inner is not None:
            return self.inner
        return 3 if self.controller == "dls" else 1


DEFAULT_CONTROL = ControlSettings()


# --------------------------------------------------------------------------- steps


def clip_step(du: Array, max_step: float) -> Array:
    """Scale du (F,) uniformly so that no motor moves more than max_step rad (keeps
    direction); a batch (K, F) row by row."""
    du = np.asarray(du, dtype=float)
    if not du.size:
        return du
    if du.ndim == 1:      # the per-move path (dls_step, transpose_step): scalar work only
        big = float(np.max(np.abs(du)))
        return du * (max_step / big) if big > max_step else du
    big = np.max(np.abs(du), axis=-1, keepdims=True)
    return du * np.where(big > max_step, max_step / np.maximum(big, 1e-300), 1.0)


def transpose_step(J: Array, err: Array, gain: float | None = None,
                   max_step: float = DEFAULT_MAX_STEP) -> Array:
    """The paper's step du = gain * J^T err (Algorithm 3, line 9).

    Args:
        J: (r, F) Jacobian (rows weighted like err), m/rad.
        err: (r,) error phi_goal - phi, m (rotation rows weighted, see ROT_WEIGHT).
        gain: rad^2/m^2; None picks the gain minimising |err - J du| along J^T err.
        max_step: largest motor move, rad.
    Returns:
        du: (F,) motor increments, rad.
    """
    J = np.asarray(J, dtype=float)
    err = np.asarray(err, dtype=float)
    g = J.T @ err
    if gain is None:
        Jg = J @ g
        den = float(Jg @ Jg)
        gain = float(err @ Jg) / den if den > 0 else 0.0
    return clip_step(gain * g, max_step)


def dls_step(J: Array, err: Array, damping: float = DEFAULT_DAMPING,
             max_step: float = DEFAULT_MAX_STEP) -> Array:
    """Damped least squares du = J^T (J J^T + lambda^2 I)^-1 err.

    Args:
        J: (r, F) Jacobian, m/rad.  err: (r,) error, m.
        damping: lambda, m/rad: directions in which the POM moves less than lambda per
            rad of motor are damped rather than chased.
        max_step: largest motor move, rad.
    Returns:
        du: (F,) motor increments, rad.
    """
    J = np.asarray(J, dtype=float)
    err = np.asarray(err, dtype=float)
    A = J @ J.T + damping**2 * np.eye(J.shape[0])
    return clip_step(J.T @ np.linalg.solve(A, err), max_step)


def clip_to_window(du: Array, u: Array, lo: Array, hi: Array) -> tuple[Array, Any]:
    """Clip a move so the absolute motor positions u + du stay in [lo, hi].

    Args:
        du: (F,) or a batch (K, F) of moves, rad.  u, lo, hi: (F,) rad; u must itself
            be inside the window.
    Returns:
        (du clipped, same shape; whether any motor was clipped: a bool, or (K,) for a
        batch).
    """
    du = np.asarray(du, float)
    target = np.clip(np.asarray(u, float) + du, lo, hi)
    out = target - u
    clipped = np.any(np.abs(out - du) > 1e-15, axis=-1)
    return out, bool(clipped) if du.ndim == 1 else clipped


# --------------------------------------------------------------------------- errors


def pose_error_vector(goal_in_hand: Array, pom_in_hand: Array, rows: str = "translation",
                      rot_weight: float = ROT_WEIGHT) -> Array:
    """phi_diff (Algorithm 3, line 4) as a vector.

    Args:
        goal_in_hand: (4, 4) goal pose, or (3,) goal position (translation only).
        pom_in_hand: (4, 4) current POM pose, or a batch (K, 4, 4).
    Returns:
        (3,) ``p_goal - p`` in m, or (6,) with ``rot_weight * log(R_goal R^T)`` appended;
        (K, 3) or (K, 6) for a batch.
    """
    goal = np.asarray(goal_in_hand, dtype=float)
    pom = np.asarray(pom_in_hand, dtype=float)
    p_goal = goal[:3, 3] if goal.shape == (4, 4) else goal
    e = p_goal - pom[..., :3, 3]
    if rows == "translation":
        return e
    rv = rotvec_from_matrix(goal[:3, :3] @ np.swapaxes(pom[..., :3, :3], -1, -2))
    return np.concatenate([e, rot_weight * rv], axis=-1)


def _errors(goal: Array, pom: Array, rows: str) -> tuple[float, float | None]:
    p_goal = goal[:3, 3] if goal.shape == (4, 4) else goal
    e_m = float(np.linalg.norm(p_goal - pom[:3, 3]))
    e_r = float(geodesic_angle(goal[:3, :3], pom[:3, :3])) if rows == "se3" else None
    return e_m, e_r


def _weighted(J: Array, rows: str, rot_weight: float) -> Array:
    if rows == "translation":
        return J
    return np.concatenate([J[..., :3, :], rot_weight * J[..., 3:, :]], axis=-2)


def _step(settings: ControlSettings, J: Array, err: Array) -> Array:
    """The settings' step rule (``dls_step`` or ``transpose_step``) for J and err."""
    if settings.controller == "dls":
        return dls_step(J, err, settings.damping, settings.max_step)
    return transpose_step(J, err, settings.gain, settings.max_step)


# --------------------------------------------------------------------------- model step


def _weighted_norm(goal: Array, pom: Array, rows: str, rot_weight: float) -> float:
    return float(np.linalg.norm(pose_error_vector(goal, pom, rows, rot_weight)))


def _line_search(hand: HandModel, settings: ControlSettings, *, c: Array, psi: Array,
                 goal: Array, total: Array, d: Array, u: Array,
                 window: tuple[Array, Array], e_k: float, rows: str, options: GammaOptions
                 ) -> tuple[bool, Array, Array, Array, Array] | None:
    """The move total + d, or the largest of its ``settings.halvings`` halvings of d,
    that the model (Gamma from c, then the POM fixed in the grasp frame at
    psi = inv(G(c)) pom0, which is eq. 8's Lambda) predicts brings the weighted error
    below e_k; every candidate at most ``settings.max_step`` and inside ``window``.

    The full move is tried alone (it usually passes); the halvings are then predicted
    in one batch (one Gamma and one grasp-frame call instead of one each). The
    candidates are built and scored as arrays.
    Returns:
        (halved, move (F,), c_new (2F,), pom_new (4, 4), err_new) or None.
    """
    lo, hi = window
    for scales in (np.ones(1), 0.5 ** np.arange(1, settings.halvings + 1)):
        if not scales.size:
            break
        moves = clip_step(total[None] + scales[:, None] * d[None], settings.max_step)  # (K, F)
        cands, _ = clip_to_window(moves, u, lo, hi)
        c_b, failed = gamma(hand, np.repeat(c[None], len(cands), axis=0), cands, options)
        ok = np.flatnonzero(~failed)
        if not ok.size:
            continue
        pom_b = grasp_frames_of(hand, c_b[ok]) @ psi                     # eq. 8
        e_b = pose_error_vector(goal, pom_b, rows, settings.rot_weight)
        better = np.flatnonzero(np.linalg.norm(e_b, axis=1) < e_k)
        if better.size:
            j = int(better[0])
            k = int(ok[j])
            return bool(scales[k] < 1.0), cands[k], c_b[k], pom_b[j], e_b[j]
    return None


def model_step(hand: HandModel, c: Array, pom_in_hand: Array, goal_in_hand: Array, u: Array,
               safe_window: tuple[Array, Array], *,
               settings: ControlSettings = DEFAULT_CONTROL, rows: str = "translation",
               inner: int | None = None, stop_below: float = 0.0,
               jacobian: Array | None = None, options: GammaOptions = DEFAULT_OPTIONS
               ) -> tuple[Array, Array | None, str]:
    """One commanded move for Algorithm 3 line 9, checked (and refined) on the model.

    The step rule (``settings.controller``: ``dls_step`` or ``transpose_step``) gives a
    direction from the Jacobian at the estimate; the move is then predicted with the
    model itself (Gamma from the estimate c, Lambda from the perceived POM) and halved,
    up to ``settings.halvings`` times, until the predicted error is smaller than the
    current one (a backtracking line search: a Jacobian step across a nonlinearity,
    such as a joint reaching its limit, can throw the POM 20 mm away, and the model
    knows it beforehand). With ``inner > 1`` the step is repeated on the model's
    prediction (a quasi-Newton solve on the model: Broyden's rank-one updates of the
    eq. 13 Jacobian from each predicted move, and eq. 13 again where a move crossed a
    nonlinearity: it needed halving, or gave less than half the decrease its
    linearisation promised; refining stops once a step gains less than
    ``settings.min_gain`` of the error, as near the least-squares compromise of a goal
    the hand cannot reach), and the accumulated move is commanded once: the hand then
    lands where the model predicts up to the model's mismatch, instead of up to the
    linearisation error. Every candidate is the whole move from c, predicted as
    one Gamma call, so what is commanded is exactly what was checked.

    Args:
        c: (2F,) configuration estimate, rad.  pom_in_hand: (4, 4) perceived POM.
        goal_in_hand: (4, 4) or (3,).  u: (F,) absolute motor positions, rad.
        safe_window: (lo (F,), hi (F,)) absolute motor limits, rad.
        settings: the step rule, its damping, gain and largest move, the Jacobian's
            finite-difference step, the rotation weight, the halvings and min_gain.
        rows: "translation" or "se3" (goal_in_hand must then be (4, 4)).
        inner: steps on the model (1 = the plain step with the line search); default
            :meth:`ControlSettings.inner_steps`.
        stop_below: stop refining once the predicted weighted error is below this, m.
        jacobian: (r, F) the unweighted eq. 13 Jacobian at c, when the caller has it.
    Returns:
        (du (F,) rad inside the window and at most max_step, zero when the model sees
        no improvement along the step; c_pred (2F,) the model's configuration after
        it, or None when Gamma fails for the Jacobian's small moves at c; the reason
        for that failure ("" otherwise)).
    """
    cfg = settings
    window = tuple(np.asarray(a, float) for a in safe_window)
    goal = np.asarray(goal_in_hand, float)
    c = np.asarray(c, float)
    u = np.asarray(u, float)
    pom0 = np.asarray(pom_in_hand, float)
    total = np.zeros(len(u))
    if inner is None:
        inner = cfg.inner_steps()
    if jacobian is None:
        J, ok = pom_jacobian_batch(hand, c[None], pom0, cfg.eps, rows, options)   # eq. 13
        if not ok.all():
            return total, None, ("Gamma fails for a small move of the current estimate "
                                 "(singular grasp or joint limit)")
        jacobian = J[0]
    Jw = _weighted(jacobian, rows, cfg.rot_weight)
    psi = inv(grasp_frames_of(hand, c[None])[0]) @ pom0   # the POM in the grasp frame
    err = pose_error_vector(goal, pom0, rows, cfg.rot_weight)
    e_k = float(np.linalg.norm(err))
    c_k = c
    for _ in range(max(inner, 1)):
        if e_k <= stop_below:
            break
        d = _step(cfg, Jw, err)
        # the line search: the full step, then its halvings (predicted in one batch);
        # the largest that the model predicts improves the error is taken
        found = _line_search(hand, cfg, c=c, psi=psi, goal=goal, total=total, d=d, u=u,
                             window=window, e_k=e_k, rows=rows, options=options)
        if found is None:
            break
        halved, cand, c_new, pom_new, err_new = found
        s_k = cand - total
        e_new = float(np.linalg.norm(err_new))
        lin = float(np.linalg.norm(err - Jw @ s_k))        # the linear model's promise
        relinearise = halved or (e_k - e_new) < 0.5 * (e_k - lin)
        total, c_k, pom_k = cand, c_new, pom_new
        if e_k - e_new < cfg.min_gain * e_k:
            break   # diminishing returns (a goal the hand cannot reach): command this
        if relinearise:   # the step crossed a nonlinearity: eq. 13 again, at c_k
            J, ok = pom_jacobian_batch(hand, c_k[None], pom_k, cfg.eps, rows, options)
            if not ok.all():
                break
            Jw = _weighted(J[0], rows, cfg.rot_weight)
            # the local Jacobian maps moves from c_k; carry on from there
        elif float(s_k @ s_k) > 0.0:  # Broyden's rank-one update from the prediction
            Jw = Jw + np.outer((err - err_new) - Jw @ s_k, s_k) / float(s_k @ s_k)
        err, e_k = err_new, e_new
    # a zero move: the model sees no improvement along the step (a stall), or the window
    return total, c_k, ""


# --------------------------------------------------------------------------- prediction


def _safe_move(hand: HandModel, c: Array, du: Array, options: GammaOptions,
               halvings: int = 4) -> tuple[Array, Array | None, str]:
    """Gamma for a move, halving it (up to ``halvings`` times) while the model fails.

    Returns:
        (du actually predicted (F,), c_new (2F,) or None when even the smallest move
        fails, reason naming the failure ("" when it succeeded)).
    """
    for _ in range(halvings + 1):
        c_new, failed = gamma(hand, c[None], du[None], options)
        if not failed[0]:
            return du, c_new[0], ""
        du = du * 0.5
    return du, None, _failure_reason(hand, c, du * 2.0, options)


def _stall_reason(hand: HandModel, c: Array, du: Array, u: Array, lo: Array, hi: Array,
                  options: GammaOptions) -> str:
    """Why no fraction of the step du helps: the model fails along it (a joint limit or
    a singular grasp; see :func:`_failure_reason`), or "" when the window or the model's
    error surface is the cause (the caller's message then applies)."""
    du, _ = clip_to_window(du, u, lo, hi)
    if np.max(np.abs(du)) < 1e-12:
        return ""
    _, c_new, why = _safe_move(hand, c, du, options)
    return why if c_new is None else ""


def _failure_reason(hand: HandModel, c: Array, du: Array, options: GammaOptions) -> str:
    """Why Gamma fails for (c, du): a joint limit (names the joint) or a singular grasp."""

    loose = replace(options, limit_slack=10.0)
    c_new, failed = gamma(hand, c[None], du[None], loose)
    if not failed[0]:
        lo, hi = hand.limits[:, 0], hand.limits[:, 1]
        kind = np.tile([0, 1], hand.n_fingers)
        out = np.flatnonzero((c_new[0] < lo[kind]) | (c_new[0] > hi[kind]))
        if out.size:
            return (f"model: the move passes the joint limit of {hand.joint_names[out[0]]} "
                    f"({c_new[0][out[0]]:.2f} rad, limits [{lo[kind[out[0]]]:.2f}, "
                    f"{hi[kind[out[0]]]:.2f}])")
    return "model: Gamma fails for the needed move (singular grasp; the grasp would break)"



@dataclass
class Prediction:
    """What the model predicts for a waypoint before any move.

    reachable: the open-loop rollout got within the tolerance band.
    error_m, error_rad: predicted final errors (error_rad None for translation goals).
    iterations: rollout steps used.  reason: why not reachable ("" when reachable).
    end: where the rollout ended, (c (2F,), POM (4, 4), u (F,)): the start of the next
    waypoint's prediction when a whole path is predicted (:mod:`.placement`).
    """

    reachable: bool
    error_m: float
    error_rad: float | None
    iterations: int
    reason: str = ""
    end: tuple[Array, Array, Array] | None = None   # the rollout's last (c, pom, u)


def predict_reach(hand: HandModel, c: Array, pom_in_hand: Array, goal_in_hand: Array,
                  u: Array, safe_window: tuple[Array, Array], *,
                  settings: ControlSettings = DEFAULT_CONTROL, rows: str = "translation",
                  options: GammaOptions = DEFAULT_OPTIONS) -> Prediction:
    """Roll the damped least-squares controller out on the model (no hardware).

    Args:
        c: (2F,) configuration estimate, rad.  pom_in_hand: (4, 4) perceived POM.
        goal_in_hand: (4, 4) or (3,).  u: (F,) absolute motor positions, rad.
        safe_window: (lo (F,), hi (F,)) absolute motor limits, rad.
        settings: tol, tol_rot, rot_weight, damping, max_step, eps, unreachable_factor
            and predict_iter (the rollout's steps) apply; the step is always "dls",
            one step on the model per move.
        rows: "translation" or "se3".
    Returns:
        A :class:`Prediction`; reachable when the rollout ends within
        ``unreachable_factor * tol`` (and ``* tol_rot`` for SE(3)).
    """
    s = settings if settings.controller == "dls" else replace(settings, controller="dls")
    tol, tol_rot, max_iter = s.tol, s.tol_rot, s.predict_iter
    lo, hi = (np.asarray(a, float) for a in safe_window)
    goal = np.asarray(goal_in_hand, float)
    c = np.asarray(c, float).copy()
    u = np.asarray(u, float).copy()
    pom = np.asarray(pom_in_hand, float)
    band_m, band_r = s.unreachable_factor * tol, s.unreachable_factor * tol_rot
    clipped_any = False
    blocked = ""
    k = 0
    for k in range(max_iter + 1):
        e_m, e_r = _errors(goal, pom, rows)
        if e_m < tol and (e_r is None or e_r < tol_rot):
            break
        if k == max_iter:
            break
        J, ok = pom_jacobian_batch(hand, c[None], pom, s.eps, rows, options)
        if not ok.all():
            return Prediction(False, e_m, e_r, k, "model: Gamma fails for a small move of "
                              "motor(s) " + ", ".join(hand.finger_motor[i] for i in
                                                      np.flatnonzero(~ok[0])))
        err = pose_error_vector(goal, pom, rows, s.rot_weight)
        plain = dls_step(_weighted(J[0], rows, s.rot_weight), err, s.damping, s.max_step)
        clipped_any |= clip_to_window(plain, u, lo, hi)[1]
        # the move the loop would command: the same step, line-searched on the model
        du, c_new, _ = model_step(hand, c, pom, goal, u, (lo, hi), settings=s, rows=rows,
                                  inner=1, jacobian=J[0], options=options)
        assert c_new is not None   # given the Jacobian, model_step has nothing to fail on
        if np.max(np.abs(du)) < 1e-9:
            blocked = _stall_reason(hand, c, plain, u, lo, hi, options)
            break
        pom = lambda_pom(hand, c[None], c_new[None], pom)[0]
        c, u = c_new, u + du
    e_m, e_r = _errors(goal, pom, rows)
    if e_m <= band_m and (e_r is None or e_r <= band_r):
        return Prediction(True, e_m, e_r, k, end=(c, pom, u))
    if blocked:
        why = f"{blocked}, {e_m * 1e3:.2f} mm from the goal"
    elif clipped_any:
        at = [hand.finger_motor[i] for i in range(len(u))
              if u[i] <= lo[i] + 1e-9 or u[i] >= hi[i] - 1e-9]
        why = (f"safe motor window: {', '.join(at) or 'a motor'} at its limit, model "
               f"predicts {e_m * 1e3:.2f} mm left")
    else:
        why = (f"model: the step stalls {e_m * 1e3:.2f} mm from the goal (singular grasp or "
               "outside the grasp's workspace)")
    if e_r is not None:
        why += f", {e_r:.3f} rad"
    return Prediction(False, e_m, e_r, k, why, end=(c, pom, u))


# --------------------------------------------------------------------------- Algorithm 3


@dataclass
class ReachResult:
    """Outcome of :func:`reach` for one waypoint.

    reached: within tol (and tol_rot for SE(3)) at the end.
    iterations: moves executed (Algorithm 3's t increments).
    error_m: final position error, m.  error_rad: final geodesic angle error, rad (None
        for translation goals).
    du_history: (K, F) commanded moves, rad.
    reachable: False when the waypoint was predicted unreachable (nothing moved) or a
        move was refused; ``reason`` says why.
    pom_history: (K + 1, 4, 4) POM poses used by the loop (perceived, or the model's
        prediction where perceive returned None).
    c: (2F,) last configuration estimate.  u: (F,) last absolute motor positions.
    predicted: the model's reachability prediction, when it was made.
    """

    reached: bool
    iterations: int
    error_m: float
    error_rad: float | None
    du_history: Array
    reachable: bool = True
    reason: str = ""
    pom_history: Array = field(default_factory=lambda: np.zeros((0, 4, 4)))
    c: Array = field(default_factory=lambda: np.zeros(0))
    u: Array = field(default_factory=lambda: np.zeros(0))
    predicted: Prediction | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (mm and rad)."""
        return {"reached": self.reached, "reachable": self.reachable,
                "iterations": self.iterations, "error_mm": self.error_m * 1e3,
                "error_rad": self.error_rad, "reason": self.reason,
                "du": self.du_history.tolist()}


Perceive = Callable[[], "Array | None"]
Track = Callable[[Array, Array, "Array | None"], Array]
Execute = Callable[[Array], bool]


def reach(goal_in_hand: Array, perceive: Perceive, track: Track, execute: Execute,
          hand: HandModel, c_estimate: Array, u: Array, safe_window: tuple[Array, Array],
          *, settings: ControlSettings = DEFAULT_CONTROL, rows: str = "translation",
          check_reachable: bool = True, pom_in_hand: Array | None = None,
          options: GammaOptions = DEFAULT_OPTIONS) -> ReachResult:
    """Algorithm 3 for one waypoint.

    Args:
        goal_in_hand: (4, 4) goal pose or (3,) goal position in the hand frame.
        perceive: () -> (4, 4) POM pose in the hand frame, or None when not seen (the
            model's prediction is used for that step).
        track: (du (F,), pom_before (4, 4), pom_after (4, 4) or None) -> (2F,) new
            configuration estimate (the tracker's update after a move).
        execute: (du (F,)) -> bool, move the finger motors by du rad; False = refused.
        hand: the hand model used for the Jacobian and the predictions.
        c_estimate: (2F,) current configuration estimate, rad.
        u: (F,) current absolute finger motor positions, rad.
        safe_window: (lo (F,), hi (F,)) absolute motor limits, rad; no command leaves it.
        settings: :class:`ControlSettings`: max_iter moves at most (the paper: 10);
            success when the position error < tol (m) and, for SE(3), the angle error
            < tol_rot (rad); the step (controller, damping, gain, max_step, eps,
            rot_weight: see :func:`dls_step`, :func:`transpose_step`,
            :func:`~handcli.control.jacobian.pom_jacobian`); the steps on the model per
            commanded move (:meth:`ControlSettings.inner_steps`, :func:`model_step`);
            the reachability band (unreachable_factor); refuse_retries: when
            ``execute`` refuses a move, retry with half of it at most this many times
            before giving the waypoint up.
        rows: "translation" (handwriting, Sec. 6.2) or "se3" (goal must be (4, 4)).
        check_reachable: predict reachability with the model before moving.
        pom_in_hand: (4, 4) the current POM if already perceived (skips one perceive()).
    Returns:
        :class:`ReachResult`.
    """
    s = settings
    if s.controller not in CONTROLLERS:
        raise ValueError(f"controller: expected one of {CONTROLLERS}, found "
                         f"{s.controller!r}")
    n_rows(rows)
    goal = np.asarray(goal_in_hand, dtype=float)
    if rows == "se3" and goal.shape != (4, 4):
        raise ValueError(f"goal_in_hand: expected a (4, 4) pose for rows='se3', found "
                         f"shape {goal.shape}")
    if goal.shape not in ((4, 4), (3,)):
        raise ValueError(f"goal_in_hand: expected shape (4, 4) or (3,), found {goal.shape}")
    lo, hi = (np.asarray(a, dtype=float) for a in safe_window)
    c = np.asarray(c_estimate, dtype=float).copy()
    u = np.asarray(u, dtype=float).copy()
    F = hand.n_fingers
    du_hist: list[Array] = []
    pom = perceive() if pom_in_hand is None else np.asarray(pom_in_hand, float)

    def result(reached: bool, reachable: bool = True, reason: str = "",
               predicted: Prediction | None = None) -> ReachResult:
        e_m, e_r = _errors(goal, poms[-1], rows) if poms else (float("nan"), None)
        return ReachResult(reached, len(du_hist), e_m, e_r,
                           np.array(du_hist).reshape(-1, F), reachable, reason,
                           np.array(poms).reshape(-1, 4, 4), c, u, predicted)

    poms: list[Array] = []
    if pom is None:
        return result(False, False, "POM not perceived before the first move")
    poms.append(pom)
    outside = np.flatnonzero((u < lo) | (u > hi))
    if outside.size:
        i = outside[0]
        return result(False, False, f"motor {hand.finger_motor[i]}: expected a position in "
                      f"the safe window [{lo[i]:.3f}, {hi[i]:.3f}] rad, found {u[i]:.3f}")
    predicted = None
    e_m, e_r = _errors(goal, pom, rows)
    done = e_m < s.tol and (e_r is None or e_r < s.tol_rot)
    if check_reachable and not done:
        predicted = predict_reach(hand, c, pom, goal, u, (lo, hi), settings=s, rows=rows,
                                  options=options)
        if not predicted.reachable:
            return result(False, False, predicted.reason, predicted)

    for _ in range(s.max_iter + 1):
        e_m, e_r = _errors(goal, pom, rows)                          # line 4-5
        if e_m < s.tol and (e_r is None or e_r < s.tol_rot):
            return result(True, predicted=predicted)                 # line 6
        if len(du_hist) >= s.max_iter:
            break
        # lines 8-9: Jacobian at the estimate, step, checked and refined on the model
        du, c_pred, why = model_step(hand, c, pom, goal, u, (lo, hi), settings=s, rows=rows,
                                     stop_below=0.1 * s.tol, options=options)
        if c_pred is None:
            return result(False, False, why, predicted)
        if np.max(np.abs(du)) < 1e-12:
            return result(False, True, "step is zero (window or stall)", predicted)
        refused = 0
        while not execute(du):                                       # line 10
            # the hand (or the simulator) would not make the move: a smaller one may do
            refused += 1
            du = du * 0.5
            c_new, failed = gamma(hand, c[None], du[None], options)
            if refused > s.refuse_retries or failed[0]:
                return result(False, False, "the hand refused the move" + (
                    f" and {refused - 1} smaller one(s)" if refused > 1 else ""), predicted)
            c_pred = c_new[0]
        du_hist.append(du)
        u = u + du
        pom_after = perceive()
        c_track = track(du, pom, pom_after)
        if pom_after is None:  # not seen: fall back on the model's prediction
            pom_after = lambda_pom(hand, c[None], c_pred[None], pom)[0]
        c = np.asarray(c_track, dtype=float)
        pom = pom_after
        poms.append(pom)
    return result(False, predicted=predicted)


def follow(waypoints_in_hand: Array, perceive: Perceive, track: Track, execute: Execute,
           hand: HandModel, c_estimate: Array, u: Array, safe_window: tuple[Array, Array],
           **kwargs: Any) -> list[ReachResult]:
    """Run :func:`reach` on each waypoint in turn, carrying the estimate and motors along.

    Args:
        waypoints_in_hand: (n, 3) positions or (n, 4, 4) poses in the hand frame.
        kwargs: passed to :func:`reach` (``settings``, ``rows``, ``check_reachable``,
            ``options``).
    Returns:
        n :class:`ReachResult` (an unreachable waypoint is reported and skipped).
    """
    out: list[ReachResult] = []
    c = np.asarray(c_estimate, float)
    u = np.asarray(u, float)
    pom = None
    for w in np.asarray(waypoints_in_hand, float):
        r = reach(w, perceive, track, execute, hand, c, u, safe_window, pom_in_hand=pom,
                  **kwargs)
        out.append(r)
        c, u = r.c, r.u
        pom = r.pom_history[-1] if len(r.pom_history) else None
    return out


# --------------------------------------------------------------------------- model plant


class ModelPlant:
    """A perfect-knowledge plant on the model itself, for tests and benchmarks.

    ``execute`` applies Gamma on ``hand`` (refuses a move Gamma fails on),
    ``perceive`` returns the propagated POM (eq. 8) and ``track`` returns the true
    configuration. The noisy simulator with model mismatch is ``handcli.sim``.

    Attributes: c (2F,), pom_in_hand (4, 4), u (F,), commanded (list of (F,) moves).
    """

    def __init__(self, hand: HandModel, c: Array, pom_in_hand: Array, u: Array | None = None,
                 options: GammaOptions = DEFAULT_OPTIONS) -> None:
        self.hand = hand
        self.c = np.asarray(c, float).copy()
        self.pom_in_hand = np.asarray(pom_in_hand, float).copy()
        self.u = hand.tendon_motor(self.c) if u is None else np.asarray(u, float).copy()
        self.options = options
        self.commanded: list[Array] = []

    def perceive(self) -> Array:
        return self.pom_in_hand.copy()

    def execute(self, du: Array) -> bool:
        du = np.asarray(du, float)
        c_new, failed = gamma(self.hand, self.c[None], du[None], self.options)
        if failed[0]:
            return False
        self.pom_in_hand = lambda_pom(self.hand, self.c[None], c_new, self.pom_in_hand)[0]
        self.c = c_new[0]
        self.u = self.u + du
        self.commanded.append(du.copy())
        return True

    def track(self, du: Array, pom_before: Array, pom_after: Array | None) -> Array:
        return self.c.copy()
