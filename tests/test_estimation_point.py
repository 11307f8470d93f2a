"""The estimate's point (handcli.estimation.session, ``point=``): the refinement that
also fits the hand's pulley ratios and contact points, against the fixed-hand one.

Oracle: the simulator's ground truth, on worlds whose true hand differs from the
description by the mismatch these figures were measured with, ``Mismatch.idealised()``
(pulleys 2 %, springs 10 % per hand, contacts 0.5 mm, exact calibration; the default
world's calibration errors are larger than the hand-parameter fit's priors).
Both runs share the seed, so they twiddle alike and stop at the same iteration.
"""

from __future__ import annotations

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.errors import InputError
from handcli.estimation.filter import FilterSettings
from handcli.estimation.likelihood import Observation
from handcli.estimation.session import Estimation, EstimationSettings
from handcli.run.online import estimate_online
from handcli.sim.world import Mismatch, SimWorld


class _Null:
    def __getattr__(self, name):
        return lambda *a, **k: None


@pytest.fixture(scope="module")
def runs():
    hand = load_hand("model_o")
    out = []
    for obj, seed in (("DC", 1), ("DC", 2), ("TTP", 1), ("TTP", 2)):
        pair = {}
        for point in ("plain", "model"):
            w = SimWorld(hand, obj, seed=seed, mismatch=Mismatch.idealised())
            # the hand-parameter fit's priors as this world's errors are: contacts off
            # 0.5 mm (1 mm prior), not a lab's 3 mm; one pulley factor for the hand; an
            # exact camera-to-hand calibration
            pair[point] = estimate_online(w, FilterSettings(n_particles=4000),
                                          np.random.default_rng(seed), _Null(),
                                          estimation=EstimationSettings(
                                              point=point, contact_prior=0.001,
                                              per_finger_fit=False, camera_pos_prior=0.0,
                                              camera_rot_prior_deg=0.0))
        out.append(pair)
    return out


def test_the_model_point_has_less_error_at_the_same_iteration(runs):
    plain = [float(np.max(np.abs(p["plain"].mean - p["plain"].truth))) for p in runs]
    model = [float(np.max(np.abs(p["model"].mean - p["model"].truth))) for p in runs]
    for p in runs:
        assert p["model"].iterations == p["plain"].iterations
        assert p["model"].converged and p["plain"].converged
        assert p["model"].point == "model" and p["plain"].point == "plain"
        assert p["plain"].std_with_model is None
    # measured: 0.63 of the plain error in sum, 0.032 rad at worst, with the warm-started
    # Gamma of the tempering stages (below 0.6 and 0.03 before it); 0.043 at worst once
    # Gamma's continuation no longer refused paths that turn a joint far (the runs are
    # chaotic in the filter's round-off and in which moves Gamma follows); never more
    # than the plain point's
    assert all(m <= p + 1e-3 for m, p in zip(model, plain, strict=True)), (model, plain)
    assert sum(model) < 0.75 * sum(plain), (model, plain)
    assert max(model) < 0.05, model


def test_std_with_model_covers_the_error_the_fixed_hand_std_does_not(runs):
    """The fixed-hand std is optimistic under mismatch (the error is several of it);
    std_with_model, which carries the parameters' uncertainty, covers the error."""
    for p in runs:
        m = p["model"]
        e = np.abs(m.mean - m.truth)
        assert np.all(e < 2.0 * m.std_with_model), (e, m.std_with_model)
        assert np.all(m.std_with_model >= m.std - 1e-12)
        js = m.to_json()
        assert js["point_estimate"] == "model" and set(js["std_with_model"]) == set(
            m.hand.joint_names)
    ratios = [float(np.max(np.abs(p["plain"].mean - p["plain"].truth) / p["plain"].std))
              for p in runs]
    # beyond the 2 std that std_with_model covers, in every run (measured 2.9-5.1)
    assert min(ratios) > 2.0, ratios


def test_point_is_checked():
    hand = load_hand("model_o")
    with pytest.raises(InputError, match=r"estimation\.point: expected one of model, plain"):
        Estimation(hand, FilterSettings(n_particles=10, prior="box"),
                   np.random.default_rng(0), Observation(np.eye(4), 1), np.zeros(3),
                   estimation=EstimationSettings(point="best"))


def test_the_hand_parameter_fit_takes_the_calibration_prior_from_the_settings():
    """The camera-to-hand prior reaches the fit in radians, both stds 0 mean an exact
    calibration (no camera parameters), and the elastic tendon's fit stays per hand."""
    hand = load_hand("model_o")

    def args(**kw):
        return Estimation(hand, FilterSettings(n_particles=10, prior="box"),
                          np.random.default_rng(0), Observation(np.eye(4), 1), np.zeros(3),
                          estimation=EstimationSettings(**kw)).model_fit_args()

    a = args()
    assert a["with_model"] and a["per_finger"]
    assert a["camera_prior"] == pytest.approx((0.001, np.radians(0.5)))
    assert args(camera_pos_prior=0.0, camera_rot_prior_deg=0.0)["camera_prior"] is None
    assert args(camera_pos_prior=0.002, camera_rot_prior_deg=0.0)["camera_prior"][0] == 0.002
    assert not args(per_finger_fit=False)["per_finger"]
    assert not args(tendon_stiffness=1e5)["per_finger"]
    with pytest.raises(InputError, match="camera_pos_prior"):
        args(camera_pos_prior=-1.0)
