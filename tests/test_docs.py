"""The docs say what the code does: docs/configuration.md is what the
settings classes generate, docs/protocol.md agrees with the codec, every
error message raised in the code is in docs/troubleshooting.md, and every
doc the README lists exists."""

from __future__ import annotations

import ast
import re
import struct
from pathlib import Path

import pytest

from fleetctl import docgen
from fleetctl.core import messages
from fleetctl.transport.keys import FleetKeys

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


# ------------------------------------------------------------------ configuration reference
def test_configuration_reference_is_up_to_date():
    assert docgen.main(["--check"]) == 0, "run: python -m fleetctl.docgen"


def test_the_check_fails_on_a_stale_file(tmp_path, capsys):
    stale = tmp_path / "configuration.md"
    stale.write_text(docgen.render().replace("| `rate_hz` |", "| `rate` |"))
    assert docgen.main(["--check", "--out", str(stale)]) == 1
    assert "out of date" in capsys.readouterr().err


def test_every_key_of_every_settings_class_is_in_the_reference():
    import dataclasses

    text = (DOCS / "configuration.md").read_text()
    for title, _reads, cls, root in docgen.FILES:
        part = text.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]
        for key, sub, array in docgen._tables(cls, root):
            heading = "### top level" if not key else (f"### `[[{key}]]`" if array else f"### `[{key}]`")
            section = part.split(heading, 1)[1].split("\n### ", 1)[0]
            for f in dataclasses.fields(sub):
                if f.init:
                    assert f"| `{f.name}` |" in section, f"{key or cls.__name__}.{f.name}"


# ------------------------------------------------------------------ protocol reference
PROTOCOL = (DOCS / "protocol.md").read_text()


def test_protocol_doc_matches_the_codec_sizes_and_constants():
    assert f"# Wire protocol (version {messages.VERSION})" in PROTOCOL
    assert f"`{messages.MAGIC.decode()}`" in PROTOCOL
    assert f"## Header ({messages._HEADER.size} bytes, every message)" in PROTOCOL
    for name, body, tid in (
        ("VehicleState", messages._VEHICLE_STATE.size, messages.TYPE_VEHICLE_STATE),
        ("FormationCommand", messages._FORMATION.size, messages.TYPE_FORMATION),
        ("PilotOrder", messages._ORDER.size, messages.TYPE_ORDER),
        ("PilotReport", messages._REPORT.size, messages.TYPE_REPORT),
    ):
        assert f"**{name}** (type {tid}, {body} bytes)" in PROTOCOL, name
    assert f"**ScanMessage** (type {messages.TYPE_SCAN}, {messages._SCAN_HEAD.size} + 4n bytes)" in PROTOCOL
    assert f"`n` (u16, <= {messages.MAX_SECTORS})" in PROTOCOL
    assert f"{messages.MAX_MESSAGE_BYTES} bytes\n(`MAX_MESSAGE_BYTES`)" in PROTOCOL
    assert f"0..{messages.MAX_VEHICLES - 1}" in PROTOCOL
    health = ", ".join(f"{code} {name}" for code, name in enumerate(messages.HEALTH_CODES))
    assert health in " ".join(PROTOCOL.split()), health


def test_protocol_header_table_offsets_follow_the_struct():
    fmt = messages._HEADER.format.lstrip("<")
    offsets, at = [], 0
    for code in re.findall(r"\d*[a-zA-Z]", fmt):
        offsets.append(at)
        at += struct.calcsize("<" + code)
    rows = re.findall(r"^\| (\d+) \| ", PROTOCOL.split("## Header", 1)[1].split("##", 1)[0], flags=re.M)
    assert [int(r) for r in rows] == offsets


def test_protocol_doc_key_space_is_the_keys_module():
    keys = FleetKeys("F")
    for key in (keys.state(7), keys.formation(7), keys.order(7), keys.report(7), keys.scan(7)):
        assert "`" + key.replace("/F/", "/<fleet>/").replace("/7/", "/<id>/") + "`" in PROTOCOL
    assert f"`{keys.states.replace('fleet/F/', '')}`" in PROTOCOL


# ------------------------------------------------------------------ troubleshooting
ERRORS = {"SettingsError", "MissingFileError", "FieldError", "ZenohConfigError", "ValueError"}
# raised only on a programming error: what a user hands in is refused earlier, by the settings classes
INTERNAL = {
    "drivers/mavlink/codec.py", "drivers/odrive_can/protocol.py", "fleetctl/clock_offset.py", "fleetctl/node/loop.py",
    "fleetctl/node/vehicle.py", "fleetctl/transport/inproc.py", "sim_backend/mavlink_channels.py", "sim_backend/realtime.py",
    "sim_backend/sim_driver.py",
    ("fleetctl/core/influence.py", "unknown spacing rule"), ("fleetctl/core/influence.py", "side must be +1 (left) or -1 (right)"),
    ("fleetctl/core/corridor.py", "windows of one gaps_of_surfaces call"),
    ("sim_backend/mavlink_autopilot.py", "out of range 0.."), ("sim_backend/odrive_emulator.py", "node ids must be distinct"),
}


def _literal(node) -> str | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr):
        return "".join(v.value if isinstance(v, ast.Constant) else "\0" for v in node.values)
    return None


def raised_messages():
    """(file, the longest literal part of the message) of every error raised with a message written in place."""
    out = []
    for path in sorted([*ROOT.glob("fleetctl/**/*.py"), *ROOT.glob("drivers/**/*.py"), *ROOT.glob("sim_backend/**/*.py")]):
        rel = str(path.relative_to(ROOT))
        for node in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call) and getattr(node.exc.func, "id", None) in ERRORS):
                continue
            text = _literal(node.exc.args[-1]) if node.exc.args else None  # the message is the last argument
            if text is None:
                continue  # re-raised text (str(exc)): its origin is listed
            fragment = max(text.split("\0"), key=len).strip(" :;,")
            internal = rel in INTERNAL or any(rel == f and sub in fragment for f, sub in (i for i in INTERNAL if isinstance(i, tuple)))
            if len(fragment) >= 6 and not internal:
                out.append((rel, fragment))
    return out


def test_the_scan_finds_the_messages():
    found = raised_messages()
    assert len(found) > 80
    assert ("fleetctl/settings.py", "unknown key (allowed") in found


@pytest.mark.parametrize("where, fragment", raised_messages(), ids=lambda x: x[:40] if isinstance(x, str) else x)
def test_every_error_message_is_in_troubleshooting(where, fragment):
    text = (DOCS / "troubleshooting.md").read_text()
    assert fragment in text, f"{where}: {fragment!r} is not in docs/troubleshooting.md"


# ------------------------------------------------------------------ the README's list
def test_readme_documentation_list_names_existing_docs():
    readme = (ROOT / "README.md").read_text()
    listed = re.findall(r"^- `(docs/[^`]+)`", readme.split("## Documentation", 1)[1], flags=re.M)
    assert {"docs/architecture.md", "docs/configuration.md", "docs/deploy.md", "docs/troubleshooting.md", "docs/protocol.md"} <= set(listed)
    for doc in listed:
        assert (ROOT / doc).is_file(), doc
