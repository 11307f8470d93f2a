"""The ``handcli`` command: one typer app composed of one module per subcommand.

The subcommands are registered by name in :data:`COMMANDS` and their modules are
imported only when a command runs (or its own ``--help`` is asked for): ``handcli
--help`` imports typer and nothing of the numerics. This registry is the one place
where handcli imports its own modules lazily; every module imports what it uses at
its top (docs/architecture.md).

Ctrl-C: the first statement of this module installs a SIGINT handler, before typer
or any of the numerics is imported. Until a command's own code starts (imports,
option parsing) nothing has been opened, so Ctrl-C prints one line and exits 130 at
once. When the command's function is called, Ctrl-C raises KeyboardInterrupt again,
so that its ``finally`` blocks stop the motors and close the log before the
command reports the interrupt (``cli_errors``: one line, 130); once the command has
returned, Ctrl-C is ignored while the interpreter shuts down.
"""

from __future__ import annotations

import os as _os
import signal as _signal
import sys as _sys


def _interrupted_at_start(signum: int, frame: object) -> None:
    """SIGINT before the command's code runs: nothing is open; one line, exit 130."""
    _os.write(2, b"handcli: error: interrupted before the command started; nothing "
              b"was written\n")
    _os._exit(130)


def _cli_process() -> bool:
    """Whether this process is the handcli command (the console script, ``python -m
    handcli`` or ``python -m handcli.cli.app``), not a program importing the module
    (tests, a notebook), whose own SIGINT handling is left alone."""
    argv0 = _sys.argv[0] if _sys.argv else ""
    return __name__ == "__main__" or _os.path.basename(argv0) in ("handcli", "handcli.exe") \
        or argv0.endswith(_os.path.join("handcli", "__main__.py"))


if _cli_process():
    _signal.signal(_signal.SIGINT, _interrupted_at_start)

import codecs  # noqa: E402  (after the handler: an interrupt here is handled)
import functools  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import typer  # noqa: E402
from typer import _click as click  # noqa: E402
from typer._click import exceptions as click_exc  # noqa: E402
from typer.core import TyperGroup  # noqa: E402

from handcli import __version__  # noqa: E402
from handcli.cli.common import error_object, with_option_ranges  # noqa: E402
from handcli.cli.style import apply_style  # noqa: E402

COMMANDS: dict[str, tuple[str, str, str]] = {
    "calibrate": ("handcli.cli.calibrate", "app",
                  "Calibrate the camera intrinsics, the extrinsics or the hand's motor zeros."),
    "hands": ("handcli.cli.hands", "app", "List, show and check hand descriptions."),
    "tags": ("handcli.cli.tags", "tags", "Detect AprilTags in images and print their poses."),
    "twiddle": ("handcli.cli.twiddle", "twiddle",
                "Random twiddles on a world or a hand, every frame recorded to a log."),
    "estimate": ("handcli.cli.estimate", "estimate",
                 "Estimate the joint angles (Algorithm 2) from a log or while twiddling."),
    "track": ("handcli.cli.track", "track",
              "Track the joint angles with a small particle set as the hand moves."),
    "write": ("handcli.cli.write", "write",
              "Estimate, then steer the POM through letter waypoints (Algorithm 3)."),
    "log": ("handcli.cli.log", "app", "Inspect handcli MCAP logs; import CSV recordings."),
    "predict": ("handcli.cli.predict", "predict",
                "Validate the model on a log: predict the pose from the motor moves alone."),
    "view": ("handcli.cli.view", "view",
             "Replay a log into the live 3-D view (Foxglove WebSocket)."),
    "samples": ("handcli.cli.samples", "app",
                "List the shipped sample files (logs, a tag image); copy them out."),
    "config": ("handcli.cli.config", "app",
               "Show the configuration tree: every setting, its default and meaning."),
    "scan": ("handcli.cli.scan", "scan", "Find every servo on a bus: id, model, baud, mode."),
    "motors": ("handcli.cli.motors", "app", "Set servo ids and baud rates; restore turn counts."),
    "grasp": ("handcli.cli.grasp", "grasp", "Close the fingers on an object (or open them)."),
}
"""Subcommand name -> (module, attribute: a typer app or a command function, short help)."""


def load_command(name: str) -> click.Command:
    """The click command of subcommand ``name`` (its module imported now)."""
    module, attr, _ = COMMANDS[name]
    obj = getattr(importlib.import_module(module), attr)
    if isinstance(obj, typer.Typer):
        cmd = typer.main.get_group(obj)
    else:
        single = typer.Typer(add_completion=False, pretty_exceptions_enable=False,
                             rich_markup_mode=None)
        single.command(name=name)(obj)
        cmd = typer.main.get_command(single)
    cmd.name = name
    _arm(cmd, name)
    apply_style(cmd, name)
    return cmd


def _arm(cmd: click.Command, path: str) -> None:
    """Run every command function of ``cmd`` (subcommand ``path``; a group's,
    recursively) under :func:`_armed`, its options' ranges checked first."""
    subcommands = getattr(cmd, "commands", None)
    if subcommands:
        for name, sub in subcommands.items():
            _arm(sub, f"{path} {name}")
    elif cmd.callback is not None and not getattr(cmd.callback, "_handcli_armed", False):
        with_option_ranges(path, cmd)
        cmd.callback = _armed(cmd.callback)


def _armed(callback: Callable[..., Any]) -> Callable[..., Any]:
    """``callback`` with Ctrl-C raising KeyboardInterrupt while it runs (its ``finally``
    blocks clean up; ``cli_errors`` reports it, one line, 130) and ignored once it has
    returned. Only in the handcli process (the start-up handler is in place):
    elsewhere the caller's SIGINT handling is left as it is."""

    @functools.wraps(callback)
    def run(*args: Any, **kwargs: Any) -> Any:
        if signal.getsignal(signal.SIGINT) is not _interrupted_at_start:
            return callback(*args, **kwargs)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            return callback(*args, **kwargs)
        except KeyboardInterrupt:  # one that escaped the command's own report
            print("handcli: error: interrupted", file=sys.stderr, flush=True)
            raise typer.Exit(130) from None
        finally:
            signal.signal(signal.SIGINT, signal.SIG_IGN)

    run._handcli_armed = True  # type: ignore[attr-defined]
    return run


class _LazyGroup(TyperGroup):
    """A typer group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        if cmd_name not in self.commands:
            self.commands[cmd_name] = load_command(cmd_name)
        return self.commands[cmd_name]

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, help_) for name, (_, _, help_) in COMMANDS.items()]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


app = typer.Typer(
    name="handcli",
    cls=_LazyGroup,
    help="Estimate, track and steer the joint configuration of underactuated "
    "tendon-driven hands (Yale OpenHand Model O, T42) from motor commands and "
    "AprilTag observations.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


def _version(value: bool) -> None:
    if value:
        print(f"handcli {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """handcli: particle-filter hand-object configuration estimation."""


def _printable(exc: UnicodeError) -> tuple[str, int]:
    """Encoding errors on stdout and stderr: a file name's undecodable bytes (surrogate
    escapes) are written back as they were, anything else the encoding lacks as a
    backslash escape; printing never fails."""
    try:
        return codecs.lookup_error("surrogateescape")(exc)
    except UnicodeError:
        return codecs.lookup_error("backslashreplace")(exc)


def _never_fail_to_print() -> None:
    """Make stdout and stderr print what their encoding cannot (a non-UTF-8 file name
    under ``PYTHONIOENCODING=utf-8:strict``, an accent under an ASCII locale)."""
    codecs.register_error("handcli", _printable)
    for stream in (sys.stdout, sys.stderr):
        if getattr(stream, "errors", None) == "strict" and hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="handcli")


def main() -> None:
    """Console-script entry point.

    Usage errors (an unknown option, a missing value) become the same single line on
    stderr as every other error, with exit code 2.
    """
    _never_fail_to_print()

    try:
        code = app(standalone_mode=False)
    except click_exc.NoArgsIsHelpError as exc:
        exc.show()
        sys.exit(2)
    except click_exc.UsageError as exc:
        cmd = exc.ctx.command_path if exc.ctx is not None else "handcli"
        message = f"{exc.format_message()} (see '{cmd} --help')"
        print(f"handcli: error: {message}", file=sys.stderr)
        if "--json" in sys.argv[1:]:
            param = getattr(exc, "param", None)      # a missing or bad option: its name
            opts = getattr(param, "opts", None) or []
            name = getattr(exc, "option_name", None) or (
                max(opts, key=len) if getattr(param, "param_type_name", "") == "option"
                and opts else (getattr(param, "metavar", None) or str(param.name).upper())
                if param is not None else getattr(exc, "param_hint", None))
            print(json.dumps(error_object(message, 2, name if isinstance(name, str)
                                          else cmd)))
        sys.exit(2)
    except click_exc.ClickException as exc:
        print(f"handcli: error: {exc.format_message()}", file=sys.stderr)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        print("handcli: error: interrupted", file=sys.stderr)
        sys.exit(130)
    # the work is done and reported: a Ctrl-C in the interpreter's teardown (the
    # compiled kernels' thread pool shutting down) must not turn it into a signal death;
    # only in the handcli process: a program calling main() keeps its own handler (a
    # SIGINT ignored there would be inherited by every process it starts)
    if _cli_process():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
