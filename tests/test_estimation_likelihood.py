"""The observation model (handcli.estimation.likelihood) against hand-written formulas.

Oracles: a per-particle loop using scipy's Rotation for the geodesic angle (not the
project's se3 helpers), eq. 9 written out with numpy.linalg.inv, Monte Carlo noise
statistics for the frame average and the effective sigmas.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handcli.estimation.likelihood import (
    Observation,
    average_frames,
    effective_sigmas,
    log_likelihood,
    predict_log_likelihood,
    predict_log_likelihood_numpy,
)

SP, SR = 5e-4, 0.01


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _random_poses(rng: np.random.Generator, m: int, pos_scale: float = 0.05) -> np.ndarray:
    R = Rotation.random(m, random_state=rng).as_matrix()
    p = rng.normal(0.0, pos_scale, (m, 3))
    return np.array([_pose(R[i], p[i]) for i in range(m)])


def _reference_ll(pred: np.ndarray, obs: np.ndarray, sp: float, sr: float) -> np.ndarray:
    out = np.empty(len(pred))
    for i, T in enumerate(pred):
        dp = np.linalg.norm(T[:3, 3] - obs[:3, 3])
        ang = (Rotation.from_matrix(obs[:3, :3]).inv() * Rotation.from_matrix(T[:3, :3])
               ).magnitude()
        out[i] = -0.5 * (dp**2 / sp**2 + ang**2 / sr**2)
    return out


def _noisy(T: np.ndarray, rng: np.random.Generator, sp: float, sr: float, k: int
           ) -> np.ndarray:
    out = np.repeat(T[None], k, axis=0)
    out[:, :3, 3] += rng.normal(0, sp, (k, 3))
    out[:, :3, :3] = T[:3, :3] @ Rotation.from_rotvec(rng.normal(0, sr, (k, 3))).as_matrix()
    return out


# --------------------------------------------------------------------------- eq. 11


def test_log_likelihood_matches_per_particle_formula():
    rng = np.random.default_rng(0)
    obs = _random_poses(rng, 1)[0]
    # near the observation (the filter's regime) and far from it (any rotation)
    near = np.array([_noisy(obs, rng, 0.002, 0.05, 1)[0] for _ in range(40)])
    far = _random_poses(rng, 40)
    pred = np.concatenate([near, far])
    got = log_likelihood(pred, obs, SP, SR)
    np.testing.assert_allclose(got, _reference_ll(pred, obs, SP, SR), rtol=1e-9, atol=1e-9)
    assert got.shape == (80,)


def test_log_likelihood_separate_sigmas():
    obs = np.eye(4)
    pos_only = _pose(np.eye(3), np.array([0.001, 0.0, 0.0]))
    rot_only = _pose(Rotation.from_rotvec([0.0, 0.02, 0.0]).as_matrix(), np.zeros(3))
    got = log_likelihood(np.array([obs, pos_only, rot_only]), obs, 0.0005, 0.01)
    np.testing.assert_allclose(got, [0.0, -0.5 * 4.0, -0.5 * 4.0], atol=1e-12)
    # doubling sigma_r changes only the rotation term
    got2 = log_likelihood(np.array([pos_only, rot_only]), obs, 0.0005, 0.02)
    np.testing.assert_allclose(got2, [-2.0, -0.5], atol=1e-12)


def test_log_likelihood_rotation_near_pi():
    obs = np.eye(4)
    angles = np.array([np.pi - 1e-3, np.pi - 1e-7, np.pi])
    pred = np.array([_pose(Rotation.from_rotvec([0.0, 0.0, a]).as_matrix(), np.zeros(3))
                     for a in angles])
    got = log_likelihood(pred, obs, SP, 1.0)
    np.testing.assert_allclose(got, -0.5 * angles**2, rtol=1e-6)


# --------------------------------------------------------------------------- eq. 9 + 11


@pytest.mark.parametrize("m", [1, 3, 257])
def test_predict_log_likelihood_is_eq9_then_eq11(m):
    rng = np.random.default_rng(m)
    anchor_G = _random_poses(rng, m)
    G_new = _random_poses(rng, m)
    anchor_pose = _random_poses(rng, 1)[0]
    # an observation close to particle 0's prediction, so the values are not all huge
    pred = np.array([G_new[i] @ np.linalg.inv(anchor_G[i]) @ anchor_pose for i in range(m)])
    obs = _noisy(pred[0], rng, 1e-3, 0.02, 1)[0]
    ref = _reference_ll(pred, obs, 0.0007, 0.014)
    for fn in (predict_log_likelihood, predict_log_likelihood_numpy):
        got = fn(anchor_G, G_new, anchor_pose, obs, 0.0007, 0.014)
        np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-8)


def test_predict_log_likelihood_exact_prediction_is_zero():
    rng = np.random.default_rng(4)
    anchor_G = _random_poses(rng, 5)
    G_new = anchor_G.copy()   # nothing moved: the prediction is the anchor itself
    anchor = _random_poses(rng, 1)[0]
    got = predict_log_likelihood(anchor_G, G_new, anchor, anchor, SP, SR)
    np.testing.assert_allclose(got, 0.0, atol=1e-12)


def test_effective_sigmas_formula_and_monte_carlo():
    sp, sr = effective_sigmas(SP, SR, 9, 1)
    f = np.sqrt(1 / 9 + 1)
    assert (sp, sr) == pytest.approx((SP * f, SR * f))
    assert effective_sigmas(SP, SR, 1, 1) == pytest.approx((SP * np.sqrt(2), SR * np.sqrt(2)))
    # frames <= 0 count as one
    assert effective_sigmas(SP, SR, 0, 0) == pytest.approx(effective_sigmas(SP, SR, 1, 1))
    # Monte Carlo: the difference of two averages of K and Ka frames per axis
    rng = np.random.default_rng(0)
    K, Ka, R = 4, 9, 20_000
    a = rng.normal(0, SP, (R, K, 3)).mean(axis=1)
    b = rng.normal(0, SP, (R, Ka, 3)).mean(axis=1)
    sp_eff, _ = effective_sigmas(SP, SR, K, Ka)
    assert np.std(a - b) == pytest.approx(sp_eff, rel=0.02)


# --------------------------------------------------------------------------- frames


def _err(T: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    dp = float(np.linalg.norm(T[:3, 3] - truth[:3, 3]))
    dr = float((Rotation.from_matrix(truth[:3, :3]).inv() * Rotation.from_matrix(T[:3, :3])
                ).magnitude())
    return dp, dr


def test_average_frames_beats_a_single_frame():
    rng = np.random.default_rng(1)
    truth = _random_poses(rng, 1)[0]
    K, R = 9, 300
    single, avg = np.zeros((R, 2)), np.zeros((R, 2))
    for r in range(R):
        frames = _noisy(truth, rng, SP, SR, K)
        obs = average_frames(frames, SP, SR)
        assert isinstance(obs, Observation) and obs.frames == K and obs.outliers == 0
        single[r] = _err(frames[0], truth)
        avg[r] = _err(obs.pose, truth)
    # RMS error of the mean ~ single / sqrt(K) = 1/3
    ratio = np.sqrt((avg**2).mean(axis=0) / (single**2).mean(axis=0))
    assert np.all(ratio < 0.45), ratio
    assert np.all(ratio > 0.25), ratio
    # the rotation part stays a rotation
    R_ = obs.pose[:3, :3]
    np.testing.assert_allclose(R_.T @ R_, np.eye(3), atol=1e-12)
    assert np.linalg.det(R_) == pytest.approx(1.0)
    np.testing.assert_array_equal(obs.pose[3], [0, 0, 0, 1])


@pytest.mark.parametrize("kind", ["position", "rotation"])
def test_average_frames_rejects_an_injected_outlier(kind):
    rng = np.random.default_rng(2)
    truth = _random_poses(rng, 1)[0]
    frames = _noisy(truth, rng, SP, SR, 9)
    bad = frames.copy()
    if kind == "position":
        bad[4, :3, 3] += np.array([0.05, 0.0, 0.0])            # a 5 cm jump
    else:
        bad[4, :3, :3] = bad[4, :3, :3] @ Rotation.from_rotvec([0.0, 0.0, 0.5]).as_matrix()
    obs = average_frames(bad, SP, SR)
    assert obs.outliers == 1 and obs.frames == 8
    clean = average_frames(np.delete(frames, 4, axis=0), SP, SR)
    np.testing.assert_allclose(obs.pose, clean.pose, atol=1e-12)
    dp, dr = _err(obs.pose, truth)
    assert dp < 3 * SP and dr < 3 * SR


def test_average_frames_small_counts():
    rng = np.random.default_rng(3)
    truth = _random_poses(rng, 1)[0]
    assert average_frames(np.zeros((0, 4, 4)), SP, SR) is None
    one = _noisy(truth, rng, SP, SR, 1)
    obs = average_frames(one, SP, SR)
    assert obs.frames == 1 and obs.outliers == 0
    np.testing.assert_allclose(obs.pose, one[0])
    two = _noisy(truth, rng, SP, SR, 2)
    obs = average_frames(two, SP, SR)
    assert obs.frames == 2 and obs.outliers == 0
    # the SE(3) mean of two poses: midpoint, and the rotation halfway along the geodesic
    np.testing.assert_allclose(obs.pose[:3, 3], two[:, :3, 3].mean(axis=0), atol=1e-15)
    r0, r1 = Rotation.from_matrix(two[0, :3, :3]), Rotation.from_matrix(two[1, :3, :3])
    half = r0 * Rotation.from_rotvec(0.5 * (r0.inv() * r1).as_rotvec())
    np.testing.assert_allclose(obs.pose[:3, :3], half.as_matrix(), atol=1e-9)


def test_average_frames_keeps_everything_when_no_majority_agrees():
    """Frames scattered far beyond the gate: no majority, so nothing is called an outlier
    (the average of all of them is returned)."""
    rng = np.random.default_rng(5)
    frames = _random_poses(rng, 6, pos_scale=0.05)
    obs = average_frames(frames, SP, SR)
    assert obs.frames == 6 and obs.outliers == 0
    np.testing.assert_allclose(obs.pose[:3, 3], frames[:, :3, 3].mean(axis=0), atol=1e-12)


def test_average_frames_rejects_a_rotation_flip_wherever_it_is():
    rng = np.random.default_rng(2)
    truth = _random_poses(rng, 1)[0]
    flip = Rotation.from_rotvec([0.0, 0.0, 0.5]).as_matrix()
    missed = []
    for trial in range(5):
        frames = _noisy(truth, rng, SP, SR, 9)
        for i in range(9):
            bad = frames.copy()
            bad[i, :3, :3] = bad[i, :3, :3] @ flip
            obs = average_frames(bad, SP, SR)
            if obs.outliers != 1 or _err(obs.pose, truth)[1] > 3 * SR:
                missed.append((trial, i))
    assert not missed, missed
