"""One command line everywhere: old spellings kept for one version with a one-line note,
options that mean the same thing taken alike, the hand of a log run taken from the log."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.cli.samples import SAMPLES

runner = CliRunner()
TAGS = SAMPLES["tags_model_o"].paths()


def _notes(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if "deprecated" in ln]


def test_predict_old_noise_spellings_work_with_a_note() -> None:
    new = runner.invoke(app, ["predict", "--sample", "model_o_C", "--sigma-pos", "0.001",
                              "--sigma-rot", "0.02", "--json"])
    old = runner.invoke(app, ["predict", "--sample", "model_o_C", "--sigma-p", "0.001",
                              "--sigma-r", "0.02", "--json"])
    assert new.exit_code == old.exit_code == 0, (new.output, old.output)
    assert json.loads(new.stdout) == json.loads(old.stdout)
    assert _notes(new.stderr) == []
    assert _notes(old.stderr) == [
        "handcli: note: 'predict --sigma-p' is deprecated and will be removed in the next "
        "version; write 'predict --sigma-pos'",
        "handcli: note: 'predict --sigma-r' is deprecated and will be removed in the next "
        "version; write 'predict --sigma-rot'"]


def test_predict_takes_the_hand_the_log_stores() -> None:
    res = runner.invoke(app, ["predict", "--sample", "t42_MC", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["hand"] == "t42"


def test_calibrate_hand_from_a_missing_log_names_it(tmp_path: Path) -> None:
    res = runner.invoke(app, ["calibrate", "hand", "--from-log", str(tmp_path / "no.mcap"),
                              "-o", str(tmp_path / "h.yaml")])
    assert res.exit_code == 2
    assert res.stderr.strip() == f"handcli: error: log {tmp_path / 'no.mcap'}: no such file"


def _extrinsics(tmp_path: Path, *extra: str):
    folder = tmp_path / "views"
    folder.mkdir(exist_ok=True)
    shutil.copy(TAGS[0], folder / "view.png")
    return runner.invoke(app, ["calibrate", "extrinsics", "--camera", str(folder), "-i",
                               str(TAGS[1]), "--palm-tag-in-hand", "0 0 0 0 0 0 1",
                               "--palm-tag-id", "1", "--palm-tag-size", "0.03", "-o",
                               str(tmp_path / "e.yaml"), "--overwrite", "--json", *extra])


def test_calibrate_extrinsics_views_and_its_old_spelling(tmp_path: Path) -> None:
    """--views N (as calibrate camera's) averages N views; --frames, its old name, clashed
    with estimate's --frames all|first and is kept for one version with a note."""
    new = _extrinsics(tmp_path, "--views", "2")
    old = _extrinsics(tmp_path, "--frames", "2")
    assert new.exit_code == old.exit_code == 0, (new.output, old.output)
    assert json.loads(new.stdout)["views"] == json.loads(old.stdout)["views"] >= 1
    assert _notes(new.stderr) == []
    assert _notes(old.stderr) == [
        "handcli: note: 'calibrate extrinsics --frames' is deprecated and will be removed "
        "in the next version; write 'calibrate extrinsics --views'"]


def test_calibrate_cameras_take_a_folder_or_video_as_the_live_commands(tmp_path) -> None:
    """--camera CAMERA is a string on every command: an index, a video file or a folder
    (the calibrate commands used to refuse anything but a number)."""
    (tmp_path / "empty").mkdir()
    for args in (["calibrate", "camera", "--board", "chessboard", "--square-size", "0.03"],
                 ["calibrate", "extrinsics", "-i", str(TAGS[1]), "--palm-tag-in-hand",
                  "0 0 0 0 0 0 1", "--palm-tag-id", "1", "--palm-tag-size", "0.03"]):
        res = runner.invoke(app, [*args, "--camera", str(tmp_path / "empty"), "-o",
                                  str(tmp_path / "out.yaml")])
        assert res.exit_code == 2
        assert res.stderr.startswith(f"handcli: error: image folder {tmp_path / 'empty'}: "
                                     "no images found"), res.stderr
