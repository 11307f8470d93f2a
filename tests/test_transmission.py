"""The tendon's take-up per move (``HandModel.transmission``) and the model-error term of
the likelihood: Gamma's invariant, the filter and the refinement recovering a known
take-up, and the likelihood's noise against the formula written out here."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.errors import InputError
from handcli.estimation.filter import FilterSettings, ParticleFilter, transmission_prior_std
from handcli.estimation.hand_model import KAPPA_PRIOR_MOVE
from handcli.estimation.likelihood import Observation, effective_sigmas
from handcli.estimation.refine import History, refine
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.motion import gamma
from handcli.model.se3 import inv, rotvec_from_matrix
from handcli.run.config import load_config
from handcli.run.online import estimate_online
from handcli.run.recorder import NullRecorder
from handcli.sim.world import SimWorld

IDEALISED = "tests/idealised_world.yaml"


def _grasp(hand_name: str, seed: int = 0) -> tuple:
    hand = load_hand(hand_name)
    world = SimWorld(hand, "C" if hand.n_fingers == 3 else "MC", seed=seed,
                     mismatch=load_config(IDEALISED).world.mismatch)
    return hand, world


@pytest.mark.parametrize("hand_name", ["model_o", "t42"])
def test_gamma_takes_up_the_transmission_share_of_the_move(hand_name: str) -> None:
    """Eq. 18 with a stretching tendon: each finger's tendon length r_p th_p + r_d th_d
    changes by transmission * r_m du, and Gamma of the hand with transmission g is
    Gamma of the move g du on the inextensible hand."""
    hand, world = _grasp(hand_name)
    c = world.truth()[None]
    du = np.full((1, hand.n_fingers), 0.08)
    g = 0.6
    slack_hand = hand.replace(transmission=g)
    new, failed = gamma(slack_hand, c, du)
    assert not failed.any()
    dl = hand.r_p * (new - c)[:, 0::2] + hand.r_d * (new - c)[:, 1::2]
    np.testing.assert_allclose(dl, g * hand.r_m * du, atol=1e-9)
    same, _ = gamma(hand, c, g * du)
    np.testing.assert_array_equal(new, same)
    # and the move is really smaller than the inextensible hand's
    full, _ = gamma(hand, c, du)
    assert np.max(np.abs(full - c)) > np.max(np.abs(new - c)) * 1.3


def _world_with_transmission(seed: int, g: float) -> tuple:
    cfg = load_config(IDEALISED)
    hand = load_hand("model_o")
    world = SimWorld(hand, "C", seed=seed, mismatch=cfg.world.mismatch)
    world.true_hand = world.true_hand.replace(transmission=g)  # the tendon stretches
    return cfg, hand, world


@pytest.mark.parametrize("seed", [0, 1])
def test_the_filter_recovers_the_take_up_of_a_tendon_that_stretches(seed: int) -> None:
    """A world whose tendons take up 0.6 of each move: the filter told the tendon is
    inextensible does not converge to the truth (its status says so); with the take-up
    in its state (log-uniform prior 0.3-1.2) it converges, the joints within 2 reported
    std of the truth and the take-up within 3 std of its log."""
    g = 0.6
    cfg, hand, world = _world_with_transmission(seed, g)
    plain = estimate_online(world, cfg.filter_for(hand), np.random.default_rng(seed),
                            NullRecorder(), twiddle=cfg.twiddle, estimation=cfg.estimation)
    assert plain.status != "converged" or plain.max_abs_error_rad > 0.1
    assert plain.transmission is None
    cfg, hand, world = _world_with_transmission(seed, g)
    s = dataclasses.replace(cfg.filter_for(hand), transmission_min=0.3, transmission_max=1.2)
    res = estimate_online(world, s, np.random.default_rng(seed), NullRecorder(),
                          twiddle=cfg.twiddle, estimation=cfg.estimation)
    assert res.status == "converged"
    assert np.all(np.abs(res.mean - res.truth) <= 2 * res.std)
    value, log_std = res.transmission
    assert 0 < log_std < 0.2
    assert abs(np.log(value / g)) <= 3 * log_std
    assert res.hand.transmission == pytest.approx(value)
    assert res.to_json()["transmission"]["value"] == pytest.approx(value)


def test_the_refinement_fits_the_take_up_of_a_known_history() -> None:
    """A noise-free history made with take-up 0.7 from a known c_0: the refinement that
    starts from take-up 1 with a wide prior on its log finds 0.7 and the true c_T."""
    hand, world = _grasp("model_o", seed=2)
    true_hand = hand.replace(transmission=0.7)
    rng = np.random.default_rng(3)
    c0 = world.truth()
    psi = inv(grasp_frames_of(hand, c0[None])[0]) @ world.pom_in_hand
    initial = Observation(grasp_frames_of(hand, c0[None])[0] @ psi, 10)
    du_list, obs, c = [], [], c0[None]
    for _ in range(8):
        du = rng.uniform(-0.1, 0.1, hand.n_fingers)
        c_new, failed = gamma(true_hand, c, du)
        if failed.any():
            continue
        c = c_new
        du_list.append(du)
        obs.append(Observation(grasp_frames_of(hand, c)[0] @ psi, 10))
    hist = History(initial, du_list, obs)
    fit = refine(hand, hist, c[0] + 0.01, 0.0005, 0.01, transmission_prior=1.0)
    assert fit.ok
    value, log_std = fit.transmission()
    # noise-free data; the wide prior about 1 pulls the log by a small fraction of its std
    assert value == pytest.approx(0.7, rel=5e-3)
    assert abs(np.log(value / 0.7)) <= log_std
    assert np.all(np.abs(fit.c - c[0]) <= 3 * fit.std)
    assert np.max(np.abs(fit.c - c[0])) < 3e-3
    # without the take-up in the fit, the same history costs far more than its noise
    plain = refine(hand, hist, c[0] + 0.01, 0.0005, 0.01)
    assert plain.cost_per_residual > 100 * max(fit.cost_per_residual, 1e-6)
    assert plain.transmission() is None


def test_the_transmission_prior_is_checked_and_its_std_is_the_log_uniform_one() -> None:
    with pytest.raises(InputError, match="transmission_min: expected at most"):
        FilterSettings(transmission_min=0.9, transmission_max=0.5).validate()
    s = FilterSettings(transmission_min=0.25, transmission_max=1.0)
    u = np.random.default_rng(0).uniform(np.log(0.25), np.log(1.0), 200_000)
    assert transmission_prior_std(s) == pytest.approx(np.std(u), rel=1e-2)
    hand = load_hand("t42")
    pf = ParticleFilter(hand, FilterSettings(n_particles=500, prior="box",
                                             transmission_min=0.25, transmission_max=1.0),
                        np.random.default_rng(0))
    g = np.exp(pf.log_transmission)
    assert pf.estimates_transmission and g.min() >= 0.25 and g.max() <= 1.0
    assert pf.mean().shape == (hand.d_c,) and pf.std().shape == (hand.d_c,)
    off = ParticleFilter(hand, FilterSettings(n_particles=500, prior="box"),
                         np.random.default_rng(0))
    assert not off.estimates_transmission and off.log_transmission is None


def test_the_model_error_term_widens_the_likelihood_by_the_move() -> None:
    """With model_error_p, model_error_r the residual's std is the tag noise and the
    model's error on the move since the anchor in quadrature; the log-likelihood of a
    prediction is the Gaussian of eq. 11 with those sigmas."""
    hand, world = _grasp("model_o")
    s = FilterSettings(n_particles=50, prior="box", model_error_p=0.3, model_error_r=0.2)
    pf = ParticleFilter(hand, s, np.random.default_rng(0))
    a = world.pom_in_hand
    pf.observe_initial(Observation(a, 4))
    moved = a.copy()
    moved[:3, 3] += [0.002, -0.001, 0.0005]
    turn = np.array([[1, 0, 0], [0, np.cos(0.03), -np.sin(0.03)],
                     [0, np.sin(0.03), np.cos(0.03)]])
    moved[:3, :3] = moved[:3, :3] @ turn
    obs = Observation(moved, 6)
    sp0, sr0 = effective_sigmas(s.sigma_p, s.sigma_r, 6, 4)
    dp = np.linalg.norm(moved[:3, 3] - a[:3, 3])
    dr = np.linalg.norm(rotvec_from_matrix(a[:3, :3].T @ moved[:3, :3]))
    sp = np.sqrt(sp0**2 + (0.3 * dp) ** 2)
    sr = np.sqrt(sr0**2 + (0.2 * dr) ** 2)
    assert pf.model._sigmas(obs) == pytest.approx((sp, sr), rel=1e-12)
    state = pf.smc.state
    ll = pf.model.log_likelihood(state, state, obs)
    pred = state["G"] @ np.linalg.inv(state["anchor_G"]) @ a
    e_p = np.linalg.norm(pred[:, :3, 3] - moved[:3, 3], axis=1)
    e_r = np.linalg.norm(rotvec_from_matrix(
        np.swapaxes(moved[:3, :3], -1, -2)[None] @ pred[:, :3, :3]), axis=1)
    np.testing.assert_allclose(ll, -0.5 * (e_p**2 / sp**2 + e_r**2 / sr**2), rtol=1e-9)


def test_the_learned_model_error_is_the_innovation_beyond_spread_and_noise() -> None:
    """Every particle at one configuration (no spread), no move, and an observation
    displaced by t from the anchor: the innovation's excess is |t|^2 - 3 sigma^2 in
    position and nothing in rotation; once the observation is accepted, kappa_p^2 is
    that excess over the prior's weight plus |t|^2, kappa_r stays at its prior 0."""
    hand, world = _grasp("model_o")
    s = FilterSettings(n_particles=20, prior="box", model_error_learn=True)
    c = np.repeat(world.truth()[None], 20, axis=0)
    pf = ParticleFilter(hand, s, np.random.default_rng(0), particles=c)
    a = world.pom_in_hand
    pf.observe_initial(Observation(a, 4))
    moved = a.copy()
    t = np.array([0.002, -0.001, 0.0005])
    moved[:3, 3] += t
    obs = Observation(moved, 6)
    model = pf.model
    assert model.model_error() == (0.0, 0.0)
    state = pf.smc.state
    model.innovation(state, state, np.arange(20), obs)
    assert model.innovations == (0.0, 0.0, 0.0, 0.0)       # pending until accepted
    model.accept(state, obs)
    sp0, _ = effective_sigmas(s.sigma_p, s.sigma_r, 6, 4)
    excess = t @ t - 3 * sp0**2
    ep, er, mp, mr = model.innovations
    assert ep == pytest.approx(excess, rel=1e-9) and er == 0.0
    assert mp == pytest.approx(t @ t, rel=1e-12) and mr == pytest.approx(0.0, abs=1e-20)
    kp, kr = model.model_error()
    assert kp == pytest.approx(np.sqrt(excess / (KAPPA_PRIOR_MOVE[0] + t @ t)), rel=1e-9)
    assert kr == 0.0


def test_the_learned_model_error_grows_where_the_model_is_wrong() -> None:
    """Online in a world whose tendon takes up 0.6 of each move, with the filter told an
    inextensible tendon: the learned model error is several times the one learned
    where the tendon is as described (the idealised world), and it is reported. At most
    12 moves: the term is learned from the first ones."""
    out = []
    for g in (1.0, 0.6):
        cfg, hand, world = _world_with_transmission(0, g)
        s = dataclasses.replace(cfg.filter_for(hand), model_error_learn=True)
        res = estimate_online(world, s, np.random.default_rng(0), NullRecorder(),
                              twiddle=dataclasses.replace(cfg.twiddle, max_steps=12),
                              estimation=cfg.estimation)
        assert res.to_json()["model_error"]["position_per_m"] == res.model_error[0]
        out.append(res.model_error)
    assert out[1][0] > 3 * out[0][0] and out[1][0] > 0.1


def test_the_tendon_prior_with_a_stretch_band_holds_a_stretched_tendon() -> None:
    """A grasp whose tendons are stretched 3 mm at the start (the motor pays out 3 mm
    more than the joints take up): eq. 16's band (0.05 rad) leaves the truth 0.4 rad of
    distal angle outside; widened on the stretched side by 5 mm, the prior's particles
    reach it. The refinement's tendon rows are 0 inside the band and the plain
    residual beyond it."""
    from handcli.estimation.priors import tendon_prior
    from handcli.estimation.refine import _tendon_rows

    hand, world = _grasp("model_o")
    c = world.truth()
    s0 = 0.003
    u = (hand.r_p * c[0::2] + hand.r_d * c[1::2] + s0) / hand.r_m
    truth_res = (hand.r_p * c[0::2] + hand.r_d * c[1::2] - hand.r_m * u) / hand.r_d
    for stretch, reaches in ((0.0, False), (0.005, True)):
        p = tendon_prior(hand, 4000, np.random.default_rng(0), u, 0.05, stretch_max=stretch)
        res = (hand.r_p * p[:, 0::2] + hand.r_d * p[:, 1::2] - hand.r_m * u) / hand.r_d
        near = np.abs(res - truth_res) < 0.05                           # (n, F)
        assert near.mean(axis=0).min() > 0.02 if reaches else not near.any()
    rows = _tendon_rows(hand, c[None], u, 0.05, stretch_max=0.005)
    np.testing.assert_allclose(rows, 0.0, atol=1e-12)
    beyond = _tendon_rows(hand, c[None], u, 0.05, stretch_max=0.001)
    np.testing.assert_allclose(beyond, (-s0 + 0.001) / (hand.r_d * 0.05), rtol=1e-9)
    assert np.all(_tendon_rows(hand, c[None], u, 0.05) < -5)              # eq. 16: 8 bands
