"""``handcli calibrate hand --from-log LOG [LOG...] --hand H -o HAND.yaml``: fit the
hand description (and each log's camera-to-hand transform) from recorded motion.

Fits what the recordings identify (the fingers' rest lean, the proximal link length,
the pulley ratios, the contact points, the spring ratio, the motor zeros, the camera
as a hand-eye problem) under priors centred on the description
(:func:`handcli.run.recorded.calibrate_from_logs`), prints each fitted value with
its std and what the data could not identify, and writes a hand description that
``handcli hands check`` accepts.

``calibrate hand`` without ``--from-log`` is the motor-zero search on the servo bus
(:mod:`handcli.cli.calibrate`): :func:`extend_hand_command` turns that command into
one that does either, keeping every one of its options.
"""

from __future__ import annotations

import inspect
import math
import sys
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import typer

from handcli.cli.common import (
    check_output_path,
    cli_errors,
    err_console,
    from_old_spelling,
    old_spelling,
    print_json,
)
from handcli.cli.log_hand import hand_for_log
from handcli.devices.intrinsics import save_camera_in_hand
from handcli.errors import EXIT_MODEL_MISMATCH, InputError
from handcli.files import atomic_write_text
from handcli.logs.reader import read_log
from handcli.model.se3 import rotvec_from_matrix
from handcli.run.recorded import calibrate_from_logs

_OPTIONS: list[tuple[str, Any, Any]] = [
    ("from_log", bool, typer.Option(False, "--from-log",
                                    help="Fit the hand from the motion in the LOG files "
                                    "(no servo bus; --port is not used).")),
    ("logs", list[Path] | None, typer.Argument(None, metavar="LOG",
                                               help="With --from-log: handcli logs (e.g. "
                                               "from 'log import') of the hand.")),
    ("fit", str, typer.Option("all", "--fit", help="With --from-log: which parameters: "
                              "all (lean, link, pulleys, contacts, springs, motor zeros) "
                              "or model (pulleys, contacts, springs).")),
    ("prior_scale", float, typer.Option(1.0, "--prior-scale", help="With --from-log: "
                                        "multiply every parameter's prior std.")),
    ("sigma_p", float, typer.Option(0.0005, "--sigma-pos", metavar="M",
                                    help="With --from-log: per-frame position noise, m.")),
    ("sigma_r", float, typer.Option(0.01, "--sigma-rot", metavar="RAD",
                                    help="With --from-log: per-frame rotation noise, rad.")),
    ("sigma_p_old", float | None, old_spelling("--sigma-p", "--sigma-pos", "M")),
    ("sigma_r_old", float | None, old_spelling("--sigma-r", "--sigma-rot", "RAD")),
    ("max_obs", int, typer.Option(300, "--max-obs", help="With --from-log: observations "
                                  "per log the fit uses (evenly spaced).")),
    ("extrinsics_out", Path | None, typer.Option(None, "--extrinsics-out", metavar="FILE",
                                                 help="With --from-log: also write the "
                                                 "first log's fitted camera_in_hand (the "
                                                 "YAML of 'calibrate extrinsics').")),
    ("keep_camera", bool, typer.Option(False, "--keep-camera", help="With --from-log: "
                                       "keep the logs' camera_in_hand instead of fitting "
                                       "it (when every log holds one).")),
]


def hand_from_log(logs: list[Path], hand_name: str | None, output: Path, *, fit: str = "all",
                  prior_scale: float = 1.0, sigma_p: float = 0.0005, sigma_r: float = 0.01,
                  max_obs: int = 300, keep_camera: bool = False,
                  extrinsics_out: Path | None = None, json_out: bool = False) -> None:
    """The ``--from-log`` fit: read the logs, fit, write the description, print. The hand
    is ``hand_name``, or the description the first log stores."""
    if not logs:
        raise InputError("--from-log: expected at least one LOG, found none")
    if fit not in ("all", "model"):
        raise InputError(f"--fit: expected all or model, found {fit!r}")
    for name, v in (("--prior-scale", prior_scale), ("--sigma-pos", sigma_p),
                    ("--sigma-rot", sigma_r)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{name}: expected a positive number, found {v}")
    if max_obs < 10:
        raise InputError(f"--max-obs: expected at least 10, found {max_obs}")
    check_output_path(output, "-o", True)
    check_output_path(extrinsics_out, "--extrinsics-out", True)
    read = [read_log(p) for p in logs]
    hand = hand_for_log(hand_name, read[0], logs[0])
    hf = calibrate_from_logs(read, hand, parameters=fit, prior_scale=prior_scale,
                             sigma_p=sigma_p, sigma_r=sigma_r, max_obs=max_obs,
                             fit_camera=not keep_camera,
                             source=", ".join(str(p) for p in logs),
                             progress=lambda msg: err_console().print(f"handcli: {msg}"))
    atomic_write_text(output, hf.hand_yaml)
    if extrinsics_out is not None:
        c = hf.cameras[0]
        save_camera_in_hand(extrinsics_out, np.asarray(c["camera_in_hand"]), extra={
            "method": {"procedure": "calibrate hand --from-log (hand-eye from motion)",
                       "log": str(logs[0]), "position_std_mm": c["position_std_mm"],
                       "rotation_std_deg": c["rotation_std_deg"]}})
    if json_out:
        out = hf.to_json()
        out["output"] = str(output)
        out["logs"] = [str(p) for p in logs]
        print_json(out)
        _exit_on_verdict(hf.verdict())
        return
    print(f"hand {hand.name} fitted from {len(logs)} log(s), cost "
          f"{hf.fit.cost_per_residual:.3g} per residual; written to {output}")
    print(f"  {'parameter':<22}{'described':>12}{'fitted':>12}{'std':>11}{'prior std':>11}")
    for p in hf.parameters:
        unit = p["unit"]
        flag = "" if p["identified"] else "   not identified (the prior holds it)"
        print(f"  {p['name']:<22}{p['described']:>12.5g}{p['fitted']:>12.5g}"
              f"{p['std'] * (p['fitted'] if p['name'].startswith('log_') else 1):>11.3g}"
              f"{p['prior_std'] * (p['described'] if p['name'].startswith('log_') else 1):>11.3g}"
              f" {unit}{flag}")
    for i, c in enumerate(hf.cameras):
        X = np.asarray(c["camera_in_hand"])
        print(f"  log {i} camera_in_hand: position {np.round(X[:3, 3], 5).tolist()} m "
              f"(std {np.round(c['position_std_mm'], 2).tolist()} mm), rotation vector "
              f"{np.round(rotvec_from_matrix(X[:3, :3]), 4).tolist()} rad (std "
              f"{np.round(c['rotation_std_deg'], 2).tolist()} deg)")
    print("  not identified by the data: " + (", ".join(hf.unidentified) or "none"))
    for n in hf.notes:
        print(f"  note: {n}")
    _exit_on_verdict(hf.verdict())


def _exit_on_verdict(verdict: str) -> None:
    """A fit that is not a calibration: one line on stderr and exit 6 (model mismatch);
    what was written stays, for inspection."""
    if verdict:
        print(f"handcli: calibrate hand: {verdict} (exit {EXIT_MODEL_MISMATCH})",
              file=sys.stderr)
        raise typer.Exit(EXIT_MODEL_MISMATCH)


def extend_hand_command(app: typer.Typer, name: str = "hand") -> None:
    """Give the registered ``calibrate hand`` command ``--from-log LOG...`` and its
    options: with them it runs :func:`hand_from_log`, without them the original
    command (whose ``--port`` becomes optional, and required only then)."""
    info = next((c for c in app.registered_commands if c.name == name), None)
    if info is None or info.callback is None:
        raise RuntimeError(f"calibrate: no command {name!r} to extend")
    original: Callable[..., Any] = info.callback
    sig = inspect.signature(original, eval_str=True)
    hints = typing.get_type_hints(inspect.unwrap(original))
    params = []
    for p in sig.parameters.values():
        default = p.default
        if p.name == "port":
            default = typer.Option(None, "--port", help=(default.help or "") +
                                   " Required without --from-log.")
        elif p.name == "output":
            default = typer.Option(..., "-o", "--output", help="The calibration YAML to "
                                   "write (with --from-log: the fitted hand description).")
        params.append(p.replace(annotation=hints.get(p.name, p.annotation),
                                default=default))
    ours = {n for n, _, _ in _OPTIONS}
    clash = ours & set(sig.parameters)
    if clash:
        raise RuntimeError(f"calibrate {name}: options {sorted(clash)} exist already")
    params += [inspect.Parameter(n, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=d,
                                 annotation=a) for n, a, d in _OPTIONS]

    @cli_errors
    def combined(**kw: Any) -> Any:
        mine = {n: kw.pop(n) for n in ours}
        if mine["from_log"] or mine["logs"]:
            if not mine["from_log"]:
                raise InputError("LOG arguments: give --from-log to fit the hand from logs")
            check_output_path(kw["output"], "-o", kw["overwrite"])
            check_output_path(mine["extrinsics_out"], "--extrinsics-out", kw["overwrite"])
            cmd = "calibrate hand"
            sigma_p = from_old_spelling(mine["sigma_p"], mine["sigma_p_old"], cmd,
                                        "--sigma-p", "--sigma-pos")
            sigma_r = from_old_spelling(mine["sigma_r"], mine["sigma_r_old"], cmd,
                                        "--sigma-r", "--sigma-rot")
            return hand_from_log(list(mine["logs"] or []), kw["hand_name"], kw["output"],
                                 fit=mine["fit"], prior_scale=mine["prior_scale"],
                                 sigma_p=sigma_p, sigma_r=sigma_r,
                                 max_obs=mine["max_obs"], keep_camera=mine["keep_camera"],
                                 extrinsics_out=mine["extrinsics_out"],
                                 json_out=bool(kw.get("json_out")))
        return original(**kw)     # the port may come from the setup file

    combined.__signature__ = sig.replace(parameters=params)  # type: ignore[attr-defined]
    combined.__annotations__ = {p.name: p.annotation for p in params}
    combined.__doc__ = ("Find each finger motor's zero on the servo bus (--port), or fit "
                        "the hand description from recorded motion (--from-log LOG...)."
                        "\n\nWrites: -o FILE, the calibration YAML (with --from-log: the "
                        "fitted hand description); --extrinsics-out FILE, the fitted "
                        "camera_in_hand; stdout, what was found.")
    combined.__name__ = name
    info.callback = combined
