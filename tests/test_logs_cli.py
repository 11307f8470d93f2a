"""`handcli log info`: summary text, --json fields, recovery report, exit 2 on bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.logs.writer import LogWriter
from handcli.model import se3

runner = CliRunner()


def write_log(path: Path, *, truth: bool, chunk_size: int = 64 * 1024, steps: int = 6) -> None:
    with LogWriter(path, hand_yaml="name: model_o\n", command_line=["handcli", "twiddle"],
                   metadata={"object": "C"}, chunk_size=chunk_size) as w:
        w.camera_in_hand(0, np.eye(4))
        for k in range(steps):
            t = 1_000_000_000 * k
            w.motor_command(t, ["a", "b"], [0.1 * k, -0.1 * k])
            w.event(t + 1, "settled")
            for j in range(3):
                w.pom_tag(t + 10 + j, se3.make_pose(np.eye(3), [0, 0, 0.3 + 0.01 * j]))
            if truth:
                w.joint_truth(t + 20, ["thumb_proximal"], [0.4])
        w.event(1_000_000_000 * steps - 500_000_000, "note", text="end")


def test_info_json_fields(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    write_log(path, truth=True)
    res = runner.invoke(app, ["log", "info", str(path), "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    assert s["hand"] == "model_o"
    assert s["duration_s"] == pytest.approx(5.5)
    assert s["steps"] == 6 and s["pom_frames"] == 18
    assert s["ground_truth"] is True and s["recovered"] is False and s["recovery_note"] is None
    assert s["topics"]["/handcli/pom_tag"] == {"type": "geometry_msgs/msg/PoseStamped",
                                               "count": 18}
    assert s["topics"]["/handcli/event"]["count"] == 7
    assert s["topics"]["/handcli/palm_tag"]["count"] == 0
    assert s["command_line"] == ["handcli", "twiddle"]
    assert "run" in s["metadata"] and s["metadata"]["run"] == ["object"]
    assert s["attachments"] == {"hand.yaml": len("name: model_o\n")}


def test_info_text_reports_truncation(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    write_log(path, truth=False, chunk_size=300, steps=40)
    full = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full[: len(full) // 2])
    res = runner.invoke(app, ["log", "info", str(cut)])
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "hand:         model_o" in out
    assert "ground truth: no" in out
    assert "recovered:    yes: recovered" in out and "cut off at byte" in out
    assert "/handcli/motor_command" in out
    res = runner.invoke(app, ["log", "info", str(cut), "--json"])
    s = json.loads(res.stdout)
    assert s["recovered"] is True and 0 < s["steps"] < 40
    assert s["recovery_note"].startswith("recovered ")


@pytest.mark.parametrize("content", [None, b"", b"not an mcap at all"])
def test_info_bad_input_exits_2_with_one_line(tmp_path: Path, content: bytes | None) -> None:
    path = tmp_path / "x.mcap"
    if content is not None:
        path.write_bytes(content)
    res = runner.invoke(app, ["log", "info", str(path)])
    assert res.exit_code == 2
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("handcli: error: log ") and str(path) in err[0]
    assert res.stdout == ""


def test_info_subprocess(tmp_path: Path) -> None:
    """The installed entry point, as a user runs it."""
    path = tmp_path / "run.mcap"
    write_log(path, truth=True)
    proc = subprocess.run([sys.executable, "-m", "handcli.cli.app", "log", "info", str(path),
                           "--json"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["ground_truth"] is True
    proc = subprocess.run([sys.executable, "-m", "handcli.cli.app", "log", "info",
                           str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "is a directory" in proc.stderr
