"""``handcli calibrate``: motor zeros (``hand``); camera and extrinsics live in their own module.

``handcli calibrate hand --port PORT --hand HAND -o calibration.yaml`` finds each
finger motor's zero (tendon just taut, fingers open) by closing it slowly under a
low current limit until load appears, and writes zeros, directions and safe ranges
(see :mod:`handcli.devices.calibration`). ``--port virtual`` runs it on the servo
emulator.
"""

from __future__ import annotations

import contextlib
import datetime
import math
from pathlib import Path

import typer

from handcli import __version__
from handcli.cli import live_options
from handcli.cli.common import (
    check_output_path,
    cli_errors,
    err_console,
    print_json,
    sigint_as_keyboard_interrupt,
)
from handcli.cli.motor_common import default_max_close
from handcli.description import load_hand
from handcli.devices.calibration import (
    HandCalibration,
    MotorCalibration,
    find_tendon_zero,
    provisional_calibration,
    save_calibration,
)
from handcli.devices.dynamixel import DynamixelHand, open_port, raw_rad_to_ticks
from handcli.devices.setup import apply_motor_ids, resolve_setup
from handcli.errors import DeviceError, InputError

STILL_TIMEOUT_S = 5.0
"""A command waits at most this long for the motors to come to rest before it exits."""

app = typer.Typer(
    name="calibrate",
    help="Calibrate the hand's motor zeros (and, with their own commands, the camera).",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode=None,
)


@app.command("hand")
@cli_errors
def hand(
    port: str = live_options.PORT,
    setup: Path = live_options.SETUP,
    hand_name: str = typer.Option(None, "--hand", help="Shipped hand name (model_o, t42) or a "
                                  "hand-description YAML path (default model_o, or the "
                                  "setup's)."),
    output: Path = typer.Option(..., "-o", "--output", help="Calibration YAML to write."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing -o file "
                                   "(and --extrinsics-out)."),
    current_threshold: float = typer.Option(0.1, "--current-threshold", metavar="A",
                                            help="Load current (above the slack baseline) "
                                            "that means the tendon is taut, A."),
    current_limit: float = typer.Option(0.3, "--current-limit", metavar="A",
                                        help="Low current limit during the search, A (as "
                                        "Goal Current, RAM: the EEPROM Current Limit is "
                                        "set to the documented cap, 0.4 x stall = 0.92 A, "
                                        "and Goal Current is set back to it at the end)."),
    speed: float = typer.Option(0.3, "--speed", metavar="RAD_S",
                                help="Closing speed of the search, rad/s of motor shaft."),
    search: float = typer.Option(3.0, "--search", metavar="RAD",
                                 help="Largest closing travel from the start position to "
                                 "look for the load, rad."),
    max_slack: float = typer.Option(0.3, "--max-slack", metavar="RAD",
                                    help="Closing travel without load after which a finger "
                                    "is checked the other way (a wrong closing direction "
                                    "or a slack tendon), rad; a wrongly wound finger is "
                                    "unwound at most this much."),
    max_close: float = typer.Option(None, "--max-close", metavar="RAD",
                                    help="Upper end of each finger's safe range [0, "
                                    "max-close], rad from the zero (default: the travel at "
                                    "which both joints reach their limits, from the hand "
                                    "description)."),
    abduction_range: float = typer.Option(0.6, "--abduction-range", metavar="RAD",
                                          help="Abduction safe range +-RAD around its "
                                          "position at calibration (its zero)."),
    baud: int = live_options.BAUD,
    safe_state: str = live_options.SAFE_STATE,
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Find each finger motor's zero (tendon just taut) and write the calibration file."""


    def positive(name: str, v: float) -> None:
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{name}: expected a positive number, found {v}")

    for name, v in (("--current-threshold", current_threshold), ("--current-limit",
                    current_limit), ("--speed", speed), ("--search", search),
                    ("--abduction-range", abduction_range), ("--max-slack", max_slack)):
        positive(name, v)
    if current_limit <= 1.5 * current_threshold:
        raise InputError(f"--current-limit: expected more than 1.5 x --current-threshold "
                         f"({1.5 * current_threshold:.3f} A), found {current_limit} A")
    if speed > 2.0:
        raise InputError(f"--speed: expected at most 2.0 rad/s for a slow search, found {speed}")
    if max_slack > 1.0:
        raise InputError(f"--max-slack: expected at most 1.0 rad (a wrongly wound finger is "
                         f"unwound that far before it is noticed), found {max_slack}")
    check_output_path(output, "-o", overwrite)

    lab = resolve_setup(setup, hand=hand_name, port=port, baud=baud, safe_state=safe_state)
    if lab.port is None:
        raise InputError("--port: expected the servo bus (e.g. /dev/ttyUSB0, or virtual; or "
                         "the setup file key port), found none")
    port, baud, safe_state = lab.port, lab.baud, lab.safe_state
    model = apply_motor_ids(load_hand(lab.hand or "model_o"), lab)
    if max_close is None:
        max_close = default_max_close(model)
    positive("--max-close", max_close)
    specs = [(m.name, m.id, m.direction, m.kind) for m in model.motors]
    names = [s[0] for s in specs]
    console = err_console()

    def progress(msg: str) -> None:
        console.print(msg)

    results = {}
    with sigint_as_keyboard_interrupt(), open_port(port, model.motors, baud=baud) as path:
        dh = DynamixelHand(path, specs, None, baud=baud, safe_state=safe_state)
        with dh:
            try:
                models = dh.ping_all()
                progress(f"found {len(models)} servos on {port}: "
                         + ", ".join(f"{n} (id {i}, model {models[n]})" for n, i, *_ in specs))
                # the cap stays in EEPROM; the search's low limit is Goal Current (RAM)
                limit = dh.set_current_based_position_mode(goal_current_A=current_limit)
                raw0, _, _ = dh.read_raw()
                start = dict(zip(names, raw0.tolist(), strict=True))
                dh.set_calibration(provisional_calibration(model.name, specs, start,
                                                           -max(1.0, max_slack), search))
                dh.torque(True)
                for n, _i, _d, kind in specs:
                    if kind == "finger":
                        results[n] = find_tendon_zero(
                            dh, n, threshold_A=current_threshold, speed_rad_s=speed,
                            search_rad=search, max_slack_rad=max_slack,
                            description=model.source or model.name, progress=progress)
                        progress(f"{n}: tendon taut at raw "
                                 f"{results[n].zero_raw_rad:.4f} rad")
                # the command ends when the motion has
                if not dh.wait_until_still():
                    raise DeviceError(f"motors still moving {STILL_TIMEOUT_S:g} s after the "
                                      "last move; check the hand")
                dh.set_goal_current(limit)
                left = {s.name: {"operating_mode": s.mode,
                                 "current_limit_A": round(s.current_limit_A, 5),
                                 "goal_current_A": round(s.goal_current_A, 5),
                                 "torque": "on" if s.torque_on else "off"}
                        for s in dh.read_states()}
            except KeyboardInterrupt:
                dh.stop()
                with contextlib.suppress(Exception):
                    dh.wait_until_still(STILL_TIMEOUT_S)
                    dh.set_goal_current(dh.current_cap_A)
                raise
            except Exception:
                with contextlib.suppress(Exception):
                    dh.wait_until_still(STILL_TIMEOUT_S)
                    dh.set_goal_current(dh.current_cap_A)
                raise
    motors = {}
    for n, i, d, kind in specs:
        if kind == "finger":
            motors[n] = MotorCalibration(i, results[n].zero_raw_rad, d, 0.0, float(max_close),
                                         kind)
        else:
            motors[n] = MotorCalibration(i, float(start[n]), d, -abduction_range,
                                         abduction_range, kind)
    cal = HandCalibration(model.name, motors, method={
        "procedure": "finger motors closed under a low Goal Current until the load current "
                     "rose; zero = intercept of a line fit of load against position; "
                     "abduction zero = its position at calibration",
        "current_threshold_A": current_threshold, "search_current_A": current_limit,
        "current_limit_A": round(limit, 5), "speed_rad_s": speed, "max_slack_rad": max_slack,
        "port": port,
        "left_in_servos": {
            "note": "operating_mode and current_limit_A are EEPROM (kept over a power "
                    "cycle); goal_current_A and torque are RAM; the fingers hold their "
                    "zeros (tendons just taut)",
            "motors": left},
        "date_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "tool_version": __version__})
    save_calibration(cal, output)
    summary = {
        "hand": model.name, "port": port, "output": str(output),
        "current_limit_A": limit, "search_current_A": current_limit,
        "current_threshold_A": current_threshold, "left_in_servos": left,
        "motors": {n: {"id": m.id, "kind": m.kind, "zero_raw_rad": m.zero_raw_rad,
                       "zero_ticks": raw_rad_to_ticks(m.zero_raw_rad),
                       "direction": m.direction, "min_rad": m.min_rad, "max_rad": m.max_rad,
                       **({"load_slope_A_per_rad": results[n].slope_A_per_rad,
                           "fitted": results[n].fitted} if n in results else {})}
                   for n, m in motors.items()},
    }
    if json_out:
        print_json(summary)
        return
    print(f"calibration of {model.name} written to {output} (left in the servos: "
          f"current-based position mode, Current Limit {limit:.2f} A, torque on holding "
          "the zeros)")
    for n, m in summary["motors"].items():
        print(f"  {n:<10} id {m['id']:<3} {m['kind']:<9} zero {m['zero_raw_rad']:.4f} rad "
              f"({m['zero_ticks']} ticks)  direction {m['direction']:+d}  "
              f"range [{m['min_rad']:.3f}, {m['max_rad']:.3f}] rad")


# --- more calibrate commands (one registration line each; modules import only typer) ---
# e.g. from handcli.cli.calibrate_camera import camera, extrinsics
#      app.command(name="camera")(camera); app.command(name="extrinsics")(extrinsics)
from handcli.cli import calibrate_camera as _calibrate_camera  # noqa: E402

app.command(name="camera")(_calibrate_camera.camera)
app.command(name="extrinsics")(_calibrate_camera.extrinsics)
from handcli.cli import calibrate_from_log as _calibrate_from_log  # noqa: E402

_calibrate_from_log.extend_hand_command(app)
