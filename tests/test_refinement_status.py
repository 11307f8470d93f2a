"""A refinement that does not run, fails or is rejected says so.

The least-squares refinement (handcli.estimation.refine) starts from the particles'
mean and replays the moves backward through Gamma. Near a joint limit a mean that is
off by more than the joint's distance to its limit has no past under the model (its
backward trajectory leaves the limits), so the refinement fails; the estimator then
reports the particles' estimate, and before this was said nowhere. Oracles: Gamma with
the joint limits relaxed (where the trajectory would go), and the statuses the
estimator reports beside what it did.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from handcli.estimation import session
from handcli.estimation.filter import FilterSettings
from handcli.estimation.likelihood import Observation, average_frames
from handcli.estimation.refine import History, Refined, fit_limit, gamma_failure, refine
from handcli.estimation.session import Estimation, EstimationSettings, StepData
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.grasps import sample_grasps
from handcli.model.motion import DEFAULT_OPTIONS, gamma
from handcli.model.se3 import make_pose, matrix_from_rotvec
from handcli.run.policy import random_twiddle
from handcli.sim.world import Mismatch, SimWorld
from handcli.smc.sampler import TemperedSMC

SP, SR = 5e-4, 0.01


def _moves(hand, c0, f, steps):
    """Truth (T+1, 2F) and moves of finger f by each of ``steps`` (rad); None when Gamma
    refuses one. Stops opening once a joint is below 0.03 rad."""
    cs, dus = [c0], []
    for step in steps:
        du = np.zeros(hand.n_fingers)
        du[f] = step
        c, failed = gamma(hand, cs[-1][None], du)
        if failed[0]:
            return None
        cs.append(c[0])
        dus.append(du)
        if step < 0 and c[0].min() < 0.03:
            return cs, dus
    return cs, dus


def _near_limit_run(hand):
    """A noise-free history whose truth passes within 0.03 rad of a joint limit (0):
    one finger opened in 0.02 rad steps until a joint is below 0.03, then closed by
    three 0.1 rad moves. Returns the truth (T+1, 2F), the moves and the history."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        c0 = sample_grasps(hand, rng, 1)[0]
        f = int(np.argmin(c0)) // 2
        run = _moves(hand, c0, f, [-0.02] * 40)
        if run is None or run[0][-1].min() >= 0.03 or len(run[1]) < 2:
            continue
        back = _moves(hand, run[0][-1], f, [0.1] * 3)
        if back is None:
            continue
        cs = np.array(run[0] + back[0][1:])
        dus = run[1] + back[1]
        psi = make_pose(matrix_from_rotvec(np.array([0.1, 0.2, 0.3])),
                        np.array([0.003, -0.002, 0.02]))
        z = grasp_frames_of(hand, cs) @ psi
        return cs, dus, History(Observation(z[0]), dus, [Observation(x) for x in z[1:]])
    raise AssertionError("no grasp came near a joint limit")


def test_a_refinement_near_a_joint_limit_fails_and_says_where(model_o):
    cs, dus, hist = _near_limit_run(model_o)
    assert 0.0 < cs.min() < 0.03
    # from the truth the refinement works (noise-free: it lands on the truth)
    r = refine(model_o, hist, cs[-1], SP, SR)
    assert r.ok and r.reason == "" and np.max(np.abs(r.c - cs[-1])) < 1e-6
    # a guess 0.03 rad off in the joint that came near its limit: its replayed past
    # crosses the limit
    j = int(np.argmin(cs.min(axis=0)))
    relaxed = dataclasses.replace(DEFAULT_OPTIONS, limit_slack=np.inf)
    for off in (-0.03, 0.03):
        guess = cs[-1].copy()
        guess[j] += off
        c = guess[None]
        lowest = np.inf
        for du in reversed(dus):        # the oracle: the same replay without the limits
            c, failed = gamma(model_o, c, -du, relaxed)
            assert not failed[0]
            lowest = min(lowest, float(c.min()))
        if lowest >= 0.0:
            continue
        bad = refine(model_o, hist, guess, SP, SR)
        assert not bad.ok
        assert "beyond its joint limit 0 rad" in bad.reason, bad.reason
        assert bad.reason.startswith("undoing move ")
        name = bad.reason.split(": ", 1)[1].split(" would reach")[0]
        assert name in model_o.joint_names
        break
    else:
        raise AssertionError("no guess crossed the limit")


def test_gamma_failure_names_the_joint_or_the_grasp(model_o):
    c = sample_grasps(model_o, np.random.default_rng(1), 1)[0]
    # opening a finger far: the joints would go below 0 (the relaxed solve says where)
    j = int(np.argmin(c))
    du = np.zeros(3)
    du[j // 2] = -3.0 * c[j]
    relaxed = dataclasses.replace(DEFAULT_OPTIONS, limit_slack=np.inf)
    c_rel, f_rel = gamma(model_o, c[None], du, relaxed)
    _, f = gamma(model_o, c[None], du)
    assert f[0]
    msg = gamma_failure(model_o, c, du)
    if f_rel[0]:
        assert "grasp would break" in msg
    else:
        k = int(np.argmin(c_rel[0]))
        assert msg.startswith(f"{model_o.joint_names[k]} would reach {c_rel[0, k]:.4f} rad")
    assert "grasp would break" in gamma_failure(model_o, c, np.full(3, 5.0))


def _run(hand, steps, estimation=EstimationSettings(), patch=None, jump_at=(),
         statuses=None):
    """An exact-model online run of ``steps`` observed steps through Estimation; the
    observations of the steps (0-based) in ``jump_at`` are moved 3 cm; ``statuses``
    (a list) gets the status after each step, with the mismatch reason once settled
    (asked earlier it would run a diagnostic fit the run itself does not)."""
    world = SimWorld(hand, "C", seed=2, mismatch=Mismatch.none())
    cam = world.camera_in_hand
    rng = np.random.default_rng(2)

    def obs_of(frames):
        return average_frames(cam[None] @ np.array([f.tag_in_camera for f in frames]), SP, SR)

    first = world.initial_frames()
    fi = hand.finger_columns
    u = np.asarray(first.frames[-1].motor_position)[fi]
    est = Estimation(hand, FilterSettings(n_particles=1000), rng, obs_of(first.frames),
                     world.u0, bound=None, estimation=estimation)
    recs = []
    while len(recs) < steps:
        tl = world.step_frames(random_twiddle(rng, world.u0, world.u_command, 0.15))
        if not tl.ok:
            continue
        u_new = np.asarray(tl.frames[-1].motor_position)[fi]
        obs = obs_of(tl.usable())
        if len(recs) in jump_at:
            obs = Observation(make_pose(np.eye(3), [0.03, 0.0, 0.0]) @ obs.pose, obs.frames)
        recs.append(est.step(StepData(u_new - u, obs, world.truth(), u_new)))
        if statuses is not None:
            statuses.append((est.status, est.mismatch_reason() if est.settled else ""))
        u = u_new
    return recs, est


def test_a_failed_refinement_is_said_in_notes_records_and_json(model_o, monkeypatch):
    """The bug: Estimation.step ignored ok=False; the particles' std was reported with
    no word. Now the failure and its reason are in the record's note, once in the
    run's notes, and in to_json()["refinement"]."""
    calls = []

    def failing(hand, hist, guess, *args, **kwargs):
        calls.append(hist.steps)
        d = hand.d_c
        return Refined(np.asarray(guess, float), np.full((d, d), np.inf), guess, np.inf,
                       False, reason="undoing move 2 of 3 from the particles' mean: "
                       "thumb_distal would reach -0.0100 rad, beyond its joint limit 0 rad")

    monkeypatch.setattr(session, "refine", failing)
    recs, est = _run(model_o, 3)
    assert calls, "the refinement never ran"
    res = est.result()
    assert not res.refined
    # no fit explains the data and the estimate has not converged: the prior's spread
    np.testing.assert_allclose(res.std, np.maximum(est.pf.std(), est.prior_std))
    failed = [r for r in recs if "refinement failed" in r.note]
    assert len(failed) == len(calls)
    assert all("thumb_distal would reach" in r.note for r in failed)
    said = [n for n in res.notes if "refinement failed" in n]
    assert len(said) == 1 and said[0].startswith(f"iteration {failed[0].iteration}:")
    out = res.to_json()
    assert out["refinement"].startswith("failed: undoing move 2 of 3")
    assert out["refined"] is False


def test_refinement_statuses_ok_rejected_not_run(model_o):
    _, est = _run(model_o, 4)
    out = est.result().to_json()
    assert est.refined and out["refinement"] == "ok"
    assert out["model_refinement"] in ("ok",) or out["model_refinement"].startswith("not_run")
    _, est = _run(model_o, 3, EstimationSettings(fit_gate=1e-300))
    out = est.result().to_json()
    assert out["refinement"].startswith("rejected: cost ") and "fit_gate" in out["refinement"]
    _, est = _run(model_o, 2, EstimationSettings(refine=False))
    assert est.result().to_json()["refinement"] == "not_run: estimation.refine is off"
    _, est = _run(model_o, 2, EstimationSettings(refine_below=1e-9))
    r = est.result().to_json()["refinement"]
    assert r.startswith("not_run: the particles' largest std") and "refine_below" in r


def test_the_refinement_starts_from_the_previous_c0_when_undoing_fails(model_o):
    """A guess whose replayed past crosses a joint limit fails alone; given a start for
    c_0 near the truth's (what the previous step's fit found), the same fit runs and
    lands on the noise-free truth."""
    cs, _, hist = _near_limit_run(model_o)
    j = int(np.argmin(cs.min(axis=0)))
    for off in (-0.03, 0.03):
        guess = cs[-1].copy()
        guess[j] += off
        if not refine(model_o, hist, guess, SP, SR).ok:
            break
    else:
        raise AssertionError("no guess failed the replay")
    start = cs[0] + np.random.default_rng(3).normal(0.0, 0.005, model_o.d_c)
    r = refine(model_o, hist, guess, SP, SR, c0_guess=start)
    assert r.ok, r.reason
    assert np.max(np.abs(r.c - cs[-1])) < 1e-6
    assert np.max(np.abs(r.c0 - cs[0])) < 1e-6


def test_the_reported_std_covers_every_fit_and_keeps_the_prior_when_none_fits(model_o):
    """The reported std is at least each fit's std scaled by its reduced chi-square
    (unless above the prior's spread), at most the prior's spread or the filter's std;
    when every fit is rejected and the run has not converged it is the prior's spread,
    which the particles alone would not report."""
    _, est = _run(model_o, 4)
    res = est.result()
    cap = np.maximum(est.prior_std, res.std_filter)
    assert set(res.fits) >= {"particles", "hand_as_described"}
    for name, f in res.fits.items():
        if name == "particles":
            continue
        scaled = np.asarray(f["std"]) * np.sqrt(max(1.0, f["cost_per_residual"]))
        assert np.all(res.std >= np.minimum(scaled, cap) - 1e-12), name
    assert np.all(res.std <= cap + 1e-12)
    out = res.to_json()
    assert set(out["fits"]["hand_as_described"]) == {"std", "cost_per_residual"}
    assert set(out["fits"]["hand_as_described"]["std"]) == set(model_o.joint_names)
    nothing_fits = EstimationSettings(fit_gate=1e-300, model_when_rejected=False)
    _, est = _run(model_o, 4, nothing_fits)
    res = est.result()
    assert res.status != "converged"
    np.testing.assert_allclose(res.std, np.maximum(est.prior_std, res.std_filter))
    if res.status == "not_converged":      # and the point is the prior's mean
        assert res.point == "prior"
        np.testing.assert_array_equal(res.mean, est.prior_mean)
        assert "the prior's mean and spread are reported" in res.notes[-1]
        assert res.max_abs_error_rad == float(np.max(np.abs(est.prior_mean - res.truth)))
    _, est = _run(model_o, 4, dataclasses.replace(nothing_fits,
                                                  prior_when_unexplained=False))
    assert np.any(est.result().std < 0.5 * est.prior_std)


def test_a_failed_fit_with_the_hands_parameters_is_no_convergence(model_o, monkeypatch):
    """The physics world's failure: the fixed-hand fit passed the gate, the fit with the
    hand's parameters failed (Gamma at one of its finite-difference neighbours), and the
    run was declared converged with the narrow fixed-hand std, 10 times off. The same
    run with that fit failing is a model mismatch that says why."""
    _, est = _run(model_o, 18)
    assert est.status == "converged" and est.model_refinement == "ok"
    real = session.refine

    def hand_fit_fails(hand, hist, guess, *args, with_model=False, **kwargs):
        if not with_model:
            return real(hand, hist, guess, *args, **kwargs)
        d = hand.d_c
        return Refined(np.asarray(guess, float), np.full((d, d), np.inf), guess, np.inf,
                       False, reason="the trajectory from the starting c_0 fails at move 3")

    monkeypatch.setattr(session, "refine", hand_fit_fails)
    _, est = _run(model_o, 18)
    assert est.refinement == "ok" and est.model_refinement.startswith("failed")
    assert est.status == "model_mismatch"
    assert "the fit with the hand's parameters failed" in est.mismatch_reason()
    assert est.result().to_json()["status"] == "model_mismatch"


def test_fit_limit_is_the_chi_square_quantile_of_unit_normal_residuals():
    """Monte Carlo of the definition: sums of squares of n unit normals exceed
    n * fit_limit(n, level) with probability 1 - level."""
    rng = np.random.default_rng(11)
    for n, level in ((12, 0.99), (60, 0.999)):
        cost = np.sum(rng.normal(size=(200_000, n)) ** 2, axis=1)
        exceed = float(np.mean(cost / n > fit_limit(n, level)))
        assert abs(exceed - (1 - level)) < 4 * np.sqrt((1 - level) / 200_000) + 1e-4, exceed
    assert fit_limit(30, 1.0) == np.inf and fit_limit(0, 0.999) == np.inf
    from scipy import stats
    for level in (0.5, 0.9, 0.99, 0.999, 0.9999):
        for n in (6, 12, 30, 100, 400):
            exact = stats.chi2.ppf(level, n) / n
            assert fit_limit(n, level) == pytest.approx(exact, rel=0.02), (level, n)
    assert 1.0 < fit_limit(200, 0.999) < fit_limit(20, 0.999)


def test_a_fit_with_the_hands_parameters_that_does_not_explain_the_data_is_no_convergence(
        model_o, monkeypatch):
    """The fit with the hand's parameters carries what a lab's description leaves open;
    if even it leaves residuals beyond the chi-square quantile of its count (here its
    cost scaled up five times: a few per residual, below fit_gate's 10), the data
    disagree with the model. Off (level 1) the run converges as before."""
    _, est = _run(model_o, 18)
    assert est.status == "converged" and est.model_refinement == "ok"
    rm = est.model_fit
    assert rm.cost_per_residual <= fit_limit(rm.n_residuals, 0.999)   # a model that holds
    real = session.refine

    def scatters_more(hand, hist, guess, *args, with_model=False, **kwargs):
        r = real(hand, hist, guess, *args, with_model=with_model, **kwargs)
        return dataclasses.replace(r, cost=5.0 * r.cost) if with_model else r

    monkeypatch.setattr(session, "refine", scatters_more)
    _, est = _run(model_o, 18)
    rm = est.model_fit
    assert est.model_refinement == "ok" and rm.cost_per_residual < 10.0
    assert rm.cost_per_residual > fit_limit(rm.n_residuals, 0.999)
    assert est.status == "model_mismatch"
    assert "quantile of chi-square" in est.mismatch_reason()
    assert est.result().to_json()["status"] == "model_mismatch"
    est.cfg = dataclasses.replace(est.cfg, model_fit_level=1.0)   # the same fits, judged
    assert est.status == "converged"                                 # by fit_gate alone


def test_an_observation_the_gate_rejects_counts_against_convergence(model_o):
    """A settled estimate whose last steps include an observation the gate rejected
    (moved 3 cm: no particle explains it) is a model mismatch, since the whole-history
    fits leave that observation out and their cost cannot show it; ``recent_steps``
    clean steps later it converges again."""
    jumped: list = []
    recs, est = _run(model_o, 21, jump_at=(17,), statuses=jumped)
    assert recs[17].rejected and sum(r.rejected for r in recs) == 1
    assert jumped[16] == ("converged", "")           # settled before the jump
    for k in (17, 18, 19):            # iteration 18 and the two after it
        status, why = jumped[k]
        assert status == "model_mismatch", (k, jumped[k])
        assert why.startswith("iteration 18: an observation") and "rejected by the gate" in why
    assert jumped[20][0] == "converged" and est.settled
    # the fit with the hand's parameters that takes the jumped observation back cannot
    # explain it: that is why it counts
    assert "the fit with the hand's parameters that takes it back costs" in jumped[17][1]


@pytest.mark.parametrize("rejudge", [True, False])
def test_a_rejection_the_model_explains_does_not_count(model_o, monkeypatch, rejudge):
    """The gate made to reject a good observation at step 18, as when the particles
    miss an observation the model explains: the fit with the hand's parameters on every
    observation, the rejected one taken back, passes the chi-square test, so the
    estimate stays converged. With ``rejudge_rejected`` off every rejection counts: a
    model mismatch for that step and the two after it."""
    refuses = TemperedSMC._gate_refuses
    calls: list[int] = []

    def at_18(self, *args):
        calls.append(1)
        return len(calls) == 18 or refuses(self, *args)

    monkeypatch.setattr(TemperedSMC, "_gate_refuses", at_18)
    seen: list = []
    recs, est = _run(model_o, 21, EstimationSettings(rejudge_rejected=rejudge),
                     statuses=seen)
    assert recs[17].rejected and sum(r.rejected for r in recs) == 1
    assert set(est.rejected_obs) == {17}
    assert seen[16] == ("converged", "")
    for k in (17, 18, 19):
        if rejudge:
            assert seen[k] == ("converged", ""), (k, seen[k])
        else:
            assert seen[k][0] == "model_mismatch" and \
                seen[k][1].startswith("iteration 18: an observation"), (k, seen[k])
    assert seen[20][0] == "converged"
