"""Frozen, validated settings loaded from TOML tables.

Every file a user hands us (scenario, formation library, node config) is parsed
into frozen dataclasses by :func:`from_table`.  The dataclass *is* the schema:
field types say what is accepted and :func:`field` attaches ranges and docs.
Errors name the file and the dotted key, so a typo in a 300-line scenario is
found in one read.

Every file the project reads goes through :func:`read_bytes` (then
:func:`read_text`, :func:`load_toml`, :func:`load_file`): whatever is wrong
with it -- missing, a directory, a FIFO, too big, not UTF-8, bad TOML, nested
too deeply -- becomes one :class:`SettingsError` naming the file, which the
CLI prints as one line and exit status 2.  Nothing else here does I/O.
"""

from __future__ import annotations

import dataclasses
import math
import os
import stat
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from fleetctl.limits import MAX_FILE_BYTES

T = TypeVar("T")
_MAX_KEY_CHARS = 120  # a key or message echoed from a file is cut to this much, so an error stays one line
_MAX_MESSAGE_CHARS = 600


class SettingsError(ValueError):
    """A settings file or table is invalid. ``key`` is the dotted path of the culprit."""

    def __init__(self, source: str, key: str, message: str):
        self.source = source
        self.key = key
        self.message = message
        where = f"{_one_line(source, _MAX_MESSAGE_CHARS)}: " if source else ""
        at = f"key '{_one_line(key, _MAX_KEY_CHARS)}': " if key else ""
        super().__init__(f"{where}{at}{_one_line(message, _MAX_MESSAGE_CHARS)}")


class MissingFileError(SettingsError):
    """The file does not exist (a caller may know a better name for what is missing)."""


class FieldError(ValueError):
    """Raised by a settings dataclass's ``__post_init__`` to blame one of its keys:
    ``key`` is relative to the table (``"obstacles[2].points"``); :func:`from_table`
    prefixes it with the table's own dotted path."""

    def __init__(self, key: str, message: str):
        self.key = key
        self.message = message
        super().__init__(message)


def _one_line(text: str, limit: int) -> str:
    """``text`` with control characters escaped and cut to ``limit`` characters:
    keys and values echoed from a file must not break the one-line error."""
    out = "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))
    out = out.encode("utf-8", "backslashreplace").decode("utf-8")  # lone surrogates from odd paths
    return out if len(out) <= limit else out[: limit - 3] + "..."


def field(
    default: Any = dataclasses.MISSING,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: tuple[Any, ...] | None = None,
    min_len: int | None = None,
    max_len: int | None = None,
    limit: str = "",
    doc: str = "",
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with validation bounds (applied to numbers and to each number of a list).
    ``limit`` names the constant behind ``max_len`` (else ``le``), e.g. ``"MAX_VEHICLES"``, in errors."""
    meta = {"ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices, "min_len": min_len, "max_len": max_len, "limit": limit, "doc": doc}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def read_bytes(path: str | Path, max_bytes: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` of them.

    A directory, a FIFO or a device is refused before it is opened (reading a
    FIFO would block forever); a file that grows while read is cut at the limit."""
    p = Path(path)
    try:
        info = os.stat(p)
    except FileNotFoundError:
        raise MissingFileError(str(p), "", "file not found") from None
    except (OSError, ValueError) as exc:  # ValueError: a path with a NUL byte
        raise SettingsError(str(p), "", f"cannot read: {_reason(exc)}") from None
    if stat.S_ISDIR(info.st_mode):
        raise SettingsError(str(p), "", "is a directory, not a file")
    if not stat.S_ISREG(info.st_mode):
        raise SettingsError(str(p), "", "is not a regular file")
    if info.st_size > max_bytes:
        raise SettingsError(str(p), "", f"file is {info.st_size} bytes, more than the limit of {max_bytes} bytes{_limit_name(max_bytes)}")
    try:
        with p.open("rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise SettingsError(str(p), "", f"cannot read: {_reason(exc)}") from None
    if len(data) > max_bytes:
        raise SettingsError(str(p), "", f"file is more than the limit of {max_bytes} bytes{_limit_name(max_bytes)}")
    return data


def _reason(exc: Exception) -> str:
    return getattr(exc, "strerror", None) or str(exc)


def _limit_name(max_bytes: int) -> str:
    return " (MAX_FILE_BYTES)" if max_bytes == MAX_FILE_BYTES else ""


def read_text(path: str | Path, max_bytes: int = MAX_FILE_BYTES) -> str:
    """:func:`read_bytes` decoded as UTF-8 (the encoding TOML and JSON5 require)."""
    data = read_bytes(path, max_bytes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SettingsError(str(path), "", f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})") from None


def load_toml(path: str | Path, max_bytes: int = MAX_FILE_BYTES) -> dict[str, Any]:
    """Read and parse a TOML file; every failure becomes :class:`SettingsError` naming the file."""
    text = read_text(path, max_bytes)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(str(path), "", f"TOML syntax error: {exc}") from None
    except RecursionError:  # tomllib recurses once per level of nested arrays / inline tables
        raise SettingsError(str(path), "", "arrays or inline tables nested too deeply") from None
    except ValueError as exc:  # int() of a number with more than sys.get_int_max_str_digits() digits
        raise SettingsError(str(path), "", f"TOML value not accepted: {exc}") from None


def load_file(cls: type[T], path: str | Path, max_bytes: int = MAX_FILE_BYTES) -> T:
    """A settings dataclass ``cls`` from the TOML file ``path`` (the whole file is the table)."""
    return from_table(cls, load_toml(path, max_bytes), source=str(path))


def json5_nesting(text: str) -> int:
    """Deepest nesting of ``[``/``{`` in JSON5 ``text``, outside strings and comments.

    Zenoh's (Rust) JSON5 parser recurses per level and crashes the process on
    a deep enough file, so a depth is checked before the text is handed over."""
    depth = deepest = i = 0
    n = len(text)
    while i < n:
        c = text[i]
        if c in "\"'":
            i += 1
            while i < n and text[i] != c:
                i += 2 if text[i] == "\\" else 1
        elif text.startswith("//", i):
            i = text.find("\n", i)
            i = n if i < 0 else i
        elif text.startswith("/*", i):
            i = text.find("*/", i + 2)
            i = n if i < 0 else i + 1
        elif c in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif c in "]}":
            depth -= 1
        i += 1
    return deepest


def from_table(cls: type[T], table: Any, *, source: str = "", prefix: str = "", base: T | None = None) -> T:
    """Build dataclass ``cls`` from a parsed TOML table, rejecting unknown keys,
    wrong types and out-of-range values.  With ``base``, the table changes only
    the keys it names: a sub-table whose field defaults to a tuned instance
    (``[decision.influence] K1 = 1.0``) keeps that instance's other values."""
    if not isinstance(table, dict):
        raise SettingsError(source, prefix, f"expected a table, got {type(table).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        key = _join(prefix, unknown[0])
        raise SettingsError(source, key, f"unknown key (allowed: {', '.join(sorted(fields))})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = _join(prefix, name)
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise SettingsError(source, key, "missing required key")
            continue
        max_len = f.metadata.get("max_len")
        if max_len is not None and isinstance(table[name], list) and len(table[name]) > max_len:
            # before converting: a huge array is refused without walking it
            named = f" ({f.metadata['limit']})" if f.metadata.get("limit") else ""
            raise SettingsError(source, key, f"has {len(table[name])} entries, more than the limit of {max_len}{named}")
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default) and not isinstance(default, type) and isinstance(table[name], dict):
            value = from_table(type(default), table[name], source=source, prefix=key, base=default)
        else:
            value = _convert(hints[name], table[name], source, key)
        _check_bounds(f.metadata, value, source, key)
        kwargs[name] = value
    try:
        return dataclasses.replace(base, **kwargs) if base is not None else cls(**kwargs)
    except SettingsError:
        raise
    except FieldError as exc:
        raise SettingsError(source, _join(prefix, exc.key) if exc.key else prefix, exc.message) from None
    except (ValueError, ArithmeticError) as exc:  # cross-field checks in __post_init__
        raise SettingsError(source, prefix, str(exc)) from None


def _join(prefix: str, name: str | int) -> str:
    if isinstance(name, int):
        return f"{prefix}[{name}]"
    return f"{prefix}.{name}" if prefix else name


def _convert(tp: Any, value: Any, source: str, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        real = [a for a in args if a is not type(None)]
        if len(real) == 1:  # Optional[X]: report X's own error, with its full key
            return _convert(real[0], value, source, key)
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, source, key)
            except SettingsError as exc:
                errors.append(exc.message)
        raise SettingsError(source, key, " / ".join(errors))
    if origin is tuple:
        if not isinstance(value, list):
            raise SettingsError(source, key, f"expected an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, source, _join(key, i)) for i, v in enumerate(value))
        if len(value) != len(args):
            raise SettingsError(source, key, f"expected an array of {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, source, _join(key, i)) for i, (a, v) in enumerate(zip(args, value)))
    if dataclasses.is_dataclass(tp):
        return from_table(tp, value, source=source, prefix=key)
    if origin is dict:  # a table handed on whole to the one who knows its schema (a driver's settings)
        if not isinstance(value, dict):
            raise SettingsError(source, key, f"expected a table, got {type(value).__name__}")
        return dict(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SettingsError(source, key, f"expected a number, got {type(value).__name__}")
        out = float(value)
        if not math.isfinite(out):
            raise SettingsError(source, key, "must be a finite number")
        return out
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SettingsError(source, key, f"expected an integer, got {type(value).__name__}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise SettingsError(source, key, f"expected true or false, got {type(value).__name__}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise SettingsError(source, key, f"expected a string, got {type(value).__name__}")
        return value
    raise TypeError(f"settings type {tp!r} at {key} is not supported")  # programming error


def _check_bounds(meta: Any, value: Any, source: str, key: str) -> None:
    if value is None:
        return
    min_len = meta.get("min_len")
    if min_len is not None and isinstance(value, tuple) and len(value) < min_len:
        raise SettingsError(source, key, f"needs at least {min_len} entries, got {len(value)}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise SettingsError(source, key, f"must be one of {', '.join(map(str, choices))}; got {value!r}")
    for number, sub in _numbers(value, key):
        for bound, ok, word in (
            ("ge", lambda x, b: x >= b, ">="),
            ("gt", lambda x, b: x > b, ">"),
            ("le", lambda x, b: x <= b, "<="),
            ("lt", lambda x, b: x < b, "<"),
        ):
            b = meta.get(bound)
            if b is not None and not ok(number, b):
                named = f" ({meta['limit']})" if meta.get("limit") and bound == "le" and meta.get("max_len") is None else ""
                raise SettingsError(source, sub, f"must be {word} {b}{named}; got {number}")


def _numbers(value: Any, key: str):
    if isinstance(value, bool):
        return
    if isinstance(value, (int, float)):
        yield value, key
    elif isinstance(value, tuple):
        for i, v in enumerate(value):
            yield from _numbers(v, _join(key, i))


def describe(cls: type) -> list[tuple[str, str, str, str]]:
    """(key, type, default, doc) rows for documentation of a settings dataclass."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = repr(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            default = "(table)"
        else:
            default = "required"
        rows.append((f.name, getattr(hints[f.name], "__name__", str(hints[f.name])), default, f.metadata.get("doc", "")))
    return rows
