"""DynamixelHand through the real dynamixel_sdk against the servo emulator on a pty.

No check depends on the wall clock: the emulated servos move on a simulated clock that
only the test advances (:func:`settle`, :func:`advance`), and the SDK waits up to
about 0.2 s (not its default 34 ms) for a status packet, so that a serving thread
starved on a loaded machine still answers in time; retries are counted in packets.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import math
import os

import numpy as np
import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from handcli.devices.calibration import HandCalibration, MotorCalibration
from handcli.devices.dynamixel import (
    DynamixelHand,
    _port_error,
    decode_hardware_error,
    motor_to_raw_rad,
    open_port,
    raw_rad_to_ticks,
    raw_to_motor_rad,
    safe_ticks,
    ticks_to_raw_rad,
)
from handcli.devices.servo_emulator import (
    ADDR_TORQUE_ENABLE,
    CURRENT_UNIT_A,
    INST_SYNC_READ,
    RAD_PER_TICK,
    EmulatedBus,
    MotorPlantParams,
    ServoPlant,
)
from handcli.errors import CalibrationError, DeviceError, InputError, SafetyError

pytestmark = pytest.mark.usefixtures("sdk_reply_timeout")

MOTORS = [("abduction", 1, 1), ("right", 2, 1), ("left", 3, -1), ("thumb", 4, 1)]
ZEROS = {"abduction": math.pi, "right": 3.4, "left": 2.9, "thumb": 3.3}


def make_cal(lo: float = 0.0, hi: float = 2.0) -> HandCalibration:
    return HandCalibration("test_hand", {
        n: MotorCalibration(i, ZEROS[n], d, -0.5 if n == "abduction" else lo,
                            0.5 if n == "abduction" else hi,
                            "abduction" if n == "abduction" else "finger")
        for n, i, d in MOTORS}, source="cal.yaml")


class SimClock:
    """The emulated servos' time (s): it moves only when a test advances it."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


@pytest.fixture
def bus():
    plant = ServoPlant({i: MotorPlantParams(math.pi, math.inf, d) for _n, i, d in MOTORS})
    with EmulatedBus([i for _n, i, _d in MOTORS], plant, clock=SimClock()) as b:
        yield b
    assert b.error is None


@pytest.fixture
def hand(bus):
    with DynamixelHand(bus.port_path, MOTORS, make_cal(), baud=1000000) as h:
        yield h


def sync(hand):
    """A round trip after a broadcast (sync write has no reply): once the pings are
    answered, the emulator has executed everything sent before them."""
    hand.ping_all()


def advance(bus, dt_s):
    """Move the emulated servos ``dt_s`` seconds of simulated time forward."""
    with bus.lock:
        bus.emulator.clock.now_s += dt_s
        bus.emulator.tick()


def settle(bus, pred, within_s=5.0, step_s=0.01):
    """Advance the simulated clock in ``step_s`` steps until ``pred()`` holds; False if
    it does not within ``within_s`` of simulated time."""
    for _ in range(round(within_s / step_s)):
        if pred():
            return True
        advance(bus, step_s)
    return pred()


# --- pure conversions ---


@settings(max_examples=100, deadline=None)
@given(st.integers(-1_000_000, 1_000_000))
def test_ticks_rad_round_trip(ticks):
    assert raw_rad_to_ticks(ticks_to_raw_rad(ticks)) == ticks
    assert ticks_to_raw_rad(4096) == pytest.approx(2 * math.pi)


@settings(max_examples=100, deadline=None)
@given(st.floats(-3, 3), st.floats(0, 7), st.sampled_from([1, -1]))
def test_zero_and_direction_round_trip(u, zero, d):
    raw = motor_to_raw_rad(u, zero, d)
    assert raw == pytest.approx(zero + d * u)
    assert raw_to_motor_rad(raw, zero, d) == pytest.approx(u, abs=1e-12)


def test_safe_ticks_never_round_outside_the_range(rng):
    zero = rng.uniform(0, 6, 500)
    d = rng.choice([-1.0, 1.0], 500)
    lo = rng.uniform(-1, 0, 500)
    hi = rng.uniform(0.01, 3, 500)
    u = np.where(rng.random(500) < 0.5, lo, hi)  # exactly on the edges
    t = safe_ticks(u, zero, d, lo, hi)
    u_sent = raw_to_motor_rad(t * RAD_PER_TICK, zero, d)
    assert np.all(u_sent >= lo - 1e-9) and np.all(u_sent <= hi + 1e-9)
    assert np.all(np.abs(u_sent - u) <= RAD_PER_TICK + 1e-9)


def test_decode_hardware_error():
    assert decode_hardware_error(0) == []
    assert decode_hardware_error(0x24) == ["overheating", "overload"]
    assert decode_hardware_error(0x3D) == ["input voltage", "overheating", "motor encoder",
                                           "electrical shock", "overload"]


# --- round trips on the bus ---


def test_ping_mode_and_current_limit(hand, bus):
    assert hand.ping_all() == dict.fromkeys(ZEROS, 1020)
    limit = hand.set_current_based_position_mode()
    units = round(0.4 * 2.3 / 2.69e-3)
    assert limit == pytest.approx(units * CURRENT_UNIT_A)
    for _n, i, _d in MOTORS:
        s = bus.servo(i)
        assert (s.mode, s.get(38, 2), s.get(102, 2), s.torque_on) == (5, units, units, False)
    # works again with torque on: the driver turns it off first (EEPROM rule)
    hand.torque(True)
    assert hand.set_current_based_position_mode(0.5) == pytest.approx(186 * CURRENT_UNIT_A)
    with pytest.raises(InputError, match="current limit"):
        hand.set_current_based_position_mode(5.0)


def test_command_applies_zero_and_direction(hand, bus):
    hand.set_current_based_position_mode()
    hand.torque(True)
    u = np.array([0.1, 0.5, 0.7, 1.2])
    res = hand.command(u)
    sync(hand)
    for (n, i, d), uk, t in zip(MOTORS, u, res.ticks, strict=True):
        expected = round((ZEROS[n] + d * uk) / RAD_PER_TICK)
        assert bus.servo(i).goal_ticks == expected == t
    assert res.clamped == {}
    assert settle(bus, lambda: np.allclose(hand.read()[0], u, atol=1.5 * RAD_PER_TICK))
    pos, vel, cur = hand.read()
    assert pos.shape == vel.shape == cur.shape == (4,)
    # present raw position of "left" (direction -1) is below its zero
    raw, _, _ = hand.read_raw()
    assert raw[2] == pytest.approx(ZEROS["left"] - 0.7, abs=1.5 * RAD_PER_TICK)
    # a partial command moves only that motor
    hand.command({"thumb": 0.2})
    sync(hand)
    assert bus.servo(4).goal_ticks == round((ZEROS["thumb"] + 0.2) / RAD_PER_TICK)
    assert bus.servo(2).goal_ticks == res.ticks[1]


def test_velocity_and_current_signs_follow_direction(bus):
    plant = bus.plant
    plant.params[3] = MotorPlantParams(math.pi, ZEROS["left"], -1, 2.0)  # left tendon
    with DynamixelHand(bus.port_path, MOTORS, make_cal(), baud=1000000) as h:
        h.set_current_based_position_mode()
        h.torque(True)
        h.command({"left": 0.3})  # closing 0.3 past its zero = taut point
        assert settle(bus, lambda: abs(h.read()[0][2] - 0.3) < 2 * RAD_PER_TICK)
        _pos, _vel, cur = h.read()
        assert cur[2] == pytest.approx(2.0 * 0.3, abs=0.01)  # positive: resisting closing
        raw_cur = h.read_raw()[2]
        assert raw_cur[2] < 0  # the servo itself pushes toward negative raw


def test_refuses_out_of_range_without_sending(hand, bus):
    hand.torque(True)
    before = {i: bus.servo(i).goal_ticks for _n, i, _d in MOTORS}
    n_packets = bus.packets_received
    for bad in ({"right": 2.5}, {"left": -0.01}, [0.0, 0.1, 0.1, 99.0], {"thumb": float("nan")}):
        with pytest.raises(SafetyError) as exc:
            hand.command(bad)
        msg = str(exc.value)
        assert "\n" not in msg and "nothing was sent" in msg
    with pytest.raises(SafetyError) as exc:
        hand.command({"right": 2.5})
    assert "outside its calibrated safe range [0.0000, 2.0000] rad (cal.yaml)" in str(exc.value)
    sync(hand)
    assert bus.packets_received == n_packets + 4  # the 4 pings of sync() only
    assert {i: bus.servo(i).goal_ticks for _n, i, _d in MOTORS} == before
    assert SafetyError.exit_code == 2 and issubclass(SafetyError, InputError)
    with pytest.raises(InputError, match="unknown motor 'pinky'"):
        hand.command({"pinky": 0.1})
    with pytest.raises(InputError, match="expected 4 motor positions"):
        hand.command([0.1, 0.2])


def test_clamp_when_asked(hand, bus):
    hand.torque(True)
    res = hand.command({"right": 2.5, "left": -0.2, "thumb": 1.0}, clamp=True)
    sync(hand)
    assert res.clamped == {"right": (2.5, 2.0), "left": (-0.2, 0.0)}
    assert bus.servo(2).goal_ticks * RAD_PER_TICK - ZEROS["right"] <= 2.0 + 1e-12
    assert -(bus.servo(3).goal_ticks * RAD_PER_TICK - ZEROS["left"]) >= -1e-12


def test_calibration_must_match_the_motors(bus):
    cal = make_cal()
    cal.motors["left"] = MotorCalibration(3, 2.9, 1, 0.0, 2.0)
    with pytest.raises(CalibrationError, match=r"cal.yaml: motors.left.direction: expected -1"):
        DynamixelHand(bus.port_path, MOTORS, cal)
    cal.motors["left"] = MotorCalibration(9, 2.9, -1, 0.0, 2.0)
    with pytest.raises(CalibrationError, match=r"motors.left.id: expected 3.*found 9"):
        DynamixelHand(bus.port_path, MOTORS, cal)
    del cal.motors["left"]
    with pytest.raises(CalibrationError, match="expected a calibration for motor 'left'"):
        DynamixelHand(bus.port_path, MOTORS, cal)
    with pytest.raises(InputError, match=r"Protocol 1\.0"):
        DynamixelHand(bus.port_path, MOTORS, None, protocol=1.0)
    with DynamixelHand(bus.port_path, MOTORS, None) as h, pytest.raises(InputError,
                                                                       match="no calibration"):
        h.command([0, 0, 0, 0])


# --- port faults ---


def test_missing_port():
    h = DynamixelHand("/dev/ttyUSB9", MOTORS, make_cal())
    with pytest.raises(DeviceError) as exc:
        h.open()
    assert str(exc.value) == "no such serial port /dev/ttyUSB9"
    assert exc.value.exit_code == 4


def test_busy_port(bus):
    fd = os.open(bus.port_path, os.O_RDWR | os.O_NOCTTY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # another process holds it
        with pytest.raises(DeviceError, match=r"^serial port /dev/\S+ is busy"):
            DynamixelHand(bus.port_path, MOTORS, make_cal()).open()
    finally:
        os.close(fd)
    with DynamixelHand(bus.port_path, MOTORS, make_cal()) as h:  # free again
        assert h.ping_all()["right"] == 1020
        with pytest.raises(DeviceError, match="busy"):  # one hand per port
            DynamixelHand(bus.port_path, MOTORS, make_cal()).open()


def test_permission_and_other_open_errors_are_one_line():
    # pyserial's own exception shape (running as root, a real EACCES cannot be produced)
    exc = serial.SerialException(errno.EACCES, "could not open port /dev/ttyUSB0: [Errno 13] "
                                 "Permission denied: '/dev/ttyUSB0'")
    assert str(_port_error("/dev/ttyUSB0", exc)).startswith(
        "permission denied on serial port /dev/ttyUSB0")
    busy = serial.SerialException(errno.EBUSY, "could not open port: Device or resource busy")
    assert "is busy" in str(_port_error("/dev/ttyUSB0", busy))
    other = _port_error("/dev/x", serial.SerialException("weird\nsecond line"))
    assert "\n" not in str(other)


def test_bad_baud(bus):
    with pytest.raises(InputError, match="baud rate"):
        DynamixelHand(bus.port_path, MOTORS, make_cal(), baud=12345).open()


# --- bus faults: one line, bounded retries, safe state ---


def _engaged(hand, bus, u=(0.0, 0.4, 0.4, 0.4)):
    hand.set_current_based_position_mode()
    hand.torque(True)
    hand.command(np.array(u))
    assert settle(bus, lambda: np.allclose(hand.read()[0], u, atol=2 * RAD_PER_TICK))


def _holding(bus, ids):
    """Torque on and at the goal (after settling: a moving motor stops where it was read)."""
    for i in ids:
        s = bus.servo(i)
        assert s.torque_on, i
        assert settle(bus, lambda s=s: abs(s.goal_ticks - s.present_ticks) <= 1), i


def test_silent_servo_gives_one_line_error_and_others_hold(hand, bus):
    _engaged(hand, bus)
    bus.silence(3)
    with bus.lock:
        bus.emulator.instructions.clear()
    with pytest.raises(DeviceError) as exc:
        hand.read()
    with bus.lock:
        sync_reads = [i for i in bus.emulator.instructions if i[1] == INST_SYNC_READ]
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith("no status packet from motor 'left' (id 3) on ")
    assert "after 3 tries" in msg and "holding: abduction, right, thumb" in msg
    assert "unreachable: left" in msg
    assert len(sync_reads) == hand.retries == 3  # bounded: three tries, then the safe stop
    _holding(bus, [1, 2, 4])


@contextlib.contextmanager
def _engaged_on_its_own_bus(**bus_kwargs):
    """An engaged hand on an emulated bus of its own (its clock a SimClock): (bus, hand,
    each motor's present ticks by id); the bus must end without an error."""
    plant = ServoPlant({i: MotorPlantParams(math.pi, math.inf, d) for _n, i, d in MOTORS})
    with EmulatedBus([i for _n, i, _d in MOTORS], plant, clock=SimClock(),
                     **bus_kwargs) as bus, \
            DynamixelHand(bus.port_path, MOTORS, make_cal(), baud=1000000) as hand:
        _engaged(hand, bus)
        with bus.lock:
            present = {i: bus.servo(i).present_ticks for _n, i, _d in MOTORS}
        yield bus, hand, present
    assert bus.error is None


def _held_where_they_were(bus, present):
    """Every motor's torque on and its goal where it stood (``present``, ticks by id)."""
    with bus.lock:
        for _n, i, _d in MOTORS:
            s = bus.servo(i)
            assert s.torque_on, i
            assert abs(s.goal_ticks - present[i]) <= 1, (i, s.goal_ticks, present[i])


def test_the_safe_stop_after_an_interrupted_sync_read_holds_where_the_motors_are():
    """Ctrl-C while the driver waits for a sync read's replies: they still come, late
    (here 50 ms, a busy machine). The safe stop waits them out before its first packet;
    read as its answer, the abduction motor's 10-byte state would have been taken for
    its Present Position and written back as the goal to hold."""
    with _engaged_on_its_own_bus(reply_delay_s=0.05) as (bus, hand, present):
        def interrupted(*_args):
            raise KeyboardInterrupt
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(hand._ph, "readRx", interrupted)
            with pytest.raises(KeyboardInterrupt):
                hand.read()
        report = hand.stop()
        assert report == dict.fromkeys(hand.motor_names, "holding")
        _held_where_they_were(bus, present)


def test_the_safe_stop_after_a_timed_out_read_waits_for_its_late_reply():
    """A read of the abduction motor's Torque Enable (1 byte) times out and its reply
    comes later (0.5 s, a starved emulator thread): the safe stop that follows waits it
    out, and does not take it for the same motor's 4-byte Present Position."""
    with _engaged_on_its_own_bus() as (bus, hand, present):
        hand._port.reply_margin_ms = 1000.0       # the drain outlasts the late reply
        bus.reply_delay_s = 0.5                   # past the 202 ms reply timeout
        hand.retries = 1
        with pytest.raises(DeviceError, match="no status packet"):
            hand._read(0, ADDR_TORQUE_ENABLE, 1, "reading Torque Enable", safe_stop=False)
        bus.reply_delay_s = 0.0
        hand.retries = 3
        assert hand.stop() == dict.fromkeys(hand.motor_names, "holding")
        _held_where_they_were(bus, present)


def test_a_retried_sync_read_does_not_take_the_late_replies_of_the_try_before():
    """The first sync read's replies come late (0.5 s, past the reply timeout), while
    the motors move to a new goal before the retry: the retry waits the late replies out
    and returns where the motors are then. Read as the retry's, the late replies would
    give where they were, and every later read would come one set of replies late."""
    import dynamixel_sdk as sdk

    plant = ServoPlant({i: MotorPlantParams(math.pi, math.inf, d) for _n, i, d in MOTORS})
    with EmulatedBus([i for _n, i, _d in MOTORS], plant, clock=SimClock()) as bus, \
            DynamixelHand(bus.port_path, MOTORS, make_cal(), baud=1000000) as hand:
        _engaged(hand, bus)
        hand._port.reply_margin_ms = 1000.0       # the drain outlasts the late replies
        u1 = np.array([0.0, 0.6, 0.5, 0.3])
        hand.command(u1)
        sync(hand)
        send = sdk.GroupSyncRead.txPacket
        sent: list[int] = []

        def first_late(gsr):
            sent.append(1)
            if len(sent) == 1:
                bus.reply_delay_s = 0.5
            elif len(sent) == 2:
                bus.reply_delay_s = 0.0
                advance(bus, 2.0)                 # the motors reach the new goal
            return send(gsr)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(sdk.GroupSyncRead, "txPacket", first_late)
            pos = hand.read()[0]
        assert len(sent) == 2
        np.testing.assert_allclose(pos, u1, atol=2 * RAD_PER_TICK)
        np.testing.assert_allclose(hand.read()[0], u1, atol=2 * RAD_PER_TICK)
    assert bus.error is None


def test_transient_silence_is_retried(hand, bus):
    _engaged(hand, bus)
    bus.silence(4, packets=2)  # two sync reads lost, the third answers
    pos, _, _ = hand.read()
    assert pos[3] == pytest.approx(0.4, abs=2 * RAD_PER_TICK)


def test_corrupt_replies_give_crc_error(hand, bus):
    _engaged(hand, bus)
    bus.corrupt(2)
    with pytest.raises(DeviceError, match=r"^corrupt status packet \(CRC error\) from motor "
                       r"'right' \(id 2\) .*after 3 tries") as exc:
        hand.read()
    assert "\n" not in str(exc.value)
    bus.clear_faults()
    _holding(bus, [1, 3, 4])  # right answered its hold writes with bad CRC: still executed


def test_hardware_alert_decoded_and_safe_state(hand, bus):
    _engaged(hand, bus)
    bus.hardware_alert(4, "overload", "overheating")
    with pytest.raises(DeviceError) as exc:
        hand.read()
    msg = str(exc.value)
    assert msg.startswith("hardware error on motor 'thumb' (id 4): overheating, overload")
    assert "holding: abduction, right, left" in msg and "torque off: thumb" in msg
    assert "\n" not in msg
    _holding(bus, [1, 2, 3])
    assert not bus.servo(4).torque_on
    assert hand.hardware_errors() == {"abduction": [], "right": [], "left": [],
                                      "thumb": ["overheating", "overload"]}
    hand.reboot("thumb")
    assert hand.hardware_errors()["thumb"] == []


def test_input_voltage_alert_on_a_write(hand, bus):
    _engaged(hand, bus)
    bus.hardware_alert(1, "input voltage")
    with pytest.raises(DeviceError, match=r"hardware error on motor 'abduction' \(id 1\): "
                       "input voltage"):
        hand.torque(True)


def test_release_safe_state(bus):
    with DynamixelHand(bus.port_path, MOTORS, make_cal(), safe_state="release") as h:
        _engaged(h, bus)
        bus.silence(2)
        with pytest.raises(DeviceError, match="released: abduction, left, thumb"):
            h.read()
    assert [bus.servo(i).torque_on for i in (1, 3, 4)] == [False, False, False]


def test_stop_hold_and_release(hand, bus):
    _engaged(hand, bus)
    hand.command({"right": 1.5})
    sync(hand)
    advance(bus, 0.05)  # moving when Ctrl-C comes: 4.8 rad/s x 0.05 s of the 1.1 rad to go
    report = hand.stop()
    assert report == dict.fromkeys(ZEROS, "holding")
    _holding(bus, [1, 2, 3, 4])
    stopped_at = bus.servo(2).goal_ticks * RAD_PER_TICK - ZEROS["right"]
    assert 0.4 + 0.2 < stopped_at < 0.4 + 0.3  # stopped short, where it was
    # Ctrl-C in the middle of an SDK transaction leaves the port flagged in use
    hand._ph.readTx(hand._port, 2, 132, 4)  # a request whose reply is never read
    hand._port.is_using = True
    assert hand.stop() == dict.fromkeys(ZEROS, "holding")
    assert hand.stop("release") == dict.fromkeys(ZEROS, "released")
    assert not any(bus.servo(i).torque_on for i in (1, 2, 3, 4))
    with pytest.raises(InputError):
        hand.stop("drop")


def test_stop_before_torque_leaves_motors_limp(hand, bus):
    assert hand.stop() == dict.fromkeys(ZEROS, "torque off")
    assert not any(bus.servo(i).torque_on for i in (1, 2, 3, 4))


def test_open_port_virtual_and_real():
    with open_port("/dev/ttyUSB0") as p:
        assert p == "/dev/ttyUSB0"
    motors = [("abduction", 1, 1, "abduction"), ("right", 2, 1, "finger"),
              ("left", 3, -1, "finger")]
    from handcli.devices.servo_emulator import running_bus

    with open_port("virtual", motors) as path:
        bus = running_bus(path)
        assert bus is not None and sorted(bus.emulator.servos) == [1, 2, 3]
        assert bus.plant.params[3].taut_raw_rad == pytest.approx(math.pi - 0.2)
        assert math.isinf(bus.plant.params[1].taut_raw_rad)
        with DynamixelHand(path, motors, None) as h:
            assert h.ping_all() == {"abduction": 1020, "right": 1020, "left": 1020}
    assert running_bus(path) is None
    with pytest.raises(InputError), open_port("virtual", []):
        pass


def test_the_safe_stop_tries_again_when_its_own_read_is_answered_late():
    """On a loaded machine the safe stop's first read (the abduction motor's Present
    Position) is answered after its timeout (0.5 s against 202 ms). One try reported that
    motor unreachable; the second, after the late reply is drained, holds it where it
    is, and the others after it."""
    import dynamixel_sdk as sdk

    with _engaged_on_its_own_bus() as (bus, hand, present):
        hand._port.reply_margin_ms = 1000.0       # the drain outlasts the late reply
        read4 = sdk.PacketHandler(2.0).__class__.read4ByteTxRx
        calls: list[int] = []

        def first_late(ph, port, dxl_id, addr):
            calls.append(dxl_id)
            bus.reply_delay_s = 0.5 if len(calls) == 1 else 0.0
            try:
                return read4(ph, port, dxl_id, addr)
            finally:
                bus.reply_delay_s = 0.0
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(type(hand._ph), "read4ByteTxRx", first_late)
            report = hand.stop()
        assert calls[:2] == [1, 1]                # the abduction motor, tried twice
        assert report == dict.fromkeys(hand.motor_names, "holding")
        _held_where_they_were(bus, present)
