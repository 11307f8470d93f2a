"""POM propagation Lambda (eq. 8-9), batched.

phi_t = G_t inv(G_{t-1}) phi_{t-1}: the POM moves rigidly with the grasp frame.
Everything is in the hand frame; compose camera-frame tag observations with the
camera-to-hand transform before calling these.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.model.se3 import inv

Array = NDArray[np.float64]


def grasp_motion(G_prev: Array, G_new: Array) -> Array:
    """The rigid motion ``G_t inv(G_{t-1})`` (M, 4, 4) that carries the object (eq. 8)."""
    return np.asarray(G_new) @ inv(G_prev)


def propagate_pom(G_prev: Array, G_new: Array, pom_prev_in_hand: Array) -> Array:
    """Eq. 8: phi_t = G_t inv(G_{t-1}) phi_{t-1}.

    Args:
        G_prev, G_new: (M, 4, 4) grasp_in_hand before and after the move.
        pom_prev_in_hand: (4, 4) or (M, 4, 4) POM pose before the move (in Algorithm 2,
            step 6, the perceived pose, shared by all particles).
    Returns:
        (M, 4, 4) predicted POM poses in the hand frame.
    """
    return grasp_motion(G_prev, G_new) @ pom_prev_in_hand


def lambda_pom(hand: HandModel, c_prev: Array, c_new: Array, pom_prev_in_hand: Array) -> Array:
    """Lambda (eq. 9) given the configurations before and after Gamma.

    Args:
        c_prev, c_new: (M, 2F) joint angles, rad (grasp frames by the compiled
            :func:`~handcli.model.grasp_frame.grasp_frames_of`, one call for both).
        pom_prev_in_hand: (4, 4) or (M, 4, 4).
    Returns:
        (M, 4, 4) predicted POM poses in the hand frame.
    """
    G = grasp_frames_of(hand, np.concatenate([np.atleast_2d(c_prev), np.atleast_2d(c_new)]))
    M = len(G) // 2
    return propagate_pom(G[:M], G[M:], pom_prev_in_hand)
