"""Compiled per-particle kernels (numba) behind the batched model functions.

Why numba: Gamma for 10,000 Model O particles must take a few milliseconds. In
batched numpy one Newton iteration is about a hundred passes over arrays of M,
and ``np.cos`` costs about 9 ns an element on this class of machine without SIMD
trig, so the numpy version (kept in :mod:`handcli.model.motion` as the reference
and for two-finger hands) takes about 25 ms. A per-particle loop compiled by numba
keeps every intermediate in registers and runs particles in parallel on all
cores.

The maths is exactly that of :func:`handcli.model.motion._gamma_three_fingers`:
tendon equations (eq. 18) eliminated, Newton on the three rigidity equations
(eq. 6) by Cramer's rule, cos and sin advanced by Taylor series after the first
evaluation. Tests compare the two and both against scipy SLSQP.

The pulley radii (and the two-finger kernel's springs) come as (F,) arrays, one value
per finger, so a hand whose fingers differ (the simulator's true hand, a fit of
per-finger pulley ratios) runs compiled too; a hand with one value each passes it F
times, with bit-identical results.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numba import njit

from handcli import _jit
from handcli._jit import run_rows, writable

_I6, _I12, _I20, _I30, _I42, _I56, _I72, _I90 = (1.0 / 6.0, 1.0 / 12.0, 1.0 / 20.0,
                                                 1.0 / 30.0, 1.0 / 42.0, 1.0 / 56.0,
                                                 1.0 / 72.0, 1.0 / 90.0)
_I110, _I132, _I156, _I182, _I210, _I240, _I272 = (1.0 / 110.0, 1.0 / 132.0, 1.0 / 156.0,
                                                   1.0 / 182.0, 1.0 / 210.0, 1.0 / 240.0,
                                                   1.0 / 272.0)


@njit(cache=True)
def _step_cs(c: float, s: float, d: float) -> tuple[float, float]:
    """(cos(a + d), sin(a + d)) from c = cos a, s = sin a (Taylor in d, |d| small)."""
    ad = abs(d)
    y = d * d
    # Horner in y, multiplying by the reciprocals of (2k-1)(2k) and (2k)(2k+1): a
    # division costs about 14 cycles of latency on the dependency chain, a product 4
    if ad <= 0.01:
        # the first omitted terms, d^10/10! and d^11/11!, are below 1e-26
        cd = 1.0 - y * 0.5 * (1.0 - y * _I12 * (1.0 - y * _I30 * (1.0 - y * _I56)))
        sd = d * (1.0 - y * _I6 * (1.0 - y * _I20 * (1.0 - y * _I42 * (1.0 - y * _I72))))
    elif ad <= 0.3:
        # the first omitted terms, d^18/18! and d^19/19!, are below 1e-25
        cd = 1.0 - y * 0.5 * (1.0 - y * _I12 * (1.0 - y * _I30 * (1.0 - y * _I56 * (
            1.0 - y * _I90 * (1.0 - y * _I132 * (1.0 - y * _I182 * (1.0 - y * _I240)))))))
        sd = d * (1.0 - y * _I6 * (1.0 - y * _I20 * (1.0 - y * _I42 * (1.0 - y * _I72 * (
            1.0 - y * _I110 * (1.0 - y * _I156 * (1.0 - y * _I210 * (1.0 - y * _I272))))))))
    else:
        cd = math.cos(d)
        sd = math.sin(d)
    return c * cd - s * sd, s * cd + c * sd


@njit(cache=True)
def _along_tendon(x: float, cx: float, sx: float, f: float, cf: float, sf: float, d: float,
                  rho: float) -> tuple[float, float, float, float, float, float]:
    """Move a proximal angle x by d with phi = x + th_d following eq. 18 (by
    (1 - rho) d), carrying their cosines and sines: (x, cx, sx, f, cf, sf) after."""
    cx, sx = _step_cs(cx, sx, d)
    cf, sf = _step_cs(cf, sf, (1.0 - rho) * d)
    return x + d, cx, sx, f + (1.0 - rho) * d, cf, sf


@njit(cache=True)
def _finger(cx: float, sx: float, cf: float, sf: float, f: int, base: np.ndarray,
            up: np.ndarray, inward: np.ndarray, st: np.ndarray, L: float, rho: float
            ) -> tuple[float, float, float, float, float, float]:
    """Contact centre of finger f (3 floats) and its derivative along the tendon
    constraint, d/dth_p with dth_d = -rho dth_p (3 floats)."""
    ud = st[f, 0] * cf - st[f, 1] * sf
    nd = st[f, 0] * sf + st[f, 1] * cf
    qu = L * cx + ud
    qn = L * sx + nd
    dqu = -L * sx - (1.0 - rho) * nd
    dqn = L * cx + (1.0 - rho) * ud
    return (base[f, 0] + qu * up[f, 0] + qn * inward[f, 0],
            base[f, 1] + qu * up[f, 1] + qn * inward[f, 1],
            base[f, 2] + qu * up[f, 2] + qn * inward[f, 2],
            dqu * up[f, 0] + dqn * inward[f, 0],
            dqu * up[f, 1] + dqn * inward[f, 1],
            dqu * up[f, 2] + dqn * inward[f, 2])


@njit(cache=True)
def _pair(pf: tuple, pg: tuple, D: float) -> tuple[float, float, float]:
    """(-h, dh/dx_f, dh/dx_g) for one finger pair, h = (|c_f - c_g|^2 - D^2) / (2 D)."""
    e0 = pf[0] - pg[0]
    e1 = pf[1] - pg[1]
    e2 = pf[2] - pg[2]
    d2 = e0 * e0 + e1 * e1 + e2 * e2
    return ((D * D - d2) / (2.0 * D), (e0 * pf[3] + e1 * pf[4] + e2 * pf[5]) / D,
            -(e0 * pg[3] + e1 * pg[4] + e2 * pg[5]) / D)


@njit(cache=True)
def _dist(pf: tuple, pg: tuple) -> float:
    return math.sqrt((pf[0] - pg[0]) ** 2 + (pf[1] - pg[1]) ** 2 + (pf[2] - pg[2]) ** 2)


@njit(cache=True)
def _bad_input(c_prev: np.ndarray, du: np.ndarray, m: int, out: np.ndarray) -> bool:
    """True when row m of c_prev or du is not finite; then out[m] = c_prev[m] with
    non-finite entries replaced by 0 (the caller flags the row failed)."""
    finite = True
    for j in range(c_prev.shape[1]):
        if not math.isfinite(c_prev[m, j]):
            finite = False
    for j in range(du.shape[1]):
        if not math.isfinite(du[m, j]):
            finite = False
    if not finite:
        for j in range(c_prev.shape[1]):
            v = c_prev[m, j]
            out[m, j] = v if math.isfinite(v) else 0.0
    return not finite


@njit(cache=True)
def _inside(c_prev: np.ndarray, m: int, out: np.ndarray, limits: np.ndarray,
            limit_slack: float, max_joint_step: float) -> bool:
    """True when out[m] is inside the joint limits and within max_joint_step of
    c_prev[m] (the tests of :func:`_accept`, without changing anything)."""
    for j in range(c_prev.shape[1]):
        lo = limits[j % 2, 0] - limit_slack
        hi = limits[j % 2, 1] + limit_slack
        v = out[m, j]
        if not (lo <= v <= hi) or abs(v - c_prev[m, j]) > max_joint_step:
            return False
    return True


@njit(cache=True)
def _accept(c_prev: np.ndarray, m: int, out: np.ndarray, good: bool, limits: np.ndarray,
            limit_slack: float, max_joint_step: float) -> bool:
    """Keep out[m] if the solve was good and it stays inside the joint limits and within
    max_joint_step of c_prev[m]; otherwise put c_prev[m] back. Returns failed."""
    for j in range(c_prev.shape[1]):
        lo = limits[j % 2, 0] - limit_slack
        hi = limits[j % 2, 1] + limit_slack
        v = out[m, j]
        if not (lo <= v <= hi) or abs(v - c_prev[m, j]) > max_joint_step:
            good = False
    if not good:
        for j in range(c_prev.shape[1]):
            out[m, j] = c_prev[m, j]
    return not good


@njit(cache=True, nogil=True)
def _gamma3_rows(lo: int, hi: int, c_prev: np.ndarray, du: np.ndarray, base: np.ndarray,
                 up: np.ndarray, inward: np.ndarray, contact_st: np.ndarray, L: float,
                 r_m: np.ndarray, r_p: np.ndarray, r_d: np.ndarray, max_iter: int,
                 tol_h: float,
                 tol_x: float, min_pivot: float, limits: np.ndarray, limit_slack: float,
                 max_joint_step: float, max_newton_step: float, x_init: np.ndarray,
                 out: np.ndarray, failed: np.ndarray, curv: np.ndarray, cs: np.ndarray
                 ) -> None:
    """Gamma for three fingers on the rows [lo, hi), one particle per loop iteration,
    all in registers; writes out, failed, curv and cs (allocated by :func:`gamma3`:
    failed all True, curv all 0).

    Args:
        c_prev: (M, 6) joint angles [th_p1, th_d1, ...], rad.
        du: (M, 3) finger motor increments, rad.
        base, up, inward: (3, 3) finger geometry, m and unit vectors.
        contact_st: (3, 2) contact in the distal frame, m.
        r_m, r_p, r_d: (3,) float64 motor, proximal and distal pulley radii of each
            finger, m (a hand with one value each passes it three times); finger f
            follows eq. 18 with its own, rho_f = r_p[f] / r_d[f].
        limits: (2, 2) [[p_lo, p_hi], [d_lo, d_hi]] joint limits, rad.
        x_init: (M, 3) proximal angles to start Newton from (a warm start: the distal
            angles follow by eq. 18), or (0, 3) to start from c_prev.
    Returns:
        c_new (M, 6), failed (M,), and curvature (M,): how far the solution lies from
        the first Newton step's tangent prediction, or from the warm start (rad), a
        measure of how nonlinear the step was (the caller re-solves large ones by
        continuation from c_prev), and cs (M, 12): [cos th_p, sin th_p, cos phi,
        sin phi] of each finger at c_new (phi = th_p + th_d), the values Newton carried,
        for the grasp frames (:func:`handcli.model._frame_kernels.grasp_frames_cs`)
        without evaluating the trigonometry again. Failed rows
        (singular, not converged, beyond the limits, jumped more than max_joint_step,
        or non-finite input) hold c_prev
        (zeros where c_prev itself was not finite), and cs of what they hold.
    """
    M = c_prev.shape[0]
    rho0, rho1, rho2 = r_p[0] / r_d[0], r_p[1] / r_d[1], r_p[2] / r_d[2]
    st = contact_st
    for m in range(lo, hi):
        if _bad_input(c_prev, du, m, out):
            curv[m] = np.inf
            _cs_of(out, m, cs)
            continue
        x0, x1, x2 = c_prev[m, 0], c_prev[m, 2], c_prev[m, 4]
        f0, f1, f2 = x0 + c_prev[m, 1], x1 + c_prev[m, 3], x2 + c_prev[m, 5]   # phi
        cx0, sx0, cx1, sx1 = math.cos(x0), math.sin(x0), math.cos(x1), math.sin(x1)
        cx2, sx2 = math.cos(x2), math.sin(x2)
        cf0, sf0, cf1, sf1 = math.cos(f0), math.sin(f0), math.cos(f1), math.sin(f1)
        cf2, sf2 = math.cos(f2), math.sin(f2)
        p0 = _finger(cx0, sx0, cf0, sf0, 0, base, up, inward, st, L, rho0)
        p1 = _finger(cx1, sx1, cf1, sf1, 1, base, up, inward, st, L, rho1)
        p2 = _finger(cx2, sx2, cf2, sf2, 2, base, up, inward, st, L, rho2)
        D0, D1, D2 = _dist(p0, p1), _dist(p0, p2), _dist(p1, p2)           # eq. 6 targets
        # eq. 18 at fixed th_p: phi moves by r_m du / r_d (each finger its own)
        d = r_m[0] * du[m, 0] / r_d[0]
        f0 += d
        cf0, sf0 = _step_cs(cf0, sf0, d)
        d = r_m[1] * du[m, 1] / r_d[1]
        f1 += d
        cf1, sf1 = _step_cs(cf1, sf1, d)
        d = r_m[2] * du[m, 2] / r_d[2]
        f2 += d
        cf2, sf2 = _step_cs(cf2, sf2, d)
        first = True
        if x_init.shape[0] == M:     # warm start: move x there, phi along eq. 18
            x0, cx0, sx0, f0, cf0, sf0 = _along_tendon(x0, cx0, sx0, f0, cf0, sf0,
                                                       x_init[m, 0] - x0, rho0)
            x1, cx1, sx1, f1, cf1, sf1 = _along_tendon(x1, cx1, sx1, f1, cf1, sf1,
                                                       x_init[m, 1] - x1, rho1)
            x2, cx2, sx2, f2, cf2, sf2 = _along_tendon(x2, cx2, sx2, f2, cf2, sf2,
                                                       x_init[m, 2] - x2, rho2)
            first = False            # curvature: the distance from the warm start
        converged = False
        lx0, lx1, lx2 = x0, x1, x2   # the first-order (tangent) prediction
        for _ in range(max_iter):
            p0 = _finger(cx0, sx0, cf0, sf0, 0, base, up, inward, st, L, rho0)
            p1 = _finger(cx1, sx1, cf1, sf1, 1, base, up, inward, st, L, rho1)
            p2 = _finger(cx2, sx2, cf2, sf2, 2, base, up, inward, st, L, rho2)
            r0, a0, b0 = _pair(p0, p1, D0)
            r1, a1, b1 = _pair(p0, p2, D1)
            r2, a2, b2 = _pair(p1, p2, D2)
            # J = [[a0, b0, 0], [a1, 0, b1], [0, a2, b2]]; Cramer's rule for J dx = -h
            det = -a0 * b1 * a2 - b0 * a1 * b2
            # |det| > min_pivot |row 0| |row 1| |row 2|, squared (no hypot, no sqrt)
            scale2 = (a0 * a0 + b0 * b0) * (a1 * a1 + b1 * b1) * (a2 * a2 + b2 * b2)
            if not det * det > min_pivot * min_pivot * scale2:
                break
            inv = 1.0 / det
            dx0 = (-r0 * b1 * a2 - b0 * r1 * b2 + b0 * b1 * r2) * inv
            dx1 = (a0 * r1 * b2 - a0 * b1 * r2 - r0 * a1 * b2) * inv
            dx2 = (-a0 * r1 * a2 - b0 * a1 * r2 + r0 * a1 * a2) * inv
            if not (math.isfinite(dx0) and math.isfinite(dx1) and math.isfinite(dx2)):
                break
            if first:
                lx0, lx1, lx2 = x0 + dx0, x1 + dx1, x2 + dx2
                first = False
            big = max(abs(dx0), abs(dx1), abs(dx2))
            if big > max_newton_step:  # trust region: keeps Newton from leaving the branch
                dx0 *= max_newton_step / big
                dx1 *= max_newton_step / big
                dx2 *= max_newton_step / big
            x0, cx0, sx0, f0, cf0, sf0 = _along_tendon(x0, cx0, sx0, f0, cf0, sf0, dx0, rho0)
            x1, cx1, sx1, f1, cf1, sf1 = _along_tendon(x1, cx1, sx1, f1, cf1, sf1, dx1, rho1)
            x2, cx2, sx2, f2, cf2, sf2 = _along_tendon(x2, cx2, sx2, f2, cf2, sf2, dx2, rho2)
            rmax = max(abs(r0), abs(r1), abs(r2))
            if rmax < tol_h and max(abs(dx0), abs(dx1), abs(dx2)) < tol_x:
                converged = True
                break
        out[m, 0], out[m, 1] = x0, f0 - x0
        out[m, 2], out[m, 3] = x1, f1 - x1
        out[m, 4], out[m, 5] = x2, f2 - x2
        curv[m] = max(abs(x0 - lx0), abs(x1 - lx1), abs(x2 - lx2))
        failed[m] = _accept(c_prev, m, out, converged, limits, limit_slack, max_joint_step)
        if failed[m]:
            _cs_of(out, m, cs)       # c_prev is back: its own cos and sin
        else:
            cs[m, 0], cs[m, 1], cs[m, 2], cs[m, 3] = cx0, sx0, cf0, sf0
            cs[m, 4], cs[m, 5], cs[m, 6], cs[m, 7] = cx1, sx1, cf1, sf1
            cs[m, 8], cs[m, 9], cs[m, 10], cs[m, 11] = cx2, sx2, cf2, sf2


@njit(cache=True, error_model="numpy")
def _cs_from_angles(c: np.ndarray, m: int, f: int) -> tuple[float, float, float, float]:
    """(cos th_p, sin th_p, cos phi, sin phi) of finger f of particle m, evaluated
    (phi = th_p + th_d)."""
    th_p = c[m, 2 * f]
    phi = th_p + c[m, 2 * f + 1]
    return math.cos(th_p), math.sin(th_p), math.cos(phi), math.sin(phi)


@njit(cache=True)
def _cs_of(c: np.ndarray, m: int, cs: np.ndarray) -> None:
    """cs[m] = [cos th_p, sin th_p, cos phi, sin phi] per finger of c[m], evaluated."""
    for f in range(c.shape[1] // 2):
        cs[m, 4 * f], cs[m, 4 * f + 1], cs[m, 4 * f + 2], cs[m, 4 * f + 3] = \
            _cs_from_angles(c, m, f)


def _gamma_outputs(M: int, d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Gamma kernels' outputs for M rows of d joint angles, with numba's target
    started: c_new (M, d) to be written, failed (M,) True until a row is solved, and
    curvature (M,) zeros."""
    _jit.start()
    failed = np.empty(M, dtype=np.bool_)
    failed.fill(True)
    return np.empty((M, d)), failed, np.zeros(M)


def gamma3(c_prev: np.ndarray, du: np.ndarray, *params: object, checked: bool = False
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gamma for three fingers: :func:`_gamma3_rows` over every row, split over the
    cores from :data:`handcli._jit.PARALLEL_MIN` rows on.

    Args:
        c_prev: (M, 6) joint angles, rad; du: (M, 3) motor increments, rad; params:
            the rest of :func:`_gamma3_rows`' inputs, from ``base`` to ``x_init``.
        checked: the caller guarantees that c_prev and du are writable and so is
            every array among params (made once per hand, as
            :func:`handcli.model.motion._kernel_args` does): they are passed as they
            are. Otherwise a read-only one is copied (:func:`handcli._jit.writable`).
    Returns:
        c_new (M, 6), failed (M,), curvature (M,), cs (M, 12) (see
        :func:`_gamma3_rows`).
    """
    M = c_prev.shape[0]
    out, failed, curv = _gamma_outputs(M, 6)
    cs = np.empty((M, 12))
    if not checked:
        c_prev, du, params = writable(c_prev), writable(du), tuple(map(writable, params))
    run_rows(_gamma3_rows, M, c_prev, du, *params, out, failed, curv, cs)
    return out, failed, curv, cs


def gamma3_ranges(c_prev: np.ndarray, du: np.ndarray, ranges: list[tuple[int, int, tuple]],
                  x_init: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`gamma3` of row ranges with parameters of their own (several hands in one
    batch): ``ranges`` is [(lo, hi, params)], params :func:`_gamma3_rows`' inputs from
    ``base`` to ``max_newton_step``; together they must cover the rows [0, M), each
    once. Every array writable (as ``checked``).

    Args:
        c_prev: (M, 6) joint angles, rad; du: (M, 3) motor increments, rad; x_init:
            (M, 3) warm starts or (0, 3).
    Returns:
        c_new (M, 6), failed (M,), curvature (M,), cs (M, 12), each row as
        :func:`gamma3` of its range's parameters gives it.
    """
    M = c_prev.shape[0]
    out, failed, curv = _gamma_outputs(M, 6)
    cs = np.empty((M, 12))
    _over_ranges(_gamma3_rows, ranges, (c_prev, du), (x_init, out, failed, curv, cs))
    return out, failed, curv, cs


def _over_ranges(rows_fn: Callable[..., None], ranges: list[tuple[int, int, tuple]], before: tuple,
                 after: tuple) -> None:
    """``rows_fn(lo, hi, *before, *params, *after)`` for each range (lo, hi, params):
    on this thread below :data:`handcli._jit.PARALLEL_MIN` rows (as ``run_rows`` would),
    else split over the cores."""
    for lo, hi, params in ranges:
        args = (*before, *params, *after)
        if hi - lo < _jit.PARALLEL_MIN:
            rows_fn(lo, hi, *args)
        else:
            run_rows(rows_fn, hi - lo, *args, start=lo)


@njit(cache=True)
def _finger2(cx: float, sx: float, cf: float, sf: float, f: int, base: np.ndarray,
             up: np.ndarray, inward: np.ndarray, st: np.ndarray, L: float, rho: float
             ) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Contact centre of finger f, its first and its second derivative along the tendon
    constraint (dth_d = -rho dth_p): 9 floats."""
    ud = st[f, 0] * cf - st[f, 1] * sf
    nd = st[f, 0] * sf + st[f, 1] * cf
    qu = L * cx + ud
    qn = L * sx + nd
    a = 1.0 - rho                       # dphi / dx
    dqu = -L * sx - a * nd
    dqn = L * cx + a * ud
    d2u = -L * cx - a * a * ud
    d2n = -L * sx - a * a * nd
    return (base[f, 0] + qu * up[f, 0] + qn * inward[f, 0],
            base[f, 1] + qu * up[f, 1] + qn * inward[f, 1],
            base[f, 2] + qu * up[f, 2] + qn * inward[f, 2],
            dqu * up[f, 0] + dqn * inward[f, 0],
            dqu * up[f, 1] + dqn * inward[f, 1],
            dqu * up[f, 2] + dqn * inward[f, 2],
            d2u * up[f, 0] + d2n * inward[f, 0],
            d2u * up[f, 1] + d2n * inward[f, 1],
            d2u * up[f, 2] + d2n * inward[f, 2])


@njit(cache=True, nogil=True)
def _gamma2_rows(lo: int, hi: int, c_prev: np.ndarray, du: np.ndarray, base: np.ndarray,
                 up: np.ndarray, inward: np.ndarray, contact_st: np.ndarray, L: float,
                 r_m: np.ndarray, r_p: np.ndarray, r_d: np.ndarray, k_p: np.ndarray,
                 k_d: np.ndarray, max_iter: int, tol_h: float, tol_x: float, min_pivot: float,
                 limits: np.ndarray, limit_slack: float, max_joint_step: float,
                 max_newton_step: float, min_reduced_hessian: float,
                 tol_stationary: float, check_minimum: bool, convexify: bool,
                 out: np.ndarray, failed: np.ndarray, curv: np.ndarray,
                 not_min: np.ndarray) -> None:
    """Gamma for two fingers (the T42) on the rows [lo, hi): Newton on the KKT system
    of min E(x) s.t. h(x) = 0, one particle per loop iteration; writes out, failed,
    curv and not_min (allocated by :func:`gamma2`: failed all True, curv and not_min
    all 0).

    The same iteration as the numpy path of :func:`handcli.model.motion._gamma_once`
    (exact Lagrangian Hessian, Cramer's rule on the 3x3 KKT matrix, trust region),
    with cos and sin advanced by :func:`_step_cs`. Arguments and returns as
    :func:`_gamma3_rows`, for (M, 4) configurations and (M, 2) moves, and:

    Args:
        r_m, r_p, r_d: (2,) float64 pulley radii of each finger, m; k_p, k_d: (2,)
            float64 joint springs of each finger, N m/rad (a hand with one value each
            passes it twice). Finger f has rho_f = r_p[f] / r_d[f] and the energy
            diagonal kdiag_f = k_p[f] + rho_f^2 k_d[f] (d2E/dx_f^2, eq. 15 with eq. 18
            eliminated). The tests along the tangent take one stiffness, as the numpy
            path does: min(kdiag) for the curvature (and for convexify), max(kdiag) for
            stationarity, kdiag_0 kdiag_1 for the KKT pivot.
        min_reduced_hessian, tol_stationary: the test that a converged, feasible
            solution is a minimum, at the solution with the least-squares multiplier
            lam = -(j . grad E) / |j|^2 (j = grad h). With t = (j1, -j0) tangent to
            h = 0: first order, |t . grad E| / |t| <= tol_stationary * max(kdiag) (N m;
            Newton's step test alone can pass at a non-stationary point when its
            multiplier has run away); second order, the reduced Hessian of the
            Lagrangian q = t^T (grad2 E + lam grad2 h) t / |t|^2 (N m/rad^2) above
            min_reduced_hessian * min(kdiag) (q > 0 with the first-order condition is
            sufficient for a strict local minimum; the KKT determinant is -q |t|^2).
            A solution failing either is not a minimum (typically a maximum of E along
            the constraint): failed, and ``not_min``.
        check_minimum: apply the test (False: the iteration as before the test).
        convexify: at an iterate where q <= min_reduced_hessian * min(kdiag), replace
            the tangent curvature of the Lagrangian Hessian by min(kdiag) (the springs'
            own, H + (min(kdiag) - q) t t^T / |t|^2), so the Newton step descends along the
            constraint instead of climbing to a maximum (an inertia correction), and
            take the least-squares multiplier at every iterate instead of Newton's
            update; used to re-solve the particles that failed the test.
    Returns:
        c_new, failed, curvature as :func:`_gamma3_rows`, and not_min (M,): the particles
        that converged to a feasible stationary point (inside the limits, no jump)
        and failed only the second-order test.
    """
    rho0, rho1 = r_p[0] / r_d[0], r_p[1] / r_d[1]
    kdiag0 = k_p[0] + rho0 * rho0 * k_d[0]            # d2E/dx2 of each finger, N m/rad^2
    kdiag1 = k_p[1] + rho1 * rho1 * k_d[1]
    # one stiffness for the tests along the tangent, as the numpy path: the smaller
    # diagonal for the curvature, the larger for stationarity, their product for the
    # pivot (all the one value of a hand with equal fingers)
    k_lo = min(kdiag0, kdiag1)
    qmin = min_reduced_hessian * k_lo
    gmax = tol_stationary * max(kdiag0, kdiag1)
    kscale = kdiag0 * kdiag1
    st = contact_st
    for m in range(lo, hi):
        if _bad_input(c_prev, du, m, out):
            curv[m] = np.inf
            continue
        x0, x1 = c_prev[m, 0], c_prev[m, 2]
        f0, f1 = x0 + c_prev[m, 1], x1 + c_prev[m, 3]
        cx0, sx0, cx1, sx1 = math.cos(x0), math.sin(x0), math.cos(x1), math.sin(x1)
        cf0, sf0, cf1, sf1 = math.cos(f0), math.sin(f0), math.cos(f1), math.sin(f1)
        p0 = _finger2(cx0, sx0, cf0, sf0, 0, base, up, inward, st, L, rho0)
        p1 = _finger2(cx1, sx1, cf1, sf1, 1, base, up, inward, st, L, rho1)
        D = math.sqrt((p0[0] - p1[0]) ** 2 + (p0[1] - p1[1]) ** 2 + (p0[2] - p1[2]) ** 2)
        if D < 1e-9:
            D = 1e-9
        # eq. 18 at fixed th_p (each finger its own radii); th_d = base_d - rho_f x
        bd0 = c_prev[m, 1] + (r_m[0] * du[m, 0] + r_p[0] * x0) / r_d[0]
        bd1 = c_prev[m, 3] + (r_m[1] * du[m, 1] + r_p[1] * x1) / r_d[1]
        d = r_m[0] * du[m, 0] / r_d[0]
        f0 += d
        cf0, sf0 = _step_cs(cf0, sf0, d)
        d = r_m[1] * du[m, 1] / r_d[1]
        f1 += d
        cf1, sf1 = _step_cs(cf1, sf1, d)
        lam = 0.0
        converged = False
        first = True
        lx0, lx1 = x0, x1
        for _ in range(max_iter):
            p0 = _finger2(cx0, sx0, cf0, sf0, 0, base, up, inward, st, L, rho0)
            p1 = _finger2(cx1, sx1, cf1, sf1, 1, base, up, inward, st, L, rho1)
            e0, e1, e2 = p0[0] - p1[0], p0[1] - p1[1], p0[2] - p1[2]
            h = (e0 * e0 + e1 * e1 + e2 * e2 - D * D) / (2.0 * D)
            j0 = (e0 * p0[3] + e1 * p0[4] + e2 * p0[5]) / D
            j1 = -(e0 * p1[3] + e1 * p1[4] + e2 * p1[5]) / D
            g0 = k_p[0] * x0 - rho0 * k_d[0] * (bd0 - rho0 * x0)
            g1 = k_p[1] * x1 - rho1 * k_d[1] * (bd1 - rho1 * x1)
            if first or convexify:
                # least-squares multiplier (convexify: at every iterate, so that lam
                # cannot run away when the trust region cuts the steps)
                jj = j0 * j0 + j1 * j1
                lam = -(j0 * g0 + j1 * g1) / (jj if jj > 1e-300 else 1e-300)
            hff = (p0[3] * p0[3] + p0[4] * p0[4] + p0[5] * p0[5]
                   + e0 * p0[6] + e1 * p0[7] + e2 * p0[8]) / D
            hgg = (p1[3] * p1[3] + p1[4] * p1[4] + p1[5] * p1[5]
                   - e0 * p1[6] - e1 * p1[7] - e2 * p1[8]) / D
            hfg = -(p0[3] * p1[3] + p0[4] * p1[4] + p0[5] * p1[5]) / D
            a00 = kdiag0 + lam * hff
            a11 = kdiag1 + lam * hgg
            a01 = lam * hfg
            if convexify:
                jj = j0 * j0 + j1 * j1
                if jj > 1e-300:
                    q = (a00 * j1 * j1 - 2.0 * a01 * j0 * j1 + a11 * j0 * j0) / jj
                    if q <= qmin:
                        mu = (k_lo - q) / jj
                        a00 += mu * j1 * j1
                        a11 += mu * j0 * j0
                        a01 -= mu * j0 * j1
            r0 = -(g0 + lam * j0)
            r1 = -(g1 + lam * j1)
            r2 = -h
            # KKT [[a00, a01, j0], [a01, a11, j1], [j0, j1, 0]] [dx0, dx1, dl] = r
            det = a00 * (-j1 * j1) - a01 * (-j1 * j0) + j0 * (a01 * j1 - a11 * j0)
            scale = kscale * (j0 * j0 + j1 * j1)
            if not abs(det) > min_pivot * scale:
                break
            inv = 1.0 / det
            dx0 = (r0 * (-j1 * j1) - a01 * (-j1 * r2) + j0 * (r1 * j1 - a11 * r2)) * inv
            dx1 = (a00 * (-j1 * r2 + 0.0) - r0 * (-j1 * j0) + j0 * (a01 * r2 - r1 * j0)) * inv
            dl = (a00 * (a11 * r2 - r1 * j1) - a01 * (a01 * r2 - r1 * j0)
                  + r0 * (a01 * j1 - a11 * j0)) * inv
            if not (math.isfinite(dx0) and math.isfinite(dx1) and math.isfinite(dl)):
                break
            if first:
                lx0, lx1 = x0 + dx0, x1 + dx1
                first = False
            big = max(abs(dx0), abs(dx1))
            if big > max_newton_step:
                dx0 *= max_newton_step / big
                dx1 *= max_newton_step / big
            if not convexify:
                lam += dl
            x0 += dx0
            x1 += dx1
            cx0, sx0 = _step_cs(cx0, sx0, dx0)
            cx1, sx1 = _step_cs(cx1, sx1, dx1)
            f0 += (1.0 - rho0) * dx0
            f1 += (1.0 - rho1) * dx1
            cf0, sf0 = _step_cs(cf0, sf0, (1.0 - rho0) * dx0)
            cf1, sf1 = _step_cs(cf1, sf1, (1.0 - rho1) * dx1)
            if abs(h) < tol_h and max(abs(dx0), abs(dx1)) < tol_x:
                converged = True
                break
        # final rigidity check on the returned configuration
        p0 = _finger2(cx0, sx0, cf0, sf0, 0, base, up, inward, st, L, rho0)
        p1 = _finger2(cx1, sx1, cf1, sf1, 1, base, up, inward, st, L, rho1)
        dfin = math.sqrt((p0[0] - p1[0]) ** 2 + (p0[1] - p1[1]) ** 2 + (p0[2] - p1[2]) ** 2)
        out[m, 0], out[m, 1] = x0, f0 - x0
        out[m, 2], out[m, 3] = x1, f1 - x1
        curv[m] = max(abs(x0 - lx0), abs(x1 - lx1))
        good = converged and abs(dfin - D) <= 1e-9
        if good and check_minimum:
            # at the solution: stationary along the constraint, then the second-order
            # test, with the least-squares multiplier
            e0, e1, e2 = p0[0] - p1[0], p0[1] - p1[1], p0[2] - p1[2]
            j0 = (e0 * p0[3] + e1 * p0[4] + e2 * p0[5]) / D
            j1 = -(e0 * p1[3] + e1 * p1[4] + e2 * p1[5]) / D
            g0 = k_p[0] * x0 - rho0 * k_d[0] * (bd0 - rho0 * x0)
            g1 = k_p[1] * x1 - rho1 * k_d[1] * (bd1 - rho1 * x1)
            jj = j0 * j0 + j1 * j1
            lam = -(j0 * g0 + j1 * g1) / (jj if jj > 1e-300 else 1e-300)
            hff = (p0[3] * p0[3] + p0[4] * p0[4] + p0[5] * p0[5]
                   + e0 * p0[6] + e1 * p0[7] + e2 * p0[8]) / D
            hgg = (p1[3] * p1[3] + p1[4] * p1[4] + p1[5] * p1[5]
                   - e0 * p1[6] - e1 * p1[7] - e2 * p1[8]) / D
            hfg = -(p0[3] * p1[3] + p0[4] * p1[4] + p0[5] * p1[5]) / D
            qt = ((kdiag0 + lam * hff) * j1 * j1 - 2.0 * lam * hfg * j0 * j1
                  + (kdiag1 + lam * hgg) * j0 * j0)
            tangent_g = abs(g0 * j1 - g1 * j0)          # |t . grad E|, t = (j1, -j0)
            if not (qt > qmin * jj and tangent_g <= gmax * math.sqrt(jj)):
                # not_min: failed by this test alone (not also by the limits or a jump)
                not_min[m] = _inside(c_prev, m, out, limits, limit_slack, max_joint_step)
                good = False
        failed[m] = _accept(c_prev, m, out, good, limits, limit_slack, max_joint_step)


def gamma2(c_prev: np.ndarray, du: np.ndarray, *params: object, checked: bool = False
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gamma for two fingers: :func:`_gamma2_rows` over every row, split over the
    cores from :data:`handcli._jit.PARALLEL_MIN` rows on.

    Args:
        c_prev: (M, 4) joint angles, rad; du: (M, 2) motor increments, rad; params:
            the rest of :func:`_gamma2_rows`' inputs, from ``base`` to ``convexify``.
        checked: the caller guarantees that c_prev and du are writable and so is
            every array among params (made once per hand, as
            :func:`handcli.model.motion._kernel_args` does): they are passed as they
            are. Otherwise a read-only one is copied (:func:`handcli._jit.writable`).
    Returns:
        c_new (M, 4), failed (M,), curvature (M,), not_min (M,).
    """
    M = c_prev.shape[0]
    out, failed, curv = _gamma_outputs(M, 4)
    not_min = np.zeros(M, dtype=np.bool_)
    if not checked:
        c_prev, du, params = writable(c_prev), writable(du), tuple(map(writable, params))
    run_rows(_gamma2_rows, M, c_prev, du, *params, out, failed, curv, not_min)
    return out, failed, curv, not_min


def gamma2_ranges(c_prev: np.ndarray, du: np.ndarray, ranges: list[tuple[int, int, tuple]],
                  convexify: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`gamma2` of row ranges with parameters of their own (several hands in one
    batch): ``ranges`` is [(lo, hi, params)], params :func:`_gamma2_rows`' inputs from
    ``base`` to ``check_minimum``; together they must cover the rows [0, M), each
    once. Every array writable (as ``checked``).

    Args:
        c_prev: (M, 4) joint angles, rad; du: (M, 2) motor increments, rad.
    Returns:
        c_new (M, 4), failed (M,), curvature (M,), not_min (M,), each row as
        :func:`gamma2` of its range's parameters gives it.
    """
    M = c_prev.shape[0]
    out, failed, curv = _gamma_outputs(M, 4)
    not_min = np.zeros(M, dtype=np.bool_)
    _over_ranges(_gamma2_rows, ranges, (c_prev, du), (convexify, out, failed, curv, not_min))
    return out, failed, curv, not_min
