"""Synthetic runs of the paper's exact model for the refinement's tests: truth c_0 from
sample_grasps, moves by Gamma, perceived POM z_t = G(c_t) psi (the POM fixed in the
grasp frame, eq. 6), the tag noise, and the History the refinement reads."""

from __future__ import annotations

import numpy as np

from handcli.estimation.crlb import feasible_twiddles
from handcli.estimation.likelihood import Observation
from handcli.estimation.refine import History
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.grasps import sample_grasps
from handcli.model.motion import gamma
from handcli.model.se3 import make_pose, matrix_from_rotvec

SP, SR = 5e-4, 0.01


def run_truth(hand, seed: int, T: int, amplitude: float = 0.15):
    """Truth c_0..c_T (T+1, 2F), moves (T, F), psi (4, 4) and noise-free z (T+1, 4, 4)."""
    rng = np.random.default_rng(seed)
    c0 = sample_grasps(hand, rng, 1)[0]
    du = feasible_twiddles(hand, c0, T, amplitude, rng, mode="around")
    psi = make_pose(matrix_from_rotvec(rng.normal(0.0, 0.5, 3)),
                    np.array([0.003, -0.002, 0.02]) + rng.normal(0.0, 0.002, 3))
    cs = [c0]
    for d in du:
        c, failed = gamma(hand, cs[-1][None], d)
        assert not failed[0]
        cs.append(c[0])
    cs = np.array(cs)
    return cs, du, psi, grasp_frames_of(hand, cs) @ psi


def noisy(z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    out = z.copy()
    out[..., :3, 3] += rng.normal(0.0, SP, (*z.shape[:-2], 3))
    w = rng.normal(0.0, SR, (*z.shape[:-2], 3))
    out[..., :3, :3] = z[..., :3, :3] @ matrix_from_rotvec(w.reshape(-1, 3)).reshape(
        (*z.shape[:-2], 3, 3))
    return out


def history_of(z: np.ndarray, du: np.ndarray, skip: tuple[int, ...] = ()) -> History:
    obs = [None if t + 1 in skip else Observation(z[t + 1]) for t in range(len(du))]
    return History(Observation(z[0]), list(du), obs)


def refit_variances(hand, hist: History, fit, moves: np.ndarray, refit,
                    camera_error: np.ndarray | None = None, frames: int = 4) -> np.ndarray:
    """The oracle of the lookahead's predicted variance: for each move (K, F), the
    largest joint variance of ``refit(history, c_new)`` (a :class:`Refined`) of ``hist``
    with the observation that ``fit`` predicts after the move appended (``frames``
    averaged frames): c_new
    by Gamma of ``hand`` from fit.c, z_new = E G(c_new) psi with E ``camera_error``
    (None: exact). Returns (K,) rad^2."""
    out = []
    for d in moves:
        c_new, failed = gamma(hand, fit.c[None], d)
        assert not failed[0]
        z_new = grasp_frames_of(hand, c_new)[0] @ fit.psi
        if camera_error is not None:
            z_new = camera_error @ z_new
        h2 = History(hist.initial, [*hist.du, d], [*hist.obs, Observation(z_new, frames)])
        out.append(np.max(np.diag(refit(h2, c_new[0]).cov)))
    return np.array(out)
