"""The likelihood's Student-t tails (``filter.likelihood_dof``).

Oracles: scipy's multivariate t density, the inverse's round trip, the Gaussian limit,
and a twin filter with the Gaussian likelihood on the same simulated steps.
"""

from __future__ import annotations

import copy
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).parent))
from test_estimation_filter import Run  # the exact-model run, step by step

from handcli.description import load_hand
from handcli.errors import InputError
from handcli.estimation.likelihood import (
    POSE_DIMS,
    Observation,
    heavy_tailed,
    squared_residual,
)
from handcli.model.se3 import make_pose
from handcli.run.config import load_config


@pytest.fixture(scope="module")
def hand():
    return load_hand("model_o")


@pytest.mark.parametrize("dof", [1.0, 4.0, 10.0, 300.0])
def test_heavy_tailed_is_the_multivariate_t_density(dof):
    rng = np.random.default_rng(3)
    r = rng.normal(0.0, 3.0, (50, POSE_DIMS))            # whitened residuals, some far out
    ll_gauss = -0.5 * np.sum(r**2, axis=1)
    t = stats.multivariate_t(loc=np.zeros(POSE_DIMS), shape=np.eye(POSE_DIMS), df=dof)
    expected = t.logpdf(r) - t.logpdf(np.zeros(POSE_DIMS))   # up to the constant
    np.testing.assert_allclose(heavy_tailed(ll_gauss, dof), expected, rtol=1e-10, atol=1e-10)


def test_the_squared_residual_inverts_it_and_infinite_dof_is_the_gaussian():
    q = np.array([0.0, 1e-6, 0.5, 6.0, 60.0, 1e4])
    for dof in (0.5, 4.0, 10.0, 1e5):
        np.testing.assert_allclose(squared_residual(heavy_tailed(-0.5 * q, dof), dof), q,
                                   rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(heavy_tailed(-0.5 * q, np.inf), -0.5 * q)
    np.testing.assert_array_equal(squared_residual(-0.5 * q, np.inf), q)
    # near the mode the tails change nothing; as dof grows, nothing anywhere
    np.testing.assert_allclose(heavy_tailed(-0.5 * q[:4], 1e6), -0.5 * q[:4], rtol=1e-4)
    assert heavy_tailed(np.array([-np.inf]), 10.0)[0] == -np.inf
    # far out it falls only logarithmically
    assert heavy_tailed(np.array([-0.5e4]), 10.0)[0] > -0.5e4 / 50


def test_a_step_every_particle_misses_reorders_the_particles_less(hand):
    """An observation 3 mm off the prediction (the object slipped in the grasp): under
    eq. 11's Gaussian the weights collapse on the few particles that happen to predict
    the slip; with t tails many more keep weight. The same propagated particles, the
    weights of the observation alone (the effective sample size before any
    resampling); an honest observation weighs them alike under both."""
    run = Run(hand, seed=2)
    for _ in range(4):
        run.pf.step(*run.move())
    du, obs = run.move()
    slipped = Observation(make_pose(np.eye(3), [0.003, 0.0, 0.0]) @ obs.pose, obs.frames)
    smc = run.pf.smc
    new, failed = smc.model.propagate(smc.state, du, np.random.default_rng(0))
    assert not failed.all()

    def ess(dof: float, o: Observation) -> float:
        pf = copy.deepcopy(run.pf)
        pf.settings = dataclasses.replace(pf.settings, likelihood_dof=dof)
        ll = np.where(failed, -np.inf, pf.smc.model.log_likelihood(smc.state, new, o))
        w = pf.weights * np.exp(ll - np.max(ll))
        return float(w.sum() ** 2 / np.sum(w**2))

    assert ess(4.0, slipped) > 5 * ess(np.inf, slipped), (ess(4.0, slipped),
                                                           ess(np.inf, slipped))
    assert ess(4.0, obs) == pytest.approx(ess(np.inf, obs), rel=0.5)


def test_the_gate_still_refuses_a_wrong_detection_with_t_tails(hand):
    """The gate judges the best particle's squared residual, not its t log-likelihood:
    a 5 cm jump is refused, an honest observation is used."""
    run = Run(hand, seed=2)
    run.pf.settings = dataclasses.replace(run.pf.settings, likelihood_dof=4.0)
    for _ in range(6):
        assert not run.pf.step(*run.move()).rejected
    du, obs = run.move()
    jumped = Observation(make_pose(np.eye(3), [0.05, 0.0, 0.0]) @ obs.pose, obs.frames)
    assert copy.deepcopy(run.pf).step(du, jumped).rejected
    assert not run.pf.step(du, obs).rejected
    assert run.error() < 0.06


def test_the_setting_is_read_from_a_configuration_file(tmp_path):
    cfg = tmp_path / "run.yaml"
    cfg.write_text("filter:\n  likelihood_dof: 10\n")
    assert load_config(cfg).filter.likelihood_dof == 10.0
    assert load_config(None).filter.likelihood_dof == np.inf      # eq. 11 by default
    cfg.write_text("filter:\n  likelihood_dof: 0\n")
    with pytest.raises(InputError, match="likelihood_dof"):
        load_config(cfg)
