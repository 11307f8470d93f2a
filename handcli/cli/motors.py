"""``handcli motors``: give servos their ids and baud rate; restore the turn count.

``set-id --id OLD --new-id NEW --yes`` and ``set-baud --id N --new-baud B --yes``
write a servo's EEPROM (torque goes off first; refused while it holds a load; the
result is checked by a ping). Without ``--yes`` nothing is written. Put one servo on the
bus at a time when they all still have the factory id 1.

``home --hand H --calibration C``: after a power cycle a servo forgets its turn count
(docs/bringup.md): the whole turns a motor reads off its calibrated range go into its
Homing Offset (no motion, the calibrated zero kept), and a motor still outside its range
is moved into it slowly.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from handcli.cli import live_options
from handcli.cli.common import (
    cli_errors,
    err_console,
    json_option,
    motor_hand_option,
    print_json,
    sigint_as_keyboard_interrupt,
)
from handcli.cli.motor_common import MotorSetup, motor_setup, open_hand
from handcli.devices.bringup import home_motors, set_servo_baud, set_servo_id
from handcli.devices.dynamixel import open_port
from handcli.errors import InputError

app = typer.Typer(name="motors", help="Set servo ids and baud rates; restore turn counts.",
                  no_args_is_help=True, add_completion=False, rich_markup_mode=None)

YES = typer.Option(False, "--yes", help="Really write the servo's EEPROM.")
VIRTUAL_HAND = typer.Option(None, "--hand", help="--port virtual: the hand to emulate.")


def _confirm(yes: bool, what: str) -> None:
    if not yes:
        raise InputError(f"{what}: pass --yes to write it (EEPROM; nothing was written)")


def _write_eeprom(ms: MotorSetup, yes: bool, what: str,
                  write: Callable[[str], None]) -> None:
    """Refuse without --yes (naming ``what``), else open the bus at the setup's baud rate
    and run ``write`` on its path (Ctrl-C ends it as an interrupt)."""
    _confirm(yes, what)
    with sigint_as_keyboard_interrupt(), \
            open_port(ms.port, ms.hand.motors, baud=ms.setup.baud) as path:
        write(path)


def _report(out: dict[str, Any], line: str, json_out: bool) -> None:
    """Print ``out`` as one JSON object with --json, else the one line."""
    if json_out:
        print_json(out)
    else:
        print(line)


@app.command("set-id")
@cli_errors
def set_id(
    motor_id: int = typer.Option(..., "--id", help="The servo's id now."),
    new_id: int = typer.Option(..., "--new-id", help="Its new id (0..252, free on the bus)."),
    yes: bool = YES,
    port: str = live_options.PORT,
    baud: int = live_options.BAUD,
    setup: Path = live_options.SETUP,
    hand_name: str = VIRTUAL_HAND,
    json_out: bool = json_option(),
) -> None:
    """Give servo --id the id --new-id."""
    ms = motor_setup(setup, hand_name, port, baud, None, None)
    b = ms.setup.baud
    _write_eeprom(ms, yes, f"servo id {motor_id} -> {new_id}",
                  lambda path: set_servo_id(path, b, motor_id, new_id, port=ms.port))
    _report({"port": ms.port, "baud": b, "id": motor_id, "new_id": new_id},
            f"servo id {motor_id} is now id {new_id} on {ms.port} ({b} baud)", json_out)


@app.command("set-baud")
@cli_errors
def set_baud(
    motor_id: int = typer.Option(..., "--id", help="The servo's id."),
    new_baud: int = typer.Option(..., "--new-baud", help="Its new baud rate (57600, "
                                 "115200, 1000000, 2000000, 3000000, 4000000, ...)."),
    yes: bool = YES,
    port: str = live_options.PORT,
    baud: int = live_options.BAUD,
    setup: Path = live_options.SETUP,
    hand_name: str = VIRTUAL_HAND,
    json_out: bool = json_option(),
) -> None:
    """Set servo --id's baud rate (then use --baud NEW, or the setup key baud)."""
    ms = motor_setup(setup, hand_name, port, baud, None, None)
    b = ms.setup.baud
    _write_eeprom(ms, yes, f"servo id {motor_id} baud {b} -> {new_baud}",
                  lambda path: set_servo_baud(path, b, motor_id, new_baud, port=ms.port))
    _report({"port": ms.port, "id": motor_id, "baud": b, "new_baud": new_baud},
            f"servo id {motor_id} now talks at {new_baud} baud on {ms.port} (was {b}); set "
            f"`baud: {new_baud}` in the setup file", json_out)


@app.command("home")
@cli_errors
def home(
    port: str = live_options.PORT,
    baud: int = live_options.BAUD,
    setup: Path = live_options.SETUP,
    hand_name: str = motor_hand_option(),
    calibration: Path = live_options.CALIBRATION,
    safe_state: str = live_options.SAFE_STATE,
    speed: float = typer.Option(0.2, "--speed", metavar="RAD_S", help="Speed of a move back "
                                "into range, rad/s (at most 1)."),
    json_out: bool = json_option(),
) -> None:
    """Bring every motor back into its calibrated range (turn count, then slowly)."""
    if not (0 < speed <= 1.0):
        raise InputError(f"--speed: expected a speed in (0, 1] rad/s, found {speed}")
    ms = motor_setup(setup, hand_name, port, baud, calibration, safe_state,
                     need_calibration=True)
    console = err_console()
    with sigint_as_keyboard_interrupt(), open_hand(ms) as dyn:
        reports = home_motors(dyn, speed, port=ms.port,
                              progress=None if json_out else console.print)
    out = {"port": ms.port, "motors": {r.motor: {
        "state": r.state, "u_before_rad": r.u_before, "u_rad": r.u_after, "turns": r.turns,
        "homing_offset_ticks": r.homing_offset_ticks} for r in reports}}
    if json_out:
        print_json(out)
        return
    for r in reports:
        print(f"  {r.motor:<10} {r.state:<40} u {r.u_before:+.3f} -> {r.u_after:+.3f} rad  "
              f"Homing Offset {r.homing_offset_ticks} ticks")
