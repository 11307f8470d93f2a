"""Torque is never dropped under a held grasp: the emulator holds a load in another
operating mode (or another Current Limit) and every way into a live run meets it."""

from __future__ import annotations

import math

import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.devices import dynamixel
from handcli.devices.dynamixel import DynamixelHand, GraspHeldError
from handcli.devices.intrinsics import Intrinsics
from handcli.devices.live import prepare_motors
from handcli.devices.servo_emulator import (
    CURRENT_UNIT_A,
    MODE_CURRENT_BASED_POSITION,
    MODE_POSITION,
    EmulatedBus,
    MotorPlantParams,
    ServoPlant,
    recently_stopped,
)

runner = CliRunner()
MOTORS = [("abduction", 1, 1, "abduction"), ("right", 2, 1, "finger"),
          ("left", 3, -1, "finger")]
CAP_UNITS = round(0.4 * 2.3 / CURRENT_UNIT_A)


def loaded_bus(load_rad: float = 0.2) -> EmulatedBus:
    """Fingers whose tendons went taut ``load_rad`` of closing before their present
    position: holding there carries 2 A/rad x load_rad (0.4 A)."""
    return EmulatedBus([m[1] for m in MOTORS], ServoPlant({
        i: MotorPlantParams(math.pi, math.pi - d * load_rad if kind == "finger" else math.inf,
                            d) for _n, i, d, kind in MOTORS}))


def hold(bus: EmulatedBus, mode: int, limit_A: float = 3.2) -> None:
    for _n, i, _d, _k in MOTORS:
        bus.set_state(i, mode=mode, torque=True, current_limit_A=limit_A,
                      goal_current_A=limit_A)


@pytest.mark.usefixtures("sdk_reply_timeout")  # conftest.py: the emulator answers late under load
def test_a_grasp_held_in_position_mode_is_refused_and_torque_stays_on() -> None:
    with loaded_bus() as bus:
        hold(bus, MODE_POSITION)
        with DynamixelHand(bus.port_path, MOTORS, None, baud=1000000) as dyn:
            held = dyn.held_grasp()
            assert [s.name for s in held] == ["right", "left"]
            assert all(s.present_current_A == pytest.approx(0.4 * d, abs=0.02)
                       for s, d in zip(held, (1, -1), strict=True))
            with pytest.raises(GraspHeldError) as exc:
                prepare_motors(dyn, "model_o")
        msg = str(exc.value)
        assert "\n" not in msg and exc.value.exit_code == 4
        assert "motor 'right' (id 2) holds a grasp (position mode (3), torque on, 0.4" in msg
        assert "needs torque off" in msg and "nothing was changed" in msg
        assert "handcli grasp --open --port" in msg and "--hand model_o" in msg
        assert bus.torque_drops() == [] and bus.emulator.torque_log == []
        for _n, i, _d, _k in MOTORS:
            s = bus.servo(i)
            assert (s.mode, s.torque_on) == (MODE_POSITION, True)


@pytest.mark.usefixtures("sdk_reply_timeout")  # conftest.py: the emulator answers late under load
def test_a_grasp_under_a_higher_current_limit_is_capped_by_goal_current() -> None:
    """Mode 5 already: Goal Current (RAM) caps the servo with torque on."""
    with loaded_bus() as bus:
        hold(bus, MODE_CURRENT_BASED_POSITION, limit_A=2.0)
        goal_before = {i: bus.servo(i).goal_ticks for _n, i, _d, _k in MOTORS}
        with DynamixelHand(bus.port_path, MOTORS, None, baud=1000000) as dyn:
            text = prepare_motors(dyn)
        assert "capped by Goal Current only: left, right" in text
        assert bus.torque_drops() == []
        for _n, i, _d, kind in MOTORS:
            s = bus.servo(i)
            assert s.torque_on and s.get(102, 2) == CAP_UNITS
            # the held motors keep their goal (their grip); EEPROM untouched for them
            if kind == "finger":
                assert s.get(38, 2) == round(2.0 / CURRENT_UNIT_A)
                assert s.goal_ticks == goal_before[i]


@pytest.mark.usefixtures("sdk_reply_timeout")  # conftest.py: the emulator answers late under load
def test_a_leftover_low_limit_without_a_load_is_rewritten_to_the_cap() -> None:
    """Calibration used to leave Current Limit 0.30 A in EEPROM: with nothing held,
    the live start writes the documented cap."""
    with loaded_bus(load_rad=-0.3) as bus:        # tendons slack: no load
        hold(bus, MODE_CURRENT_BASED_POSITION, limit_A=0.3)
        with DynamixelHand(bus.port_path, MOTORS, None, baud=1000000) as dyn:
            text = prepare_motors(dyn)
        assert "current limit 0.920 A (reconfigured: abduction, right, left)" in text
        assert bus.torque_drops() == []
        for _n, i, _d, _k in MOTORS:
            s = bus.servo(i)
            assert (s.get(38, 2), s.get(102, 2), s.torque_on) == (CAP_UNITS, CAP_UNITS, True)


def test_calibration_refuses_to_start_under_a_held_grasp(tmp_path, monkeypatch) -> None:
    def held(bus: EmulatedBus) -> None:
        bus.plant.params[2] = MotorPlantParams(math.pi, math.pi - 0.3, 1)
        bus.set_state(2, mode=MODE_POSITION, torque=True)

    monkeypatch.setattr(dynamixel, "virtual_bus_hook", held)
    r = runner.invoke(app, ["calibrate", "hand", "--port", "virtual", "--hand", "model_o",
                            "-o", str(tmp_path / "c.yaml")])
    assert r.exit_code == 4, r.output
    line = r.stderr.strip().splitlines()[-1]
    assert line.startswith("handcli: error: motor 'right' (id 2) holds a grasp")
    assert recently_stopped()[-1].torque_drops() == []
    assert not (tmp_path / "c.yaml").exists()


def test_live_twiddle_on_a_grasp_held_in_position_mode_exits_4(tmp_path, monkeypatch) -> None:
    """The virtual world starts in a grasp (tendon loads from the model): a previous
    program left the servos in position mode, torque on."""
    def held(bus: EmulatedBus) -> None:
        for i in bus.emulator.servos:
            bus.set_state(i, mode=MODE_POSITION, torque=True)

    monkeypatch.setattr(dynamixel, "virtual_bus_hook", held)
    cam = tmp_path / "cam.yaml"
    Intrinsics.from_fov(320, 240, 60.0).save(cam)
    r = runner.invoke(app, ["twiddle", "--port", "virtual", "--camera", "virtual",
                            "--intrinsics", str(cam), "--steps", "2", "-o",
                            str(tmp_path / "t.mcap")])
    assert r.exit_code == 4, r.output
    lines = r.stderr.strip().splitlines()
    assert "holds a grasp (position mode (3), torque on" in lines[-1]
    assert "needs torque off, which would drop the object" in lines[-1]
    bus = recently_stopped()[-1]
    assert bus.torque_drops() == [] and all(s.torque_on for s in bus.final_state.values())
