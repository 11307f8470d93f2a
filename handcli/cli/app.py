"""The ``handcli`` command: one typer app composed of one module per subcommand.

Subcommand modules import only typer and the standard library at module level;
numpy, scipy, cv2 and mcap are imported inside the command bodies so that
``handcli --help`` stays fast.
"""

from __future__ import annotations

import typer

from handcli import __version__

app = typer.Typer(
    name="handcli",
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


# --- subcommand registration (one line per module; keep the modules light) ---
from handcli.cli import log as _log_cli  # noqa: E402

app.add_typer(_log_cli.app, name="log")
from handcli.cli.tags import tags as _tags_cmd  # noqa: E402

app.command(name="tags")(_tags_cmd)
from handcli.cli import calibrate as _calibrate_cli  # noqa: E402

app.add_typer(_calibrate_cli.app, name="calibrate")
from handcli.cli import hands as _hands_cli  # noqa: E402

app.add_typer(_hands_cli.app, name="hands")
from handcli.cli.twiddle import twiddle as _twiddle_cmd  # noqa: E402

app.command(name="twiddle")(_twiddle_cmd)
from handcli.cli.estimate import estimate as _estimate_cmd  # noqa: E402

app.command(name="estimate")(_estimate_cmd)
from handcli.cli.track import track as _track_cmd  # noqa: E402

app.command(name="track")(_track_cmd)
from handcli.cli.write import write as _write_cmd  # noqa: E402

app.command(name="write")(_write_cmd)


def main() -> None:
    """Console-script entry point.

    Usage errors (an unknown option, a missing value) become the same single line on
    stderr as every other error, with exit code 2.
    """
    import sys

    from typer._click import exceptions as click_exc

    try:
        code = app(standalone_mode=False)
    except click_exc.NoArgsIsHelpError as exc:
        exc.show()
        sys.exit(2)
    except click_exc.UsageError as exc:
        cmd = exc.ctx.command_path if exc.ctx is not None else "handcli"
        print(f"handcli: error: {exc.format_message()} (see '{cmd} --help')",
              file=sys.stderr)
        sys.exit(2)
    except click_exc.ClickException as exc:
        print(f"handcli: error: {exc.format_message()}", file=sys.stderr)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        print("handcli: error: interrupted", file=sys.stderr)
        sys.exit(130)
    # the work is done and reported: a Ctrl-C in the interpreter's teardown (the
    # compiled kernels' thread pool shutting down) must not turn it into a signal death
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
