"""The output convention every command follows, in one place.

- ``-o/--output FILE`` is the command's main product (an estimate, a calibration, a
  URDF, an imported log), documented in each command's ``--help``;
- ``--log FILE`` always names the MCAP recording of a run that records one
  (``twiddle``, ``estimate --sim``/live, ``track --sim``/live, ``write``);
- a run that records says where, in one line on stderr (:func:`announce_recording`);
- ``--overwrite`` is needed to replace any existing file.

``twiddle -o LOG`` and ``write -o LOG`` were the spellings of ``--log`` before this
convention; they keep working for one version, with a one-line deprecation note on
stderr (:func:`log_from_deprecated_output`).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import typer

from handcli.errors import InputError


def log_option(help_: str) -> Any:
    """``--log FILE``: the MCAP recording of the run."""
    return typer.Option(None, "--log", metavar="FILE", help=help_)


def deprecated_output_option(command: str) -> Any:
    """``-o/--output`` where it used to name the MCAP log (hidden from --help)."""
    return typer.Option(None, "-o", "--output", metavar="FILE", hidden=True,
                        help=f"Deprecated spelling of --log for {command} (one version).")


def log_from_deprecated_output(command: str, output: Path | None,
                               log_out: Path | None) -> tuple[Path | None, str | None]:
    """(the recording path, the deprecation note or None): from ``--log``, or from the
    old ``-o`` with a note that :func:`announce_recording` prints once the options are
    checked (so that a bad option still fails in one line); both at once is an error."""
    if output is None:
        return log_out, None
    if log_out is not None:
        raise InputError(f"-o {output}: {command} names its MCAP recording with --log "
                         f"(given: {log_out}); -o is its old spelling, give only --log")
    return output, (f"handcli: note: '{command} -o FILE' is deprecated and will be removed "
                    f"in the next version; write '{command} --log FILE' (the MCAP "
                    "recording)")


def announce_recording(log_out: Path | None, quiet: bool = False,
                       deprecation: str | None = None) -> str:
    """Say on stderr, in one line, where the run is recorded (nothing with ``--quiet``),
    after the deprecation note of an old spelling (printed even with ``--quiet``);
    returns the line."""
    if deprecation is not None:
        print(deprecation, file=sys.stderr, flush=True)
    if log_out is not None:
        line = f"handcli: recording the run to {log_out}"
    else:
        line = ("handcli: recording the run to a temporary log, deleted at the end "
                "(--log FILE keeps it)")
    if not quiet:
        print(line, file=sys.stderr, flush=True)
    return line
