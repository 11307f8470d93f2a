"""Reading the project's YAML files with one-line errors (hand descriptions,
calibrations, setup files).

Every failure becomes the caller's error class (a subclass of
:class:`~handcli.errors.InputError`) naming the file and what went wrong: a missing
file, a directory, unreadable bytes, a YAML syntax error (with its line and column),
an integer too long to convert or nesting too deep.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from handcli.errors import InputError


def read_text(path: str | Path, error: type[InputError], what: str) -> str:
    """The UTF-8 text of ``path``; ``what`` names the kind of file in messages."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except IsADirectoryError:
        raise error(f"{path}: expected a {what} YAML file, found a directory") from None
    except FileNotFoundError:
        raise error(f"{path}: no such {what} file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read the {what} file ({exc.__class__.__name__})") \
            from None


def parse_yaml(text: str, source: str, error: type[InputError]) -> Any:
    """``yaml.safe_load(text)``; any failure is one ``error`` line naming ``source``."""
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise error(f"{source}: YAML syntax error{where}: {problem}") from None
    except (ValueError, RecursionError) as exc:  # a >4300-digit integer, nesting too deep
        first = str(exc).splitlines()[0][:80] if str(exc) else ""
        raise error(f"{source}: cannot parse the YAML ({type(exc).__name__}: {first})") \
            from None


def shown_key(k: Any) -> str:
    """A mapping key as it can appear in a one-line message (repr unless printable)."""
    return k if isinstance(k, str) and k and k.isprintable() else repr(k)
