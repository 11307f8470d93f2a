"""scan, motors set-id / set-baud / home and grasp against the emulator (ids, baud
rates, multi-turn counts, power cycles, objects within reach or not)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.description import load_hand
from handcli.devices import dynamixel
from handcli.devices.bringup import home_motors, open_grasp, whole_turns
from handcli.devices.calibration import HandCalibration, MotorCalibration, save_calibration
from handcli.devices.dynamixel import RAMP_STEP_S, DynamixelHand
from handcli.devices.servo_emulator import (
    MODE_CURRENT_BASED_POSITION,
    MODE_POSITION,
    RAD_PER_TICK,
    EmulatedBus,
    MotorPlantParams,
    ServoPlant,
    recently_stopped,
)
from handcli.devices.setup import SetupError, apply_motor_ids, parse_setup

pytestmark = pytest.mark.long

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, list(args))


def hook(monkeypatch, fn) -> None:
    monkeypatch.setattr(dynamixel, "virtual_bus_hook", fn)


# --- scan ---


def test_scan_finds_each_servo_at_its_own_baud(monkeypatch) -> None:
    def leftovers(bus: EmulatedBus) -> None:
        bus.servo(3).table[8] = 3                                   # 1000000 baud
        bus.set_state(4, mode=MODE_CURRENT_BASED_POSITION, torque=True)

    hook(monkeypatch, leftovers)
    r = run("scan", "--port", "virtual", "--baud", "57600", "--baud", "1000000", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["port"] == "virtual"
    found = {f["id"]: f for f in out["servos"]}
    assert sorted(found) == [1, 2, 3, 4]
    assert {i: f["baud"] for i, f in found.items()} == {1: 57600, 2: 57600, 3: 1000000,
                                                        4: 57600}
    assert found[4]["operating_mode"] == 5 and found[4]["torque"] is True
    assert found[1]["operating_mode_name"] == "position mode (3)" and not found[1]["torque"]
    assert found[2]["model_name"] == "XM430-W350" and found[2]["firmware"] == 48
    assert found[2]["present_position_ticks"] == 2048


def test_scan_with_nothing_answering_is_exit_4(monkeypatch) -> None:
    hook(monkeypatch, lambda bus: [bus.silence(i) for i in list(bus.emulator.servos)])
    r = run("scan", "--port", "virtual", "--baud", "57600")
    assert r.exit_code == 4
    assert r.stderr.strip().splitlines()[-1] == (
        "handcli: error: no servo answered on virtual at 57600 baud (check the power "
        "supply, the wiring and the USB adapter)")


# --- set-id, set-baud ---


def test_set_id_and_set_baud_write_eeprom_only_when_confirmed() -> None:
    r = run("motors", "set-id", "--port", "virtual", "--id", "2", "--new-id", "7")
    assert r.exit_code == 2 and "pass --yes" in r.stderr
    assert sorted(recently_stopped()[-1].emulator.servos) == [1, 2, 3, 4]
    r = run("motors", "set-id", "--port", "virtual", "--id", "2", "--new-id", "7", "--yes")
    assert r.exit_code == 0, r.output
    assert sorted(recently_stopped()[-1].emulator.servos) == [1, 3, 4, 7]
    r = run("motors", "set-id", "--port", "virtual", "--id", "2", "--new-id", "3", "--yes")
    assert r.exit_code == 2 and "already has it" in r.stderr
    r = run("motors", "set-id", "--port", "virtual", "--id", "9", "--new-id", "12", "--yes")
    assert r.exit_code == 4 and "no servo with id 9 answers" in r.stderr
    r = run("motors", "set-baud", "--port", "virtual", "--id", "2", "--new-baud", "1000000",
            "--yes", "--json")
    assert r.exit_code == 0, r.output
    bus = recently_stopped()[-1]
    assert bus.servo(2).table[8] == 3 and bus.servo(1).table[8] == 1
    r = run("motors", "set-baud", "--port", "virtual", "--id", "2", "--new-baud", "1234",
            "--yes")
    assert r.exit_code == 2 and "--new-baud: expected a Dynamixel baud rate" in r.stderr


def test_set_id_refuses_under_a_load(monkeypatch) -> None:
    def held(bus: EmulatedBus) -> None:
        bus.plant.params[2] = MotorPlantParams(math.pi, math.pi - 0.3, 1)
        bus.set_state(2, mode=MODE_POSITION, torque=True)

    hook(monkeypatch, held)
    r = run("motors", "set-id", "--port", "virtual", "--id", "2", "--new-id", "7", "--yes")
    assert r.exit_code == 4 and "servo id 2 holds a load" in r.stderr
    bus = recently_stopped()[-1]
    assert bus.torque_drops() == [] and sorted(bus.emulator.servos) == [1, 2, 3, 4]


def test_bring_up_commands_on_the_virtual_bus_wait_for_a_late_emulator(monkeypatch) -> None:
    """``--port virtual`` on a loaded machine: the emulator's thread answers late. Its
    replies 0.1 s late here, three times the SDK's reply timeout (2 x 16 ms + 2 ms):
    the bring-up commands, which open the bus themselves, still hear every servo
    (before: "no status packet ... after 2 tries", exit 4)."""
    def late(bus: EmulatedBus) -> None:
        bus.reply_delay_s = 0.1

    hook(monkeypatch, late)
    r = run("motors", "set-id", "--port", "virtual", "--id", "2", "--new-id", "7", "--yes")
    assert r.exit_code == 0, r.output
    assert sorted(recently_stopped()[-1].emulator.servos) == [1, 3, 4, 7]
    r = run("scan", "--port", "virtual", "--baud", "57600", "--json")
    assert r.exit_code == 0, r.output
    assert sorted(f["id"] for f in json.loads(r.stdout)["servos"]) == [1, 2, 3, 4]


# --- home: the turn count after a power cycle ---

MOTORS = [("right", 2, 1, "finger"), ("left", 3, -1, "finger")]


def _cal(zero: dict[str, float], top: float = 6.98) -> HandCalibration:
    return HandCalibration("t", {n: MotorCalibration(i, zero[n], d, 0.0, top, k)
                                 for n, i, d, k in MOTORS}, source="cal.yaml")


def test_whole_turns_picks_the_range_and_the_open_end() -> None:
    assert whole_turns(-4.45, 1, 0.0, 6.98) == 1
    assert whole_turns(4.45 - 2 * math.pi, -1, 0.0, 6.98) == -1
    assert whole_turns(0.3, 1, 0.0, 6.98) == 0            # 0.3 and 6.58 fit: the open end
    assert whole_turns(-0.1, 1, 0.0, 6.98) == 0           # nearer by moving than by turns


@pytest.mark.usefixtures("sdk_reply_timeout")  # conftest.py: the emulator answers late under load
def test_home_restores_the_turn_count_without_moving() -> None:
    """Shafts beyond one turn; a power cycle drops the count; home puts it back in the
    Homing Offset: the readings match the shafts again, nothing moves."""
    zero = {"right": 5.0, "left": 1.2}
    u_true = {"right": 2.0, "left": 1.5}
    shaft = {2: zero["right"] + u_true["right"], 3: zero["left"] - u_true["left"]}
    plant = ServoPlant({i: MotorPlantParams(shaft[i], math.inf, d) for _n, i, d, _k in MOTORS})
    with EmulatedBus([2, 3], plant) as bus:
        bus.power_cycle()
        with DynamixelHand(bus.port_path, MOTORS, _cal(zero), baud=1000000) as dyn:
            u_cycled = dyn.read()[0]
            # each reads a whole turn off (right: shaft past 4096 ticks; left: below 0)
            np.testing.assert_allclose(u_cycled, [u_true["right"] - 2 * math.pi,
                                                  u_true["left"] - 2 * math.pi],
                                       atol=2 * RAD_PER_TICK)
            extent = dict(bus.emulator.present_extent)
            reports = home_motors(dyn)
            u = dyn.read()[0]
        np.testing.assert_allclose(u, [u_true["right"], u_true["left"]], atol=2 * RAD_PER_TICK)
        by = {r.motor: r for r in reports}
        assert by["right"].turns == 1 and by["right"].homing_offset_ticks == 4096
        assert not by["right"].moved and "turn count restored" in by["right"].state
        assert bus.servo(2).homing_offset_ticks == 4096
        assert bus.emulator.present_extent == extent          # the shafts never moved
        assert bus.torque_drops() == []


@pytest.mark.usefixtures("sdk_reply_timeout")  # conftest.py: the emulator answers late under load
def test_home_moves_a_motor_outside_its_range_slowly() -> None:
    zero = {"right": math.pi + 0.15, "left": math.pi}        # right opened 0.15 past zero
    plant = ServoPlant({i: MotorPlantParams(math.pi, math.inf, d) for _n, i, d, _k in MOTORS})
    with EmulatedBus([2, 3], plant) as bus:
        with DynamixelHand(bus.port_path, MOTORS, _cal(zero), baud=1000000) as dyn:
            reports = home_motors(dyn, speed_rad_s=0.2)
            u = dyn.read()[0]
        assert reports[0].moved and reports[0].turns == 0 and not reports[1].moved
        assert u[0] == pytest.approx(0.0, abs=2 * RAD_PER_TICK)
        g = np.array([t for _s, t in bus.emulator.goal_log[2]], dtype=float) * RAD_PER_TICK
        assert np.abs(np.diff(g)).max() <= 0.2 * RAMP_STEP_S + 1.5 * RAD_PER_TICK
        assert bus.servo(2).get(102, 2) == bus.servo(2).get(38, 2)   # Goal Current back at cap


def test_cli_home_after_a_power_cycle(tmp_path: Path, monkeypatch) -> None:
    hand = load_hand("model_o")
    cal = HandCalibration("model_o", {
        m.name: MotorCalibration(m.id, (5.0 if m.direction > 0 else 1.3) if m.kind == "finger"
                                 else math.pi, m.direction, *((0.0, 6.98) if m.kind == "finger"
                                                              else (-0.6, 0.6)), m.kind)
        for m in hand.motors})
    save_calibration(cal, tmp_path / "cal.yaml")

    def wrapped(bus: EmulatedBus) -> None:   # fingers closed 2 rad, then a power cycle
        for m in hand.motors:
            if m.kind == "finger":
                bus.plant.x[m.id] = cal.motors[m.name].zero_raw_rad + m.direction * 2.0
                bus.plant.goal[m.id] = bus.plant.x[m.id]
        bus.power_cycle()

    hook(monkeypatch, wrapped)
    r = run("motors", "home", "--port", "virtual", "--calibration", str(tmp_path / "cal.yaml"),
            "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)["motors"]
    for name in ("right", "left", "thumb"):
        assert out[name]["u_rad"] == pytest.approx(2.0, abs=2 * RAD_PER_TICK), (name, out[name])
        assert "turn count restored" in out[name]["state"]
    assert out["abduction"]["state"] == "in range"
    assert all(not s.moving for s in recently_stopped()[-1].final_state.values())


# --- grasp ---


def test_grasp_closes_to_contact_and_holds() -> None:
    r = run("grasp", "--port", "virtual", "--hand", "model_o", "--speed", "1", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    # the virtual object sits 1.0 rad past each tendon's taut point (0.2 rad of slack)
    for name in ("right", "left", "thumb"):
        assert out["contact"][name] is True
        assert 1.15 < out["motors"][name]["u_rad"] < 1.3
        assert out["motors"][name]["current_A"] >= 0.4
    bus = recently_stopped()[-1]
    assert all(s.torque_on and not s.moving for s in bus.final_state.values())
    assert all(s.goal_current_A == pytest.approx(0.5, abs=0.003)
               for s in bus.final_state.values())


def test_a_finger_without_contact_exits_5_and_opens_back(monkeypatch) -> None:
    def no_object_for_thumb(bus: EmulatedBus) -> None:
        p = bus.plant.params[4]
        bus.plant.params[4] = MotorPlantParams(p.position_raw_rad, p.taut_raw_rad, p.close_sign,
                                               spring_max_A=0.3)

    hook(monkeypatch, no_object_for_thumb)
    r = run("grasp", "--port", "virtual", "--speed", "1")
    assert r.exit_code == 5, r.output
    line = r.stderr.strip().splitlines()[-1]
    assert line.startswith("handcli: error: finger motor 'thumb' found no contact: it closed "
                           "to 6.98 rad") and "opened back" in line
    bus = recently_stopped()[-1]
    for i in (2, 3, 4):
        s = bus.final_state[i]
        assert not s.moving and abs(s.present_ticks - 2048) <= 3


def _held_in_position_mode(bus: EmulatedBus) -> None:
    """Another program left the fingers holding in position mode, 0.3 rad past taut."""
    for i, d in ((2, 1), (3, -1), (4, 1)):
        bus.plant.params[i] = MotorPlantParams(math.pi, math.pi - d * 0.3, d)
        bus.set_state(i, mode=MODE_POSITION, torque=True)


def test_grasp_open_releases_a_position_mode_grasp_without_dropping_torque(
        monkeypatch, tmp_path: Path) -> None:
    hand = load_hand("model_o")
    cal = HandCalibration("model_o", {     # zeros where the tendons are just taut
        m.name: MotorCalibration(m.id, math.pi - m.direction * 0.3 if m.kind == "finger"
                                 else math.pi, m.direction,
                                 *((0.0, 6.98) if m.kind == "finger" else (-0.6, 0.6)), m.kind)
        for m in hand.motors})
    save_calibration(cal, tmp_path / "cal.yaml")
    hook(monkeypatch, _held_in_position_mode)
    r = run("grasp", "--port", "virtual", "--open", "--calibration", str(tmp_path / "cal.yaml"),
            "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["opened"] == pytest.approx(
        {"right": 0.0, "left": 0.0, "thumb": 0.0}, abs=2 * RAD_PER_TICK)
    bus = recently_stopped()[-1]
    assert bus.torque_drops() == []
    for i, d in ((2, 1), (3, -1), (4, 1)):
        s = bus.final_state[i]
        assert s.torque_on and s.mode == MODE_POSITION and not s.moving
        assert abs(s.present_ticks * RAD_PER_TICK - (math.pi - d * 0.3)) <= 2 * RAD_PER_TICK


@pytest.mark.usefixtures("sdk_reply_timeout")  # conftest.py: the emulator answers late under load
def test_grasp_open_without_a_calibration_opens_until_unloaded() -> None:
    plant = ServoPlant({i: MotorPlantParams(math.pi, math.pi - d * 0.3, d)
                        for i, d in ((2, 1), (3, -1), (4, 1))})
    with EmulatedBus([2, 3, 4], plant) as bus:
        _held_in_position_mode(bus)
        motors = [("right", 2, 1, "finger"), ("left", 3, -1, "finger"), ("thumb", 4, 1, "finger")]
        with DynamixelHand(bus.port_path, motors, None, baud=1000000) as dyn:
            open_grasp(dyn, speed_rad_s=0.5)
            _u, _v, cur = dyn.read_raw()
        assert bus.torque_drops() == [] and np.all(np.abs(cur) < 0.05)
        for i, d in ((2, 1), (3, -1), (4, 1)):
            past = -d * (bus.servo(i).present_ticks * RAD_PER_TICK - (math.pi - d * 0.3))
            assert 0.05 < past < 0.2, (i, past)        # just past taut: slack, 0.1 rad more


# --- the setup's servo ids ---


def test_setup_motor_ids_rename_the_hand_and_reach_the_bus(tmp_path: Path) -> None:
    hand = load_hand("model_o")
    s = parse_setup({"motor_ids": {"right": 12, "thumb": 14}}, "lab.yaml")
    h = apply_motor_ids(hand, s)
    assert [m.id for m in h.motors] == [1, 12, 3, 14] and [m.id for m in hand.motors] == \
        [1, 2, 3, 4]
    with pytest.raises(SetupError, match=r"lab.yaml: motor_ids.pinky: expected a motor of "
                                         "hand model_o"):
        apply_motor_ids(hand, parse_setup({"motor_ids": {"pinky": 3}}, "lab.yaml"))
    with pytest.raises(SetupError, match="motor 'right' would share id 3"):
        apply_motor_ids(hand, parse_setup({"motor_ids": {"right": 3}}, "lab.yaml"))
    with pytest.raises(SetupError, match=r"motor_ids\.left: expected a unique servo id"):
        parse_setup({"motor_ids": {"right": 5, "left": 5}}, "lab.yaml")
    (tmp_path / "handcli.yaml").write_text("port: virtual\nmotor_ids: {right: 12, thumb: 14}\n")
    r = run("scan", "--setup", str(tmp_path / "handcli.yaml"), "--baud", "57600", "--json")
    assert r.exit_code == 0, r.output
    assert [f["id"] for f in json.loads(r.stdout)["servos"]] == [1, 3, 12, 14]
