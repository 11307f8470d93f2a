"""Typed, validated settings: the machinery behind the configuration tree.

Every layer declares its settings as a frozen dataclass whose fields carry their
range in the field's metadata (:func:`setting`). This module checks them
(:func:`validate`: every field, with an error that names the field's path, e.g.
``twiddle.amplitude``), builds them from a nested mapping read from a YAML file
(:func:`from_mapping`: unknown keys are errors), turns them back into one
(:func:`to_mapping`, for a log's metadata) and replaces one field by its dotted path
(:func:`replace_path`, for command-line flags). The tree itself is
:class:`handcli.run.config.Config`.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

from handcli.errors import InputError

_MISSING = dataclasses.MISSING


def setting(default: Any = _MISSING, *, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False, choices: Sequence[str] | None = None,
            integer: bool = False, optional: bool = False, factory: Any = _MISSING,
            infinite: bool = False, doc: str = "") -> Any:
    """A dataclass field with its valid range.

    Args:
        lo, hi: inclusive bounds of a number (``lo_open``: lo itself excluded).
        choices: the allowed strings.
        integer: the value must be a whole number.
        optional: None is allowed (it means "derive it", as the field's doc says).
        infinite: +inf is allowed (it means "never", e.g. a gate that refuses nothing).
        doc: one line for ``handcli config show``.
    """
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": tuple(choices) if choices
            else None, "integer": integer, "optional": optional, "infinite": infinite, "doc": doc}
    if factory is not _MISSING:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _shown(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def check_value(path: str, value: Any, meta: Mapping[str, Any]) -> None:
    """Raise InputError naming ``path`` when ``value`` is outside ``meta``'s range."""
    if value is None:
        if meta.get("optional"):
            return
        raise InputError(f"{path}: expected a value, found none")
    choices = meta.get("choices")
    if choices is not None:
        if not isinstance(value, str) or value not in choices:
            raise InputError(f"{path}: expected one of {', '.join(choices)}, found "
                             f"{_shown(value)}")
        return
    lo, hi = meta.get("lo"), meta.get("hi")
    if isinstance(value, tuple | list) and (lo is not None or hi is not None):
        for i, item in enumerate(value):   # a pair or a vector: every item in the range
            check_value(f"{path}[{i}]", item, {**meta, "optional": False})
        return
    if isinstance(value, bool):
        if lo is not None or hi is not None or meta.get("integer"):
            raise InputError(f"{path}: expected a number, found {_shown(value)}")
        return
    if lo is None and hi is None and not meta.get("integer"):
        return
    if not isinstance(value, numbers.Real):
        raise InputError(f"{path}: expected a number, found {_shown(value)}")
    if meta.get("infinite") and float(value) == math.inf:
        return
    if not math.isfinite(float(value)):
        raise InputError(f"{path}: expected a finite number, found {_shown(value)}")
    if meta.get("integer") and float(value) != int(value):
        raise InputError(f"{path}: expected a whole number, found {_shown(value)}")
    if meta.get("zero") and value == 0:
        return
    values = meta.get("values")
    if values and value not in values:
        what = meta.get("what") or "one of"
        raise InputError(f"{path}: expected {what} ({', '.join(str(v) for v in values)}), "
                         f"found {_shown(value)}")
    low = lo is not None and (value < lo or (meta.get("lo_open") and value == lo))
    if low or (hi is not None and value > hi):
        raise InputError(f"{path}: expected {describe_range(meta)}, found {_shown(value)}")


def describe_range(meta: Mapping[str, Any]) -> str:
    """The range of ``meta`` in words: ``a whole number in 1..10000``, ``a number > 0 and
    <= 0.5``, ``0 or a number >= 0.01``."""
    lo, hi = meta.get("lo"), meta.get("hi")
    whole = bool(meta.get("integer"))
    kind = meta.get("what") or ("a whole number" if whole else "a number")
    if whole and lo is not None and hi is not None and not meta.get("lo_open"):
        what = f"{kind} in {int(lo)}..{int(hi)}"
    else:
        parts = []
        if lo is not None:
            parts.append(f"{'>' if meta.get('lo_open') else '>='} {lo:g}")
        if hi is not None:
            parts.append(f"<= {hi:g}")
        what = f"{kind} {' and '.join(parts)}" if parts else f"{kind} (finite)"
    if meta.get("zero"):
        what = f"0 or {what}"
    if meta.get("infinite"):
        what += " (or inf)"
    return what


def number(*, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
           integer: bool = False, zero: bool = False,
           values: Sequence[float] | None = None, what: str = "") -> dict[str, Any]:
    """The range of a number that is not a setting (a command-line option of its own),
    in the same form as :func:`setting`'s metadata, for :func:`check_value`.

    Args:
        lo, hi: inclusive bounds (``lo_open``: lo itself excluded); both required to be
            finite numbers: NaN and infinities are always refused.
        integer: the value must be a whole number.
        zero: 0 is allowed as well (it means "off" or "as fast as possible") even
            though it is below ``lo``.
        values: the only numbers allowed (e.g. the baud rates a servo knows), within
            [lo, hi].
        what: what the number is, for the message ("a tag edge length, m"); default
            "a number" ("a whole number").
    """
    return {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": None, "integer": integer,
            "optional": True, "infinite": False, "zero": zero, "doc": "",
            "values": tuple(values) if values else None, "what": what}


def field_metadata(obj: Any, path: str) -> Mapping[str, Any]:
    """The :func:`setting` metadata of the field at dotted ``path`` of a settings
    dataclass (or instance), e.g. ``field_metadata(Config, "twiddle.amplitude")``."""
    head, _, rest = path.partition(".")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    if head not in fields:
        raise KeyError(path)
    f = fields[head]
    if rest:
        inner = getattr(obj, head, None) if not isinstance(obj, type) else None
        if inner is None:
            inner = f.default_factory() if f.default_factory is not _MISSING else f.default
        return field_metadata(inner, rest)
    return f.metadata


def validate(obj: Any, prefix: str = "") -> None:
    """Check every field of a settings dataclass (recursively); errors name the path."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            validate(v, path + ".")
        elif f.metadata:
            check_value(path, v, f.metadata)
    check = getattr(obj, "check", None)
    if callable(check):
        check(prefix)


def _coerce(path: str, value: Any, current: Any) -> Any:
    """A YAML/flag value for a field whose default is ``current`` (ints where an int is
    expected, tuples for sequences)."""
    if isinstance(current, bool) or isinstance(value, bool):
        if not isinstance(value, bool):
            raise InputError(f"{path}: expected true or false, found {_shown(value)}")
        return value
    if isinstance(current, int) and isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(current, tuple) and isinstance(value, list):
        return tuple(value)
    return value


def from_mapping(cls: type, data: Mapping[str, Any] | None, prefix: str = "",
                 base: Any = None) -> Any:
    """A settings dataclass from a nested mapping; missing keys keep ``base``'s values
    (default: the class's defaults); unknown keys are errors naming their path."""
    obj = cls() if base is None else base
    if data is None:
        return obj
    if not isinstance(data, Mapping):
        raise InputError(f"{prefix.rstrip('.') or 'configuration'}: expected a mapping, "
                         f"found {_shown(data)}")
    names = {f.name: f for f in dataclasses.fields(obj)}
    changes: dict[str, Any] = {}
    for key, value in data.items():
        path = f"{prefix}{key}"
        if key not in names:
            raise InputError(f"{path}: unknown setting (expected one of "
                             f"{', '.join(sorted(names))})")
        cur = getattr(obj, key)
        if dataclasses.is_dataclass(cur) and not isinstance(cur, type):
            changes[key] = from_mapping(type(cur), value, path + ".", cur)
        else:
            changes[key] = _coerce(path, value, cur)
    try:
        return dataclasses.replace(obj, **changes)
    except InputError as exc:   # the class's own check: name the key by its path
        raise InputError(_named(str(exc), prefix, names)) from None


def _named(message: str, prefix: str, names: Mapping[str, Any]) -> str:
    """``message`` of a settings class's own check (``"noise dwell_s: ..."``) with its
    head replaced by the field's path (``"world.noise.dwell_s: ..."``)."""
    head, sep, rest = message.partition(":")
    words = head.split()
    if sep and words and words[-1].partition("[")[0] in names:
        return f"{prefix}{words[-1]}:{rest}"
    return message


def to_mapping(obj: Any) -> dict[str, Any]:
    """The nested plain mapping of a settings dataclass (tuples as lists)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            out[f.name] = to_mapping(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def replace_path(obj: Any, path: str, value: Any) -> Any:
    """A copy of ``obj`` with the field at dotted ``path`` set to ``value``."""
    head, _, rest = path.partition(".")
    names = {f.name for f in dataclasses.fields(obj)}
    if head not in names:
        raise InputError(f"{path}: unknown setting")
    if rest:
        return dataclasses.replace(obj, **{head: replace_path(getattr(obj, head), rest, value)})
    return dataclasses.replace(obj, **{head: _coerce(path, value, getattr(obj, head))})
