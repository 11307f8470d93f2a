"""``handcli scan --port PORT``: every servo on the bus, at every common baud rate.

One broadcast ping per rate (57600, 1000000, 115200, 2000000, 3000000, 4000000, 9600;
``--baud`` to try only some), then each servo found is read: id, model, firmware, the
baud it answered at, operating mode, torque and present position. Nothing is written.
``--port virtual`` scans the emulated servos of ``--hand`` (default model_o, with the
setup file's ``motor_ids``). Exit 4 when no servo answers.
"""

from __future__ import annotations

import math
from pathlib import Path

import typer

from handcli.cli import live_options
from handcli.cli.common import cli_errors, err_console, print_json
from handcli.cli.motor_common import motor_setup
from handcli.devices.bringup import COMMON_BAUDS, scan_bus
from handcli.devices.dynamixel import mode_name, open_port
from handcli.devices.setup import check_baud
from handcli.errors import DeviceError


@cli_errors
def scan(
    port: str = live_options.PORT,
    setup: Path = live_options.SETUP,
    hand_name: str = typer.Option(None, "--hand", help="--port virtual: the hand whose "
                                  "servos to emulate (default model_o)."),
    bauds: list[int] = typer.Option(None, "--baud", help="Only these baud rates "
                                    "(repeatable; default: the common ones)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Find every servo on the bus: id, model, firmware, baud, mode, torque, position."""
    rates = [check_baud("--baud", "", b) for b in bauds] if bauds else list(COMMON_BAUDS)
    ms = motor_setup(setup, hand_name, port, None, None, None)
    console = err_console()
    with open_port(ms.port, ms.hand.motors, baud=ms.setup.baud) as path:
        found = scan_bus(path, rates, progress=None if json_out else console.print)
    if not found:
        raise DeviceError(f"no servo answered on {ms.port} at "
                          f"{', '.join(str(b) for b in rates)} baud (check the power supply, "
                          "the wiring and the USB adapter)")
    if json_out:
        print_json({"port": str(ms.port), "servos": [f.to_dict() for f in found]})
        return
    print(f"{len(found)} servo(s) on {ms.port}:")
    print(f"{'id':>4} {'model':<12} {'fw':>3} {'baud':>8}  {'mode':<29} {'torque':<6} "
          f"{'position':>9} ticks")
    for f in found:
        print(f"{f.id:>4} {f.model_name:<12} {f.firmware:>3} {f.baud:>8}  "
              f"{mode_name(f.mode):<29} {'on' if f.torque_on else 'off':<6} "
              f"{f.present_ticks:>9}  ({f.present_raw_rad:.3f} rad, "
              f"{math.degrees(f.present_raw_rad):.1f} deg)")
