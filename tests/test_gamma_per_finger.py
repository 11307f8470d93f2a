"""The compiled Gamma kernels (eq. 7) with per-finger pulley radii and springs.

The kernels take (F,) arrays r_m, r_p, r_d (and k_p, k_d for two fingers); a hand with
one value each passes it F times. Oracles: the numpy reference path of
:func:`handcli.model.motion._gamma_once` (``compiled=False``), which has handled
per-finger hands all along; the scalar hand (its values repeated per finger give
exactly the same answer); the tendon equations (eq. 18) with each finger's own radii.
"""

from __future__ import annotations

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.estimation.priors import box_prior
from handcli.model import motion
from handcli.model.gamma_options import DEFAULT_OPTIONS
from handcli.model.grasps import sample_grasps
from handcli.model.motion import gamma, per_finger, rigidity_residual, tendon_residual

HANDS = {name: load_hand(name) for name in ("model_o", "t42")}
PARAMS = ("r_m", "r_p", "r_d", "k_p", "k_d")


def _per_finger_hand(hand):
    """The hand with radii (and, two fingers, springs) differing by a few per cent
    between fingers: factors [1.03, 0.98, 1.01] on r_m, r_p, r_d in three orders, and
    [1.1, 0.92] on k_p, k_d (the T42)."""
    F = hand.n_fingers
    fr = np.array([1.03, 0.98, 1.01])[:F]
    kw = {"r_m": hand.r_m * fr, "r_p": hand.r_p * fr[::-1], "r_d": hand.r_d * np.roll(fr, 1)}
    if F == 2:
        kw["k_p"] = hand.k_p * np.array([1.1, 0.92])
        kw["k_d"] = hand.k_d * np.array([0.92, 1.1])
    return hand.replace(**kw)


def _moves(rng, n, F):
    """(n, F) motor moves whose largest component is 0.1-0.3 rad, signs mixed."""
    amp = rng.uniform(0.1, 0.3, (n, 1))
    du = rng.uniform(-1.0, 1.0, (n, F))
    return amp * du / np.max(np.abs(du), axis=1, keepdims=True)


def _once(hand, c, du, compiled, **kw):
    return motion._gamma_once(hand, c, du, DEFAULT_OPTIONS, compiled, **kw)


@pytest.mark.parametrize("name", ["model_o", "t42"])
def test_scalar_hand_equals_its_values_repeated_per_finger(name):
    """Compiled: a hand with one value each and the same values as (F,) arrays give
    bit-identical results (one solve, warm start or convexify, and the whole Gamma);
    compiled and numpy agree on the scalar hand."""
    hand = HANDS[name]
    F = hand.n_fingers
    same = hand.replace(**{k: np.full(F, float(getattr(hand, k))) for k in PARAMS})
    assert per_finger(same) and not per_finger(hand)
    rng = np.random.default_rng(11)
    c = sample_grasps(hand, rng, 300)
    du = _moves(rng, 300, F)
    extra = ({"x_init": c[:, 0::2] + rng.normal(0.0, 0.02, (300, F))} if F == 3
             else {"convexify": True})
    for kw in ({}, extra):
        for a, b in zip(_once(hand, c, du, True, **kw), _once(same, c, du, True, **kw),
                        strict=True):
            assert (a is None) == (b is None)
            if a is not None:
                np.testing.assert_array_equal(a, b)
    a, fa, csa = gamma(hand, c, du, with_cs=True)
    b, fb, csb = gamma(same, c, du, with_cs=True)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(fa, fb)
    if F == 3:
        np.testing.assert_array_equal(csa, csb)
    n, fn = gamma(hand, c, du, compiled=False)
    np.testing.assert_array_equal(fa, fn)
    np.testing.assert_allclose(a, n, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", ["model_o", "t42"])
def test_per_finger_compiled_equals_numpy(name):
    """500 grasps of a per-finger hand, moves of 0.1-0.3 rad: compiled and numpy
    agree to 1e-8 rad with the same failed rows, for one solve (and its curvature and,
    two fingers, not_min; with convexify too) and for the whole Gamma with its
    continuation; the per-finger values matter (the nominal hand moves differently)."""
    hand = HANDS[name]
    true = _per_finger_hand(hand)
    F = hand.n_fingers
    rng = np.random.default_rng(12)
    c = sample_grasps(true, rng, 500)
    du = _moves(rng, 500, F)
    for kw in ({}, {} if F == 3 else {"convexify": True}):
        a, fa, ca, _, nma = _once(true, c, du, True, **kw)
        b, fb, cb, _, nmb = _once(true, c, du, False, **kw)
        np.testing.assert_array_equal(fa, fb)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-8)
        np.testing.assert_allclose(ca[~fa], cb[~fb], rtol=0, atol=1e-8)
        if F == 2:
            np.testing.assert_array_equal(nma, nmb)
    a, fa = gamma(true, c, du)
    b, fb = gamma(true, c, du, compiled=False)
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-8)
    assert fa.mean() < 0.2
    ok = ~fa
    assert np.max(tendon_residual(true, c[ok], a[ok], du[ok])) < 1e-12   # own radii
    assert np.max(rigidity_residual(true, c[ok], a[ok])) < 1e-9
    nominal, fn = gamma(hand, c, du)
    assert np.max(np.abs(nominal[ok & ~fn] - a[ok & ~fn])) > 1e-4


def test_t42_per_finger_minimum_test_compiled_equals_numpy():
    """Particles from the box prior (not equilibria), where some single solves end at
    a stationary point that is not a minimum: the compiled second-order test, with the
    per-finger springs, flags the same rows as numpy, and Gamma's re-solve agrees."""
    true = _per_finger_hand(HANDS["t42"])
    rng = np.random.default_rng(100)
    c = box_prior(true, 2000, rng)
    du = rng.uniform(-0.15, 0.15, size=(len(c), 2))
    a, fa, _, _, nma = _once(true, c, du, True)
    b, fb, _, _, nmb = _once(true, c, du, False)
    assert nma.any()
    np.testing.assert_array_equal(nma, nmb)
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-8)
    a, fa = gamma(true, c, du)
    b, fb = gamma(true, c, du, compiled=False)
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-8)


def test_per_finger_warm_start_follows_each_fingers_tendon():
    """Model O, per finger, warm started near the solution: the same solution, on
    eq. 18 with each finger's own radii."""
    true = _per_finger_hand(HANDS["model_o"])
    rng = np.random.default_rng(13)
    c = sample_grasps(true, rng, 300)
    du = _moves(rng, 300, 3)
    cold, fc, _, _, _ = _once(true, c, du, True)
    warm, fw, _, _, _ = _once(true, c, du, True,
                              x_init=cold[:, 0::2] + rng.normal(0.0, 1e-3, (300, 3)))
    ok = ~fc & ~fw
    assert ok.mean() > 0.8
    np.testing.assert_allclose(warm[ok], cold[ok], rtol=0, atol=1e-9)
    assert np.max(tendon_residual(true, c[ok], warm[ok], du[ok])) < 1e-12


@pytest.mark.parametrize("name", ["model_o", "t42"])
def test_per_finger_gamma_does_not_take_the_numpy_path(name, monkeypatch):
    """With the numpy path's solvers made to raise, Gamma of a per-finger hand (its
    continuation included) still runs, compiled; with compiled=False it raises."""
    true = _per_finger_hand(HANDS[name])
    rng = np.random.default_rng(14)
    c = sample_grasps(true, rng, 200)
    du = _moves(rng, 200, true.n_fingers)

    def numpy_path(*args, **kwargs):
        raise AssertionError("the numpy path of Gamma was taken")

    monkeypatch.setattr(motion, "_gamma_three_fingers", numpy_path)
    monkeypatch.setattr(motion, "_centres_and_derivs", numpy_path)
    c_new, failed, cs = gamma(true, c, du, with_cs=True)
    assert failed.any() and not failed.all()      # the continuation ran on some rows
    assert np.all(np.isfinite(c_new))
    if true.n_fingers == 3:
        np.testing.assert_allclose(cs, motion.trig_of(c_new), rtol=0, atol=1e-12)
    with pytest.raises(AssertionError, match="numpy path"):
        gamma(true, c, du, compiled=False)


def test_kernel_parameters_of_the_wrong_shape_are_refused():
    hand = HANDS["t42"]
    bad = hand.replace(r_p=np.full(3, float(hand.r_p)))
    c = sample_grasps(hand, np.random.default_rng(15), 4)
    with pytest.raises(ValueError, match=r"hand.r_p: expected one value or one per finger"):
        gamma(bad, c, np.zeros(2))
