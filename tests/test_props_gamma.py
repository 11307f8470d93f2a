"""Property tests of Gamma (eq. 7, 15-18) on both shipped hands, with hypothesis.

Every example draws a seed (for a numpy Generator: grasps from ``sample_grasps``,
moves uniform in +-amplitude) and an amplitude; hypothesis runs derandomized with no
example database, so the examples are the same on every run. The oracles are
independent of the solver in :mod:`handcli.model.motion` (which eliminates the tendon
equations and works on the proximal angles only): contacts from
:mod:`handcli.model.kinematics`, the optimality conditions of eq. 17 in all 2F joint
angles from :mod:`handcli.model.optimality` (KKT by least squares; reduced Hessian of
the Lagrangian on the constraints' tangent space, second derivatives by central
differences of the analytic contact Jacobians), and scipy SLSQP
(:mod:`handcli.model.reference`).

For the Model O eq. 17 is square (6 joint angles, 3 tendon and 3 rigidity equations):
at a regular solution the tangent space is {0} and both optimality conditions hold
trivially (every isolated root of the constraints is a strict constrained minimum);
for the T42 (4 angles, 2 + 1 equations) the tangent space is a line and the
second-order check has content.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handcli.description import load_hand
from handcli.estimation.priors import box_prior
from handcli.model.grasps import sample_grasps
from handcli.model.hand import HandModel
from handcli.model.kinematics import contacts
from handcli.model.motion import DEFAULT_OPTIONS, energy, gamma
from handcli.model.optimality import constraint_jacobian, optimality, rigidity_and_jacobian
from handcli.model.reference import gamma_reference

HANDS = {name: load_hand(name) for name in ("model_o", "t42")}


def _settings(n: int) -> settings:
    return settings(derandomize=True, database=None, deadline=None, max_examples=n,
                    suppress_health_check=[HealthCheck.too_slow])


seeds = st.integers(0, 2**32 - 1)
# log-uniform from 1e-6 to 0.15 rad of motor shaft: tiny moves as well as large ones
amplitudes = st.floats(-6.0, np.log10(0.15)).map(lambda e: 10.0**e)
hand_names = st.sampled_from(sorted(HANDS))


def _cases(hand: HandModel, seed: int, amplitude: float, n: int) -> tuple:
    rng = np.random.default_rng(seed)
    c = sample_grasps(hand, rng, n)
    du = rng.uniform(-amplitude, amplitude, size=(n, hand.n_fingers))
    return c, du


def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n, k=1)


def _contact_distances(hand: HandModel, c: np.ndarray) -> np.ndarray:
    """All pairwise distances of the grasp contacts (eq. 5 order), (M, N(N-1)/2), m."""
    p = contacts(hand, c)
    a, b = _pairs(hand.n_contacts)
    return np.linalg.norm(p[:, a] - p[:, b], axis=-1)


@_settings(12)
@given(name=hand_names, seed=seeds, amplitude=amplitudes)
def test_gamma_solves_eq17(name, seed, amplitude):
    """Unflagged particles: the contacts move rigidly (eq. 6, every contact pair,
    the T42's virtual contacts included), eq. 18 holds per finger, and the result is
    a constrained minimum of the spring energy (KKT by least squares, reduced Hessian
    positive). Flagged ones keep c_prev. Never NaN."""
    hand = HANDS[name]
    c, du = _cases(hand, seed, amplitude, 24)
    c_new, failed = gamma(hand, c, du)
    assert np.all(np.isfinite(c_new))
    np.testing.assert_array_equal(c_new[failed], c[failed])
    ok = ~failed
    assert ok.sum() >= 12
    c0, c1, u = c[ok], c_new[ok], du[ok]
    assert np.max(np.abs(_contact_distances(hand, c1) - _contact_distances(hand, c0))) < 1e-9
    dc = c1 - c0
    tendon = hand.r_p * dc[:, 0::2] + hand.r_d * dc[:, 1::2] - hand.r_m * u
    assert np.max(np.abs(tendon)) < 1e-12
    kkt, curvature = optimality(hand, c1)
    assert np.max(kkt) < 1e-8, kkt.max()
    assert np.all(curvature > 0), curvature.min()


@_settings(10)
@given(name=hand_names, seed=seeds, amplitude=amplitudes)
def test_batched_equals_per_particle(name, seed, amplitude):
    """A particle's result does not depend on the batch it is solved in (values and
    flags, to the bit), the continuation re-solves included."""
    hand = HANDS[name]
    c, du = _cases(hand, seed, amplitude, 16)
    du[:4] *= 3.0                        # a few larger moves, some of them re-solved
    c_new, failed = gamma(hand, c, du)
    for m in range(len(c)):
        one, f = gamma(hand, c[m : m + 1], du[m : m + 1])
        np.testing.assert_array_equal(one[0], c_new[m])
        assert f[0] == failed[m]


@_settings(8)
@given(name=hand_names, seed=seeds, amplitude=amplitudes)
def test_gamma_agrees_with_slsqp(name, seed, amplitude):
    """Where both succeed, Gamma equals scipy SLSQP's minimiser of eq. 17 to 1e-6 rad.

    A single SLSQP solve may land on another root of eq. 6 than the hand follows near
    a singular grasp; then the reference is SLSQP by continuation (20 parts), which
    follows the physical branch."""
    hand = HANDS[name]
    c, du = _cases(hand, seed, amplitude, 3)
    c_new, failed = gamma(hand, c, du)
    lo, hi = hand.limits[:, 0], hand.limits[:, 1]
    for m in np.flatnonzero(~failed):
        ref, ok = gamma_reference(hand, c[m], du[m])
        th = ref.reshape(-1, 2)
        if not (ok and np.all((th >= lo - 1e-9) & (th <= hi + 1e-9))):
            continue
        if np.max(np.abs(ref - c_new[m])) > 1e-6:
            ref, ok = gamma_reference(hand, c[m], du[m], substeps=20)
        np.testing.assert_allclose(c_new[m], ref, atol=1e-6)


@_settings(10)
@given(name=hand_names, seed=seeds, data=st.data())
def test_bad_input_is_flagged_never_nan(name, seed, data):
    """Non-finite configurations or moves, and moves no grasp can follow, come back
    flagged with finite values (c_prev, zeros where c_prev was not finite)."""
    hand = HANDS[name]
    c, du = _cases(hand, seed, 0.1, 12)
    F = hand.n_fingers
    bad_c = data.draw(st.sets(st.integers(0, 11), max_size=3))
    bad_u = data.draw(st.sets(st.integers(0, 11), max_size=3))
    value = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    for m in bad_c:
        c[m, data.draw(st.integers(0, 2 * F - 1))] = value
    for m in bad_u:
        du[m, data.draw(st.integers(0, F - 1))] = value
    huge = data.draw(st.integers(0, 11))
    # (a sign drawn as sign(x + 0.5) was 0 at x = -0.5: no move, nothing to flag)
    du[huge] = data.draw(st.floats(4.0, 50.0)) * data.draw(st.sampled_from([1.0, -1.0]))
    for compiled in (True, False):
        c_new, failed = gamma(hand, c, du, compiled=compiled)
        assert np.all(np.isfinite(c_new))
        assert failed[sorted(bad_c | bad_u | {huge})].all()
        np.testing.assert_array_equal(c_new[failed], np.where(np.isfinite(c[failed]),
                                                              c[failed], 0.0))


# --- the T42's Gamma must return minima, not other stationary points -------------------
# Seeded cases where a single Newton solve on the KKT system of eq. 17 (and the move in
# 8 substeps too, for some) converged to a stationary point that is not a minimum (an
# energy maximum along the constraint: reduced Hessian -9.3, -19.5, -4.5, -57.5 N m/rad^2),
# from grasps that are minima, with moves below 0.3 rad. SLSQP from c_prev, in one
# solve or in 20 parts, finds the minimum the hand follows.
T42_NON_MINIMA = [
    ([0.36688560294352257, 0.5856087653863047, 0.3974795175019158, 0.6890447882952097],
     [0.05905456309196394, 0.06507519236026088]),
    ([0.4454565599912293, 0.4174899346906226, 0.5017049164785237, 0.4613738813601851],
     [-0.12627885455640897, -0.05016219526572044]),
    ([0.39543533705944367, 0.6444342988159388, 0.3486878040801158, 0.5777468685978715],
     [0.2277013056551686, 0.11988089565234394]),
    ([0.40650977748656864, 0.7042245382087808, 0.3171140431821405, 0.5651697575911563],
     [0.21298920439441132, 0.27520411001519135]),
]


@pytest.mark.parametrize("compiled", [True, False])
def test_t42_known_non_minima_reach_the_minimum(compiled):
    hand = HANDS["t42"]
    c = np.array([case[0] for case in T42_NON_MINIMA])
    du = np.array([case[1] for case in T42_NON_MINIMA])
    _, curvature_prev = optimality(hand, c)
    assert np.all(curvature_prev > 0)                   # they start at minima
    c_new, failed = gamma(hand, c, du, compiled=compiled)
    assert not failed.any()
    kkt, curvature = optimality(hand, c_new)
    assert np.all(kkt < 1e-8) and np.all(curvature > 0), curvature
    for m in range(len(c)):
        ref, ok = gamma_reference(hand, c[m], du[m])
        assert ok
        np.testing.assert_allclose(c_new[m], ref, atol=1e-6)


def test_t42_unflagged_particles_are_minima_from_the_prior_on():
    """The filter's situation: 10,000 particles from the box prior (not equilibria)
    take a move, then the ones that came back take another: every particle Gamma does
    not flag is a constrained minimum, after the first move and after the second."""
    hand = HANDS["t42"]
    rng = np.random.default_rng(100)
    c = box_prior(hand, 10_000, rng)
    for _ in range(2):
        du = rng.uniform(-0.15, 0.15, size=(len(c), 2))
        c_new, failed = gamma(hand, c, du)
        kkt, curvature = optimality(hand, c_new[~failed])
        assert np.max(kkt) < 1e-7
        assert np.sum(curvature <= 0) == 0, np.sort(curvature)[:5]
        c = c_new[~failed]


def _retract(hand: HandModel, c: np.ndarray, c_ref: np.ndarray) -> np.ndarray:
    """Move c (2F,) back onto the constraints of eq. 17 through c_ref (same tendon
    lengths, same contact distances) by Gauss-Newton with minimum-norm corrections."""
    d_ref = rigidity_and_jacobian(hand, c_ref[None])[0][0]
    for _ in range(20):
        J = constraint_jacobian(hand, c[None])[0]
        d = rigidity_and_jacobian(hand, c[None])[0][0]
        dc = c - c_ref
        r = np.concatenate([hand.r_p * dc[0::2] + hand.r_d * dc[1::2], d - d_ref])
        c = c - np.linalg.lstsq(J, r, rcond=None)[0]
    return c


def test_the_optimality_oracle_is_the_energy_curvature_along_the_constraint():
    """The reduced Hessian of :func:`optimality` is d2E/ds2 along the T42's constraint
    curve at unit speed (second differences of E at retracted points, s = 3e-5), at
    minima and at the energy maxima Gamma converged to before the second-order test;
    the Model O's square problem has no tangent direction."""
    hand = HANDS["t42"]
    c = np.array([case[0] for case in T42_NON_MINIMA])
    du = np.array([case[1] for case in T42_NON_MINIMA])
    # one solve of the whole move (path_part 0: two of the moves are above 0.15 rad,
    # and followed along their path they reach the minimum)
    maxima, failed = gamma(hand, c, du, dataclasses.replace(DEFAULT_OPTIONS,
                                                            check_minimum=False,
                                                            path_part=0.0))
    assert not failed.any()
    points = np.concatenate([c, maxima])
    kkt, curvature = optimality(hand, points)
    assert np.all(kkt < 1e-9)
    assert np.all(curvature[:4] > 0) and np.all(curvature[4:] < 0)
    s = 3e-5
    for m, c0 in enumerate(points):
        J = constraint_jacobian(hand, c0[None])[0]
        z = np.linalg.svd(J)[2][-1]                    # the unit tangent
        e = [energy(hand, _retract(hand, c0 + t * z, c0)[None])[0] for t in (-s, 0.0, s)]
        second = (e[0] - 2 * e[1] + e[2]) / s**2
        assert abs(second - curvature[m]) < 1e-4 * max(1.0, abs(curvature[m]))
    mo = HANDS["model_o"]
    c_mo, _ = _cases(mo, 3, 0.1, 8)
    kkt, curvature = optimality(mo, c_mo)
    assert np.all(np.isinf(curvature)) and np.all(kkt < 1e-12)
