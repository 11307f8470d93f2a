"""Running the estimator over a run (session.py), online (online.py) and tracking
(tracking.py).

Oracles: the simulator's ground truth (the true hand of a log's sim_model, its POM
pose in the grasp frame, the true joint angles), round trips through the estimate
file, and the written log read back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.errors import InputError, LogFormatError
from handcli.estimation.filter import FilterSettings, ParticleFilter
from handcli.estimation.session import (
    Estimation,
    EstimationSettings,
    estimate,
    load_estimate,
    run_data_from_log,
    save_estimate,
)
from handcli.estimation.tracking import Tracker
from handcli.logs.reader import read_log
from handcli.logs.writer import LogWriter
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.se3 import inv
from handcli.run.active import candidate_moves, choose_move, expected_max_variance
from handcli.run.online import estimate_online
from handcli.run.policy import TwiddleSettings, twiddle_bounds
from handcli.sim.world import Mismatch, SimWorld

pytestmark = pytest.mark.long

REPO = Path(__file__).resolve().parents[1]
MODEL_O_LOG = REPO / "sample_logs" / "model_o_C.mcap"
T42_LOG = REPO / "sample_logs" / "t42_MC.mcap"
SP, SR = 5e-4, 0.01


@pytest.fixture(scope="module")
def log():
    return read_log(MODEL_O_LOG)


@pytest.fixture(scope="module")
def data(log, model_o):
    return run_data_from_log(log, model_o, SP, SR)


# --------------------------------------------------------------------------- run data


def test_run_data_moves_and_truth(log, model_o, data):
    assert len(data.steps) == len(log.steps()) == 30
    # the moves telescope to the last motor reading
    u = data.u0 + np.cumsum([s.du for s in data.steps], axis=0)
    np.testing.assert_allclose(u[-1], data.steps[-1].u, atol=1e-12)
    # u0 is the motor reading of the true grasp, from the lab's zeros (the true
    # position plus the zero error: logs made before the calibration errors have none),
    # up to the 4096 ticks/turn quantisation
    true = log.sim_model["true"]
    reported = log.sim_model.get("reported", {})
    zero_error = np.asarray(true.get("motor_zero_error", 0.0))
    np.testing.assert_allclose(data.u0, np.asarray(true["u0"]) + zero_error,
                               atol=2 * np.pi / 4096)
    np.testing.assert_allclose(data.u0, reported.get("u0", true["u0"]), atol=2 * np.pi / 4096)
    np.testing.assert_allclose(data.truth0, true["c0"])
    assert all(s.truth is not None and s.truth.shape == (6,) for s in data.steps)
    # the camera-to-hand transform is the one the world reported (the lab's calibration),
    # off the true one by the declared error (none in logs made before it)
    np.testing.assert_allclose(data.camera_in_hand,
                               reported.get("camera_in_hand", true["camera_in_hand"]),
                               atol=1e-12)
    mm = log.sim_model["mismatch"]
    err = inv(np.asarray(true["camera_in_hand"])) @ data.camera_in_hand
    assert np.linalg.norm(err[:3, 3]) == pytest.approx(mm.get("camera_pos_error", 0.0),
                                                       abs=1e-9)


def test_run_data_observations_are_the_true_pom_in_the_hand_frame(log, model_o, data):
    """Each step's averaged observation is the true POM (true hand's grasp frame at the
    true configuration times the true POM-in-grasp) within the tag noise."""
    t = log.sim_model["true"]
    true_hand = model_o.replace(**{k: np.asarray(t[k], dtype=float)   # (F,) per finger
                                   for k in ("r_m", "r_p", "r_d", "k_p", "k_d")},
                                contact_st=np.array(t["contact_st"]))
    pom_in_grasp = np.array(t["pom_in_grasp"])
    cs = np.array([data.truth0] + [s.truth for s in data.steps])
    obs = [data.initial] + [s.obs for s in data.steps]
    # seen with the true camera, put in the hand frame with the reported one
    seen = data.camera_in_hand @ inv(np.asarray(t["camera_in_hand"]))
    truth = seen[None] @ grasp_frames_of(true_hand, cs) @ pom_in_grasp
    dp = np.array([np.linalg.norm(o.pose[:3, 3] - T[:3, 3]) for o, T in zip(obs, truth,
                                                                          strict=True)])
    dr = np.array([np.arccos(np.clip((np.trace(T[:3, :3].T @ o.pose[:3, :3]) - 1) / 2, -1, 1))
                   for o, T in zip(obs, truth, strict=True)])
    assert all(o.frames == 9 for o in obs)
    # 9 averaged frames: ~ 1.6 sigma / 3 typical; allow 4x that
    assert np.max(dp) < 4 * 1.6 * SP / 3 and np.median(dp) < 1.6 * SP / 3 * 1.5
    assert np.max(dr) < 4 * 1.6 * SR / 3 and np.median(dr) < 1.6 * SR / 3 * 1.5


def test_run_data_first_frame_mode_and_bad_inputs(log, model_o, data):
    first = run_data_from_log(log, model_o, SP, SR, frames="first")
    assert first.initial.frames == 1 and all(s.obs.frames == 1 for s in first.steps)
    # one frame is noisier than the average of nine
    d_all = np.linalg.norm(data.steps[3].obs.pose[:3, 3] - first.steps[3].obs.pose[:3, 3])
    assert 0 < d_all < 0.005
    with pytest.raises(InputError, match="--frames"):
        run_data_from_log(log, model_o, SP, SR, frames="bogus")
    with pytest.raises(LogFormatError, match="wrong --hand"):
        run_data_from_log(log, load_hand("t42"), SP, SR)


# --------------------------------------------------------------------------- estimate()


@pytest.fixture(scope="module")
def offline_result(model_o, data):
    settings = FilterSettings(n_particles=2000)
    seen = []
    res = estimate(model_o, data, settings, np.random.default_rng(0),
                   on_iteration=seen.append)
    return res, seen


def test_estimate_on_the_sample_log_converges(offline_result, data):
    res, seen = offline_result
    assert res.converged
    assert res.iterations == len(res.per_iteration) == len(seen) < len(data.steps)
    assert [r.iteration for r in res.per_iteration] == list(range(1, res.iterations + 1))
    assert float(np.max(res.std_filter)) < 0.01 and res.status == "converged"
    assert np.all(res.std >= res.std_filter - 1e-15)          # the reported std is wider
    truth = data.steps[res.iterations - 1].truth
    assert res.max_abs_error_rad == pytest.approx(float(np.max(np.abs(res.mean - truth))))
    # the sample log has the default mismatch; the estimate is still within 0.06 rad
    assert res.max_abs_error_rad < 0.06
    assert res.per_iteration[-1].max_abs_error_rad < res.per_iteration[0].max_abs_error_rad
    # the bound for the moves made sits below the estimate's own std (more information:
    # it also has the box prior), and is finite
    assert res.crlb_std is not None and np.all(np.isfinite(res.crlb_std))
    assert np.all(res.crlb_std <= 1.2 * res.std), (res.crlb_std, res.std)
    js = res.to_json()
    assert set(js["joints"]) == set(js["std"]) == set(js["crlb_std"])
    assert js["particles"] == 2000 and js["converged"] is True


def test_estimate_runs_out_of_data(model_o, data):
    short = type(data)(data.initial, data.u0, data.steps[:2], data.truth0,
                       data.camera_in_hand)
    res = estimate(model_o, short, FilterSettings(n_particles=2000),
                   np.random.default_rng(0))
    assert not res.converged and res.iterations == 2
    assert np.all(np.isfinite(res.mean)) and np.all(np.isfinite(res.std))


def test_estimate_is_reproducible(model_o, data):
    short = type(data)(data.initial, data.u0, data.steps[:3], data.truth0,
                       data.camera_in_hand)
    a = estimate(model_o, short, FilterSettings(n_particles=500), np.random.default_rng(5))
    b = estimate(model_o, short, FilterSettings(n_particles=500), np.random.default_rng(5))
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.particles, b.particles)


# --------------------------------------------------------------------------- files


def test_save_and_load_estimate_round_trip(offline_result, model_o, tmp_path):
    res, _ = offline_result
    path = tmp_path / "est.npz"
    save_estimate(path, res)
    est = load_estimate(path, model_o)
    assert est.hand_name == "model_o" and est.joint_names == model_o.joint_names
    np.testing.assert_array_equal(est.mean, res.mean)
    np.testing.assert_array_equal(est.std, res.std)
    assert est.particles.shape == (1000, 6)
    # particles drawn by weight from the result's own
    rows = {tuple(r) for r in res.particles}
    assert all(tuple(r) in rows for r in est.particles)
    assert est.meta["converged"] is True and est.meta["iterations"] == res.iterations
    assert est.meta["settings"]["n_particles"] == 2000


def test_load_estimate_rejects_bad_files(offline_result, tmp_path):
    res, _ = offline_result
    path = tmp_path / "est.npz"
    save_estimate(path, res)
    with pytest.raises(InputError, match=r"'model_o'.*not 't42'"):
        load_estimate(path, load_hand("t42"))
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a handcli estimate file"):
        load_estimate(junk)
    with pytest.raises(InputError, match="no such estimate file"):
        load_estimate(tmp_path / "missing.npz")
    with pytest.raises(InputError, match="directory"):
        load_estimate(tmp_path)
    other = tmp_path / "other.npz"
    np.savez(other, mean=np.zeros(6), std=np.zeros(6), particles=np.zeros((3, 6)),
             meta=np.array('{"format": "something-else", "hand": "x", "joint_names": []}'))
    with pytest.raises(InputError, match="expected format"):
        load_estimate(other)


# --------------------------------------------------------------------------- online


def _online(tmp_path, model_o, strategy: str, seed: int = 0, steps: int = 10):
    world = SimWorld(model_o, "C", seed=seed, mismatch=Mismatch.none())
    path = tmp_path / f"online_{strategy}.mcap"
    with LogWriter(path, hand_yaml=Path(model_o.source).read_text(encoding="utf-8")) as w:
        res = estimate_online(world, FilterSettings(n_particles=2000),
                              np.random.default_rng(seed), w,
                              twiddle=TwiddleSettings(strategy=strategy, max_steps=steps),
                              stop_at_convergence=False)
    return world, res, path


@pytest.mark.parametrize("strategy", ["random", "active"])
def test_online_loop_on_the_exact_model(tmp_path, model_o, strategy):
    world, res, path = _online(tmp_path, model_o, strategy)
    errs = [r.max_abs_error_rad for r in res.per_iteration]
    assert res.iterations == 10 and len(errs) == 10
    # honest observations of the exact model: the gate never fires
    assert not any(r.rejected for r in res.per_iteration), res.notes
    assert errs[-1] < 0.06 and errs[-1] < errs[0], errs
    np.testing.assert_allclose(res.truth, world.truth())
    assert res.max_abs_error_rad == pytest.approx(
        float(np.max(np.abs(res.mean - world.truth()))))
    # every step went to the log, flushed and readable, with the truth the estimator saw
    log = read_log(path)
    assert not log.recovered
    steps = log.steps()
    assert len(steps) == 10
    np.testing.assert_allclose(steps[-1].truth, world.truth())
    # the log replays offline to the same moves
    data = run_data_from_log(log, model_o, SP, SR)
    assert len(data.steps) == 10 and all(s.obs is not None for s in data.steps)


def test_dropped_frames_online_and_offline(tmp_path, model_o):
    """80 % of the frames lose the tag: some steps see none (predict-only), the rest
    average fewer frames; online and offline both still get below 0.06 rad."""
    from handcli.sim.world import NoiseModel

    world = SimWorld(model_o, "C", seed=0, mismatch=Mismatch.none(),
                     noise=NoiseModel(dropout=0.8))
    path = tmp_path / "dropout.mcap"
    with LogWriter(path, hand_yaml=Path(model_o.source).read_text(encoding="utf-8")) as w:
        res = estimate_online(world, FilterSettings(n_particles=2000),
                              np.random.default_rng(0), w,
                              twiddle=TwiddleSettings(strategy="random", max_steps=12),
                              stop_at_convergence=False)
    blind = [r.iteration for r in res.per_iteration if not r.observed]
    assert blind, "expected at least one step without a tag (seeded)"
    assert res.max_abs_error_rad < 0.06
    data = run_data_from_log(read_log(path), model_o, SP, SR)
    frames = [0 if s.obs is None else s.obs.frames for s in data.steps]
    assert [k + 1 for k, f in enumerate(frames) if f == 0] == blind
    assert max(frames) < 9
    off = estimate(model_o, data, FilterSettings(n_particles=2000), np.random.default_rng(1),
                   stop_at_convergence=False)
    assert off.iterations == 12
    assert [r.observed for r in off.per_iteration] == [f > 0 for f in frames]
    assert off.max_abs_error_rad < 0.06
    assert np.all(np.isfinite(off.mean)) and np.all(np.isfinite(off.std))


def test_candidate_moves_stay_in_bounds(model_o):
    rng = np.random.default_rng(0)
    u0 = np.array([2.0, 2.2, 1.5])
    u_now = u0 + np.array([0.25, -0.1, 0.0])
    moves = candidate_moves(rng, u0, u_now, 0.15, 0.3, None, 32)
    lo, hi = twiddle_bounds(u0, 0.3, None)
    assert moves.shape == (32, 3)
    assert np.all(u_now + moves >= lo - 1e-12) and np.all(u_now + moves <= hi + 1e-12)
    assert np.all(np.max(np.abs(moves), axis=1) <= 0.15 + 1e-12)
    # pushed to full amplitude unless the window clips them
    assert np.mean(np.isclose(np.max(np.abs(moves), axis=1), 0.15)) > 0.5


def test_expected_variance_of_no_move_is_the_prior_variance(model_o):
    """A zero move predicts no POM motion: nothing to learn, the predicted posterior
    variance is the particles' own; real moves predict less."""
    world = SimWorld(model_o, "C", seed=4, mismatch=Mismatch.none())
    rng = np.random.default_rng(4)
    pf = ParticleFilter(model_o, FilterSettings(n_particles=2000), rng, motor_u=world.u0)
    moves = np.concatenate([np.zeros((1, 3)), candidate_moves(rng, world.u0, world.u0, 0.15,
                                                              0.3, None, 8)])
    var, fail = expected_max_variance(pf, moves, frames=9)
    assert var.shape == fail.shape == (9,)
    assert fail[0] == 0.0
    sub_var = float(np.max(pf.std() ** 2))
    assert var[0] == pytest.approx(sub_var, rel=0.25)
    ok = np.isfinite(var[1:])
    assert ok.any() and np.all(var[1:][ok] < 0.8 * var[0])
    # choose_move picks the smallest finite score among its candidates
    du = choose_move("active", pf, np.random.default_rng(9), world.u0, world.u0, 0.15, 0.3,
                     None, 9, policy=TwiddleSettings(candidates=8))
    cands = candidate_moves(np.random.default_rng(9), world.u0, world.u0, 0.15, 0.3, None, 8)
    assert any(np.allclose(du, c) for c in cands)
    with pytest.raises(InputError, match="--twiddle"):
        choose_move("bogus", pf, rng, world.u0, world.u0, 0.15, 0.3, None, 9)


# --------------------------------------------------------------------------- tracking


def test_tracker_follows_the_hand(model_o):
    """Track 8 random moves from particles around the truth (exact model): the error
    stays small, each step reports a latency, the summary has the keys the CLI prints."""
    from handcli.estimation.likelihood import average_frames
    from handcli.estimation.session import StepData
    from handcli.run.policy import random_twiddle

    world = SimWorld(model_o, "C", seed=5, mismatch=Mismatch.none())
    rng = np.random.default_rng(5)
    cam = world.camera_in_hand
    start = world.initial_frames()
    parts = world.truth()[None] + rng.normal(0.0, 0.005, (1000, 6))

    def obs_of(frames):
        return average_frames(cam[None] @ np.array([f.tag_in_camera for f in frames]), SP, SR)

    settings = FilterSettings(n_particles=100)
    tracker = Tracker(model_o, parts, obs_of(start.frames), settings, rng, n=100)
    assert tracker.pf.particles.shape == (100, 6)
    fi = [model_o.motor_names.index(m) for m in model_o.finger_motor]
    u_prev = np.asarray(start.frames[-1].motor_position)[fi]
    done = 0
    while done < 8:
        tl = world.step_frames(random_twiddle(rng, world.u0, world.u_command, 0.1))
        if not tl.ok:
            continue
        u = np.asarray(tl.frames[-1].motor_position)[fi]
        rec = tracker.step(StepData(u - u_prev, obs_of(tl.usable()), world.truth(), u))
        u_prev = u
        done += 1
        assert rec.latency_ms > 0 and rec.observed
        assert rec.max_abs_error_rad < 0.03, rec
    s = tracker.summary()
    assert s["steps"] == 8 and s["particles"] == 100
    for key in ("latency_ms_median", "latency_ms_p95", "latency_ms_max",
                "max_abs_error_rad_median", "max_abs_error_rad_max", "joints", "per_step"):
        assert key in s
    assert s["latency_ms_median"] <= s["latency_ms_p95"] <= s["latency_ms_max"]
    assert s["max_abs_error_rad_max"] < 0.03 and len(s["per_step"]) == 8


def test_estimation_step_object_records(model_o, data):
    """Estimation.step is the unit the CLI and the online loop drive."""
    est = Estimation(model_o, FilterSettings(n_particles=500, prior="box"),
                     np.random.default_rng(1), data.initial, data.u0, truth0=data.truth0,
                     bound=None)
    assert not est.converged
    for st in data.steps[:3]:
        rec = est.step(st)
        assert rec.observed and rec.max_abs_error_rad is not None
    assert len(est.records) == 3 and est.result().crlb_std is None
    assert est.result().settings.prior == "box"


def _estimation_run(model_o, outlier_at: int | None, steps: int = 10,
                    estimation: EstimationSettings = EstimationSettings()):
    """An exact-model run through Estimation (filter + refinement); at step
    ``outlier_at`` the observation is replaced by the POM 5 cm away (a wrong detection)."""
    from handcli.estimation.likelihood import Observation, average_frames
    from handcli.estimation.session import StepData
    from handcli.run.policy import random_twiddle

    world = SimWorld(model_o, "C", seed=2, mismatch=Mismatch.none())
    cam = world.camera_in_hand
    rng = np.random.default_rng(2)
    settings = FilterSettings(n_particles=2000)

    def obs_of(frames):
        return average_frames(cam[None] @ np.array([f.tag_in_camera for f in frames]), SP, SR)

    first = world.initial_frames()
    fi = [model_o.motor_names.index(m) for m in model_o.finger_motor]
    u = np.asarray(first.frames[-1].motor_position)[fi]
    est = Estimation(model_o, settings, rng, obs_of(first.frames), world.u0, bound=None,
                     estimation=estimation)
    recs = []
    while len(recs) < steps:
        tl = world.step_frames(random_twiddle(rng, world.u0, world.u_command, 0.15))
        if not tl.ok:
            continue
        u_new = np.asarray(tl.frames[-1].motor_position)[fi]
        obs = obs_of(tl.usable())
        if len(recs) + 1 == outlier_at:
            pose = obs.pose.copy()
            pose[:3, 3] += np.array([0.05, 0.0, 0.0])
            obs = Observation(pose, obs.frames)
        recs.append(est.step(StepData(u_new - u, obs, world.truth(), u_new)))
        u = u_new
    return recs, est


def test_a_rejected_observation_stays_out_of_the_refinement(model_o):
    recs, _ = _estimation_run(model_o, outlier_at=7)
    assert recs[6].rejected and not any(r.rejected for r in recs[:6] + recs[7:])
    assert recs[-1].max_abs_error_rad < 0.06, [r.max_abs_error_rad for r in recs]


def test_an_unfit_refinement_leaves_the_particles_estimate(model_o, monkeypatch):
    """A refinement whose cost the noise model cannot explain is not believed: the
    particles' mean and std stand, and the run says so once (with the gate at 0, every
    refinement is unfit)."""
    recs, est = _estimation_run(model_o, outlier_at=None, steps=6)
    assert est.refined and not any("did not fit" in n for n in est.notes)
    recs, est = _estimation_run(model_o, outlier_at=None, steps=6,
                                estimation=EstimationSettings(fit_gate=1e-300))
    assert not est.refined
    np.testing.assert_allclose(est.mean, est.pf.mean())
    np.testing.assert_allclose(est.std, est.pf.std())
    said = [n for n in est.notes if "did not fit" in n]
    assert len(said) == 1 and "per residual" in said[0], est.notes
    unfit = [r.iteration for r in recs if "did not fit" in r.note]
    assert len(unfit) >= 2 and said[0].startswith(f"iteration {unfit[0]}:")


def test_larger_moves_only_once_the_particles_agree(model_o, monkeypatch):
    """choose_move's late amplitude: with a spread set (the prior) never; with a sharp
    set, the larger candidates when the small ones are predicted to teach too little
    (late_need 0: always), never when they teach enough (late_need huge); always
    inside the safe range."""

    world = SimWorld(model_o, "C", seed=4, mismatch=Mismatch.none())
    settings = FilterSettings(n_particles=1000)
    u0 = world.u0
    u_range = np.stack([u0 - 0.5, u0 + 0.4], axis=1)
    spread = ParticleFilter(model_o, settings, np.random.default_rng(1), motor_u=u0)
    assert np.max(spread.std()) > TwiddleSettings().late_std
    sharp = ParticleFilter(model_o, settings, np.random.default_rng(1), particles=(
        world.truth()[None] + np.random.default_rng(2).normal(0.0, 0.01, (1000, 6))))
    def pick(pf, late, need=0.0):
        return choose_move("active", pf, np.random.default_rng(3), u0, u0, 0.15, 0.3,
                           u_range, 9, late_amplitude=late,
                           policy=TwiddleSettings(candidates=8, late_need=need))

    small = np.max(np.abs(pick(spread, 0.3)))
    assert small <= 0.15 + 1e-12
    big = pick(sharp, 0.3)
    assert 0.15 < np.max(np.abs(big)) <= 0.3 + 1e-12
    assert np.all(u0 + big >= u_range[:, 0] - 1e-12) and np.all(u0 + big <= u_range[:, 1])
    assert np.max(np.abs(pick(sharp, 0.0))) <= 0.15 + 1e-12       # off
    assert np.max(np.abs(pick(sharp, 0.3, need=1e9))) <= 0.15 + 1e-12


@pytest.mark.parametrize("hand_name, obj, particles, seed",
                         [("model_o", "C", 10_000, 1), ("t42", "MC", 1_000, 2)])
def test_the_shipped_sample_logs_are_what_their_script_makes(tmp_path, monkeypatch,
                                                            hand_name, obj, particles,
                                                            seed):
    """sample_logs/make_sample_logs.py, run now, records the same moves, motor states,
    tag poses, ground truth and estimates as the shipped log (so a change of the
    estimator that changes them must regenerate the logs, and the README's figures).

    The moves, motor states and truth must match to the bit (they follow the seeded
    generators), the tag poses to 1e-12 m and the estimates to 1e-6 rad, because the
    compiled kernels' and the linear algebra's rounding differs between the library
    versions pip may choose (measured: 1e-16 m, 2e-8 rad)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "make_sample_logs", REPO / "sample_logs" / "make_sample_logs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "HERE", tmp_path)
    made = read_log(mod.online_log(hand_name, obj, particles, seed))
    shipped = read_log(REPO / "sample_logs" / f"{hand_name}_{obj}.mcap")
    for field in ("motor_command", "motor_state_position", "truth"):
        a, b = getattr(made, field), getattr(shipped, field)
        assert a.shape == b.shape and np.array_equal(a, b), field
    a, b = made.pom_in_camera, shipped.pom_in_camera   # rounding: a few 1e-16 m
    assert a.shape == b.shape and np.allclose(a, b, rtol=0.0, atol=1e-12)
    for field in ("estimate_mean", "estimate_std"):
        a, b = getattr(made, field), getattr(shipped, field)
        assert a.shape == b.shape and np.allclose(a, b, rtol=0.0, atol=1e-6), (
            field, float(np.max(np.abs(a - b))))


def test_refused_moves_shrink_once_half_the_tries_are_spent(model_o):
    """A hand that refuses every move larger than 0.05 rad (the grasp would break):
    the first half of a step's tries keep the amplitude, then each try shrinks by
    twiddle.refused_shrink until one is taken; the run goes on instead of stopping."""
    from handcli.frames import StepTimeline

    world = SimWorld(model_o, "C", seed=3)
    sizes: list[float] = []
    step = world.step_frames

    def picky(du):
        sizes.append(float(np.max(np.abs(du))))
        if sizes[-1] > 0.05:
            return StepTimeline(False, du, world.u_command_all, 0, 0, 0, [], "too far")
        return step(du)

    world.step_frames = picky
    res = estimate_online(world, FilterSettings(n_particles=500), np.random.default_rng(3),
                          _NullWriter(),
                          twiddle=TwiddleSettings(max_steps=2, strategy="random", max_tries=20))
    assert not any("refused" in n for n in res.notes), res.notes
    assert res.iterations == 2
    first = sizes[: sizes.index(next(s for s in sizes if s <= 0.05)) + 1]
    assert 10 < len(first) <= 20
    bound = 0.3 * TwiddleSettings().refused_shrink ** np.maximum(0, np.arange(len(first)) + 1 - 10)
    assert np.all(np.array(first) <= bound + 1e-12)


def test_return_to_start_ends_at_the_grasps_motor_positions(model_o):
    """With return_to_start the loop, once converged, steps the motors back to u0 (at
    most the amplitude per motor and step), tracking as it goes: the run ends at u0,
    iterations counts to convergence, steps_used every step, and the estimate still
    matches the truth where the hand now is (on the world before the calibration errors,
    where the 0.05 rad below was measured)."""
    world = SimWorld(model_o, "C", seed=4, mismatch=Mismatch.idealised())
    res = estimate_online(world, FilterSettings(n_particles=2000), np.random.default_rng(4),
                          _NullWriter(), return_to_start=True)
    assert res.converged
    np.testing.assert_allclose(world.u_command, world.u0, atol=1e-12)
    assert res.steps_used > res.iterations == next(
        r.iteration for r in res.per_iteration if r.max_std < 0.01 and r.iteration >= 3)
    assert len(res.per_iteration) == res.steps_used
    assert res.max_abs_error_rad < 0.05
    np.testing.assert_allclose(res.truth, world.truth())


class _NullWriter:
    """Discards every record (the online loop's writer, when no log is kept)."""

    def __getattr__(self, name):
        return lambda *a, **k: None

