"""Compiled per-particle kernel (numba) of the elastic-tendon Gamma.

The maths is exactly that of :func:`handcli.model.compliance._solve_numpy` (eq. C3:
semismooth Newton on the KKT system with the exact Lagrangian Hessian, the trust
region, the final eq. 6 check and the stability test of
:func:`handcli.model.compliance.stable`), with the rest state at c_prev (eq. C4)
solved per particle as well. The batched numpy version spends its time in
``einsum`` and batched ``linalg.solve`` on (M, 12, 12) arrays; here each particle's
12 x 12 system stays on the stack. Tests compare the two.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from handcli import _jit
from handcli._jit import run_rows, writable


@njit(cache=True)
def _geometry(c: np.ndarray, F: int, base: np.ndarray, up: np.ndarray, inward: np.ndarray,
              st: np.ndarray, L: float, cen: np.ndarray, d: np.ndarray, dd: np.ndarray
              ) -> None:
    """Contact centres cen (F, 3), d/d(th_p, th_d) d (F, 2, 3) and second derivatives
    dd (F, 3, 3) [pp, pd, dd] of configuration c (2F,), hand frame."""
    for f in range(F):
        tp = c[2 * f]
        phi = tp + c[2 * f + 1]
        cp, sp = math.cos(tp), math.sin(tp)
        cf, sf = math.cos(phi), math.sin(phi)
        s, t = st[f, 0], st[f, 1]
        ud = s * cf - t * sf
        nd = s * sf + t * cf
        qu, qn = L * cp + ud, L * sp + nd
        pu, pn = -L * sp - nd, L * cp + ud          # d/dth_p
        du_, dn = -nd, ud                            # d/dth_d
        ppu, ppn = -L * cp - ud, -L * sp - nd        # d2/dth_p2
        xu, xn = -ud, -nd                            # d2/dth_p dth_d = d2/dth_d2
        for k in range(3):
            cen[f, k] = base[f, k] + qu * up[f, k] + qn * inward[f, k]
            d[f, 0, k] = pu * up[f, k] + pn * inward[f, k]
            d[f, 1, k] = du_ * up[f, k] + dn * inward[f, k]
            dd[f, 0, k] = ppu * up[f, k] + ppn * inward[f, k]
            dd[f, 1, k] = xu * up[f, k] + xn * inward[f, k]
            dd[f, 2, k] = dd[f, 1, k]


@njit(cache=True)
def _lu_solve(K: np.ndarray, b: np.ndarray, N: int) -> bool:
    """Solve K x = b in place (x in b) by Gaussian elimination with partial pivoting;
    False when a pivot vanishes."""
    for i in range(N):
        p = i
        big = abs(K[i, i])
        for r in range(i + 1, N):
            if abs(K[r, i]) > big:
                big = abs(K[r, i])
                p = r
        if not big > 1e-300:
            return False
        if p != i:
            for j in range(N):
                tmp = K[i, j]
                K[i, j] = K[p, j]
                K[p, j] = tmp
            tmp = b[i]
            b[i] = b[p]
            b[p] = tmp
        inv = 1.0 / K[i, i]
        for r in range(i + 1, N):
            fct = K[r, i] * inv
            if fct != 0.0:
                for j in range(i + 1, N):
                    K[r, j] -= fct * K[i, j]
                b[r] -= fct * b[i]
    for i in range(N - 1, -1, -1):
        acc = b[i]
        for j in range(i + 1, N):
            acc -= K[i, j] * b[j]
        b[i] = acc / K[i, i]
    return True


@njit(cache=True)
def _rigidity(cen: np.ndarray, d: np.ndarray, dd: np.ndarray, D: np.ndarray, pf: np.ndarray,
              pg: np.ndarray, P: int, h: np.ndarray, J: np.ndarray, Hh: np.ndarray,
              order: int) -> None:
    """h (P,), J (P, 2F) and with order 2 the Hessians Hh (P, 2F, 2F) of eq. 6."""
    for p in range(P):
        f, g = pf[p], pg[p]
        Dp = D[p]
        e0 = cen[f, 0] - cen[g, 0]
        e1 = cen[f, 1] - cen[g, 1]
        e2 = cen[f, 2] - cen[g, 2]
        h[p] = (e0 * e0 + e1 * e1 + e2 * e2 - Dp * Dp) / (2.0 * Dp)
        for j in range(J.shape[1]):
            J[p, j] = 0.0
        for a in range(2):
            J[p, 2 * f + a] = (e0 * d[f, a, 0] + e1 * d[f, a, 1] + e2 * d[f, a, 2]) / Dp
            J[p, 2 * g + a] = -(e0 * d[g, a, 0] + e1 * d[g, a, 1] + e2 * d[g, a, 2]) / Dp
        if order < 2:
            continue
        for i in range(Hh.shape[1]):
            for j in range(Hh.shape[2]):
                Hh[p, i, j] = 0.0
        for a in range(2):
            for b in range(2):
                idx = a + b                  # 0: pp, 1: pd, 2: dd
                ff = 0.0
                gg = 0.0
                fg = 0.0
                for k in range(3):
                    ek = cen[f, k] - cen[g, k]
                    ff += d[f, a, k] * d[f, b, k] + ek * dd[f, idx, k]
                    gg += d[g, a, k] * d[g, b, k] - ek * dd[g, idx, k]
                    fg -= d[f, a, k] * d[g, b, k]
                Hh[p, 2 * f + a, 2 * f + b] = ff / Dp
                Hh[p, 2 * g + a, 2 * g + b] = gg / Dp
                Hh[p, 2 * f + a, 2 * g + b] = fg / Dp
                Hh[p, 2 * g + b, 2 * f + a] = fg / Dp


@njit(cache=True)
def _matmul(A: np.ndarray, B: np.ndarray, out: np.ndarray, n: int) -> None:
    """out = A B for (n, n) matrices (out distinct from A and B)."""
    for a in range(n):
        for b in range(n):
            acc = 0.0
            for j in range(n):
                acc += A[a, j] * B[j, b]
            out[a, b] = acc


@njit(cache=True)
def _pair_distance(cen: np.ndarray, f: int, g: int) -> float:
    """Distance between the contact centres of fingers f and g, cen (F, 3), m."""
    e2 = 0.0
    for k in range(3):
        e = cen[f, k] - cen[g, k]
        e2 += e * e
    return math.sqrt(e2)


@njit(cache=True)
def _stable(H: np.ndarray, C: np.ndarray, nc: int, n: int) -> bool:
    """Is H (n, n) positive definite on the null space of the nc rows of C (nc, n)?
    Gram-Schmidt basis Q of C's row space, then Cholesky of (I - QQ^T) H (I - QQ^T)
    + mu QQ^T with mu = |H| (as compliance.stable)."""
    Q = np.zeros((n, n))
    r = 0
    for i in range(nc):
        norm0 = 0.0
        for a in range(n):
            norm0 += C[i, a] * C[i, a]
        norm0 = math.sqrt(norm0)
        v = np.empty(n)
        for a in range(n):
            v[a] = C[i, a]
        for _ in range(2):                       # twice: re-orthogonalised
            for j in range(r):
                dot = 0.0
                for a in range(n):
                    dot += v[a] * Q[j, a]
                for a in range(n):
                    v[a] -= dot * Q[j, a]
        nv = 0.0
        for a in range(n):
            nv += v[a] * v[a]
        nv = math.sqrt(nv)
        if nv > 1e-10 * norm0 and nv > 0:
            for a in range(n):
                Q[r, a] = v[a] / nv
            r += 1
    Pn = np.zeros((n, n))
    Pr = np.zeros((n, n))
    for a in range(n):
        for b in range(n):
            acc = 0.0
            for j in range(r):
                acc += Q[j, a] * Q[j, b]
            Pr[a, b] = acc
            Pn[a, b] = (1.0 if a == b else 0.0) - acc
    mu = 0.0
    for a in range(n):
        for b in range(n):
            mu += H[a, b] * H[a, b]
    mu = math.sqrt(mu)
    HP = np.empty((n, n))
    _matmul(H, Pn, HP, n)
    Mt = np.empty((n, n))
    _matmul(Pn, HP, Mt, n)
    for a in range(n):
        for b in range(n):
            Mt[a, b] += mu * Pr[a, b]
    # Cholesky: fails (a pivot <= tol) unless positive definite
    Lc = np.zeros((n, n))
    tol = 1e-9 * mu
    for i in range(n):
        for j in range(i + 1):
            acc = 0.5 * (Mt[i, j] + Mt[j, i])
            for k in range(j):
                acc -= Lc[i, k] * Lc[j, k]
            if i == j:
                if not acc > tol:
                    return False
                Lc[i, i] = math.sqrt(acc)
            else:
                Lc[i, j] = acc / Lc[j, j]
    return True


@njit(cache=True)
def _stable_at(c: np.ndarray, T: np.ndarray, lam: np.ndarray, w: np.ndarray, one_sided: bool,
               F: int, P: int, n: int, base: np.ndarray, up: np.ndarray, inward: np.ndarray,
               st: np.ndarray, L: float, r_p: float, r_d: float, kp: float, kd: float,
               D: np.ndarray, pf: np.ndarray, pg: np.ndarray, cen: np.ndarray, d: np.ndarray,
               dd: np.ndarray, h: np.ndarray, J: np.ndarray, Hh: np.ndarray) -> bool:
    """Is c (2F,) with tensions T and multipliers lam a minimum of eq. C2 on eq. 6 (the
    Lagrangian Hessian positive definite on the constraints' null space)?"""
    _geometry(c, F, base, up, inward, st, L, cen, d, dd)
    _rigidity(cen, d, dd, D, pf, pg, P, h, J, Hh, 2)
    H = np.zeros((n, n))
    Cc = np.zeros((P + F, n))
    for i in range(n):
        H[i, i] = kp if i % 2 == 0 else kd
        for j in range(n):
            for p in range(P):
                H[i, j] += lam[p] * Hh[p, i, j]
    for p in range(P):
        for j in range(n):
            Cc[p, j] = J[p, j]
    nc = P
    for f in range(F):
        if one_sided and not T[f] > 0:
            continue
        if w[f] > 0:
            kf = 1.0 / w[f]
            H[2 * f, 2 * f] += kf * r_p * r_p
            H[2 * f, 2 * f + 1] += kf * r_p * r_d
            H[2 * f + 1, 2 * f] += kf * r_p * r_d
            H[2 * f + 1, 2 * f + 1] += kf * r_d * r_d
        else:
            Cc[nc, 2 * f] = r_p
            Cc[nc, 2 * f + 1] = r_d
            nc += 1
    return _stable(H, Cc, nc, n)


@njit(cache=True)
def _keep_previous(m: int, c_prev: np.ndarray, c_out: np.ndarray, T_out: np.ndarray,
                   s_out: np.ndarray) -> None:
    """Particle m, which never started (non-finite input, singular rest state), keeps
    c_prev (its non-finite entries as 0), with no tension and no stretch."""
    for j in range(c_prev.shape[1]):
        v = c_prev[m, j]
        c_out[m, j] = v if math.isfinite(v) else 0.0
    for f in range(T_out.shape[1]):
        T_out[m, f] = 0.0
        s_out[m, f] = 0.0


@njit(cache=True, nogil=True)
def _compliant_rows(lo: int, hi: int, c_prev: np.ndarray, du: np.ndarray, w: np.ndarray,
                    s_given: np.ndarray, mode: int, one_sided: bool, base: np.ndarray,
                    up: np.ndarray, inward: np.ndarray, st: np.ndarray, L: float,
                    r_m: float, r_p: float, r_d: float, kp: float, kd: float,
                    limits: np.ndarray, max_iter: int, tol_h: float, tol_x: float,
                    max_newton_step: float, max_joint_step: float, limit_slack: float,
                    c_out: np.ndarray, T_out: np.ndarray, failed: np.ndarray,
                    curv: np.ndarray, s_out: np.ndarray) -> None:
    """The elastic-tendon Gamma for the particles lo..hi-1 (compliance._solve_numpy's
    maths); writes the outputs below into c_out, T_out, failed, curv, s_out (allocated
    by :func:`compliant`: failed all 1, curv all inf).

    Args:
        c_prev (M, 2F) rad, du (M, F) rad, w (M, F) tendon compliance 1/k, m/N (0: inf).
        s_given (M, F): the stretch at c_prev, m, used when mode = 1 (start tension
            k max(s, 0), or the rest tension for k = inf); mode 0: the equilibrium
            stretch T w of eq. C4 (T solved here, and the start tension).
    Returns:
        c_new (M, 2F), T (M, F) N, failed (M,) int8 reason (0 ok, 1 not converged or
        singular or non-finite input, 2 eq. 6 not met, 3 joint limits or jump, 4 not a
        minimum, 5 any failure where c_prev itself is not a minimum), curvature (M,)
        rad, s_prev (M, F) m.
    """
    n = c_prev.shape[1]
    F = n // 2
    P = F * (F - 1) // 2
    pf = np.empty(P, dtype=np.int64)
    pg = np.empty(P, dtype=np.int64)
    q = 0
    for f in range(F):
        for g in range(f + 1, F):
            pf[q] = f
            pg[q] = g
            q += 1
    N = n + F + P
    alpha = kp / (r_p * r_p)
    for m in range(lo, hi):
        cen = np.empty((F, 3))
        d = np.empty((F, 2, 3))
        dd = np.empty((F, 3, 3))
        h = np.empty(P)
        J = np.empty((P, n))
        Hh = np.empty((P, n, n))
        D = np.empty(P)
        c = c_prev[m].copy()
        finite = True
        for j in range(n):
            if not math.isfinite(c[j]):
                finite = False
        for f in range(F):
            if not math.isfinite(du[m, f]) or not math.isfinite(s_given[m, f]):
                finite = False
        if not finite:
            _keep_previous(m, c_prev, c_out, T_out, s_out)
            continue
        _geometry(c, F, base, up, inward, st, L, cen, d, dd)
        for p in range(P):
            D[p] = max(_pair_distance(cen, pf[p], pg[p]), 1e-9)
        # rest state at c_prev (eq. C4): least squares of [A^T, -J^T] [T; lam] = K c
        _rigidity(cen, d, dd, D, pf, pg, P, h, J, Hh, 1)
        nb = F + P
        B = np.zeros((n, nb))
        for f in range(F):
            B[2 * f, f] = r_p
            B[2 * f + 1, f] = r_d
        for p in range(P):
            for j in range(n):
                B[j, F + p] = -J[p, j]
        rhs = np.empty(n)
        for f in range(F):
            rhs[2 * f] = kp * c[2 * f]
            rhs[2 * f + 1] = kd * c[2 * f + 1]
        BtB = np.empty((nb, nb))
        z = np.empty(nb)
        tr = 0.0
        for i in range(nb):
            acc = 0.0
            for r in range(n):
                acc += B[r, i] * rhs[r]
            z[i] = acc
            for j in range(nb):
                acc = 0.0
                for r in range(n):
                    acc += B[r, i] * B[r, j]
                BtB[i, j] = acc
            tr += BtB[i, i]
        for i in range(nb):
            BtB[i, i] += 1e-14 * tr / nb
        if not _lu_solve(BtB, z, nb):
            _keep_previous(m, c_prev, c_out, T_out, s_out)
            continue
        T = np.empty(F)
        lam = np.empty(P)
        s0 = np.empty(F)
        for f in range(F):
            if mode == 0:
                s0[f] = z[f] * w[m, f]
                T[f] = z[f]
            else:
                s0[f] = s_given[m, f]
                if w[m, f] > 0:
                    T[f] = max(s_given[m, f], 0.0) / w[m, f]
                else:
                    T[f] = z[f]
        T_init = T.copy()
        for p in range(P):
            lam[p] = z[F + p]
        sigma = np.empty(F)
        for f in range(F):
            sigma[f] = s0[f] + r_m * du[m, f] + r_p * c[2 * f] + r_d * c[2 * f + 1]
            s_out[m, f] = s0[f]
        taut = np.ones(F, dtype=np.bool_)
        converged = False
        singular = False
        first = True
        tang = np.empty(n)
        Km = np.empty((N, N))
        b = np.empty(N)
        for _ in range(max_iter):
            _geometry(c, F, base, up, inward, st, L, cen, d, dd)
            _rigidity(cen, d, dd, D, pf, pg, P, h, J, Hh, 2)
            Km[:, :] = 0.0
            resid = 0.0
            for p in range(P):
                resid = max(resid, abs(h[p]))
            for f in range(F):
                s = sigma[f] - r_p * c[2 * f] - r_d * c[2 * f + 1]
                gf = w[m, f] * T[f] - s
                taut[f] = (not one_sided) or (T[f] > alpha * gf)
                row = n + f
                if taut[f]:
                    b[row] = -alpha * gf
                    Km[row, 2 * f] = alpha * r_p
                    Km[row, 2 * f + 1] = alpha * r_d
                    Km[row, row] = alpha * w[m, f]
                    resid = max(resid, abs(gf))
                else:
                    b[row] = -T[f]
                    Km[row, row] = 1.0
            # stationarity rows (C3a)
            for i in range(n):
                f = i // 2
                kk = kp if i % 2 == 0 else kd
                r1 = kk * c[i] - T[f] * (r_p if i % 2 == 0 else r_d)
                for p in range(P):
                    r1 += J[p, i] * lam[p]
                b[i] = -r1
                for j in range(n):
                    acc = 0.0
                    for p in range(P):
                        acc += lam[p] * Hh[p, i, j]
                    Km[i, j] = acc
                Km[i, i] += kk
                Km[i, n + f] = -(r_p if i % 2 == 0 else r_d)
                for p in range(P):
                    Km[i, n + F + p] = J[p, i]
            for p in range(P):
                b[n + F + p] = -h[p]
                for j in range(n):
                    Km[n + F + p, j] = J[p, j]
            if not _lu_solve(Km, b, N):
                singular = True
                break
            big = 0.0
            huge = False
            for i in range(N):
                if not (abs(b[i]) <= 1e12):
                    huge = True
            if huge:
                singular = True
                break
            for i in range(n):
                big = max(big, abs(b[i]))
            if first:
                for i in range(n):
                    tang[i] = c[i] + b[i]
                first = False
            sc = 1.0 if big <= max_newton_step else max_newton_step / big
            for i in range(n):
                c[i] += sc * b[i]
            for f in range(F):
                T[f] += sc * b[n + f]
            for p in range(P):
                lam[p] += sc * b[n + F + p]
            if resid < tol_h and big < tol_x:
                converged = True
                break
        good = converged and not singular
        reason = 0 if good else 1
        if good:
            _geometry(c, F, base, up, inward, st, L, cen, d, dd)
            for p in range(P):
                if abs(_pair_distance(cen, pf[p], pg[p]) - D[p]) > 1e-9:
                    good = False
                    reason = 2
        for j in range(n):
            lo = limits[j % 2, 0] - limit_slack
            hi = limits[j % 2, 1] + limit_slack
            if not (lo <= c[j] <= hi) or abs(c[j] - c_prev[m, j]) > max_joint_step:
                good = False
                reason = 3 if reason == 0 else reason
        if good:
            good = _stable_at(c, T, lam, w[m], one_sided, F, P, n, base, up, inward, st, L,
                              r_p, r_d, kp, kd, D, pf, pg, cen, d, dd, h, J, Hh)
            reason = 0 if good else 4
        if not good and not _stable_at(c_prev[m], T_init, z[F:], w[m], one_sided, F, P, n,
                                       base, up, inward, st, L, r_p, r_d, kp, kd, D, pf,
                                       pg, cen, d, dd, h, J, Hh):
            reason = 5
        failed[m] = reason
        cmax = 0.0                  # distance from the first Newton step's prediction
        if not first:
            for i in range(n):
                cmax = max(cmax, abs(c[i] - tang[i]))
        curv[m] = cmax
        if good:
            for j in range(n):
                c_out[m, j] = c[j]
            for f in range(F):
                T_out[m, f] = max(T[f], 0.0) if one_sided else T[f]
            failed[m] = 0
        else:
            for j in range(n):
                c_out[m, j] = c_prev[m, j]
            for f in range(F):
                T_out[m, f] = T_init[f]


def compliant(c_prev: np.ndarray, du: np.ndarray, *params: object) -> tuple:
    """The elastic-tendon Gamma for every particle: :func:`_compliant_rows` over every
    row, split over the cores from :data:`handcli._jit.PARALLEL_MIN` rows on.

    Args:
        c_prev: (M, 2F) rad; du: (M, F) rad; params: the rest of
            :func:`_compliant_rows`' inputs, from ``w`` to ``limit_slack``.
    Returns:
        c_new (M, 2F), T (M, F) N, failed (M,) int8 reason, curvature (M,) rad,
        s_prev (M, F) m (see :func:`_compliant_rows`).
    """
    _jit.start()
    M, n = c_prev.shape
    F = n // 2
    c_out = np.empty((M, n))
    T_out = np.empty((M, F))
    s_out = np.empty((M, F))
    failed = np.ones(M, dtype=np.int8)     # REASON codes
    curv = np.full(M, np.inf)
    run_rows(_compliant_rows, M, writable(c_prev), writable(du),
             *[writable(p) for p in params], c_out, T_out, failed, curv, s_out)
    return c_out, T_out, failed, curv, s_out
