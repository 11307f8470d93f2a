"""The motion model Gamma (eq. 7, 15-18), batched over particles.

Given configurations c_{t-1} (M, 2F) and a finger-motor move du, find c_t that
minimises the spring energy (eq. 15)

    E(c) = sum_i 0.5 (k_p th_pi^2 + k_d th_di^2)

subject to the incremental tendon equations (eq. 18), per finger,

    r_p dth_pi + r_d dth_di = r_m du_i,

and the rigidity of the grasp (eq. 6): the distances between the fingers'
contacts stay what they were at c_{t-1}.

How it is solved (differs from the paper, which does not say): the tendon
equations are linear, so each distal angle is eliminated,

    th_di(x_i) = th_di,prev + (r_m du_i - r_p (x_i - th_pi,prev)) / r_d,   x_i = th_pi,

leaving F unknowns x per particle and one rigidity equation per pair of fingers,

    h_fg(x) = (|c_f - c_g|^2 - D_fg^2) / (2 D_fg) = 0   (~ the distance error, m),

where c_f is finger f's contact centre. With three fingers (Model O) that is 3
equations in 3 unknowns: a square system whose isolated root nearest the previous
configuration is the motion (the energy only picks among roots), solved by
batched Newton steps with an explicit 3x3 inverse. With two fingers (T42) it is 1
equation in 2 unknowns: the springs settle the free direction, solved by Newton
steps on the KKT system of min E s.t. h = 0, with the exact Lagrangian Hessian.
Both paths run for all particles at once; Python loops are over Newton iterations
only.

Newton on the KKT system finds stationary points of E on the constraint, not only
minima: from an unlucky start (a particle far from equilibrium, or a move that
makes the first step overshoot) it can converge to a maximum of E along the
constraint curve, an equilibrium the hand cannot hold. So the two-finger solution
must also pass the second-order test: the reduced Hessian of the Lagrangian,
t^T (grad2 E + lam grad2 h) t on the tangent t of h = 0, positive (with the KKT
conditions this is sufficient for a strict local minimum), and, as Newton's step
test alone does not show it, the first-order one: t . grad E ~ 0. A particle that
fails them is solved again from c_prev by continuation, the move in 2, then 4,
then 8 parts, with a Newton whose tangent curvature is made positive where it is
not (so it descends along the constraint), and flagged failed if no split reaches
a minimum at every part. The three-finger system is square: at a regular root the
constraint Jacobian is invertible, the tangent space is {0} and the test holds
trivially (every isolated feasible point is a strict constrained minimum; the
energy plays no part). There the question is which root, the one the hand follows
as the motor turns, and the continuation below answers it.

Rigidity of the finger contact centres is rigidity of every grasp contact for both
shipped hands: the Model O has one contact per finger, and the T42's two virtual
contacts on finger b (Sec. 5.2) sit symmetrically about finger a's flexion plane,
so their distances to p1 follow from the centre distance (median formula).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.model import compliance
from handcli.model.gamma_options import DEFAULT_OPTIONS, GammaOptions
from handcli.model.hand import HandModel
from handcli.model.kinematics import _planar, _to_hand, fingertip_centres

try:  # the compiled kernels are optional: without numba the numpy path is used
    from handcli.model import _kernels
except ImportError:  # pragma: no cover - numba is a declared dependency
    _kernels = None  # type: ignore[assignment]

Array = NDArray[np.float64]


_NO_INIT = np.empty((0, 3))      # the kernels' "no warm start"


def _pairs(n_fingers: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    f, g = np.triu_indices(n_fingers, k=1)
    return f.astype(np.int64), g.astype(np.int64)


def _centres_and_derivs(hand: HandModel, th_p: Array, th_d: Array, rho: float | Array,
                        order: int) -> list[Array]:
    """Finger contact centres (M, F, 3) and their derivatives with respect to x = th_p
    along the tendon constraint (dth_d/dx = -rho, so dphi/dx = 1 - rho; rho a scalar or
    (F,) per finger)."""
    parts = _planar(hand, th_p, th_d, order)
    if np.ndim(rho):                  # per finger: against the (M, F, 2) planar parts
        rho = np.asarray(rho)[:, None]
    out = [hand.base + _to_hand(hand, parts[0])]
    if order >= 1:
        # dq/dx = dq/dth_p - rho dq/dth_d
        out.append(_to_hand(hand, parts[1] - rho * parts[2]))
    if order >= 2:
        # d2q/dx2 = d2q_prox + (1 - rho)^2 d2q/dphi2
        out.append(_to_hand(hand, parts[3] + (1.0 - rho) ** 2 * parts[4]))
    return out


def per_finger(hand: HandModel) -> bool:
    """Whether the hand's pulley radii or springs are per-finger (F,) arrays (the
    simulator's true hand) rather than one value each (a description)."""
    return any(np.ndim(v) for v in (hand.r_m, hand.r_p, hand.r_d, hand.k_p, hand.k_d))


def _per_finger_arrays(hand: HandModel, *names: str) -> list[Array]:
    """The hand's parameters ``names`` (r_m, r_p, r_d: m; k_p, k_d: N m/rad) as (F,)
    contiguous float64 arrays, a scalar repeated for every finger: the one signature
    the compiled kernels take for scalar and per-finger hands alike."""
    F = hand.n_fingers
    out = []
    for name in names:
        v = np.asarray(getattr(hand, name), dtype=np.float64)
        if v.shape not in ((), (F,)):
            raise InputError(f"hand.{name}: expected one value or one per finger ({F},), "
                             f"found shape {v.shape}")
        out.append(np.ascontiguousarray(np.broadcast_to(v, (F,))))
    return out


def _column(v: float | Array) -> float | Array:
    """A per-finger (F,) parameter as an (F, 1) column against (F, M) arrays; a scalar
    unchanged."""
    return np.asarray(v)[:, None] if np.ndim(v) else v


def _inv3(A: Array) -> tuple[Array, Array]:
    """Batched inverse of (M, 3, 3) matrices by the adjugate; returns (inverse, det)."""
    a, b, c = A[:, 0, 0], A[:, 0, 1], A[:, 0, 2]
    d, e, f = A[:, 1, 0], A[:, 1, 1], A[:, 1, 2]
    g, h, i = A[:, 2, 0], A[:, 2, 1], A[:, 2, 2]
    co00, co01, co02 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co00 + b * co01 + c * co02
    safe = np.where(np.abs(det) > 0, det, 1.0)
    inv = np.empty_like(A)
    inv[:, 0, 0], inv[:, 1, 0], inv[:, 2, 0] = co00, co01, co02
    inv[:, 0, 1], inv[:, 1, 1], inv[:, 2, 1] = c * h - b * i, a * i - c * g, b * g - a * h
    inv[:, 0, 2], inv[:, 1, 2], inv[:, 2, 2] = b * f - c * e, c * d - a * f, a * e - b * d
    return inv / safe[:, None, None], det


def _sincos_step(c: Array, s: Array, d: Array) -> tuple[Array, Array]:
    """cos and sin of (a + d) from c = cos a, s = sin a, without calling cos/sin.

    Uses Taylor series of cos d and sin d with as many terms as the largest |d| in
    the batch needs for double precision (|d| <= 0.6 rad needs 8 terms; a converging
    Newton step, 2-3). np.cos costs about 50 multiplications on this machine, so this
    is what makes the batched Newton loop fast.
    """
    dmax = float(np.max(np.abs(d))) if d.size else 0.0
    if dmax > 0.8:
        return np.cos(np.arccos(np.clip(c, -1, 1)) * np.sign(s + (s == 0)) + d), \
            np.sin(np.arctan2(s, c) + d)
    # number of terms n: the first omitted term dmax^(2n)/(2n)! below 1e-17
    n, term, k = 1, 1.0, 0
    while True:
        term *= dmax * dmax / ((k + 1) * (k + 2))
        k += 2
        if term < 1e-17 or n >= 9:
            break
        n += 1
    y = d * d
    cd = np.ones_like(d)
    sd = np.ones_like(d)
    for j in range(n, 0, -1):  # Horner: cos d = 1 - y/2!(1 - y/(3*4)(...)), sin d / d likewise
        cd = 1.0 - cd * (y / ((2 * j - 1) * (2 * j)))
        sd = 1.0 - sd * (y / ((2 * j) * (2 * j + 1)))
    sd = sd * d
    return c * cd - s * sd, s * cd + c * sd


def _pair_constants(hand: HandModel) -> dict[str, Array]:
    """Dot products between the fingers' fixed vectors, per finger pair, shape (P, 1).

    With B = base_f - base_g, a pair's contact difference is
    B + qu_f U_f + qn_f N_f - qu_g U_g - qn_g N_g, so every distance and derivative is
    a combination of these constants and the planar coordinates (qu, qn).
    """
    fi, gi = _pairs(hand.n_fingers)
    B = hand.base[fi] - hand.base[gi]
    Uf, Nf, Ug, Ng = hand.up[fi], hand.inward[fi], hand.up[gi], hand.inward[gi]

    def dot(a: Array, b: Array) -> Array:
        return np.einsum("pk,pk->p", a, b)[:, None]

    return {"BB": dot(B, B), "BUf": dot(B, Uf), "BNf": dot(B, Nf), "BUg": dot(B, Ug),
            "BNg": dot(B, Ng), "UfUg": dot(Uf, Ug), "UfNg": dot(Uf, Ng), "NfUg": dot(Nf, Ug),
            "NfNg": dot(Nf, Ng)}


def _pair_geometry(k: dict[str, Array], quf: Array, qnf: Array, qug: Array, qng: Array
                   ) -> tuple[Array, Array, Array, Array, Array]:
    """|diff|^2 and diff projected on U_f, N_f, U_g, N_g for every pair, each (P, M)."""
    wfu = k["BUf"] + quf - qug * k["UfUg"] - qng * k["UfNg"]
    wfn = k["BNf"] + qnf - qug * k["NfUg"] - qng * k["NfNg"]
    wgu = k["BUg"] + quf * k["UfUg"] + qnf * k["NfUg"] - qug
    wgn = k["BNg"] + quf * k["UfNg"] + qnf * k["NfNg"] - qng
    dB = k["BB"] + quf * k["BUf"] + qnf * k["BNf"] - qug * k["BUg"] - qng * k["BNg"]
    d2 = dB + quf * wfu + qnf * wfn - qug * wgu - qng * wgn
    return d2, wfu, wfn, wgu, wgn


def _gamma_three_fingers(hand: HandModel, c_prev: Array, du: Array, options: GammaOptions
                         ) -> tuple[Array, Array, Array, Array]:
    """Gamma for three fingers: Newton on the square system h(x) = 0, in (F, M) arrays.

    Everything is written in the fingers' planar coordinates and the pair constants
    of :func:`_pair_constants`, so one iteration is about a hundred elementwise
    operations on arrays of M and no 3-D temporaries; cos and sin are evaluated once,
    at c_prev, and then advanced by :func:`_sincos_step`.

    Args:
        c_prev: (M, 6) configurations, rad.  du: (M, 3) motor increments, rad.
    Returns:
        x (M, 3) proximal angles, phi (M, 3) = th_p + th_d, ok (M,) converged and not
        singular, and curvature (M,) (distance from the first step's tangent prediction).
    """
    rho = _column(hand.r_p / hand.r_d)
    L = hand.link_proximal
    s_c = hand.contact_st[:, 0][:, None]            # (F, 1)
    t_c = hand.contact_st[:, 1][:, None]
    k = _pair_constants(hand)
    fi, gi = _pairs(hand.n_fingers)
    x = np.ascontiguousarray(c_prev[:, 0::2].T)      # (F, M)
    phi = x + c_prev[:, 1::2].T
    cx, sx = np.cos(x), np.sin(x)
    cf, sf = np.cos(phi), np.sin(phi)

    def planar(cx: Array, sx: Array, cf: Array, sf: Array) -> tuple[Array, ...]:
        ud = s_c * cf - t_c * sf                     # distal part along 'up'
        nd = s_c * sf + t_c * cf                     # distal part along 'inward'
        return L * cx + ud, L * sx + nd, ud, nd

    qu, qn, _, _ = planar(cx, sx, cf, sf)
    D2 = _pair_geometry(k, qu[fi], qn[fi], qu[gi], qn[gi])[0]    # eq. 6 targets, (P, M)
    D = np.sqrt(np.maximum(D2, 1e-18))
    inv2D = 0.5 / D
    # eq. 18: the move changes phi by r_m du / r_d at fixed th_p
    dphi = _column(hand.r_m) * du.T / _column(hand.r_d)
    phi = phi + dphi
    cf, sf = _sincos_step(cf, sf, dphi)
    M = x.shape[1]
    ok = np.zeros(M, dtype=bool)
    tangent = None
    for _ in range(options.max_iter):
        qu, qn, ud, nd = planar(cx, sx, cf, sf)
        dqu = -L * sx - (1.0 - rho) * nd             # d/dx along the tendon constraint
        dqn = L * cx + (1.0 - rho) * ud
        d2, wfu, wfn, wgu, wgn = _pair_geometry(k, qu[fi], qn[fi], qu[gi], qn[gi])
        r = (D2 - d2) * inv2D                        # -h, (P, M)
        a = (wfu * dqu[fi] + wfn * dqn[fi]) / D      # dh_p / dx_f
        b = -(wgu * dqu[gi] + wgn * dqn[gi]) / D     # dh_p / dx_g
        # pairs (0,1), (0,2), (1,2): J = [[a0, b0, 0], [a1, 0, b1], [0, a2, b2]]; Cramer
        a0, a1, a2 = a
        b0, b1, b2 = b
        r0, r1, r2 = r
        det = -a0 * b1 * a2 - b0 * a1 * b2
        scale = np.hypot(a0, b0) * np.hypot(a1, b1) * np.hypot(a2, b2)
        singular = ~(np.abs(det) > options.min_pivot * scale)
        inv = 1.0 / np.where(singular, 1.0, det)
        dx = np.stack([(-r0 * b1 * a2 - b0 * r1 * b2 + b0 * b1 * r2) * inv,
                       (a0 * r1 * b2 - a0 * b1 * r2 - r0 * a1 * b2) * inv,
                       (-a0 * r1 * a2 - b0 * a1 * r2 + r0 * a1 * a2) * inv])
        dx = np.where(singular | ~np.isfinite(dx), 0.0, dx)
        if tangent is None:
            tangent = x + dx
        big = np.max(np.abs(dx), axis=0)
        dx = dx * np.minimum(1.0, options.max_newton_step / np.maximum(big, 1e-300))
        x = x + dx
        cx, sx = _sincos_step(cx, sx, dx)
        dphi = (1.0 - rho) * dx
        phi = phi + dphi
        cf, sf = _sincos_step(cf, sf, dphi)
        ok = (np.max(np.abs(r), axis=0) < options.tol_h) & \
            (np.max(np.abs(dx), axis=0) < options.tol_x) & ~singular
        if np.all(ok | singular):
            break
    curv = np.max(np.abs(x - tangent), axis=0) if tangent is not None else np.zeros(M)
    return x.T, phi.T, ok, curv


def gamma(hand: HandModel, c_prev: Array, du: Array,
          options: GammaOptions = DEFAULT_OPTIONS, compiled: bool = True,
          x_init: Array | None = None, with_cs: bool = False) -> tuple:
    """Gamma (eq. 7): the energy-minimising configurations after a finger-motor move.

    Args:
        hand: the hand model (its r_m, r_p, r_d, k_p, k_d and geometry are used).
        c_prev: (M, 2F) configurations before the move, rad.
        du: (F,) or (M, F) finger-motor increments, rad of motor shaft.
        options: solver settings.
        compiled: use the numba kernels (False: the numpy reference implementation of
            the same iteration).
        x_init: (M, F) proximal angles to start Newton from, near the expected solution
            (a warm start; used by the compiled three-finger kernel, ignored otherwise).
            A row whose solution lies more than continuation_curvature from its warm
            start is solved again from c_prev by continuation.
    Returns:
        c_new: (M, 2F) configurations after the move, rad; always finite (a failed
            particle gets its previous configuration back).
        failed: (M,) True where the step was singular, did not converge, jumped
            branch, left the joint limits, or (two fingers) reached no minimum of the
            energy, re-solved included: give those particles zero weight.
        cs: only with ``with_cs``: (M, 4F) [cos th_p, sin th_p, cos phi, sin phi] per
            finger at c_new, from the compiled three-finger kernel (what its Newton
            carried, equal to evaluated trigonometry to about 1e-15), for
            :func:`~handcli.model.grasp_frame.grasp_frames_of`; None on other paths.
    """
    c_prev = np.asarray(c_prev, dtype=float)
    du = np.broadcast_to(np.asarray(du, dtype=float), (c_prev.shape[0], hand.n_fingers))
    if np.isfinite(hand.tendon_stiffness):
        # the elastic tendon (C1-C3 of handcli.model.compliance), from the stretch that
        # holds c_prev at rest; k = inf above is exactly the rigid eq. 18
        c_new, failed = compliance.compliant_gamma(
            hand, c_prev, du, hand.tendon_stiffness, spring_scale=hand.spring_scale,
            options=options, compiled=compiled)
        return (c_new, failed, None) if with_cs else (c_new, failed)
    c_new, failed, curv, cs, not_min = _gamma_once(hand, c_prev, du, options, compiled,
                                                   x_init)

    def done() -> tuple:
        return (c_new, failed, cs) if with_cs else (c_new, failed)

    if options.substeps <= 1:
        return done()
    # rows with non-finite input come back failed with curvature inf: not retried
    not_min = np.zeros(len(c_prev), dtype=bool) if not_min is None else not_min
    hard = (((failed & ~not_min) | (curv > options.continuation_curvature)) &
            np.isfinite(curv))
    # stationary points that are not minima: re-solved below, unless the continuation
    # here (as before the second-order test existed) ends at a minimum
    resolve = not_min & ~hard
    if hard.any():
        idx = np.flatnonzero(hard)
        c = c_prev[idx]
        part = du[idx] / options.substeps
        bad = np.zeros(len(idx), dtype=bool)
        # only the last part takes the second-order test: a row that ends at a minimum
        # keeps the result it had before the test existed
        unchecked = dataclasses.replace(options, check_minimum=False)
        for k in range(options.substeps):
            last = k == options.substeps - 1
            c, f, nm = _continuation_part(hand, c, part, options if last else unchecked,
                                          compiled, bad)
            bad |= f
        saddle = np.zeros(len(idx), dtype=bool) if nm is None else nm
        bad |= np.max(np.abs(c - c_prev[idx]), axis=1) > options.max_joint_step
        c_new[idx] = np.where(bad[:, None], c_prev[idx], c)
        failed[idx] = bad
        if cs is not None:               # the re-solved rows: evaluated
            cs[idx] = trig_of(c_new[idx])
        # still failed, and the first solve or the continuation's end was a stationary
        # point but not a minimum: as below
        resolve[idx[bad & (saddle | not_min[idx])]] = True
    if resolve.any():
        idx = np.flatnonzero(resolve)
        c_new[idx], failed[idx] = _continue_to_minimum(hand, c_prev[idx], du[idx], options,
                                                       compiled)
        if cs is not None:
            cs[idx] = trig_of(c_new[idx])
    return done()


def _continue_to_minimum(hand: HandModel, c_prev: Array, du: Array, options: GammaOptions,
                         compiled: bool) -> tuple[Array, NDArray[np.bool_]]:
    """Re-solve rows whose Gamma was a stationary point but not a minimum.

    For each n of ``options.minimum_substeps`` in turn, the rows still unsolved take
    the move in n equal parts from c_prev, each part by Newton with the tangent
    curvature made positive (``convexify``) and checked for a minimum; a row is solved
    by the first n at which every part converges to a minimum and the whole move
    stays within max_joint_step of c_prev.

    Args:
        c_prev: (K, 2F) configurations, rad.  du: (K, F) motor increments, rad.
    Returns:
        c_new (K, 2F) (c_prev where failed), failed (K,).
    """
    c_out = c_prev.copy()
    failed = np.ones(len(c_prev), dtype=bool)
    todo = np.arange(len(c_prev))
    for n in options.minimum_substeps:
        c = c_prev[todo]
        part = du[todo] / n
        bad = np.zeros(len(todo), dtype=bool)
        for _ in range(n):
            c, f, _, _, _ = _gamma_once(hand, c, part, options, compiled, convexify=True)
            bad |= f
        bad |= np.max(np.abs(c - c_prev[todo]), axis=1) > options.max_joint_step
        c_out[todo[~bad]] = c[~bad]
        failed[todo[~bad]] = False
        todo = todo[bad]
        if len(todo) == 0:
            break
    return c_out, failed


def _continuation_part(hand: HandModel, c: Array, part: Array, options: GammaOptions,
                       compiled: bool, bad: NDArray[np.bool_]
                       ) -> tuple[Array, NDArray[np.bool_], NDArray[np.bool_] | None]:
    """One part of :func:`gamma`'s continuation: :func:`_gamma_once`'s c (K, 2F),
    failed (K,) and not_min for the rows c with their parts of the move (K, F).

    With the compiled three-finger kernel the rows already ``bad`` (K,) are not solved
    again (c unchanged, failed False there): such a row ends at c_prev whatever its
    later parts give, there is no second-order test to read from them, and the kernel
    solves each row on its own, so the other rows are the same to the bit."""
    if not (hand.n_fingers == 3 and compiled and _kernels is not None and bad.any()):
        c, f, _, _, nm = _gamma_once(hand, c, part, options, compiled)
        return c, f, nm
    go = np.flatnonzero(~bad)
    c = c.copy()
    f = np.zeros(len(c), dtype=bool)
    if len(go):
        c[go], f[go], _, _, _ = _gamma_once(hand, c[go], part[go], options, compiled)
    return c, f, None


def trig_of(c: Array) -> Array:
    """(M, 4F) [cos th_p, sin th_p, cos phi, sin phi] per finger of c (M, 2F)."""
    c = np.asarray(c, dtype=float)
    x, phi = c[:, 0::2], c[:, 0::2] + c[:, 1::2]
    return np.stack([np.cos(x), np.sin(x), np.cos(phi), np.sin(phi)], axis=2).reshape(
        len(c), -1)


def _gamma_once(hand: HandModel, c_prev: Array, du: Array, options: GammaOptions,
                compiled: bool, x_init: Array | None = None, convexify: bool = False
                ) -> tuple[Array, NDArray[np.bool_], Array, Array | None,
                           NDArray[np.bool_] | None]:
    """One solve of Gamma without continuation; see :func:`gamma`.

    Returns (c_new, failed, curvature, cs, not_min): curvature (M,) is the distance of
    the solution from the first Newton step's tangent prediction, or from the warm
    start x_init when one is given (compiled three-finger kernel), rad; inf for
    non-finite input. cs: the compiled three-finger kernel's (M, 12) cos and sin at
    c_new (see :func:`gamma`), None on the other paths. not_min: two fingers, (M,)
    True where Newton converged to a feasible point (rigid, inside the limits, no
    jump) that fails only the minimum test (stationary along the constraint, reduced
    Hessian positive; see :class:`GammaOptions`); those rows are also failed. None
    for three fingers.
    convexify: two fingers, make the tangent curvature of the Newton matrix positive
    where it is not (see :func:`handcli.model._kernels._gamma2_rows`).
    """
    c_prev = np.asarray(c_prev, dtype=float)
    M = c_prev.shape[0]
    F = hand.n_fingers
    du = np.broadcast_to(np.asarray(du, dtype=float), (M, F))
    rho = hand.r_p / hand.r_d
    if F == 3 and compiled and _kernels is not None:
        return *_kernels.gamma3(
            np.ascontiguousarray(c_prev), np.ascontiguousarray(du), hand.base, hand.up,
            hand.inward, hand.contact_st, hand.link_proximal, *_per_finger_arrays(
                hand, "r_m", "r_p", "r_d"),
            options.max_iter, options.tol_h, options.tol_x, options.min_pivot, hand.limits,
            options.limit_slack, options.max_joint_step, options.max_newton_step,
            _NO_INIT if x_init is None else np.ascontiguousarray(x_init, dtype=float)), None
    if F == 2 and compiled and _kernels is not None:
        out, failed, curv, not_min = _kernels.gamma2(
            np.ascontiguousarray(c_prev), np.ascontiguousarray(du), hand.base, hand.up,
            hand.inward, hand.contact_st, hand.link_proximal, *_per_finger_arrays(
                hand, "r_m", "r_p", "r_d", "k_p", "k_d"), options.max_iter, options.tol_h,
            options.tol_x, options.min_pivot, hand.limits, options.limit_slack,
            options.max_joint_step, options.max_newton_step, options.min_reduced_hessian,
            options.tol_stationary, options.check_minimum, convexify)
        return out, failed, curv, None, not_min
    bad = ~np.all(np.isfinite(c_prev), axis=1) | ~np.all(np.isfinite(du), axis=1)
    c_safe = np.where(bad[:, None], 0.3, c_prev)      # flagged below; keeps NaN out
    du_safe = np.where(bad[:, None], 0.0, du)
    if F == 3:
        x, phi, ok, curv = _gamma_three_fingers(hand, c_safe, du_safe, options)
        c_new = np.empty_like(c_prev)
        c_new[:, 0::2] = x
        c_new[:, 1::2] = phi - x
        return (*_flag_failures(hand, c_prev, c_new, ok & ~bad, options),
                np.where(bad, np.inf, curv), None, None)  # as the kernels: inf, bad input
    xp = c_safe[:, 0::2]
    dp_prev = c_safe[:, 1::2]
    # eq. 18 solved for the distal angle: th_d = base_d - rho * x
    base_d = dp_prev + (hand.r_m * du_safe + hand.r_p * xp) / hand.r_d
    fi, gi = _pairs(F)
    (cen0,) = _centres_and_derivs(hand, xp, dp_prev, rho, 0)
    D = np.linalg.norm(cen0[:, fi] - cen0[:, gi], axis=-1)           # (M, P) eq. 6 distances
    D = np.where(D > 1e-9, D, 1e-9)

    x = np.where(bad[:, None], 0.0, xp)
    base_d = np.where(bad[:, None], 0.0, base_d)
    square = len(fi) == F
    if not square and len(fi) != 1:
        raise ValueError(f"gamma supports 2 or 3 fingers, got {F}")
    lam = np.zeros((M, len(fi)))
    converged = np.zeros(M, dtype=bool)
    singular = np.zeros(M, dtype=bool)
    kdiag = hand.k_p + rho**2 * hand.k_d                                # d2E/dx2 per finger
    # one stiffness for the tangent tests: the value, or the smallest of a per-finger hand's
    k_t = kdiag if np.ndim(kdiag) == 0 else float(np.min(kdiag))
    qmin = options.min_reduced_hessian * k_t
    tangent = None

    for it in range(options.max_iter):
        th_d = base_d - rho * x
        cen, dcen, *rest = _centres_and_derivs(hand, x, th_d, rho, 1 if square else 2)
        diff = cen[:, fi] - cen[:, gi]                                   # (M, P, 3)
        h = (np.einsum("mpk,mpk->mp", diff, diff) - D**2) / (2.0 * D)
        # dh_fg/dx_f = diff . dc_f / D,  dh_fg/dx_g = -diff . dc_g / D
        gf = np.einsum("mpk,mpk->mp", diff, dcen[:, fi]) / D
        gg = -np.einsum("mpk,mpk->mp", diff, dcen[:, gi]) / D
        P = len(fi)
        J = np.zeros((M, P, F))
        rows = np.arange(P)
        J[:, rows, fi] = gf
        J[:, rows, gi] = gg
        if square:
            # Newton on h(x) = 0 (eq. 6 with eq. 18 eliminated)
            Jinv, det = _inv3(J)
            scale = np.prod(np.linalg.norm(J, axis=2), axis=1)
            singular = np.abs(det) <= options.min_pivot * np.maximum(scale, 1e-300)
            dx = -np.einsum("mij,mj->mi", Jinv, h)
        else:
            # Newton on the KKT system of min E(x) s.t. h(x) = 0 (one constraint)
            (d2cen,) = rest
            gradE = hand.k_p * x - rho * hand.k_d * th_d                 # (M, F)
            jv = J[:, 0, :]                                              # (M, F)
            if it == 0 or convexify:      # least squares (see _kernels._gamma2_rows)
                lam[:, 0] = -np.einsum("mf,mf->m", jv, gradE) / np.maximum(
                    np.einsum("mf,mf->m", jv, jv), 1e-300)
            f0, g0 = fi[0], gi[0]
            d = diff[:, 0]
            H = np.zeros((M, F, F))
            H[:, np.arange(F), np.arange(F)] = kdiag
            # Hessian of h: (dc_f.dc_f + d.d2c_f)/D, -(dc_f.dc_g)/D, (dc_g.dc_g - d.d2c_g)/D
            hff = (np.einsum("mk,mk->m", dcen[:, f0], dcen[:, f0]) +
                   np.einsum("mk,mk->m", d, d2cen[:, f0])) / D[:, 0]
            hgg = (np.einsum("mk,mk->m", dcen[:, g0], dcen[:, g0]) -
                   np.einsum("mk,mk->m", d, d2cen[:, g0])) / D[:, 0]
            hfg = -np.einsum("mk,mk->m", dcen[:, f0], dcen[:, g0]) / D[:, 0]
            H[:, f0, f0] += lam[:, 0] * hff
            H[:, g0, g0] += lam[:, 0] * hgg
            H[:, f0, g0] += lam[:, 0] * hfg
            H[:, g0, f0] += lam[:, 0] * hfg
            if convexify:
                # tangent curvature q <= qmin: set it to kdiag (see _kernels._gamma2_rows)
                j0, j1 = jv[:, f0], jv[:, g0]
                jj = j0 * j0 + j1 * j1
                jjs = np.where(jj > 1e-300, jj, 1.0)
                q = (H[:, f0, f0] * j1 * j1 - 2.0 * H[:, f0, g0] * j0 * j1 +
                     H[:, g0, g0] * j0 * j0) / jjs
                fix = (jj > 1e-300) & (q <= qmin)
                mu = (k_t - q) / jjs
                H[:, f0, f0] = np.where(fix, H[:, f0, f0] + mu * j1 * j1, H[:, f0, f0])
                H[:, g0, g0] = np.where(fix, H[:, g0, g0] + mu * j0 * j0, H[:, g0, g0])
                a01 = np.where(fix, H[:, f0, g0] - mu * j0 * j1, H[:, f0, g0])
                H[:, f0, g0] = a01
                H[:, g0, f0] = a01
            K = np.zeros((M, F + 1, F + 1))
            K[:, :F, :F] = H
            K[:, :F, F] = jv
            K[:, F, :F] = jv
            rhs = -np.concatenate([gradE + lam[:, :1] * jv, h], axis=1)
            detK = np.linalg.det(K)
            kscale = kdiag**F if np.ndim(kdiag) == 0 else float(np.prod(kdiag))
            singular = ~np.isfinite(detK) | (np.abs(detK) < options.min_pivot * kscale *
                                             np.maximum(np.einsum("mf,mf->m", jv, jv), 1e-300))
            Ks = np.where(singular[:, None, None], np.eye(F + 1), K)
            sol = np.linalg.solve(Ks, rhs[..., None])[..., 0]
            dx = sol[:, :F]
            if not convexify:
                lam = lam + sol[:, F:]
        dx = np.where(singular[:, None] | ~np.isfinite(dx), 0.0, dx)
        if tangent is None:
            tangent = x + dx
        big = np.max(np.abs(dx), axis=1, keepdims=True)
        dx = dx * np.minimum(1.0, options.max_newton_step / np.maximum(big, 1e-300))
        x = x + dx
        converged = (np.max(np.abs(h), axis=1) < options.tol_h) & \
            (np.max(np.abs(dx), axis=1) < options.tol_x)
        if np.all(converged | singular | bad):
            break

    th_d = base_d - rho * x
    c_new = np.empty_like(c_prev)
    c_new[:, 0::2] = x
    c_new[:, 1::2] = th_d
    # final residual check on the returned configuration
    cen, dcen, d2cen = _centres_and_derivs(hand, x, th_d, rho, 2)
    h_final = np.linalg.norm(cen[:, fi] - cen[:, gi], axis=-1) - D
    ok = converged & ~singular & ~bad & (np.max(np.abs(h_final), axis=1) <= 1e-9)
    not_min = np.zeros(M, dtype=bool)
    if options.check_minimum:
        # the solution is a minimum (see _kernels._gamma2_rows): stationary along the
        # tangent (j1, -j0) of h = 0, and the reduced Hessian of the Lagrangian there
        # positive, with the least-squares multiplier
        f0, g0 = fi[0], gi[0]
        d = cen[:, f0] - cen[:, g0]
        D0 = D[:, 0]
        j0 = np.einsum("mk,mk->m", d, dcen[:, f0]) / D0
        j1 = -np.einsum("mk,mk->m", d, dcen[:, g0]) / D0
        gradE = hand.k_p * x - rho * hand.k_d * th_d
        jj = j0 * j0 + j1 * j1
        la = -(j0 * gradE[:, f0] + j1 * gradE[:, g0]) / np.maximum(jj, 1e-300)
        tangent_g = np.abs(gradE[:, f0] * j1 - gradE[:, g0] * j0)
        hff = (np.einsum("mk,mk->m", dcen[:, f0], dcen[:, f0]) +
               np.einsum("mk,mk->m", d, d2cen[:, f0])) / D0
        hgg = (np.einsum("mk,mk->m", dcen[:, g0], dcen[:, g0]) -
               np.einsum("mk,mk->m", d, d2cen[:, g0])) / D0
        hfg = -np.einsum("mk,mk->m", dcen[:, f0], dcen[:, g0]) / D0
        # the reduced diagonal per finger: one value, or (F,) for a per-finger hand
        kf, kg = (kdiag, kdiag) if np.ndim(kdiag) == 0 else (kdiag[f0], kdiag[g0])
        qt = ((kf + la * hff) * j1 * j1 - 2.0 * la * hfg * j0 * j1 +
              (kg + la * hgg) * j0 * j0)
        not_min = ok & ~((qt > qmin * jj) &
                         (tangent_g <= options.tol_stationary * max(np.max(kf), np.max(kg))
                          * np.sqrt(jj)))
    curv = np.max(np.abs(x - tangent), axis=1) if tangent is not None else np.zeros(M)
    c_out, failed = _flag_failures(hand, c_prev, c_new, ok, options)
    # not_min: failed by the second-order test alone (not also by the limits or a jump)
    not_min &= ~failed
    c_out = np.where(not_min[:, None], c_prev, c_out)
    return c_out, failed | not_min, np.where(bad, np.inf, curv), None, not_min


def _flag_failures(hand: HandModel, c_prev: Array, c_new: Array, ok: NDArray[np.bool_],
                   options: GammaOptions) -> tuple[Array, NDArray[np.bool_]]:
    """Mark steps that left the joint limits or jumped branch; failed ones keep c_prev."""
    lo = hand.limits[:, 0] - options.limit_slack
    hi = hand.limits[:, 1] + options.limit_slack
    th_p, th_d = c_new[:, 0::2], c_new[:, 1::2]
    out_of_limits = np.any((th_p < lo[0]) | (th_p > hi[0]) | (th_d < lo[1]) | (th_d > hi[1]),
                           axis=1)
    jumped = np.max(np.abs(c_new - c_prev), axis=1) > options.max_joint_step
    failed = ~ok | out_of_limits | jumped | ~np.all(np.isfinite(c_new), axis=1)
    c_new = np.where(failed[:, None], np.where(np.isfinite(c_prev), c_prev, 0.0), c_new)
    return c_new, failed


def energy(hand: HandModel, c: Array) -> Array:
    """Spring energy (eq. 15) summed over fingers, shape (M,)."""
    c = np.asarray(c, dtype=float)
    if per_finger(hand):
        return 0.5 * np.sum(hand.k_p * c[:, 0::2] ** 2 + hand.k_d * c[:, 1::2] ** 2, axis=1)
    return 0.5 * (hand.k_p * np.sum(c[:, 0::2] ** 2, axis=1) +
                  hand.k_d * np.sum(c[:, 1::2] ** 2, axis=1))


def rigidity_residual(hand: HandModel, c_prev: Array, c_new: Array) -> Array:
    """Largest change of a pairwise finger-contact distance (eq. 6), shape (M,), m."""

    fi, gi = _pairs(hand.n_fingers)
    a = fingertip_centres(hand, c_prev)
    b = fingertip_centres(hand, c_new)
    return np.max(np.abs(np.linalg.norm(a[:, fi] - a[:, gi], axis=-1) -
                         np.linalg.norm(b[:, fi] - b[:, gi], axis=-1)), axis=1)


def tendon_residual(hand: HandModel, c_prev: Array, c_new: Array, du: Array) -> Array:
    """Largest violation of eq. 18 over fingers, shape (M,), m of tendon."""
    dc = np.asarray(c_new) - np.asarray(c_prev)
    r = hand.r_p * dc[:, 0::2] + hand.r_d * dc[:, 1::2] - hand.r_m * np.asarray(du)
    return np.max(np.abs(r), axis=1)
