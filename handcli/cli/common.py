"""Shared plumbing for the subcommands: error reporting, consoles, JSON output.

Kept light (no numpy, cv2, scipy, mcap at import time) so that ``handcli --help``
stays fast. Results go to stdout, progress and diagnostics to stderr; colour and
animation only when stderr is a terminal.
"""

from __future__ import annotations

import errno
import functools
import json
import math
import os
import signal
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import typer

from handcli import _jit
from handcli.errors import (
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    HandcliError,
    InputError,
    OutputError,
)
from handcli.files import check_output, name_too_long
from handcli.settings import check_value, number

F = TypeVar("F", bound=Callable[..., Any])


def err_console():  # -> rich.console.Console
    """A rich console on stderr, plain when stderr is not a terminal."""
    from rich.console import Console

    tty = sys.stderr.isatty()
    return Console(stderr=True, no_color=not tty, highlight=False, force_terminal=tty or None,
                   soft_wrap=True)


def out_console():  # -> rich.console.Console
    """A rich console on stdout, plain when stdout is not a terminal."""
    from rich.console import Console

    tty = sys.stdout.isatty()
    return Console(no_color=not tty, highlight=False, force_terminal=tty or None, soft_wrap=True)


def fail(message: str, code: int, json_out: bool = False) -> typer.Exit:
    """Print ``handcli: error: message`` on stderr (and, with ``--json``, the error as
    one JSON object on stdout) and return the Exit to raise."""
    print(f"handcli: error: {message}", file=sys.stderr, flush=True)
    if json_out:
        print_json(error_object(message, code))
    return typer.Exit(code)


def error_object(message: str, code: int, input_name: str | None = None) -> dict[str, Any]:
    """The JSON object of a failure: the message, the input it names (``input_name``, or
    the text before its first ": " when the message starts by naming one) and the exit
    code."""
    if input_name is None:
        head, sep, _ = message.partition(": ")
        words = head.split()
        last = words[-1] if words else ""
        if sep and len(head) <= 200 and " " not in head.strip("'"):
            input_name = head                       # "--amplitude: ...", "FILE: ..."
        elif sep and len(head) <= 200 and (last.startswith(("-", "/", ".")) or "/" in last):
            input_name = last                       # "log FILE: ...", "-o FILE: ..."
        elif sep and len(words) == 2 and (words[0].startswith("-") or words[0].isupper()):
            input_name = last                       # "--sample NAME: ...", "DIR x: ..."
        elif sep and len(head) <= 200 and len(last) > 2 and last[0] == last[-1] == "'":
            input_name = last[1:-1]                 # "unknown hand 'NAME': ..."
    return {"error": message, "input": input_name, "exit_code": code}


def cli_errors(func: F) -> F:
    """Decorate a command so that our errors become one stderr line and an exit code.

    HandcliError -> its exit_code; KeyboardInterrupt -> 130 (after the command's own
    cleanup has run in its ``finally`` blocks); an input path longer than the file
    system takes (``ENAMETOOLONG``, which ``Path.exists()`` raises) -> exit 2 naming
    it. Anything else is a bug: one line naming the exception, exit 1, and the
    traceback only with HANDCLI_DEBUG=1.
    """

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        js = bool(kwargs.get("json_out"))
        try:
            return func(*args, **kwargs)
        except typer.Exit:
            raise
        except HandcliError as exc:
            raise fail(str(exc), exc.exit_code, js) from None
        except KeyboardInterrupt:
            raise fail("interrupted; motion stopped and the log was closed", EXIT_INTERRUPTED,
                       js) from None
        except BrokenPipeError:
            raise typer.Exit(0) from None
        except Exception as exc:
            if isinstance(exc, OSError) and exc.errno == errno.ENAMETOOLONG:
                # an input path longer than the file system takes (the outputs are
                # checked before the work): Path.exists() raises it, at any reader
                raise fail(str(name_too_long(exc)), InputError.exit_code, js) from None
            if _interrupted(exc):  # Ctrl-C inside compiled code (numba) -> SystemError
                raise fail("interrupted; motion stopped and the log was closed",
                           EXIT_INTERRUPTED, js) from None
            if os.environ.get("HANDCLI_DEBUG"):
                raise
            raise fail(f"internal error: {type(exc).__name__}: {exc} "
                       "(set HANDCLI_DEBUG=1 for a traceback)", EXIT_INTERNAL, js) from None

    return wrapper  # type: ignore[return-value]


def _interrupted(exc: BaseException) -> bool:
    """Whether exc is a KeyboardInterrupt wrapped by native code: numba's dispatcher turns
    an interrupt raised inside a compiled function into SystemError("... returned a
    result with an exception set") with the KeyboardInterrupt as its cause."""
    seen = 0
    e: BaseException | None = exc
    while e is not None and seen < 10:
        if isinstance(e, KeyboardInterrupt):
            return True
        e, seen = e.__cause__ or e.__context__, seen + 1
    return False


def print_json(obj: Any) -> None:
    """Write one JSON object on stdout (numpy scalars and arrays converted)."""
    sys.stdout.write(json.dumps(to_jsonable(obj)) + "\n")
    sys.stdout.flush()


def to_jsonable(obj: Any) -> Any:
    """Recursively convert numpy types (and paths) to plain JSON types; NaN -> None."""

    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist"):
        return to_jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


class sigint_as_keyboard_interrupt:
    """Context manager making sure SIGINT raises KeyboardInterrupt inside the block.

    Commands that drive hardware put their safe-stop and log-closing code in
    ``finally`` blocks inside this context.
    """

    def __enter__(self) -> sigint_as_keyboard_interrupt:
        self._old = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        return self

    def __exit__(self, *exc: object) -> None:
        signal.signal(signal.SIGINT, self._old)


def check_output_path(path: Any, option: str, overwrite: bool,
                      suffixes: tuple[str, ...] | None = None) -> None:
    """Fail before any work if an output file cannot be written: parent folder missing
    or not writable, a directory in its place, a name too long, a suffix not in
    ``suffixes``, or an existing file without --overwrite (handcli.files.check_output)."""
    check_output(path, option, overwrite, suffixes)


def check_distinct_paths(inputs: dict[str, Any], outputs: dict[str, Any]) -> None:
    """Fail before any work when an output would overwrite an input of the same run, or
    another output of it (``estimate LOG --log X -o X``): ``{option: path or None}``."""
    seen: dict[Path, str] = {}
    for option, path in inputs.items():
        if path is not None:
            seen[Path(path).resolve()] = option
    for option, path in outputs.items():
        if path is None:
            continue
        key = Path(path).resolve()
        if key in seen:
            raise InputError(f"{option} {path}: expected a file other than the one "
                             f"{seen[key]} names, found the same file")
        seen[key] = option


class recording_path:
    """Context manager giving the path to record a run to: ``log_out`` itself, or a
    temporary ``.mcap`` file (``prefix``...) that is deleted on exit.

    Commands that always record (estimate --sim, track --sim, write) use it so that
    the log exists while they run whether or not the user asked to keep it.
    """

    def __init__(self, log_out: Any, prefix: str) -> None:
        self.log_out, self.prefix, self.tmp = log_out, prefix, None

    def __enter__(self):  # -> pathlib.Path

        if self.log_out is not None:
            return Path(self.log_out)
        fd, tmp = tempfile.mkstemp(suffix=".mcap", prefix=self.prefix)
        os.close(fd)
        os.unlink(tmp)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, kind: object, exc: object, tb: object) -> None:
        if self.tmp is not None:
            self.tmp.unlink(missing_ok=True)
            if isinstance(exc, OutputError) and exc.reason is not None and \
                    exc.path == self.tmp:
                # the writer's message keeps the cut-off log, which is removed here
                raise OutputError(f"the run's temporary log {self.tmp} (no --log given): "
                                  f"cannot write it ({exc.reason}); it was removed",
                                  path=self.tmp, reason=exc.reason) from None


FIRST_COMPILE = "about 10-20 s on a quiet 2-core machine, longer when it is busy"
"""How long the first estimate after install compiles (benchmarks/bench_startup.py)."""


def note_first_compile(quiet: bool, model_dir: Any = None) -> bool:
    """Unless ``quiet``: when a kernel has to be compiled (numba's cache lacks it: the
    first run after ``pip install``, or a new ``NUMBA_CACHE_DIR``), say so on stderr
    with how long to expect, and at exit how long it took (:mod:`handcli._jit`).
    Returns whether a note was printed now (never, without ``model_dir``: the note
    comes with the first compile, if any).

    With ``model_dir`` (a kernel package directory), the older check instead: print
    the note now when that directory is writable and has no numba index file of the
    Gamma kernel in its ``__pycache__``.
    """
    if model_dir is None:
        if not quiet:
            _jit.announce_compiles(FIRST_COMPILE)
        return False
    model = Path(model_dir)
    cache = model / "__pycache__"
    if quiet or not os.access(model, os.W_OK):
        return False
    if cache.is_dir() and any(cache.glob("_kernels._gamma3_*.nbi")):
        return False
    print(f"handcli: compiling the numerical kernels once ({FIRST_COMPILE})",
          file=sys.stderr, flush=True)
    return True


def old_spelling(old: str, new: str, metavar: str) -> Any:
    """A hidden option ``old``: the spelling ``new`` had before, kept for one version
    (:func:`from_old_spelling` takes its value and says so)."""
    return typer.Option(None, old, metavar=metavar, hidden=True,
                        help=f"Deprecated spelling of {new} (one version).")


def from_old_spelling(value: Any, old_value: Any, command: str, old: str, new: str) -> Any:
    """``value`` (of option ``new``), or ``old_value`` when the old spelling ``old`` was
    given, after a one-line deprecation note on stderr."""
    if old_value is None:
        return value
    print(f"handcli: note: '{command} {old}' is deprecated and will be removed in the next "
          f"version; write '{command} {new}'", file=sys.stderr, flush=True)
    return old_value


def late_amplitude_option() -> Any:
    """``--late-amplitude``, as every command that estimates online takes it."""
    return typer.Option(None, "--late-amplitude", help="Active twiddles: the larger moves' "
                        "amplitude once the estimate is sharp, rad (default twice the "
                        "twiddle amplitude: 0.6 for the default 0.3; at most 1.0; 0 turns "
                        "them off). Every move stays inside the calibrated range.")


def world_option() -> Any:
    """``--world model|physics``: which simulated world ``--sim`` runs on."""
    return typer.Option(None, "--world", help="--sim: model (the default: "
                        "the paper's motion model of a mis-described hand, fast) or physics "
                        "(a MuJoCo hand: stretching tendons, rolling and sliding contacts, "
                        "gravity; needs the physics extra).")


def config_option() -> Any:
    """``--config FILE``: a YAML configuration (docs/configuration.md); flags win."""
    return typer.Option(None, "--config", metavar="FILE", help="A YAML configuration file "
                        "(`handcli config show` lists every setting); options given on the "
                        "command line override it.")


def json_option(what: str = "object") -> Any:
    """``--json``: print one JSON ``what`` (object, list) on stdout instead of the text."""
    return typer.Option(False, "--json", help=f"Print one JSON {what} on stdout.")


def motor_hand_option() -> Any:
    """``--hand`` of the motor-only commands that move the hand (motors home, grasp)."""
    return typer.Option(None, "--hand", help="Hand description (default model_o, or the "
                        "setup's).")


def check_late_amplitude(late: float | None) -> None:
    """Raise InputError unless ``--late-amplitude`` is None or in [0, 1.0] rad."""

    if late is not None and not (0.0 <= late <= 1.0):
        raise InputError("--late-amplitude: expected a move in [0, 1.0] rad (0: off), "
                         f"found {late}")


# --- the range of every number an option brings ------------------------------------------

BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
              1000000, 1152000, 2000000, 2500000, 3000000, 3500000, 4000000, 4500000)
"""The Dynamixel X series' baud rates (as handcli.devices.setup.BAUD_RATES)."""
_BAUD = number(lo=9600, hi=4_500_000, integer=True, values=BAUD_RATES,
               what="a Dynamixel baud rate")
_SERVO_ID = number(lo=0, hi=252, integer=True)            # Dynamixel protocol 2.0 ids
_TAG_ID = number(lo=0, hi=586, integer=True)              # tag36h11
_TAG_SIZE = number(lo=1e-3, hi=1.0, what="a tag edge length, m,")
_SEED = number(lo=0, hi=2**32 - 1, integer=True)          # a 32-bit seed
_TCP_PORT = number(lo=0, hi=65535, integer=True)
_SIGMA_P = number(lo=1e-6, hi=1.0)                        # as filter.sigma_p, m
_SIGMA_R = number(lo=1e-5, hi=3.2)                        # as filter.sigma_r, rad

OPTION_RANGES: dict[str, str | dict[str, Any]] = {
    # options that set a configuration setting: the setting's own range (handcli.settings
    # metadata), checked by handcli.run.config.load_config for flags and files alike
    "estimate --particles": "particles", "write --particles": "particles",
    "track --particles": "tracking.particles",
    "estimate --sigma-pos": "filter.sigma_p", "estimate --sigma-rot": "filter.sigma_r",
    "--amplitude": "twiddle.amplitude", "--late-amplitude": "twiddle.late_amplitude",
    "estimate --max-steps": "twiddle.max_steps", "twiddle --window": "twiddle.window",
    "twiddle --frame-rate": "world.noise.frame_rate", "twiddle --settle": "world.noise.settle_s",
    "twiddle --dwell": "world.noise.dwell_s", "twiddle --tag-noise-pos":
    "world.noise.tag_pos_sigma", "twiddle --tag-noise-rot": "world.noise.tag_rot_sigma",
    "twiddle --motor-noise": "world.noise.motor_sigma", "twiddle --dropout":
    "world.noise.dropout", "write --max-iter": "control.max_iter", "write --tol": "control.tol",
    "write --spacing": "writing.spacing", "write --height": "writing.height",
    "write --window": "writing.window", "write --regrasps": "writing.max_regrasps",
    # options of their own: checked here, before the command's function runs
    "--seed": _SEED, "--baud": _BAUD, "--pom-tag-id": _TAG_ID, "--palm-tag-id": _TAG_ID,
    "--pom-tag-size": _TAG_SIZE, "--palm-tag-size": _TAG_SIZE, "--view-port": _TCP_PORT,
    "twiddle --steps": number(lo=1, hi=10_000, integer=True, what="a number of steps"),
    "track --steps": number(lo=1, hi=10_000, integer=True, what="a number of steps"),
    "track --start": number(lo=0, hi=10**9, integer=True, what="a step"),
    "calibrate hand --current-threshold": number(lo=0.005, hi=0.6),            # A
    "calibrate hand --current-limit": number(lo=0.01, hi=0.92),                # A, the cap
    "calibrate hand --speed": number(lo=0.01, hi=2.0),                         # rad/s
    "calibrate hand --search": number(lo=0.01, hi=20.0),                       # rad
    "calibrate hand --max-slack": number(lo=0.01, hi=1.0),                     # rad
    "calibrate hand --max-close": number(lo=0.01, hi=20.0),                    # rad
    "calibrate hand --abduction-range": number(lo=0.01, hi=3.2),               # rad
    "calibrate hand --prior-scale": number(lo=1e-3, hi=1e3),
    "calibrate hand --sigma-pos": _SIGMA_P, "calibrate hand --sigma-rot": _SIGMA_R,
    "calibrate hand --sigma-p": _SIGMA_P, "calibrate hand --sigma-r": _SIGMA_R,
    "calibrate hand --max-obs": number(lo=10, hi=100_000, integer=True),
    "calibrate camera --square-size": number(lo=1e-4, hi=1.0),                 # m
    "calibrate camera --marker-size": number(lo=0.0, hi=1.0),                  # m; 0: derived
    "calibrate camera --views": number(lo=1, hi=1000, integer=True),
    "calibrate camera --interval": number(lo=0.0, hi=60.0),                    # s
    "calibrate camera --min-views": number(lo=1, hi=1000, integer=True),
    "calibrate extrinsics --views": number(lo=1, hi=10_000, integer=True),
    "calibrate extrinsics --frames": number(lo=1, hi=10_000, integer=True),    # old --views
    "tags --tag-size": _TAG_SIZE, "tags --id": _TAG_ID,
    "tags --decimate": number(lo=1.0, hi=16.0),
    "log import --ticks-per-turn": number(lo=1.0, hi=2.0**32),
    "predict --split": number(lo=0.01, hi=1.0),
    "predict --sigma-pos": _SIGMA_P, "predict --sigma-rot": _SIGMA_R,
    "predict --sigma-p": _SIGMA_P, "predict --sigma-r": _SIGMA_R,              # old spellings
    "view --speed": number(lo=0.01, hi=1e6, zero=True),                        # x recorded
    "scan --baud": _BAUD,
    "motors set-id --id": _SERVO_ID, "motors set-id --new-id": _SERVO_ID,
    "motors set-baud --id": _SERVO_ID, "motors set-baud --new-baud": _BAUD,
    "motors home --speed": number(lo=0.01, hi=1.0),                            # rad/s
    "grasp --current": number(lo=0.01, hi=0.92),                               # A, the cap
    "grasp --speed": number(lo=0.01, hi=1.0),                                  # rad/s
}
"""The range of every int and float option: ``"COMMAND --flag"`` (``"calibrate hand
--speed"``) or ``"--flag"`` (every command's) -> a dotted configuration path (the
setting's range applies; :func:`handcli.run.config.load_config` checks it) or a
:func:`handcli.settings.number` range (checked by :func:`check_option_ranges`).
tests/test_option_ranges.py fails for an int or float option missing here."""


def option_range(command: str, flag: str) -> str | dict[str, Any] | None:
    """The entry of :data:`OPTION_RANGES` for ``flag`` of ``command`` ("calibrate hand")."""
    return OPTION_RANGES.get(f"{command} {flag}", OPTION_RANGES.get(flag))


def check_option_ranges(command: str, options: dict[str, Any]) -> None:
    """Raise InputError naming the option when a value given to one of ``command``'s
    options (``{flag: value}``; None: not given; a list: each item) is outside its
    :data:`OPTION_RANGES` range. Options set through a setting are left to the
    configuration's validation."""
    for flag, value in options.items():
        meta = option_range(command, flag)
        if value is None or not isinstance(meta, dict):
            continue
        for v in value if isinstance(value, list | tuple) else (value,):
            check_value(flag, v, meta)


def with_option_ranges(command: str, cmd: Any) -> None:
    """Check the ranges of click command ``cmd``'s int and float options (subcommand
    ``command``) before its function runs: one line naming the option, exit 2."""
    flags = {p.name: max(p.opts, key=len) for p in cmd.params
             if getattr(p, "param_type_name", "") == "option"}
    callback = cmd.callback

    @functools.wraps(callback)
    def checked(*args: Any, **kwargs: Any) -> Any:
        try:
            check_option_ranges(command, {flags[k]: v for k, v in kwargs.items()
                                          if k in flags})
        except InputError as exc:
            raise fail(str(exc), exc.exit_code, bool(kwargs.get("json_out"))) from None
        return callback(*args, **kwargs)

    cmd.callback = checked
