"""The compiled eq. 9 / eq. 11 kernel against the numpy reference and closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handcli.estimation import _lik_kernels
from handcli.estimation.likelihood import (
    log_likelihood,
    predict_log_likelihood,
    predict_log_likelihood_numpy,
)
from handcli.model.pom import propagate_pom
from handcli.model.se3 import make_pose

SP, SR = 3e-4, 6e-3


def _poses(rng, n, spread=1.0, centre=None):
    R = Rotation.from_rotvec(rng.normal(0.0, spread, (n, 3))).as_matrix()
    p = rng.normal(0.0, 0.05, (n, 3))
    T = make_pose(R, p)
    return T if centre is None else centre @ T


@pytest.mark.parametrize("n", [1, 9, 400, 5005])
def test_matches_numpy_reference(rng, n):
    anchor_G = _poses(rng, n)
    G_new = anchor_G @ _poses(rng, n, 0.02)           # small grasp motions, as in the filter
    anchor_pose = _poses(rng, 1)[0]
    obs_pose = anchor_pose @ _poses(rng, 1, 0.02)[0]
    fast = predict_log_likelihood(anchor_G, G_new, anchor_pose, obs_pose, SP, SR)
    ref = predict_log_likelihood_numpy(anchor_G, G_new, anchor_pose, obs_pose, SP, SR)
    assert fast.shape == (n,)
    np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(
        ref, log_likelihood(propagate_pom(anchor_G, G_new, anchor_pose), obs_pose, SP, SR))


def test_large_rotations_match_including_near_pi(rng):
    n = 300
    anchor_G = _poses(rng, n, 2.0)
    G_new = _poses(rng, n, 2.0)
    anchor_pose, obs_pose = _poses(rng, 2, 2.0)
    fast = predict_log_likelihood(anchor_G, G_new, anchor_pose, obs_pose, SP, SR)
    ref = predict_log_likelihood_numpy(anchor_G, G_new, anchor_pose, obs_pose, SP, SR)
    np.testing.assert_allclose(fast, ref, rtol=1e-9)


def test_both_drivers_agree(rng):
    anchor_G, G_new = _poses(rng, 600), _poses(rng, 600)
    A, O = _poses(rng, 2)
    np.testing.assert_array_equal(_lik_kernels.predict_ll_parallel(anchor_G, G_new, A, O, SP, SR),
                                  _lik_kernels.predict_ll_serial(anchor_G, G_new, A, O, SP, SR))


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.3, 2.0, np.pi - 1e-6, np.pi])
def test_closed_form_for_known_residuals(rng, angle):
    """Prediction = obs moved by a known translation d and rotation angle about an axis:
    ll = -0.5 (|d|^2 / sp^2 + angle^2 / sr^2)."""
    n = 50
    anchor_G = _poses(rng, n)
    motion = _poses(rng, n, 0.3)                      # G_new inv(anchor_G), any rigid motion
    G_new = motion @ anchor_G
    anchor_pose = _poses(rng, 1)[0]
    pred = motion @ anchor_pose                       # eq. 8 written out
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    d = np.array([4e-4, -2e-4, 1e-4])
    residual = make_pose(Rotation.from_rotvec(axis * angle).as_matrix(), np.zeros(3))
    # obs = pred[0] with its rotation turned by the residual and its position shifted by d
    obs = pred[0] @ residual
    obs[:3, 3] += d
    ll = predict_log_likelihood(anchor_G[:1], G_new[:1], anchor_pose, obs, SP, SR)
    expect = -0.5 * (d @ d / SP**2 + angle**2 / SR**2)
    np.testing.assert_allclose(ll, [expect], rtol=1e-6, atol=1e-9)


def test_nan_and_odd_inputs(rng):
    anchor_G, G_new = _poses(rng, 20), _poses(rng, 20)
    A, O = _poses(rng, 2)
    ref = predict_log_likelihood_numpy(anchor_G, G_new, A, O, SP, SR)
    # strided views and Fortran order are accepted
    np.testing.assert_allclose(predict_log_likelihood(np.repeat(anchor_G, 2, 0)[::2],
                                                      np.asfortranarray(G_new), A, O, SP, SR),
                               ref, rtol=1e-9)
    bad = G_new.copy()
    bad[3, 0, 0] = np.nan
    out = predict_log_likelihood(anchor_G, bad, A, O, SP, SR)
    assert np.isnan(out[3]) and np.isfinite(np.delete(out, 3)).all()
    assert predict_log_likelihood(anchor_G[:0], G_new[:0], A, O, SP, SR).shape == (0,)
    # per-particle anchor poses (M, 4, 4) take the numpy path, same answer
    per = np.broadcast_to(A, (20, 4, 4))
    np.testing.assert_allclose(predict_log_likelihood(anchor_G, G_new, per, O, SP, SR), ref)
