"""docs/configuration.md, generated from the settings classes.

The dataclasses *are* the schema (:mod:`fleetctl.settings`), so the reference
of every file a user writes is read off them: key, TOML type, default,
allowed values and the field's doc.  ``python -m fleetctl.docgen`` rewrites
the file; ``--check`` exits 1 if it is out of date (tests/test_docs.py runs
that check, so a new field without its doc line shows up in review).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import types
import typing
from pathlib import Path
from typing import Any, Iterator

from drivers.mavlink.config import MavlinkSettings
from drivers.odrive_can.config import OdriveCanConfig
from fleetctl.core.formations import LibrarySpec
from fleetctl.scenario import Scenario
from fleetctl.settings import describe
from fleetctl.vehicle_config import VehicleConfig
from sim_backend.sim_driver import SimDriverConfig

OUT = Path(__file__).resolve().parents[1] / "docs" / "configuration.md"

# (title, what reads it, root class, the table the root is, e.g. [driver])
FILES = (
    ("Scenario file", "`fleetctl sim SCENARIO.toml` (docs/scenarios.md)", Scenario, ""),
    ("Formation library", "`[decision] library = \"...\"` of a scenario (docs/decision-layer.md)", LibrarySpec, ""),
    ("Vehicle config", "`fleetctl vehicle --config VEHICLE.toml` (examples: deploy/vehicles/)", VehicleConfig, ""),
    ("Driver `mavlink`", "`[driver] type = \"mavlink\"` of a vehicle config: an ArduPilot or PX4 autopilot", MavlinkSettings, "driver"),
    ("Driver `odrive-can`", "`[driver] type = \"odrive-can\"`: two ODrive axes on a CAN bus (CANSimple)", OdriveCanConfig, "driver"),
    ("Driver `sim`", "`[driver] type = \"sim\"`: a simulated vehicle inside the vehicle program", SimDriverConfig, "driver"),
)

HEADER = """# Configuration reference

Generated from the settings classes by `python -m fleetctl.docgen`; do not
edit by hand (`tests/test_docs.py` fails when this file and the classes
disagree).  Every file is validated on load: an unknown key, a wrong type or
a value outside the range below is refused with one line naming the file and
the dotted key, exit status 2 (docs/troubleshooting.md).  Cross-field rules
(e.g. a leader's `vehicle_id` equals `decision_maker`) are checked too and
are named in the same way.

"""


def _real(tp: Any) -> tuple[Any, bool]:
    """(the type, whether None is allowed) of ``X | None``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def _toml_type(tp: Any) -> str:
    tp, optional = _real(tp)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            inner = "tables" if dataclasses.is_dataclass(args[0]) else _toml_type(args[0])
            text = f"array of {inner}"
        else:
            text = "[" + ", ".join(_toml_type(a) for a in args) + "]"
    elif dataclasses.is_dataclass(tp) or origin is dict:
        text = "table"
    else:
        text = {float: "number", int: "integer", str: "string", bool: "boolean"}.get(tp, getattr(tp, "__name__", str(tp)))
    return f"{text} or absent" if optional else text


def _toml_value(value: Any) -> str:
    if value is None:
        return "absent"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if dataclasses.is_dataclass(value) or isinstance(value, dict):
        return "table"
    return repr(value)


def _allowed(meta: Any) -> str:
    parts = []
    if meta.get("choices"):
        parts.append(" / ".join(_toml_value(c) for c in meta["choices"]))
    for bound, word in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
        if meta.get(bound) is not None:
            parts.append(f"{word} {meta[bound]:g}" if isinstance(meta[bound], float) else f"{word} {meta[bound]}")
    if meta.get("min_len"):
        parts.append(f"at least {meta['min_len']} {'entry' if meta['min_len'] == 1 else 'entries'}")
    if meta.get("max_len") is not None:
        named = f" ({meta['limit']})" if meta.get("limit") else ""
        parts.append(f"at most {meta['max_len']} entries{named}")
    return ", ".join(parts)


def _default(f: dataclasses.Field, required: str) -> str:
    if required == "required":
        return "**required**"
    if f.default is not dataclasses.MISSING:
        return "`" + _toml_value(f.default) + "`"
    value = f.default_factory()  # a table, or a list / dict
    if not dataclasses.is_dataclass(value):
        return "`" + _toml_value(value) + "`"
    # where the factory's table differs from its keys' defaults: what a file that leaves the table out gets
    changed = [f"{k.name} = {_toml_value(getattr(value, k.name))}" for k in dataclasses.fields(value)
               if k.init and getattr(value, k.name) != _field_default(k)]
    return "absent: `" + "`, `".join(changed) + "`" if changed else "its keys' defaults"


def _field_default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else dataclasses.MISSING


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _tables(cls: type, key: str, array: bool = False) -> Iterator[tuple[str, type, bool]]:
    """(dotted key, class, is an array of tables) of ``cls`` and every table below it, depth first."""
    yield key, cls, array
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp, _ = _real(hints[f.name])
        sub = f"{key}.{f.name}" if key else f.name
        if dataclasses.is_dataclass(tp):
            yield from _tables(tp, sub)
        elif typing.get_origin(tp) is tuple and typing.get_args(tp) and dataclasses.is_dataclass(typing.get_args(tp)[0]):
            yield from _tables(typing.get_args(tp)[0], sub, array=True)


def table_section(cls: type, key: str, array: bool) -> list[str]:
    title = ("top level" if not key else (f"`[[{key}]]`" if array else f"`[{key}]`"))
    lines = [f"### {title} ({cls.__name__})", ""]
    doc = (cls.__doc__ or "").strip()
    if doc and not doc.startswith(f"{cls.__name__}("):  # dataclasses invent a signature as the doc
        lines += [" ".join(doc.split()), ""]
    lines += ["| key | type | default | allowed | meaning |", "|---|---|---|---|---|"]
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name, _type, required, doc in describe(cls):
        f = fields[name]
        if not f.init:
            continue
        tp, _ = _real(hints[name])
        sub = f"{key}.{name}" if key else name
        if dataclasses.is_dataclass(tp):
            doc = (doc + "; " if doc else "") + f"see `[{sub}]`"
        elif typing.get_origin(tp) is tuple and typing.get_args(tp) and dataclasses.is_dataclass(typing.get_args(tp)[0]):
            doc = (doc + "; " if doc else "") + f"see `[[{sub}]]`"
        lines.append(f"| `{name}` | {_toml_type(hints[name])} | {_default(f, required)} | {_cell(_allowed(f.metadata))} | {_cell(doc)} |")
    return lines + [""]


def render() -> str:
    out = [HEADER.rstrip("\n"), ""]
    out += ["Files:", ""] + [f"- [{title}](#{_anchor(title)}): {reads}" for title, reads, _, _ in FILES] + [""]
    for title, reads, cls, root in FILES:
        out += [f"## {title}", "", f"Read by {reads}.", ""]
        if root == "driver":
            out += [f"The `[driver]` table holds `type` and the keys below; `[driver.*]` sub-tables are part of it.", ""]
        for key, sub, array in _tables(cls, root):
            out += table_section(sub, key, array)
    return "\n".join(out).rstrip("\n") + "\n"


def _anchor(title: str) -> str:
    return "".join(c for c in title.lower().replace(" ", "-") if c.isalnum() or c == "-")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m fleetctl.docgen", description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="exit 1 if the file is not what the classes generate")
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    text = render()
    if args.check:
        current = args.out.read_text(encoding="utf-8") if args.out.is_file() else ""
        if current != text:
            print(f"{args.out} is out of date: run python -m fleetctl.docgen", file=sys.stderr)
            return 1
        return 0
    args.out.write_text(text, encoding="utf-8")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
