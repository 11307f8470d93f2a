"""The observation model: eq. 9 prediction and the eq. 11 likelihood.

Differs from the paper: eq. 11 uses one sigma for a pose difference; here position
(m) and orientation (rad, geodesic angle) have their own sigmas, the likelihood is
evaluated in log space, and a step may carry K frames (the hand at rest after a
move), averaged on SE(3) with the effective sigmas sigma / sqrt(K).

Layering: part of the hand-object model (:mod:`handcli.estimation.hand_model` weighs
with it); it knows no resampling, which is the SMC core's (:mod:`handcli.smc`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from handcli.estimation import _lik_kernels
from handcli.model.pom import propagate_pom
from handcli.model.se3 import average_poses, pose_error

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Observation:
    """One step's perception of the POM, in the hand frame.

    pose: (4, 4) POM pose (the SE(3) mean of the frames used).
    frames: number of frames averaged (K >= 1).
    outliers: frames rejected as wrong detections before averaging.
    """

    pose: Array
    frames: int = 1
    outliers: int = 0


def average_frames(poses: Array, sigma_p: float, sigma_r: float, gate: float = 5.0
                   ) -> Observation | None:
    """Robust SE(3) mean of K frames (K, 4, 4): frames farther than ``gate`` sigmas from
    the median frame (a wrong detection, a tag pose that jumps) are dropped first.

    Returns None for K = 0.
    """
    poses = np.asarray(poses, dtype=float)
    if len(poses) == 0:
        return None
    if len(poses) > 2:
        # reference: the medoid frame, the one nearest all others in position AND
        # orientation (normalised by the sigmas), so a rotation flip cannot be it
        dp_all, dr_all = pose_error(poses[:, None], poses[None, :])
        cost = np.sum(dp_all / sigma_p + dr_all / sigma_r, axis=1)
        ref = poses[int(np.argmin(cost))]
        dp, dr = pose_error(poses, ref[None])
        keep = (dp < gate * sigma_p * np.sqrt(2)) & (dr < gate * sigma_r * np.sqrt(2) + 1e-12)
        if keep.sum() >= max(2, len(poses) // 2):
            rejected = int((~keep).sum())
            poses = poses[keep]
        else:
            rejected = 0
    else:
        rejected = 0
    pose = poses[0] if len(poses) == 1 else average_poses(poses)
    return Observation(pose=pose, frames=len(poses), outliers=rejected)


def effective_sigmas(sigma_p: float, sigma_r: float, frames: int, anchor_frames: int
                     ) -> tuple[float, float]:
    """Noise of the eq. 9 residual: the observation's and the anchor's (the perceived
    previous pose the prediction starts from, Algorithm 2 step 6) both count.

    sigma_eff^2 = sigma^2 (1 / K_t + 1 / K_anchor) for frame counts K.
    """
    f = np.sqrt(1.0 / max(frames, 1) + 1.0 / max(anchor_frames, 1))
    return sigma_p * f, sigma_r * f


def log_likelihood(pred: Array, obs_pose: Array, sigma_p: float, sigma_r: float) -> Array:
    """Eq. 11 in log space with separate sigmas, up to a constant.

    Args:
        pred: (M, 4, 4) predicted POM poses (eq. 9), hand frame.
        obs_pose: (4, 4) the perceived pose.
        sigma_p, sigma_r: effective noise of the residual, m and rad
            (see :func:`effective_sigmas`).
    Returns:
        (M,) log-likelihoods -0.5 (|dp|^2 / sigma_p^2 + angle^2 / sigma_r^2).
    """
    dp, dr = pose_error(pred, np.asarray(obs_pose)[None])
    return -0.5 * (dp**2 / sigma_p**2 + dr**2 / sigma_r**2)


POSE_DIMS = 6
"""Axes of one pose residual: 3 of position, 3 of rotation."""


def heavy_tailed(ll: Array, dof: float, dims: int = POSE_DIMS) -> Array:
    """Eq. 11's Gaussian log-likelihoods ll = -q / 2 (q the squared whitened residual
    over ``dims`` axes) as the multivariate Student-t's with ``dof`` degrees of freedom,
    up to a constant:

        log p = -(dof + dims) / 2 * log(1 + q / dof)

    The same as the Gaussian near the mode (q << dof) and as dof -> inf; beyond it the
    log-likelihood falls only logarithmically in q, so a step that every particle
    misses (the object slipped in the grasp) reorders the particles less.
    ``dof`` inf returns ll itself. -inf stays -inf. (M,) -> (M,)."""
    ll = np.asarray(ll, dtype=float)
    if math.isinf(dof):
        return ll
    return -0.5 * (dof + dims) * np.log1p(-2.0 * ll / dof)


def squared_residual(ll: Array, dof: float, dims: int = POSE_DIMS) -> Array:
    """The squared whitened residual q behind log-likelihoods of :func:`heavy_tailed`:
    its inverse, q = dof (exp(-2 ll / (dof + dims)) - 1); -2 ll for dof inf."""
    ll = np.asarray(ll, dtype=float)
    if math.isinf(dof):
        return -2.0 * ll
    return dof * np.expm1(-2.0 * ll / (dof + dims))


def predict_log_likelihood(anchor_G: Array, G_new: Array, anchor_pose: Array, obs_pose: Array,
                           sigma_p: float, sigma_r: float) -> Array:
    """Eq. 9 then eq. 11: log-likelihood (M,) of the observation for every particle.

    Runs the compiled kernel of :mod:`handcli.estimation._lik_kernels` (the same maths
    in one pass over the particles, no (M, 4, 4) temporaries); falls back to
    :func:`predict_log_likelihood_numpy` for other shapes.

    Args:
        anchor_G: (M, 4, 4) each particle's grasp frame when the anchor pose was seen.
        G_new: (M, 4, 4) each particle's grasp frame now.
        anchor_pose, obs_pose: (4, 4) the perceived POM then and now, hand frame.
        sigma_p, sigma_r: effective residual noise, m and rad (:func:`effective_sigmas`).
    Returns:
        (M,) log-likelihoods -0.5 (|dp|^2 / sigma_p^2 + angle^2 / sigma_r^2).
    """
    anchor_G = np.asarray(anchor_G, dtype=float)
    G_new = np.asarray(G_new, dtype=float)
    anchor_pose = np.asarray(anchor_pose, dtype=float)
    obs_pose = np.asarray(obs_pose, dtype=float)
    if anchor_G.ndim != 3 or anchor_G.shape[1:] != (4, 4) or \
            G_new.shape != anchor_G.shape or anchor_pose.shape != (4, 4) or \
            obs_pose.shape != (4, 4):
        return predict_log_likelihood_numpy(anchor_G, G_new, anchor_pose, obs_pose, sigma_p,
                                            sigma_r)
    return _lik_kernels.predict_ll(anchor_G, G_new, anchor_pose, obs_pose, sigma_p, sigma_r)


def predict_log_likelihood_numpy(anchor_G: Array, G_new: Array, anchor_pose: Array,
                                 obs_pose: Array, sigma_p: float, sigma_r: float) -> Array:
    """Numpy reference of :func:`predict_log_likelihood`: eq. 9 by
    :func:`~handcli.model.pom.propagate_pom`, then :func:`log_likelihood`."""
    return log_likelihood(propagate_pom(anchor_G, G_new, anchor_pose), obs_pose, sigma_p,
                          sigma_r)
