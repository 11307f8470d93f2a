"""A lab-style CSV made in the model world with known truth, through the whole route:
``log import`` -> ``calibrate hand --from-log`` (a deliberately wrong description) ->
``predict``. Targets: the camera-to-hand transform within 1 mm and 1 degree, and the
model's position error at most half the linear map's.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.description import load_hand
from handcli.devices.intrinsics import load_camera_in_hand
from handcli.model import se3
from handcli.run.synthetic_recording import make_recording, true_hand_of

runner = CliRunner()
LEAN, R_M = 0.08, 1.04


def _camera_error(X, truth) -> tuple[float, float]:
    """Position (mm) and rotation (deg) error of camera_in_hand X against the truth."""
    Xt = np.asarray(truth)
    X = np.asarray(X)
    ang = np.linalg.norm(se3.rotvec_from_matrix((X[:3, :3].T @ Xt[:3, :3])[None])[0])
    return float(np.linalg.norm(X[:3, 3] - Xt[:3, 3]) * 1e3), math.degrees(ang)


def _import_args(csv, out, truth) -> list[str]:
    """``log import`` of a synthetic Model O recording, its motor columns, zeros and
    signs as the recording's truth gives them."""
    args = ["log", "import", str(csv), "--hand", "model_o", "-o", str(out)]
    for name, zero, sign in zip(truth["motor_names"], truth["motor_zero_ticks"],
                                truth["motor_sign"], strict=True):
        args += ["--motor", f"{name}=motor_{name}", "--motor-zero", f"{name}={zero}",
                 "--motor-sign", f"{name}={sign}"]
    return args


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    hand = load_hand("model_o")
    rec = make_recording(true_hand_of(hand, LEAN, R_M), seconds=90.0, seed=3,
                         tag_pos_sigma=0.0001, tag_rot_sigma=0.002, window=0.4,
                         amplitude=0.1)
    d = tmp_path_factory.mktemp("pipe")
    csv = d / "rec.csv"
    csv.write_text(rec.csv_text)
    return d, csv, rec


def test_import_calibrate_predict(recording):
    d, csv, rec = recording
    truth = rec.truth
    res = runner.invoke(app, [*_import_args(csv, d / "rec.mcap", truth), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["rows"] == rec.rows

    noise = ["--sigma-pos", "0.0001", "--sigma-rot", "0.002"]
    res = runner.invoke(app, ["calibrate", "hand", "--from-log", str(d / "rec.mcap"),
                              "--hand", "model_o", "-o", str(d / "fitted.yaml"), *noise,
                              "--extrinsics-out", str(d / "ext.yaml"), "--json"])
    assert res.exit_code == 0, res.output
    cal = json.loads(res.stdout)
    by = {p["name"]: p for p in cal["parameters"]}
    r_m = by["log_r_m"]
    assert abs(r_m["offset"] - math.log(R_M)) <= 3 * r_m["std"]
    assert r_m["identified"]
    for f in truth["motor_names"]:
        lean = by[f"{f}_lean"]
        assert abs(lean["offset"] - LEAN) <= 3 * lean["std"]
    cam = cal["cameras"][0]
    dp, dr = _camera_error(cam["camera_in_hand"], truth["camera_in_hand"])
    assert dp < 1.0 and dr < 1.0, (dp, dr)
    err_mm = (np.asarray(cam["camera_in_hand"])[:3, 3] -
              np.asarray(truth["camera_in_hand"])[:3, 3]) * 1e3
    assert np.all(np.abs(err_mm) <= 3 * np.asarray(cam["position_std_mm"])), err_mm
    assert runner.invoke(app, ["hands", "check", str(d / "fitted.yaml")]).exit_code == 0
    np.testing.assert_allclose(load_camera_in_hand(d / "ext.yaml"), cam["camera_in_hand"],
                               atol=1e-12)

    res = runner.invoke(app, ["predict", str(d / "rec.mcap"), "--hand",
                              str(d / "fitted.yaml"), *noise, "--plot",
                              str(d / "pred.png"), "--json"])
    assert res.exit_code == 0, res.output
    pr = json.loads(res.stdout)
    assert pr["camera_fitted"]
    dp, dr = _camera_error(pr["camera_in_hand"], truth["camera_in_hand"])
    assert dp < 1.0 and dr < 1.0, (dp, dr)
    assert pr["model"]["rms_position_mm"] * 2 <= pr["linear"]["rms_position_mm"]
    assert pr["model"]["rms_position_mm"] < pr["still"]["rms_position_mm"]
    assert (d / "pred.png").stat().st_size > 1000
