"""`--json` on every command and subcommand, over a good and a bad input each: stdout is
exactly one JSON object (on failure: error, input and exit_code, beside one line on
stderr). A command added without a case here fails the coverage test."""

from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from typer.core import TyperGroup
from typer.testing import CliRunner

from handcli.cli.app import COMMANDS, app, load_command, main
from handcli.cli.samples import SAMPLES
from handcli.devices.intrinsics import Intrinsics
from handcli.devices.render import board_plane, chessboard_image, render_planes
from handcli.model.se3 import make_pose, matrix_from_rotvec

pytestmark = pytest.mark.long

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]
LOG = str(SAMPLES["model_o_C"].path)
PNG, INTR = (str(p) for p in SAMPLES["tags_model_o"].paths())
PALM = ["--palm-tag-in-hand", "0 0 0 0 0 0 1", "--palm-tag-id", "1", "--palm-tag-size", "0.03"]


def _paths(cmd, path):
    yield path
    if isinstance(cmd, TyperGroup):
        for name, sub in cmd.commands.items():
            yield from _paths(sub, f"{path} {name}")


def _takes_json(path: str) -> bool:
    cmd = load_command(path.split()[0])
    for name in path.split()[1:]:
        cmd = cmd.commands[name]
    return any("--json" in getattr(p, "opts", ()) for p in cmd.params)


PATHS = [p for name in COMMANDS for p in _paths(load_command(name), name) if _takes_json(p)]


@pytest.fixture(scope="module")
def d(tmp_path_factory) -> Path:
    """Inputs: a CSV recording, chessboard views, a calibration
    of the virtual hand and an estimate of the sample log."""
    d = tmp_path_factory.mktemp("json")
    rows = ["time,tx,ty,tz,rx,ry,rz,m1,m2"]
    for i in range(40):
        rows.append(f"{i * 0.1:.2f},{0.01 * (i % 3):.4f},0.02,0.25,0.1,0.0,0.0,"
                    f"{2048 + 40 * (i // 4)},{2048 - 30 * (i // 4)}")
    (d / "rec.csv").write_text("\n".join(rows) + "\n")
    (d / "map.yaml").write_text("motors: {a: m1, b: m2}\nframe: camera\n")
    intr = Intrinsics(K=[[610.0, 0, 320.0], [0, 610.0, 240.0], [0, 0, 1]], dist=[0.0] * 5,
                      width=640, height=480)
    (d / "views").mkdir()
    tex = chessboard_image((9, 6), 40)
    rng = np.random.default_rng(5)
    for k in range(6):
        R = matrix_from_rotvec(rng.uniform(-0.4, 0.4, 3))
        centre = np.array([0.0, 0.0, 0.45])
        pose = make_pose(R, centre - R @ np.array([0.135, 0.09, 0.0]))
        img = render_planes(intr, [board_plane(tex, (0.27, 0.18), pose, 0.03)],
                            blur_sigma_px=0.5, noise_std=1.0, rng=rng)
        cv2.imwrite(str(d / "views" / f"v{k}.png"), img)
    res = runner.invoke(app, ["calibrate", "hand", "--port", "virtual", "-o",
                              str(d / "cal.yaml")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["estimate", LOG, "--particles", "500", "--max-steps", "4",
                              "-q", "-o", str(d / "est.npz")])
    assert res.exit_code in (0, 3), res.output
    return d


GOOD: dict[str, list[str]] = {
    "calibrate hand": ["--port", "virtual", "-o", "{d}/cal2.yaml"],
    "calibrate camera": ["--images", "{d}/views", "--board", "chessboard", "--square-size",
                         "0.03", "-o", "{d}/cam.yaml"],
    "calibrate extrinsics": [PNG, "-i", INTR, *PALM, "-o", "{d}/ext.yaml"],
    "hands": [], "hands list": [], "hands show": ["t42"], "hands check": ["t42"],
    "hands urdf": ["t42", "-o", "{d}/t42.urdf"],
    "tags": ["--sample", "tags_model_o"],
    "twiddle": ["--sim", "--steps", "2", "--log", "{d}/tw.mcap"],
    "estimate": ["--sample", "model_o_C", "--particles", "300", "--max-steps", "2"],
    "track": [LOG, "--estimate", "{d}/est.npz", "--particles", "50", "-q"],
    "write": ["I", "--sim", "--seed", "2", "--particles", "2000", "--max-iter", "2", "-q",
              "--config", str(REPO / "tests" / "idealised_world.yaml")],
    "log info": ["--sample", "t42_MC"],
    "log import": ["{d}/rec.csv", "--hand", "t42", "--map", "{d}/map.yaml", "-o",
                   "{d}/rec.mcap"],
    "predict": ["--sample", "model_o_C"],
    "view": ["--sample", "model_o_C", "--speed", "0", "--no-wait", "--view-port", "0", "-q"],
    "samples": [], "samples list": [], "samples copy": ["tags_model_o", "{d}"],
    "config show": [],
    "scan": ["--port", "virtual"],
    "motors set-id": ["--port", "virtual", "--id", "1", "--new-id", "7", "--yes"],
    "motors set-baud": ["--port", "virtual", "--id", "1", "--new-baud", "1000000", "--yes"],
    "motors home": ["--port", "virtual", "--calibration", "{d}/cal.yaml"],
    "grasp": ["--port", "virtual", "--calibration", "{d}/cal.yaml", "-o", "{d}/grasp.yaml"],
}
"""A run of each command that does its work (exit 0, or 3: not converged)."""

BAD: dict[str, tuple[list[str], int, str | None]] = {
    "calibrate hand": (["--from-log", "/no/such.mcap", "-o", "{d}/h.yaml"], 2,
                       "/no/such.mcap"),
    "calibrate camera": (["--images", "{d}/views", "--square-size", "0.03", "-o",
                          "{d}/c.yaml"], 2, "--marker-size"),
    "calibrate extrinsics": (["/no/such.png", "-i", INTR, *PALM, "-o", "{d}/e.yaml"], 2,
                             "/no/such.png"),
    "hands": (["--bogus"], 2, "--bogus"), "hands list": (["--bogus"], 2, "--bogus"),
    "hands show": (["bogus"], 2, "bogus"),
    "hands check": (["/no/such.yaml"], 2, "/no/such.yaml"),
    "hands urdf": (["bogus", "-o", "{d}/x.urdf"], 2, "bogus"),
    "tags": ([PNG, "--tag-size", "0.02"], 2, "--intrinsics"),
    "twiddle": (["--sim", "--steps", "0", "--log", "{d}/never.mcap"], 2, "--steps"),
    "estimate": (["--sample", "bogus"], 2, "bogus"),
    "track": ([LOG], 2, "--estimate"),
    "write": (["", "--sim"], 2, "TEXT"),
    "log info": (["/no/such.mcap"], 2, "/no/such.mcap"),
    "log import": (["/no/such.csv", "--hand", "t42", "-o", "{d}/i.mcap"], 2,
                   "/no/such.csv"),
    "predict": (["/no/such.mcap"], 2, "/no/such.mcap"),
    "view": (["/no/such.mcap"], 2, "/no/such.mcap"),
    "samples": (["--bogus"], 2, "--bogus"), "samples list": (["--bogus"], 2, "--bogus"),
    "samples copy": (["bogus", "{d}"], 2, "bogus"),
    "config show": (["--config", "/no/such.yaml"], 2, "/no/such.yaml"),
    "scan": (["--port", "/dev/no-such-port"], 4, None),
    "motors set-id": (["--port", "virtual", "--id", "1", "--new-id", "3"], 2, None),
    "motors set-baud": (["--port", "virtual", "--id", "1", "--new-baud", "12"], 2,
                        "--new-baud"),
    "motors home": (["--port", "/dev/no-such-port"], 2, "--calibration"),
    "grasp": ([], 2, "--port"),
}
"""A failing run of each command: its exit code and the input the error names."""


def _args(args: list[str], d: Path) -> list[str]:
    return [a.replace("{d}", str(d)) for a in args]


def test_every_command_has_a_good_and_a_bad_case() -> None:
    assert set(GOOD) == set(BAD) == set(PATHS), set(PATHS) ^ set(GOOD)


@pytest.mark.parametrize("path", PATHS)
def test_good_input_is_one_object(one_object, path: str, d: Path) -> None:
    res = runner.invoke(app, [*path.split(), *_args(GOOD[path], d), "--json"])
    assert res.exit_code in (0, 3), (res.exit_code, res.output)
    obj = one_object(res)
    assert "error" not in obj, obj


def _main(args: list[str]) -> SimpleNamespace:
    """Run the console script's ``main()`` in this process (a usage error, such as an
    unknown option, is reported there): its exit code, stdout and stderr."""
    out, err = io.StringIO(), io.StringIO()
    argv = sys.argv
    sys.argv = ["handcli", *args]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    finally:
        sys.argv = argv
    return SimpleNamespace(exit_code=code, stdout=out.getvalue(), stderr=err.getvalue(),
                           output=out.getvalue() + err.getvalue())


@pytest.mark.parametrize("path", PATHS)
def test_bad_input_is_one_error_object(one_object, path: str, d: Path) -> None:
    args, code, named = BAD[path]
    res = _main([*path.split(), *_args(args, d), "--json"])
    assert res.exit_code == code, res.output
    obj = one_object(res)
    assert set(obj) == {"error", "input", "exit_code"} and obj["exit_code"] == code, obj
    if named is not None:
        assert obj["input"] == named, obj
    lines = res.stderr.strip().splitlines()
    assert lines[-1] == f"handcli: error: {obj['error']}", lines
