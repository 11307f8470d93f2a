"""The POM pose the controller acts on: perception fused with the model's prediction.

Near a waypoint the corrective moves are small (0.01-0.03 rad of motor), and the
perceived POM (9 frames of 0.5 mm noise averaged: ~0.17 mm per axis, ~0.3 mm in norm)
is as noisy as the remaining error, so Algorithm 3 chases noise for several moves.
The model knows how far a small move carries the object much better than that:
Lambda (eq. 8) from the tracked configuration before and after the move, with an
error that scales with the move. :class:`PomFilter` is a Kalman filter on the POM
pose with that motion model, separately for position and orientation (isotropic
variances, rotation errors as rotation vectors in the hand frame):

    predict:  phi^- = M phi,    P^- = P + (kappa |motion|)^2 + q
    update:   phi   = phi^- (+) k (z (-) phi^-),   k = P^- / (P^- + R_z),   P = (1 - k) P^-

where M = G_t inv(G_{t-1}) is the model's rigid motion of the move, |motion| its
translation (m) or angle (rad) at the POM, kappa the model's relative error (kappa
for the translation, kappa_r for the rotation), q a floor (unmodelled drift), z the
perceived pose with its variance R_z (sigma^2 / K for K averaged frames). A large
move (kappa |motion| >> sigma) hands the estimate back to perception; a run of small
ones averages the observations. An observation whose innovation has a squared
Mahalanobis distance above ``gate_chi2`` (3 dof, position or orientation) resets the
filter to it (the object slipped, or the model is wrong there): the filter never
holds on to a belief the camera contradicts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from handcli.model.se3 import make_pose, matrix_from_rotvec, pose_error, rotvec_from_matrix

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PomFilterSettings:
    """kappa: relative error of the model's predicted translation of the POM, and
    kappa_r of its rotation.  q_p (m^2), q_r (rad^2): variance added per move regardless
    of its size.  gate_chi2: reset when the innovation's squared Mahalanobis distance
    (3 dof) exceeds this (16: p ~ 0.001).

    Measured in the simulator's write loop (table2's letters, 5 trials each on two seed
    sets, 347 moves, the declared mismatch, the tracked estimate), as a robust per-axis
    std (1.4826 x the median absolute deviation) of the predicted POM move against the
    true one: 0.03-0.04 mm on moves under 0.5 mm, 0.03-0.05 mm at 0.5-1.5 mm,
    0.07 mm at 1.5-4 mm, 0.09-0.15 mm at 4-8 mm (a 6 mm waypoint step) and 0.14-0.21
    mm at 8-20 mm: a floor of 0.04 mm plus 2.5 % of the move covers both seed sets.
    4-11 % of the moves miss by more than 4 of those stds (heavy tails): the gate
    resets the filter on them. The rotation's kappa_r stays at the earlier 10 %.
    ``benchmarks/pom_filter_model.py`` repeats the measurement."""

    kappa: float = 0.025
    kappa_r: float = 0.1
    q_p: float = (4e-5) ** 2
    q_r: float = (4e-4) ** 2
    gate_chi2: float = 16.0


class PomFilter:
    """Fused POM pose in the hand frame.

    Attributes:
        pose: (4, 4) current estimate.  var_p: position variance per axis, m^2.
        var_r: orientation variance per axis, rad^2.  resets: how many times an
        observation was too far from the prediction and replaced it.
    """

    def __init__(self, pose: Array, var_p: float, var_r: float,
                 settings: PomFilterSettings | None = None) -> None:
        self.pose = np.asarray(pose, dtype=float).copy()
        self.var_p = float(var_p)
        self.var_r = float(var_r)
        self.settings = settings if settings is not None else PomFilterSettings()
        self.resets = 0

    def reset(self, z: Array, var_p: float, var_r: float) -> None:
        """Take the perceived pose z (4, 4) as it is (no prediction to fuse it with)."""
        self.pose = np.asarray(z, dtype=float).copy()
        self.var_p, self.var_r = float(var_p), float(var_r)

    def predict(self, motion: Array) -> None:
        """Carry the estimate by the model's rigid motion (4, 4) of one move (eq. 8)."""
        s = self.settings
        new = np.asarray(motion, dtype=float) @ self.pose
        moved_p, moved_r = (float(x) for x in pose_error(new, self.pose))
        self.var_p += (s.kappa * moved_p) ** 2 + s.q_p
        self.var_r += (s.kappa_r * moved_r) ** 2 + s.q_r
        self.pose = new

    def update(self, z: Array, var_p: float, var_r: float) -> None:
        """Fuse a perceived pose z (4, 4) with per-axis variances var_p (m^2), var_r
        (rad^2)."""
        z = np.asarray(z, dtype=float)
        dp = z[:3, 3] - self.pose[:3, 3]
        dr = rotvec_from_matrix(z[:3, :3] @ self.pose[:3, :3].T)
        g = self.settings.gate_chi2
        if dp @ dp > g * (self.var_p + var_p) or dr @ dr > g * (self.var_r + var_r):
            self.reset(z, var_p, var_r)
            self.resets += 1
            return
        kp = self.var_p / (self.var_p + var_p)
        kr = self.var_r / (self.var_r + var_r)
        R = matrix_from_rotvec(kr * dr) @ self.pose[:3, :3]
        self.pose = make_pose(R, self.pose[:3, 3] + kp * dp)
        self.var_p *= 1.0 - kp
        self.var_r *= 1.0 - kr
