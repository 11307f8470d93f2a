"""Tracking keeps a std that covers its error: the particles are rejuvenated (eq. 10's
motion noise after every step) and the estimate's share of the hand's parameters is
kept in the reported std."""

from __future__ import annotations

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.estimation.filter import FilterSettings
from handcli.estimation.likelihood import Observation
from handcli.estimation.session import StepData
from handcli.estimation.tracking import REJUVENATION_STD, Tracker, model_share
from handcli.run.config import load_config
from handcli.run.track import track_online
from handcli.run.worlds import make_world


class _NoRecorder:
    """A recorder that keeps nothing (the run's records are read from the tracker)."""

    def __getattr__(self, name: str):
        return lambda *args, **kwargs: None


def test_model_share_is_the_variance_difference() -> None:
    std = np.array([0.05, 0.01, 0.02])
    filt = np.array([0.03, 0.02, 0.0])
    np.testing.assert_allclose(model_share(std, filt), [0.04, 0.0, 0.02])
    np.testing.assert_array_equal(model_share(std, None), np.zeros(3))


def test_reported_std_adds_the_hand_share_in_quadrature() -> None:
    hand = load_hand("model_o")
    rng = np.random.default_rng(3)
    c = np.tile([0.8, 0.5, 0.8, 0.5, 0.8, 0.5], (500, 1)) + rng.normal(0, 0.01, (500, 6))
    share = np.array([0.0, 0.03, 0.0, 0.03, 0.0, 0.03])
    tr = Tracker(hand, c, Observation(np.eye(4), 9), FilterSettings(), rng, 100,
                 model_std=share)
    np.testing.assert_allclose(tr.std(), np.sqrt(tr.pf.std() ** 2 + share ** 2))


def test_rejuvenation_keeps_the_particles_apart() -> None:
    """Predict-only steps with no move: without rejuvenation the set does not spread;
    with it, each step adds REJUVENATION_STD^2 of variance (a random walk)."""
    hand = load_hand("model_o")
    c0 = np.tile([0.8, 0.5, 0.8, 0.5, 0.8, 0.5], (100, 1))
    stds = {}
    for rej in (0.0, REJUVENATION_STD):
        tr = Tracker(hand, c0, Observation(np.eye(4), 9), FilterSettings(),
                     np.random.default_rng(0), 100, rejuvenation_std=rej)
        for _ in range(25):
            tr.step(StepData(np.zeros(3), None, None, None))
        stds[rej] = tr.pf.std()
    assert np.all(stds[0.0] < 1e-9)
    # 25 steps of N(0, s^2): std 5 s, within the sampling error of 100 particles
    np.testing.assert_allclose(stds[REJUVENATION_STD], 5 * REJUVENATION_STD, rtol=0.3)
    with pytest.raises(Exception, match="rejuvenation_std"):
        Tracker(hand, c0, Observation(np.eye(4), 9), FilterSettings(),
                np.random.default_rng(0), 100, rejuvenation_std=-1.0)


def test_tracked_error_within_two_reported_std() -> None:
    """A seeded run in the model world with a lab's errors (handcli track --sim --seed
    0): the tracked error is within 2 reported std on at least 90 % of the steps.
    Measured before rejuvenation and the hand share: the std fell to 3e-4 rad while the
    error stayed 0.02-0.035 rad, covered on 0 % of the steps."""
    hand = load_hand("model_o")
    cfg = load_config(None, {}, {})
    run = track_online(make_world(hand, cfg.world, 0), cfg, np.random.default_rng(0),
                       _NoRecorder(), 30)
    recs = run.tracker.records
    assert run.estimate.converged and len(recs) >= 15
    covered = [r.max_abs_error_rad <= 2 * r.max_std for r in recs]
    assert np.mean(covered) >= 0.9, [(r.max_abs_error_rad, r.max_std) for r in recs]
    assert run.tracker.summary()["within_2std"] == pytest.approx(np.mean(covered))
    assert len(recs) + run.refused == 30             # every move tracked or counted
