"""Compiled (numba) kernel behind :func:`handcli.model.grasp_frame.grasp_frames_of`.

Why: the estimator asks for the grasp frames (eq. 5) of every particle several
times per iteration. In numpy, ``contacts`` then ``grasp_frame`` make about forty
passes over (M, N, 3) temporaries (about 3.5 ms for 10,000 particles on this
machine); one compiled loop over particles keeps everything in registers.

The maths is exactly that of :func:`handcli.model.kinematics.contacts` (planar 2R
finger, Sec. 5.1) followed by :func:`handcli.model.grasp_frame.grasp_frame` (eq. 5),
restricted to the first three contacts, the only ones eq. 5 uses:

    q_up = L cos th_p + s cos phi - t sin phi,  q_in = L sin th_p + s sin phi + t cos phi
    p_n  = base_f + q_up up_f + q_in inward_f + lateral_n axis_f      (phi = th_p + th_d)
    rho_o = (p1 + p2 + p3) / 3, rho_x = unit(p2 - p1), rho_z = unit((p3 - p2) x rho_x),
    rho_y = rho_z x rho_x.

``error_model="numpy"``: a degenerate grasp (coincident or colinear contacts) gives
NaN, as the numpy code does, instead of raising ZeroDivisionError.

One compiled loop over a range of particles (:func:`_frames_rows`); small batches (the
tracker's 100 particles, one configuration in the controller) run it on the calling
thread, large ones split over the cores (:func:`handcli._jit.run_rows`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from handcli import _jit
from handcli._jit import run_rows
from handcli.model._kernels import _cs_from_angles

# Split over the cores from this many particles on (as the Gamma kernels). Measured on
# the 2-core machine (benchmarks/bench_filter.py, components): at 10,000 particles one
# thread takes 1.22 ms (frames) / 0.47 ms (likelihood) and two 0.55 / 0.22 ms.
PARALLEL_MIN = _jit.PARALLEL_MIN


@njit(cache=True, error_model="numpy")
def _cs_given(cs: np.ndarray, m: int, f: int) -> tuple[float, float, float, float]:
    """The same four values, given (cs (M, 4F), e.g. from the Gamma kernel)."""
    return cs[m, 4 * f], cs[m, 4 * f + 1], cs[m, 4 * f + 2], cs[m, 4 * f + 3]


@njit(cache=True, error_model="numpy")
def _contact(trig: tuple, f: int, n: int, lateral: np.ndarray, base: np.ndarray,
             up: np.ndarray, inward: np.ndarray, axis: np.ndarray, st: np.ndarray,
             L: float) -> tuple[float, float, float]:
    """Contact n (on finger f) in the hand frame (3 floats, m), from its finger's
    (cos th_p, sin th_p, cos phi, sin phi)."""
    cp, sp, cf, sf = trig
    s = st[f, 0]
    t = st[f, 1]
    qu = L * cp + (s * cf - t * sf)
    qn = L * sp + (s * sf + t * cf)
    lat = lateral[n]
    return (base[f, 0] + qu * up[f, 0] + qn * inward[f, 0] + lat * axis[f, 0],
            base[f, 1] + qu * up[f, 1] + qn * inward[f, 1] + lat * axis[f, 1],
            base[f, 2] + qu * up[f, 2] + qn * inward[f, 2] + lat * axis[f, 2])


@njit(cache=True, error_model="numpy")
def _frame_one(c: np.ndarray, m: int, out: np.ndarray, finger: np.ndarray,
               lateral: np.ndarray, base: np.ndarray, up: np.ndarray, inward: np.ndarray,
               axis: np.ndarray, st: np.ndarray, L: float, given: bool) -> None:
    """Eq. 5 for particle m, written into out[m] (4, 4). c: (M, 2F) angles, or with
    ``given`` (M, 4F) cos and sin per finger (see :func:`grasp_frames_cs`)."""
    f1, f2, f3 = finger[0], finger[1], finger[2]
    if given:
        t1, t2, t3 = _cs_given(c, m, f1), _cs_given(c, m, f2), _cs_given(c, m, f3)
    else:
        t1, t2, t3 = (_cs_from_angles(c, m, f1), _cs_from_angles(c, m, f2),
                      _cs_from_angles(c, m, f3))
    p1 = _contact(t1, f1, 0, lateral, base, up, inward, axis, st, L)
    p2 = _contact(t2, f2, 1, lateral, base, up, inward, axis, st, L)
    p3 = _contact(t3, f3, 2, lateral, base, up, inward, axis, st, L)
    # rho_x = unit(p2 - p1)
    x0 = p2[0] - p1[0]
    x1 = p2[1] - p1[1]
    x2 = p2[2] - p1[2]
    nx = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0 /= nx
    x1 /= nx
    x2 /= nx
    # rho_z = unit((p3 - p2) x rho_x)
    a0 = p3[0] - p2[0]
    a1 = p3[1] - p2[1]
    a2 = p3[2] - p2[2]
    z0 = a1 * x2 - a2 * x1
    z1 = a2 * x0 - a0 * x2
    z2 = a0 * x1 - a1 * x0
    nz = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    z0 /= nz
    z1 /= nz
    z2 /= nz
    # rho_y = rho_z x rho_x
    y0 = z1 * x2 - z2 * x1
    y1 = z2 * x0 - z0 * x2
    y2 = z0 * x1 - z1 * x0
    out[m, 0, 0] = x0
    out[m, 1, 0] = x1
    out[m, 2, 0] = x2
    out[m, 0, 1] = y0
    out[m, 1, 1] = y1
    out[m, 2, 1] = y2
    out[m, 0, 2] = z0
    out[m, 1, 2] = z1
    out[m, 2, 2] = z2
    out[m, 0, 3] = (p1[0] + p2[0] + p3[0]) / 3.0
    out[m, 1, 3] = (p1[1] + p2[1] + p3[1]) / 3.0
    out[m, 2, 3] = (p1[2] + p2[2] + p3[2]) / 3.0
    out[m, 3, 0] = 0.0
    out[m, 3, 1] = 0.0
    out[m, 3, 2] = 0.0
    out[m, 3, 3] = 1.0


@njit(cache=True, nogil=True, error_model="numpy")
def _frames_rows(lo: int, hi: int, c: np.ndarray, finger: np.ndarray, lateral: np.ndarray,
                 base: np.ndarray, up: np.ndarray, inward: np.ndarray, axis: np.ndarray,
                 st: np.ndarray, L: float, given: bool, out: np.ndarray) -> None:
    """Grasp frames out[lo:hi] (of (M, 4, 4)) of configurations c[lo:hi] (of (M, 2F)),
    one particle per iteration.

    Args:
        c: (M, 2F) joint angles [th_p1, th_d1, ...], rad (C-contiguous float64); with
            ``given``, (M, 4F) [cos th_p, sin th_p, cos phi, sin phi] per finger.
        finger: (N,) int64 finger of each contact (N >= 3; only the first 3 are used).
        lateral: (N,) offset of each contact along its finger's flexion axis, m.
        base, up, inward, axis: (F, 3) finger geometry, m and unit vectors.
        st: (F, 2) contact in the distal link frame [along, inward], m.
        L: proximal link length, m.
        out: (M, 4, 4) grasp_in_hand poses, written.
    """
    for m in range(lo, hi):
        _frame_one(c, m, out, finger, lateral, base, up, inward, axis, st, L, given)


def grasp_frames_parallel(c: np.ndarray, *params: object) -> np.ndarray:
    """(M, 4, 4) grasp frames by :func:`_frames_rows` (arguments from ``c`` to
    ``given``), split over the cores from :data:`handcli._jit.PARALLEL_MIN` rows on."""
    _jit.start()
    out = np.empty((c.shape[0], 4, 4))
    run_rows(_frames_rows, c.shape[0], c, *params, out)
    return out


def grasp_frames_serial(c: np.ndarray, *params: object) -> np.ndarray:
    """The same on the calling thread."""
    _jit.start()
    out = np.empty((c.shape[0], 4, 4))
    _frames_rows(0, c.shape[0], c, *params, out)
    return out


def grasp_frames(hand, c: np.ndarray) -> np.ndarray:
    """Split over the cores from :data:`PARALLEL_MIN` particles on.

    Args:
        hand: a :class:`~handcli.model.hand.HandModel` with at least 3 contacts.
        c: (M, 2F) float64 joint angles, rad.
    Returns:
        (M, 4, 4) grasp_in_hand poses.
    """
    return _dispatch(hand, c, False)


def grasp_frames_cs(hand, cs: np.ndarray) -> np.ndarray:
    """As :func:`grasp_frames`, from (M, 4F) [cos th_p, sin th_p, cos phi, sin phi]
    per finger (what the Gamma kernel returns): no trigonometry evaluated."""
    return _dispatch(hand, cs, True)


def _dispatch(hand, c: np.ndarray, given: bool) -> np.ndarray:
    return grasp_frames_parallel(np.ascontiguousarray(c, dtype=np.float64),
              np.ascontiguousarray(hand.contact_finger, dtype=np.int64),
              np.ascontiguousarray(hand.contact_lateral, dtype=np.float64),
              np.ascontiguousarray(hand.base, dtype=np.float64),
              np.ascontiguousarray(hand.up, dtype=np.float64),
              np.ascontiguousarray(hand.inward, dtype=np.float64),
              np.ascontiguousarray(hand.axis, dtype=np.float64),
              np.ascontiguousarray(hand.contact_st, dtype=np.float64),
              float(hand.link_proximal), given)
