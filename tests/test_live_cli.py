"""End to end: handcli twiddle/estimate on the virtual bus + camera, the setup file,
and Ctrl-C (motors held, log closed)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.devices.camera import VirtualCamera
from handcli.devices.intrinsics import Intrinsics
from handcli.logs.reader import read_log

pytestmark = pytest.mark.long

runner = CliRunner()


@pytest.fixture(scope="module")
def cam320(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cam") / "cam320.yaml"
    Intrinsics.from_fov(320, 240, 60.0).save(path)
    return path


def test_virtual_twiddle_log_then_estimate_converges(tmp_path: Path, cam320: Path) -> None:
    """The issue's end-to-end test: the log of a virtual twiddle estimates offline.

    At 320 x 240 the hand description's 30 mm palm tag registers the camera only to
    about 6 mm / 0.02 rad, which the estimator's gate rejects; a 60 mm palm tag (the
    virtual camera renders the configured size) registers it well enough. At that
    resolution the 20 mm POM tag's pose is off by up to about 1 mm from one still pose
    to the next (pixel quantisation: a bias per pose that averaging the step's frames
    does not remove), twice the default per-frame sigma, so the estimate is told
    --sigma-pos 1 mm / --sigma-rot 0.02 rad; with the defaults the truth itself scores
    chi2 up to 49 on 6 dof.
    """
    log = tmp_path / "run.mcap"
    r = runner.invoke(app, ["twiddle", "--port", "virtual", "--camera", "virtual",
                            "--intrinsics", str(cam320), "--steps", "8", "--amplitude", "0.3",
                            "--palm-tag-id", "1", "--palm-tag-size", "0.06",
                            "--seed", "1", "-o", str(log), "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["backend"] == "virtual" and out["steps_done"] == 8
    assert out["safe_stop"] == dict.fromkeys(["abduction", "right", "left", "thumb"],
                                             "holding")
    h = read_log(log)
    assert not h.recovered and len(h.steps()) == 8, (h.recovered, len(h.steps()))
    assert h.camera_in_hand is not None
    # every step has the dwell's frames after it settled: those after 0.3 s up to the
    # first at or past 0.6 s, at 30 Hz (the virtual camera runs on simulated time, so a
    # loaded machine delivers them all too)
    counts = [0 if s.frames_in_camera is None else len(s.frames_in_camera)
              for s in h.steps()]
    assert counts == [10] * 8, counts
    r = runner.invoke(app, ["estimate", str(log), "--particles", "4000", "--sigma-pos",
                            "0.001", "--sigma-rot", "0.02", "--json", "-q"])
    assert r.exit_code in (0, 3), r.output
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["max_abs_error_rad"] is not None and res["max_abs_error_rad"] < 0.06, (
        res["max_abs_error_rad"], counts, [(p["iteration"], p["max_abs_error_rad"])
                                           for p in res["per_iteration"]])


def _virtual_twiddle(log: Path, cam320: Path) -> Any:
    r = runner.invoke(app, ["twiddle", "--port", "virtual", "--camera", "virtual",
                            "--intrinsics", str(cam320), "--steps", "3", "--amplitude", "0.3",
                            "--seed", "5", "-o", str(log), "--json"])
    assert r.exit_code == 0, r.output
    return read_log(log)


def test_a_seeded_virtual_run_is_the_same_on_a_busy_machine(tmp_path: Path, cam320: Path,
                                                            monkeypatch) -> None:
    """The virtual hardware runs on simulated time: the same seed gives the same frames,
    motor readings, tag poses and truth, to the bit, however long each frame's rendering
    and detection took (here: a second run whose every frame takes 50 ms longer to
    render, more than the 33 ms frame period, as on a busy machine). Log times differ
    only by the start."""
    quiet = _virtual_twiddle(tmp_path / "quiet.mcap", cam320)
    render = VirtualCamera.read

    def slow(self):
        time.sleep(0.05)
        return render(self)

    monkeypatch.setattr(VirtualCamera, "read", slow)
    busy = _virtual_twiddle(tmp_path / "busy.mcap", cam320)
    assert len(quiet.steps()) == len(busy.steps()) == 3
    for key in ("motor_command", "motor_state_position", "motor_state_velocity",
                "motor_state_effort", "pom_in_camera", "truth"):
        a, b = np.asarray(getattr(quiet, key)), np.asarray(getattr(busy, key))
        assert a.shape == b.shape and np.array_equal(a, b), key
    for key in ("motor_state_t", "pom_t", "truth_t"):
        a, b = np.asarray(getattr(quiet, key)), np.asarray(getattr(busy, key))
        assert np.array_equal(a - a[0], b - b[0]), key
    # one frame period (30 Hz) between frames
    assert set(np.diff(np.asarray(quiet.pom_t)).tolist()) <= {33_333_333}


def test_setup_file_in_the_working_directory_drives_estimate(tmp_path: Path, cam320: Path,
                                                             monkeypatch) -> None:
    """handcli.yaml names the (virtual) port and camera: no live options needed."""
    (tmp_path / "handcli.yaml").write_text(
        f"hand: model_o\nport: virtual\ncamera: virtual\nintrinsics: {cam320}\n"
        "pom_tag: {id: 4, size: 0.02}\npalm_tag: {id: 1, size: 0.06}\n")
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["estimate", "--max-steps", "3", "--particles", "2000",
                            "--amplitude", "0.3", "--twiddle", "random", "--log", "e.mcap",
                            "--json", "-q"])
    assert r.exit_code in (0, 3), r.output
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["max_abs_error_rad"] is not None and res["max_abs_error_rad"] < 0.3
    h = read_log(tmp_path / "e.mcap")
    assert len(h.steps()) == 3 and not h.recovered
    assert len(h.estimate_t) == 3      # one joint estimate per step, as it happened
    meta = h.metadata["run"]
    assert meta["backend"] == "virtual" and meta["setup"].endswith("handcli.yaml")
    assert json.loads(meta["live"])["pom_tag"] == {"id": 4, "size": 0.02}


@pytest.mark.parametrize(("args", "message"), [
    (["--port", "virtual"], "expected a value for live hardware"),
    (["--port", "virtual", "--camera", "0"], "expected both virtual or neither"),
    (["--port", "virtual", "--camera", "virtual", "--pom-tag-size", "-1",
      "--pom-tag-id", "0"], "--pom-tag-size: expected a tag edge length"),
    (["--port", "virtual", "--camera", "virtual", "--baud", "12"], "--baud: expected a "
                                                                   "Dynamixel baud rate"),
    (["--port", "virtual", "--camera", "virtual", "--sim"], "--sim cannot be combined"),
])
def test_live_option_errors_are_one_line_exit_2(tmp_path: Path, args: list[str],
                                                message: str) -> None:
    r = runner.invoke(app, ["twiddle", *args, "-o", str(tmp_path / "x.mcap")])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("handcli: error:")]
    assert len(lines) == 1 and message in lines[0]
    assert not (tmp_path / "x.mcap").exists()


def test_ctrl_c_holds_the_motors_and_closes_the_log(tmp_path: Path, cam320: Path) -> None:
    """SIGINT in the middle of a live twiddle: exit 130, the log is complete (not a
    recovered file) and ends with the safe stop: every motor holding."""
    log = tmp_path / "int.mcap"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-c", "from handcli.cli.app import main; main()", "twiddle",
         "--port", "virtual", "--camera", "virtual", "--intrinsics", str(cam320),
         "--steps", "200", "-o", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 60
        # wait until a few steps are in the log (each step flushes a chunk; the reader
        # recovers the complete chunks of a file still being written)
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and log.stat().st_size > 0:
                try:
                    if len(read_log(log).steps()) >= 2:
                        break
                except Exception:  # the preamble is not complete yet
                    pass
            time.sleep(0.3)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted; motion stopped and the log was closed" in err
    h = read_log(log)
    assert not h.recovered
    assert 1 <= len(h.steps()) < 200
    notes = [e for _t, e in h.events if e.get("kind") == "note"]
    assert notes and notes[-1]["motors"] == dict.fromkeys(
        ["abduction", "right", "left", "thumb"], "holding")


def test_virtual_track_estimates_then_tracks_into_one_log(tmp_path: Path, cam320: Path
                                                         ) -> None:
    log = tmp_path / "track.mcap"
    config = tmp_path / "config.yaml"       # the estimate before tracking, on fewer
    config.write_text("particles: 2000\n"    # particles than the default 10,000,
                      "twiddle: {max_steps: 8}\n")   # and at most 8 twiddles
    r = runner.invoke(app, ["track", "--port", "virtual", "--camera", "virtual",
                            "--intrinsics", str(cam320), "--palm-tag-id", "1",
                            "--palm-tag-size", "0.06", "--steps", "3", "--seed", "3",
                            "--config", str(config), "--log", str(log), "--json", "-q"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["backend"] == "virtual" and out["steps"] == 3 and out["particles"] == 100
    assert out["max_abs_error_rad_max"] is not None and out["max_abs_error_rad_max"] < 0.3
    h = read_log(log)
    assert not h.recovered
    # estimation steps plus the 3 tracked ones, each with its joint estimate
    assert len(h.steps()) >= 4 and len(h.estimate_t) == len(h.steps())
    notes = [e for _t, e in h.events if e.get("kind") == "note"]
    assert set(notes[-1]["motors"].values()) == {"holding"}
