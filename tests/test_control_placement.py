"""Placing the path where the model predicts the hand can reach it
(handcli.control.placement). Oracle: Algorithm 3 run on the perfect-knowledge plant."""

from __future__ import annotations

import numpy as np
import pytest

from handcli.control.controller import ControlSettings, ModelPlant, follow
from handcli.control.letters import lay_in_plane, letter_waypoints
from handcli.control.placement import (
    limit_margin,
    offset_grid,
    place_in_workspace,
    predict_path,
)
from handcli.description import load_hand
from handcli.model.grasp_frame import grasp_frame
from handcli.model.kinematics import contacts
from handcli.model.se3 import make_pose

HAND = load_hand("model_o")
C = np.array([1.03, 0.56, 0.92, 0.68, 0.61, 0.55])


def _grasp():
    G = grasp_frame(contacts(HAND, C[None]))[0]
    pom = make_pose(G[:3, :3], G[:3, 3] + [0.0, 0.0, 0.05])
    plant = ModelPlant(HAND, C, pom)
    return pom, plant, plant.u.copy()


def test_offset_grid_is_sorted_from_the_centre():
    g = offset_grid(6.0, 2.0)
    assert g.shape == (49, 2)
    np.testing.assert_array_equal(g[0], [0.0, 0.0])
    d = np.hypot(g[:, 0], g[:, 1])
    assert np.all(np.diff(d) >= -1e-15) and np.max(np.abs(g)) == pytest.approx(0.006)
    assert len({tuple(np.round(p, 9)) for p in g}) == 49
    np.testing.assert_array_equal(offset_grid(6.0, 2.0), g)        # deterministic
    with pytest.raises(ValueError, match="step > 0"):
        offset_grid(6.0, 0.0)


def test_limit_margin():
    kind = np.tile([0, 1], HAND.n_fingers)
    lo = HAND.limits[kind, 0]
    c = lo + 0.3
    c[3] = lo[3] + 0.05
    assert limit_margin(HAND, c) == pytest.approx(0.05)
    c[3] = lo[3] - 0.01
    assert limit_margin(HAND, c) == pytest.approx(-0.01)


def test_placement_reaches_what_the_centred_path_cannot():
    """A narrow window (+-0.1 rad) and an "I" whose centred position (shifted 6 mm up
    on purpose) runs out of it: the placed path reaches more waypoints on the plant than
    the centred one, as many as the prediction said beforehand (the model is exact)."""
    pom, plant, u0 = _grasp()
    window = (u0 - 0.1, u0 + 0.1)
    pts = letter_waypoints("I", height=0.012).points + np.array([0.0, 0.006])

    def lay(off):
        return lay_in_plane(pts + off, pom)

    pl = place_in_workspace(HAND, C, pom, u0, window, lay)
    assert pl.reachable_centred < pl.reachable
    attempted, within, _ = predict_path(HAND, C, pom, pl.waypoints, u0, window)
    assert int(within.sum()) == pl.reachable
    assert len(pl.reasons) == int((~attempted).sum())
    assert all(isinstance(r, str) and r for r in pl.reasons)
    assert np.any(pl.offset_2d != 0) and np.max(np.abs(pl.offset_2d)) <= 0.006 + 1e-12
    np.testing.assert_allclose(pl.waypoints, lay(pl.offset_2d))
    reached = {}
    for name, W in (("centred", lay(np.zeros(2))), ("placed", pl.waypoints)):
        _, plant, _ = _grasp()
        res = follow(W, plant.perceive, plant.track, plant.execute, HAND, C, u0, window,
                     settings=ControlSettings(tol=4e-4))
        reached[name] = sum(r.reached for r in res)
        # never outside the window, whatever the placement
        for du in plant.commanded:
            assert np.all(np.abs(du) <= 0.5 + 1e-12)
        assert np.all(plant.u >= window[0] - 1e-12) and np.all(plant.u <= window[1] + 1e-12)
    assert reached == {"centred": pl.reachable_centred, "placed": pl.reachable}, reached


def test_placement_keeps_a_path_that_fits_centred():
    pom, _, u0 = _grasp()
    pts = letter_waypoints("R", height=0.012).points
    pl = place_in_workspace(HAND, C, pom, u0, (u0 - 1.0, u0 + 1.0),
                            lambda off: lay_in_plane(pts + off, pom))
    np.testing.assert_array_equal(pl.offset_2d, [0.0, 0.0])
    assert pl.reachable == pl.reachable_centred == len(pts) and pl.candidates == 1


def test_placement_rejects_bad_offsets():
    pom, _, u0 = _grasp()
    with pytest.raises(ValueError, match=r"shape \(K, 2\)"):
        place_in_workspace(HAND, C, pom, u0, (u0 - 1, u0 + 1), lambda off: pom[None, :3, 3],
                           offsets=np.zeros((0, 2)))
