"""The project's documented error types and the exit codes the CLI maps them to.

Every failure that a user can cause (a bad file, a bad option, a missing device)
is raised as a subclass of :class:`HandcliError`; the CLI prints its message as
one line on stderr and exits with its ``exit_code``. Anything else is a bug.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
EXIT_NOT_CONVERGED = 3
EXIT_DEVICE = 4
EXIT_UNREACHABLE = 5
EXIT_MODEL_MISMATCH = 6
EXIT_OUTPUT = 7
EXIT_INTERRUPTED = 130


class HandcliError(Exception):
    """Base of every error handcli raises on purpose. ``str(err)`` is one line."""

    exit_code = EXIT_INTERNAL


class InputError(HandcliError, ValueError):
    """A file, option or value given by the user is not what was expected (exit 2)."""

    exit_code = EXIT_BAD_INPUT


class HandDescriptionError(InputError):
    """A hand description YAML is invalid; the message names file, key path and problem."""


class LogFormatError(InputError):
    """A log file is not a handcli MCAP log, or is missing required topics."""


class IntrinsicsError(InputError):
    """A camera intrinsics file is invalid."""


class CalibrationError(InputError):
    """A hand calibration YAML is invalid; the message names file, key path, expected, found."""


class SafetyError(InputError):
    """A motor command outside the calibrated safe range was refused; nothing was sent (exit 2)."""


class NotConvergedError(HandcliError):
    """The estimator ran out of data before it converged (exit 3); ``status``, when
    given, is the estimate's (``not_converged`` or ``model_mismatch``)."""

    exit_code = EXIT_NOT_CONVERGED

    def __init__(self, message: str, status: str | None = None) -> None:
        super().__init__(message)
        self.status = status


class DeviceError(HandcliError):
    """A servo bus or camera fault: missing port, no status packet, hardware alert (exit 4)."""

    exit_code = EXIT_DEVICE


class UnreachableError(HandcliError):
    """A waypoint cannot be reached from the current grasp (exit 5)."""

    exit_code = EXIT_UNREACHABLE


class GraspError(HandcliError):
    """The simulated hand cannot close a grasp on the object, or the grasp does not hold
    it; the message names the finger or the problem (exit 5)."""

    exit_code = EXIT_UNREACHABLE


class OutputError(HandcliError):
    """An output file could not be written: no space left on the device, a file size
    limit, a read-only or unwritable folder, or another process writing the same log.
    The message names the file; an output written whole (an estimate, a plot, a YAML
    or JSON file) keeps the old file or leaves nothing, a log streamed to its path is
    kept up to the last complete chunk (exit 7). ``path`` and ``reason`` (e.g. "no
    space left on the device"), when given, let a caller reword the message."""

    exit_code = EXIT_OUTPUT

    def __init__(self, message: str, path: object = None, reason: str | None = None) -> None:
        super().__init__(message)
        self.path = path
        self.reason = reason
