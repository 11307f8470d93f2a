"""``handcli predict LOG``: how well the paper's model predicts a log.

Fits the initial configuration (and, unless the log holds it, the camera-to-hand
transform) on the first part of the log, predicts the object's pose over the rest
from the motor moves alone, and reports the RMS and worst position and rotation
errors beside two baselines fitted on the same part: the object stays still, and an
affine map from motor change to pose change (:func:`handcli.run.recorded.predict_log`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from handcli.cli.common import (
    check_output_path,
    cli_errors,
    from_old_spelling,
    old_spelling,
    print_json,
)
from handcli.cli.log_hand import hand_for_log
from handcli.cli.samples import SAMPLE_LOG, log_or_sample, required_log
from handcli.devices.intrinsics import load_camera_in_hand
from handcli.errors import InputError
from handcli.files import PLOT_SUFFIXES
from handcli.logs.reader import read_log
from handcli.model.se3 import rotvec_from_matrix
from handcli.run.recorded import plot_prediction, predict_log


@cli_errors
def predict(
    log_path: Path = typer.Argument(None, metavar="LOG", help="A handcli .mcap log (or "
                                    "--sample)."),
    sample_name: str = SAMPLE_LOG,
    hand_name: str = typer.Option(None, "--hand", help="Hand description: model_o, t42 or a "
                                  "YAML path (default: the one stored in the log)."),
    split: float = typer.Option(0.5, "--split", help="Fraction of the log's observations "
                                "the fits use; the rest is predicted."),
    fit_camera: bool = typer.Option(False, "--fit-camera", help="Fit the camera-to-hand "
                                    "transform even when the log holds one."),
    extrinsics: Path = typer.Option(None, "--extrinsics", metavar="FILE",
                                    help="A known camera_in_hand (the YAML of 'calibrate "
                                    "extrinsics' or of 'calibrate hand --from-log "
                                    "--extrinsics-out'), not fitted."),
    sigma_p: float = typer.Option(0.0005, "--sigma-pos", metavar="M",
                                  help="Per-frame position noise of the poses, m."),
    sigma_r: float = typer.Option(0.01, "--sigma-rot", metavar="RAD",
                                  help="Per-frame rotation noise of the poses, rad."),
    sigma_p_old: float = old_spelling("--sigma-p", "--sigma-pos", "M"),
    sigma_r_old: float = old_spelling("--sigma-r", "--sigma-rot", "RAD"),
    plot: Path = typer.Option(None, "--plot", metavar="FILE",
                              help="Plot the errors over time to this PNG."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --plot."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Predict the object's pose from the motor moves alone; compare with baselines.

    Writes: stdout, the prediction errors; --plot FILE, the figure.
    """
    log_path = required_log(log_or_sample(log_path, sample_name))
    sigma_p = from_old_spelling(sigma_p, sigma_p_old, "predict", "--sigma-p", "--sigma-pos")
    sigma_r = from_old_spelling(sigma_r, sigma_r_old, "predict", "--sigma-r", "--sigma-rot")
    check_output_path(plot, "--plot", overwrite)
    for name, v in (("--sigma-pos", sigma_p), ("--sigma-rot", sigma_r)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"{name}: expected a positive number, found {v}")
    check_output_path(plot, "--plot", True, PLOT_SUFFIXES)
    if extrinsics is not None and fit_camera:
        raise InputError("--extrinsics: not with --fit-camera (one gives the camera, the "
                         "other fits it)")
    camera = None if extrinsics is None else load_camera_in_hand(extrinsics)
    log = read_log(log_path)
    hand = hand_for_log(hand_name, log, log_path)
    p = predict_log(log, hand, split=split, camera_in_hand=camera, fit_camera=fit_camera,
                    sigma_p=sigma_p, sigma_r=sigma_r)
    if plot is not None:
        plot_prediction(p, str(plot))
    if json_out:
        out = p.to_json()
        out["log"] = str(log_path)
        out["plot"] = None if plot is None else str(plot)
        print_json(out)
        return
    X = p.camera_in_hand
    print(f"predict {log_path} with hand {p.hand}: fitted on the first {p.fit_observations} "
          f"of {p.observations} observations (cost {p.fit_cost_per_residual:.3g} per "
          f"residual), predicted the other {p.observations - p.fit_observations} from the "
          "motor moves alone")
    given = "from the log" if extrinsics is None else f"from {extrinsics}"
    print(f"camera_in_hand ({'fitted' if p.camera_fitted else given}): position "
          f"{np.round(X[:3, 3], 5).tolist()} m, rotation vector "
          f"{np.round(rotvec_from_matrix(X[:3, :3]), 4).tolist()} rad")
    print(f"{'':14}{'RMS pos mm':>11}{'max pos mm':>11}{'RMS rot deg':>12}{'max rot deg':>12}")
    for name, s in (("model", p.model), ("still object", p.still),
                    ("linear map", p.linear)):
        print(f"{name:<14}{s['rms_position_mm']:>11.3f}{s['max_position_mm']:>11.3f}"
              f"{s['rms_rotation_deg']:>12.3f}{s['max_rotation_deg']:>12.3f}")
    for v in p.verdict:
        print(v)
    if plot is not None:
        print(f"plot: {plot}")
