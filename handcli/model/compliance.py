"""Gamma with an elastic tendon (extends eq. 7, 16, 18), batched over particles.

The paper's motion model takes the tendon as inextensible: a motor move du changes
each finger's tendon length l = r_p th_p + r_d th_d by exactly r_m du (eq. 18). A
real tendon stretches under the tension that holds the grasp. Here each finger's
tendon is a one-sided spring of stiffness k (N/m) between the motor pulley and the
finger, with stretch

    s_i(c) = r_m u_i - (r_p th_pi + r_d th_di)        (m; > 0 taut, <= 0 slack)  (C1)

and the quasi-static configuration minimises the hand's whole elastic energy

    E(c) = sum_i 0.5 k_p th_pi^2 + 0.5 k_d th_di^2 + 0.5 k_i max(s_i(c), 0)^2      (C2)

subject to the rigidity of the grasp (eq. 6): the pairwise distances between the
fingers' contact centres stay what they were at c_prev. The tension is
T_i = k_i max(s_i, 0) (N). E extends eq. 15; (C1) is eq. 16 with a stretch, and
k -> inf gives s -> 0, i.e. eq. 16 and, incrementally, eq. 18. Units: k_p, k_d are
the description's springs times ``spring_scale`` in N m/rad (the physics world's
convention, docs/physics-world.md); the rigid Gamma needs only their ratio, this
model needs their size against k r^2.

**Which stretch at c_prev.** r_m u_i is only known up to the motor calibration, and
a particle's c_prev is a hypothesis. Three choices, by argument:

- ``stretch_prev`` given, (M, F) m: s(c) = stretch_prev + r_m du - (l(c) - l(c_prev));
- ``u_prev`` given, (F,) or (M, F) absolute motor positions from the calibrated zero:
  stretch_prev = r_m u_prev - l(c_prev) (eq. C1 as it stands);
- neither (default): the stretch that holds c_prev at rest in its own grasp, T/k with
  the tensions T of :func:`equilibrium_tension` (C4). Then du = 0 leaves c_prev where
  it is (Model O), and k = inf gives exactly the rigid Gamma.

**How it is solved.** The tendons enter as compliant constraints with multipliers T:

    K c - A^T T + J(c)^T lam = 0          (stationarity of E + lam . h, 2F rows)  (C3a)
    s(c) - T / k = 0     (taut)    or    T = 0    (slack)         (F rows)        (C3b)
    h(c) = 0             (eq. 6, one row per finger pair)         (P rows)        (C3c)

with K = diag(k_p, k_d, ...), A the (F, 2F) pulley matrix (row i: r_p, r_d at finger
i's joints), J the rigidity Jacobian and h_fg = (|c_f - c_g|^2 - D_fg^2) / (2 D_fg).
1/k = 0 is allowed, so k = inf is eq. 18 itself, not a stiff penalty. The one-sided
tendon is a complementarity (T >= 0, T/k - s >= 0, their product 0), solved by
semismooth Newton on min(T, alpha (T/k - s)) = 0: a finger is slack in an iteration
when its tension would be below alpha (T/k - s), alpha = k_p / r_p^2. Newton runs
on the whole (2F + F + P) KKT system with the exact Lagrangian Hessian (a dense LU
per particle: the numba kernel of :mod:`handcli.model._compliance_kernels`, or the
batched numpy reference with ``compiled=False``), from (c_prev, rest T and lam), with
the same trust region, failure flags and continuation as the rigid Gamma
(:class:`handcli.model.motion.GammaOptions`). A solution must be a minimum on the
constraint manifold (:func:`stable`); failure codes are in :data:`REASON`.
docs/compliance.md has the measured effect.

**The stretch band (the compliant eq. 16).** Under a grasp each finger's tendon holds
its springs and the contact load: per joint j in {p, d}

    T r_j = k_j th_j + tau_j,   0 <= tau_j <= f_max R_j(c)                        (C5)

(tau_j: the opening torque of the fingertip's contact force at joint j; R_j: the
distance from joint j to the contact point; f_max: the largest fingertip force).
So T lies in [max_j k_j th_j / r_j, min_j (k_j th_j + f_max R_j) / r_j], and the
stretch s = T / k in that band over k: the joint-implied tendon length l(c) lies in
[r_m u - s_hi, r_m u - s_lo] (:func:`stretch_band`).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handcli.errors import InputError
from handcli.model.gamma_options import DEFAULT_OPTIONS, GammaOptions
from handcli.model.hand import HandModel
from handcli.model.kinematics import _planar, _to_hand, contacts_jacobian

try:  # the compiled kernel is optional: without numba the numpy path is used
    from handcli.model import _compliance_kernels as _ck
except ImportError:  # pragma: no cover - numba is a declared dependency
    _ck = None  # type: ignore[assignment]

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


MAX_TIP_FORCE = 16.0
"""The fingertip force bound of the stretch band (eq. C5), N, where none is given:
twice the physics world's default grip force."""


@dataclass(frozen=True)
class TendonModel:
    """The elastic tendon and spring units of :func:`compliant_gamma`.

    k_tendon: tendon stiffness, N/m: a scalar (every finger), (F,) per finger or
        (M, F) per particle; ``inf`` is the inextensible tendon of eq. 18.
    spring_scale: the description's k_p, k_d times this are the joint springs, N m/rad.
    one_sided: a slack tendon carries no force (True); False: a bilateral spring (or,
        at k = inf, a bilateral constraint, exactly the rigid Gamma's eq. 18).
    """

    k_tendon: float | Array = 2.0e5
    spring_scale: float = 1.0
    one_sided: bool = True


def _pairs(n_fingers: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    f, g = np.triu_indices(n_fingers, k=1)
    return f.astype(np.int64), g.astype(np.int64)


def _stiffness(hand: HandModel, k_tendon: float | ArrayLike, M: int) -> Array:
    """Validated tendon stiffness broadcast to (M, F), N/m (inf allowed)."""
    k = np.asarray(k_tendon, dtype=float)
    F = hand.n_fingers
    if k.ndim > 2 or (k.ndim >= 1 and k.shape[-1] != F) or (k.ndim == 2 and k.shape[0] != M):
        raise InputError(f"k_tendon: expected a scalar, ({F},) or ({M}, {F}) stiffness in "
                         f"N/m, found shape {k.shape}")
    if np.any(np.isnan(k)) or np.any(k <= 0):
        raise InputError(f"k_tendon: expected stiffness > 0 N/m (inf for an inextensible "
                         f"tendon), found {k.ravel()[np.flatnonzero(~(k > 0))[:1]]}")
    return np.broadcast_to(k, (M, F)).astype(float)


def joint_springs(hand: HandModel, spring_scale: float = 1.0) -> tuple[float, float]:
    """(k_p, k_d) of the description times ``spring_scale``, N m/rad."""
    if not (np.isfinite(spring_scale) and spring_scale > 0):
        raise InputError(f"spring_scale: expected a finite value > 0 (N m/rad per unit of "
                         f"the description's springs), found {spring_scale!r}")
    return hand.k_p * spring_scale, hand.k_d * spring_scale


def tendon_length(hand: HandModel, c: ArrayLike) -> Array:
    """Joint-implied tendon lengths l = r_p th_p + r_d th_d (eq. 16), (M, F) m, of c (M, 2F)."""
    c = np.asarray(c, dtype=float)
    return hand.r_p * c[..., 0::2] + hand.r_d * c[..., 1::2]


def _geometry(hand: HandModel, c: Array, order: int) -> tuple:
    """Contact centres and their derivatives in the hand frame for c (M, 2F).

    Returns (cen (M,F,3), d (M,F,3,2) [d/dth_p, d/dth_d]) and with order 2 also
    (dd (M,F,3,3): [d2/dth_p2, d2/dth_p dth_d = d2/dth_d2] as the prox part and the
    shared part: index 0 = d2/dth_p2, 1 = d2/dth_p dth_d, 2 = d2/dth_d2).
    """
    parts = _planar(hand, c[:, 0::2], c[:, 1::2], 2 if order >= 2 else 1)
    cen = hand.base + _to_hand(hand, parts[0])
    d = np.stack([_to_hand(hand, parts[1]), _to_hand(hand, parts[2])], axis=-1)
    if order < 2:
        return cen, d
    phiphi = _to_hand(hand, parts[4])
    dd = np.stack([_to_hand(hand, parts[3]) + phiphi, phiphi, phiphi], axis=-1)
    return cen, d, dd


def _rigidity(hand: HandModel, c: Array, D: Array, order: int) -> tuple:
    """h (M, P) of eq. 6 (~ distance error, m), its Jacobian J (M, P, 2F) and, with
    order 2, each pair's Hessian (M, P, 2F, 2F) (nonzero only in its two fingers' blocks)."""
    M, n = c.shape
    fi, gi = _pairs(hand.n_fingers)
    P = len(fi)
    geo = _geometry(hand, c, order)
    cen, d = geo[0], geo[1]
    diff = cen[:, fi] - cen[:, gi]                                      # (M, P, 3)
    h = (np.einsum("mpk,mpk->mp", diff, diff) - D**2) / (2.0 * D)
    J = np.zeros((M, P, n))
    gf = np.einsum("mpk,mpkj->mpj", diff, d[:, fi]) / D[..., None]      # (M, P, 2)
    gg = -np.einsum("mpk,mpkj->mpj", diff, d[:, gi]) / D[..., None]
    rows = np.arange(P)
    for j in range(2):
        J[:, rows, 2 * fi + j] = gf[..., j]
        J[:, rows, 2 * gi + j] = gg[..., j]
    if order < 2:
        return h, J
    dd = geo[2]
    Hh = np.zeros((M, P, n, n))
    df, dg = d[:, fi], d[:, gi]                                         # (M, P, 3, 2)
    # second derivatives of |diff|^2 / (2D): (d_a . d_b + diff . d2_ab) / D per block
    ff = np.einsum("mpka,mpkb->mpab", df, df)
    gg2 = np.einsum("mpka,mpkb->mpab", dg, dg)
    fg = -np.einsum("mpka,mpkb->mpab", df, dg)
    sf = np.einsum("mpk,mpkj->mpj", diff, dd[:, fi])                   # (M, P, 3)
    sg = -np.einsum("mpk,mpkj->mpj", diff, dd[:, gi])
    for blk, s2 in ((ff, sf), (gg2, sg)):
        blk[..., 0, 0] += s2[..., 0]
        blk[..., 0, 1] += s2[..., 1]
        blk[..., 1, 0] += s2[..., 1]
        blk[..., 1, 1] += s2[..., 2]
    inv = 1.0 / D[..., None, None]
    for p in range(P):
        f, g = 2 * fi[p], 2 * gi[p]
        Hh[:, p, f:f + 2, f:f + 2] = ff[:, p] * inv[:, p]
        Hh[:, p, g:g + 2, g:g + 2] = gg2[:, p] * inv[:, p]
        Hh[:, p, f:f + 2, g:g + 2] = fg[:, p] * inv[:, p]
        Hh[:, p, g:g + 2, f:f + 2] = np.swapaxes(fg[:, p], -1, -2) * inv[:, p]
    return h, J, Hh


def pair_distances(hand: HandModel, c: ArrayLike) -> Array:
    """Distances between the fingers' contact centres (M, P), m: the targets of eq. 6."""
    c = np.asarray(c, dtype=float)
    cen, _ = _geometry(hand, c, 1)
    fi, gi = _pairs(hand.n_fingers)
    return np.linalg.norm(cen[:, fi] - cen[:, gi], axis=-1)


def _pulley_matrix(hand: HandModel) -> Array:
    F = hand.n_fingers
    A = np.zeros((F, 2 * F))
    A[np.arange(F), 2 * np.arange(F)] = hand.r_p
    A[np.arange(F), 2 * np.arange(F) + 1] = hand.r_d
    return A


def equilibrium_tension(hand: HandModel, c: ArrayLike, spring_scale: float = 1.0
                        ) -> tuple[Array, Array, Array]:
    """Tendon tensions and grasp forces that hold c at rest under a rigid grasp (C4).

    Solves K c - A^T T + J(c)^T lam = 0 (eq. C3a) for (T, lam) in least squares: 2F
    equations in F + P unknowns (square for three fingers; for two fingers one
    equation more than unknowns, and the residual says how far c is from a rest state).

    Args:
        c: (M, 2F) joint angles, rad.
    Returns:
        T: (M, F) tendon tensions, N (negative: the tendon would have to push).
        lam: (M, P) rigidity multipliers, N (per unit of the eq. 6 distance error).
        residual: (M,) |K c - A^T T + J^T lam|, N m (0 for three fingers unless singular).
    """
    c = np.atleast_2d(np.asarray(c, dtype=float))
    kp, kd = joint_springs(hand, spring_scale)
    M, n = c.shape
    F = hand.n_fingers
    D = np.maximum(pair_distances(hand, c), 1e-9)
    _, J = _rigidity(hand, c, D, 1)
    A = _pulley_matrix(hand)
    B = np.concatenate([np.broadcast_to(A.T, (M, n, F)), -np.swapaxes(J, 1, 2)], axis=2)
    rhs = np.empty((M, n))
    rhs[:, 0::2] = kp * c[:, 0::2]
    rhs[:, 1::2] = kd * c[:, 1::2]
    # normal equations with a tiny ridge (well conditioned: columns are pulleys and
    # contact directions), batched
    BtB = np.einsum("mik,mil->mkl", B, B)
    scale = np.einsum("mkk->m", BtB)[:, None, None] / BtB.shape[1]
    sol = np.linalg.solve(BtB + 1e-14 * scale * np.eye(BtB.shape[1]),
                          np.einsum("mik,mi->mk", B, rhs)[..., None])[..., 0]
    res = np.linalg.norm(np.einsum("mik,mk->mi", B, sol) - rhs, axis=1)
    return sol[:, :F], sol[:, F:], res


def _start(hand: HandModel, c_prev: Array, k: Array, s_given: Array | None,
           spring_scale: float) -> tuple[Array, Array, Array]:
    """(stretch at c_prev (M, F) m, start tension T0 (M, F) N, start lam0 (M, P)).

    s_given None: the rest state of eq. C4 (T0 = its tension, stretch T0 / k). Else the
    given stretch, T0 = k max(s, 0) (for k = inf the rest tension)."""
    T_eq, lam, _ = equilibrium_tension(hand, c_prev, spring_scale)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if s_given is None:
            return np.where(np.isinf(k), 0.0, T_eq / k), T_eq, lam
        T0 = np.where(np.isinf(k), T_eq, k * np.maximum(s_given, 0.0))
    return s_given, np.where(np.isfinite(T0), T0, 0.0), lam


def _stretch_argument(hand: HandModel, c_prev: Array, stretch_prev: ArrayLike | None,
                      u_prev: ArrayLike | None) -> Array | None:
    """The stretch at c_prev (M, F) m from stretch_prev or u_prev (eq. C1), or None."""
    M, F = c_prev.shape[0], hand.n_fingers
    if stretch_prev is not None and u_prev is not None:
        raise InputError("compliant_gamma: give stretch_prev or u_prev, not both")
    if stretch_prev is None and u_prev is None:
        return None
    name = "stretch_prev" if stretch_prev is not None else "u_prev"
    v = np.asarray(stretch_prev if stretch_prev is not None else u_prev, dtype=float)
    if v.shape not in ((F,), (M, F)):
        what = "tendon stretch, m" if stretch_prev is not None else "motor positions, rad"
        raise InputError(f"{name}: expected ({F},) or ({M}, {F}) {what}, found shape "
                         f"{v.shape}")
    v = np.broadcast_to(v, (M, F)).astype(float)
    if u_prev is not None:
        v = hand.r_m * v - tendon_length(hand, c_prev)
    return v


def compliant_gamma(hand: HandModel, c_prev: ArrayLike, du: ArrayLike,
                    k_tendon: float | ArrayLike = 2.0e5, *,
                    stretch_prev: ArrayLike | None = None, u_prev: ArrayLike | None = None,
                    spring_scale: float = 1.0, one_sided: bool = True,
                    options: GammaOptions = DEFAULT_OPTIONS, compiled: bool = True,
                    with_tension: bool = False) -> tuple:
    """Gamma with elastic tendons: the configurations after a motor move (eq. C2, C3).

    Args:
        hand: the hand model (pulleys, springs, geometry, limits).
        c_prev: (M, 2F) configurations before the move, rad.
        du: (F,) or (M, F) finger-motor increments, rad of motor shaft.
        k_tendon: tendon stiffness, N/m: scalar, (F,) or (M, F); inf: inextensible.
        stretch_prev: (F,) or (M, F) tendon stretch at c_prev, m (module docstring).
        u_prev: (F,) or (M, F) absolute motor positions at c_prev, rad (instead of
            stretch_prev; the stretch is then r_m u_prev - l(c_prev), eq. C1).
            Neither: the stretch that holds c_prev at rest (C4).
        spring_scale: k_p, k_d of the description times this, N m/rad.
        one_sided: a slack tendon carries no force.
        options: Newton settings, as for :func:`handcli.model.motion.gamma`.
        compiled: use the numba kernel (False: the batched numpy implementation).
        with_tension: also return the tendon tensions at c_new.
    Returns:
        c_new: (M, 2F) configurations after the move, rad; always finite (a failed
            particle keeps c_prev, non-finite entries 0).
        failed: (M,) True where Newton did not converge, the KKT matrix was singular,
            the solution is not a minimum (an unstable grasp), the step jumped by more
            than options.max_joint_step or left the joint limits.
        tension: only with ``with_tension``: (M, F) tendon tensions at c_new, N
            (the start tensions at c_prev for failed particles).
    """
    c_prev = np.atleast_2d(np.asarray(c_prev, dtype=float))
    F = hand.n_fingers
    if c_prev.ndim != 2 or c_prev.shape[1] != 2 * F:
        raise InputError(f"c_prev: expected (M, {2 * F}) joint angles, rad, found shape "
                         f"{c_prev.shape}")
    M = c_prev.shape[0]
    du = np.asarray(du, dtype=float)
    if du.shape not in ((F,), (M, F)):
        raise InputError(f"du: expected ({F},) or ({M}, {F}) motor increments, rad, found "
                         f"shape {du.shape}")
    du = np.broadcast_to(du, (M, F))
    k = _stiffness(hand, k_tendon, M)
    joint_springs(hand, spring_scale)              # validates spring_scale
    s_given = _stretch_argument(hand, c_prev, stretch_prev, u_prev)
    bad = ~np.all(np.isfinite(c_prev), axis=1) | ~np.all(np.isfinite(du), axis=1)
    if s_given is not None:
        bad |= ~np.all(np.isfinite(s_given), axis=1)
        s_given = np.where(bad[:, None], 0.0, s_given)
    c_safe = np.where(bad[:, None], 0.3, c_prev)
    du_safe = np.where(bad[:, None], 0.0, du)
    c_new, T, reason, curv, s_prev = _solve(hand, c_safe, du_safe, k, s_given, spring_scale,
                                            one_sided, options, compiled)
    failed = (reason > 0) | bad
    # retried by continuation: failures of the solve and sharp turns; not a saddle, nor
    # a particle whose c_prev is one (the branch ends: continuation meets the same fold)
    hard = (((reason > 0) & (reason < 4)) | (curv > options.continuation_curvature)) & ~bad
    if options.substeps > 1 and hard.any():
        idx = np.flatnonzero(hard)
        c, s, kk = c_safe[idx], s_prev[idx], k[idx]
        part = du_safe[idx] / options.substeps
        fl = np.zeros(len(idx), dtype=bool)
        T_i = T[idx]
        for _ in range(options.substeps):
            c2, T_i, r, _, _ = _solve(hand, c, part, kk, s, spring_scale, one_sided, options,
                                      compiled)
            f = r > 0
            # the stretch carried to the next part (eq. C1 at the new configuration)
            s = s + hand.r_m * part - (tendon_length(hand, c2) - tendon_length(hand, c))
            c = c2
            fl |= f      # each part checked for a jump (max_joint_step), not the path
        c_new[idx] = np.where(fl[:, None], c_safe[idx], c)
        T[idx] = np.where(fl[:, None], T[idx], T_i)
        failed[idx] = fl
    c_new = np.where(failed[:, None], np.where(np.isfinite(c_prev), c_prev, 0.0), c_new)
    if with_tension:
        return c_new, failed, np.where(bad[:, None], 0.0, T)
    return c_new, failed


def _solve(hand: HandModel, c_prev: Array, du: Array, k: Array, s_given: Array | None,
           spring_scale: float, one_sided: bool, options: GammaOptions, compiled: bool
           ) -> tuple[Array, Array, BoolArray, Array, Array]:
    """One solve of (C3) without continuation, by the kernel or numpy.

    Returns c_new (M, 2F), T (M, F) N, the failure reason (M,) int8 (:data:`REASON`),
    curvature (M,) rad, and the stretch at c_prev that was used (M, F) m.
    """
    if compiled and _ck is not None:
        kp, kd = joint_springs(hand, spring_scale)
        w = np.where(np.isinf(k), 0.0, 1.0 / k)
        mode = 0 if s_given is None else 1
        s_arr = np.zeros_like(w) if s_given is None else np.ascontiguousarray(s_given)
        c_new, T, failed, curv, s_prev = _ck.compliant(
            np.ascontiguousarray(c_prev), np.ascontiguousarray(du), np.ascontiguousarray(w),
            s_arr, mode, one_sided, hand.base, hand.up, hand.inward, hand.contact_st,
            hand.link_proximal, hand.r_m, hand.r_p, hand.r_d, kp, kd, hand.limits,
            options.max_iter, options.tol_h, options.tol_x, options.max_newton_step,
            options.max_joint_step, options.limit_slack)
        return c_new, T, failed, curv, s_prev
    s_prev, T0, lam0 = _start(hand, c_prev, k, s_given, spring_scale)
    c_new, T, failed, curv = _solve_numpy(hand, c_prev, s_prev, du, k, T0, lam0,
                                          spring_scale, one_sided, options)
    return c_new, T, failed, curv, s_prev


def _solve_numpy(hand: HandModel, c_prev: Array, s_prev: Array, du: Array, k: Array, T0: Array,
           lam0: Array, spring_scale: float, one_sided: bool, options: GammaOptions
           ) -> tuple[Array, Array, BoolArray, Array]:
    """One semismooth Newton solve of (C3) from c_prev; no continuation.

    Returns c_new (M, 2F), T (M, F) N, the failure reason (M,) int8 (:data:`REASON`),
    curvature (M,) rad (distance of the solution from the first Newton step's prediction).
    """
    kp, kd = joint_springs(hand, spring_scale)
    M, n = c_prev.shape
    F = hand.n_fingers
    fi, _ = _pairs(F)
    P = len(fi)
    N = n + F + P
    A = _pulley_matrix(hand)
    Kdiag = np.tile([kp, kd], F)
    w = np.where(np.isinf(k), 0.0, 1.0 / k)                      # compliance, m/N
    alpha = kp / hand.r_p**2                                      # N/m, row scale of (C3b)
    D = np.maximum(pair_distances(hand, c_prev), 1e-9)
    sigma = s_prev + hand.r_m * du + tendon_length(hand, c_prev)  # s(c) = sigma - l(c)
    c = c_prev.copy()
    T = T0.copy()
    lam = lam0.copy()
    converged = np.zeros(M, dtype=bool)
    singular = np.zeros(M, dtype=bool)
    tangent = None
    iF = np.arange(F)
    for _ in range(options.max_iter):
        h, J, Hh = _rigidity(hand, c, D, 2)
        s = sigma - tendon_length(hand, c)
        g = w * T - s                                             # (C3b) as T/k - s
        taut = np.ones((M, F), dtype=bool) if not one_sided else (T > alpha * g)
        R1 = Kdiag * c - T @ A + np.einsum("mpi,mp->mi", J, lam)
        R2 = np.where(taut, alpha * g, T)
        R3 = h
        Kmat = np.zeros((M, N, N))
        Kmat[:, :n, :n] = np.diag(Kdiag) + np.einsum("mp,mpij->mij", lam, Hh)
        Kmat[:, :n, n:n + F] = -A.T
        Kmat[:, :n, n + F:] = np.swapaxes(J, 1, 2)
        # (C3b): taut rows alpha (A dc + w dT), slack rows dT
        Kmat[:, n:n + F, :n] = np.where(taut[..., None], alpha * A, 0.0)
        Kmat[:, n + iF, n + iF] = np.where(taut, alpha * w, 1.0)
        Kmat[:, n + F:, :n] = J
        rhs = -np.concatenate([R1, R2, R3], axis=1)
        sol, sing = _batched_solve(Kmat, rhs)
        singular = sing
        dc, dT, dl = sol[:, :n], sol[:, n:n + F], sol[:, n + F:]
        if tangent is None:
            tangent = c + dc
        big = np.max(np.abs(dc), axis=1, keepdims=True)
        scale = np.minimum(1.0, options.max_newton_step / np.maximum(big, 1e-300))
        c = c + scale * dc
        T = T + scale * dT
        lam = lam + scale * dl
        resid = np.maximum(np.max(np.abs(h), axis=1),
                           np.max(np.where(taut, np.abs(g), 0.0), axis=1))
        converged = (resid < options.tol_h) & (np.max(np.abs(dc), axis=1) < options.tol_x)
        if np.all(converged | singular):
            break
    # failure reasons, in the kernel's order (REASON): 1 Newton, 2 eq. 6, 3 limits, 4 saddle
    reason = np.where(converged & ~singular & np.all(np.isfinite(c), axis=1), 0, 1)
    h_fin = pair_distances(hand, c) - D
    reason = np.where((reason == 0) & (np.max(np.abs(h_fin), axis=1) > 1e-9), 2, reason)
    off = _out_of_limits(hand, c, options) | \
        (np.max(np.abs(c - c_prev), axis=1) > options.max_joint_step)
    reason = np.where((reason == 0) & off, 3, reason)
    # a minimum of E on the manifold, not a saddle (an unstable grasp)
    if np.any(reason == 0):
        taut = np.ones((M, F), dtype=bool) if not one_sided else (T > 0)
        reason = np.where((reason == 0) & ~stable(hand, c, lam, k, taut, spring_scale), 4,
                          reason)
    if np.any(reason > 0):                     # 5: c_prev itself is not a minimum
        _, lam_eq, _ = equilibrium_tension(hand, c_prev, spring_scale)
        taut0 = np.ones((M, F), dtype=bool) if not one_sided else (T0 > 0)
        st0 = stable(hand, c_prev, lam_eq, k, taut0, spring_scale)
        reason = np.where((reason > 0) & ~st0, 5, reason)
    failed = reason > 0
    if one_sided:
        T = np.maximum(T, 0.0)
    curv = np.max(np.abs(c - tangent), axis=1) if tangent is not None else np.zeros(M)
    c = np.where(failed[:, None], c_prev, c)
    T = np.where(failed[:, None], T0, T)
    return c, T, reason.astype(np.int8), np.where(np.isfinite(curv), curv, np.inf)


REASON = {0: "ok", 1: "Newton did not converge (or a singular KKT matrix, or bad input)",
          2: "the contact distances (eq. 6) are not kept", 3: "a joint limit or a jump",
          4: "not a minimum: the grasp is unstable there",
          5: "failed, and c_prev itself is not a minimum (an unstable grasp)"}
"""Failure codes of the solver (what :func:`compliant_gamma` flags as failed)."""


def stable(hand: HandModel, c: ArrayLike, lam: ArrayLike, k_tendon: float | ArrayLike,
           taut: ArrayLike | None = None, spring_scale: float = 1.0) -> BoolArray:
    """Whether a stationary point of eq. C2 on eq. 6 is a minimum (a stable grasp), (M,).

    The Lagrangian Hessian H = K + sum_p lam_p d2h_p + sum_(taut, finite k) k a_i a_i^T
    must be positive definite on the tangent space of the constraints (eq. 6, and the
    tendon equations of inextensible taut fingers), whose Jacobian is C. With P the
    projector onto C's row space: the smallest eigenvalue of (I - P) H (I - P) + mu P
    (mu = |H|, Frobenius) is positive.

    Args:
        c: (M, 2F) rad.  lam: (M, P) rigidity multipliers (as :func:`equilibrium_tension`).
        taut: (M, F) which tendons carry tension (None: all).
    """
    c = np.atleast_2d(np.asarray(c, dtype=float))
    M, n = c.shape
    F = hand.n_fingers
    kp, kd = joint_springs(hand, spring_scale)
    k = _stiffness(hand, k_tendon, M)
    taut = np.ones((M, F), dtype=bool) if taut is None else np.asarray(taut, dtype=bool)
    D = np.maximum(pair_distances(hand, c), 1e-9)
    _, J, Hh = _rigidity(hand, c, D, 2)
    A = _pulley_matrix(hand)
    H = np.diag(np.tile([kp, kd], F)) + np.einsum("mp,mpij->mij", np.asarray(lam, float), Hh)
    soft = taut & np.isfinite(k)
    H = H + np.einsum("mf,fi,fj->mij", np.where(soft, k, 0.0), A, A)
    hard = (taut & np.isinf(k)).astype(float)
    Cm = np.concatenate([J, hard[..., None] * A], axis=1)              # (M, P + F, 2F)
    _, sv, Vt = np.linalg.svd(Cm)
    rank = sv > 1e-10 * sv[:, :1]                                      # (M, min(P + F, 2F))
    V = Vt[:, : sv.shape[1], :] * rank[..., None]
    Pr = np.einsum("mri,mrj->mij", V, V)
    Pn = np.eye(n) - Pr
    mu = np.linalg.norm(H, axis=(1, 2))
    Mat = Pn @ H @ Pn + mu[:, None, None] * Pr
    ev = np.linalg.eigvalsh(0.5 * (Mat + np.swapaxes(Mat, 1, 2)))[:, 0]
    return ev > 1e-9 * mu


def _batched_solve(K: Array, rhs: Array) -> tuple[Array, BoolArray]:
    """Solve K x = rhs for (M, N, N), (M, N); singular or non-finite rows get x = 0."""
    M, N, _ = K.shape
    finite = np.all(np.isfinite(K.reshape(M, -1)), axis=1) & np.all(np.isfinite(rhs), axis=1)
    Ks = np.where(finite[:, None, None], K, np.eye(N))
    try:
        x = np.linalg.solve(Ks, np.where(finite[:, None], rhs, 0.0)[..., None])[..., 0]
        sing = ~finite
    except np.linalg.LinAlgError:
        sign, _ = np.linalg.slogdet(Ks)
        sing = ~finite | (sign == 0)
        Ks = np.where(sing[:, None, None], np.eye(N), Ks)
        x = np.linalg.solve(Ks, rhs[..., None])[..., 0]
    # near-singular: a pivot far below the matrix's scale shows as a huge step
    sing = sing | ~np.all(np.isfinite(x), axis=1) | (np.max(np.abs(x), axis=1) > 1e12)
    return np.where(sing[:, None], 0.0, x), sing


def _out_of_limits(hand: HandModel, c: Array, options: GammaOptions) -> BoolArray:
    lo = hand.limits[:, 0] - options.limit_slack
    hi = hand.limits[:, 1] + options.limit_slack
    th_p, th_d = c[:, 0::2], c[:, 1::2]
    return np.any((th_p < lo[0]) | (th_p > hi[0]) | (th_d < lo[1]) | (th_d > hi[1]), axis=1)


def compliant_energy(hand: HandModel, c: ArrayLike, stretch: ArrayLike,
                     k_tendon: float | ArrayLike, spring_scale: float = 1.0,
                     one_sided: bool = True) -> Array:
    """Elastic energy (eq. C2) of configurations c (M, 2F) with tendon stretch (M, F) m, J."""
    c = np.atleast_2d(np.asarray(c, dtype=float))
    s = np.asarray(stretch, dtype=float)
    kp, kd = joint_springs(hand, spring_scale)
    k = _stiffness(hand, k_tendon, c.shape[0])
    s_eff = np.maximum(s, 0.0) if one_sided else s
    with np.errstate(invalid="ignore"):
        tendon = np.where(s_eff == 0.0, 0.0, 0.5 * k * s_eff**2)
    return 0.5 * (kp * np.sum(c[:, 0::2] ** 2, axis=1) + kd * np.sum(c[:, 1::2] ** 2, axis=1)) \
        + np.sum(tendon, axis=1)


def kkt_residual(hand: HandModel, c: ArrayLike, stretch: ArrayLike, k_tendon: float | ArrayLike,
                 spring_scale: float = 1.0, one_sided: bool = True) -> Array:
    """How far c is from a stationary point of eq. C2 on its eq. 6 manifold, (M,) N m.

    The gradient of E at c (tensions k max(s, 0) from the given stretch, finite k only)
    minus its best fit by the rigidity normals J(c)^T lam: the norm of the gradient's
    component tangent to the constraint manifold.
    """
    c = np.atleast_2d(np.asarray(c, dtype=float))
    M = c.shape[0]
    kp, kd = joint_springs(hand, spring_scale)
    k = _stiffness(hand, k_tendon, M)
    if np.any(np.isinf(k)):
        raise InputError("k_tendon: kkt_residual needs a finite stiffness (the tension of an "
                         "inextensible tendon is not a function of c)")
    s = np.broadcast_to(np.asarray(stretch, dtype=float), (M, hand.n_fingers))
    T = k * (np.maximum(s, 0.0) if one_sided else s)
    grad = np.empty_like(c)
    grad[:, 0::2] = kp * c[:, 0::2]
    grad[:, 1::2] = kd * c[:, 1::2]
    grad -= T @ _pulley_matrix(hand)
    D = np.maximum(pair_distances(hand, c), 1e-9)
    _, J = _rigidity(hand, c, D, 1)
    Jt = np.swapaxes(J, 1, 2)                                       # (M, 2F, P)
    JJ = np.einsum("mip,miq->mpq", Jt, Jt)
    lam = np.linalg.solve(JJ, -np.einsum("mip,mi->mp", Jt, grad)[..., None])[..., 0]
    return np.linalg.norm(grad + np.einsum("mip,mp->mi", Jt, lam), axis=1)


def stretch_band(hand: HandModel, c: ArrayLike, k_tendon: float | ArrayLike,
                 max_tip_force: float, spring_scale: float = 1.0) -> tuple[Array, Array]:
    """The tendon stretch a grasp at c can hold (eq. C5): (lo, hi), each (M, F) m.

    The joint-implied tendon length l(c) (eq. 16) then lies in [r_m u - hi, r_m u - lo]
    for the absolute motor positions u. lo comes from the springs alone (a contact
    load that opens the finger only adds tension), hi adds a fingertip force of at
    most ``max_tip_force`` (N) at the description's contact point. Where lo > hi no
    such load holds c at rest.

    Args:
        c: (M, 2F) joint angles, rad.
        k_tendon: N/m, scalar, (F,) or (M, F); inf gives a band of zero width at 0.
        max_tip_force: largest fingertip contact force, N (>= 0).
    """
    c = np.atleast_2d(np.asarray(c, dtype=float))
    if not (np.isfinite(max_tip_force) and max_tip_force >= 0):
        raise InputError(f"max_tip_force: expected a finite force >= 0 N, found "
                         f"{max_tip_force!r}")
    T_lo, T_hi = tension_band(hand, c, max_tip_force, spring_scale)
    k = _stiffness(hand, k_tendon, c.shape[0])
    w = np.where(np.isinf(k), 0.0, 1.0 / k)
    return T_lo * w, T_hi * w


def tension_band(hand: HandModel, c: ArrayLike, max_tip_force: float,
                 spring_scale: float = 1.0) -> tuple[Array, Array]:
    """Tendon tensions (lo, hi), each (M, F) N, that hold c against the springs and a
    fingertip force of at most ``max_tip_force`` N (eq. C5)."""
    c = np.atleast_2d(np.asarray(c, dtype=float))
    kp, kd = joint_springs(hand, spring_scale)
    th_p, th_d = c[:, 0::2], c[:, 1::2]
    s_c, t_c = hand.contact_st[:, 0], hand.contact_st[:, 1]
    # lever arms: distal joint -> contact, proximal joint -> contact (planar)
    R_d = np.broadcast_to(np.hypot(s_c, t_c), th_p.shape)
    (q,) = _planar(hand, th_p, th_d, 0)
    R_p = np.linalg.norm(q, axis=-1)
    lo = np.maximum(kp * th_p / hand.r_p, kd * th_d / hand.r_d)
    hi = np.minimum((kp * th_p + max_tip_force * R_p) / hand.r_p,
                    (kd * th_d + max_tip_force * R_d) / hand.r_d)
    return lo, hi


def compliant_gamma_reference(hand: HandModel, c_prev: ArrayLike, du: ArrayLike,
                              k_tendon: float | ArrayLike, stretch_prev: ArrayLike,
                              spring_scale: float = 1.0, one_sided: bool = True,
                              ftol: float = 1e-16) -> tuple[Array, bool]:
    """One particle of :func:`compliant_gamma` by scipy's SLSQP (the oracle; slow).

    States eq. C2 as an energy over the 2F joint angles with eq. 6 as equality
    constraints, written from :func:`handcli.model.kinematics.contacts_jacobian`,
    no elimination, no multipliers. Finite k only.

    Args:
        c_prev: (2F,) rad.  du: (F,) rad.  stretch_prev: (F,) stretch at c_prev, m.
    Returns:
        (c_new (2F,), the optimiser's success flag).
    """
    from scipy.optimize import minimize

    c_prev = np.asarray(c_prev, dtype=float)
    du = np.asarray(du, dtype=float)
    F = hand.n_fingers
    kp, kd = joint_springs(hand, spring_scale)
    k = np.broadcast_to(np.asarray(k_tendon, dtype=float), (F,))
    if not np.all(np.isfinite(k)):
        raise InputError("k_tendon: the SLSQP reference needs a finite stiffness")
    centre_hand = hand.replace(contact_finger=np.arange(F), contact_lateral=np.zeros(F))
    pairs = list(combinations(range(F), 2))
    kvec = np.tile([kp, kd], F)
    A = _pulley_matrix(hand)
    sigma = np.asarray(stretch_prev, dtype=float) + hand.r_m * du + A @ c_prev

    def centres(c: Array) -> tuple[Array, Array]:
        p, dp = contacts_jacobian(centre_hand, c[None])
        return p[0], dp[0]

    p0, _ = centres(c_prev)
    D = np.array([np.linalg.norm(p0[f] - p0[g]) for f, g in pairs])
    # energies of ~0.3 J: scaled so SLSQP's absolute ftol means something
    E_scale = 1.0 / (kp * 0.1)

    def stretch(c: Array) -> Array:
        s = sigma - A @ c
        return np.maximum(s, 0.0) if one_sided else s

    def fun(c: Array) -> float:
        return E_scale * (0.5 * kvec @ (c * c) + 0.5 * np.sum(k * stretch(c) ** 2))

    def jac(c: Array) -> Array:
        return E_scale * (kvec * c - (k * stretch(c)) @ A)

    def rigid(c: Array) -> Array:
        p, _ = centres(c)
        return np.array([np.linalg.norm(p[f] - p[g]) for f, g in pairs]) - D

    def rigid_jac(c: Array) -> Array:
        p, dp = centres(c)
        return np.array([(p[f] - p[g]) @ (dp[f] - dp[g]) / np.linalg.norm(p[f] - p[g])
                         for f, g in pairs])

    res = minimize(fun, c_prev, jac=jac, method="SLSQP",
                   constraints=[{"type": "eq", "fun": rigid, "jac": rigid_jac}],
                   options={"ftol": ftol, "maxiter": 500})
    return res.x, bool(res.success)


def sample_stretch_band(hand: HandModel, n: int, rng: np.random.Generator, u: ArrayLike,
                        k_tendon: float | ArrayLike, max_tip_force: float,
                        slack: float = 0.0, spring_scale: float = 1.0,
                        box: tuple[tuple[float, float], tuple[float, float]] = (
                            (0.0, 1.4), (0.0, 1.2)), max_rounds: int = 50) -> Array:
    """n configurations (n, 2F) at motor positions u whose stretch lies in the band (C5).

    The compliant counterpart of the tendon prior's eq. 16 line: per finger, th_p and the
    stretch s are drawn uniformly, th_d = (r_m u - s - r_p th_p) / r_d, and a draw is
    kept when s lies in :func:`stretch_band` at the drawn joints and the joints lie in
    the box; then the distal angle gets N(0, slack^2) (calibration error, as the tendon
    prior's slack band).

    Args:
        u: (F,) absolute finger-motor positions from the calibrated zero, rad.
        k_tendon: N/m, scalar or (F,) (finite).
        max_tip_force: largest fingertip force, N.
        slack: std of the distal angle about the band, rad.
        box: ((p_lo, p_hi), (d_lo, d_hi)) joint ranges, rad (clipped to the limits).
    Raises:
        InputError: when a finger's band does not meet the box (u not consistent with
            the hand, k or the force bound).
    """
    u = np.asarray(u, dtype=float)
    F = hand.n_fingers
    if u.shape != (F,):
        raise InputError(f"u: expected ({F},) motor positions, rad, found shape {u.shape}")
    k = _stiffness(hand, k_tendon, 1)[0]
    if not np.all(np.isfinite(k)):
        raise InputError("k_tendon: the stretch band of an inextensible tendon is eq. 16 "
                         "itself (use the tendon prior)")
    kp, kd = joint_springs(hand, spring_scale)
    p_lo, p_hi = max(box[0][0], hand.limits[0, 0]), min(box[0][1], hand.limits[0, 1])
    d_lo, d_hi = max(box[1][0], hand.limits[1, 0]), min(box[1][1], hand.limits[1, 1])
    # the largest tension anywhere in the box bounds the stretch drawn
    R_far = hand.link_proximal + float(np.max(np.hypot(*hand.contact_st.T)))
    T_max = min((kp * p_hi + max_tip_force * R_far) / hand.r_p,
                (kd * d_hi + max_tip_force * R_far) / hand.r_d)
    out = np.empty((n, 2 * F))
    for f in range(F):
        got = np.empty((0, 2))
        for _ in range(max_rounds):
            m = 4 * n
            th_p = rng.uniform(p_lo, p_hi, m)
            s = rng.uniform(0.0, T_max / k[f], m)
            th_d = (hand.r_m * u[f] - s - hand.r_p * th_p) / hand.r_d
            c = np.zeros((m, 2 * F))
            c[:, 2 * f], c[:, 2 * f + 1] = th_p, th_d
            lo, hi = stretch_band(hand, c, k_tendon, max_tip_force, spring_scale)
            ok = (s >= lo[:, f]) & (s <= hi[:, f]) & (th_d >= d_lo) & (th_d <= d_hi)
            got = np.concatenate([got, np.stack([th_p, th_d], axis=1)[ok]])
            if len(got) >= n:
                break
        if len(got) < n:
            raise InputError(
                f"stretch band: motor {hand.finger_motor[f]!r} at {u[f]:.3f} rad gives no "
                f"joint angles inside the box with a tendon of {k[f]:g} N/m and fingertip "
                f"forces up to {max_tip_force:g} N (eq. C5); check the calibration")
        out[:, 2 * f] = got[:n, 0]
        out[:, 2 * f + 1] = got[:n, 1] + (rng.normal(0.0, slack, n) if slack > 0 else 0.0)
    return out
