"""``handcli grasp``: close the fingers on an object, or open them.

``handcli grasp --port PORT --hand H`` closes every finger slowly under a current cap
(``--current``, default 0.5 A) until its load rises to 0.8 of the cap (the object
stops it), and holds there: those motor positions are the grasp's start (printed, and
with ``-o FILE`` written as YAML). A finger that reaches the top of its calibrated
range without that load found no contact: the fingers are opened back and the command
exits 5 naming it. ``--open`` releases slowly, in whatever position mode the servos are
in (a grasp another program left in position mode is opened without dropping torque).
Every command waits until the motors are still.
"""

from __future__ import annotations

from pathlib import Path

import typer
import yaml

from handcli.cli import live_options
from handcli.cli.common import (
    check_output_path,
    cli_errors,
    err_console,
    json_option,
    motor_hand_option,
    print_json,
    sigint_as_keyboard_interrupt,
)
from handcli.cli.motor_common import motor_setup, open_hand
from handcli.devices.bringup import close_grasp, open_grasp
from handcli.errors import InputError
from handcli.files import atomic_write_text


@cli_errors
def grasp(
    port: str = live_options.PORT,
    baud: int = live_options.BAUD,
    setup: Path = live_options.SETUP,
    hand_name: str = motor_hand_option(),
    calibration: Path = live_options.CALIBRATION,
    safe_state: str = live_options.SAFE_STATE,
    release: bool = typer.Option(False, "--open", help="Open the fingers slowly instead."),
    current: float = typer.Option(0.5, "--current", metavar="A", help="Goal Current while "
                                  "closing and holding, A (at most the 0.92 A cap)."),
    speed: float = typer.Option(0.3, "--speed", metavar="RAD_S", help="Finger motor speed, "
                                "rad/s (at most 1)."),
    output: Path = typer.Option(None, "-o", "--output", help="Write the grasp's start "
                                "(motor positions) to this YAML file."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing -o file."),
    json_out: bool = json_option(),
) -> None:
    """Close the fingers on an object until each has contact, and hold (or --open).

    Writes: -o FILE, the grasp's start (motor positions, YAML); stdout, each finger's
    contact.
    """
    if not (0 < speed <= 1.0):
        raise InputError(f"--speed: expected a speed in (0, 1] rad/s, found {speed}")
    check_output_path(output, "-o", overwrite)
    ms = motor_setup(setup, hand_name, port, baud, calibration, safe_state,
                     need_calibration=not release)
    console = err_console()
    progress = None if json_out else console.print
    with sigint_as_keyboard_interrupt(), open_hand(ms) as dyn:
        if release:
            opened = open_grasp(dyn, speed, port=ms.port, progress=progress)
            out = {"port": ms.port, "opened": opened, "calibrated": ms.calibration is not None}
            if json_out:
                print_json(out)
            else:
                print("opened: " + ", ".join(f"{n} {u:+.3f}" for n, u in opened.items())
                      + (" rad from the zero" if ms.calibration is not None else " raw rad")
                      + "; holding")
            return
        res = close_grasp(dyn, current, speed, progress=progress)
    out = {"port": ms.port, "hand": ms.hand.name, **res.to_dict()}
    if output is not None:
        atomic_write_text(output, "# handcli grasp: the grasp's start (u rad from the "
                          "calibrated zero, closing positive)\n"
                          + yaml.safe_dump(out, sort_keys=False))
        out["output"] = str(output)
    if json_out:
        print_json(out)
        return
    print(f"grasp held under {current:.2f} A; its start:")
    for n, u, c in zip(res.motor_names, res.u_rad, res.current_A, strict=True):
        print(f"  {n:<10} u {u:+.4f} rad  {c:+.3f} A"
              + ("  contact" if res.contact.get(n) else ""))
