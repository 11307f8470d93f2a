"""Every number an option or a configuration file brings is range-checked before the work.

Generated from introspection, so a new option or setting is covered without editing
this file: every int and float option of every subcommand (walking the typer app's
lazy COMMANDS registry) must have a range in ``handcli.cli.common.OPTION_RANGES`` (its
own, or the configuration setting it sets), and every numeric key of the configuration
tree a bounded ``setting()`` range. Each is fed nan, inf, -inf, 1e308, -1e308, 1e-300,
0, -1 and 10**12: a value outside the range must exit 2 with one stderr line naming
the option (the key path, for a file); one inside is accepted.

In-process, through ``handcli.cli.app.main`` (the console script's own error handling)
for the refusals, and through ``load_config`` for the files: a refusal happens before
any work, so the whole sweep takes a few seconds. A handful of real processes under a
time and memory limit re-run cases that hung or crashed before the ranges.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib
import io
import math
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from handcli.cli import app as app_module
from handcli.cli.common import BAUD_RATES, check_option_ranges, option_range
from handcli.devices import setup
from handcli.errors import InputError
from handcli.run.config import Config, describe, load_config
from handcli.settings import check_value, field_metadata

REPO = Path(__file__).resolve().parents[1]
HOSTILE = ["nan", "inf", "-inf", "1e308", "-1e308", "1e-300", "0", "-1", str(10**12)]
YAML = {"nan": ".nan", "inf": ".inf", "-inf": "-.inf"}
MEMORY = 1 << 30


def _walk(cmd, path):
    subs = getattr(cmd, "commands", None)
    if subs:
        for name, sub in subs.items():
            yield from _walk(sub, f"{path} {name}")
    else:
        yield path, cmd


def numeric_options() -> list[tuple[str, str, type]]:
    """(subcommand, flag, int or float) of every numeric option (lists: their items)."""
    out = []
    for name in app_module.COMMANDS:
        for path, cmd in _walk(app_module.load_command(name), name):
            for p in cmd.params:
                ann = p.type_descriptor.annotation
                item = {int: int, float: float, list[int]: int, list[float]: float}.get(ann)
                if item is not None and p.param_type_name == "option":
                    out.append((path, max(p.opts, key=len), item))
    return out


OPTIONS = numeric_options()


def _meta(command: str, flag: str):
    entry = option_range(command, flag)
    return field_metadata(Config, entry) if isinstance(entry, str) else entry


def _refused(meta, typ: type, text: str) -> bool:
    """Whether ``text`` given to an option of type ``typ`` with range ``meta`` is refused
    (an int option refuses what is not an integer before its range is looked at)."""
    if typ is int:
        try:
            value = int(text)
        except ValueError:
            return True
    else:
        value = float(text)
    try:
        check_value("x", value, meta)
    except InputError:
        return True
    return False


def test_the_baud_rates_are_the_setup_files() -> None:
    assert BAUD_RATES == setup.BAUD_RATES
    with pytest.raises(InputError, match=r"--baud: expected a Dynamixel baud rate \(9600, "
                       r"19200, .*found 1234"):
        check_option_ranges("scan", {"--baud": [57600, 1234]})


def test_the_sweep_finds_the_options() -> None:
    commands = {c for c, _, _ in OPTIONS}
    assert len(OPTIONS) >= 90 and {"twiddle", "estimate", "calibrate hand", "grasp",
                                    "motors set-id", "view", "scan"} <= commands


@pytest.mark.parametrize(("command", "flag", "typ"), OPTIONS,
                         ids=[f"{c} {f}" for c, f, _ in OPTIONS])
def test_every_numeric_option_has_a_bounded_range(command: str, flag: str, typ: type) -> None:
    entry = option_range(command, flag)
    assert entry is not None, f"{command} {flag}: no range in common.OPTION_RANGES"
    meta = _meta(command, flag)
    assert meta["lo"] is not None and meta["hi"] is not None, (command, flag, meta)
    assert math.isfinite(meta["lo"]) and math.isfinite(meta["hi"])
    if typ is int:
        assert meta["integer"], (command, flag)
    if isinstance(entry, str):  # the option sets this setting: the command says so too
        module = importlib.import_module(app_module.COMMANDS[command.split()[0]][0])
        tables = [v for k, v in vars(module).items() if k.endswith("_FLAGS")]
        assert any(t.get(entry) == flag for t in tables), (command, flag, entry)


def _bases(tmp: Path) -> dict[str, list[str]]:
    """A command line per subcommand that reaches its option checks (paths need not
    exist: a refusal comes before they are opened)."""
    img, yml, out = str(tmp / "a.png"), str(tmp / "a.yaml"), str(tmp / "out")
    log = str(REPO / "sample_logs" / "t42_MC.mcap")
    sim = ["--sim", "--hand", "t42"]
    return {
        "calibrate hand": ["--port", "virtual", "--hand", "t42", "-o", out + ".yaml"],
        "calibrate camera": ["--images", str(tmp), "--square-size", "0.03", "-o", yml],
        "calibrate extrinsics": [img, "-i", yml, "--palm-tag-in-hand", yml, "-o", yml],
        "tags": [img, "-i", yml, "--tag-size", "0.03"],
        "twiddle": [*sim, "--steps", "2", "-o", out + ".mcap"],
        "estimate": sim, "track": sim, "write": ["I", *sim],
        "log import": [str(tmp / "a.csv"), "--hand", "t42", "-o", out + ".mcap"],
        "predict": [log, "--hand", "t42"], "view": [log, "--no-wait"],
        "scan": ["--port", "virtual"], "motors home": ["--port", "virtual"],
        "motors set-id": ["--port", "virtual", "--id", "2", "--new-id", "7"],
        "motors set-baud": ["--port", "virtual", "--id", "2", "--new-baud", "57600"],
        "grasp": ["--port", "virtual"],
    }


def _main(argv: list[str]) -> tuple[int, str, str]:
    """Run the console script's entry point in-process: exit code, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    old = sys.argv
    sys.argv = ["handcli", *argv]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            app_module.main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    finally:
        sys.argv = old
    return code, out.getvalue(), err.getvalue()


def test_every_hostile_value_outside_an_options_range_exits_2_naming_it(
        tmp_path: Path, monkeypatch) -> None:
    # one click command per subcommand for the whole sweep, as a real process builds
    # it once: typer builds each parameter's converter on its first use, and building
    # the commands and converters anew for each of the ~830 calls was 70 % of the time
    monkeypatch.setattr(app_module, "load_command", functools.cache(app_module.load_command))
    bases = _bases(tmp_path)
    refused = accepted = 0
    for command, flag, typ in OPTIONS:
        base = [*command.split(), *bases[command]]
        meta = _meta(command, flag)
        for text in HOSTILE:
            if not _refused(meta, typ, text):
                accepted += 1   # in range: the real processes below run a few of these
                continue
            code, _out, err = _main([*base, flag, text])
            lines = [ln for ln in err.splitlines() if ln.strip()]
            where = f"{command} {flag} {text}: exit {code}, stderr {err[-300:]!r}"
            assert code == 2 and len(lines) == 1, where
            assert lines[0].startswith("handcli: error: ") and flag in lines[0], where
            assert "Traceback" not in err, where
            refused += 1
    assert refused > 7 * len(OPTIONS) and accepted > 0
    assert not list(tmp_path.iterdir())  # nothing was written


def _numeric_keys() -> list[tuple[str, object]]:
    keys = []
    for path, value, _doc in describe(Config()):
        if path in ("world.object",) or isinstance(value, bool | str):
            continue
        if value is None or isinstance(value, int | float) or (
                isinstance(value, tuple) and all(isinstance(v, int | float) for v in value)):
            keys.append((path, value))
    return keys


KEYS = _numeric_keys()
UNBOUNDED = {"filter.gate_chi2", "estimation.tendon_stiffness"}  # inf means "never"/rigid


def test_every_numeric_setting_has_a_bounded_range() -> None:
    assert len(KEYS) >= 90
    for path, _ in KEYS:
        meta = field_metadata(Config, path)
        assert meta and meta.get("lo") is not None, path
        assert meta.get("hi") is not None or (path in UNBOUNDED and meta.get("infinite")), path


def _yaml(path: str, value: object, text: str) -> str:
    keys = path.split(".")
    v = YAML.get(text, text)
    if isinstance(value, tuple):
        v = "[" + ", ".join([v] * len(value)) + "]"
    lines = [f"{'  ' * i}{k}:" for i, k in enumerate(keys[:-1])]
    return "\n".join([*lines, f"{'  ' * (len(keys) - 1)}{keys[-1]}: {v}"]) + "\n"


def test_every_hostile_value_in_a_configuration_file_is_refused_naming_the_key(
        tmp_path: Path) -> None:
    f = tmp_path / "run.yaml"
    refused = 0
    for path, value in KEYS:
        meta = field_metadata(Config, path)
        for text in HOSTILE:
            f.write_text(_yaml(path, value, text))
            v = float(text)
            items = value if isinstance(value, tuple) else (v,)
            expect = _refused(meta, int if meta.get("integer") else float, text) or (
                isinstance(value, tuple) and _refused(meta, float, text))
            try:
                cfg = load_config(f)
            except InputError as exc:
                msg = str(exc)
                assert expect or path == "world.noise.settle_s", (path, text, msg)
                assert msg.startswith(f"{f}: {path}") or (
                    path == "world.noise.settle_s" and "settle_s" in msg), (path, text, msg)
                assert "\n" not in msg
                refused += 1
                continue
            assert not expect, (path, text, "accepted")
            got = cfg
            for k in path.split("."):
                got = getattr(got, k)
            assert got == (tuple([v] * len(items)) if isinstance(value, tuple) else v) or \
                math.isnan(v), (path, text)
    assert refused > 6 * len(KEYS)


def test_the_lo_open_bound_is_worded_as_strict() -> None:
    meta = field_metadata(Config, "twiddle.amplitude")
    with pytest.raises(InputError, match=r"expected a number > 0 and <= 0\.5, found 1e\+308"):
        check_value("--amplitude", 1e308, meta)
    with pytest.raises(InputError, match=r"expected a number > 0 and <= 0\.5, found 0"):
        check_value("--amplitude", 0, meta)
    assert dataclasses.is_dataclass(Config)


def _limits() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))


CASES = [  # what hung, crashed or was silently accepted before the ranges (the sweep)
    (["view", str(REPO / "sample_logs" / "t42_MC.mcap"), "--no-wait", "--speed", "1e-300"],
     "--speed"),
    (["calibrate", "hand", "--port", "virtual", "--hand", "t42", "--speed", "1e-300",
      "-o", "{tmp}/cal.yaml"], "--speed"),
    (["twiddle", "--sim", "--hand", "t42", "--seed", "-1", "-o", "{tmp}/tw.mcap"], "--seed"),
    (["twiddle", "--sim", "--hand", "t42", "--config", "{tmp}/run.yaml", "-o",
      "{tmp}/tw.mcap"], "world.physics.close_speed"),
]


def test_real_processes_refuse_what_hung_or_crashed_before(tmp_path: Path) -> None:
    (tmp_path / "run.yaml").write_text("world:\n  physics:\n    close_speed: 1e-300\n")
    procs = [subprocess.Popen([sys.executable, "-m", "handcli.cli.app",
                               *[a.replace("{tmp}", str(tmp_path)) for a in argv]],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              preexec_fn=_limits, cwd=REPO) for argv, _ in CASES]
    for (argv, needle), p in zip(CASES, procs, strict=True):
        try:
            _out, err = p.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            pytest.fail(f"{argv}: still running after 60 s")
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert p.returncode == 2 and len(lines) == 1 and needle in lines[0], (argv, err)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["run.yaml"]
