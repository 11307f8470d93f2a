"""Gamma against the scipy SLSQP oracle, its constraints, and its failure handling."""

from __future__ import annotations

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.model.grasps import sample_grasps
from handcli.model.motion import energy, gamma, rigidity_residual, tendon_residual
from handcli.model.reference import gamma_reference


@pytest.fixture(params=["model_o", "t42"])
def hand(request):
    return load_hand(request.param)


def _cases(hand, seed, n=200):
    rng = np.random.default_rng(seed)
    c = sample_grasps(hand, rng, n)
    du = rng.uniform(-0.15, 0.15, size=(n, hand.n_fingers))
    return c, du


def test_gamma_agrees_with_slsqp(hand):
    """200 seeded grasps and moves: Gamma equals SLSQP's solution to 1e-6 rad.

    Near singular grasps eq. 6 has several nearby roots and a single SLSQP solve may
    land on another one than the hand follows; there the reference is SLSQP by
    continuation (the move in 20 parts), which follows the physical branch.
    """
    c, du = _cases(hand, 7)
    c_new, failed = gamma(hand, c, du)
    assert failed.mean() < 0.3
    checked = other_root = 0
    for m in np.flatnonzero(~failed):
        ref, _ = gamma_reference(hand, c[m], du[m])
        if np.max(np.abs(ref - c_new[m])) > 1e-6:
            other_root += 1
            ref, _ = gamma_reference(hand, c[m], du[m], substeps=20)
        np.testing.assert_allclose(c_new[m], ref, atol=1e-6)
        checked += 1
    assert checked >= 140
    assert other_root <= 0.05 * checked


def test_failed_steps_are_real_failures(hand):
    """Where Gamma flags a step, SLSQP finds no valid nearby solution either."""
    c, du = _cases(hand, 8)
    c_new, failed = gamma(hand, c, du)
    lo, hi = hand.limits[:, 0], hand.limits[:, 1]
    for m in np.flatnonzero(failed)[:30]:
        np.testing.assert_array_equal(c_new[m], c[m])  # failed particles keep c_prev
        ref, ok = gamma_reference(hand, c[m], du[m])
        th = ref.reshape(-1, 2)
        valid = ok and np.all((th >= lo - 1e-9) & (th <= hi + 1e-9)) and \
            np.max(np.abs(ref - c[m])) <= 0.6
        assert not valid


def test_constraints_hold(hand):
    c, du = _cases(hand, 9)
    c_new, failed = gamma(hand, c, du)
    ok = ~failed
    assert np.all(rigidity_residual(hand, c[ok], c_new[ok]) < 1e-9)
    assert np.all(tendon_residual(hand, c[ok], c_new[ok], du[ok]) < 1e-12)


def test_compiled_equals_numpy_reference(hand):
    """The numba kernels (three fingers: square Newton; two: KKT) and the numpy
    implementation of the same iteration agree on values and failure flags."""
    c, du = _cases(hand, 10, n=500)
    a, fa = gamma(hand, c, du, compiled=True)
    b, fb = gamma(hand, c, du, compiled=False)
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_t42_energy_is_stationary_minimum_on_the_constraint():
    """On the T42 the springs settle the free direction: no feasible direction lowers E."""
    from handcli.model.kinematics import fingertip_centres

    hand = load_hand("t42")
    c, du = _cases(hand, 11, n=60)
    c_new, failed = gamma(hand, c, du)
    rho = hand.r_p / hand.r_d

    def config(x):  # x = proximal angles; eq. 18 fixes the distal ones
        out = np.empty(4)
        out[0::2] = x
        out[1::2] = c_new[m, 1::2] - rho * (x - c_new[m, 0::2])
        return out

    def dist(x):
        p = fingertip_centres(hand, config(x)[None])[0]
        return np.linalg.norm(p[0] - p[1])

    def grad(fun, x, eps=1e-7):
        return np.array([(fun(x + e) - fun(x - e)) / (2 * eps) for e in np.eye(2) * eps])

    for m in np.flatnonzero(~failed):
        x0 = c_new[m, 0::2].copy()
        d0 = dist(x0)
        g = grad(dist, x0)
        t = np.array([-g[1], g[0]]) / np.linalg.norm(g)
        for s in (-2e-3, 2e-3):
            x = x0 + s * t
            for _ in range(30):  # retract onto the constraint h = 0 along its gradient
                gx = grad(dist, x)
                x = x - (dist(x) - d0) * gx / (gx @ gx)
            assert abs(dist(x) - d0) < 1e-12
            assert energy(hand, config(x)[None])[0] > energy(hand, config(x0)[None])[0]


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("name", ["model_o", "t42"])
def test_never_nan_and_flags_bad_input(compiled, name):
    hand = load_hand(name)
    c, du = _cases(hand, 12, n=50)
    c[3, 0] = np.nan
    c[4, 1] = np.inf
    du[5, -1] = np.nan
    du[6] = 5.0  # an absurd move: the grasp cannot follow it
    c_new, failed = gamma(hand, c, du, compiled=compiled)
    assert np.all(np.isfinite(c_new))
    assert failed[[3, 4, 5, 6]].all()


def test_zero_move_is_identity(hand):
    c, _ = _cases(hand, 13, n=100)
    c_new, failed = gamma(hand, c, np.zeros(hand.n_fingers))
    assert not failed.any()
    np.testing.assert_allclose(c_new, c, atol=1e-12)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_large_move_that_turns_a_joint_far_along_its_path_is_not_a_jump(model_o, compiled):
    """A 0.6 rad motor move can turn a joint by more than max_joint_step (0.6 rad) along
    a path with no jump: seeded grasps and moves whose 16-part path (each part a Gamma
    call) succeeds and turns a joint by more than that. Gamma in one call follows the
    same path to its end (the continuation checks each part for a jump, not the whole
    path); before, it flagged every one of them failed and the true particle died."""
    from handcli.model.gamma_options import DEFAULT_OPTIONS

    rng = np.random.default_rng(0)
    c = sample_grasps(model_o, rng, 1500)
    du = rng.uniform(-0.6, 0.6, (len(c), model_o.n_fingers))
    path, path_failed = c.copy(), np.zeros(len(c), dtype=bool)
    for _ in range(16):
        path, f = gamma(model_o, path, du / 16, compiled=compiled)
        path_failed |= f
    far = ~path_failed & (np.max(np.abs(path - c), axis=1) > DEFAULT_OPTIONS.max_joint_step)
    assert far.sum() >= 20
    c_new, failed = gamma(model_o, c[far], du[far], compiled=compiled)
    assert np.mean(failed) <= 0.1, failed.sum()
    np.testing.assert_allclose(c_new[~failed], path[far][~failed], atol=1e-6)


def test_a_two_finger_move_follows_its_path():
    """Seeded T42 grasps of the thin cuboid with moves of up to 0.6 rad: Gamma ends where
    the move's path ends (the move in 32 parts, each a Gamma call), as the hand does when
    the motor turns. One solve of the whole move (path_part 0) lands elsewhere, on
    another minimum of the energy, for some of them."""
    import dataclasses

    from handcli.model.gamma_options import DEFAULT_OPTIONS
    from handcli.sim.objects import get_object

    hand = load_hand("t42")
    rng = np.random.default_rng(1)
    c = sample_grasps(hand, rng, 1500, width=get_object("TC", "t42").grasp_width)
    du = rng.uniform(-0.6, 0.6, (len(c), 2))
    path, path_failed = c.copy(), np.zeros(len(c), dtype=bool)
    for _ in range(32):
        path, f = gamma(hand, path, du / 32)
        path_failed |= f
    c_new, failed = gamma(hand, c, du)
    one, one_failed = gamma(hand, c, du, dataclasses.replace(DEFAULT_OPTIONS, path_part=0.0))
    both = ~path_failed & ~failed
    assert both.sum() > 1000
    np.testing.assert_allclose(c_new[both], path[both], atol=1e-4)
    elsewhere = ~path_failed & ~one_failed & (np.max(np.abs(one - path), axis=1) > 1e-3)
    assert elsewhere.sum() >= 3
