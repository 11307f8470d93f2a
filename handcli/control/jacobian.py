"""The numerical POM Jacobian of eq. 13-14: d Lambda / d u, by central differences.

For a configuration estimate c and the current POM pose phi (both in the hand
frame), column i of J is the derivative of the POM pose after Gamma(c, du) with
respect to finger motor i (Sec. 4, "numerically calculated with small
perturbations of u on function Lambda"):

    J[:, i] = (Lambda(c, phi, +eps e_i) - Lambda(c, phi, -eps e_i)) / (2 eps)

All 2F perturbed moves go through one batched Gamma call.

Rows (eq. 14), units per rad of motor shaft:
    translation rows: d(x, y, z) of the POM, m/rad, hand frame;
    orientation rows ("se3" only): the rotation vector log(R_new R_old^T) of the POM's
    rotation, expressed in the hand frame (a spatial angular velocity), rad/rad.

Differs from the paper: eq. 14 names roll, pitch and yaw rates; a rotation vector
is used instead because it is the same to first order and has no gimbal-lock
convention to choose. Where one side of a central difference makes Gamma fail
(a joint limit or a singular grasp), the column falls back to the one-sided
difference against Lambda(c, phi, 0) = phi; where both sides fail the column is
reported as not computable.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from handcli.errors import UnreachableError
from handcli.model.hand import HandModel
from handcli.model.motion import DEFAULT_OPTIONS, GammaOptions, gamma
from handcli.model.pom import lambda_pom
from handcli.model.se3 import rotvec_from_matrix

Array = NDArray[np.float64]

ROWS = ("translation", "se3")


def n_rows(rows: str) -> int:
    """3 for ``"translation"``, 6 for ``"se3"``."""
    if rows not in ROWS:
        raise ValueError(f"rows: expected one of {ROWS}, found {rows!r}")
    return 3 if rows == "translation" else 6


def pom_jacobian_batch(hand: HandModel, c: Array, pom_in_hand: Array, eps: float = 1e-4,
                       rows: str = "translation",
                       options: GammaOptions = DEFAULT_OPTIONS) -> tuple[Array, NDArray[np.bool_]]:
    """Batched eq. 13 for M configurations.

    Args:
        hand: the hand model.
        c: (M, 2F) joint angles [th_p1, th_d1, ...], rad.
        pom_in_hand: (4, 4) or (M, 4, 4) current POM pose(s) in the hand frame.
        eps: motor perturbation, rad of motor shaft.
        rows: ``"translation"`` (3 rows) or ``"se3"`` (6 rows: translation, then rotation).
    Returns:
        J: (M, 3 or 6, F) Jacobians (m/rad and rad/rad); a column that could not be
            computed is zero.
        ok: (M, F) True where column i was computed (central or one-sided).
    """
    nr = n_rows(rows)
    c = np.asarray(c, dtype=float)
    M, F = c.shape[0], hand.n_fingers
    pom = np.asarray(pom_in_hand, dtype=float)
    pom = np.broadcast_to(pom, (M, 4, 4)) if pom.ndim == 2 else pom
    E = np.eye(F) * eps
    du = np.tile(np.concatenate([E, -E]), (M, 1))                      # (M*2F, F)
    c_rep = np.repeat(c, 2 * F, axis=0)                                 # (M*2F, 2F)
    pom_rep = np.repeat(pom, 2 * F, axis=0)
    c_new, failed = gamma(hand, c_rep, du, options)
    P = lambda_pom(hand, c_rep, c_new, pom_rep).reshape(M, 2, F, 4, 4)  # eq. 9
    failed = failed.reshape(M, 2, F)
    # displacement of each perturbed pose from the unperturbed one (Lambda(c, 0) = phi)
    dp = P[..., :3, 3] - pom[:, None, None, :3, 3]                       # (M, 2, F, 3)
    parts = [dp]
    if nr == 6:
        R_old_T = np.swapaxes(pom[:, :3, :3], -1, -2)[:, None, None]
        parts.append(rotvec_from_matrix(P[..., :3, :3] @ R_old_T))     # (M, 2, F, 3)
    d = np.concatenate(parts, axis=-1)                                  # (M, 2, F, nr)
    plus_ok, minus_ok = ~failed[:, 0], ~failed[:, 1]                    # (M, F)
    central = (d[:, 0] - d[:, 1]) / (2.0 * eps)
    fwd = d[:, 0] / eps
    bwd = -d[:, 1] / eps
    col = np.where((plus_ok & minus_ok)[..., None], central,
                   np.where(plus_ok[..., None], fwd, np.where(minus_ok[..., None], bwd, 0.0)))
    ok = plus_ok | minus_ok
    return np.swapaxes(col, -1, -2), ok


def pom_jacobian(hand: HandModel, c: Array, pom_in_hand: Array, eps: float = 1e-4,
                 rows: str = "translation", options: GammaOptions = DEFAULT_OPTIONS) -> Array:
    """Eq. 13-14 for one configuration.

    Args:
        hand: the hand model.
        c: (2F,) joint-angle estimate, rad.
        pom_in_hand: (4, 4) current POM pose in the hand frame.
        eps: motor perturbation, rad (central differences, error O(eps^2)).
        rows: ``"translation"`` -> (3, F) in m/rad; ``"se3"`` -> (6, F), the last three
            rows a hand-frame rotation vector per rad.
    Returns:
        J: (3, F) or (6, F).
    Raises:
        UnreachableError: Gamma fails on both sides of some motor's perturbation (the
            grasp is at a singularity or a joint limit): no gradient exists there.
    """
    c = np.asarray(c, dtype=float)
    if c.shape != (hand.d_c,):
        raise ValueError(f"c: expected shape ({hand.d_c},), found {c.shape}")
    J, ok = pom_jacobian_batch(hand, c[None], pom_in_hand, eps, rows, options)
    if not ok.all():
        bad = [hand.finger_motor[i] for i in np.flatnonzero(~ok[0])]
        raise UnreachableError(
            f"Jacobian: expected Gamma to succeed for a {eps:g} rad move of every finger "
            f"motor, found it fails both ways for {', '.join(bad)} (singular grasp or joint "
            "limit)")
    return J[0]
