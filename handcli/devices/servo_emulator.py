"""A stateful emulator of Dynamixel XM430 servos speaking Protocol 2.0 on a pseudo-terminal.

The emulator stands in for a servo bus so that the real ``dynamixel_sdk`` code paths
(PortHandler, PacketHandler(2.0), GroupSyncWrite, GroupSyncRead) can be driven
without hardware. Three layers, outermost last:

* pure packet helpers: :func:`crc16` (the Dynamixel CRC-16, polynomial 0x8005),
  :func:`stuff` / :func:`unstuff` (FF FF FD -> FF FF FD FD), :func:`build_packet`
  and the incremental :class:`PacketParser`;
* :class:`ServoEmulator`: a control table per servo id (XM430-W350 layout, as
  the ROBOTIS e-Manual gives it), instruction handling (ping, read, write, sync read, sync
  write, bulk read, bulk write, reboot), status packets with the error field,
  fault injection, and coupling to a :class:`Plant` that supplies the physics;
* :class:`EmulatedBus`: serves a :class:`ServoEmulator` on ``os.openpty()`` (raw
  mode) from a background thread; ``.port_path`` is the pty slave name to hand to
  ``dynamixel_sdk.PortHandler``.

Behaviour copied from the XM430 e-manual (and where we simplify):

* EEPROM addresses (< 64: Operating Mode, Current Limit, ...) can only be written
  with torque off, else the status carries the Access error (7).
* Turning torque on sets Goal Position to Present Position (the motor holds).
* With torque off (or shut down by a hardware error) the motor holds where it is
  (we do not model back-driving by the finger springs).
* Current-based position mode (5): the motor moves toward Goal Position until its
  current reaches min(Goal Current, Current Limit), then stalls there; the reported
  current never exceeds that limit.
* Hardware Error Status bits whose Shutdown (63) bit is set (default: overload,
  electrical shock, overheating) turn torque off; every status packet of a servo
  with a non-zero Hardware Error Status has the alert bit 0x80 in its error byte;
  Reboot clears it.
* A silent servo is a disconnected one: it neither executes nor answers.
* No return-delay time and no baud-rate timing: the pty is as fast as it goes. With
  ``strict_baud`` (what ``open_port("virtual")`` uses) a servo hears only packets sent
  at its Baud Rate (8): the bus reads the speed the client set on the pty
  (termios), as a real servo at another speed sees only garbage.
* ID (7) and Baud Rate (8) are EEPROM; a new ID takes effect after the status packet
  of the write, which still carries the old one.
* Present Position = the shaft's multi-turn count + Homing Offset (20). The count is
  reset to the single-turn absolute position (0..4095) on a power cycle
  (:meth:`ServoEmulator.power_cycle`), when the mode is changed to position mode (3),
  and when torque goes on in position mode -- so a motor calibrated beyond one turn
  reads whole turns off after a power cycle (``handcli motors home``).

For tests, the emulator keeps a log of every torque transition with the present
current at that moment (:attr:`ServoEmulator.torque_log`; a torque-off under load is
a dropped grasp), can be put directly in a state a previous program left it in
(:meth:`ServoEmulator.set_state`: e.g. position mode, torque on, holding a load), and
an :class:`EmulatedBus` records the motion state of every servo when it stops
(:attr:`EmulatedBus.final_state`; :func:`recently_stopped` finds buses that a CLI
command started and stopped).
"""

from __future__ import annotations

import collections
import contextlib
import math
import os
import select
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

# --- XM430 control table (Protocol 2.0) -------------------------------------------------

XM430_W350_MODEL = 1020
TICKS_PER_REV = 4096
RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV
CURRENT_UNIT_A = 2.69e-3  # Present Current / Goal Current / Current Limit unit
VELOCITY_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0  # 0.229 rpm

ADDR_MODEL_NUMBER = 0
ADDR_FIRMWARE_VERSION = 6
ADDR_ID = 7
ADDR_BAUD_RATE = 8
ADDR_RETURN_DELAY = 9
ADDR_HOMING_OFFSET = 20
ADDR_OPERATING_MODE = 11
ADDR_PROTOCOL_TYPE = 13
ADDR_CURRENT_LIMIT = 38
ADDR_VELOCITY_LIMIT = 44
ADDR_MAX_POSITION_LIMIT = 48
ADDR_MIN_POSITION_LIMIT = 52
ADDR_SHUTDOWN = 63
ADDR_TORQUE_ENABLE = 64
ADDR_STATUS_RETURN_LEVEL = 68
ADDR_HARDWARE_ERROR_STATUS = 70
ADDR_GOAL_CURRENT = 102
ADDR_GOAL_POSITION = 116
ADDR_MOVING = 122
ADDR_PRESENT_CURRENT = 126
ADDR_PRESENT_VELOCITY = 128
ADDR_PRESENT_POSITION = 132
ADDR_PRESENT_INPUT_VOLTAGE = 144
ADDR_PRESENT_TEMPERATURE = 146
TABLE_SIZE = 148  # up to and including Present Temperature
EEPROM_END = 64  # addresses below are EEPROM (torque must be off to write)
READ_ONLY = frozenset(range(0, 7)) | {ADDR_HARDWARE_ERROR_STATUS} | frozenset(range(120, 148))

BAUD_RATES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000,
              6: 4_000_000, 7: 4_500_000}
"""Baud Rate (8) register value -> bit/s (X series)."""
BAUD_CODES = {b: k for k, b in BAUD_RATES.items()}

MODE_CURRENT = 0
MODE_VELOCITY = 1
MODE_POSITION = 3
MODE_EXTENDED_POSITION = 4
MODE_CURRENT_BASED_POSITION = 5
MODE_PWM = 16

# Hardware Error Status bits (address 70)
HW_ERROR_BITS: dict[str, int] = {
    "input voltage": 0,
    "overheating": 2,
    "motor encoder": 3,
    "electrical shock": 4,
    "overload": 5,
}

# Status packet error field
ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7
ERR_ALERT = 0x80

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REBOOT = 0x08
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93
BROADCAST_ID = 0xFE
HEADER = bytes([0xFF, 0xFF, 0xFD, 0x00])


def _make_crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """Dynamixel Protocol 2.0 CRC-16 (CRC-16/BUYPASS: poly 0x8005, init 0, no reflection)."""
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes | bytearray) -> bytes:
    """Byte stuffing of instruction + parameters: every FF FF FD gets an extra FD."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes | bytearray) -> bytes:
    """Inverse of :func:`stuff`: FF FF FD FD -> FF FF FD."""
    out = bytearray()
    i = 0
    n = len(body)
    while i < n:
        b = body[i]
        out.append(b)
        if (b == 0xFD and i + 1 < n and body[i + 1] == 0xFD and len(out) >= 3
                and out[-3] == 0xFF and out[-2] == 0xFF):
            i += 1  # drop the stuffed FD
        i += 1
    return bytes(out)


def build_packet(motor_id: int, instruction: int, params: bytes | bytearray = b"",
                 corrupt_crc: bool = False) -> bytes:
    """A complete Protocol 2.0 packet: header, id, length, stuffed body, CRC (little endian)."""
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes([motor_id, length & 0xFF, length >> 8])
    crc = crc16(head + body)
    if corrupt_crc:
        crc ^= 0x5A5A
    return head + body + bytes([crc & 0xFF, crc >> 8])


def build_status(motor_id: int, error: int, params: bytes | bytearray = b"",
                 corrupt_crc: bool = False) -> bytes:
    """A status packet (instruction 0x55) with the given error byte and parameters."""
    return build_packet(motor_id, INST_STATUS, bytes([error]) + bytes(params), corrupt_crc)


@dataclass(frozen=True)
class Packet:
    """A received packet, unstuffed: ``params`` excludes instruction and CRC."""

    motor_id: int
    instruction: int
    params: bytes
    crc_ok: bool


class PacketParser:
    """Incremental Protocol 2.0 parser: feed bytes, get complete packets.

    Garbage before a header is skipped; a packet whose CRC does not match is returned
    with ``crc_ok=False`` (a servo answers it with the CRC error).
    """

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[Packet]:
        self._buf.extend(data)
        out: list[Packet] = []
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                # keep a possible partial header at the end
                del self._buf[: max(0, len(self._buf) - 3)]
                return out
            if start:
                del self._buf[:start]
            if len(self._buf) < 7:
                return out
            length = self._buf[5] | (self._buf[6] << 8)
            if length < 3 or length > 1024:
                del self._buf[:1]
                continue
            total = 7 + length
            if len(self._buf) < total:
                return out
            raw = bytes(self._buf[:total])
            del self._buf[:total]
            crc = raw[-2] | (raw[-1] << 8)
            body = unstuff(raw[7:-2])
            out.append(Packet(raw[4], body[0], body[1:], crc16(raw[:-2]) == crc))


# --- physics ------------------------------------------------------------------------------


@runtime_checkable
class Plant(Protocol):
    """What the emulator needs from a physics model (the simulator implements the same).

    Positions are "raw rad": Present Position ticks * 2*pi/4096, the motor shaft angle
    before the calibrated zero and direction are applied.
    """

    def command(self, goal_raw_rad: dict[int, float]) -> None:
        """Set the position goal of every motor (raw rad), by servo id.

        Called before every :meth:`advance` with the effective goal of every servo
        (a servo with torque off, or stalled at its current limit, gets its present
        position as goal).
        """

    def advance(self, dt_s: float) -> None:
        """Integrate the physics forward by ``dt_s`` seconds."""

    def present(self, motor_id: int) -> tuple[float, float, float]:
        """(position raw rad, velocity rad/s, current A) of one motor."""


@dataclass
class MotorPlantParams:
    """Parameters of one :class:`ServoPlant` motor.

    position_raw_rad: initial shaft angle, raw rad.
    taut_raw_rad: shaft angle at which the tendon becomes taut (math.inf: never).
    close_sign: +1 if closing the finger increases the raw angle, -1 if it decreases.
    stiffness_A_per_rad: load current per rad of closing beyond taut.
    spring_max_A: the finger springs' load levels off here (math.inf: never): a finger
        that closes freely pulls about this much.
    contact_raw_rad: shaft angle at which the finger touches an object (math.inf:
        no object); beyond it ``contact_stiffness_A_per_rad`` per rad adds to the load.
    """

    position_raw_rad: float = math.pi
    taut_raw_rad: float = math.inf
    close_sign: int = 1
    stiffness_A_per_rad: float = 2.0
    spring_max_A: float = math.inf
    contact_raw_rad: float = math.inf
    contact_stiffness_A_per_rad: float = 20.0


class ServoPlant:
    """A default :class:`Plant`: first-order servos with a simple tendon load.

    Each motor moves toward its goal as ``v = clip((goal - x) / tau, -v_max, v_max)``.
    Its current is the tendon load plus a viscous term::

        depth = max(0, close_sign * (x - taut_raw_rad))      # rad of closing past taut
        current = close_sign * stiffness * depth + damping * v

    positive current meaning torque in the positive raw direction (the motor must
    push toward closing to hold the load). Under a current limit (current-based
    position mode) the emulator stalls the motor where the load reaches it.
    """

    def __init__(self, motors: Mapping[int, MotorPlantParams], max_speed_rad_s: float = 4.8,
                 tau_s: float = 0.02, damping_A_per_rad_s: float = 0.01) -> None:
        self.params = {int(k): v for k, v in motors.items()}
        self.x = {k: float(p.position_raw_rad) for k, p in self.params.items()}
        self.v = dict.fromkeys(self.params, 0.0)
        self.goal = dict(self.x)
        self.max_speed = float(max_speed_rad_s)
        self.tau = float(tau_s)
        self.damping = float(damping_A_per_rad_s)

    @classmethod
    def for_motors(cls, motors: Iterable[tuple[int, int]], start_raw_rad: float = math.pi,
                   slack_rad: float = 0.2, **kwargs: float) -> ServoPlant:
        """A plant for (id, direction) pairs: each tendon taut ``slack_rad`` of closing
        (in the motor's direction) past its start position."""
        params = {int(i): MotorPlantParams(start_raw_rad, start_raw_rad + d * slack_rad, d)
                  for i, d in motors}
        return cls(params, **kwargs)

    def command(self, goal_raw_rad: dict[int, float]) -> None:
        for k, g in goal_raw_rad.items():
            if k in self.goal:
                self.goal[k] = float(g)

    def advance(self, dt_s: float) -> None:
        if dt_s <= 0:
            return
        for k in self.x:
            err = self.goal[k] - self.x[k]
            v = max(-self.max_speed, min(self.max_speed, err / self.tau))
            step = v * dt_s
            if abs(step) > abs(err):  # do not overshoot within a long step
                step = err
                v = err / dt_s
            self.x[k] += step
            self.v[k] = v

    def load_current(self, motor_id: int, x: float) -> float:
        p = self.params[motor_id]
        if not math.isfinite(p.taut_raw_rad):
            return 0.0
        depth = max(0.0, p.close_sign * (x - p.taut_raw_rad))
        load = min(p.stiffness_A_per_rad * depth, p.spring_max_A)
        if math.isfinite(p.contact_raw_rad):
            load += p.contact_stiffness_A_per_rad * max(0.0, p.close_sign *
                                                        (x - p.contact_raw_rad))
        return p.close_sign * load

    def present(self, motor_id: int) -> tuple[float, float, float]:
        x = self.x[motor_id]
        v = self.v[motor_id]
        return x, v, self.load_current(motor_id, x) + self.damping * v


# --- servos -------------------------------------------------------------------------------


def _put(table: bytearray, addr: int, size: int, value: int) -> None:
    table[addr: addr + size] = int(value).to_bytes(size, "little", signed=value < 0)


def _get(table: bytearray | bytes, addr: int, size: int, signed: bool = False) -> int:
    return int.from_bytes(table[addr: addr + size], "little", signed=signed)


@dataclass
class ServoFaults:
    """Injected faults of one servo. ``None`` = off; ``math.inf`` = from now on."""

    silent: float | None = None
    corrupt: float | None = None


@dataclass
class EmulatedServo:
    """One XM430-W350: its control table and injected faults."""

    motor_id: int
    table: bytearray = field(default_factory=lambda: bytearray(TABLE_SIZE))
    faults: ServoFaults = field(default_factory=ServoFaults)
    plant_id: int = -1          # the motor in the plant (its id at creation)
    turn_offset_ticks: int = 0  # Present Position - shaft ticks - Homing Offset

    @property
    def homing_offset_ticks(self) -> int:
        return _get(self.table, ADDR_HOMING_OFFSET, 4, signed=True)

    def reported_ticks(self, shaft_ticks: int) -> int:
        """Present Position for a shaft at ``shaft_ticks`` (plant raw rad / tick)."""
        return shaft_ticks + self.turn_offset_ticks + self.homing_offset_ticks

    def shaft_rad(self, reported_ticks: int) -> float:
        """Plant raw rad of a Present/Goal Position value."""
        return (reported_ticks - self.turn_offset_ticks - self.homing_offset_ticks) * RAD_PER_TICK

    def __post_init__(self) -> None:
        if self.plant_id < 0:
            self.plant_id = self.motor_id
        t = self.table
        _put(t, ADDR_MODEL_NUMBER, 2, XM430_W350_MODEL)
        t[ADDR_FIRMWARE_VERSION] = 48
        t[ADDR_ID] = self.motor_id
        t[ADDR_BAUD_RATE] = 1  # 57600
        t[ADDR_RETURN_DELAY] = 250
        t[ADDR_OPERATING_MODE] = MODE_POSITION
        t[ADDR_PROTOCOL_TYPE] = 2
        _put(t, 31, 1, 80)  # Temperature Limit
        _put(t, 32, 2, 160)  # Max Voltage Limit
        _put(t, 34, 2, 95)  # Min Voltage Limit
        _put(t, 36, 2, 885)  # PWM Limit
        _put(t, ADDR_CURRENT_LIMIT, 2, 1193)
        _put(t, ADDR_VELOCITY_LIMIT, 4, 200)  # Velocity Limit (4.8 rad/s)
        _put(t, ADDR_MAX_POSITION_LIMIT, 4, 4095)
        _put(t, ADDR_MIN_POSITION_LIMIT, 4, 0)
        t[ADDR_SHUTDOWN] = 0x34  # overload, electrical shock, overheating
        t[ADDR_STATUS_RETURN_LEVEL] = 2
        _put(t, 84, 2, 800)  # Position P Gain
        _put(t, ADDR_GOAL_CURRENT, 2, 1193)
        _put(t, ADDR_PRESENT_INPUT_VOLTAGE, 2, 120)
        t[ADDR_PRESENT_TEMPERATURE] = 30

    # convenient views (raw units)
    def get(self, addr: int, size: int, signed: bool = False) -> int:
        return _get(self.table, addr, size, signed)

    @property
    def torque_on(self) -> bool:
        return bool(self.table[ADDR_TORQUE_ENABLE])

    @property
    def mode(self) -> int:
        return self.table[ADDR_OPERATING_MODE]

    @property
    def hardware_error(self) -> int:
        return self.table[ADDR_HARDWARE_ERROR_STATUS]

    @property
    def goal_ticks(self) -> int:
        return _get(self.table, ADDR_GOAL_POSITION, 4, signed=True)

    @property
    def present_ticks(self) -> int:
        return _get(self.table, ADDR_PRESENT_POSITION, 4, signed=True)

    def current_limit_A(self) -> float:
        lim = _get(self.table, ADDR_CURRENT_LIMIT, 2)
        goal = abs(_get(self.table, ADDR_GOAL_CURRENT, 2, signed=True))
        return min(lim, goal) * CURRENT_UNIT_A

    def error_byte(self, err: int = 0) -> int:
        return err | (ERR_ALERT if self.hardware_error else 0)


@dataclass(frozen=True)
class TorqueEvent:
    """One change of Torque Enable: emulator time (s), servo id, the new state, the
    Operating Mode and the present current (A, servo sign) at that moment, and why
    ("write", "shutdown" on a hardware error, "reboot")."""

    t_s: float
    motor_id: int
    on: bool
    mode: int
    current_A: float
    cause: str = "write"


def _use_fault(value: float | None) -> tuple[bool, float | None]:
    """(fault active for this packet, remaining count after it)."""
    if value is None:
        return False, None
    if value == math.inf:
        return True, value
    remaining = value - 1
    return True, (remaining if remaining > 0 else None)


class ServoEmulator:
    """Protocol 2.0 servos on one bus, coupled to a :class:`Plant`. No I/O: see EmulatedBus.

    Args:
        ids: servo ids on the bus.
        plant: the physics; default a :class:`ServoPlant` with no tendon load.
        max_step_s: largest physics sub-step (s); the current limit is checked between
            sub-steps.
    """

    def __init__(self, ids: Iterable[int], plant: Plant | None = None,
                 max_step_s: float = 0.002, max_catchup_s: float = 0.5,
                 clock: Callable[[], float] = time.monotonic) -> None:
        ids = [int(i) for i in ids]
        self.servos: dict[int, EmulatedServo] = {i: EmulatedServo(i) for i in ids}
        self.plant: Plant = plant if plant is not None else ServoPlant(
            {i: MotorPlantParams() for i in ids})
        self.max_step_s = float(max_step_s)
        self.max_catchup_s = float(max_catchup_s)
        self.clock = clock
        self.strict_baud = False
        self.port_baud: int | None = None  # the client's speed, when the bus knows it
        self._pending_id: list[tuple[int, int]] = []
        self._last_tick = clock()
        self.packets_received = 0
        # (id, instruction) of the latest packets, for tests
        self.instructions: collections.deque[tuple[int, int]] = collections.deque(maxlen=10000)
        self._stalled: dict[int, bool] = dict.fromkeys(ids, False)
        self.torque_log: list[TorqueEvent] = []
        # every Goal Position written, (emulator time s, ticks), and the extent of the
        # present positions seen, (min, max) ticks, per servo
        self.goal_log: dict[int, collections.deque[tuple[float, int]]] = {
            i: collections.deque(maxlen=100_000) for i in ids}
        self.present_extent: dict[int, tuple[int, int]] = {}
        self._refresh_present()
        for s in self.servos.values():
            _put(s.table, ADDR_GOAL_POSITION, 4, s.present_ticks)
            s.table[ADDR_TORQUE_ENABLE] = 0

    # -- physics --

    def _effective_goals(self) -> dict[int, float]:
        goals = {}
        for s in self.servos.values():
            i = s.plant_id
            pos, _vel, cur = self.plant.present(i)
            if not s.torque_on or s.mode not in (MODE_POSITION, MODE_EXTENDED_POSITION,
                                                 MODE_CURRENT_BASED_POSITION):
                goals[i] = pos
                continue
            goal = s.shaft_rad(s.goal_ticks)
            stalled = False
            if s.mode == MODE_CURRENT_BASED_POSITION:
                lim = s.current_limit_A()
                push = goal - pos
                if abs(cur) >= lim and push * cur > 0:
                    stalled = True
                    goal = pos
            self._stalled[s.motor_id] = stalled
            goals[i] = goal
        return goals

    def tick(self, now: float | None = None) -> None:
        """Advance the plant to ``now`` (default the clock) in sub-steps, then refresh the
        present-value registers."""
        now = self.clock() if now is None else now
        dt = min(max(0.0, now - self._last_tick), self.max_catchup_s)
        self._last_tick = now
        if dt > 0:
            n = max(1, math.ceil(dt / self.max_step_s))
            h = dt / n
            for _ in range(n):
                self.plant.command(self._effective_goals())
                self.plant.advance(h)
        self._refresh_present()

    def _refresh_present(self) -> None:
        for s in self.servos.values():
            i = s.plant_id
            pos, vel, cur = self.plant.present(i)
            if s.mode == MODE_CURRENT_BASED_POSITION and s.torque_on:
                lim = s.current_limit_A()
                cur = max(-lim, min(lim, cur))
            t = s.table
            ticks = round(pos / RAD_PER_TICK)
            lo, hi = self.present_extent.get(i, (ticks, ticks))
            self.present_extent[i] = (min(lo, ticks), max(hi, ticks))
            _put(t, ADDR_PRESENT_POSITION, 4, s.reported_ticks(ticks))
            _put(t, ADDR_PRESENT_VELOCITY, 4, round(vel / VELOCITY_UNIT_RAD_S))
            _put(t, ADDR_PRESENT_CURRENT, 2, max(-32768, min(32767, round(cur / CURRENT_UNIT_A))))
            t[ADDR_MOVING] = 1 if abs(vel) > 10 * VELOCITY_UNIT_RAD_S else 0

    # -- faults --

    def _servo(self, motor_id: int) -> EmulatedServo:
        if motor_id not in self.servos:
            raise KeyError(f"no emulated servo with id {motor_id}")
        return self.servos[motor_id]

    def _log_torque(self, s: EmulatedServo, on: bool, cause: str) -> None:
        cur = _get(s.table, ADDR_PRESENT_CURRENT, 2, signed=True) * CURRENT_UNIT_A
        self.torque_log.append(TorqueEvent(self.clock(), s.motor_id, on, s.mode, cur, cause))

    def set_state(self, motor_id: int, *, mode: int | None = None, torque: bool | None = None,
                  current_limit_A: float | None = None, goal_current_A: float | None = None,
                  goal_raw_rad: float | None = None) -> None:
        """Put one servo directly in a state (as another program may have left it),
        bypassing the EEPROM rule: Operating Mode, Torque Enable, Current Limit, Goal
        Current and Goal Position (default: hold the present position when torque goes
        on). Not logged in :attr:`torque_log`."""
        s = self._servo(motor_id)
        t = s.table
        if mode is not None:
            t[ADDR_OPERATING_MODE] = int(mode)
        if current_limit_A is not None:
            _put(t, ADDR_CURRENT_LIMIT, 2, round(current_limit_A / CURRENT_UNIT_A))
        if goal_current_A is not None:
            _put(t, ADDR_GOAL_CURRENT, 2, round(goal_current_A / CURRENT_UNIT_A))
        if torque is not None:
            if torque and not s.torque_on and goal_raw_rad is None:
                _put(t, ADDR_GOAL_POSITION, 4, s.present_ticks)
            t[ADDR_TORQUE_ENABLE] = int(bool(torque))
        if goal_raw_rad is not None:
            _put(t, ADDR_GOAL_POSITION, 4, round(goal_raw_rad / RAD_PER_TICK))
        self._refresh_present()

    def torque_drops(self, min_current_A: float = 0.05) -> list[TorqueEvent]:
        """Torque-off events of a servo that carried at least ``min_current_A``: each
        one let a held load go."""
        return [e for e in self.torque_log if not e.on and abs(e.current_A) >= min_current_A]

    def snapshot(self, motor_id: int) -> ServoSnapshot:
        """The servo's motion and configuration now (see :class:`ServoSnapshot`)."""
        s = self._servo(motor_id)
        t = s.table
        return ServoSnapshot(bool(t[ADDR_MOVING]),
                             _get(t, ADDR_PRESENT_VELOCITY, 4, True) * VELOCITY_UNIT_RAD_S,
                             s.goal_ticks, s.present_ticks, s.torque_on, s.mode,
                             _get(t, ADDR_CURRENT_LIMIT, 2) * CURRENT_UNIT_A,
                             _get(t, ADDR_GOAL_CURRENT, 2, True) * CURRENT_UNIT_A)

    def silence(self, motor_id: int, packets: int | None = None) -> None:
        """The servo stops answering (and executing): from now on, or for ``packets``
        packets addressed to it."""
        self._servo(motor_id).faults.silent = math.inf if packets is None else float(packets)

    def corrupt(self, motor_id: int, packets: int | None = None) -> None:
        """The servo's replies carry a wrong CRC: from now on, or for ``packets`` replies."""
        self._servo(motor_id).faults.corrupt = math.inf if packets is None else float(packets)

    def hardware_alert(self, motor_id: int, *names: str) -> None:
        """Set Hardware Error Status bits by name (see HW_ERROR_BITS); shutdown bits turn
        torque off, as the real servo does."""
        s = self._servo(motor_id)
        bits = 0
        for n in names:
            if n not in HW_ERROR_BITS:
                raise KeyError(f"unknown hardware error {n!r}; expected one of "
                               f"{', '.join(HW_ERROR_BITS)}")
            bits |= 1 << HW_ERROR_BITS[n]
        s.table[ADDR_HARDWARE_ERROR_STATUS] |= bits
        if "overheating" in names:
            s.table[ADDR_PRESENT_TEMPERATURE] = 81
        if s.table[ADDR_HARDWARE_ERROR_STATUS] & s.table[ADDR_SHUTDOWN]:
            if s.torque_on:
                self._log_torque(s, False, "shutdown")
            s.table[ADDR_TORQUE_ENABLE] = 0

    def clear_faults(self, motor_id: int | None = None) -> None:
        """Remove silence and corruption (hardware errors need a Reboot, as on hardware)."""
        for i in ([motor_id] if motor_id is not None else list(self.servos)):
            self.servos[i].faults = ServoFaults()

    # -- packets --

    def handle_bytes(self, data: bytes, parser: PacketParser) -> list[bytes]:
        """Feed raw bus bytes; return the status packets to send back, in order."""
        out: list[bytes] = []
        for pkt in parser.feed(data):
            out.extend(self.handle(pkt))
        return out

    def handle(self, pkt: Packet) -> list[bytes]:
        """Execute one instruction packet; return the status packets (bytes) to send."""
        try:
            return self._handle(pkt)
        finally:
            for old, new in self._pending_id:
                s = self.servos.pop(old)
                s.motor_id = new
                self.servos[new] = s  # a servo already at ``new`` is shadowed (a clash)
                self._stalled[new] = self._stalled.pop(old, False)
                self.goal_log.setdefault(new, collections.deque(maxlen=100_000))
            self._pending_id.clear()

    def _handle(self, pkt: Packet) -> list[bytes]:
        self.packets_received += 1
        self.instructions.append((pkt.motor_id, pkt.instruction))
        self.tick()
        replies: list[tuple[int, int, bytes]] = []  # (id, error, params)
        bid = pkt.motor_id
        if not pkt.crc_ok:
            if bid in self.servos and not self._silent_now(bid):
                replies.append((bid, ERR_CRC, b""))
            return self._send(replies)
        ins, p = pkt.instruction, pkt.params
        if ins == INST_PING:
            targets = sorted(self.servos) if bid == BROADCAST_ID else (
                [bid] if bid in self.servos else [])
            for i in targets:
                if not self._silent_now(i):
                    s = self.servos[i]
                    replies.append((i, 0, bytes(s.table[0:2] + s.table[6:7])))
        elif ins in (INST_READ, INST_WRITE, INST_REBOOT):
            if bid not in self.servos or self._silent_now(bid):
                return []
            if ins == INST_READ:
                replies.append(self._read(bid, p))
            elif ins == INST_WRITE:
                replies.append(self._write(bid, p))
            else:
                replies.append(self._reboot(bid))
        elif ins == INST_SYNC_READ and len(p) >= 4:
            addr, size = _get(p, 0, 2), _get(p, 2, 2)
            for i in p[4:]:
                if i in self.servos and not self._silent_now(i):
                    replies.append(self._read(i, _u16(addr) + _u16(size)))
        elif ins == INST_SYNC_WRITE and len(p) >= 4:
            addr, size = _get(p, 0, 2), _get(p, 2, 2)
            rec = 1 + size
            for k in range(4, len(p) - rec + 1, rec):
                i = p[k]
                if i in self.servos and not self._silent_now(i):
                    self._write(i, _u16(addr) + p[k + 1: k + rec])
            return []
        elif ins == INST_BULK_READ:
            for k in range(0, len(p) - 4, 5):
                i = p[k]
                if i in self.servos and not self._silent_now(i):
                    replies.append(self._read(i, p[k + 1: k + 5]))
        elif ins == INST_BULK_WRITE:
            k = 0
            while k + 5 <= len(p):
                i, addr, size = p[k], _get(p, k + 1, 2), _get(p, k + 3, 2)
                if i in self.servos and not self._silent_now(i):
                    self._write(i, _u16(addr) + p[k + 5: k + 5 + size])
                k += 5 + size
            return []
        elif bid in self.servos and not self._silent_now(bid):
            replies.append((bid, ERR_INSTRUCTION, b""))
        if bid == BROADCAST_ID and ins not in (INST_PING, INST_SYNC_READ, INST_BULK_READ):
            return []
        return self._send(replies, ins)

    def _silent_now(self, motor_id: int) -> bool:
        s = self.servos[motor_id]
        if self.strict_baud and self.port_baud is not None and \
                BAUD_RATES.get(s.table[ADDR_BAUD_RATE]) != self.port_baud:
            return True  # at another speed the servo sees only garbage
        active, s.faults.silent = _use_fault(s.faults.silent)
        return active

    def _single_turn(self, s: EmulatedServo) -> None:
        """Reset the multi-turn count: Present Position back to the single-turn absolute
        position (0..4095) plus the Homing Offset."""
        pos, _v, _c = self.plant.present(s.plant_id)
        shaft = round(pos / RAD_PER_TICK)
        s.turn_offset_ticks = shaft % TICKS_PER_REV - shaft
        self._refresh_present()

    def power_cycle(self, motor_id: int | None = None) -> None:
        """Power off and on: torque off, hardware errors cleared, RAM back to its
        defaults (Goal Current = Current Limit, Goal Position = present), the multi-turn
        count lost (Present Position within one turn, plus the Homing Offset); EEPROM
        (ID, baud, mode, limits, Homing Offset) kept. The shaft does not move."""
        for s in ([self._servo(motor_id)] if motor_id is not None else
                  list(self.servos.values())):
            if s.torque_on:
                self._log_torque(s, False, "power cycle")
            t = s.table
            t[ADDR_TORQUE_ENABLE] = 0
            t[ADDR_HARDWARE_ERROR_STATUS] = 0
            t[ADDR_PRESENT_TEMPERATURE] = 30
            _put(t, ADDR_GOAL_CURRENT, 2, _get(t, ADDR_CURRENT_LIMIT, 2))
            self._single_turn(s)
            _put(t, ADDR_GOAL_POSITION, 4, s.present_ticks)

    def _send(self, replies: list[tuple[int, int, bytes]], ins: int = 0) -> list[bytes]:
        out = []
        for i, err, params in replies:
            s = self.servos[i]
            level = s.table[ADDR_STATUS_RETURN_LEVEL]
            if ins != INST_PING and (level == 0 or (level == 1 and ins not in (
                    INST_READ, INST_SYNC_READ, INST_BULK_READ))):
                continue
            bad, s.faults.corrupt = _use_fault(s.faults.corrupt)
            out.append(build_status(i, s.error_byte(err), params, corrupt_crc=bad))
        return out

    def _read(self, motor_id: int, p: bytes) -> tuple[int, int, bytes]:
        s = self.servos[motor_id]
        if len(p) != 4:
            return motor_id, ERR_DATA_LENGTH, b""
        addr, size = _get(p, 0, 2), _get(p, 2, 2)
        if size == 0 or addr + size > TABLE_SIZE:
            return motor_id, ERR_ACCESS, b""
        return motor_id, 0, bytes(s.table[addr: addr + size])

    def _write(self, motor_id: int, p: bytes) -> tuple[int, int, bytes]:
        s = self.servos[motor_id]
        if len(p) < 3:
            return motor_id, ERR_DATA_LENGTH, b""
        addr, data = _get(p, 0, 2), p[2:]
        end = addr + len(data)
        if end > TABLE_SIZE or any(a in READ_ONLY for a in range(addr, end)):
            return motor_id, ERR_ACCESS, b""
        if addr < EEPROM_END and s.torque_on:
            return motor_id, ERR_ACCESS, b""
        new = bytearray(s.table)
        new[addr:end] = data
        if addr <= ADDR_GOAL_CURRENT < end:  # (lowering Current Limit is always allowed)
            if abs(_get(new, ADDR_GOAL_CURRENT, 2, True)) > _get(new, ADDR_CURRENT_LIMIT, 2):
                return motor_id, ERR_DATA_LIMIT, b""
        if addr <= ADDR_GOAL_POSITION < end and new[ADDR_OPERATING_MODE] == MODE_POSITION:
            g = _get(new, ADDR_GOAL_POSITION, 4, True)
            if not (_get(new, ADDR_MIN_POSITION_LIMIT, 4) <= g
                    <= _get(new, ADDR_MAX_POSITION_LIMIT, 4)):
                return motor_id, ERR_DATA_LIMIT, b""
        if addr <= ADDR_TORQUE_ENABLE < end and new[ADDR_TORQUE_ENABLE] and not s.torque_on:
            if s.hardware_error & s.table[ADDR_SHUTDOWN]:
                return motor_id, ERR_RESULT_FAIL, b""
            # torque on: the motor holds where it is (Goal Position := Present Position)
            if not (addr <= ADDR_GOAL_POSITION < end):
                _put(new, ADDR_GOAL_POSITION, 4, s.present_ticks)
        if addr <= ADDR_ID < end and new[ADDR_ID] != motor_id and new[ADDR_ID] > 252:
            return motor_id, ERR_DATA_RANGE, b""
        if addr <= ADDR_BAUD_RATE < end and new[ADDR_BAUD_RATE] not in BAUD_RATES:
            return motor_id, ERR_DATA_RANGE, b""
        was_on, was_mode = s.torque_on, s.mode
        s.table[:] = new
        if s.mode != was_mode and s.mode == MODE_POSITION:
            self._single_turn(s)
        if s.torque_on and not was_on and s.mode == MODE_POSITION:
            self._single_turn(s)
            if not (addr <= ADDR_GOAL_POSITION < end):
                _put(s.table, ADDR_GOAL_POSITION, 4, s.present_ticks)
        if s.table[ADDR_ID] != motor_id:  # the status packet still carries the old id
            self._pending_id.append((motor_id, s.table[ADDR_ID]))
        if s.torque_on != was_on:
            self._log_torque(s, s.torque_on, "write")
        if addr <= ADDR_GOAL_POSITION < end:
            self.goal_log[motor_id].append((self.clock(), s.goal_ticks))
        return motor_id, 0, b""

    def _reboot(self, motor_id: int) -> tuple[int, int, bytes]:
        s = self.servos[motor_id]
        err = s.error_byte()  # the status is sent before the servo restarts
        s.table[ADDR_HARDWARE_ERROR_STATUS] = 0
        if s.torque_on:
            self._log_torque(s, False, "reboot")
        s.table[ADDR_TORQUE_ENABLE] = 0
        s.table[ADDR_PRESENT_TEMPERATURE] = 30
        return motor_id, err, b""


def _u16(v: int) -> bytes:
    return int(v).to_bytes(2, "little")


# --- the pty server -----------------------------------------------------------------------


_TERMIOS_SPEEDS = {getattr(termios, f"B{b}"): b for b in (
    9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000,
    1152000, 1500000, 2000000, 2500000, 3000000, 3500000, 4000000)
    if hasattr(termios, f"B{b}")}
_RUNNING: dict[str, EmulatedBus] = {}
_STOPPED: collections.deque[EmulatedBus] = collections.deque(maxlen=16)


def running_bus(port_path: str) -> EmulatedBus | None:
    """The EmulatedBus serving ``port_path`` in this process, if any (for fault injection)."""
    return _RUNNING.get(port_path)


def recently_stopped() -> list[EmulatedBus]:
    """The buses stopped in this process, oldest first (the last 16): a test inspects the
    emulator a CLI command ran on after the command has returned."""
    return list(_STOPPED)


@dataclass(frozen=True)
class ServoSnapshot:
    """A servo's state when its bus stopped: Moving flag, present velocity (rad/s),
    goal and present ticks, Torque Enable, Operating Mode, Current Limit and Goal
    Current (A)."""

    moving: bool
    velocity_rad_s: float
    goal_ticks: int
    present_ticks: int
    torque_on: bool
    mode: int
    current_limit_A: float
    goal_current_A: float


class EmulatedBus:
    """Serve a :class:`ServoEmulator` on a pseudo-terminal from a background thread.

    Use as a context manager; ``.port_path`` is the pty slave (e.g. ``/dev/pts/7``) to
    give to ``dynamixel_sdk.PortHandler``. All access to the emulator or the plant from
    other threads should hold ``.lock`` (the serving thread holds it while it works).

    Args:
        ids: servo ids on the bus.
        plant: the physics (default :class:`ServoPlant` with no load).
        tick_s: physics tick when the bus is idle (s).
        reply_delay_s: how long the serving thread waits before it sends the replies to
            a packet, s (0: at once): a machine too busy to schedule it sooner.
    """

    def __init__(self, ids: Iterable[int], plant: Plant | None = None,
                 tick_s: float = 0.002, strict_baud: bool = False,
                 reply_delay_s: float = 0.0, **emulator_kwargs: Any) -> None:
        self.emulator = ServoEmulator(ids, plant, **emulator_kwargs)
        self.emulator.strict_baud = bool(strict_baud)
        self.tick_s = float(tick_s)
        self.reply_delay_s = float(reply_delay_s)
        self.lock = threading.RLock()
        self.port_path = ""
        self._master = self._slave = -1
        self._wake_r = self._wake_w = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.final_state: dict[int, ServoSnapshot] = {}

    @property
    def plant(self) -> Plant:
        return self.emulator.plant

    def start(self) -> EmulatedBus:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        os.set_blocking(self._master, False)
        self.port_path = os.ttyname(self._slave)
        self._wake_r, self._wake_w = os.pipe()
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name=f"servo-emulator {self.port_path}",
                                        daemon=True)
        self._thread.start()
        _RUNNING[self.port_path] = self
        return self

    def stop(self) -> None:
        """Stop the serving thread and close the pty (idempotent)."""
        if self._thread is None:
            return
        self._stop.set()
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        self._thread.join(timeout=5.0)
        self._thread = None
        with self.lock:
            self.emulator.tick()
            self.final_state = {i: self.emulator.snapshot(i) for i in self.emulator.servos}
        _RUNNING.pop(self.port_path, None)
        _STOPPED.append(self)
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._master = self._slave = self._wake_r = self._wake_w = -1

    def __enter__(self) -> EmulatedBus:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _serve(self) -> None:
        parser = PacketParser()
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([self._master, self._wake_r], [], [], self.tick_s)
                if self._stop.is_set():
                    break
                if self._master in ready:
                    try:
                        data = os.read(self._master, 4096)
                    except (BlockingIOError, InterruptedError):
                        data = b""
                    except OSError:  # EIO: no slave open (we keep ours, so rare)
                        time.sleep(self.tick_s)
                        continue
                    if data:
                        with self.lock:
                            if self.emulator.strict_baud:
                                self.emulator.port_baud = self._client_baud()
                            replies = self.emulator.handle_bytes(data, parser)
                        if replies and self.reply_delay_s > 0:
                            time.sleep(self.reply_delay_s)
                        for r in replies:
                            self._write(r)
                        continue
                with self.lock:
                    self.emulator.tick()
        except BaseException as exc:  # recorded for tests; the thread must not die silently
            self.error = exc
            raise

    def _client_baud(self) -> int | None:
        """The speed the client set on the pty (termios of our slave end), bit/s."""
        try:
            speed = termios.tcgetattr(self._slave)[4]
        except (termios.error, OSError):
            return None
        return _TERMIOS_SPEEDS.get(speed)

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + 0.5
        while view and time.monotonic() < deadline:
            try:
                n = os.write(self._master, view)
                view = view[n:]
            except BlockingIOError:
                time.sleep(0.0005)  # nobody is reading: drop after the deadline

    # -- passthroughs for tests and fault injection (thread-safe) --

    def servo(self, motor_id: int) -> EmulatedServo:
        return self.emulator.servos[motor_id]

    def silence(self, motor_id: int, packets: int | None = None) -> None:
        with self.lock:
            self.emulator.silence(motor_id, packets)

    def corrupt(self, motor_id: int, packets: int | None = None) -> None:
        with self.lock:
            self.emulator.corrupt(motor_id, packets)

    def hardware_alert(self, motor_id: int, *names: str) -> None:
        with self.lock:
            self.emulator.hardware_alert(motor_id, *names)

    def clear_faults(self, motor_id: int | None = None) -> None:
        with self.lock:
            self.emulator.clear_faults(motor_id)

    def power_cycle(self, motor_id: int | None = None) -> None:
        """:meth:`ServoEmulator.power_cycle` under the bus lock."""
        with self.lock:
            self.emulator.power_cycle(motor_id)

    def set_state(self, motor_id: int, **state: float | bool | int | None) -> None:
        """:meth:`ServoEmulator.set_state` under the bus lock."""
        with self.lock:
            self.emulator.set_state(motor_id, **state)  # type: ignore[arg-type]

    def torque_drops(self, min_current_A: float = 0.05) -> list[TorqueEvent]:
        """:meth:`ServoEmulator.torque_drops` under the bus lock."""
        with self.lock:
            return self.emulator.torque_drops(min_current_A)

    @property
    def packets_received(self) -> int:
        with self.lock:
            return self.emulator.packets_received
