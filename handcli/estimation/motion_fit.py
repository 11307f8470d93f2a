"""Fitting the hand and the camera from motion alone: a recording of the object's pose
in a fixed frame (a camera or a motion tracker) beside the motor positions.

Beyond the paper. The paper's model of a run (eq. 5-8): the object is fixed in the
grasp frame, at an unknown pose psi, so the pose seen in the fixed frame after step t is

    z_t = inv(X) G(c_t) psi,     c_t = Gamma(c_{t-1}, du_t)   (eq. 5-7),

with X = ``camera_in_hand``, the fixed frame's pose in the hand frame (a hand-eye
problem when it is unknown: no palm tag, no extrinsic calibration). The unknowns are
the configuration c_0 (2F), psi (6), X (6) and, optionally, hand parameters theta
(:func:`hand_parameters`: the fingers' rest lean, the proximal link length, the
pulley ratios, the contact points, the spring ratio, the motor zeros) under Gaussian
priors centred on the description. Levenberg-Marquardt over every observation, with

    r_t = [ (p(z_t^pred) - p(z_t)) / s_p ;  log(R(z_t)^T R(z_t^pred)) / s_r ]

(s = sigma / sqrt(K_t) for K_t averaged frames), the tendon prior (eq. 16 at c_0,
with the motor zeros as unknowns) and theta / prior_std. The Laplace approximation
(J^T J)^-1 at the optimum, scaled by the cost per residual when it exceeds 1, gives
the reported std. A direction the motion does not reach (the T42's fingers move in
parallel planes, so shifting the camera and the object together along the flexion
axis changes no observation) is held by a weak prior and reported as not identified.

The start: the fit needs c_0, psi and X near the truth. :func:`initial_guess` tries a
grid of configurations consistent with the tendons (eq. 16), scores each by the
rotation angles of the relative motions (invariant under psi and X) and solves the
hand-eye problem z_t = inv(X) G_t psi for the best ones by least squares.

Pure: arrays in, arrays out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.estimation.lm import Evaluation, levenberg_marquardt
from handcli.estimation.pose_residual import pose_of_offset, pose_residuals, psi_of
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.model.motion import gamma
from handcli.model.se3 import (
    average_poses,
    inv,
    make_pose,
    matrix_from_rotvec,
    rotvec_from_matrix,
)

Array = NDArray[np.float64]

WEAK_POSITION_PRIOR = 1.0    # m: the camera's and the object's offsets, never binding
WEAK_ROTATION_PRIOR = math.pi  # rad


@dataclass
class MotionData:
    """Observations of a run for the fit.

    u: (K+1, F) absolute finger-motor positions at each observation (rad, from the
        recording's zero); z: (K+1, 4, 4) the object pose in the fixed frame (m);
    frames: (K+1,) frames averaged into each (1 for a continuous recording);
    t_ns: (K+1,) their times.
    """

    u: Array
    z: Array
    frames: Array
    t_ns: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.u)

    def part(self, lo: int, hi: int) -> MotionData:
        return MotionData(self.u[lo:hi], self.z[lo:hi], self.frames[lo:hi], self.t_ns[lo:hi])

    def thinned(self, n_max: int) -> MotionData:
        """At most n_max observations, evenly spaced (the moves between the kept ones
        are summed: eq. 18 is linear in du, so Gamma of the sum follows the same branch
        for the small moves of a recording)."""
        if len(self) <= n_max:
            return self
        idx = np.unique(np.round(np.linspace(0, len(self) - 1, n_max)).astype(int))
        return MotionData(self.u[idx], self.z[idx], self.frames[idx], self.t_ns[idx])


# --------------------------------------------------------------------------- parameters


def hand_parameters(hand: HandModel, which: str = "all") -> tuple[list[str], Array]:
    """The hand parameters the fit can estimate, and their prior std (P,).

    Per finger f: ``f_lean`` (rad, the rest lean about the flexion axis, + outward),
    ``f_contact_along``, ``f_contact_inward`` (m), ``f_motor_zero`` (rad, the motor
    reading at the true zero minus the recording's); for the hand: ``log_link_proximal``,
    ``log_r_m``, ``log_r_p`` (r_d fixes the scale: eq. 18 only depends on the ratios) and,
    with two fingers (the springs settle a free direction), ``log_k_d``.
    ``which="model"``: only the ratios and the contacts (as :mod:`refine`).
    """
    names: list[str] = []
    std: list[float] = []
    if which == "all":
        for f in hand.finger_names:
            names.append(f"{f}_lean")
            std.append(0.3)
        names.append("log_link_proximal")
        std.append(0.01)           # from CAD: 1 %, about 0.6 mm
    names += ["log_r_m", "log_r_p"]
    std += [0.05, 0.05]
    for f in hand.finger_names:
        names += [f"{f}_contact_along", f"{f}_contact_inward"]
        std += [0.003, 0.003]
    if hand.n_fingers == 2:
        names.append("log_k_d")
        std.append(0.3)
    if which == "all":
        for f in hand.finger_names:
            names.append(f"{f}_motor_zero")
            std.append(0.2)
    return names, np.array(std)


def apply_parameters(hand: HandModel, names: list[str], theta: Array) -> HandModel:
    """The hand with the offsets ``theta`` (P,) of the named parameters applied
    (motor zeros are not part of the hand and are ignored here)."""
    if not names:
        return hand
    v = dict(zip(names, np.asarray(theta, dtype=float).tolist(), strict=True))
    up, inward = hand.up.copy(), hand.inward.copy()
    cst = hand.contact_st.copy()
    for i, f in enumerate(hand.finger_names):
        d = v.get(f"{f}_lean", 0.0)
        if d:
            # leaning outward by d: rotate (up, inward) by -d about the flexion axis
            up[i] = math.cos(d) * hand.up[i] - math.sin(d) * hand.inward[i]
            inward[i] = math.sin(d) * hand.up[i] + math.cos(d) * hand.inward[i]
        cst[i, 0] += v.get(f"{f}_contact_along", 0.0)
        cst[i, 1] += v.get(f"{f}_contact_inward", 0.0)
    return hand.replace(
        up=up, inward=inward, contact_st=cst,
        link_proximal=hand.link_proximal * math.exp(v.get("log_link_proximal", 0.0)),
        r_m=hand.r_m * math.exp(v.get("log_r_m", 0.0)),
        r_p=hand.r_p * math.exp(v.get("log_r_p", 0.0)),
        k_d=hand.k_d * math.exp(v.get("log_k_d", 0.0)))


def _motor_zero_offsets(hand: HandModel, names: list[str], theta: Array) -> Array:
    v = dict(zip(names, np.asarray(theta, dtype=float).tolist(), strict=True))
    return np.array([v.get(f"{f}_motor_zero", 0.0) for f in hand.finger_names])


def is_planar(hand: HandModel, tol: float = 1e-6) -> bool:
    """Whether every finger flexes about parallel axes (the T42): the grasp then moves
    in parallel planes, so motion says nothing of the camera's shift along the axis
    (exactly) and little of its rotation about it (a lean change of the fingers, a shift
    of the start and that rotation nearly cancel: measured, a fit as good as the truth's
    with the camera 4.8 degrees and 21 mm off, far outside its linearised std)."""
    a = hand.axis / np.linalg.norm(hand.axis, axis=1, keepdims=True)
    return bool(np.all(np.linalg.norm(np.cross(a[0], a), axis=1) < tol))


# --------------------------------------------------------------------------- poses


def camera_of(X0: Array, dX: Array) -> Array:
    """camera_in_hand (B, 4, 4) for offsets dX (B, 6) applied in the hand frame:
    X = exp(dX) X0 (dX[:3] is a hand-frame shift of the camera, m). The object's
    offsets and the pose residual: :mod:`handcli.estimation.pose_residual`."""
    return pose_of_offset(dX) @ X0[None]


def chain(hand: HandModel, c0: Array, u: Array) -> tuple[Array, NDArray[np.bool_]]:
    """Configurations (B, K+1, 2F) from c0 (B, 2F) along the motor positions u (K+1, F)
    by Gamma (eq. 7); and which rows failed somewhere (B,)."""
    c = np.array(c0, dtype=float)
    out = [c]
    failed = np.zeros(len(c), dtype=bool)
    du = np.diff(u, axis=0)
    for d in du:
        if np.any(d != 0.0):
            c, f = gamma(hand, c, d)
            failed |= f
        out.append(c)
    return np.stack(out, axis=1), failed


# --------------------------------------------------------------------------- the fit


@dataclass
class MotionFit:
    """Result of :func:`fit_motion` over R runs (recordings) of one hand.

    Per run r: c0s[r] (2F,) configuration at its first observation, rad; cs[r]
    (K_r+1, 2F) along it; cameras[r] (4, 4) camera_in_hand; psis[r] (4, 4) the object
    in the grasp frame; camera_stds[r] (6,) std of the camera's offset [translation m
    (hand frame), rotation rad]. ``c0``, ``c``, ``camera_in_hand``, ``psi``,
    ``camera_std``: those of run 0.
    names / theta / theta_std / prior_std: the fitted hand parameters (offsets from the
    description, shared by the runs) and their std. cov: covariance of every unknown,
    per run [c0 (2F), dpsi (6), dX (6 when fitted)] then theta (P), scaled by the cost
    per residual when it exceeds 1. hand: the description with theta applied.
    """

    c0s: list[Array]
    cs: list[Array]
    cameras: list[Array]
    psis: list[Array]
    camera_stds: list[Array]
    names: list[str]
    theta: Array
    theta_std: Array
    prior_std: Array
    cov: Array
    hand: HandModel
    cost: float
    n_residuals: int
    ok: bool
    iterations: int
    fit_camera: bool = True
    notes: list[str] = field(default_factory=list)

    @property
    def c0(self) -> Array:
        return self.c0s[0]

    @property
    def c(self) -> Array:
        return self.cs[0]

    @property
    def camera_in_hand(self) -> Array:
        return self.cameras[0]

    @property
    def psi(self) -> Array:
        return self.psis[0]

    @property
    def camera_std(self) -> Array:
        return self.camera_stds[0]

    @property
    def cost_per_residual(self) -> float:
        return self.cost / max(self.n_residuals, 1)

    @property
    def motor_zero(self) -> Array:
        return _motor_zero_offsets(self.hand, self.names, self.theta)

    def unidentified(self, ratio: float = 0.7) -> list[str]:
        """Parameters the data barely constrained: posterior std above ``ratio`` x the
        prior's (the prior, not the data, holds them), and camera directions with a std
        above 5 mm or 3 degrees."""
        out = [n for n, s, p in zip(self.names, self.theta_std, self.prior_std, strict=True)
               if s > ratio * p]
        if self.fit_camera:
            labels = ["camera_x", "camera_y", "camera_z", "camera_rx", "camera_ry",
                      "camera_rz"]
            lim = [0.005] * 3 + [math.radians(3.0)] * 3
            planar = is_planar(self.hand)
            for r, cs in enumerate(self.camera_stds):
                pre = "" if len(self.camera_stds) == 1 else f"run{r}_"
                out += [pre + n for n, s, m in zip(labels, cs, lim, strict=True)
                        if s > m or (planar and n in ("camera_x", "camera_rx"))]
        return out


def _residuals(hand: HandModel, names: list[str], data: MotionData, c0: Array,
               psi: Array, X: Array, theta: Array, sigma_p: float, sigma_r: float,
               prior_u: bool, slack: float) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Residuals (B, R) of B hypotheses that share the hand: c0 (B, 2F), psi (B, 4, 4),
    X (B, 4, 4); plus the configurations (B, K+1, 2F) and the failures (B,)."""
    c, failed = chain(hand, c0, data.u)
    G = grasp_frames_of(hand, c.reshape(-1, hand.d_c)).reshape(len(c0), len(data), 4, 4)
    pred = inv(X)[:, None] @ G @ psi[:, None]
    k = np.sqrt(np.maximum(data.frames, 1.0))
    r = pose_residuals(pred, data.z[None], k / sigma_p, k / sigma_r).reshape(len(c0), -1)
    if prior_u:
        zero = _motor_zero_offsets(hand, names, theta)
        th = c0
        tendon = hand.r_p * th[:, 0::2] + hand.r_d * th[:, 1::2] - \
            hand.r_m * (data.u[0] - zero)
        r = np.concatenate([r, tendon / (hand.r_d * slack)], axis=1)
    return r, c, failed


def fit_motion(hand: HandModel, data: MotionData | list[MotionData], c0: Array,
               psi0: Array, X0: Array, *, sigma_p: float = 0.0005, sigma_r: float = 0.01,
               parameters: str = "none", fit_camera: bool = True, prior_scale: float = 1.0,
               prior_u: bool = True, slack: float = 0.05, max_iter: int = 30,
               eps: float = 1e-6, theta0: dict[str, float] | None = None) -> MotionFit:
    """Levenberg-Marquardt on [c0, psi, X per run; theta] over ``data``; see the module
    docstring.

    Args:
        data: one run or a list of runs of the same hand (each with its own start,
            object and camera; the hand parameters are shared).
        c0: (2F,) or (R, 2F) starts, rad; psi0, X0: (4, 4) or (R, 4, 4) starts of the
            object in the grasp frame and of camera_in_hand.
        sigma_p, sigma_r: per-frame noise of the poses (m, rad).
        parameters: "none" (the hand as described), "model" or "all"
            (:func:`hand_parameters`).
        fit_camera: False keeps X0 (a known extrinsic calibration).
        prior_scale: multiplies every hand-parameter prior std.
        prior_u: the tendon prior on c0 (eq. 16 with the motor zeros).
        theta0: where the named hand parameters start (offsets from the description;
            the others start at 0); their priors stay centred on the description.
    """
    if parameters not in ("none", "model", "all"):
        raise InputError(f"parameters: expected none, model or all, found {parameters!r}")
    datas = [data] if isinstance(data, MotionData) else list(data)
    R = len(datas)
    c0s = np.asarray(c0, dtype=float).reshape(R, -1)
    psi0s = np.asarray(psi0, dtype=float).reshape(R, 4, 4)
    X0s = np.asarray(X0, dtype=float).reshape(R, 4, 4)
    d = hand.d_c
    names, pstd = ([], np.zeros(0)) if parameters == "none" else hand_parameters(
        hand, parameters)
    if not prior_u:
        keep = [i for i, nm in enumerate(names) if not nm.endswith("_motor_zero")]
        names, pstd = [names[i] for i in keep], pstd[keep]
    pstd = pstd * prior_scale
    P = len(names)
    nx = 6 if fit_camera else 0
    blk = d + 6 + nx
    n = R * blk + P
    weak = np.concatenate([np.full(3, WEAK_POSITION_PRIOR), np.full(3, WEAK_ROTATION_PRIOR)])
    k_w = [np.sqrt(np.maximum(dt.frames, 1.0)) for dt in datas]
    D = np.eye(6) * eps
    E = np.eye(d) * eps

    def unpack(x: Array, i: int) -> tuple[Array, Array, Array]:
        b = x[i * blk : (i + 1) * blk]
        return b[:d], b[d : d + 6], (b[d + 6 : d + 12] if fit_camera else np.zeros(6))

    def evaluate(x: Array) -> Evaluation[list[Array]] | None:
        """r, J and the runs' configurations (K_r+1, 2F) at x, or None where Gamma
        fails along a run."""
        th = x[R * blk :]
        h = apply_parameters(hand, names, th)
        res, rows, cs = [], [], []
        states = []
        for i, dt in enumerate(datas):
            c0x, dpsi, dX = unpack(x, i)
            psi = psi_of(psi0s[i], dpsi[None])[0]
            X = camera_of(X0s[i], dX[None])[0]
            rows_c = np.concatenate([c0x[None], c0x + E, c0x - E])
            B = len(rows_c)
            r, c, failed = _residuals(h, names, dt, rows_c, np.repeat(psi[None], B, 0),
                                      np.repeat(X[None], B, 0), th, sigma_p, sigma_r,
                                      prior_u, slack)
            if failed[0]:
                return None
            J = np.zeros((r.shape[1], n))
            o = i * blk
            good_c = ~(failed[1 : d + 1] | failed[d + 1 :])
            J[:, o : o + d] = np.where(good_c, ((r[1 : d + 1] - r[d + 1 :]) / (2 * eps)).T, 0.0)
            G = grasp_frames_of(h, c[0])
            kp, kr = k_w[i] / sigma_p, k_w[i] / sigma_r
            psis = psi_of(psi0s[i], dpsi + np.concatenate([D, -D]))
            pred = inv(X)[None, None] @ G[None] @ psis[:, None]
            rp = pose_residuals(pred, dt.z[None], kp, kr).reshape(12, -1)
            J[: rp.shape[1], o + d : o + d + 6] = ((rp[:6] - rp[6:]) / (2 * eps)).T
            if fit_camera:
                Xs = camera_of(X0s[i], dX + np.concatenate([D, -D]))
                pred = inv(Xs)[:, None] @ (G @ psi)[None]
                rx = pose_residuals(pred, dt.z[None], kp, kr).reshape(12, -1)
                J[: rx.shape[1], o + d + 6 : o + d + 12] = ((rx[:6] - rx[6:]) / (2 * eps)).T
            res.append(r[0])
            rows.append(J)
            cs.append(c[0])
            states.append((c0x, psi, X))
        for j in range(P):
            e = np.zeros(P)
            e[j] = eps
            hp = apply_parameters(hand, names, th + e)
            hm = apply_parameters(hand, names, th - e)
            for i, dt in enumerate(datas):
                c0x, psi, X = states[i]
                rp_, _, fp = _residuals(hp, names, dt, c0x[None], psi[None], X[None], th + e,
                                        sigma_p, sigma_r, prior_u, slack)
                rm_, _, fm = _residuals(hm, names, dt, c0x[None], psi[None], X[None], th - e,
                                        sigma_p, sigma_r, prior_u, slack)
                if not (fp[0] or fm[0]):
                    rows[i][:, R * blk + j] = (rp_[0] - rm_[0]) / (2 * eps)
        # priors: weak ones on every offset (a direction the data never reach stays
        # put) and the hand parameters' own
        pr, pJ = [], []
        for i in range(R):
            c0x, dpsi, dX = unpack(x, i)
            o = i * blk
            for off, v in ((d, dpsi), (d + 6, dX)) if fit_camera else ((d, dpsi),):
                Jw = np.zeros((6, n))
                Jw[:, o + off : o + off + 6] = np.diag(1 / weak)
                pr.append(v / weak)
                pJ.append(Jw)
        if P:
            Jt = np.zeros((P, n))
            Jt[:, R * blk :] = np.diag(1 / pstd)
            pr.append(th / pstd)
            pJ.append(Jt)
        return Evaluation(np.concatenate(res + pr), np.concatenate(rows + pJ), cs)

    th0 = np.array([(theta0 or {}).get(nm, 0.0) for nm in names], dtype=float)
    x0 = np.concatenate([np.concatenate([c0s[i], np.zeros(6 + nx)]) for i in range(R)]
                        + [th0])
    first = evaluate(x0)
    if first is None:
        raise InputError("the motion model (Gamma) cannot follow the recorded motor moves "
                         "from the initial configuration (a joint limit or a singular "
                         "grasp): the hand description does not describe this hand")
    n_prior = R * (6 + nx) + P
    fit = levenberg_marquardt(evaluate, x0, first, max_iter=max_iter, ftol=1e-9)
    x, r, J, cs, cost, it = fit.x, fit.at.r, fit.at.J, fit.at.extra, fit.cost, fit.iterations
    info = J.T @ J
    try:
        cov = np.linalg.inv(info)
        ok = bool(np.all(np.isfinite(cov)))
    except np.linalg.LinAlgError:
        cov, ok = np.full((n, n), np.inf), False
    n_res = len(r) - n_prior         # data residuals (and the tendon prior)
    cpr = cost / max(n_res, 1)
    if cpr > 1.0:
        cov = cov * cpr
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    th = x[R * blk :]
    c0_out, cams, psis, cam_std = [], [], [], []
    for i in range(R):
        c0x, dpsi, dX = unpack(x, i)
        c0_out.append(c0x.copy())
        cams.append(camera_of(X0s[i], dX[None])[0])
        psis.append(psi_of(psi0s[i], dpsi[None])[0])
        o = i * blk
        if fit_camera and ok:
            # the camera position p = R(w) p0 + t moves by dt + dw x p: its std, and the
            # rotation's
            p = cams[-1][:3, 3]
            L = np.concatenate([np.eye(3), -np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]],
                                                     [-p[1], p[0], 0]])], axis=1)
            Cx = cov[o + d + 6 : o + d + 12, o + d + 6 : o + d + 12]
            cam_std.append(np.concatenate([np.sqrt(np.maximum(np.diag(L @ Cx @ L.T), 0)),
                                           std[o + d + 9 : o + d + 12]]))
        else:
            cam_std.append(np.zeros(6) if not fit_camera else np.full(6, np.inf))
    return MotionFit(c0_out, cs, cams, psis, cam_std, names, th.copy(), std[R * blk :],
                     pstd, cov, apply_parameters(hand, names, th), cost, n_res, ok, it,
                     fit_camera)


# --------------------------------------------------------------------------- the start


def _angles(T: Array) -> Array:
    """Rotation angle of each relative pose inv(T_0) T_t (K,), rad."""
    rel = np.swapaxes(T[..., :1, :3, :3], -1, -2) @ T[..., :3, :3]
    return np.linalg.norm(rotvec_from_matrix(rel), axis=-1)


def solve_hand_eye(G: Array, Z: Array, starts: int = 6, rng: np.random.Generator | None
                   = None) -> tuple[Array, Array, float]:
    """X (camera_in_hand) and psi with Z_t ~= inv(X) G_t psi for poses G, Z (K, 4, 4),
    i.e. X Z_t = G_t psi (the robot-world hand-eye problem).

    Rotations first in closed form: R_X R_Zt = R_Gt R_psi is linear in the 18 entries
    of (R_X, R_psi), solved by the smallest right singular vector of the stacked system
    and projected on SO(3); then translations by linear least squares, and the
    rotation of psi polished by least squares over the position residuals (from the
    closed form and ``starts`` random rotations: a planar motion leaves the closed form
    a family of solutions). Returns (X, psi, rms position residual in m).

    The polish works on :func:`_hand_eye_position_residual`, a 10-vector with the norm
    of the 3K position residuals, so that its cost does not grow with K.
    """
    from scipy.optimize import least_squares

    rng = rng if rng is not None else np.random.default_rng(0)
    K = len(G)
    RG, RZ = G[:, :3, :3], Z[:, :3, :3]
    solve, short = _hand_eye_position_residual(G, Z)

    def fun(w: Array) -> Array:
        return short(matrix_from_rotvec(w)) / 0.001

    def jac(w: Array) -> Array:
        # scipy's forward difference ("2-point", its step), the four points in one batch
        h = _FD_STEP * np.where(w >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(w))
        h = (w + h) - w
        r = short(matrix_from_rotvec(np.concatenate([w[None], w + np.diag(h)]))) / 0.001
        return ((r[1:] - r[0]) / h[:, None]).T

    # closed form: vec(R_X R_Z) = (R_Z^T kron I) vec(R_X), vec(R_G R_psi) = (I kron R_G)
    # vec(R_psi) (column-major vec)
    rows = [np.concatenate([np.kron(RZ[k].T, np.eye(3)), -np.kron(np.eye(3), RG[k])], 1)
            for k in range(K)]
    v = np.linalg.svd(np.concatenate(rows), full_matrices=False)[2][-1]
    Rpsi0 = v[9:].reshape(3, 3, order="F")
    Rpsi0 = _project_so3(Rpsi0 * np.sign(np.linalg.det(Rpsi0) or 1.0))
    cands = [rotvec_from_matrix(Rpsi0[None])[0]] + [
        rotvec_from_matrix(matrix_from_rotvec(rng.normal(size=(1, 3)) * 2.0))[0]
        for _ in range(starts)]
    best = None
    for w0 in cands:
        sol = least_squares(fun, w0, jac=jac, method="lm", max_nfev=60)
        if best is None or sol.cost < best.cost:
            best = sol
        if best.cost < 1.0 * K:      # about the noise: done
            break
    Rpsi = matrix_from_rotvec(best.x[None])[0]
    RX, t, res_t = solve(Rpsi)
    return make_pose(RX, t[:3]), make_pose(Rpsi, t[3:]), float(np.sqrt(np.mean(res_t**2) * 3))


_FD_STEP = float(np.finfo(float).eps) ** 0.5
"""Relative step of the hand-eye polish's forward differences (scipy's default)."""


def _project_so3(M: Array) -> Array:
    """The rotations nearest to M (..., 3, 3) in the Frobenius norm."""
    U, _, Vt = np.linalg.svd(M)
    U = U.copy()
    U[..., :, 2] *= np.sign(np.linalg.det(U @ Vt))[..., None]      # U diag(1, 1, d) Vt
    return U @ Vt


def _hand_eye_position_residual(G: Array, Z: Array) -> tuple[Any, Any]:
    """The position part of X Z_t = G_t psi for a given rotation R_psi, two ways.

    R_X is the rotation nearest to sum_t R_Gt R_psi R_Zt^T; the translations (t_X,
    t_psi) then solve the linear least-squares problem A s = b, A = [I, -R_Gt] (3K, 6),
    b_t = t_Gt - R_X t_Zt. Returns ``solve(R_psi) -> (R_X, s (6,), A s - b (3K,))`` and
    ``short(R_psi (..., 3, 3)) -> r (..., 10)`` with ||r|| = ||A s - b||: b = B y is linear in
    y = (1, -vec R_X) (B is (3K, 10)), so with P the projection on A's columns,
    ||(I - P) B y|| = ||R y|| for R the triangular factor of (I - P) B. The sum over t
    is done once, here; each call of ``short`` costs O(1) in K.
    """
    K = len(G)
    RG, tG, RZ, tZ = G[:, :3, :3], G[:, :3, 3], Z[:, :3, :3], Z[:, :3, 3]
    A_t = np.concatenate([np.repeat(np.eye(3)[None], K, 0), -RG], axis=2).reshape(-1, 6)
    # one SVD of A for both its pseudo-inverse and the projection on its columns (the
    # singular values kept as np.linalg.pinv(A, rcond=1e-6) keeps them)
    U, sv, Vt = np.linalg.svd(A_t, full_matrices=False)
    keep = sv > 1e-6 * sv[0]
    U, pinv = U[:, keep], (Vt[keep].T / sv[keep]) @ U[:, keep].T
    T = np.einsum("kij,kml->ijlm", RG, RZ)        # sum_t R_Gt[i, j] R_Zt[m, l]
    # B's columns: t_G, then for entry (a, c) of R_X the vector with t_Zt[c] at row 3t+a
    B = np.zeros((K, 3, 10))
    B[:, :, 0] = tG
    for a in range(3):
        B[:, a, 1 + 3 * a : 4 + 3 * a] = tZ
    B = B.reshape(3 * K, 10)
    R = np.linalg.qr(B - U @ (U.T @ B), mode="r")

    def rotation_x(Rpsi: Array) -> Array:
        return _project_so3(np.einsum("...jl,ijlm->...im", Rpsi, T))

    def solve(Rpsi: Array) -> tuple[Array, Array, Array]:
        RX = rotation_x(Rpsi)
        b = (tG - tZ @ RX.T).reshape(-1)
        sol = pinv @ b
        return RX, sol, A_t @ sol - b

    def short(Rpsi: Array) -> Array:
        RX = rotation_x(Rpsi)
        y = np.concatenate([np.ones((*RX.shape[:-2], 1)), -RX.reshape(*RX.shape[:-2], 9)],
                           axis=-1)
        return y @ R.T

    return solve, short


def tendon_grid(hand: HandModel, u0: Array, n: int = 10) -> Array:
    """Configurations (M, 2F) consistent with the tendons at u0 (eq. 16): per finger a
    grid of proximal angles inside the limits, the distal angle from the tendon,
    keeping those inside the distal limits; the product over fingers."""
    per = []
    for i in range(hand.n_fingers):
        thp = np.linspace(hand.limits[0, 0] + 0.05, hand.limits[0, 1] - 0.05, n)
        thd = (hand.r_m * u0[i] - hand.r_p * thp) / hand.r_d
        ok = (thd > hand.limits[1, 0] + 0.02) & (thd < hand.limits[1, 1] - 0.02)
        if not ok.any():        # the zero is off: spread the distal angle instead
            thp = np.repeat(np.linspace(hand.limits[0, 0] + 0.05,
                                        hand.limits[0, 1] - 0.05, n), 3)
            thd = np.tile(np.linspace(0.1, hand.limits[1, 1] - 0.1, 3), n)
            ok = np.ones(len(thp), dtype=bool)
        per.append(np.stack([thp[ok], thd[ok]], axis=1))
    grids = np.meshgrid(*[np.arange(len(p)) for p in per], indexing="ij")
    idx = [g.reshape(-1) for g in grids]
    return np.concatenate([per[i][idx[i]] for i in range(hand.n_fingers)], axis=1)


def initial_guess(hand: HandModel, data: MotionData, *, n_grid: int = 12, keep: int = 6,
                  camera_in_hand: Array | None = None, rng: np.random.Generator | None = None,
                  sigma_p: float = 0.0005, sigma_r: float = 0.01, polish: int = 6,
                  ) -> tuple[Array, Array, Array]:
    """(c0 (2F,), psi (4, 4), camera_in_hand (4, 4)) to start :func:`fit_motion` from.

    Configurations from :func:`tendon_grid`, chained along the data by Gamma; those
    Gamma follows are ranked by how well the rotation angles of their grasp frames'
    relative motions match the observed ones (invariant under psi and X); for the
    ``keep`` best the hand-eye problem is solved (:func:`solve_hand_eye`; with a known
    ``camera_in_hand`` only psi, as the mean of inv(G_t) X z_t) and polished by
    ``polish`` iterations of the fixed-hand fit; the lowest cost wins.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    cand = tendon_grid(hand, data.u[0], n_grid)
    c, failed = chain(hand, cand, data.u)
    if failed.all():
        raise InputError(f"the motion model (Gamma) of hand {hand.name!r} fails on the "
                         "recorded motor moves from every configuration tried (joint "
                         "limits or singular grasps): the description does not describe "
                         "this hand (rest lean, link lengths, motor zeros and signs?)")
    cand, c = cand[~failed], c[~failed]
    G = grasp_frames_of(hand, c.reshape(-1, hand.d_c)).reshape(len(cand), len(data), 4, 4)
    good = np.all(np.isfinite(G), axis=(1, 2, 3))
    cand, G = cand[good], G[good]
    a_obs = _angles(data.z)
    score = np.sum((_angles(G) - a_obs[None]) ** 2, axis=1)
    best = None
    for i in np.argsort(score)[:keep]:
        if camera_in_hand is not None:
            psi = average_poses(inv(G[i]) @ camera_in_hand[None] @ data.z)
            X = camera_in_hand
        else:
            X, psi, _ = solve_hand_eye(G[i], data.z, rng=rng)
        try:
            f = fit_motion(hand, data, cand[i], psi, X, sigma_p=sigma_p, sigma_r=sigma_r,
                           fit_camera=camera_in_hand is None, max_iter=polish)
        except InputError:
            continue
        if best is None or f.cost < best.cost:
            best = f
    if best is None:
        raise InputError(f"the motion model (Gamma) of hand {hand.name!r} cannot follow "
                         "the recorded moves from any start that matches the observed "
                         "rotations")
    return best.c0, best.psi, best.camera_in_hand
