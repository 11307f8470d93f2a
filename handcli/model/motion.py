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
import functools
import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from handcli._jit import writable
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


_CACHE = "_gamma_kernel_inputs"
"""The attribute of a HandModel holding its :class:`_KernelInputs` (set with
``object.__setattr__``: the dataclass is frozen). ``dataclasses.replace`` (and so
``HandModel.replace``) builds a new object through ``__init__``, which has none."""


def _hand_fields(hand: HandModel) -> tuple:
    """The fields of the hand that the compiled kernels' inputs are made from."""
    return (hand.base, hand.up, hand.inward, hand.contact_st, hand.link_proximal,
            hand.limits, hand.finger_names, hand.r_m, hand.r_p, hand.r_d, hand.k_p,
            hand.k_d)


def _same_fields(hand: HandModel, f: tuple) -> bool:
    """Whether the hand still holds the very objects f (from :func:`_hand_fields`)."""
    return (hand.base is f[0] and hand.up is f[1] and hand.inward is f[2] and
            hand.contact_st is f[3] and hand.link_proximal is f[4] and hand.limits is f[5]
            and hand.finger_names is f[6] and hand.r_m is f[7] and hand.r_p is f[8] and
            hand.r_d is f[9] and hand.k_p is f[10] and hand.k_d is f[11])


class _KernelInputs:
    """A hand's inputs to the compiled kernels, made once per hand (Gamma runs many
    times a step on small batches in the refinement and the move choice, where making
    them each call cost more than the compiled loop itself).

    fields: what they were made from (:func:`_hand_fields`), compared by identity on
    every use: a field replaced on the object (``object.__setattr__`` of the frozen
    dataclass) makes them again. per_finger: (F,) float64 parameters by name (see
    :func:`_per_finger_arrays`). args: the kernel's parameter tuples by the id of the
    options, each with the options it was made for (:func:`_kernel_args`).

    Arrays the hand already holds in the kernels' form are the hand's own objects, not
    copies, so an in-place change of one is seen: the geometry and the limits when
    writable (a read-only one is copied, as :func:`handcli._jit.writable` always
    did), a per-finger parameter when an (F,) C-contiguous writable float64 array.
    """

    __slots__ = ("args", "fields", "per_finger")

    def __init__(self, fields: tuple) -> None:
        self.fields = fields
        self.per_finger: dict[str, Array] = {}
        self.args: dict[int, tuple[GammaOptions, tuple]] = {}


def _kernel_inputs(hand: HandModel) -> _KernelInputs:
    """The hand's :class:`_KernelInputs`, made on first use."""
    cached = hand.__dict__.get(_CACHE)
    if cached is not None and _same_fields(hand, cached.fields):
        return cached
    cached = _KernelInputs(_hand_fields(hand))
    object.__setattr__(hand, _CACHE, cached)
    return cached


def _kernel_args(hand: HandModel, options: GammaOptions) -> tuple:
    """The compiled Gamma kernel's inputs after c_prev and du, made once per hand and
    options: three fingers, ``base`` to ``max_newton_step`` of
    :func:`handcli.model._kernels._gamma3_rows` (x_init follows); two fingers, ``base``
    to ``check_minimum`` of :func:`handcli.model._kernels._gamma2_rows` (convexify
    follows). Every array among them is writable."""
    inputs = _kernel_inputs(hand)
    key = id(options)
    hit = inputs.args.get(key)
    if hit is not None and hit[0] is options:
        return hit[1]
    geometry = (writable(hand.base), writable(hand.up), writable(hand.inward),
                writable(hand.contact_st), hand.link_proximal)
    limits = writable(hand.limits)
    if hand.n_fingers == 2:
        args = (*geometry, *_per_finger_arrays(hand, "r_m", "r_p", "r_d", "k_p", "k_d"),
                options.max_iter, options.tol_h, options.tol_x, options.min_pivot, limits,
                options.limit_slack, options.max_joint_step, options.max_newton_step,
                options.min_reduced_hessian, options.tol_stationary, options.check_minimum)
    else:
        args = (*geometry, *_per_finger_arrays(hand, "r_m", "r_p", "r_d"),
                options.max_iter, options.tol_h, options.tol_x, options.min_pivot, limits,
                options.limit_slack, options.max_joint_step, options.max_newton_step)
    if len(inputs.args) >= 8:         # options made per call (e.g. relaxed ones): bounded
        inputs.args.clear()
    inputs.args[key] = (options, args)
    return args


def _per_finger_arrays(hand: HandModel, *names: str) -> list[Array]:
    """The hand's parameters ``names`` (r_m, r_p, r_d: m; k_p, k_d: N m/rad) as (F,)
    contiguous float64 writable arrays, a scalar repeated for every finger: the one
    signature the compiled kernels take for scalar and per-finger hands alike. Made once
    per hand (see :class:`_KernelInputs`)."""
    made = _kernel_inputs(hand).per_finger
    out = []
    for name in names:
        v = made.get(name)
        if v is None:
            v = made[name] = _per_finger_array(hand, name)
        out.append(v)
    return out


def _per_finger_array(hand: HandModel, name: str) -> Array:
    """:func:`_per_finger_arrays` of one parameter, made."""
    F = hand.n_fingers
    raw = getattr(hand, name)
    v = np.asarray(raw, dtype=np.float64)
    if v.shape not in ((), (F,)):
        raise InputError(f"hand.{name}: expected one value or one per finger ({F},), "
                         f"found shape {v.shape}")
    if v is raw and v.flags.c_contiguous and v.flags.writeable:
        return v
    out = np.empty(F)
    out[:] = v
    return out


def _move_rows(du: Array, M: int, F: int) -> Array:
    """du as (M, F) float64 rows: (F,) (one move for every row) repeated into a new
    C-contiguous array, (M, F) as it is, any other shape by ``np.broadcast_to`` (which
    says what does not fit)."""
    du = np.asarray(du, dtype=float)
    shape = du.shape
    if shape == (M, F):
        return du
    if shape == (F,):
        rows = np.empty((M, F))
        rows[:] = du
        return rows
    return np.broadcast_to(du, (M, F))


def _kernel_rows(a: Array) -> Array:
    """a (float64) itself when C-contiguous and writable, else a C-contiguous copy: the
    one array layout the compiled kernels are compiled for."""
    flags = a.flags
    if flags.c_contiguous and flags.writeable:
        return a
    return np.array(a, order="C")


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
        du: (F,) or (M, F) finger-motor increments, rad of motor shaft; the tendon
            takes up ``hand.transmission`` of r_m du.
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
    du = _move_rows(du, c_prev.shape[0], hand.n_fingers)
    if np.any(np.asarray(hand.transmission) != 1.0):
        du = du * hand.transmission                 # the tendon taken up (eq. 18)
    # (gamma_hands does to each of its hands' rows what is done to du here: a change
    # here goes there too; tests/test_gamma_hands.py compares the two)
    if math.isfinite(hand.tendon_stiffness):
        # the elastic tendon (C1-C3 of handcli.model.compliance), from the stretch that
        # holds c_prev at rest; k = inf above is exactly the rigid eq. 18
        c_new, failed = compliance.compliant_gamma(
            hand, c_prev, du, hand.tendon_stiffness, spring_scale=hand.spring_scale,
            options=options, compiled=compiled)
        return (c_new, failed, None) if with_cs else (c_new, failed)

    def solve(rows: NDArray[np.int64] | None, c: Array, d: Array, opts: GammaOptions,
              x0: Array | None = None, convexify: bool = False) -> tuple:
        return _gamma_once(hand, c, d, opts, compiled, x0, convexify)

    return _along_path(solve, c_prev, du, options, x_init, with_cs,
                       compiled_rows=compiled and _kernels is not None)


_Solve = Callable[..., tuple]
"""``solve(rows, c_prev, du, options, x_init=None, convexify=False)``: one solve of
Gamma (:func:`_gamma_once`'s returns) of the rows ``rows`` (sorted indices into the
batch :func:`_continued` was given; None: all of them), whose inputs are c_prev and
du."""


def _along_path(solve: _Solve, c_prev: Array, du: Array, options: GammaOptions,
                x_init: Array | None, with_cs: bool, compiled_rows: bool = False) -> tuple:
    """:func:`_continued`, on a two-finger hand along the move's path: a row whose
    largest motor increment exceeds ``options.path_part`` takes the move in the fewest
    equal parts of at most that size (each part by :func:`_continued`); a row that
    fails a part is failed and keeps c_prev. The parts depend on the row alone, so any
    batching of the rows gives the same result."""
    F = c_prev.shape[1] // 2
    n = np.ones(len(c_prev), dtype=np.int64)
    if F == 2 and options.path_part > 0 and len(c_prev):
        big = np.max(np.abs(np.where(np.isfinite(du), du, 0.0)), axis=1)
        n = np.maximum(1, np.ceil(big / options.path_part - 1e-12)).astype(np.int64)
    if np.all(n == 1):
        return _continued(solve, c_prev, du, options, x_init, with_cs, compiled_rows)
    c_new = c_prev.copy()
    failed = np.zeros(len(c_prev), dtype=bool)
    part = du / n[:, None]
    for k in range(int(n.max())):
        sel = np.flatnonzero((n > k) & ~failed)
        if len(sel) == 0:
            break

        def sub(idx: NDArray[np.int64] | None, c: Array, d: Array, opts: GammaOptions,
                x0: Array | None = None, convexify: bool = False,
                sel: NDArray[np.int64] = sel) -> tuple:
            return solve(sel if idx is None else sel[idx], c, d, opts, x0, convexify)

        c_part, f_part = _continued(sub, c_new[sel], part[sel], options, None, False,
                                    compiled_rows)
        c_new[sel] = c_part
        failed[sel] |= f_part
    c_new = np.where(failed[:, None], np.where(np.isfinite(c_prev), c_prev, 0.0), c_new)
    return (c_new, failed, None) if with_cs else (c_new, failed)


def _continued(solve: _Solve, c_prev: Array, du: Array, options: GammaOptions,
               x_init: Array | None, with_cs: bool, compiled_rows: bool = False) -> tuple:
    """:func:`gamma` after its inputs are checked: one solve of every row, then the
    rows that need it solved again by continuation (see :func:`gamma`).

    ``compiled_rows``: ``solve`` is the compiled kernel, which solves each row on its
    own; then a three-finger row that fails a part of the continuation is not solved
    through the parts left (it ends at c_prev either way)."""
    c_new, failed, curv, cs, not_min = solve(None, c_prev, du, options, x_init)

    def done() -> tuple:
        return (c_new, failed, cs) if with_cs else (c_new, failed)

    if options.substeps <= 1:
        return done()
    # rows with non-finite input come back failed with curvature inf: not retried
    if not_min is None:               # three fingers: no second-order test
        hard = (failed | (curv > options.continuation_curvature)) & np.isfinite(curv)
        resolve = None
    else:
        hard = (((failed & ~not_min) | (curv > options.continuation_curvature)) &
                np.isfinite(curv))
        # stationary points that are not minima: re-solved below, unless the
        # continuation here (as before the second-order test existed) ends at a minimum
        resolve = not_min & ~hard
    if hard.any():
        idx = np.flatnonzero(hard)
        c = c_prev[idx]
        part = du[idx] / options.substeps
        bad = np.zeros(len(idx), dtype=bool)
        # only the last part takes the second-order test: a row that ends at a minimum
        # keeps the result it had before the test existed
        unchecked = _unchecked(options)
        skip_failed = compiled_rows and resolve is None     # three fingers
        for k in range(options.substeps):
            last = k == options.substeps - 1
            opts = options if last else unchecked
            if skip_failed and bad.any():
                # a row already failed ends at c_prev whatever its later parts give,
                # and the kernel solves each row on its own: the rest are the same to
                # the bit without it
                go = np.flatnonzero(~bad)
                c = c.copy()
                if len(go):
                    c[go], f_go, _, _, _ = solve(idx[go], c[go], part[go], opts)
                    bad[go] |= f_go
                nm = None
                continue
            c, f, _, _, nm = solve(idx, c, part, opts)
            bad |= f
        # each part's solve flags a jump of more than max_joint_step; the whole path
        # may turn a joint further (a 0.6 rad motor move can turn one by more than that)
        c_new[idx] = np.where(bad[:, None], c_prev[idx], c)
        failed[idx] = bad
        if cs is not None:               # the re-solved rows: evaluated
            cs[idx] = trig_of(c_new[idx])
        if resolve is not None:
            # still failed, and the first solve or the continuation's end was a
            # stationary point but not a minimum: as below
            saddle = np.zeros(len(idx), dtype=bool) if nm is None else nm
            resolve[idx[bad & (saddle | not_min[idx])]] = True
    if resolve is not None and resolve.any():
        idx = np.flatnonzero(resolve)
        c_new[idx], failed[idx] = _continue_to_minimum(solve, idx, c_prev[idx], du[idx],
                                                       options)
        if cs is not None:
            cs[idx] = trig_of(c_new[idx])
    return done()


def _unchecked(options: GammaOptions) -> GammaOptions:
    """options without the second-order test (the continuation's parts but the last),
    made once per distinct options."""
    try:
        return _unchecked_cached(options)
    except TypeError:                 # unhashable (a list among the settings)
        return dataclasses.replace(options, check_minimum=False)


@functools.lru_cache(maxsize=16)
def _unchecked_cached(options: GammaOptions) -> GammaOptions:
    return dataclasses.replace(options, check_minimum=False)


def _continue_to_minimum(solve: _Solve, rows: NDArray[np.int64], c_prev: Array, du: Array,
                         options: GammaOptions) -> tuple[Array, NDArray[np.bool_]]:
    """Re-solve rows whose Gamma was a stationary point but not a minimum.

    For each n of ``options.minimum_substeps`` in turn, the rows still unsolved take
    the move in n equal parts from c_prev, each part by Newton with the tangent
    curvature made positive (``convexify``) and checked for a minimum; a row is solved
    by the first n at which every part converges to a minimum and the whole move
    does not jump (each part within max_joint_step of where it started).

    Args:
        rows: (K,) which rows of the batch these are (sorted), for ``solve``.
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
            c, f, _, _, _ = solve(rows[todo], c, part, options, convexify=True)
            bad |= f          # each part checked for a jump (max_joint_step), not the path
        c_out[todo[~bad]] = c[~bad]
        failed[todo[~bad]] = False
        todo = todo[bad]
        if len(todo) == 0:
            break
    return c_out, failed


class HandRows:
    """Which rows of a batch move under which hand, for :func:`gamma_hands`: the first
    counts[0] rows under hands[0], the next counts[1] under hands[1], and so on.

    Made once for the calls of one computation (every move of a trajectory): the hands'
    compiled-kernel inputs are gathered once per options and reused, so the hands must
    stay as they are while it is used (a HandModel is frozen; :meth:`HandModel.replace`
    makes a new one, which needs a new HandRows).

    Args:
        hands: H hand models with the same number of fingers F.
        counts: (H,) rows of each hand, each >= 0, in order.
    """

    def __init__(self, hands: Sequence[HandModel], counts: Sequence[int]) -> None:
        self.hands = tuple(hands)
        self.counts = tuple(int(n) for n in counts)
        if not self.hands or len(self.counts) != len(self.hands) or \
                min(self.counts) < 0:
            raise InputError(f"counts: expected one row count >= 0 per hand "
                             f"({len(self.hands)} hands), found {list(self.counts)}")
        self.F = self.hands[0].n_fingers
        if any(h.n_fingers != self.F for h in self.hands):
            raise InputError(f"hands: expected the same number of fingers, found "
                             f"{[h.n_fingers for h in self.hands]}")
        self.starts = np.concatenate([[0], np.cumsum(self.counts)]).astype(np.int64)
        # one batch through the compiled kernels, or gamma() one hand at a time
        self.batched = _kernels is not None and self.F in (2, 3) and not any(
            math.isfinite(h.tendon_stiffness) for h in self.hands)
        self._args: dict[int, tuple[GammaOptions, list[tuple]]] = {}

    @property
    def n_rows(self) -> int:
        """M, the rows of the batch."""
        return int(self.starts[-1])

    def kernel_args(self, options: GammaOptions) -> list[tuple]:
        """Every hand's :func:`_kernel_args` for ``options``, made once per options."""
        made = self._args.get(id(options))
        if made is None or made[0] is not options:
            if len(self._args) >= 8:
                self._args.clear()
            made = self._args[id(options)] = (options, [_kernel_args(h, options)
                                                        for h in self.hands])
        return made[1]


def gamma_hands(rows: HandRows, c_prev: Array, du: Array,
                options: GammaOptions = DEFAULT_OPTIONS) -> tuple[Array, NDArray[np.bool_]]:
    """Gamma (eq. 7) of several hands in one batch (which rows under which hand:
    ``rows``).

    The result is bit for bit that of :func:`gamma` (compiled) of each hand on its own
    rows, concatenated; with compiled kernels and rigid tendons it costs one batch's
    Python work instead of one per hand (each hand's rows are one row range of the
    compiled loop, and the continuation re-solves the rows of every hand together),
    which is most of Gamma's cost for the small batches of the refinement's
    finite differences over the hand's parameters. Other hands (elastic tendon, or
    without numba) are solved by :func:`gamma` one hand at a time.

    Args:
        rows: the hands and their row counts, summing to M.
        c_prev: (M, 2F) configurations before the move, rad.
        du: (F,) or (M, F) finger-motor increments, rad of motor shaft.
    Returns:
        c_new (M, 2F), rad, and failed (M,): as :func:`gamma`'s.
    """
    c_prev = np.asarray(c_prev, dtype=float)
    M = c_prev.shape[0]
    if M != rows.n_rows:
        raise InputError(f"c_prev: expected the {rows.n_rows} rows of the hands' counts, "
                         f"found {M}")
    starts, hands = rows.starts, rows.hands
    if M == 0 or not rows.batched:
        d = np.asarray(du, dtype=float)
        per_row = d.ndim == 2 and d.shape[0] == M
        parts = [gamma(h, c_prev[a:b], d[a:b] if per_row else d, options)
                 for h, a, b in zip(hands, starts[:-1], starts[1:], strict=True) if b > a]
        if not parts:
            return c_prev.copy(), np.zeros(0, dtype=bool)
        return (np.concatenate([p[0] for p in parts]),
                np.concatenate([p[1] for p in parts]))
    # what gamma() does to du, for every hand's rows (a change there goes here too)
    du = _move_rows(du, M, rows.F)
    gains = [(a, b, h.transmission) for h, a, b in zip(hands, starts[:-1], starts[1:],
                                                        strict=True)
             if np.any(np.asarray(h.transmission) != 1.0)]
    if gains:
        du = np.array(du, dtype=float)              # a copy: the caller's stays as it was
        for a, b, g in gains:
            du[a:b] = du[a:b] * g                   # the tendon taken up (eq. 18)
    three = rows.F == 3

    def solve(idx: NDArray[np.int64] | None, c: Array, d: Array, opts: GammaOptions,
              x0: Array | None = None, convexify: bool = False) -> tuple:
        bounds = (starts if idx is None else np.searchsorted(idx, starts)).tolist()
        ranges = [(lo, hi, a) for a, lo, hi in zip(rows.kernel_args(opts), bounds[:-1],
                                                   bounds[1:], strict=True) if hi > lo]
        c, d = _kernel_rows(c), _kernel_rows(d)
        if three:
            return (*_kernels.gamma3_ranges(c, d, ranges, _NO_INIT), None)
        out, failed, curv, not_min = _kernels.gamma2_ranges(c, d, ranges, convexify)
        return out, failed, curv, None, not_min

    return _along_path(solve, c_prev, du, options, None, False, compiled_rows=True)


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
    du = np.asarray(du, dtype=float)
    if du.shape != (M, F):
        du = np.broadcast_to(du, (M, F))
    if F == 3 and compiled and _kernels is not None:
        x0 = _NO_INIT if x_init is None else _kernel_rows(np.asarray(x_init, dtype=float))
        return *_kernels.gamma3(_kernel_rows(c_prev), _kernel_rows(du),
                                *_kernel_args(hand, options), x0, checked=True), None
    if F == 2 and compiled and _kernels is not None:
        out, failed, curv, not_min = _kernels.gamma2(
            _kernel_rows(c_prev), _kernel_rows(du), *_kernel_args(hand, options), convexify,
            checked=True)
        return out, failed, curv, None, not_min
    rho = hand.r_p / hand.r_d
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
