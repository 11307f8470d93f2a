"""Gamma of several hands in one batch (handcli.model.motion.gamma_hands) and the
per-hand cache of the compiled kernels' inputs.

Oracle: :func:`handcli.model.motion.gamma` of each hand on its own rows, concatenated;
the batched call must give the same result to the bit (every row of the compiled loop
depends on that row's inputs and its hand's parameters only), through the first solve,
the continuation of the rows that need it and (two fingers) the re-solve to a minimum.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from handcli import _jit
from handcli.description import load_hand
from handcli.errors import InputError
from handcli.estimation.priors import box_prior
from handcli.estimation.refine import hand_with, model_parameters
from handcli.model import _kernels, motion
from handcli.model.grasps import sample_grasps
from handcli.model.hand import HandModel
from handcli.model.motion import HandRows, gamma, gamma_hands

HANDS = {name: load_hand(name) for name in ("model_o", "t42")}


def _one_at_a_time(hands, counts, c, du):
    """gamma of each hand on its rows, stacked (du: (F,) for all, or (M, F))."""
    outs, fails, a = [], [], 0
    for h, n in zip(hands, counts, strict=True):
        if n:
            out, failed = gamma(h, c[a : a + n], du if np.ndim(du) == 1 else du[a : a + n])
            outs.append(out)
            fails.append(failed)
        a += n
    return np.concatenate(outs), np.concatenate(fails)


def _parameter_hands(hand, rng, n, per_finger):
    """The hand and n others moved along the refinement's parameters (pulley ratios,
    contact points, two fingers' springs) by a few per cent of their priors."""
    std = model_parameters(hand, per_finger=per_finger)[1]
    return [hand] + [hand_with(hand, rng.normal(0.0, 1.0, len(std)) * std)
                     for _ in range(n)]


class _Counts:
    """How often the continuation and the re-solve to a minimum ran."""

    def __init__(self, monkeypatch):
        self.unchecked = 0
        self.minimum = 0
        unchecked, minimum = motion._unchecked, motion._continue_to_minimum

        def count_unchecked(options):
            self.unchecked += 1
            return unchecked(options)

        def count_minimum(*a, **k):
            self.minimum += 1
            return minimum(*a, **k)

        monkeypatch.setattr(motion, "_unchecked", count_unchecked)
        monkeypatch.setattr(motion, "_continue_to_minimum", count_minimum)


@pytest.mark.parametrize("name", ["model_o", "t42"])
@pytest.mark.parametrize("per_finger", [False, True])
def test_batch_of_hands_equals_each_hand_alone(name, per_finger, monkeypatch):
    """Hands along the refinement's parameters, row counts 0-5, moves for all rows and
    per row from 0.01 to 0.6 rad: the batch equals each hand alone to the bit, and the
    continuation ran on the way."""
    hand = HANDS[name]
    rng = np.random.default_rng(5 + per_finger)
    hands = _parameter_hands(hand, rng, 6, per_finger)
    counts = [5, 1, 0, 3, 1, 2, 4]
    rows = HandRows(hands, counts)
    M, F = sum(counts), hand.n_fingers
    seen = _Counts(monkeypatch)
    c = sample_grasps(hand, rng, M)
    failed_rows = 0
    for trial in range(120):
        amp = rng.uniform(0.01, 0.6)
        du = rng.uniform(-amp, amp, F if trial % 2 else (M, F))
        got, got_failed = gamma_hands(rows, c, du)
        want, want_failed = _one_at_a_time(hands, counts, c, du)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(got_failed, want_failed)
        failed_rows += int(got_failed.sum())
        c = np.where(got_failed[:, None], sample_grasps(hand, rng, M), got)
    assert seen.unchecked > 0
    assert failed_rows > 0


# grasps (minima) and moves whose single solve ends at a stationary point that is not
# a minimum, on the T42 as loaded (two of tests/test_props_gamma.py's T42_NON_MINIMA)
T42_NON_MINIMA = [
    ([0.36688560294352257, 0.5856087653863047, 0.3974795175019158, 0.6890447882952097],
     [0.05905456309196394, 0.06507519236026088]),
    ([0.39543533705944367, 0.6444342988159388, 0.3486878040801158, 0.5777468685978715],
     [0.2277013056551686, 0.11988089565234394]),
]


@pytest.mark.parametrize("per_finger", [False, True])
def test_t42_rows_solved_again_to_a_minimum_as_each_hand_alone(per_finger, monkeypatch):
    """T42: rows whose solve ends at a stationary point that is not a minimum (known
    cases on the loaded hand, and particles from the box prior, not equilibria, on
    hands along the parameters), solved again in parts: the batch equals each hand
    alone, and that re-solve ran."""
    hand = HANDS["t42"]
    rng = np.random.default_rng(100 + per_finger)
    hands = _parameter_hands(hand, rng, 3, per_finger)
    counts = [len(T42_NON_MINIMA) + 200, 300, 0, 400]
    seen = _Counts(monkeypatch)
    n_box = sum(counts) - len(T42_NON_MINIMA)
    c = np.concatenate([[k[0] for k in T42_NON_MINIMA], box_prior(hand, n_box, rng)])
    du = np.concatenate([[k[1] for k in T42_NON_MINIMA],
                         rng.uniform(-0.15, 0.15, size=(n_box, 2))])
    got = gamma_hands(HandRows(hands, counts), c, du)
    want = _one_at_a_time(hands, counts, c, du)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert seen.minimum > 0
    assert not got[1][: len(T42_NON_MINIMA)].any()


def test_large_groups_split_over_threads_as_each_hand_alone():
    """Groups of at least PARALLEL_MIN rows run split over the threads, each range from
    its own first row (run_rows' start): still each hand's own result."""
    hand = HANDS["model_o"]
    rng = np.random.default_rng(2)
    hands = _parameter_hands(hand, rng, 2, True)
    counts = [_jit.PARALLEL_MIN + 17, 3, _jit.PARALLEL_MIN + 101]
    c = sample_grasps(hand, rng, sum(counts))
    du = rng.uniform(-0.3, 0.3, (sum(counts), 3))
    got = gamma_hands(HandRows(hands, counts), c, du)
    want = _one_at_a_time(hands, counts, c, du)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


def test_every_numeric_field_of_the_hand_reaches_the_batch():
    """Each float field of HandModel moved on its own (the batch's other hands as
    loaded): gamma_hands still equals gamma of each hand. A field that gamma reads,
    e.g. one that scales the move, but the batched path does not, fails here."""
    hand = HANDS["model_o"]
    rng = np.random.default_rng(9)
    c = sample_grasps(hand, rng, 6)
    du = rng.uniform(-0.25, 0.25, 3)
    moved = 0
    for f in dataclasses.fields(HandModel):
        v = getattr(hand, f.name)
        if isinstance(v, float) and math.isfinite(v):
            new = v * 1.03 + 1e-4
        elif isinstance(v, np.ndarray) and v.dtype == np.float64:
            new = v + rng.normal(0.0, 1e-3, v.shape)
        else:
            continue
        other = hand.replace(**{f.name: new})
        hands, counts = [hand, other, hand], [2, 3, 1]
        got = gamma_hands(HandRows(hands, counts), c, du)
        want = _one_at_a_time(hands, counts, c, du)
        np.testing.assert_array_equal(got[0], want[0], err_msg=f.name)
        np.testing.assert_array_equal(got[1], want[1], err_msg=f.name)
        moved += 1
    assert moved >= 10


def test_elastic_hands_are_solved_one_hand_at_a_time():
    """A hand with an elastic tendon in the batch: every hand through gamma, the
    result still each hand's own."""
    hand = HANDS["model_o"]
    elastic = hand.replace(tendon_stiffness=2000.0)
    rng = np.random.default_rng(4)
    hands, counts = [hand, elastic], [3, 2]
    rows = HandRows(hands, counts)
    assert not rows.batched
    c = sample_grasps(hand, rng, 5)
    du = np.array([0.05, -0.02, 0.04])
    got = gamma_hands(rows, c, du)
    want = _one_at_a_time(hands, counts, c, du)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


def test_bad_rows_are_refused():
    hand = HANDS["model_o"]
    with pytest.raises(InputError, match="counts"):
        HandRows([hand, hand], [1])
    with pytest.raises(InputError, match="fingers"):
        HandRows([hand, HANDS["t42"]], [1, 1])
    with pytest.raises(InputError, match="c_prev"):
        gamma_hands(HandRows([hand], [2]), np.zeros((3, 6)), np.zeros(3))


def test_one_range_of_the_kernel_is_the_whole_batch():
    """gamma3_ranges with one range over every row is gamma3."""
    hand = HANDS["model_o"]
    rng = np.random.default_rng(1)
    c = sample_grasps(hand, rng, 40)
    du = rng.uniform(-0.2, 0.2, (40, 3))
    args = motion._kernel_args(hand, motion.DEFAULT_OPTIONS)
    whole = _kernels.gamma3(c, du, *args, motion._NO_INIT)
    ranged = _kernels.gamma3_ranges(c, du, [(0, 40, args)], motion._NO_INIT)
    for a, b in zip(whole, ranged, strict=True):
        np.testing.assert_array_equal(a, b)


# the per-hand cache of the kernels' inputs

def _fresh(hand: HandModel) -> HandModel:
    """A new object with the same fields (no cache of its own yet)."""
    return dataclasses.replace(hand)


@pytest.mark.parametrize("name", ["model_o", "t42"])
def test_a_replaced_hand_gets_its_own_kernel_inputs(name):
    """After gamma of a hand, gamma of hand.replace(r_m=...) is that of a hand never
    used before with those values; and the first hand's result is unchanged."""
    hand = _fresh(HANDS[name])
    rng = np.random.default_rng(3)
    c = sample_grasps(hand, rng, 20)
    du = rng.uniform(-0.2, 0.2, hand.n_fingers)
    before = gamma(hand, c, du)[0]
    other = hand.replace(r_m=hand.r_m * 1.1)
    got = gamma(other, c, du)[0]
    want = gamma(_fresh(other), c, du)[0]
    np.testing.assert_array_equal(got, want)
    assert not np.array_equal(got, before)
    np.testing.assert_array_equal(gamma(hand, c, du)[0], before)


def test_a_field_set_behind_the_frozen_dataclass_is_seen():
    """object.__setattr__ of a field after a call, or an in-place change of a
    per-finger array, reaches the next call (the cache is checked against the fields
    it was made from)."""
    hand = _fresh(HANDS["model_o"])
    rng = np.random.default_rng(6)
    c = sample_grasps(hand, rng, 10)
    du = rng.uniform(-0.2, 0.2, 3)
    gamma(hand, c, du)
    object.__setattr__(hand, "r_m", hand.r_m * 1.1)
    np.testing.assert_array_equal(gamma(hand, c, du)[0],
                                  gamma(_fresh(hand), c, du)[0])
    per = _fresh(HANDS["model_o"]).replace(r_p=np.full(3, HANDS["model_o"].r_p))
    gamma(per, c, du)
    per.r_p[1] *= 0.97
    np.testing.assert_array_equal(gamma(per, c, du)[0],
                                  gamma(per.replace(r_p=per.r_p.copy()), c, du)[0])


def test_a_bad_per_finger_parameter_is_refused_on_every_call():
    hand = HANDS["model_o"].replace(r_m=np.ones(2) * HANDS["model_o"].r_m)
    c = sample_grasps(HANDS["model_o"], np.random.default_rng(0), 2)
    for _ in range(2):
        with pytest.raises(InputError, match=r"hand\.r_m"):
            gamma(hand, c, np.zeros(3))
