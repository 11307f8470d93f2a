"""Every command's --help: one metavar style, plain usage lines, an example line, and
the same option spelled, typed and defaulted alike on every command that has it."""

from __future__ import annotations

import collections
import dataclasses
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from typer._click.core import Context
from typer.core import TyperArgument, TyperGroup, TyperOption
from typer.testing import CliRunner

from handcli.cli.app import COMMANDS, app, load_command
from handcli.cli.estimate import ESTIMATE_FLAGS
from handcli.cli.style import EXAMPLES
from handcli.cli.track import TRACK_FLAGS
from handcli.cli.twiddle import TWIDDLE_FLAGS
from handcli.cli.write import WRITE_FLAGS
from handcli.control.controller import CONTROLLERS
from handcli.devices.dynamixel import SAFE_STATES as BUS_SAFE_STATES
from handcli.devices.setup import SAFE_STATES as SETUP_SAFE_STATES
from handcli.logs.csv_import import (
    ANGLE_UNITS,
    FRAMES,
    LENGTH_UNITS,
    MOTOR_UNITS,
    ORIENTATIONS,
    TIME_UNITS,
)
from handcli.run.config import Config
from handcli.run.worlds import WORLDS
from handcli.sim.objects import OBJECTS

runner = CliRunner()
METAVAR = re.compile(r"^[A-Z][A-Z0-9_]*(?:[,=|][A-Z0-9_+\-]+)*$"     # a value of yours
                     r"|^\[[A-Za-z0-9_]+(?:\|[A-Za-z0-9_]+)+\]$")      # one of these
FREE_TEXT = {"--squares", "--palm-tag-in-hand", "--euler-order", "--delimiter"}
"""The options whose value is free text (COLSxROWS, a pose or a file, axes, a character):
every other option that takes text names what it takes, a fixed set by its values."""


def _leaves(cmd, path):
    if isinstance(cmd, TyperGroup):
        for name, sub in cmd.commands.items():
            yield from _leaves(sub, [*path, name])
    else:
        yield path, cmd


LEAVES = [(" ".join(p), c) for name in COMMANDS for p, c in _leaves(load_command(name),
                                                                     [name])]


@pytest.mark.parametrize("path", [p for p, _ in LEAVES])
def test_help_usage_metavars_and_example(path: str) -> None:
    res = runner.invoke(app, [*path.split(), "--help"])
    assert res.exit_code == 0, res.output
    text = res.stdout
    usage = text.splitlines()[0]
    assert usage.startswith("Usage: ") and "[[" not in usage and "{" not in usage, usage
    assert "<" not in text.split("Options:")[-1].split("  ")[0]
    assert re.search(r"Example:\s+handcli " + re.escape(path.split()[0]), text), text
    assert not re.search(r"<(str|int|float|path|list)", text), text    # typer's labels
    cmd = dict(LEAVES)[path]
    ctx = Context(cmd, info_name=path)
    for p in cmd.params:
        if getattr(p, "hidden", False) or (isinstance(p, TyperOption) and p.is_flag):
            continue
        mv = p.display_name_raw if isinstance(p, TyperArgument) else p.display_type_rich(ctx)
        assert METAVAR.match(mv or ""), f"{path} {p.name}: metavar {mv!r}"
        if isinstance(p, TyperOption) and mv == "TEXT":
            assert set(p.opts) & FREE_TEXT, f"{path} {p.opts}: TEXT (a choice lists its values)"


def test_every_command_has_an_example_that_names_it() -> None:
    assert set(EXAMPLES) >= {p for p, _ in LEAVES}
    for path, line in EXAMPLES.items():
        assert line.startswith(f"handcli {path}"), line


SHARED = ("--camera", "--port", "--baud", "--hand", "--seed", "--particles", "--pom-tag-id",
          "--pom-tag-size", "--palm-tag-id", "--palm-tag-size", "--tag-size", "--log",
          "--output", "--overwrite", "--json", "--setup", "--calibration", "--intrinsics",
          "--extrinsics", "--config", "--world", "--object", "--sample", "--sigma-pos",
          "--sigma-rot", "--amplitude", "--view-port", "--plot", "--estimate")


def test_shared_options_agree_across_commands() -> None:
    """The same option has the same metavar, value type and default everywhere (the
    defaults of --particles differ by command and are said in the help; scan's --baud
    takes several rates; hands urdf -o takes '-' for stdout, so a string)."""
    seen = collections.defaultdict(dict)
    for path, cmd in LEAVES:
        ctx = Context(cmd, info_name=path)
        for p in cmd.params:
            if not isinstance(p, TyperOption) or getattr(p, "hidden", False):
                continue
            for opt in p.opts:
                if opt in SHARED:
                    seen[opt][path] = (p.display_type_rich(ctx), p.is_flag,
                                       str(p.type_descriptor.annotation))
    for opt, where in seen.items():
        kinds = {v for k, v in where.items() if not (opt == "--baud" and k == "scan")
                 and not (opt == "--output" and k == "hands urdf")}
        assert len(kinds) == 1, f"{opt}: {where}"
    assert seen["--camera"]["calibrate camera"] == seen["--camera"]["estimate"]
    for path, cmd in LEAVES:
        for p in cmd.params:
            if isinstance(p, TyperOption) and "--seed" in p.opts:
                assert p.default == 0, path
            if isinstance(p, TyperOption) and "--overwrite" in p.opts:
                assert p.default is False, path


def test_shared_options_have_the_same_spellings_everywhere() -> None:
    """A shared option is spelled alike (its short form too: -i for --intrinsics, -o for
    --output) on every command that has it."""
    seen = collections.defaultdict(dict)
    for path, cmd in LEAVES:
        for p in cmd.params:
            if not isinstance(p, TyperOption) or getattr(p, "hidden", False):
                continue
            for opt in p.opts:
                if opt in SHARED:
                    seen[opt][path] = tuple(sorted(p.opts + p.secondary_opts))
    for opt, where in seen.items():
        assert len(set(where.values())) == 1, f"{opt}: {where}"


WRITERS = ("calibrate hand", "calibrate camera", "calibrate extrinsics", "hands urdf",
           "twiddle", "estimate", "track", "write", "log import", "predict", "samples copy")


@pytest.mark.parametrize("path", WRITERS)
def test_every_command_that_writes_a_file_takes_overwrite(path: str) -> None:
    cmd = dict(LEAVES)[path]
    assert any("--overwrite" in getattr(p, "opts", ()) for p in cmd.params), path


def test_charuco_without_a_marker_size_is_one_clear_line(tmp_path) -> None:
    res = runner.invoke(app, ["calibrate", "camera", "--images", str(tmp_path),
                              "--square-size", "0.03", "-o", str(tmp_path / "c.yaml")])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handcli: error: --marker-size: expected")


@pytest.mark.parametrize("path", [p for p, _ in LEAVES])
def test_every_file_a_command_writes_is_named_in_its_writes_line(path: str) -> None:
    """-o/--output is each command's main product, said in a 'Writes:' line of its help
    beside --log (the recording) and --plot; the example block is in one style."""
    cmd = dict(LEAVES)[path]
    text = runner.invoke(app, [*path.split(), "--help"]).stdout
    writers = [o for p in cmd.params if isinstance(p, TyperOption)
               and not getattr(p, "hidden", False) for o in p.opts
               if o in ("-o", "--log", "--plot")]
    if writers:
        assert "Writes:" in text, text
        said = " ".join(text.split("Writes:")[1].split("Arguments:")[0]
                        .split("Options:")[0].split())
        for o in writers:
            assert f"{o} FILE" in said, (o, said)
    assert "Example: handcli" not in text        # the block form, as everywhere


def test_samples_alone_lists_them() -> None:
    res = runner.invoke(app, ["samples"])
    assert res.exit_code == 0, res.output
    assert res.stdout == runner.invoke(app, ["samples", "list"]).stdout
    js = runner.invoke(app, ["samples", "--json"])
    assert js.exit_code == 0 and js.stdout == runner.invoke(app, ["samples", "list",
                                                                  "--json"]).stdout


def _choices_of_setting(dotted: str) -> tuple[str, ...] | None:
    """The ``choices`` a configuration setting is checked against (None: not a choice)."""
    obj = Config()
    *parents, name = dotted.split(".")
    for part in parents:
        obj = getattr(obj, part)
    meta = {f.name: f.metadata for f in dataclasses.fields(obj)}[name]
    return meta.get("choices")


def _choice_oracle() -> dict[str, tuple[str, ...]]:
    """Each choice option's values from what the commands check them against: the
    configuration's settings (through each command's option-to-setting map), the
    device, object and import constants, and the two the CLI checks itself."""
    want: dict[str, tuple[str, ...]] = {}
    for flags in (ESTIMATE_FLAGS, TRACK_FLAGS, TWIDDLE_FLAGS, WRITE_FLAGS):
        for dotted, opt in flags.items():
            ch = _choices_of_setting(dotted)
            if ch is not None:
                assert want.setdefault(opt, tuple(ch)) == tuple(ch), opt
    assert SETUP_SAFE_STATES == BUS_SAFE_STATES
    want.update({"--world": WORLDS, "--safe-state": SETUP_SAFE_STATES,
                 "--object": tuple(OBJECTS), "--frame": FRAMES,
                 "--time-unit": tuple(TIME_UNITS), "--position-unit": tuple(LENGTH_UNITS),
                 "--angle-unit": tuple(ANGLE_UNITS), "--motor-unit": MOTOR_UNITS,
                 "--orientation-kind": ORIENTATIONS, "--controller": CONTROLLERS,
                 "--quaternion-order": ("xyzw", "wxyz"),      # ImportMap.check
                 "--board": ("charuco", "chessboard"),        # BoardSpec.check
                 "--fit": ("all", "model")})                  # calibrate hand --from-log
    return want


def test_every_choice_option_lists_the_values_it_takes() -> None:
    """An option taking one of a fixed set shows ``[a|b]`` -- the very values its command
    checks it against, in their order -- on every command that has it, never TEXT."""
    want = _choice_oracle()
    seen: set[str] = set()
    for path, cmd in LEAVES:
        ctx = Context(cmd, info_name=path)
        for p in cmd.params:
            if not isinstance(p, TyperOption) or getattr(p, "hidden", False):
                continue
            long = max(p.opts, key=len)
            if long in want:
                seen.add(long)
                assert p.display_type_rich(ctx) == "[" + "|".join(want[long]) + "]", \
                    (path, long, p.display_type_rich(ctx))
    assert seen == set(want), set(want) - seen


def test_a_choice_is_shown_in_the_help_text() -> None:
    text = runner.invoke(app, ["calibrate", "camera", "--help"], terminal_width=200).stdout
    assert re.search(r"--board\s+\[charuco\|chessboard\]", text), text
    text = runner.invoke(app, ["estimate", "--help"], terminal_width=200).stdout
    assert re.search(r"--prior\s+\[tendon\|box\]", text), text
    assert re.search(r"--world\s+\[model\|physics\]", text), text


@pytest.mark.parametrize("args, option", [
    (["estimate", "--sample", "model_o_C", "--prior", "bogus"], "--prior"),
    (["estimate", "--sim", "--world", "bogus"], "--world"),
    (["write", "R", "--sim", "--controller", "bogus"], "--controller"),
    (["track", "--sample", "model_o_C", "--frames", "bogus"], "--frames"),
])
def test_a_value_outside_the_choices_is_one_line_and_exit_2(args, option) -> None:
    """As a real process: one line naming the option and its values, exit code 2."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    res = subprocess.run([sys.executable, "-m", "handcli", *args], capture_output=True,
                         text=True, env=env, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"handcli: error: {option}"), lines
    assert "bogus" in lines[0] and "expected" in lines[0], lines
