"""`handcli twiddle --sim`: the log it writes, its summary, and one-line errors (exit 2)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.description import load_hand, parse_hand
from handcli.logs.reader import read_log
from handcli.model import se3
from handcli.model.grasp_frame import grasp_frame
from handcli.model.kinematics import contacts
from handcli.sim.world import SimWorld

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, ["twiddle", *args])


@pytest.fixture(scope="module")
def model_o_log(tmp_path_factory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("tw") / "run.mcap"
    res = run("--sim", "--hand", "model_o", "--object", "C", "--steps", "4",
              "--amplitude", "0.15", "--seed", "1", "--log", str(path), "--json")
    assert res.exit_code == 0, res.output
    return path, json.loads(res.stdout)


def test_log_has_every_step_frame_and_truth(model_o_log):
    path, summary = model_o_log
    log = read_log(path)
    assert not log.recovered
    # the default world's grasp is not screened for the twiddles: it may refuse moves
    # (each is drawn again), the run still makes its 4 steps
    assert summary["steps_done"] == 4
    assert len(summary["refusal_reasons"]) == min(5, summary["refused"])
    assert all("grasp would break" in r for r in summary["refusal_reasons"])
    steps = log.steps()
    assert len(steps) == 4
    # 9 initial frames + 4 steps x (9 moving/settling + 9 dwell) frames, all with a tag
    assert len(log.pom_t) == 9 + 4 * 18 == summary["pom_frames"]
    assert len(log.palm_t) == len(log.pom_t)
    assert len(log.initial().frames_t) == 9 and log.initial().u is not None
    for s in steps:
        assert s.settled and len(s.frames_t) == 9 and len(s.palm_t) == 9
        assert s.truth is not None and s.motor_position is not None
        assert np.all(np.diff(s.frames_t) > 0)
    # truth at every frame, motor_state at every frame, camera_in_hand once
    assert len(log.truth_t) == len(log.pom_t) == len(log.motor_state_t)
    assert len(log.camera_in_hand_t) == 1
    assert log.joint_names == load_hand("model_o").joint_names
    assert log.motor_names == ["abduction", "right", "left", "thumb"]
    # commands are absolute, abduction fixed at 30 deg, moves at most the amplitude
    cmd = log.motor_command
    np.testing.assert_allclose(cmd[:, 0], np.radians(30.0))
    u_init = log.initial().u
    prev = u_init[1:]
    for k in range(4):
        assert np.all(np.abs(cmd[k, 1:] - prev) <= 0.15 + 0.01)  # + quantisation / noise
        prev = cmd[k, 1:]
    # the model is in the log
    sm = log.sim_model
    assert sm["seed"] == 1 and sm["object"]["name"] == "C"
    assert sm["noise"]["tag_pos_sigma"] == 0.0005 and sm["mismatch"]["spring_rel"] == 0.1
    assert log.metadata["run"]["object"] == "C"
    assert "hand.yaml" in log.attachments


def test_log_matches_the_world_it_came_from(model_o_log):
    """Rebuild the same world from the seed: the log's truth and tags are its frames."""
    path, _ = model_o_log
    log = read_log(path)
    hand = parse_hand(log.hand_yaml)
    world = SimWorld(hand, "C", seed=1)
    np.testing.assert_allclose(log.truth[0], world.c0, atol=1e-12)
    # the log has the camera-to-hand transform the world reported (the lab's
    # calibration), off the true one by the declared error (1 mm, 0.5 deg)
    np.testing.assert_allclose(log.camera_in_hand, world.camera_in_hand, atol=1e-12)
    np.testing.assert_allclose(log.sim_model["reported"]["camera_in_hand"],
                               log.camera_in_hand, atol=1e-12)
    cam_err = se3.inv(world.camera_in_hand_true) @ log.camera_in_hand
    assert np.linalg.norm(cam_err[:3, 3]) == pytest.approx(0.001, abs=1e-9)
    assert se3.geodesic_angle(np.eye(3)[None], cam_err[None, :3, :3])[0] == \
        pytest.approx(np.radians(0.5), abs=1e-9)
    # the tags are noisy views of the true POM through the TRUE camera: within 5 sigma
    # of the truth at each frame
    th = world.true_hand
    G = grasp_frame(contacts(th, log.truth))
    pom_true = se3.inv(world.camera_in_hand_true) @ G @ world.pom_in_grasp
    dp, dang = se3.pose_error(pom_true, log.pom_in_camera)
    assert dp.max() < 5 * np.sqrt(3) * 0.0005 and dang.max() < 5 * np.sqrt(3) * 0.01
    assert dp.mean() > 0.0002  # and they are noisy
    # motor positions: eq. 16 of the true hand, from the lab's zeros (the true position
    # plus the world's zero error), up to motor noise and quantisation
    u_state = log.motor_state_position[:, 1:]
    np.testing.assert_allclose(u_state, th.tendon_motor(log.truth) + world.motor_zero_error,
                               atol=0.002)
    np.testing.assert_allclose(log.sim_model["true"]["motor_zero_error"],
                               world.motor_zero_error)


def test_same_seed_same_log(tmp_path: Path, model_o_log):
    path, _ = model_o_log
    again = tmp_path / "again.mcap"
    res = run("--sim", "--object", "C", "--steps", "4", "--amplitude", "0.15", "--seed", "1",
              "--log", str(again))
    assert res.exit_code == 0, res.output
    a, b = read_log(path), read_log(again)
    np.testing.assert_array_equal(a.pom_in_camera, b.pom_in_camera)
    np.testing.assert_array_equal(a.motor_command, b.motor_command)
    np.testing.assert_array_equal(a.truth, b.truth)
    other = tmp_path / "other.mcap"
    assert run("--sim", "--steps", "2", "--seed", "2", "--log", str(other)).exit_code == 0
    assert not np.array_equal(read_log(other).truth[0], a.truth[0])


def test_text_summary_and_log_info(tmp_path: Path):
    path = tmp_path / "t42.mcap"
    res = run("--sim", "--hand", "t42", "--object", "TC", "--steps", "2", "--dropout", "0.3",
              "--frame-rate", "60", "--settle", "0.2", "--dwell", "0.25", "--log", str(path))
    assert res.exit_code == 0, res.output
    assert "steps:   2 of 2" in res.stdout and re.search(r"refused: \d+ moves", res.stdout)
    assert str(path) in res.stdout
    log = read_log(path)
    steps = log.steps()
    assert len(steps) == 2 and len(log.palm_t) == 0
    # 60 Hz: 15 frames in the 0.25 s dwell, some dropped (p = 0.3)
    n = [len(s.frames_t) for s in steps]
    assert all(3 <= k < 15 for k in n)
    assert len(log.truth_t) == 15 + 2 * (12 + 15)   # truth at every frame, dropped or not
    info = runner.invoke(app, ["log", "info", str(path), "--json"])
    assert info.exit_code == 0, info.output
    s = json.loads(info.stdout)
    assert s["steps"] == 2 and s["ground_truth"] is True and s["hand"] == "t42"
    assert s["recovered"] is False


def test_default_backend_is_the_simulator(tmp_path: Path):
    path = tmp_path / "d.mcap"
    res = run("--log", str(path), "--steps", "1")
    assert res.exit_code == 0, res.output
    assert "running on the simulator" in res.stderr
    assert read_log(path).motor_command.shape[0] == 1


@pytest.mark.parametrize("args,message", [
    (["--steps", "0"], "--steps: expected a number of steps in 1..10000, found 0"),
    (["--amplitude", "0"], "--amplitude: expected a number > 0 and <= 0.5, found 0.0"),
    (["--amplitude", "0.6"], "--amplitude: expected a number > 0 and <= 0.5, found 0.6"),
    (["--object", "banana"], "object: unknown object 'banana'; expected one of C, SC, TTP, TP"),
    (["--object", "LC"], "is a t42 object, not for hand model_o"),
    (["--hand", "nohand"], "unknown hand 'nohand'"),
    (["--dropout", "1.5"], "dropout"),
    (["--sim", "--camera", "0"], "--sim cannot be combined"),
])
def test_bad_options_exit_2_one_line(tmp_path: Path, args, message):
    path = tmp_path / "x.mcap"
    backend = [] if {"--port", "--camera", "--sim"} & set(args) else ["--sim"]
    res = run(*backend, *args, "--log", str(path))
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handcli: error: ")
    assert message in lines[0]
    assert not path.exists()


def test_existing_output_refused_unless_overwrite(tmp_path: Path):
    path = tmp_path / "o.mcap"
    path.write_bytes(b"keep me")
    res = run("--sim", "--steps", "1", "--log", str(path))
    assert res.exit_code == 2 and "file exists" in res.stderr
    assert path.read_bytes() == b"keep me"
    res = run("--sim", "--steps", "1", "--log", str(path), "--overwrite")
    assert res.exit_code == 0, res.output
    assert read_log(path).motor_command.shape[0] == 1


def test_calibrated_safe_range_bounds_the_moves(tmp_path: Path):
    from handcli.devices.calibration import HandCalibration, MotorCalibration, save_calibration

    hand = load_hand("model_o")
    u0 = SimWorld(hand, "C", seed=5).u0
    motors = {}
    for m in hand.motors:
        if m.kind == "finger":
            k = hand.finger_motor.index(m.name)
            lo, hi = u0[k] - 0.05, u0[k] + 0.08
        else:
            lo, hi = -1.0, 1.0
        motors[m.name] = MotorCalibration(m.id, 3.0, m.direction, lo, hi, m.kind)
    cal_path = tmp_path / "cal.yaml"
    save_calibration(HandCalibration("model_o", motors), cal_path)
    path = tmp_path / "c.mcap"
    res = run("--sim", "--seed", "5", "--steps", "12", "--amplitude", "0.1",
              "--calibration", str(cal_path), "--log", str(path))
    assert res.exit_code == 0, res.output
    log = read_log(path)
    cmd = log.motor_command[:, 1:]
    assert np.all(cmd >= u0 - 0.05 - 1e-12) and np.all(cmd <= u0 + 0.08 + 1e-12)
    assert np.ptp(cmd, axis=0).min() > 0.02  # every motor moved within the range
    assert log.calibration_yaml is not None and "handcli-hand-calibration" in log.calibration_yaml
