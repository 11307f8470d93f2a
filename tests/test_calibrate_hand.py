"""Hand calibration: the file format, the tendon-zero search on the emulator, and the CLI."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.description import load_hand
from handcli.devices import dynamixel
from handcli.devices.calibration import (
    HandCalibration,
    MotorCalibration,
    estimate_taut_point,
    find_tendon_zero,
    load_calibration,
    parse_calibration,
    provisional_calibration,
    save_calibration,
)
from handcli.devices.dynamixel import RAMP_STEP_S, DynamixelHand
from handcli.devices.servo_emulator import (
    RAD_PER_TICK,
    EmulatedBus,
    MotorPlantParams,
    ServoPlant,
    recently_stopped,
)
from handcli.errors import CalibrationError, DeviceError, HandDescriptionError

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("sdk_reply_timeout")  # conftest.py
SPECS = [("abduction", 1, 1, "abduction"), ("right", 2, 1, "finger"),
         ("left", 3, -1, "finger"), ("thumb", 4, 1, "finger")]


def sample_cal() -> HandCalibration:
    return HandCalibration("model_o", {
        "abduction": MotorCalibration(1, math.pi, 1, -0.6, 0.6, "abduction"),
        "right": MotorCalibration(2, 3.51, 1, 0.0, 5.0),
        "left": MotorCalibration(3, 2.77, -1, 0.0, 5.0),
    }, method={"current_threshold_A": 0.1})


# --- file format ---


def test_save_load_round_trip(tmp_path: Path):
    path = tmp_path / "cal.yaml"
    cal = sample_cal()
    save_calibration(cal, path)
    back = load_calibration(path)
    assert back.hand == cal.hand and back.motors == cal.motors and back.method == cal.method
    assert list(back.motors) == ["abduction", "right", "left"]  # bus order kept
    assert back.source == str(path)
    assert not (tmp_path / "cal.yaml.tmp").exists()


BAD = [
    ("motors.right.direction: expected 1 or -1, found 2", ("right", "direction", 2)),
    ("motors.right.id: expected a servo id, an integer 0..252, found 300", ("right", "id", 300)),
    ("motors.left.id: expected a unique servo id (motor 'right' has it too), found 2",
     ("left", "id", 2)),
    ("motors.right.zero_raw_rad: expected a finite number, found 'abc'",
     ("right", "zero_raw_rad", "abc")),
    ("motors.right.zero_raw_rad: expected a finite number, found nan",
     ("right", "zero_raw_rad", float("nan"))),
    ("motors.right.max_rad: expected a value greater than min_rad (0.0), found -1.0",
     ("right", "max_rad", -1.0)),
    ("motors.right.kind: expected \"finger\" or \"abduction\", found 'wrist'",
     ("right", "kind", "wrist")),
    ("motors.right.colour: expected only the keys", ("right", "colour", "red")),
]


@pytest.mark.parametrize(("expected", "change"), BAD, ids=[b[0][:30] for b in BAD])
def test_validation_names_file_key_expected_found(tmp_path: Path, expected, change):
    d = sample_cal().to_dict()
    name, key, value = change
    d["motors"][name][key] = value
    path = tmp_path / "bad.yaml"
    import yaml

    path.write_text(yaml.safe_dump(d, sort_keys=False))
    with pytest.raises(CalibrationError) as exc:
        load_calibration(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: ") and expected in msg and "\n" not in msg
    assert exc.value.exit_code == 2


def test_validation_of_the_file_itself(tmp_path: Path):
    with pytest.raises(CalibrationError, match="no such calibration file"):
        load_calibration(tmp_path / "nope.yaml")
    with pytest.raises(CalibrationError, match="found a directory"):
        load_calibration(tmp_path)
    (tmp_path / "junk.yaml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(CalibrationError, match="cannot read"):
        load_calibration(tmp_path / "junk.yaml")
    for text, expected in [("a: [1,", "YAML syntax error at line"),
                           ("[1, 2]", "(top level): expected a mapping"),
                           ("format: other\n", "format: expected 'handcli-hand-calibration'"),
                           ("format: handcli-hand-calibration\nversion: 2\n",
                            "version: expected 1, found 2"),
                           ("format: handcli-hand-calibration\nversion: 1\nhand: x\nmotors: {}\n",
                            "motors: expected a non-empty mapping"),
                           ("format: handcli-hand-calibration\nversion: 1\nhand: x\n"
                            "motors: {a: {id: 1}}\n", "motors.a.zero_raw_rad: expected a value")]:
        with pytest.raises(CalibrationError) as exc:
            parse_calibration(text, source="s.yaml")
        assert str(exc.value).startswith("s.yaml: ") and expected in str(exc.value), text


# --- the taut-point estimate (synthetic data with a known answer) ---


def test_estimate_taut_point_recovers_the_knee(rng):
    for _ in range(20):
        taut = rng.uniform(0.1, 0.6)
        k = rng.uniform(1.0, 5.0)
        base = rng.uniform(0.0, 0.03)
        u = np.sort(rng.uniform(0.0, taut + 0.25 / k, 300))
        cur = base + k * np.maximum(0.0, u - taut) + rng.normal(0, 0.003, u.size)
        u0, b, slope, fitted = estimate_taut_point(u, cur, 0.1)
        assert fitted
        assert u0 == pytest.approx(taut, abs=0.006)
        assert slope == pytest.approx(k, rel=0.1) and b == pytest.approx(base, abs=0.005)


def test_estimate_taut_point_removes_a_velocity_dependent_baseline(rng):
    # irregular sampling: the motor sometimes caught up with its goal (v = 0), sometimes
    # moving (v = 2 rad/s) with a viscous current of 0.01 A per rad/s
    taut, k = 0.3, 2.0
    u = np.sort(rng.uniform(0.0, 0.42, 400))
    v = np.where(rng.random(400) < 0.5, 0.0, 2.0)
    cur = 0.01 * v + k * np.maximum(0.0, u - taut)
    u0, _b, slope, fitted = estimate_taut_point(u, cur, 0.1, v)
    assert fitted and u0 == pytest.approx(taut, abs=1e-6) and slope == pytest.approx(k)
    # without the velocities the same data is biased by up to 0.01 / k
    u_naive = estimate_taut_point(u, cur, 0.1)[0]
    assert abs(u_naive - taut) > 1e-3


def test_estimate_taut_point_falls_back_to_first_crossing():
    u = np.array([0.0, 0.1, 0.2, 0.3])
    cur = np.array([0.0, 0.0, 0.0, 0.5])  # only one loaded sample
    assert estimate_taut_point(u, cur, 0.1) == (0.3, 0.0, 0.0, False)
    with pytest.raises(ValueError):
        estimate_taut_point(u, np.zeros(4), 0.1)


# --- the search on the emulator ---


def _search(bus, motors, speed=2.0, **kw):
    with DynamixelHand(bus.port_path, [s[:3] for s in motors], None, baud=1000000) as h:
        h.set_current_based_position_mode(0.3)
        raw, _, _ = h.read_raw()
        h.set_calibration(provisional_calibration(
            "t", motors, dict(zip([m[0] for m in motors], raw.tolist(), strict=True)), -1.0, 3.0))
        h.torque(True)
        return h, {m[0]: find_tendon_zero(h, m[0], speed_rad_s=speed, **kw)
                   for m in motors if m[3] == "finger"}


def test_find_tendon_zero_within_a_few_ticks(rng):
    params = {}
    for _n, i, d, kind in SPECS:
        start = float(rng.uniform(2.5, 3.8))
        taut = start + d * float(rng.uniform(0.05, 0.2)) if kind == "finger" else math.inf
        params[i] = MotorPlantParams(start, taut, d, float(rng.uniform(1.0, 4.0)))
    with EmulatedBus([s[1] for s in SPECS], ServoPlant(params)) as bus:
        _h, res = _search(bus, SPECS)
        for n, i, _d, _k in SPECS[1:]:
            err_ticks = abs(res[n].zero_raw_rad - params[i].taut_raw_rad) / RAD_PER_TICK
            assert err_ticks <= 3.0, (n, err_ticks)
            assert res[n].fitted
            # the motor was left at the new zero (tendon just taut, no load)
            assert abs(bus.servo(i).goal_ticks * RAD_PER_TICK - res[n].zero_raw_rad) \
                <= RAD_PER_TICK
        assert bus.servo(1).goal_ticks == round(params[1].position_raw_rad / RAD_PER_TICK)
    assert bus.error is None


def test_search_backs_off_when_started_loaded():
    params = {2: MotorPlantParams(math.pi, math.pi - 0.2, 1, 2.0)}  # 0.2 rad past taut
    with EmulatedBus([2], ServoPlant(params)) as bus:
        _h, res = _search(bus, [("right", 2, 1, "finger")])
        assert abs(res["right"].zero_raw_rad - (math.pi - 0.2)) <= 3 * RAD_PER_TICK


def test_search_without_load_is_a_device_error():
    with EmulatedBus([2], ServoPlant({2: MotorPlantParams()})) as bus, pytest.raises(
            DeviceError, match=r"motor 'right': no load above 0\.1 A within 0\.2 rad"):
        _search(bus, [("right", 2, 1, "finger")], search_rad=0.2)


# --- a finger whose closing direction is wrong in the description ---


def reversed_plant(start: float = math.pi, slack: float = 0.15, d_true: int = -1
                   ) -> ServoPlant:
    """Motor 2 described with direction +1 but closing toward negative raw: its tendon
    goes taut ``slack`` of true closing from the start (negative slack: loaded)."""
    return ServoPlant({2: MotorPlantParams(start, start + d_true * slack, d_true, 2.0)})


def goal_steps(bus, motor_id) -> np.ndarray:
    g = np.array([t for _s, t in bus.emulator.goal_log[motor_id]], dtype=float)
    return np.abs(np.diff(g)) * RAD_PER_TICK


def test_a_reversed_finger_is_caught_within_max_slack_and_ramped_back():
    speed = 1.0
    with EmulatedBus([2], reversed_plant()) as bus:
        with pytest.raises(HandDescriptionError) as exc:
            _search(bus, [("right", 2, 1, "finger")], speed=speed)
        msg = str(exc.value)
        assert "motors.right.direction: expected -1, found 1" in msg and "\n" not in msg
        assert exc.value.exit_code == 2
        lo, hi = bus.emulator.present_extent[2]
        start = round(math.pi / RAD_PER_TICK)
        # unwound (raw increasing) at most 0.3 rad; the load found winding the other way
        assert (hi - start) * RAD_PER_TICK <= 0.3 + 3 * RAD_PER_TICK
        assert (start - lo) * RAD_PER_TICK <= 0.3 + 3 * RAD_PER_TICK
        # every move, the returns included, is a ramp: no goal step above speed x 20 ms
        assert goal_steps(bus, 2).max() <= speed * RAMP_STEP_S + 1.5 * RAD_PER_TICK
        # back where it started
        assert abs(bus.servo(2).present_ticks - start) <= 2


def test_a_reversed_finger_loaded_at_the_start_does_not_move():
    with EmulatedBus([2], reversed_plant(slack=-0.1)) as bus:
        with pytest.raises(HandDescriptionError, match="would unwind a loaded tendon"):
            _search(bus, [("right", 2, 1, "finger")])
        goals = {t for _s, t in bus.emulator.goal_log[2]}
        assert goals == {round(math.pi / RAD_PER_TICK)}


def test_a_slack_tendon_is_reported_and_the_motor_returns():
    with EmulatedBus([2], ServoPlant({2: MotorPlantParams(math.pi, math.pi + 0.5, 1)})
                     ) as bus:
        with pytest.raises(DeviceError, match=r"no load above 0\.1 A within 0\.3 rad of "
                                              "closing or of opening"):
            _search(bus, [("right", 2, 1, "finger")])
        lo, hi = bus.emulator.present_extent[2]
        assert (hi - lo) * RAD_PER_TICK <= 0.6 + 4 * RAD_PER_TICK
        assert abs(bus.servo(2).present_ticks - round(math.pi / RAD_PER_TICK)) <= 2


def test_ramps_keep_to_the_velocity_limit():
    """Velocity Limit 20 x 0.229 rpm = 0.48 rad/s: a 2 rad/s search moves slower."""
    v_lim = 20 * 0.229 * 2 * math.pi / 60
    with EmulatedBus([2], ServoPlant({2: MotorPlantParams(math.pi, math.pi + 0.15, 1)})
                     ) as bus:
        bus.servo(2).table[44:48] = (20).to_bytes(4, "little")
        _h, res = _search(bus, [("right", 2, 1, "finger")], speed=2.0)
        assert abs(res["right"].zero_raw_rad - (math.pi + 0.15)) <= 3 * RAD_PER_TICK
        log = list(bus.emulator.goal_log[2])
        assert goal_steps(bus, 2).max() <= v_lim * RAMP_STEP_S + 1.5 * RAD_PER_TICK
        # over the whole search (emulator clock), the goal never outran the limit; the
        # emulator stamps a goal when it reads it, up to one ramp step after it was sent
        t = np.array([s for s, _g in log])
        g = np.array([q for _s, q in log]) * RAD_PER_TICK
        for i in range(0, len(t) - 20, 10):
            j = i + 20
            assert abs(g[j] - g[i]) <= v_lim * (t[j] - t[i] + 2 * RAMP_STEP_S) \
                + 2 * RAD_PER_TICK


def test_cli_reversed_finger_exits_2_with_every_motor_at_rest(tmp_path: Path, monkeypatch):
    def reverse_right(bus) -> None:     # model_o's right finger (id 2) wound the other way
        bus.plant.params[2] = MotorPlantParams(math.pi, math.pi - 0.15, -1, 2.0)

    monkeypatch.setattr(dynamixel, "virtual_bus_hook", reverse_right)
    out = tmp_path / "c.yaml"
    res = runner.invoke(app, ["calibrate", "hand", "--port", "virtual", "--hand", "model_o",
                              "-o", str(out), "--speed", "1.0"])
    assert res.exit_code == 2, res.output
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith("handcli: error: ") and "model_o.yaml: motors.right.direction: " \
        "expected -1, found 1" in line
    assert not out.exists()
    bus = recently_stopped()[-1]
    # the command waited for the motion to end: nothing moving when the bus stopped
    assert all(not s.moving and abs(s.velocity_rad_s) < 0.05
               for s in bus.final_state.values())
    assert goal_steps(bus, 2).max() <= 1.0 * RAMP_STEP_S + 1.5 * RAD_PER_TICK
    _lo, hi = bus.emulator.present_extent[2]
    assert (hi - round(math.pi / RAD_PER_TICK)) * RAD_PER_TICK <= 0.3 + 3 * RAD_PER_TICK


def test_cli_calibration_ends_at_rest_with_the_cap_in_eeprom(tmp_path: Path):
    """The search's low limit is Goal Current (RAM); the EEPROM Current Limit is the
    documented cap (0.4 x 2.3 A), Goal Current is back at it, and the file says so."""
    out = tmp_path / "c.yaml"
    res = runner.invoke(app, ["calibrate", "hand", "--port", "virtual", "--hand", "t42",
                              "-o", str(out), "--speed", "2.0"])
    assert res.exit_code == 0, res.output
    bus = recently_stopped()[-1]
    assert all(not s.moving and abs(s.velocity_rad_s) < 0.05
               for s in bus.final_state.values())
    cap = round(0.4 * 2.3 / 2.69e-3) * 2.69e-3
    for s in bus.final_state.values():
        assert s.mode == 5 and s.torque_on
        assert s.current_limit_A == pytest.approx(cap) and s.goal_current_A == pytest.approx(cap)
    left = load_calibration(out).method["left_in_servos"]["motors"]
    assert set(left) == {"a", "b"}
    for v in left.values():
        assert v == {"operating_mode": 5, "current_limit_A": pytest.approx(cap, abs=1e-5),
                     "goal_current_A": pytest.approx(cap, abs=1e-5), "torque": "on"}


def test_the_search_runs_under_the_low_goal_current(tmp_path: Path):
    """A finger whose tendon is stiff enough to exceed 0.3 A stalls at the search's
    Goal Current: the present current never passes it during the search."""
    params = {2: MotorPlantParams(math.pi, math.pi + 0.1, 1, 40.0)}
    with EmulatedBus([2], ServoPlant(params)) as bus:
        with DynamixelHand(bus.port_path, [("right", 2, 1)], None, baud=1000000) as h:
            h.set_current_based_position_mode(goal_current_A=0.3)
            s = bus.servo(2)
            assert s.get(38, 2) == round(0.92 / 2.69e-3) and s.get(102, 2) == round(0.3 / 2.69e-3)
            h.set_calibration(provisional_calibration("t", [("right", 2, 1, "finger")],
                                                      {"right": math.pi}, -1.0, 3.0))
            h.torque(True)
            h.command({"right": 0.5})
            assert h.wait_until_still(timeout_s=60.0)  # generous: returns once still
            _u, _v, cur = h.read()
            assert cur[0] == pytest.approx(0.3, abs=2 * 2.69e-3)


# --- the CLI ---


def test_cli_calibrate_virtual_writes_a_loadable_file(tmp_path: Path):
    out = tmp_path / "calibration.yaml"
    res = runner.invoke(app, ["calibrate", "hand", "--port", "virtual", "--hand", "model_o",
                              "-o", str(out), "--speed", "2.0", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    cal = load_calibration(out)
    model = load_hand("model_o")
    assert cal.hand == "model_o" and list(cal.motors) == [m.name for m in model.motors]
    for m in model.motors:
        c = cal.motors[m.name]
        assert (c.id, c.direction, c.kind) == (m.id, m.direction, m.kind)
        if m.kind == "finger":
            # open_port("virtual") makes tendons taut 0.2 rad of closing past raw pi
            taut = math.pi + m.direction * 0.2
            assert abs(c.zero_raw_rad - taut) / RAD_PER_TICK <= 3.0
            assert c.min_rad == 0.0
            assert c.max_rad == pytest.approx(
                (model.r_p * model.limits[0][1] + model.r_d * model.limits[1][1]) / model.r_m)
            assert summary["motors"][m.name]["fitted"] is True
        else:
            assert c.zero_raw_rad == pytest.approx(math.pi) and (c.min_rad, c.max_rad) == (
                -0.6, 0.6)
        assert summary["motors"][m.name]["zero_ticks"] == round(c.zero_raw_rad / RAD_PER_TICK)
    # the file drives the hand: DynamixelHand accepts it for the same motors
    DynamixelHand("/dev/null", model.motors, cal)


def test_cli_text_output_and_options(tmp_path: Path):
    out = tmp_path / "c.yaml"
    res = runner.invoke(app, ["calibrate", "hand", "--port", "virtual", "--hand", "t42",
                              "-o", str(out), "--speed", "2.0", "--max-close", "2.5",
                              "--current-threshold", "0.08"])
    assert res.exit_code == 0, res.output
    assert f"calibration of t42 written to {out}" in res.stdout
    cal = load_calibration(out)
    assert all(m.max_rad == 2.5 for m in cal.motors.values() if m.kind == "finger")
    assert cal.method["current_threshold_A"] == 0.08


@pytest.mark.parametrize(("args", "code", "message"), [
    (["--port", "/dev/ttyUSB9"], 4, "no such serial port /dev/ttyUSB9"),
    (["--port", "virtual", "--hand", "model_z"], 2, "unknown hand 'model_z'"),
    (["--port", "virtual", "--current-threshold", "-1"], 2, "--current-threshold: expected a "
     "number >= 0.005"),
    (["--port", "virtual", "--current-limit", "0.12"], 2, "--current-limit: expected more than"),
    (["--port", "virtual", "--speed", "9"], 2, "--speed: expected a number >= 0.01 and <= 2,"),
    (["--port", "virtual", "--safe-state", "drop"], 2, "--safe-state: expected hold or release"),
    (["--port", "virtual", "-o", "/nonexistent/dir/c.yaml"], 2, "does not exist"),
    (["--port", "virtual", "--speed", "2", "--search", "0.2"], 4, "no load above 0.1 A"),
])
def test_cli_errors_exit_codes(tmp_path: Path, args, code, message):
    base = {"--hand": "model_o", "-o": str(tmp_path / "c.yaml")}
    for k, v in base.items():
        if k not in args:
            args = [*args, k, v]
    res = runner.invoke(app, ["calibrate", "hand", *args])
    assert res.exit_code == code, res.output
    lines = res.stderr.strip().splitlines()
    assert lines[-1].startswith("handcli: error: ") and message in lines[-1]
    assert "Traceback" not in res.output
    assert not (tmp_path / "c.yaml").exists()


def test_cli_sigint_leaves_motors_holding_and_writes_nothing(tmp_path: Path):
    out = tmp_path / "c.yaml"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "handcli.cli.app", "calibrate", "hand",
                             "--port", "virtual", "--hand", "model_o", "-o", str(out),
                             "--speed", "0.02"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 20
        line = ""
        while "closing" not in line and time.monotonic() < deadline:
            line = proc.stderr.readline()
        assert "closing" in line
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 130
    assert "handcli: error: interrupted" in err.strip().splitlines()[-1]
    assert not out.exists()
