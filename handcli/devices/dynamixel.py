"""Dynamixel hand driver over the real ``dynamixel_sdk`` (XM430, Protocol 2.0).

Motor positions are ``u``: rad of the motor shaft from the calibrated zero, positive
closing (see :mod:`handcli.devices.calibration`)::

    raw_rad = zero_raw_rad + direction * u,   ticks = raw_rad * 4096 / (2 pi)

Safety rules:

* every command is checked against the calibrated safe range ``[min_rad, max_rad]``
  before anything is sent; outside it the command is refused (:class:`SafetyError`)
  unless ``clamp=True`` is asked, in which case it is clamped and the clamping is
  reported in the returned :class:`CommandResult`;
* communication faults are retried a bounded number of times (``retries``); then, and
  on any hardware alert, the motors are put in the configured safe state ("hold":
  torque on at their present position; "release": torque off) and a one-line
  :class:`DeviceError` is raised;
* :meth:`DynamixelHand.stop` (for Ctrl-C) does the same without raising;
* torque is never turned off under a held grasp: the Operating Mode and the Current
  Limit are EEPROM (writable with torque off only), so
  :meth:`DynamixelHand.set_current_based_position_mode` first reads every motor
  (:meth:`DynamixelHand.read_states`) and, when a motor that needs reconfiguring holds a
  load (torque on and a present current of at least ``HOLD_LOAD_A``, or a finger
  closed past its calibrated zero), changes nothing and raises :class:`GraspHeldError`
  saying how to release the grasp. What the servo allows with torque on (Goal
  Current, RAM) is written without touching torque.

Sync write (Goal Position) is a broadcast without a status packet, so a servo that
has gone silent is noticed at the next read, not at the write.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from handcli.devices.servo_emulator import (
    ADDR_BAUD_RATE,
    ADDR_CURRENT_LIMIT,
    ADDR_FIRMWARE_VERSION,
    ADDR_GOAL_CURRENT,
    ADDR_GOAL_POSITION,
    ADDR_HARDWARE_ERROR_STATUS,
    ADDR_HOMING_OFFSET,
    ADDR_MOVING,
    ADDR_OPERATING_MODE,
    ADDR_PRESENT_CURRENT,
    ADDR_PRESENT_POSITION,
    ADDR_TORQUE_ENABLE,
    ADDR_VELOCITY_LIMIT,
    BAUD_CODES,
    CURRENT_UNIT_A,
    HW_ERROR_BITS,
    MODE_CURRENT,
    MODE_CURRENT_BASED_POSITION,
    MODE_EXTENDED_POSITION,
    MODE_POSITION,
    MODE_PWM,
    MODE_VELOCITY,
    RAD_PER_TICK,
    TICKS_PER_REV,
    VELOCITY_UNIT_RAD_S,
    EmulatedBus,
    MotorPlantParams,
    ServoPlant,
)
from handcli.errors import CalibrationError, DeviceError, InputError, SafetyError

if TYPE_CHECKING:
    import numpy as np

    from handcli.devices.calibration import HandCalibration
    from handcli.devices.servo_emulator import Plant

XM430_W350_STALL_A = 2.3
MAX_CURRENT_LIMIT_A = 1193 * CURRENT_UNIT_A  # XM430-W350 Current Limit maximum (3.21 A)
STATE_ADDR = ADDR_PRESENT_CURRENT  # sync read 126..135: current (2), velocity (4), position (4)
STATE_LEN = 10
SAFE_STATES = ("hold", "release")
RAMP_STEP_S = 0.02
"""A ramp's goal advances at most speed x this per write: a slow loop slows the ramp
down instead of making the goal jump."""
READ_WAIT_S = 0.0005
"""Longest a serial read waits for the bytes it asked for, s (the SDK's packet timeouts
are 10 ms and more; see :meth:`DynamixelHand.open`)."""
STILL_SPEED_RAD_S = 0.05
"""A motor slower than this is still (motion has ended)."""
HOLD_LOAD_A = 0.05
"""A motor with torque on and at least this present current holds a load (a grasp)."""
HOLD_CLOSED_RAD = 0.2
"""A finger motor with torque on this far past its calibrated zero holds a grasp."""
MODE_NAMES = {MODE_CURRENT: "current", MODE_VELOCITY: "velocity", MODE_POSITION: "position",
              MODE_EXTENDED_POSITION: "extended position",
              MODE_CURRENT_BASED_POSITION: "current-based position", MODE_PWM: "PWM"}
"""Operating Mode (address 11) -> name."""
STATUS_ERRORS = {1: "result fail", 2: "instruction error", 3: "CRC error (on the servo side)",
                 4: "data range error", 5: "data length error", 6: "data limit error",
                 7: "access error"}


# --- pure conversions -------------------------------------------------------------------


def ticks_to_raw_rad(ticks: Any) -> Any:
    """Present/Goal Position ticks -> raw rad (4096 ticks per turn); arrays broadcast."""
    return ticks * RAD_PER_TICK


def raw_rad_to_ticks(raw_rad: Any) -> Any:
    """Raw rad -> nearest ticks (int64 array, or int for a scalar)."""

    t = np.rint(np.asarray(raw_rad, dtype=float) / RAD_PER_TICK).astype(np.int64)
    return int(t) if t.ndim == 0 else t


def motor_to_raw_rad(u: Any, zero_raw_rad: Any, direction: Any) -> Any:
    """u (rad from the calibrated zero) -> raw rad: ``zero + direction * u``."""
    return zero_raw_rad + direction * u


def raw_to_motor_rad(raw_rad: Any, zero_raw_rad: Any, direction: Any) -> Any:
    """raw rad -> u: ``direction * (raw - zero)``."""
    return direction * (raw_rad - zero_raw_rad)


def mode_name(mode: int) -> str:
    """Operating Mode value -> 'position mode (3)' etc."""
    return f"{MODE_NAMES.get(int(mode), 'unknown')} mode ({int(mode)})"


def decode_hardware_error(bits: int) -> list[str]:
    """Hardware Error Status (address 70) -> names, e.g. 0x24 -> ['overheating', 'overload']."""
    return [name for name, b in HW_ERROR_BITS.items() if bits & (1 << b)]


def safe_ticks(u: Any, zero_raw_rad: Any, direction: Any, lo: Any, hi: Any) -> Any:
    """Goal ticks for u, rounded to the nearest tick whose u stays inside [lo, hi].

    All arrays (n,). ``u`` must already be inside [lo, hi].
    """

    raw = motor_to_raw_rad(u, zero_raw_rad, direction)
    t = np.rint(raw / RAD_PER_TICK)
    raw_lo = np.minimum(motor_to_raw_rad(lo, zero_raw_rad, direction),
                        motor_to_raw_rad(hi, zero_raw_rad, direction))
    raw_hi = np.maximum(motor_to_raw_rad(lo, zero_raw_rad, direction),
                        motor_to_raw_rad(hi, zero_raw_rad, direction))
    t = np.clip(t, np.ceil(raw_lo / RAD_PER_TICK - 1e-9), np.floor(raw_hi / RAD_PER_TICK + 1e-9))
    return t.astype(np.int64)


# --- ports ------------------------------------------------------------------------------


def _as_specs(motors: Sequence[Any]) -> list[tuple[str, int, int, str]]:
    """(name, id, direction, kind) from tuples (name, id, direction[, kind]) or Motor objects."""
    out = []
    for m in motors:
        if isinstance(m, tuple | list):
            name, mid, d = m[0], m[1], m[2]
            kind = m[3] if len(m) > 3 else "finger"
        else:
            name, mid, d, kind = m.name, m.id, m.direction, getattr(m, "kind", "finger")
        out.append((str(name), int(mid), int(d), str(kind)))
    return out


virtual_bus_hook: Callable[[EmulatedBus], None] | None = None
"""Called with every bus :func:`open_port` starts for ``"virtual"``, before the port is
yielded: a test puts the emulated servos in a state (another program's leftovers, a
reversed finger's plant) for a CLI command to meet."""


VIRTUAL_TIMEOUT_MARGIN_MS = 1000.0
"""Extra status-packet timeout on a port that :func:`open_port` serves for
``"virtual"``. The SDK waits 2 x 16 ms (its USB latency timer) + the bytes' time for a
reply; the in-process emulator answers in about 0.3 ms, but on a loaded machine its
thread can wait longer than that for a CPU, and a few timeouts in a row end the
command. A real bus keeps the SDK's timing."""

_VIRTUAL_PORTS: set[str] = set()
"""The port paths :func:`open_port` serves for ``"virtual"`` now (this process)."""


VIRTUAL_SPRING_MAX_A = 0.3
"""Virtual bus: a freely closing finger pulls at most this much (its springs)."""
VIRTUAL_OBJECT_RAD = 1.0
"""Virtual bus: the object is this far (rad of closing) past the taut point of every
finger, so that ``handcli grasp --port virtual`` finds contact."""


@contextlib.contextmanager
def open_port(port_spec: str, motors: Sequence[Any] = (), plant: Plant | None = None,
              slack_rad: float = 0.2, baud: int = 57600,
              clock: Callable[[], float] | None = None) -> Iterator[str]:
    """Yield a real serial port path for ``port_spec``.

    ``"virtual"`` starts an in-process :class:`~handcli.devices.servo_emulator.EmulatedBus`
    with the given motors' ids (tuples (name, id, direction[, kind]) or hand-description
    motors) set to ``baud`` (they hear only that speed, as real servos) and ``plant``
    (default a ServoPlant whose finger tendons go taut ``slack_rad`` of closing past the
    start position, raw pi, whose springs pull at most VIRTUAL_SPRING_MAX_A, and which
    hold an object VIRTUAL_OBJECT_RAD further on) and the emulator's ``clock`` in s
    (default the monotonic clock; the virtual hardware's simulated time in
    :func:`~handcli.run.live.open_live`), and stops it on exit;
    :func:`~handcli.devices.servo_emulator.running_bus` finds it by path for fault
    injection, :data:`virtual_bus_hook` sees it first. A :class:`DynamixelHand` that
    opens its path waits :data:`VIRTUAL_TIMEOUT_MARGIN_MS` longer for each reply.
    Anything else is yielded unchanged (checked when the hand opens it).
    """
    if port_spec != "virtual":
        yield port_spec
        return

    specs = _as_specs(motors)
    if not specs:
        raise InputError("--port virtual: expected the hand's motors to emulate, found none")
    if plant is None:
        params = {}
        for _n, i, d, kind in specs:
            if kind == "finger":
                taut = math.pi + d * slack_rad
                params[i] = MotorPlantParams(math.pi, taut, d, spring_max_A=VIRTUAL_SPRING_MAX_A,
                                             contact_raw_rad=taut + d * VIRTUAL_OBJECT_RAD)
            else:
                params[i] = MotorPlantParams(math.pi, math.inf, d)
        plant = ServoPlant(params)
    timing = {} if clock is None else {"clock": clock}
    with EmulatedBus([i for _n, i, _d, _k in specs], plant, strict_baud=True,
                     **timing) as bus:
        code = BAUD_CODES.get(int(baud))
        if code is not None:
            for _n, i, _d, _k in specs:
                bus.servo(i).table[ADDR_BAUD_RATE] = code
        if virtual_bus_hook is not None:
            virtual_bus_hook(bus)
        _VIRTUAL_PORTS.add(bus.port_path)
        try:
            yield bus.port_path
        finally:
            _VIRTUAL_PORTS.discard(bus.port_path)


def _add_reply_margin(port: Any, margin_ms: float) -> None:
    """Add ``margin_ms`` to every status-packet timeout of an SDK ``PortHandler`` (its
    ``setPacketTimeout``; a broadcast ping's window is set apart and keeps the SDK's
    length), and say so in ``port.reply_margin_ms``."""
    original = port.setPacketTimeout

    def set_packet_timeout(packet_length: int) -> None:
        original(packet_length)
        port.packet_timeout += margin_ms

    port.setPacketTimeout = set_packet_timeout
    port.reply_margin_ms = float(margin_ms)


def _port_error(port: str, exc: BaseException) -> DeviceError:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code == errno.ENOENT or "No such file" in text:
        return DeviceError(f"no such serial port {port}")
    if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
        return DeviceError(f"permission denied on serial port {port} "
                           "(add your user to the dialout group, then log in again)")
    if code == errno.EBUSY or "busy" in text.lower():
        return DeviceError(f"serial port {port} is busy (opened by another process)")
    return DeviceError(f"cannot open serial port {port}: {text.splitlines()[0] if text else exc}")


# --- the driver -------------------------------------------------------------------------


STOP_TRIES = 2
"""Tries per transaction in the safe stop. Every one of its transactions can be repeated
(a read; Goal Position = the position just read; Torque Enable), and the second comes
after the first's late reply is drained (:meth:`DynamixelHand._drop_late_reply`): on a
loaded machine a reply can come after its timeout, and with one try that motor was
reported unreachable. A motor that does not answer costs two timeouts, not one."""


class GraspHeldError(DeviceError):
    """A motor holds a grasp, and what was asked needs its torque off (exit 4); nothing
    was changed."""


@dataclass(frozen=True)
class MotorState:
    """One motor as read from its control table.

    mode: Operating Mode (11); torque_on: Torque Enable (64); current_limit_A: Current
    Limit (38, EEPROM); goal_current_A: Goal Current (102, RAM); present_current_A:
    Present Current (126), servo sign; present_raw_rad: Present Position (132), raw rad;
    u_rad: calibrated position (rad from the zero, closing positive) or None without a
    calibration.
    """

    name: str
    id: int
    kind: str
    mode: int
    torque_on: bool
    current_limit_A: float
    goal_current_A: float
    present_current_A: float
    present_raw_rad: float
    u_rad: float | None = None

    def holds_load(self, load_A: float = HOLD_LOAD_A, closed_rad: float = HOLD_CLOSED_RAD
                   ) -> bool:
        """Torque on and either a present current of at least ``load_A`` or (a finger
        with a calibration) closed more than ``closed_rad`` past its zero."""
        if not self.torque_on:
            return False
        if abs(self.present_current_A) >= load_A:
            return True
        return self.kind == "finger" and self.u_rad is not None and self.u_rad > closed_rad

    def describe(self) -> str:
        return (f"{mode_name(self.mode)}, torque {'on' if self.torque_on else 'off'}, "
                f"{abs(self.present_current_A):.2f} A")


def release_advice(port: str, hand: str | None = None) -> str:
    """How to let go of a held grasp (for one-line errors)."""
    h = f" --hand {hand}" if hand else ""
    return (f"release the grasp first (`handcli grasp --open --port {port}{h}` opens the "
            "fingers slowly), or hold the object and turn torque off, then rerun")


@dataclass(frozen=True)
class CommandResult:
    """What :meth:`DynamixelHand.command` sent.

    names: the motors commanded; u_rad: (k,) the commanded u after clamping, rad;
    ticks: (k,) goal ticks sent; clamped: motor -> (asked, sent) for clamped motors.
    """

    names: tuple[str, ...]
    u_rad: Any
    ticks: Any
    clamped: dict[str, tuple[float, float]] = field(default_factory=dict)


class DynamixelHand:
    """A tendon-driven hand on a Dynamixel Protocol 2.0 bus.

    Args:
        port: serial port path (see :func:`open_port` for ``"virtual"``).
        motors: (name, id, direction) per motor in bus order (or hand-description motors).
        calibration: zeros and safe ranges; None allows only ping, raw reads and
            configuration (see :meth:`set_calibration`).
        baud: bus baud rate.
        protocol: only 2.0 (XM430) is supported.
        current_limit_fraction: current cap as a fraction of the stall current
            (OpenHand convention 0.4).
        safe_state: "hold" (torque on at the present position) or "release" (torque off).
        retries: attempts per transaction before the safe stop.
        stall_current_A: stall current of the servo (XM430-W350: about 2.3 A).
    """

    def __init__(self, port: str, motors: Sequence[Any], calibration: HandCalibration | None,
                 baud: int = 57600, protocol: float = 2.0, current_limit_fraction: float = 0.4,
                 safe_state: str = "hold", retries: int = 3,
                 stall_current_A: float = XM430_W350_STALL_A) -> None:
        if protocol != 2.0:
            raise InputError(f"protocol: expected 2.0 (XM430 servos), found {protocol} "
                             "(Protocol 1.0 MX-28/RX-28 hands are not supported yet)")
        if safe_state not in SAFE_STATES:
            raise InputError(f"safe state: expected hold or release, found {safe_state!r}")
        if not 0.0 < current_limit_fraction <= 1.0:
            raise InputError("current limit fraction: expected a value in (0, 1], found "
                             f"{current_limit_fraction}")
        if retries < 1:
            raise InputError(f"retries: expected at least 1, found {retries}")
        specs = _as_specs(motors)
        if not specs:
            raise InputError("motors: expected at least one motor, found none")
        self.port_name = str(port)
        self.motor_names = [s[0] for s in specs]
        self.ids = [s[1] for s in specs]
        self.directions = [s[2] for s in specs]
        self.kinds = [s[3] for s in specs]
        self.baud = int(baud)
        self.protocol = float(protocol)
        self.current_limit_fraction = float(current_limit_fraction)
        self.safe_state = safe_state
        self.retries = int(retries)
        self.stall_current_A = float(stall_current_A)
        self.calibration: HandCalibration | None = None
        if calibration is not None:
            self.set_calibration(calibration)
        self._port: Any = None
        self._ph: Any = None
        self._torque: dict[str, bool] = dict.fromkeys(self.motor_names, False)
        self._in_safe_stop = False
        self._awaiting = False    # a request is out whose replies have not all been read
        self.goal_current_only: list[str] = []

    # -- setup --

    def set_calibration(self, calibration: HandCalibration) -> None:
        """Use ``calibration``; it must name the same motors with the same ids and
        directions."""
        src = calibration.source or "calibration"
        for name, mid, d in zip(self.motor_names, self.ids, self.directions, strict=True):
            m = calibration.motors.get(name)
            if m is None:
                raise CalibrationError(f"{src}: motors.{name}: expected a calibration for "
                                       f"motor {name!r} (id {mid}), found none")
            if m.id != mid:
                raise CalibrationError(f"{src}: motors.{name}.id: expected {mid} (the hand "
                                       f"description), found {m.id}")
            if m.direction != d:
                raise CalibrationError(f"{src}: motors.{name}.direction: expected {d} (the "
                                       f"hand description), found {m.direction}")
        self.calibration = calibration

    def _cal_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:

        if self.calibration is None:
            raise InputError("this hand has no calibration: run `handcli calibrate hand` and "
                             "pass the file")
        ms = [self.calibration.motors[n] for n in self.motor_names]
        return (np.array([m.zero_raw_rad for m in ms]), np.array(self.directions, dtype=float),
                np.array([m.min_rad for m in ms]), np.array([m.max_rad for m in ms]))

    def open(self) -> DynamixelHand:
        """Open the serial port (exclusively) at the baud rate."""

        import dynamixel_sdk as sdk

        if self._port is not None:
            return self
        if not os.path.exists(self.port_name):
            raise DeviceError(f"no such serial port {self.port_name}")
        port = sdk.PortHandler(self.port_name)
        if port.getCFlagBaud(self.baud) <= 0:
            raise InputError(f"baud rate: expected one of 9600, 57600, 115200, 1000000, ..., "
                             f"found {self.baud}")
        port.baudrate = self.baud
        try:
            port.openPort()
        except Exception as exc:  # serial.SerialException or OSError
            raise _port_error(self.port_name, exc) from None
        # the SDK reads with timeout 0 and loops until its packet timeout: a busy wait
        # that holds a core for every read (a broadcast ping at 9600 baud: seconds).
        # A read that waits up to READ_WAIT_S for the bytes it asked for answers as
        # soon as they come, and lets the core go meanwhile
        port.ser.timeout = READ_WAIT_S
        try:
            fcntl.flock(port.ser.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            port.closePort()
            raise DeviceError(f"serial port {self.port_name} is busy (opened by another "
                              "process)") from None
        if self.port_name in _VIRTUAL_PORTS:
            _add_reply_margin(port, VIRTUAL_TIMEOUT_MARGIN_MS)
        self._port = port
        self._ph = sdk.PacketHandler(self.protocol)
        return self

    def close(self) -> None:
        """Close the port (motors keep their state)."""
        if self._port is not None:
            with contextlib.suppress(Exception):
                self._port.closePort()
            self._port = None

    def __enter__(self) -> DynamixelHand:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- transactions --

    def _need_open(self) -> None:
        if self._port is None:
            raise DeviceError(f"serial port {self.port_name} is not open")

    def _who(self, k: int) -> str:
        return f"motor {self.motor_names[k]!r} (id {self.ids[k]})"

    def _comm_text(self, result: int) -> str:
        import dynamixel_sdk as sdk

        if result == sdk.COMM_RX_TIMEOUT:
            return "no status packet from"
        if result == sdk.COMM_RX_CORRUPT:
            return "corrupt status packet (CRC error) from"
        if result == sdk.COMM_PORT_BUSY:
            return "port busy while talking to"
        if result == sdk.COMM_TX_FAIL:
            return "failed to transmit to"
        return f"communication error {result} with"

    def _txrx(self, k: int | Callable[[], int], what: str, fn: Any, safe_stop: bool = True
              ) -> tuple[Any, int]:
        """Run ``fn() -> (value, result, error)`` with retries; return (value, error byte).

        ``k`` is the motor the transaction is with, or a function giving the one whose
        reply failed (a sync read, which hears every motor in turn). Before a retry the
        late replies of the try before are drained (:meth:`_drop_late_reply`). Failures
        after the retries -> safe stop and DeviceError; status errors other than the
        hardware alert -> DeviceError.
        """
        import dynamixel_sdk as sdk

        self._need_open()
        result = sdk.COMM_TX_FAIL
        for attempt in range(self.retries):
            if attempt:
                self._drop_late_reply()
            self._awaiting = True
            value, result, error = fn()
            if result == sdk.COMM_SUCCESS:
                self._awaiting = False      # a timed-out reply may still come
                break
        else:
            who = self._who(k() if callable(k) else k)
            msg = (f"{self._comm_text(result)} {who} on {self.port_name} after "
                   f"{self.retries} tries ({what})")
            raise self._fault(msg) if safe_stop else DeviceError(msg)
        if error & 0x7F:
            text = STATUS_ERRORS.get(error & 0x7F, f"status error {error & 0x7F}")
            raise _StatusRefused(f"{self._who(k)} refused {what}: {text}")
        return value, error

    def _drop_late_reply(self) -> None:
        """Wait one reply timeout and empty the port: before a retry, and in the safe stop
        after an interrupted transaction. A status packet that arrives after its request
        timed out, or after the request was abandoned, would otherwise be read as the
        answer to the next request of the same servo (Protocol 2.0 status packets carry
        the servo id, not the address read: a sync read's 10-byte state would be read as
        a 4-byte Present Position). The timeout is the SDK's (2 x its latency timer +
        2 ms) plus the port's ``reply_margin_ms`` (:func:`_add_reply_margin`)."""
        import dynamixel_sdk.port_handler as sdk_port

        wait_ms = 2.0 * sdk_port.LATENCY_TIMER + 2.0 + getattr(self._port, "reply_margin_ms",
                                                               0.0)
        time.sleep(wait_ms * 1e-3)
        self._port.clearPort()
        self._awaiting = False

    def _read(self, k: int, addr: int, size: int, what: str, safe_stop: bool = True) -> int:
        fn = {1: self._ph.read1ByteTxRx, 2: self._ph.read2ByteTxRx, 4: self._ph.read4ByteTxRx}[size]
        value, error = self._txrx(k, what, lambda: fn(self._port, self.ids[k], addr), safe_stop)
        if error & 0x80 and not self._in_safe_stop:
            raise self._hardware_fault([k])
        return value

    def _write(self, k: int, addr: int, size: int, value: int, what: str,
               safe_stop: bool = True) -> None:
        fn = {1: self._ph.write1ByteTxRx, 2: self._ph.write2ByteTxRx,
              4: self._ph.write4ByteTxRx}[size]
        v = int(value) & ((1 << (8 * size)) - 1)
        _, error = self._txrx(k, what, lambda: (None, *fn(self._port, self.ids[k], addr, v)),
                              safe_stop)
        if error & 0x80 and not self._in_safe_stop:
            raise self._hardware_fault([k])

    # -- faults and the safe stop --

    def _fault(self, message: str) -> DeviceError:
        """Safe stop, then the DeviceError to raise (message + what the motors were left in)."""
        report = self.stop()
        return DeviceError(f"{message}; {self._describe_stop(report)}")

    @staticmethod
    def _describe_stop(report: Mapping[str, str]) -> str:
        groups: dict[str, list[str]] = {}
        for name, state in report.items():
            groups.setdefault(state, []).append(name)
        parts = [f"{state}: {', '.join(names)}" for state, names in groups.items()]
        return "safe stop: " + "; ".join(parts) if parts else "safe stop: no motors"

    def _hardware_fault(self, ks: Sequence[int]) -> DeviceError:
        found = []
        saved, self._in_safe_stop = self._in_safe_stop, True  # no alert recursion
        try:
            for k in ks:
                try:
                    bits = self._read(k, ADDR_HARDWARE_ERROR_STATUS, 1,
                                      "reading Hardware Error Status", safe_stop=False)
                    names = ", ".join(decode_hardware_error(bits)) or "alert without a status bit"
                except DeviceError:
                    names = "status unreadable"
                found.append(f"{self._who(k)}: {names}")
        finally:
            self._in_safe_stop = saved
        return self._fault("hardware error on " + "; ".join(found)
                           + " (reboot or power-cycle the servo)")

    def stop(self, state: str | None = None) -> dict[str, str]:
        """Put every motor in the safe state now (best effort, :data:`STOP_TRIES` tries
        per transaction).

        "hold": motors whose torque this driver turned on get Goal Position = Present
        Position and torque on (the grasped object is not dropped); "release": torque
        off. Returns motor -> "holding" | "released" | "torque off" (never enabled, or
        shut down by the servo) | "unreachable".
        """
        state = self.safe_state if state is None else state
        if state not in SAFE_STATES:
            raise InputError(f"safe state: expected hold or release, found {state!r}")
        report: dict[str, str] = {}
        if self._port is None:
            return dict.fromkeys(self.motor_names, "unreachable")
        saved = self.retries
        self._in_safe_stop = True
        self.retries = STOP_TRIES
        # a KeyboardInterrupt in the middle of an SDK transaction leaves the port marked
        # in use (every later packet would fail with COMM_PORT_BUSY), stale bytes, and
        # replies still to come: the first packet of the stop would read one of them
        self._port.is_using = False
        with contextlib.suppress(Exception):
            if self._awaiting:
                self._drop_late_reply()
            else:
                self._port.clearPort()
        try:
            for k, name in enumerate(self.motor_names):
                try:
                    if state == "release":
                        self._write(k, ADDR_TORQUE_ENABLE, 1, 0, "torque off", safe_stop=False)
                        self._torque[name] = False
                        report[name] = "released"
                        continue
                    if not self._torque[name]:
                        report[name] = "torque off"
                        continue
                    pos = self._read(k, ADDR_PRESENT_POSITION, 4, "reading Present Position",
                                     safe_stop=False)
                    self._write(k, ADDR_GOAL_POSITION, 4, _signed32(pos), "holding",
                                safe_stop=False)
                    self._write(k, ADDR_TORQUE_ENABLE, 1, 1, "torque on", safe_stop=False)
                    on = self._read(k, ADDR_TORQUE_ENABLE, 1, "reading Torque Enable",
                                    safe_stop=False)
                    report[name] = "holding" if on else "torque off"
                except _StatusRefused:
                    self._torque[name] = False
                    report[name] = "torque off"
                except DeviceError:
                    report[name] = "unreachable"
        finally:
            self.retries = saved
            self._in_safe_stop = False
        return report

    # -- public operations --

    def ping_all(self) -> dict[str, int]:
        """Ping every motor; return motor -> model number (XM430-W350: 1020)."""
        self._need_open()
        out = {}
        for k, name in enumerate(self.motor_names):
            model, _ = self._txrx(k, "ping", lambda k=k: self._ph.ping(self._port, self.ids[k]),
                                  safe_stop=False)
            out[name] = int(model)
        return out

    @property
    def current_cap_A(self) -> float:
        """The documented current cap: ``current_limit_fraction`` x stall current, A."""
        return self.current_limit_fraction * self.stall_current_A

    def read_states(self) -> list[MotorState]:
        """Every motor's mode, torque, current limits, present current and position."""
        out = []
        cal = self.calibration
        for k, name in enumerate(self.motor_names):
            mode = self._read(k, ADDR_OPERATING_MODE, 1, "reading Operating Mode")
            torque = self._read(k, ADDR_TORQUE_ENABLE, 1, "reading Torque Enable")
            limit = self._read(k, ADDR_CURRENT_LIMIT, 2, "reading Current Limit")
            goal = _signed16(self._read(k, ADDR_GOAL_CURRENT, 2, "reading Goal Current"))
            cur = _signed16(self._read(k, ADDR_PRESENT_CURRENT, 2, "reading Present Current"))
            pos = _signed32(self._read(k, ADDR_PRESENT_POSITION, 4,
                                       "reading Present Position")) * RAD_PER_TICK
            u = None
            if cal is not None and name in cal.motors:
                m = cal.motors[name]
                u = float(raw_to_motor_rad(pos, m.zero_raw_rad, m.direction))
            out.append(MotorState(name, self.ids[k], self.kinds[k], int(mode), bool(torque),
                                  limit * CURRENT_UNIT_A, goal * CURRENT_UNIT_A,
                                  cur * CURRENT_UNIT_A, pos, u))
        return out

    def held_grasp(self, states: Sequence[MotorState] | None = None) -> list[MotorState]:
        """The motors that hold a load now (:meth:`MotorState.holds_load`)."""
        states = self.read_states() if states is None else states
        return [s for s in states if s.holds_load()]

    def set_current_based_position_mode(self, current_limit_A: float | None = None,
                                        goal_current_A: float | None = None,
                                        hand_name: str | None = None) -> float:
        """Operating Mode 5 (current-based position) with Current Limit (EEPROM) =
        ``current_limit_A`` (default :attr:`current_cap_A`) and Goal Current (RAM) =
        ``goal_current_A`` (default the limit; the servo stalls at the smaller).

        A motor already in mode 5 with that Current Limit only gets its Goal Current
        (allowed with torque on). A motor that needs the EEPROM written and has torque
        on is turned off for the writes and back on holding its present position --
        unless it holds a load: then, if it is in mode 5 with a higher Current Limit,
        only its Goal Current is written (the servo stalls at the smaller of the two;
        listed in ``goal_current_only``); otherwise nothing at all is written and
        :class:`GraspHeldError` says how to release the grasp. Motors whose torque was
        off stay off.

        Returns the Current Limit, A (quantised to 2.69 mA).
        """
        limit = self.current_cap_A if current_limit_A is None else float(current_limit_A)
        if not (CURRENT_UNIT_A <= limit <= MAX_CURRENT_LIMIT_A) or not math.isfinite(limit):
            raise InputError(f"current limit: expected {CURRENT_UNIT_A} to "
                             f"{MAX_CURRENT_LIMIT_A:.2f} A, found {limit}")
        units = round(limit / CURRENT_UNIT_A)
        goal = limit if goal_current_A is None else float(goal_current_A)
        if not (0 < goal <= limit + 0.5 * CURRENT_UNIT_A) or not math.isfinite(goal):
            raise InputError(f"goal current: expected a value in (0, {limit:.3f}] A (the "
                             f"current limit), found {goal}")
        goal_units = max(1, min(units, round(goal / CURRENT_UNIT_A)))
        states = self.read_states()
        eeprom, ram_only = [], []
        for s in states:
            lim_units = round(s.current_limit_A / CURRENT_UNIT_A)
            need = s.mode != MODE_CURRENT_BASED_POSITION or lim_units != units
            if need and s.holds_load():
                if s.mode == MODE_CURRENT_BASED_POSITION and lim_units >= goal_units:
                    # the servo stalls at min(Goal Current, Current Limit): Goal Current
                    # (RAM) caps it with torque on; the EEPROM limit stays higher
                    need = False
                    ram_only.append(s.name)
                else:
                    why = ("a higher Current Limit" if s.mode == MODE_CURRENT_BASED_POSITION
                           else "current-based position mode")
                    raise GraspHeldError(
                        f"motor {s.name!r} (id {s.id}) holds a grasp ({s.describe()}): "
                        f"switching it to {why} at {limit:.2f} A needs torque off, which "
                        "would drop the object; nothing was changed; "
                        f"{release_advice(self.port_name, hand_name)}")
            eeprom.append(need)
        self.goal_current_only = ram_only
        for k, (s, need) in enumerate(zip(states, eeprom, strict=True)):
            if need:
                if s.torque_on:
                    self._write(k, ADDR_TORQUE_ENABLE, 1, 0, "torque off")
                self._write(k, ADDR_OPERATING_MODE, 1, MODE_CURRENT_BASED_POSITION,
                            "writing Operating Mode")
                self._write(k, ADDR_CURRENT_LIMIT, 2, units, "writing Current Limit")
            self._write(k, ADDR_GOAL_CURRENT, 2, goal_units, "writing Goal Current")
            if need and s.torque_on:
                self._hold(k)
            self._torque[s.name] = s.torque_on
        return units * CURRENT_UNIT_A

    def set_goal_current(self, goal_current_A: float) -> float:
        """Goal Current (RAM, allowed with torque on) of every motor, A, at most each
        one's Current Limit. Returns the value written (quantised)."""
        g = float(goal_current_A)
        if not (math.isfinite(g) and g > 0):
            raise InputError(f"goal current: expected a positive current in A, found {g}")
        units = round(g / CURRENT_UNIT_A)
        for k in range(len(self.ids)):
            lim = self._read(k, ADDR_CURRENT_LIMIT, 2, "reading Current Limit")
            self._write(k, ADDR_GOAL_CURRENT, 2, max(1, min(units, lim)), "writing Goal Current")
        return units * CURRENT_UNIT_A

    def _hold(self, k: int) -> None:
        pos = self._read(k, ADDR_PRESENT_POSITION, 4, "reading Present Position")
        self._write(k, ADDR_GOAL_POSITION, 4, _signed32(pos), "writing Goal Position")
        self._write(k, ADDR_TORQUE_ENABLE, 1, 1, "torque on")
        self._torque[self.motor_names[k]] = True

    def homing_offset_ticks(self, name: str) -> int:
        """Homing Offset (20, EEPROM) of one motor, ticks."""
        k = self.motor_names.index(name)
        return _signed32(self._read(k, ADDR_HOMING_OFFSET, 4, "reading Homing Offset"))

    def set_homing_offset_ticks(self, name: str, ticks: int) -> None:
        """Write Homing Offset (EEPROM: torque must be off; the caller checks)."""
        k = self.motor_names.index(name)
        if not -1_044_479 <= int(ticks) <= 1_044_479:
            raise InputError(f"homing offset: expected -1044479..1044479 ticks (255 turns), "
                             f"found {ticks}")
        self._write(k, ADDR_HOMING_OFFSET, 4, int(ticks), "writing Homing Offset")

    def firmware(self, k: int) -> int:
        """Firmware Version (6) of motor k."""
        return int(self._read(k, ADDR_FIRMWARE_VERSION, 1, "reading Firmware Version",
                              safe_stop=False))

    def torque(self, on: bool, only_off: bool = False) -> None:
        """Torque on (each motor first told to hold its present position) or off.

        ``only_off=True`` (with ``on``): only the motors whose torque is off now are
        turned on; a motor already on keeps its goal (and its grip on an object).
        """
        for k, name in enumerate(self.motor_names):
            if on:
                if only_off and self._read(k, ADDR_TORQUE_ENABLE, 1, "reading Torque Enable"):
                    self._torque[name] = True
                    continue
                self._hold(k)
            else:
                self._write(k, ADDR_TORQUE_ENABLE, 1, 0, "torque off")
            self._torque[name] = bool(on)

    def _index(self, u: Mapping[str, float] | Sequence[float] | Any) -> tuple[list[int], Any]:

        if isinstance(u, Mapping):
            ks = []
            for name in u:
                if name not in self.motor_names:
                    raise InputError(f"command: unknown motor {name!r}; expected one of "
                                     f"{', '.join(self.motor_names)}")
                ks.append(self.motor_names.index(name))
            vals = np.array([u[n] for n in u], dtype=float)
            return ks, vals
        vals = np.asarray(u, dtype=float).reshape(-1)
        if vals.shape != (len(self.motor_names),):
            raise InputError(f"command: expected {len(self.motor_names)} motor positions "
                             f"({', '.join(self.motor_names)}), found {vals.size}")
        return list(range(len(self.motor_names))), vals

    def command(self, u: Mapping[str, float] | Sequence[float] | Any,
                clamp: bool = False) -> CommandResult:
        """Sync-write Goal Position for motor positions ``u`` (rad from the calibrated zero).

        ``u``: motor name -> rad (a subset is fine), or (n,) in motor order. Checked
        against the safe range before anything is sent: outside it -> SafetyError (no
        packet sent), or with ``clamp=True`` clamped and reported in ``.clamped``.
        """
        import dynamixel_sdk as sdk

        zero, dirs, lo, hi = self._cal_arrays()
        ks, vals = self._index(u)
        names = tuple(self.motor_names[k] for k in ks)
        ks_arr = np.array(ks, dtype=int)
        lo_k, hi_k = lo[ks_arr], hi[ks_arr]
        bad = ~np.isfinite(vals)
        if bad.any():
            j = int(np.nonzero(bad)[0][0])
            raise SafetyError(f"refusing command: motor {names[j]!r} got {vals[j]}, expected a "
                              "finite position in rad; nothing was sent")
        out = (vals < lo_k) | (vals > hi_k)
        clamped: dict[str, tuple[float, float]] = {}
        if out.any():
            if not clamp:
                j = int(np.nonzero(out)[0][0])
                src = f" ({self.calibration.source})" if self.calibration.source else ""
                raise SafetyError(
                    f"refusing command: motor {names[j]!r} {vals[j]:.4f} rad is outside its "
                    f"calibrated safe range [{lo_k[j]:.4f}, {hi_k[j]:.4f}] rad{src}; "
                    "nothing was sent")
            sent = np.clip(vals, lo_k, hi_k)
            clamped = {names[j]: (float(vals[j]), float(sent[j])) for j in np.nonzero(out)[0]}
            vals = sent
        ticks = safe_ticks(vals, zero[ks_arr], dirs[ks_arr], lo_k, hi_k)
        self._need_open()
        gsw = sdk.GroupSyncWrite(self._port, self._ph, ADDR_GOAL_POSITION, 4)
        for k, t in zip(ks, ticks, strict=True):
            gsw.addParam(self.ids[k], list(int(t).to_bytes(4, "little", signed=True)))
        result = sdk.COMM_TX_FAIL
        for _ in range(self.retries):
            result = gsw.txPacket()
            if result == sdk.COMM_SUCCESS:
                break
        else:
            raise self._fault(f"failed to send goal positions on {self.port_name} after "
                              f"{self.retries} tries (result {result})")
        return CommandResult(names, vals, ticks, clamped)

    def read_raw(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sync read of present state, uncalibrated.

        Returns (positions raw rad, velocities rad/s, currents A), each (n,) in motor
        order, signs of the servo (not multiplied by direction).
        """
        import dynamixel_sdk as sdk

        self._need_open()
        gsr = sdk.GroupSyncRead(self._port, self._ph, STATE_ADDR, STATE_LEN)
        for i in self.ids:
            gsr.addParam(i)
        failed_k = 0        # the motor whose reply the last try missed

        def attempt() -> tuple[tuple[list[bytes], list[int]] | None, int, int]:
            nonlocal failed_k
            failed_k = 0
            result = gsr.txPacket()
            if result != sdk.COMM_SUCCESS:
                return None, result, 0
            data, errors = [], []
            for k, i in enumerate(self.ids):
                d, result, err = self._ph.readRx(self._port, i, STATE_LEN)
                if result != sdk.COMM_SUCCESS:
                    failed_k = k
                    return None, result, 0
                data.append(bytes(d))
                errors.append(err)
            return (data, errors), result, 0   # each motor's error byte: checked below

        (data, errors), _ = self._txrx(lambda: failed_k, "sync read of present state",
                                       attempt)
        alert = [k for k, e in enumerate(errors) if e & 0x80]
        if alert:
            raise self._hardware_fault(alert)
        cur = np.array([int.from_bytes(d[0:2], "little", signed=True) for d in data])
        vel = np.array([int.from_bytes(d[2:6], "little", signed=True) for d in data])
        pos = np.array([int.from_bytes(d[6:10], "little", signed=True) for d in data])
        return pos * RAD_PER_TICK, vel * VELOCITY_UNIT_RAD_S, cur * CURRENT_UNIT_A

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sync read of present state, calibrated.

        Returns (u rad from the zero, velocities rad/s, currents A), each (n,) in motor
        order, all positive in the closing direction (multiplied by direction).
        """
        zero, dirs, _lo, _hi = self._cal_arrays()
        pos, vel, cur = self.read_raw()
        return raw_to_motor_rad(pos, zero, dirs), dirs * vel, dirs * cur

    def velocity_limit_rad_s(self, name: str) -> float:
        """Velocity Limit (44, EEPROM) of one motor, rad/s (0.229 rpm units)."""
        k = self.motor_names.index(name)
        v = self._read(k, ADDR_VELOCITY_LIMIT, 4, "reading Velocity Limit")
        return _signed32(v) * VELOCITY_UNIT_RAD_S

    def ramp(self, targets: Mapping[str, float], speed_rad_s: float,
             stop: Callable[[str, float, float], bool] | None = None,
             start: Mapping[str, float] | None = None, settle_s: float = 0.2,
             clock: Callable[[], float] = time.monotonic) -> RampResult:
        """Move motors to ``targets`` (name -> u, rad) with goals that advance linearly.

        Every motor's goal moves at ``speed_rad_s`` (at most its Velocity Limit) from
        ``start`` (default: its present position), and never more than speed x
        :data:`RAMP_STEP_S` per write, so the goal never jumps. After each write every
        motor is read; ``stop(name, u, current)`` (calibrated: closing positive) ends that
        motor's ramp where its goal is. Once every goal has arrived, the motors are read
        for up to ``settle_s`` more (still checked by ``stop``) until they are still.
        Every goal is checked against the calibrated safe range (:meth:`command`).
        """
        names = tuple(targets)
        if not names:
            return RampResult((), (), [], {}, {})
        ks = [self.motor_names.index(n) for n in names]
        if start is None:
            u_now = self.read()[0]
            start = {n: float(u_now[k]) for n, k in zip(names, ks, strict=True)}
        v = np.array([min(float(speed_rad_s), self.velocity_limit_rad_s(n)) for n in names])
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise InputError(f"ramp speed: expected a positive speed in rad/s, found "
                             f"{speed_rad_s}")
        u0 = np.array([float(start[n]) for n in names])
        u1 = np.array([float(targets[n]) for n in names])
        dist = np.abs(u1 - u0)
        sign = np.where(u1 >= u0, 1.0, -1.0)
        done = np.zeros(len(names))
        active = np.ones(len(names), dtype=bool)
        stopped = dict.fromkeys(names, False)
        goal = u0.copy()
        samples: list[RampSample] = []
        last = clock()
        settle_end: float | None = None
        while True:
            now = clock()
            step = np.minimum(v * max(0.0, now - last), v * RAMP_STEP_S)
            last = now
            done = np.where(active, np.minimum(dist, done + step), done)
            goal = u0 + sign * done
            if active.any():
                self.command({n: float(g) for n, g, a in zip(names, goal, active, strict=True)
                              if a})
            u, vel, cur = self.read()
            samples.append(RampSample(goal.copy(), u, vel, cur))
            if stop is not None:
                for j, (n, k) in enumerate(zip(names, ks, strict=True)):
                    if active[j] and stop(n, float(u[k]), float(cur[k])):
                        active[j] = False
                        stopped[n] = True
            arrived = ~active | (done >= dist)
            if not arrived.all():
                continue
            active[:] = False
            if settle_end is None:
                settle_end = clock() + settle_s
            still = np.all(np.abs(vel[ks]) < STILL_SPEED_RAD_S) and np.all(
                np.abs(u[ks] - goal) <= 2 * RAD_PER_TICK)
            if still or clock() >= settle_end:
                break
        return RampResult(names, tuple(ks), samples, stopped,
                          {n: float(g) for n, g in zip(names, goal, strict=True)})

    def wait_until_still(self, timeout_s: float = 5.0, reads: int = 3,
                         clock: Callable[[], float] = time.monotonic) -> bool:
        """Read every motor until all are still (slower than STILL_SPEED_RAD_S and the
        Moving flag clear) on ``reads`` reads in a row; False after ``timeout_s``."""
        deadline = clock() + timeout_s
        run = 0
        while True:
            _pos, vel, _cur = self.read_raw()
            moving = [self._read(k, ADDR_MOVING, 1, "reading Moving") for k in
                      range(len(self.ids))]
            run = run + 1 if np.all(np.abs(vel) < STILL_SPEED_RAD_S) and not any(moving) \
                else 0
            if run >= reads:
                return True
            if clock() >= deadline:
                return False
            time.sleep(0.005)

    def hardware_errors(self) -> dict[str, list[str]]:
        """Motor -> decoded Hardware Error Status names (empty list when healthy)."""
        out = {}
        for k, name in enumerate(self.motor_names):
            self._in_safe_stop = True  # read the status even if the alert bit is set
            try:
                bits = self._read(k, ADDR_HARDWARE_ERROR_STATUS, 1,
                                  "reading Hardware Error Status", safe_stop=False)
            finally:
                self._in_safe_stop = False
            out[name] = decode_hardware_error(bits)
        return out

    def reboot(self, name: str) -> None:
        """Reboot one servo (clears its hardware error; torque comes back off)."""
        k = self.motor_names.index(name)
        self._txrx(k, "reboot", lambda: (None, *self._ph.reboot(self._port, self.ids[k])),
                   safe_stop=False)
        self._torque[name] = False


@dataclass(frozen=True)
class RampSample:
    """One step of :meth:`DynamixelHand.ramp`: goals (k,) of the ramped motors, rad;
    u, velocity, current (n,) of every motor, calibrated (closing positive)."""

    goal: Any
    u: Any
    velocity: Any
    current: Any


@dataclass
class RampResult:
    """What :meth:`DynamixelHand.ramp` did: names (k,) of the ramped motors and
    indices (k,) of them in the hand's motor order, samples, stopped (name -> True when
    ``stop`` ended that motor's ramp before its target), goal (name -> its last goal,
    rad)."""

    names: tuple[str, ...]
    indices: tuple[int, ...]
    samples: list[RampSample]
    stopped: dict[str, bool]
    goal: dict[str, float]

    def column(self, name: str) -> tuple[Any, Any, Any, Any]:
        """(goal, u, current, velocity) arrays (S,) of one ramped motor."""
        j = self.names.index(name)
        k = self.indices[j]
        return (np.array([s.goal[j] for s in self.samples]),
                np.array([s.u[k] for s in self.samples]),
                np.array([s.current[k] for s in self.samples]),
                np.array([s.velocity[k] for s in self.samples]))


class _StatusRefused(DeviceError):
    """A servo answered with a status error (it is reachable but refused)."""


def _signed16(v: int) -> int:
    v &= 0xFFFF
    return v - (1 << 16) if v & 0x8000 else v


def _signed32(v: int) -> int:
    v &= 0xFFFFFFFF
    return v - (1 << 32) if v & 0x80000000 else v


__all__ = [
    "HOLD_LOAD_A",
    "TICKS_PER_REV",
    "CommandResult",
    "DynamixelHand",
    "GraspHeldError",
    "MotorState",
    "decode_hardware_error",
    "mode_name",
    "motor_to_raw_rad",
    "open_port",
    "raw_rad_to_ticks",
    "raw_to_motor_rad",
    "release_advice",
    "safe_ticks",
    "ticks_to_raw_rad",
]
