"""``handcli log import CSV --hand H -o LOG.mcap``: a recording made outside handcli
(object poses from a tracker or a camera beside the motor positions) into a log.

The conversion is :mod:`handcli.logs.csv_import`; this module parses the options (or
the ``--map`` YAML file, which the options override) and prints what was imported.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import typer

from handcli.cli.common import check_output_path, cli_errors, print_json
from handcli.description import load_hand
from handcli.errors import InputError
from handcli.logs.csv_import import import_map_from_dict, read_recording, write_recording
from handcli.yaml_io import parse_yaml, read_text


def _pairs(option: str, items: list[str] | None) -> dict[str, str]:
    out = {}
    for it in items or []:
        name, sep, value = it.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise InputError(f"{option}: expected NAME=VALUE, found {it!r}")
        out[name.strip()] = value.strip()
    return out


def _number(option: str, v: str) -> float:
    try:
        return float(v)
    except ValueError:
        raise InputError(f"{option}: expected a number, found {v!r}") from None


@cli_errors
def import_command(
    csv_path: Path = typer.Argument(..., metavar="CSV", help="The recording (CSV with a "
                                    "header row)."),
    hand_name: str = typer.Option(..., "--hand", help="Shipped hand name or a hand YAML."),
    output: Path = typer.Option(..., "-o", "--output", help="The log to write (.mcap)."),
    map_file: Path = typer.Option(None, "--map", metavar="FILE",
                                  help="YAML with any of the settings below (the options "
                                  "given on the command line win)."),
    time_col: str = typer.Option(None, "--time", metavar="COL",
                                 help="Time column [time]."),
    time_unit: str = typer.Option(None, "--time-unit", help="Unit of the time column [s]."),
    position: str = typer.Option(None, "--position", metavar="X,Y,Z",
                                 help="Position columns [tx,ty,tz]."),
    position_unit: str = typer.Option(None, "--position-unit",
                                      help="Unit of the position columns [m]."),
    orientation: str = typer.Option(None, "--orientation", metavar="COLS",
                                    help="Orientation columns [rx,ry,rz]."),
    orientation_kind: str = typer.Option(None, "--orientation-kind",
                                         help="What the orientation columns hold [euler]."),
    euler_order: str = typer.Option(None, "--euler-order",
                                    help="Euler axes, scipy convention: lower case "
                                    "extrinsic ('xyz' is R = Rz Ry Rx), upper case "
                                    "intrinsic [xyz]."),
    quaternion_order: str = typer.Option(None, "--quaternion-order",
                                         help="Order of a quaternion's columns [xyzw]."),
    angle_unit: str = typer.Option(None, "--angle-unit",
                                   help="Unit of Euler angles and rotation vectors [rad]."),
    motor: list[str] = typer.Option(None, "--motor", metavar="NAME=COL",
                                    help="The column of a hand motor (repeat per motor)."),
    motor_unit: str = typer.Option(None, "--motor-unit", help="Unit of the motor columns [ticks]."),
    ticks_per_turn: float = typer.Option(None, "--ticks-per-turn", help="[4096]."),
    motor_sign: list[str] = typer.Option(None, "--motor-sign", metavar="NAME=+-1",
                                         help="-1 when the motor's reading falls as the "
                                         "finger closes."),
    motor_zero: list[str] = typer.Option(None, "--motor-zero", metavar="NAME=VALUE",
                                         help="The reading (in the motor unit) at the "
                                         "calibrated zero (tendon just taut) [0]."),
    frame: str = typer.Option(None, "--frame", help="The poses' frame: a fixed tracker's or "
                              "the camera's [tracker]."),
    steps: str = typer.Option(None, "--steps", metavar="SECONDS",
                              help="A twiddle step every SECONDS, or 'change': one at every "
                              "motor change [change]."),
    delimiter: str = typer.Option(None, "--delimiter", help="CSV delimiter, or 'auto' [,]."),
    skip_bad_rows: bool = typer.Option(False, "--skip-bad-rows",
                                       help="Drop unparsable rows (and count them) "
                                       "instead of stopping at the first."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing log."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Turn a CSV recording (poses and motor positions) into a handcli log.

    Writes: -o FILE, the handcli MCAP log; stdout, what was imported (rows, steps,
    skipped rows).
    """
    hand = load_hand(hand_name)
    settings: dict[str, Any] = {}
    if map_file is not None:
        doc = parse_yaml(read_text(map_file, InputError, "import map"), str(map_file),
                         InputError)
        if doc is not None and not isinstance(doc, dict):
            raise InputError(f"{map_file}: expected a mapping of import settings, found "
                             f"{type(doc).__name__}")
        settings.update(doc or {})
    flags = {"time": time_col, "time_unit": time_unit, "position": position,
             "position_unit": position_unit, "orientation": orientation,
             "orientation_kind": orientation_kind, "euler_order": euler_order,
             "quaternion_order": quaternion_order, "angle_unit": angle_unit,
             "motor_unit": motor_unit, "ticks_per_turn": ticks_per_turn, "frame": frame,
             "delimiter": delimiter}
    settings.update({k: v for k, v in flags.items() if v is not None})
    if steps is not None:
        settings["steps"] = steps if steps == "change" else _number("--steps", steps)
    motors = dict(settings.get("motors") or {})
    for name, col in _pairs("--motor", motor).items():
        motors[name] = col
    if not motors:     # default: a column per finger motor, named after it
        motors = {n: n for n in hand.finger_motor}
    signs = _pairs("--motor-sign", motor_sign)
    zeros = _pairs("--motor-zero", motor_zero)
    for name in set(signs) | set(zeros):
        if name not in motors:
            raise InputError(f"--motor-sign/--motor-zero: no motor {name!r} (motors: "
                             f"{sorted(motors)})")
    for name in list(motors):
        spec = motors[name]
        spec = {"column": spec} if isinstance(spec, str) else dict(spec)
        if name in signs:
            spec["sign"] = _number("--motor-sign", signs[name])
        if name in zeros:
            spec["zero"] = _number("--motor-zero", zeros[name])
        motors[name] = spec
    settings["motors"] = motors
    m = import_map_from_dict(settings, str(map_file) if map_file else "options")
    missing = [n for n in hand.finger_motor if n not in m.motors]
    if missing:
        raise InputError(f"--motor: no column for the finger motors {missing} of hand "
                         f"{hand.name!r} (give --motor NAME=COL)")
    check_output_path(output, "-o", overwrite)
    rec = read_recording(csv_path, m, skip_bad_rows)
    hand_yaml = Path(hand.source).read_text(encoding="utf-8") if hand.source else ""
    summary = write_recording(rec, output, hand_yaml=hand_yaml,
                              hand_motor_names=hand.motor_names, m=m, source=str(csv_path),
                              overwrite=overwrite, command_line=list(sys.argv))
    out = {"log": summary.path, "hand": hand.name, "rows": summary.rows,
           "skipped_rows": summary.skipped, "steps": summary.steps,
           "duration_s": summary.duration_s, "frame": m.frame,
           "step_rule": "every motor change" if m.steps == "change" else f"every {m.steps} s",
           "first_skipped": [{"line": a, "column": b, "reason": c}
                             for a, b, c in summary.skipped_rows[:10]]}
    if json_out:
        print_json(out)
        return
    print(f"imported {summary.rows} rows of {csv_path} into {summary.path}: "
          f"{summary.steps} steps ({out['step_rule']}), {summary.duration_s:.1f} s, poses in "
          f"the {m.frame} frame, continuous (no settle events)")
    if summary.skipped:
        print(f"skipped {summary.skipped} bad rows; the first: " + "; ".join(
            f"line {a} column {b!r}: {c}" for a, b, c in summary.skipped_rows[:3]))
