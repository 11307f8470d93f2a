"""Perception faults and numerical robustness of the estimator; motor-range safety.

- Tag lost for several steps (simulator dropout, or observations removed): those
  steps are predict-only and the run continues to a finite estimate.
- A tag pose that jumps (a wrong detection): one bad frame among a step's frames is
  dropped by the robust averaging (likelihood.average_frames); a whole step's bad
  observation is rejected by the filter's gate. The estimate with the outlier is
  compared with the estimate without it, and with the gate switched off.
- RANDOM_RUNS seeded random filter runs (50-200 particles, 2-4 steps, random grasps,
  random and absurd moves, random and outlier observations): no NaN or inf in the
  particles, weights, mean or std; forced all-zero weights are recovered.
- No move from the twiddle generator, the active-twiddle candidates or the controller
  leaves the calibrated motor range.

Servo faults (silent servo, transient silence, corrupt replies, hardware alerts) are
tested against the emulator in tests/test_dynamixel_driver.py and
tests/test_emulator_protocol.py; docs/reliability.md lists them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.description import load_hand
from handcli.estimation.filter import FilterSettings, ParticleFilter
from handcli.estimation.likelihood import Observation, average_frames
from handcli.estimation.session import (
    EstimationSettings,
    RunData,
    StepData,
    estimate,
    run_data_from_log,
)
from handcli.logs.reader import read_log
from handcli.model import se3
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.grasps import sample_grasps
from handcli.model.motion import gamma

runner = CliRunner()
RANDOM_RUNS = 1000
MOTOR_RANGE_EXAMPLES = 60

T42 = load_hand("t42")
MODEL_O = load_hand("model_o")


@pytest.fixture(scope="module")
def t42_run(tmp_path_factory) -> RunData:
    path = tmp_path_factory.mktemp("faults") / "t42.mcap"
    # the world this test's seed and its one wrong detection were chosen in
    res = runner.invoke(app, ["twiddle", "--sim", "--hand", "t42", "--object", "TC",
                              "--steps", "8", "--amplitude", "0.3", "--seed", "5", "-o",
                              str(path), "--config",
                              str(Path(__file__).parent / "idealised_world.yaml")])
    assert res.exit_code == 0, res.output
    return run_data_from_log(read_log(path), T42, 0.0005, 0.01)


def _run(data: RunData, seed: int = 0, **kw) -> object:
    s = FilterSettings(n_particles=1000, **kw)
    return estimate(T42, data, s, np.random.default_rng(seed),
                    estimation=EstimationSettings(refine=False),
                    stop_at_convergence=False)


def _error(result) -> float:
    return float(np.max(np.abs(result.mean - result.truth)))


# --- tag lost ----------------------------------------------------------------------------

def test_tag_lost_for_several_steps_is_predict_only(t42_run: RunData) -> None:
    lost = dataclasses.replace(t42_run, steps=[
        StepData(s.du, None if k in (2, 3, 4) else s.obs, s.truth, s.u)
        for k, s in enumerate(t42_run.steps)])
    full, dropped = _run(t42_run), _run(lost)
    observed = [r.observed for r in dropped.per_iteration]
    assert observed == [k not in (2, 3, 4) for k in range(8)]
    assert dropped.iterations == 8
    assert np.all(np.isfinite(dropped.mean)) and np.all(np.isfinite(dropped.std))
    # three steps fewer to learn from, but the run goes on to a usable estimate
    # (measured over the filter's seeds 0-3: 0.043-0.076 rad, against 0.019-0.022 with
    # every tag seen; the particles' std, 0.024-0.030 rad, does not cover that: without
    # the refinement, predict-only steps add no uncertainty)
    assert _error(dropped) < max(4 * _error(full), 0.08), (_error(dropped), _error(full))


def test_simulator_dropout_run_continues(tmp_path) -> None:
    path = tmp_path / "dropout.mcap"
    res = runner.invoke(app, ["twiddle", "--sim", "--hand", "t42", "--object", "TC",
                              "--steps", "8", "--dropout", "0.85", "--seed", "2", "-o",
                              str(path), "--json"])
    assert res.exit_code == 0, res.output
    log = read_log(path)
    steps = log.steps()
    assert len(steps) == 8 and sum(len(s.frames_t) == 0 for s in steps) >= 1
    res = runner.invoke(app, ["estimate", str(path), "--particles", "300", "--no-refine",
                              "--prior", "box", "--json"])
    assert res.exit_code in (0, 3), res.output
    assert "Traceback" not in res.output


# --- a tag pose that jumps ---------------------------------------------------------------

def test_one_wrong_frame_is_dropped_by_the_robust_average(rng: np.random.Generator) -> None:
    true_pose = se3.make_pose(np.eye(3), [0.01, 0.02, 0.1])
    noise = [se3.make_pose(se3.matrix_from_rotvec(rng.normal(0, 0.01, 3)),
                           np.array([0.01, 0.02, 0.1]) + rng.normal(0, 0.0005, 3))
             for _ in range(9)]
    frames = np.array(noise)
    clean = average_frames(frames, 0.0005, 0.01)
    jumped = frames.copy()
    jumped[4] = se3.make_pose(np.eye(3), [0.05, 0.02, 0.1])   # 4 cm off: a wrong detection
    robust = average_frames(jumped, 0.0005, 0.01)
    assert robust.outliers == 1 and robust.frames == 8
    dp, _ = se3.pose_error(robust.pose[None], true_pose[None])
    dp_naive, _ = se3.pose_error(se3.average_poses(jumped)[None], true_pose[None])
    assert dp[0] < 0.0006 and dp_naive[0] > 0.004
    assert np.linalg.norm(robust.pose[:3, 3] - clean.pose[:3, 3]) < 3e-4


def test_a_jumped_observation_is_gated_and_the_estimate_survives(t42_run: RunData) -> None:
    k = 3
    s = t42_run.steps[k]
    jump = se3.make_pose(np.eye(3), [0.03, -0.02, 0.01]) @ s.obs.pose
    bad = dataclasses.replace(t42_run, steps=[
        StepData(st.du, Observation(jump, st.obs.frames) if i == k else st.obs, st.truth, st.u)
        for i, st in enumerate(t42_run.steps)])
    # four filter seeds: a 1,000-particle mean without refinement varies from seed to
    # seed (measured over seeds 0-7: clean 0.02-0.03 rad, gated 0.04-0.06, ungated
    # 0.05-0.14), so the comparisons are of means over the seeds
    errs = {"clean": [], "gated": [], "ungated": []}
    for seed in range(4):
        clean, gated = _run(t42_run, seed), _run(bad, seed)
        assert gated.per_iteration[k].rejected and not clean.per_iteration[k].rejected
        assert sum(r.rejected for r in gated.per_iteration) == 1
        # the estimate with the outlier is close to the estimate without it ...
        assert np.max(np.abs(gated.mean - clean.mean)) < max(3 * _error(clean), 0.05)
        ungated = _run(bad, seed, gate_chi2=np.inf)
        assert not any(r.rejected for r in ungated.per_iteration)
        for name, r in (("clean", clean), ("gated", gated), ("ungated", ungated)):
            errs[name].append(_error(r))
    m = {name: float(np.mean(v)) for name, v in errs.items()}
    assert m["gated"] < max(3 * m["clean"], 0.05), errs
    # ... and the gate is what saves it: without it, the wrong pose drags the estimate
    assert m["ungated"] > 1.3 * m["gated"], errs


# --- 1,000 random runs: never NaN or inf ----------------------------------------------------

def _finite(pf: ParticleFilter) -> bool:
    w = pf.weights
    return bool(np.all(np.isfinite(pf.particles)) and np.all(np.isfinite(w))
                and abs(w.sum() - 1) < 1e-9 and np.all(w >= 0)
                and np.all(np.isfinite(pf.mean())) and np.all(np.isfinite(pf.std()))
                and not np.any(np.isnan(pf.log_w)))


def _random_pose(rng: np.random.Generator, scale: float) -> np.ndarray:
    q = rng.normal(size=4)
    return se3.pose_from_pq(rng.normal(0, scale, 3), q / np.linalg.norm(q))


@pytest.fixture(scope="module")
def grasps() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(99)
    return {"t42": sample_grasps(T42, rng, 40), "model_o": sample_grasps(MODEL_O, rng, 40)}


def test_random_runs_never_produce_nan_or_inf(grasps) -> None:
    counts = {"runs": 0, "steps": 0, "rejected": 0, "recovered": 0, "predict_only": 0}
    for run in range(RANDOM_RUNS):
        rng = np.random.default_rng([2024, run])
        hand = T42 if run % 5 == 0 else MODEL_O
        c_true = grasps[hand.name][rng.integers(len(grasps[hand.name]))].copy()
        s = FilterSettings(n_particles=int(rng.integers(50, 201)), prior="box",
                           resampling=str(rng.choice(["systematic", "stratified",
                                                      "multinomial", "residual"])),
                           sigma_p=float(rng.choice([1e-4, 5e-4, 5e-3])),
                           sigma_r=float(rng.choice([2e-3, 1e-2, 0.1])),
                           motion_noise=float(rng.choice([0.0, 0.01])))
        pf = ParticleFilter(hand, s, rng)
        pom_in_grasp = _random_pose(rng, 0.03)
        G = grasp_frames_of(hand, c_true[None])[0]
        pf.observe_initial(Observation(G @ pom_in_grasp, int(rng.integers(1, 10))))
        for _ in range(int(rng.integers(2, 5))):
            kind = rng.choice(["normal"] * 6 + ["absurd", "zero"])
            du = {"normal": rng.uniform(-0.3, 0.3, hand.n_fingers),
                  "absurd": rng.uniform(-20, 20, hand.n_fingers),
                  "zero": np.zeros(hand.n_fingers)}[kind]
            new, failed = gamma(hand, c_true[None], du)
            if not failed[0]:
                c_true = new[0]
            G = grasp_frames_of(hand, c_true[None])[0]
            okind = rng.choice(["truth", "truth", "noisy", "outlier", "random", "none"])
            pose = {"truth": G @ pom_in_grasp,
                    "noisy": se3.make_pose(np.eye(3), rng.normal(0, 0.002, 3)) @ G
                    @ pom_in_grasp,
                    "outlier": se3.make_pose(np.eye(3), rng.normal(0, 0.1, 3)) @ G
                    @ pom_in_grasp,
                    "random": _random_pose(rng, 1.0), "none": None}[okind]
            obs = None if pose is None else Observation(pose, int(rng.integers(1, 10)))
            rep = pf.step(du, obs)
            counts["steps"] += 1
            counts["rejected"] += rep.rejected
            counts["recovered"] += bool(rep.recovered)
            counts["predict_only"] += obs is None
            assert _finite(pf), (run, kind, okind, rep)
            assert np.isfinite(rep.ess) and np.isfinite(rep.max_std), (run, rep)
        counts["runs"] += 1
    print(f"\nrandom runs: {counts}")
    assert counts["runs"] == RANDOM_RUNS
    assert counts["recovered"] > 0 and counts["rejected"] > 0 and counts["predict_only"] > 0


@pytest.mark.parametrize("how", ["all weights -inf", "every motion step fails"])
def test_all_zero_weights_are_recovered(how: str, grasps) -> None:
    rng = np.random.default_rng(3)
    c = grasps["t42"][0]
    pf = ParticleFilter(T42, FilterSettings(n_particles=100, prior="box"), rng)
    G = grasp_frames_of(T42, c[None])[0]
    pf.observe_initial(Observation(G, 1))
    if how == "all weights -inf":
        pf.log_w[:] = -np.inf
        du = np.array([0.05, -0.05])
    else:
        du = np.array([50.0, -50.0])          # no particle survives this move
    rep = pf.step(du, Observation(G, 1))
    assert rep.recovered, rep
    assert _finite(pf) and np.isfinite(rep.ess) and rep.ess > 1
    rep = pf.step(np.zeros(2), Observation(G, 1))          # and it keeps going
    assert _finite(pf)


# --- no command leaves the calibrated motor range ------------------------------------------

@settings(max_examples=MOTOR_RANGE_EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1),
       lo=st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2),
       width=st.lists(st.floats(0.05, 2.5), min_size=2, max_size=2),
       start=st.lists(st.floats(0.0, 1.0), min_size=2, max_size=2),
       amplitude=st.floats(0.01, 0.5), window=st.floats(0.0, 3.0),
       steps=st.integers(1, 25))
def test_twiddle_and_candidate_moves_stay_in_the_calibrated_range(
        seed, lo, width, start, amplitude, window, steps) -> None:
    from handcli.devices.calibration import HandCalibration, MotorCalibration
    from handcli.run.active import candidate_moves
    from handcli.run.policy import random_twiddle

    cal = HandCalibration("t42", {m: MotorCalibration(i + 1, 3.0, 1, lo[i], lo[i] + width[i])
                                  for i, m in enumerate(T42.finger_motor)})
    u_range = np.array([[cal.motors[m].min_rad, cal.motors[m].max_rad]
                        for m in T42.finger_motor])
    u0 = u_range[:, 0] + np.array(start) * (u_range[:, 1] - u_range[:, 0])
    rng = np.random.default_rng(seed)
    u = u0.copy()
    for _ in range(steps):
        du = random_twiddle(rng, u0, u, amplitude, window, u_range)
        cands = candidate_moves(rng, u0, u, amplitude, window, u_range, 8)
        for move in [du, *cands]:
            assert np.all(np.abs(move) <= amplitude + 1e-12)
            assert np.all(u + move >= u_range[:, 0] - 1e-12)
            assert np.all(u + move <= u_range[:, 1] + 1e-12)
        u = u + (du if rng.random() < 0.5 else cands[rng.integers(len(cands))])


@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(k=st.integers(0, 39), lo_off=st.lists(st.floats(0.0, 0.4), min_size=2, max_size=2),
       hi_off=st.lists(st.floats(0.0, 0.4), min_size=2, max_size=2),
       goal=st.lists(st.floats(-0.02, 0.02), min_size=3, max_size=3),
       controller=st.sampled_from(["dls", "transpose"]))
def test_controller_stays_in_the_calibrated_range(grasps, k, lo_off, hi_off, goal,
                                                  controller) -> None:
    """reach() on the model plant, its window cut to a calibration's range (as write does):
    every executed command inside [min_rad, max_rad]."""
    from handcli.control.controller import ControlSettings, ModelPlant, reach

    c = grasps["t42"][k]
    u0 = T42.tendon_motor(c[None])[0]
    u_range = np.stack([u0 - np.array(lo_off), u0 + np.array(hi_off)], axis=1)
    G = grasp_frames_of(T42, c[None])[0]
    plant = ModelPlant(T42, c, G, u0)
    cmds = [u0.copy()]

    def execute(du):
        cmds.append(cmds[-1] + du)
        return plant.execute(du)

    reach(G[:3, 3] + np.array(goal), plant.perceive, plant.track, execute, T42, c, u0,
          (u_range[:, 0], u_range[:, 1]),
          settings=ControlSettings(max_iter=5, controller=controller))
    U = np.array(cmds)
    assert np.all(U >= u_range[:, 0] - 1e-12) and np.all(U <= u_range[:, 1] + 1e-12)
