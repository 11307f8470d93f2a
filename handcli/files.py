"""Opening the files a user names without hanging on the ones that are not files.

Every reader of a user-named file (hand description, setup, calibration, intrinsics,
extrinsics, estimate, log) calls :func:`check_regular_file` before it opens the path:
``open()`` on a FIFO blocks until a writer appears, and ``/dev/zero`` or
``/dev/urandom`` never end. A path that exists and is not a regular file (after
following symlinks) is refused with one line, ``X: expected a regular file, found a
FIFO``. :func:`read_bytes` then reads at most a cap of bytes, opening with
``O_NONBLOCK`` and checking the opened descriptor again, so a path swapped for a FIFO
between the check and the open cannot hang it either.

Outputs: :func:`check_output` checks an output path before any work starts (a name,
not a directory; its folder exists and takes a new file; the name fits the file
system; the suffix is one the writer can produce; an existing file only with
``--overwrite``). :func:`atomic_output` then writes the file under a temporary name in
the same folder and renames it over the target only once it is whole, so a full disk,
a file size limit or a Ctrl-C leaves the old file (or nothing), never a 0-byte or half
file. A write that fails is an :class:`~handcli.errors.OutputError` (exit 7) naming the
file.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from handcli.errors import InputError, OutputError

MiB = 1 << 20
PLOT_SUFFIXES = (".png", ".pdf", ".svg")
"""The file names a plot may have (matplotlib writes the format its suffix names)."""

_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def file_kind(mode: int) -> str:
    """What a stat mode is, as a message shows it: "a regular file", "a FIFO (named pipe)"..."""
    if stat.S_ISREG(mode):
        return "a regular file"
    for test, name in _KINDS:
        if test(mode):
            return name
    return "a special file"


def check_regular_file(path: str | os.PathLike[str], error: type[InputError] = InputError,
                       name: str | None = None) -> int | None:
    """The size in bytes of ``path`` when it is a regular file (symlinks followed).

    Raises ``error("{name}: expected a regular file, found a FIFO (named pipe)")`` (or a
    character device, a directory, ...) when the path exists and is something else;
    ``name`` defaults to the path. Returns None when nothing is there, so that each
    reader keeps its own "no such file" message. Never opens the path.
    """
    label = str(path) if name is None else name
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:  # permission, a loop of symlinks, a NUL in the name
        if isinstance(exc, OSError) and exc.errno == errno.ENAMETOOLONG:
            raise error(str(name_too_long(exc))) from None
        why = getattr(exc, "strerror", None) or type(exc).__name__
        raise error(f"{label}: cannot read it ({why})") from None
    if not stat.S_ISREG(st.st_mode):
        via = ""
        if os.path.islink(path):
            via = f" (through the symlink to {os.path.realpath(path)})"
        raise error(f"{label}: expected a regular file, found {file_kind(st.st_mode)}{via}")
    return st.st_size


def open_regular(path: str | os.PathLike[str], error: type[InputError] = InputError,
                 name: str | None = None):  # -> io.BufferedReader
    """``open(path, "rb")`` of a regular file, never blocking on a FIFO swapped in after the
    check (O_NONBLOCK, then fstat of what was opened). Raises ``error`` naming ``name``."""
    label = str(path) if name is None else name
    check_regular_file(path, error, label)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise error(f"{label}: no such file") from None
    except OSError as exc:
        raise error(f"{label}: cannot read it ({exc.strerror})") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise error(f"{label}: expected a regular file, found {file_kind(mode)}")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path: str | os.PathLike[str], limit: int, error: type[InputError] = InputError,
               name: str | None = None, what: str = "file") -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; a larger one is refused
    (``{name}: expected a {what} of at most N MiB, found a larger file``) after reading
    no more than ``limit + 1`` bytes."""
    label = str(path) if name is None else name
    with open_regular(path, error, label) as f:
        try:
            data = f.read(limit + 1)
        except OSError as exc:
            raise error(f"{label}: cannot read it ({exc.strerror})") from None
    if len(data) > limit:
        raise error(f"{label}: expected a {what} of at most {_size(limit)}, found a larger "
                    "file")
    return data


def name_too_long(exc: OSError) -> InputError:
    """The one-line InputError of an ``ENAMETOOLONG`` OSError (a name component longer
    than the file system's NAME_MAX, or a path longer than PATH_MAX): ``{path}...:
    expected file names of at most 255 bytes, found one of 300``. Python's
    ``Path.exists()`` and ``is_file()`` raise it rather than answer False, so any reader
    asked about such a path meets it before it opens anything. The path is shown by
    its first 40 and last 37 characters."""
    path = exc.filename if exc.filename is not None else ""
    text = os.fsdecode(path) if isinstance(path, bytes) else str(path)
    shown = text if len(text) <= 80 else text[:40] + "..." + text[-37:]
    name_max, path_max = _limits(Path(text or ".").parent)
    longest = max((len(os.fsencode(part)) for part in Path(text).parts), default=0)
    if longest > name_max:
        return InputError(f"{shown}: expected file names of at most {name_max} bytes, "
                          f"found one of {longest}")
    return InputError(f"{shown}: expected a path of at most {path_max - 1} bytes, found "
                      f"{len(os.fsencode(os.path.abspath(text)))}")


def _size(n: int) -> str:
    return f"{n // MiB} MiB" if n >= MiB and n % MiB == 0 else f"{n} bytes"



# --- outputs ---------------------------------------------------------------------------

_NO_SPACE = {errno.ENOSPC: "no space left on the device", errno.EFBIG:
             "the file size limit was reached", getattr(errno, "EDQUOT", -1):
             "the disk quota was reached"}
_NOT_WRITABLE = {errno.EACCES, errno.EPERM, errno.EROFS}


def output_error(path: str | os.PathLike[str], exc: OSError, name: str | None = None,
                 kept: str = "nothing was written") -> OutputError:
    """The one-line OutputError of an OSError met while writing ``path``: ``{name}:
    cannot write it (no space left on the device); {kept}``."""
    label = str(path) if name is None else name
    why = _NO_SPACE.get(exc.errno)
    if why is None:
        why = ("the folder is not writable" if exc.errno in _NOT_WRITABLE
               else exc.strerror or type(exc).__name__)
    return OutputError(f"{label}: cannot write it ({why}); {kept}", path=Path(path),
                       reason=why)


def check_output(path: str | os.PathLike[str] | None, option: str, overwrite: bool = False,
                 suffixes: Sequence[str] | None = None) -> Path | None:
    """Check, before any work, that ``path`` can be written as an output; ``option``
    (``-o``, ``--plot``...) names it in the messages. Returns the Path (None for None).

    InputError (exit 2): an empty name, a directory or other non-file in its place, a
    folder that does not exist, a name or path longer than the file system takes, a
    suffix not in ``suffixes`` (e.g. ``(".png", ".pdf", ".svg")``), an existing file
    without ``overwrite``. OutputError (exit 7): a folder that does not take a new
    file (read-only, no permission, full), found by creating and removing an empty
    file there.
    """
    if path is None:
        return None
    p = Path(path)
    label = f"{option} {p}"
    if str(path) == "":
        raise InputError(f"{option}: expected a file name, found an empty path")
    parent = p.parent
    name_max, path_max = _limits(parent)
    if len(os.fsencode(p.name)) > name_max:  # before any stat: it fails on such names
        raise InputError(f"{option} {str(p)[:60]}...: expected a file name of at most "
                         f"{name_max} bytes, found {len(os.fsencode(p.name))}")
    if len(os.fsencode(os.path.abspath(p))) >= path_max:
        raise InputError(f"{option}: expected a path of at most {path_max - 1} bytes, found "
                         f"{len(os.fsencode(os.path.abspath(p)))}")
    try:
        st: os.stat_result | None = os.stat(p)
    except FileNotFoundError:
        st = None
    except OSError as exc:  # a component that is a file, a loop of symlinks...
        raise InputError(f"{label}: not a usable file name ({exc.strerror})") from None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise InputError(f"{label}: is a directory, expected a file name")
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise InputError(f"{label}: expected a regular file (or a new name), found "
                         f"{file_kind(st.st_mode)}")
    if not parent.is_dir():
        raise InputError(f"{label}: the folder {parent} does not exist")
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise InputError(f"{label}: expected a file name ending in "
                         f"{', '.join(suffixes)}, found {p.suffix or 'no suffix'!r}")
    if st is not None and not overwrite:
        raise InputError(f"{label}: file exists; pass --overwrite to replace it")
    try:
        fd, probe = tempfile.mkstemp(prefix=".handcli-", suffix=".probe", dir=parent)
    except OSError as exc:
        raise output_error(p, exc, label, "nothing was started") from None
    os.close(fd)
    os.unlink(probe)
    return p


def _limits(folder: Path) -> tuple[int, int]:
    """(NAME_MAX, PATH_MAX) of the file system holding ``folder`` (255, 4096 when it
    does not say)."""
    out = []
    for key, default in (("PC_NAME_MAX", 255), ("PC_PATH_MAX", 4096)):
        try:
            out.append(int(os.pathconf(folder, key)))
        except (OSError, ValueError, AttributeError):
            out.append(default)
    return out[0], out[1]


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str], name: str | None = None) -> Iterator[Path]:
    """Write ``path`` whole or not at all: yields a temporary path in the same folder
    (``.handcli-*.tmp``, so the rename never crosses file systems); when the block
    ends normally the file is flushed to disk and renamed over ``path``. On any
    exception (a full disk, Ctrl-C) the temporary file is removed and ``path`` is left
    as it was. An OSError becomes an OutputError naming ``name`` (default the path).
    The writer inside must write to the yielded path (give it the format explicitly:
    the temporary name's suffix is ``.tmp``)."""
    target = Path(path)
    label = str(target) if name is None else name
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=".handcli-", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise output_error(target, exc, label) from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        kept = "the old file was kept" if target.exists() else "nothing was written"
        raise output_error(target, exc, label, kept) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def plot_format(path: str | os.PathLike[str]) -> str:
    """The matplotlib format a plot's file name asks for: its suffix ("png" without one)."""
    return Path(path).suffix[1:].lower() or "png"


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes,
                       name: str | None = None) -> None:
    """``path`` holds ``data`` afterwards, or is as it was (see :func:`atomic_output`)."""
    with atomic_output(path, name) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike[str], text: str, name: str | None = None,
                      encoding: str = "utf-8") -> None:
    """``path`` holds ``text`` afterwards, or is as it was (see :func:`atomic_output`)."""
    atomic_write_bytes(path, text.encode(encoding), name)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
