"""docs/bringup.md, run: every ``handcli`` command of the guide, in order, in one working
directory, against the servo emulator (``/dev/ttyUSB0`` -> ``virtual``, camera ``0`` ->
``virtual``). The guide's YAML blocks that start with ``# FILE`` are written as they come.
The lab's photos (board views, palm-tag frames, a camera frame) are rendered here."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.devices.intrinsics import BoardSpec, Intrinsics
from handcli.devices.render import (
    board_plane,
    look_at_pose,
    render_board_image,
    render_planes,
    render_tags,
)
from handcli.model.se3 import make_pose, matrix_from_rotvec

pytestmark = pytest.mark.long

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "bringup.md"
CAMERA = Intrinsics(K=[[560.0, 0, 319.5], [0, 560.0, 239.5], [0, 0, 1]], width=640, height=480)
runner = CliRunner()


def guide_steps(text: str) -> list[tuple[str, str, str]]:
    """('command', argv text, '') or ('file', name, content) in document order."""
    steps = []
    for lang, body in re.findall(r"```(\w+)\n(.*?)```", text, flags=re.S):
        lines = body.splitlines()
        if lang == "sh":
            steps += [("command", ln.strip(), "") for ln in lines
                      if ln.strip().startswith("handcli ")]
        elif lang == "yaml" and lines and lines[0].startswith("# ") and \
                lines[0][2:].strip().endswith(".yaml"):
            steps.append(("file", lines[0][2:].strip(), body))
    return steps


def virtualise(text: str) -> str:
    return text.replace("/dev/ttyUSB0", "virtual").replace("camera: 0", "camera: virtual")


def render_lab_photos(d: Path) -> None:
    """What the lab photographs: 12 views of the ChArUco board, 4 frames of the palm
    tag, one frame with the POM and palm tags."""
    rng = np.random.default_rng(5)
    spec = BoardSpec("charuco", (9, 6), 0.03, 0.022, "DICT_5X5_100")
    tex = render_board_image(spec.cv_board(), 40)
    (d / "board").mkdir()
    half = np.array([9 * 0.03 / 2, 6 * 0.03 / 2, 0.0])
    for k in range(12):
        R = matrix_from_rotvec(np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6),
                                         rng.uniform(-0.4, 0.4)]))
        centre = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.03),
                           rng.uniform(0.35, 0.5)])
        plane = board_plane(tex, (9 * 0.03, 6 * 0.03), make_pose(R, centre - R @ half), 0.03)
        cv2.imwrite(str(d / "board" / f"view_{k:02d}.png"),
                    render_planes(CAMERA, [plane], blur_sigma_px=0.5, noise_std=1.0, rng=rng))
    (d / "palm").mkdir()
    palm = look_at_pose([0.02, 0.03, 0.3], roll=0.2, tilt_x=0.3)
    for k in range(4):
        cv2.imwrite(str(d / "palm" / f"palm_{k}.png"),
                    render_tags(CAMERA, [(1, palm)], 0.03, blur_sigma_px=0.5, noise_std=1.0,
                                rng=rng))
    cv2.imwrite(str(d / "frame.png"), render_tags(
        CAMERA, [(1, palm), (0, look_at_pose([-0.03, -0.02, 0.28], roll=-0.3))], [0.03, 0.02]))


def test_the_guide_has_the_commands_it_describes() -> None:
    steps = guide_steps(GUIDE.read_text(encoding="utf-8"))
    commands = [s[1].split()[1] for s in steps if s[0] == "command"]
    for name in ("scan", "motors", "calibrate", "grasp", "tags", "twiddle"):
        assert name in commands, name
    assert [s[1] for s in steps if s[0] == "file"].count("handcli.yaml") == 3


def test_every_command_of_the_guide_runs_on_the_emulator(tmp_path: Path, monkeypatch) -> None:
    render_lab_photos(tmp_path)
    monkeypatch.chdir(tmp_path)
    ran = []
    for kind, what, body in guide_steps(GUIDE.read_text(encoding="utf-8")):
        if kind == "file":
            (tmp_path / what).write_text(virtualise(body), encoding="utf-8")
            continue
        argv = shlex.split(virtualise(what))[1:]
        r = runner.invoke(app, argv)
        assert r.exit_code == 0, (what, r.output)
        assert "Traceback" not in r.output
        ran.append(argv[0])
    assert len(ran) >= 14
    assert (tmp_path / "calibration.yaml").is_file() and (tmp_path / "grasp.yaml").is_file()
    assert (tmp_path / "camera.yaml").is_file() and (tmp_path / "extrinsics.yaml").is_file()
    assert (tmp_path / "first.mcap").is_file()
