"""Frozen, validated settings loaded from TOML tables.

Every file a user hands us (scenario, formation library, node config) is parsed
into frozen dataclasses by :func:`from_table`.  The dataclass *is* the schema:
field types say what is accepted and :func:`field` attaches ranges and docs.
Errors name the file and the dotted key, so a typo in a 300-line scenario is
found in one read.  Nothing here does I/O except :func:`load_toml`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class SettingsError(ValueError):
    """A settings file or table is invalid. ``key`` is the dotted path of the culprit."""

    def __init__(self, source: str, key: str, message: str):
        self.source = source
        self.key = key
        self.message = message
        where = f"{source}: " if source else ""
        at = f"key '{key}': " if key else ""
        super().__init__(f"{where}{at}{message}")


def field(
    default: Any = dataclasses.MISSING,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: tuple[Any, ...] | None = None,
    min_len: int | None = None,
    doc: str = "",
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with validation bounds (applied to numbers and to each number of a list)."""
    meta = {"ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices, "min_len": min_len, "doc": doc}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; syntax errors become :class:`SettingsError` naming the file."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise SettingsError(str(p), "", "file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(str(p), "", f"TOML syntax error: {exc}") from None


def from_table(cls: type[T], table: Any, *, source: str = "", prefix: str = "") -> T:
    """Build dataclass ``cls`` from a parsed TOML table, rejecting unknown keys,
    wrong types and out-of-range values."""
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
        value = _convert(hints[name], table[name], source, key)
        _check_bounds(f.metadata, value, source, key)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except SettingsError:
        raise
    except ValueError as exc:  # cross-field checks in __post_init__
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
                raise SettingsError(source, sub, f"must be {word} {b}; got {number}")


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
