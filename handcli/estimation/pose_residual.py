"""The pose residual and pose offsets of the least-squares fits.

The refinement (:mod:`handcli.estimation.refine`), its lookahead and the fit from
motion (:mod:`handcli.estimation.motion_fit`) compare predicted object poses with
perceived ones by one whitened residual (eq. 9-11's position and rotation errors),

    r = [ (p_pred - p_obs) wp ;  log(R_obs^T R_pred) wr ],

and fit the object in the grasp frame (eq. 6) as an offset of a start psi0:
psi = psi0 exp(dpsi), dpsi = [position (m), rotation vector (rad)].
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from handcli.model.se3 import make_pose, matrix_from_rotvec, rotvec_from_matrix

Array = NDArray[np.float64]


def pose_of_offset(d: Array) -> Array:
    """(B, 4, 4) poses of offsets d (B, 6) = [translation (m), rotation vector (rad)]."""
    return make_pose(matrix_from_rotvec(d[:, 3:]), d[:, :3])


def psi_of(psi0: Array, dpsi: Array) -> Array:
    """The object in the grasp frame (B, 4, 4) for offsets dpsi (B, 6) applied on the
    right of psi0 (4, 4): psi = psi0 exp(dpsi)."""
    return psi0[None] @ pose_of_offset(dpsi)


def pose_residuals(pred: Array, obs: Array, wp: Array | float, wr: Array | float) -> Array:
    """Whitened pose residuals (..., 6): [(p_pred - p_obs) wp, log(R_obs^T R_pred) wr],
    of poses pred (..., 4, 4) against obs (broadcast to them), with the weights wp
    (1/m) and wr (1/rad) broadcast against (...)."""
    dp = (pred[..., :3, 3] - obs[..., :3, 3]) * np.asarray(wp)[..., None]
    dr = rotvec_from_matrix(np.swapaxes(obs[..., :3, :3], -1, -2) @ pred[..., :3, :3])
    return np.concatenate([dp, dr * np.asarray(wr)[..., None]], axis=-1)
