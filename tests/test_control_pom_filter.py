"""The POM filter (handcli.control.pom_filter): a Kalman filter on the POM pose.

Oracles: the sample mean of the same observations (no motion: the filter is the
running mean, its variance sigma^2 / n), the motion model itself (a move much larger
than the noise hands the estimate to perception), and a seeded Monte Carlo of the
fused error against the raw one under small moves.
"""

from __future__ import annotations

import numpy as np
import pytest

from handcli.control.pom_filter import PomFilter, PomFilterSettings
from handcli.model.se3 import geodesic_angle, make_pose, matrix_from_rotvec

SP, SR = 2e-4, 4e-3          # per-axis observation std, m and rad


def _noisy(rng, pose):
    R = matrix_from_rotvec(rng.normal(0, SR, 3)) @ pose[:3, :3]
    return make_pose(R, pose[:3, 3] + rng.normal(0, SP, 3))


def _truth():
    return make_pose(matrix_from_rotvec([0.1, -0.2, 0.3]), [0.01, 0.02, 0.12])


def test_without_motion_the_filter_is_the_running_mean(rng):
    """No process noise, no motion: after n observations the position is their sample
    mean (equal weights) and the variance sigma^2 / n."""
    truth = _truth()
    zs = [_noisy(rng, truth) for _ in range(12)]
    f = PomFilter(zs[0], SP**2, SR**2, PomFilterSettings(q_p=0.0, q_r=0.0))
    for z in zs[1:]:
        f.predict(np.eye(4))
        f.update(z, SP**2, SR**2)
    np.testing.assert_allclose(f.pose[:3, 3], np.mean([z[:3, 3] for z in zs], axis=0),
                               atol=1e-15)
    assert f.var_p == pytest.approx(SP**2 / 12)
    assert f.var_r == pytest.approx(SR**2 / 12)
    assert f.resets == 0


def test_a_large_move_hands_the_estimate_to_perception(rng):
    truth = _truth()
    f = PomFilter(truth, SP**2, SR**2)
    move = make_pose(matrix_from_rotvec([0.0, 0.0, 0.05]), [0.08, 0.0, 0.0])
    f.predict(move)
    # kappa * ~80 mm = 2 mm of prediction std against 0.2 mm of observation noise
    s = PomFilterSettings()
    moved = np.linalg.norm((move @ truth)[:3, 3] - truth[:3, 3])
    assert s.kappa * moved > 7 * SP
    assert f.var_p == pytest.approx(SP**2 + (s.kappa * moved)**2 + s.q_p)
    assert f.var_r == pytest.approx(SR**2 + (s.kappa_r * 0.05)**2 + s.q_r)
    pred = f.pose.copy()
    z = _noisy(rng, move @ truth)
    f.update(z, SP**2, SR**2)
    gain = f.var_p / SP**2             # posterior variance = gain * observation variance
    assert gain > 0.95
    # the fused position sits on the segment from the prediction to z, at the gain
    np.testing.assert_allclose(f.pose[:3, 3], pred[:3, 3] + gain * (z[:3, 3] - pred[:3, 3]),
                               atol=1e-15)


def test_small_moves_reduce_the_error_below_perception(rng):
    """Monte Carlo (seeded): a run of 0.3 mm moves predicted exactly; after 8 of them
    the fused position error is well below the raw observation's (sqrt(3) SP)."""
    raw, fused = [], []
    for _ in range(200):
        truth = _truth()
        f = PomFilter(_noisy(rng, truth), SP**2, SR**2)
        for _ in range(8):
            d = rng.normal(0, 1, 3)
            move = make_pose(np.eye(3), 3e-4 * d / np.linalg.norm(d))
            truth = move @ truth
            f.predict(move)
            z = _noisy(rng, truth)
            f.update(z, SP**2, SR**2)
        raw.append(np.linalg.norm(z[:3, 3] - truth[:3, 3]))
        fused.append(np.linalg.norm(f.pose[:3, 3] - truth[:3, 3]))
        assert geodesic_angle(f.pose[:3, :3], truth[:3, :3]) < 6 * SR
    assert np.mean(fused) < 0.6 * np.mean(raw), (np.mean(fused), np.mean(raw))


def test_a_contradicting_observation_resets_the_filter(rng):
    truth = _truth()
    f = PomFilter(truth, SP**2, SR**2)
    for _ in range(5):
        f.predict(np.eye(4))
        f.update(_noisy(rng, truth), SP**2, SR**2)
    slipped = make_pose(truth[:3, :3], truth[:3, 3] + [0.0, 0.003, 0.0])
    f.predict(np.eye(4))
    f.update(slipped, SP**2, SR**2)
    assert f.resets == 1
    np.testing.assert_array_equal(f.pose, slipped)
    assert f.var_p == SP**2
