"""Rigid transforms as 4x4 homogeneous matrices, batched.

Convention: a pose named ``A_in_B`` (shape (..., 4, 4)) maps coordinates in frame A
to frame B: ``x_B = A_in_B @ x_A``. Quaternions are scalar-last ``(x, y, z, w)``,
as ROS and scipy use. Units: metres and radians.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def make_pose(R: ArrayLike, p: ArrayLike) -> Array:
    """Pose from rotation ``R`` (..., 3, 3) and translation ``p`` (..., 3) -> (..., 4, 4)."""
    R = np.asarray(R, dtype=float)
    p = np.asarray(p, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def inv(T: ArrayLike) -> Array:
    """Inverse of rigid transforms (..., 4, 4), using R^T rather than a general inverse."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    return make_pose(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def matrix_from_quat(q_xyzw: ArrayLike) -> Array:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) xyzw (normalised here)."""
    q = np.asarray(q_xyzw, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty((*q.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def quat_from_matrix(R: ArrayLike) -> Array:
    """Quaternions (..., 4) xyzw with w >= 0 of rotation matrices (..., 3, 3).

    Shepperd's method: the largest of w, x, y, z is computed from the diagonal and the
    others from it, which stays accurate for every rotation.
    """
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty((*R.shape[:-2], 4))
    r = np.sqrt(np.maximum(1.0 + 2.0 * np.take_along_axis(cand, k[..., None], -1)[..., 0] - tr,
                           1e-300))
    s = 0.5 / r
    # k == 0: w largest
    w0 = np.stack([(R[..., 2, 1] - R[..., 1, 2]) * s, (R[..., 0, 2] - R[..., 2, 0]) * s,
                   (R[..., 1, 0] - R[..., 0, 1]) * s, 0.5 * r], -1)
    x0 = np.stack([0.5 * r, (R[..., 0, 1] + R[..., 1, 0]) * s,
                   (R[..., 0, 2] + R[..., 2, 0]) * s, (R[..., 2, 1] - R[..., 1, 2]) * s], -1)
    y0 = np.stack([(R[..., 0, 1] + R[..., 1, 0]) * s, 0.5 * r,
                   (R[..., 1, 2] + R[..., 2, 1]) * s, (R[..., 0, 2] - R[..., 2, 0]) * s], -1)
    z0 = np.stack([(R[..., 0, 2] + R[..., 2, 0]) * s, (R[..., 1, 2] + R[..., 2, 1]) * s,
                   0.5 * r, (R[..., 1, 0] - R[..., 0, 1]) * s], -1)
    q = np.where((k == 0)[..., None], w0, np.where((k == 1)[..., None], x0,
                                                   np.where((k == 2)[..., None], y0, z0)))
    q = q * np.where(q[..., 3:4] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def pose_from_pq(p: ArrayLike, q_xyzw: ArrayLike) -> Array:
    """Pose from position (..., 3) in m and quaternion (..., 4) xyzw (normalised here)."""
    return make_pose(matrix_from_quat(q_xyzw), p)


def pq_from_pose(T: ArrayLike) -> tuple[Array, Array]:
    """(position (..., 3), quaternion xyzw (..., 4), w >= 0) of poses (..., 4, 4)."""
    T = np.asarray(T, dtype=float)
    return T[..., :3, 3].copy(), quat_from_matrix(T[..., :3, :3])


def rotvec_from_matrix(R: ArrayLike) -> Array:
    """Rotation vectors (..., 3) in rad (axis times angle, angle in [0, pi]) of (..., 3, 3).

    Batched log map of SO(3); accurate near the identity (first-order Taylor branch)
    and near pi (within 0.1 rad of it: the axis from the symmetric part, the angle
    from atan2). A single matrix takes a scalar path (the same formulas, ~15x faster
    than the batched one on one matrix: the write loop calls it every move).
    """
    R = np.asarray(R, dtype=float)
    if R.shape == (3, 3):
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
        angle = math.acos(min(1.0, max(-1.0, (r00 + r11 + r22 - 1.0) * 0.5)))
        if angle <= math.pi - 0.1:
            scale = (0.5 + angle * angle / 12.0 if angle < 1e-6
                     else angle / (2.0 * math.sin(angle)))
            return np.array([(r21 - r12) * scale, (r02 - r20) * scale, (r10 - r01) * scale])
        return rotvec_from_matrix(R[None])[0]      # near pi: the batched branch
    tr = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0)
    angle = np.arccos(tr)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2],
                  R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    sin = np.sin(angle)
    small = angle < 1e-6
    scale = np.where(small, 0.5 + angle**2 / 12.0, angle / (2.0 * np.where(small, 1.0, sin)))
    out = w * scale[..., None]
    near_pi = angle > np.pi - 0.1   # arccos loses digits near -1: from ~174 deg on
    if np.any(near_pi):
        Rp = R[near_pi]
        # the symmetric part is cos(a) I + (1 - cos(a)) n n^T: n n^T exactly, for any a
        c = tr[near_pi][:, None, None]
        B = ((Rp + np.swapaxes(Rp, -1, -2)) * 0.5 - c * np.eye(3)) / (1.0 - c)
        idx = np.argmax(np.stack([B[:, 0, 0], B[:, 1, 1], B[:, 2, 2]], -1), axis=-1)
        axis = B[np.arange(len(B)), :, idx]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        sign = np.sign(np.einsum("ni,ni->n", axis, w[near_pi]))
        sign = np.where(sign == 0, 1.0, sign)
        # arccos is ill-conditioned at -1; the skew part's norm (2 sin a) is not
        a_np = np.arctan2(0.5 * np.linalg.norm(w[near_pi], axis=-1), tr[near_pi])
        out[near_pi] = axis * (sign * a_np)[:, None]
    return out


def matrix_from_rotvec(v: ArrayLike) -> Array:
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3) (Rodrigues). A single
    vector takes a scalar path (the same formulas)."""
    v = np.asarray(v, dtype=float)
    if v.shape == (3,):
        x, y, z = v.tolist()
        t2 = x * x + y * y + z * z
        angle = math.sqrt(t2)
        if angle < 1e-8:
            a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
        else:
            a, b = math.sin(angle) / angle, (1.0 - math.cos(angle)) / t2
        # I + a K + b K^2, with K^2 = v v^T - |v|^2 I
        return np.array([[1.0 + b * (x * x - t2), b * x * y - a * z, b * x * z + a * y],
                         [b * x * y + a * z, 1.0 + b * (y * y - t2), b * y * z - a * x],
                         [b * x * z - a * y, b * y * z + a * x, 1.0 + b * (z * z - t2)]])
    angle = np.linalg.norm(v, axis=-1)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(angle) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(angle)) / safe**2)
    K = np.zeros((*v.shape[:-1], 3, 3))
    K[..., 0, 1], K[..., 0, 2] = -v[..., 2], v[..., 1]
    K[..., 1, 0], K[..., 1, 2] = v[..., 2], -v[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -v[..., 1], v[..., 0]
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def geodesic_angle(R_a: ArrayLike, R_b: ArrayLike) -> Array:
    """Geodesic angle (...,) in rad between rotations (..., 3, 3): |log(R_a^T R_b)|."""
    R_a = np.asarray(R_a, dtype=float)
    R_b = np.asarray(R_b, dtype=float)
    # trace(R_a^T R_b) = sum of elementwise products
    tr = np.einsum("...ij,...ij->...", R_a, R_b)
    c = np.clip((tr - 1.0) * 0.5, -1.0, 1.0)
    # arccos loses precision near 0; use atan2 of the skew part's norm for accuracy
    Rrel = np.swapaxes(R_a, -1, -2) @ R_b
    s = 0.5 * np.linalg.norm(np.stack([Rrel[..., 2, 1] - Rrel[..., 1, 2],
                                       Rrel[..., 0, 2] - Rrel[..., 2, 0],
                                       Rrel[..., 1, 0] - Rrel[..., 0, 1]], -1), axis=-1)
    return np.arctan2(s, c)


def pose_error(T_a: ArrayLike, T_b: ArrayLike) -> tuple[Array, Array]:
    """(position distance (...,) in m, geodesic angle (...,) in rad) between poses."""
    T_a = np.asarray(T_a, dtype=float)
    T_b = np.asarray(T_b, dtype=float)
    dp = np.linalg.norm(T_a[..., :3, 3] - T_b[..., :3, 3], axis=-1)
    return dp, geodesic_angle(T_a[..., :3, :3], T_b[..., :3, :3])


def average_poses(T: ArrayLike, weights: ArrayLike | None = None, iterations: int = 5) -> Array:
    """Weighted mean on SE(3) of poses (K, 4, 4): arithmetic mean of positions and the
    Karcher (intrinsic) mean of rotations by fixed-point iteration in the tangent space.

    Not a component-wise mean of quaternions. Returns (4, 4).
    """
    T = np.asarray(T, dtype=float)
    K = T.shape[0]
    w = np.full(K, 1.0 / K) if weights is None else np.asarray(weights, float) / np.sum(weights)
    p = np.einsum("k,ki->i", w, T[:, :3, 3])
    R = T[0, :3, :3]
    for _ in range(iterations):
        v = rotvec_from_matrix(np.swapaxes(R, -1, -2)[None] @ T[:, :3, :3])
        step = np.einsum("k,ki->i", w, v)
        R = R @ matrix_from_rotvec(step)
        if np.linalg.norm(step) < 1e-12:
            break
    return make_pose(R, p)
