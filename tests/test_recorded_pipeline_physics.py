"""The lab-style CSV route of ``tests/test_recorded_pipeline.py`` on a recording from the
physics world (a file of its own, so that the two long routes run on different test
workers)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.description import load_hand
from handcli.run.synthetic_recording import make_recording, true_hand_of

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_recorded_pipeline import LEAN, R_M, _import_args

pytestmark = pytest.mark.long

runner = CliRunner()


def test_a_physics_world_recording_is_said_not_to_fit_the_model(tmp_path):
    """A CSV from the physics world (rolling and sliding contacts, stretching tendons,
    gravity) through the same route: the paper's model does not describe that motion,
    and the commands say so instead of reporting a camera they did not find:
    ``calibrate hand --from-log`` leaves every camera coordinate unidentified, with a
    note on the fit's cost, and ``predict`` says where the model loses."""
    pytest.importorskip("mujoco")
    hand = load_hand("model_o")
    rec = make_recording(true_hand_of(hand, LEAN, R_M), seconds=40.0, seed=3,
                         tag_pos_sigma=0.0001, tag_rot_sigma=0.002, window=0.25,
                         amplitude=0.1, world="physics")
    truth = rec.truth
    assert truth["world"] == "physics" and "pom_in_grasp" not in truth
    csv = tmp_path / "rec.csv"
    csv.write_text(rec.csv_text)
    assert runner.invoke(app, _import_args(csv, tmp_path / "rec.mcap", truth)).exit_code == 0
    noise = ["--sigma-pos", "0.0001", "--sigma-rot", "0.002"]
    res = runner.invoke(app, ["calibrate", "hand", "--from-log", str(tmp_path / "rec.mcap"),
                              "--hand", "model_o", "-o", str(tmp_path / "fitted.yaml"),
                              *noise, "--json"])
    # the fit is written for inspection, and the exit code says it is no calibration
    assert res.exit_code == 6, res.output
    assert (tmp_path / "fitted.yaml").is_file()
    assert "does not describe these recordings" in res.stderr
    cal = json.loads(res.stdout)
    assert cal["fit_cost_per_residual"] > 10          # far beyond the noise model
    assert "does not describe" in cal["verdict"]
    assert any("per whitened residual" in n for n in cal["notes"])
    assert {f"camera_{a}" for a in ("x", "y", "z", "rx", "ry", "rz")} <= \
        set(cal["unidentified"])
    res = runner.invoke(app, ["predict", str(tmp_path / "rec.mcap"), "--hand",
                              str(tmp_path / "fitted.yaml"), *noise, "--json"])
    assert res.exit_code == 0, res.output
    pr = json.loads(res.stdout)
    notes = pr["verdict"]
    model, still = pr["model"]["rms_position_mm"], pr["still"]["rms_position_mm"]
    assert model > still                              # the model describes no motion here
    assert any("LOSES to the object staying still in position" in n for n in notes)
