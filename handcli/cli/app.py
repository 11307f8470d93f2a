"""The ``handcli`` command: one typer app composed of one module per subcommand.

The subcommands are registered by name in :data:`COMMANDS` and their modules are
imported only when a command runs (or its own ``--help`` is asked for): ``handcli
--help`` imports typer and nothing of the numerics. This registry is the one place
where handcli imports its own modules lazily; every module imports what it uses at
its top (docs/architecture.md).
"""

from __future__ import annotations

import importlib
import json
import signal
import sys

import typer
from typer import _click as click
from typer._click import exceptions as click_exc
from typer.core import TyperGroup

from handcli import __version__
from handcli.cli.common import error_object
from handcli.cli.style import apply_style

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
    apply_style(cmd, name)
    return cmd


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


def main() -> None:
    """Console-script entry point.

    Usage errors (an unknown option, a missing value) become the same single line on
    stderr as every other error, with exit code 2.
    """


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
            name = getattr(exc, "option_name", None) or getattr(exc, "param_hint", None)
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
    # compiled kernels' thread pool shutting down) must not turn it into a signal death

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
