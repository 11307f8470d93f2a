"""What the motor-only commands (scan, motors, grasp) share: the setup file, the hand
with the setup's servo ids, the calibration, and the open bus.

``--port virtual`` serves the hand's motors from the XM430 emulator (57600 baud,
tendons with 0.2 rad of slack, an object within reach of every finger); without a
calibration file it uses one whose zeros are the emulator's start positions (raw pi)
and whose finger ranges are ``[0, max close]``.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from handcli.description import load_hand
from handcli.devices.calibration import HandCalibration, MotorCalibration, load_calibration
from handcli.devices.dynamixel import DynamixelHand, open_port
from handcli.devices.setup import Setup, apply_motor_ids, resolve_setup
from handcli.errors import InputError


def default_max_close(model: Any) -> float:
    """Closing travel at which both joints reach their upper limits (eq. 18 integrated):
    ``(r_p th_p_max + r_d th_d_max) / r_m``, rad of motor shaft; 3.0 if unknown."""
    try:
        lim = model.limits
        return float((model.r_p * lim[0][1] + model.r_d * lim[1][1]) / model.r_m)
    except (AttributeError, TypeError, IndexError, ZeroDivisionError):
        return 3.0


@dataclass
class MotorSetup:
    """A resolved setup for a motor command: the setup, the hand (setup ids applied) and
    its calibration (None when neither given nor virtual)."""

    setup: Setup
    hand: Any
    calibration: HandCalibration | None

    @property
    def port(self) -> str:
        return str(self.setup.port)


def virtual_calibration(hand: Any) -> HandCalibration:
    """Zeros at raw pi (where the emulator starts every motor), fingers [0, max close],
    abduction +-0.6 rad."""
    top = default_max_close(hand)
    return HandCalibration(hand.name, {
        m.name: MotorCalibration(m.id, math.pi, m.direction, *((0.0, top) if m.kind == "finger"
                                                                else (-0.6, 0.6)), m.kind)
        for m in hand.motors}, {"procedure": "virtual: zeros at the emulator's start"},
        source="virtual calibration")


def motor_setup(setup_path: Path | None, hand_name: str | None, port: str | None,
                baud: int | None, calibration: Path | None, safe_state: str | None,
                need_calibration: bool = False) -> MotorSetup:
    """Resolve ``--setup`` (or ./handcli.yaml) with the command line; the port is needed."""
    setup = resolve_setup(setup_path, hand=hand_name, port=port, baud=baud,
                          calibration=calibration, safe_state=safe_state)
    if setup.port is None:
        raise InputError("--port: expected the servo bus (e.g. /dev/ttyUSB0, or virtual; or "
                         "the setup file key port), found none")
    hand = apply_motor_ids(load_hand(setup.hand or "model_o"), setup)
    cal = load_calibration(setup.calibration) if setup.calibration is not None else None
    if cal is None and setup.port == "virtual":
        cal = virtual_calibration(hand)
    if cal is None and need_calibration:
        raise InputError("--calibration: expected the hand calibration file (`handcli "
                         "calibrate hand -o calibration.yaml`; or the setup key "
                         "calibration), found none")
    return MotorSetup(setup, hand, cal)


@contextlib.contextmanager
def open_hand(ms: MotorSetup, with_calibration: bool = True) -> Iterator[DynamixelHand]:
    """The hand's bus opened (the emulator started for ``virtual``), as a DynamixelHand
    with the calibration; the motors are left as they are on exit."""
    with open_port(ms.port, ms.hand.motors, baud=ms.setup.baud) as path:
        dyn = DynamixelHand(path, ms.hand.motors, ms.calibration if with_calibration else None,
                            baud=ms.setup.baud, safe_state=ms.setup.safe_state)
        with dyn:
            try:
                yield dyn
            except KeyboardInterrupt:
                dyn.stop()
                with contextlib.suppress(Exception):
                    dyn.wait_until_still(2.0)
                raise
