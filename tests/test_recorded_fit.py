"""Fitting the hand and the camera from motion (handcli.estimation.motion_fit,
handcli.run.recorded): hand-eye on exact data, the lean parameter against the
kinematics, the linear baseline, and ``calibrate hand --from-log`` on model-world
logs made with a deliberately wrong description (the truth within the reported std).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.description import load_hand
from handcli.devices.intrinsics import save_camera_in_hand
from handcli.estimation.motion_fit import (
    MotionData,
    apply_parameters,
    hand_parameters,
    solve_hand_eye,
)
from handcli.logs.reader import read_log
from handcli.logs.writer import LogWriter
from handcli.model import se3
from handcli.model.kinematics import contacts
from handcli.run.recorded import LinearMap, predict_log
from handcli.run.synthetic_recording import true_hand_of
from handcli.run.twiddle import record_twiddle
from handcli.sim.world import Mismatch, SimWorld

runner = CliRunner()


def _random_poses(rng: np.random.Generator, n: int, t_scale: float = 0.1) -> np.ndarray:
    R = se3.matrix_from_rotvec(rng.normal(size=(n, 3)))
    return se3.make_pose(R, rng.normal(size=(n, 3)) * t_scale)


def test_hand_eye_recovers_exact_transforms():
    rng = np.random.default_rng(3)
    G = _random_poses(rng, 20)
    X = _random_poses(rng, 1, 0.3)[0]
    psi = _random_poses(rng, 1, 0.05)[0]
    Z = se3.inv(X)[None] @ G @ psi[None]
    X_fit, psi_fit, res = solve_hand_eye(G, Z, rng=rng)
    np.testing.assert_allclose(X_fit, X, atol=1e-8)
    np.testing.assert_allclose(psi_fit, psi, atol=1e-8)
    assert res < 1e-9


@pytest.mark.parametrize("planar", [False, True])
def test_the_hand_eye_polish_residual_has_the_norm_of_the_position_residuals(planar):
    """The 10-vector the polish minimises has the norm of the 3K position residuals of
    the direct solve (t_X, t_psi by pinv), for any R_psi, on noisy data and on a motion
    about one axis (A of rank 4), so its least squares are the same problem."""
    from handcli.estimation.motion_fit import _hand_eye_position_residual

    rng = np.random.default_rng(7)
    K = 300
    if planar:
        R = se3.matrix_from_rotvec(np.outer(rng.uniform(-1, 1, K), [0.0, 0.0, 1.0]))
        G = se3.make_pose(R, rng.normal(size=(K, 3)) * np.array([0.05, 0.05, 0.0]))
    else:
        G = _random_poses(rng, K)
    X = _random_poses(rng, 1, 0.3)[0]
    psi = _random_poses(rng, 1, 0.05)[0]
    Z = se3.inv(X)[None] @ G @ psi[None]
    Z[:, :3, 3] += rng.normal(size=(K, 3)) * 0.001
    solve, short = _hand_eye_position_residual(G, Z)
    for Rpsi in se3.matrix_from_rotvec(rng.normal(size=(5, 3))):
        full = solve(Rpsi)[2]
        assert full.shape == (3 * K,)
        np.testing.assert_allclose(np.linalg.norm(short(Rpsi)), np.linalg.norm(full),
                                   rtol=1e-9)


@pytest.mark.parametrize("hand_name", ["t42", "model_o"])
def test_lean_is_a_proximal_offset_in_the_kinematics(hand_name):
    """Leaning a finger outward by d moves its contacts as th_p - d does."""
    hand = load_hand(hand_name)
    rng = np.random.default_rng(0)
    c = rng.uniform(0.2, 1.0, (5, hand.d_c))
    d = 0.13
    names = [f"{f}_lean" for f in hand.finger_names]
    leaned = apply_parameters(hand, names, np.full(hand.n_fingers, d))
    shifted = c.copy()
    shifted[:, 0::2] -= d
    np.testing.assert_allclose(contacts(leaned, c), contacts(hand, shifted), atol=1e-12)
    # the description's own lean, read back: 0.4 rad for both shipped hands
    names_all, prior = hand_parameters(hand)
    assert len(names_all) == len(prior) and np.all(prior > 0)


def test_linear_baseline_is_exact_on_an_affine_motion():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 6)) * 0.05
    A[2, 3:] = 0.0          # no rotation at u[0]: the map's reference is the first pose
    u = rng.uniform(-0.3, 0.3, (30, 2))
    z0 = _random_poses(rng, 1)[0]
    y = np.concatenate([u - u[0], np.ones((30, 1))], 1) @ A
    z = se3.make_pose(z0[:3, :3][None] @ se3.matrix_from_rotvec(y[:, 3:]), z0[:3, 3] + y[:, :3])
    lin = LinearMap.fit(MotionData(u, z, np.ones(30), np.arange(30)))
    np.testing.assert_allclose(lin.predict(u), z, atol=1e-10)


LEAN, R_M = 0.15, 1.04       # the true hand leans 0.15 rad further out, r_m 4 % larger


@pytest.fixture(scope="module")
def twiddle_logs(tmp_path_factory) -> tuple[list[Path], object]:
    """Two model-world twiddle logs of a T42 that the shipped t42.yaml mis-describes."""
    hand = load_hand("t42")
    true = true_hand_of(hand, LEAN, R_M)
    d = tmp_path_factory.mktemp("cal")
    paths = []
    for seed in range(2):
        w = SimWorld(true, seed=seed, mismatch=Mismatch.none(), palm_tag=False, window=0.4)
        p = d / f"tw{seed}.mcap"
        with LogWriter(p, hand_yaml=Path(hand.source).read_text(),
                       sim_model=w.sim_model()) as lw:
            record_twiddle(w, lw, steps=40, amplitude=0.12, rng=np.random.default_rng(seed),
                           window=0.4)
        paths.append(p)
    return paths, true


def test_calibrate_from_twiddle_logs_recovers_the_truth(twiddle_logs, tmp_path):
    paths, _ = twiddle_logs
    out = tmp_path / "fitted.yaml"
    res = runner.invoke(app, ["calibrate", "hand", "--from-log", *map(str, paths),
                              "--hand", "t42", "-o", str(out), "--keep-camera", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    hand = load_hand("t42")
    truth = {f"{f}_lean": LEAN for f in hand.finger_names} | {"log_r_m": math.log(R_M)}
    for p in rep["parameters"]:             # every other true offset is 0
        err = p["offset"] - truth.get(p["name"], 0.0)
        assert abs(err) <= 3 * p["std"], p
    by = {p["name"]: p for p in rep["parameters"]}
    assert by["a_lean"]["identified"] and by["log_r_m"]["identified"]
    assert by["log_r_m"]["std"] < 0.6 * by["log_r_m"]["prior_std"]
    assert "a_motor_zero" in rep["unidentified"]     # only the tendon prior ties them
    # the written description: `hands check` accepts it and it holds the fitted values
    chk = runner.invoke(app, ["hands", "check", str(out)])
    assert chk.exit_code == 0 and chk.stdout.startswith("ok:")
    doc = yaml.safe_load(out.read_text())
    assert doc["pulleys"]["motor"] == pytest.approx(by["log_r_m"]["fitted"], rel=1e-5)
    fitted = load_hand(out)
    lean_a = math.atan2(fitted.inward[0, 2], fitted.up[0, 2])
    assert lean_a == pytest.approx(by["a_lean"]["fitted"], abs=1e-5)


def test_predict_uses_the_logs_camera_and_says_where_the_model_loses(twiddle_logs):
    paths, true = twiddle_logs
    log = read_log(paths[0])
    good = predict_log(log, true, split=0.5)
    assert not good.camera_fitted
    np.testing.assert_allclose(good.camera_in_hand, log.camera_in_hand)
    # the true hand: the model's error is the tag noise's (0.5 mm, 9 frames averaged)
    assert good.model["rms_position_mm"] < 0.5
    assert good.model["rms_position_mm"] < good.still["rms_position_mm"]
    for p in (good, predict_log(log, load_hand("t42"), split=0.5)):
        loses = p.model["rms_position_mm"] >= p.linear["rms_position_mm"]
        assert any("LOSES to the linear map in position" in v for v in p.verdict) == loses


def test_calibrate_hand_needs_port_or_from_log(tmp_path):
    res = runner.invoke(app, ["calibrate", "hand", "--hand", "t42", "-o",
                              str(tmp_path / "c.yaml")])
    assert res.exit_code == 2
    assert "--port: expected the servo bus" in res.output
    assert len(res.output.strip().splitlines()) == 1
    res = runner.invoke(app, ["calibrate", "hand", "--from-log", "--hand", "t42", "-o",
                              str(tmp_path / "c.yaml")])
    assert res.exit_code == 2 and "expected at least one LOG" in res.output


def test_predict_cli_with_given_extrinsics_and_bad_inputs(twiddle_logs, tmp_path):
    paths, _ = twiddle_logs
    log = read_log(paths[0])
    ext = tmp_path / "ext.yaml"
    save_camera_in_hand(ext, log.camera_in_hand)
    res = runner.invoke(app, ["predict", str(paths[0]), "--hand", "t42", "--extrinsics",
                              str(ext), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert not out["camera_fitted"]
    np.testing.assert_allclose(out["camera_in_hand"], log.camera_in_hand, atol=1e-12)
    assert out["model_beats_linear_position"] == (
        out["model"]["rms_position_mm"] < out["linear"]["rms_position_mm"])
    for args, message in (
            ([str(tmp_path / "none.mcap")], "no such file"),
            ([str(paths[0]), "--extrinsics", str(ext), "--fit-camera"], "--extrinsics: not"),
            ([str(paths[0]), "--split", "0.99"], "--split: expected a fraction")):
        res = runner.invoke(app, ["predict", *args, "--hand", "t42", "--json"])
        assert res.exit_code == 2, res.output
        assert message in json.loads(res.stdout)["error"]
