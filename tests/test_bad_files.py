"""Every bad input file is refused the same way: exit 2, one line on stderr
naming the file (and the key), no traceback, nothing written to --out.

The named cases are the ones measured on main (crashes, hangs, collisions);
the hypothesis tests throw random bytes, wrongly typed TOML of the right keys
and truncations at ``fleetctl sim`` and ``fleetctl sitl`` in-process."""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import subprocess
import sys
import tempfile
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleetctl.cli import main
from fleetctl.core.formations import paper_library_path
from fleetctl.progress import Progress
from fleetctl.scenario import load_scenario, with_vehicles
from fleetctl.settings import SettingsError

SCENARIOS = resources.files("fleetctl.scenarios")
NARROWING = tomllib.loads((SCENARIOS / "narrowing.toml").read_text())  # decision layer, mission, sensor, world
KEEPING = (SCENARIOS / "formation-keeping.toml").read_text()
LIBRARY = tomllib.loads(paper_library_path().read_text())


# ------------------------------------------------------------ helpers
def toml(table: dict) -> str:
    """``table`` as TOML, one ``key = value`` line per top-level key (inline tables below)."""
    return "\n".join(f"{_key(k)} = {_value(v)}" for k, v in table.items())


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k, ensure_ascii=False)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"


def run_cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(argv)
    return rc, err.getvalue()


def assert_refused(argv: list[str], names: str | list[str], out: Path | None = None, expect: str = "") -> str:
    rc, err = run_cli(argv)
    lines = err.splitlines()
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("fleetctl: error: "), err
    assert "Traceback" not in err
    names = [names] if isinstance(names, str) else names
    assert any(n in lines[0] for n in names), err
    assert expect in lines[0], err
    if out is not None:
        assert not out.exists(), "wrote to --out before every input was checked"
    return lines[0]


def sim(path: Path, out: Path) -> list[str]:
    return ["sim", str(path), "--no-plots", "--out", str(out)]


def sitl(path: Path) -> list[str]:
    return ["sitl", str(path), "--duration", "0.01", "--base-port", "47100"]


def narrowing_with(**tables) -> dict:
    return {**{k: v for k, v in NARROWING.items() if k != "fleet"}, **tables, "fleet": NARROWING["fleet"]}


# ------------------------------------------------------------ the cases measured on main
def _deep(tmp):
    return "name = \"deep\"\nx = " + "[" * 5000 + "]" * 5000


CASES = {
    "non_utf8": (lambda tmp: b'name = "caf\xe9"\n', "not UTF-8"),
    "deep_arrays": (_deep, "nested too deeply"),
    "zero_length_route": (lambda tmp: toml(narrowing_with(mission={"waypoints": [[5.0, 40.0], [5.0, 40.0]]})), "mission.waypoints[1]"),
    "huge_file": (lambda tmp: KEEPING + "\n# " + "x" * (1 << 20), "MAX_FILE_BYTES"),
    "too_many_points": (lambda tmp: KEEPING + "\n[[world.boundaries]]\npoints = [" + ", ".join(f"[{i}.0, 0.0]" for i in range(2001)) + "]\n",
                        "MAX_POINTS_PER_POLYLINE"),
    "too_many_vehicles": (lambda tmp: (SCENARIOS / "fleet-100.toml").read_text().replace("vehicles = 100", "vehicles = 10000"), "MAX_VEHICLES"),
    "slot_on_leader": (lambda tmp: KEEPING.replace("slots_y = [-5.0,", "slots_y = [0.0,"), "fleet.slots_y[0]"),
    "bow_tie_obstacle": (lambda tmp: KEEPING + "\n[[world.obstacles]]\npoints = [[100.0, 0.0], [110.0, 10.0], [110.0, 0.0], [100.0, 10.0]]\n",
                         "not a simple polygon"),
    "repeated_boundary_point": (lambda tmp: KEEPING + "\n[[world.boundaries]]\npoints = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]]\n",
                                "world.boundaries[0].points[2]"),
    "physics_steps": (lambda tmp: KEEPING.replace("duration_s = 100.0", "duration_s = 86400.0"), "MAX_PHYSICS_STEPS"),
    "brake_beyond_the_actuator": (lambda tmp: toml(narrowing_with(decision={**NARROWING["decision"], "steering": {"brake_mps2": 4.0}})),
                                  "decision.steering.brake_mps2 = 4 m/s^2 is more than the vehicle's actuator.accel_max_mps2 = 3"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_measured_bad_scenarios_exit_2_in_one_line(tmp_path, case):
    make, expect = CASES[case]
    content = make(tmp_path)
    path = tmp_path / "bad.toml"
    (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
    assert_refused(sim(path, tmp_path / "out"), str(path), tmp_path / "out", expect)
    assert_refused(sitl(path), str(path), None, expect)


def test_a_directory_as_scenario_or_library_names_it(tmp_path):
    (tmp_path / "scen.toml").mkdir()
    assert_refused(sim(tmp_path / "scen.toml", tmp_path / "out"), str(tmp_path / "scen.toml"), tmp_path / "out", "is a directory")
    (tmp_path / "libdir").mkdir()
    path = tmp_path / "s.toml"
    path.write_text(toml(narrowing_with(decision={**NARROWING["decision"], "library": "./libdir"})))
    assert_refused(sim(path, tmp_path / "out"), str(tmp_path / "libdir"), tmp_path / "out", "is a directory")


@pytest.mark.parametrize(
    "change,expect",
    [
        (("min_spacing_m = 3.0", "min_spacing_m = 1.0"), "min_spacing_m"),  # spacing below the vehicle width
        (("ly = [-5.0, -10.0, 5.0, 10.0]", "ly = [-2.2, -10.0, 5.0, 10.0]"), "the leader and follower 1"),  # width 2 + gap 0.5
    ],
)
def test_library_errors_name_the_library_not_the_scenario(tmp_path, change, expect):
    text = paper_library_path().read_text()
    assert change[0] in text
    lib = tmp_path / "lib.toml"
    lib.write_text(text.replace(*change, 1))
    path = tmp_path / "s.toml"
    path.write_text(toml(narrowing_with(decision={**NARROWING["decision"], "library": "lib.toml"})))
    line = assert_refused(sim(path, tmp_path / "out"), str(lib), tmp_path / "out", expect)
    assert str(path) not in line


def test_missing_library_names_the_scenario_key(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(toml(narrowing_with(decision={**NARROWING["decision"], "library": "nope.toml"})))
    assert_refused(sim(path, tmp_path / "out"), str(path), tmp_path / "out", "decision.library")


@pytest.mark.parametrize(
    "edit,limit",
    [
        (lambda t: {**t, "sim": {**t["sim"], "duration_s": 300.0}}, "MAX_RECORDED_VEHICLE_TICKS"),
        (lambda t: {**t, "sim": {**t["sim"], "duration_s": 20.0, "physics_dt_s": 0.001, "control_period_s": 0.05}}, "MAX_CONTACT_TESTS"),
    ],
)
def test_run_size_limits_after_vehicles_are_named(tmp_path, edit, limit):
    table = edit(tomllib.loads((SCENARIOS / "fleet-100.toml").read_text()))
    path = tmp_path / "big.toml"
    path.write_text(toml({k: v for k, v in table.items() if k != "fleet"} | {"fleet": table["fleet"]}))
    assert load_scenario(str(path)).vehicle_count == 100  # legal at 100 vehicles
    assert_refused([*sim(path, tmp_path / "out"), "--vehicles", "1000"], str(path), tmp_path / "out", limit)
    with pytest.raises(SettingsError, match="MAX_VEHICLES"):
        with_vehicles(load_scenario(str(path)), 1001)


def test_scan_size_limit(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(toml(narrowing_with(sensor={**NARROWING["sensor"], "sectors": 2048, "rays_per_sector": 64})))
    assert_refused(sim(path, tmp_path / "out"), str(path), tmp_path / "out", "MAX_SCAN_CELLS")


def test_signing_key_files(tmp_path):
    from drivers.mavlink.config import read_signing_key

    (tmp_path / "keydir").mkdir()
    (tmp_path / "short.key").write_bytes(b"\x01" * 31)
    (tmp_path / "big.key").write_bytes(b"0" * 10000)
    (tmp_path / "hex.key").write_text("ab" * 32 + "\n")
    assert read_signing_key(tmp_path / "hex.key") == bytes([0xAB]) * 32
    for name in ("keydir", "short.key", "big.key", "missing.key"):
        with pytest.raises(SettingsError) as exc:
            read_signing_key(tmp_path / name)
        assert exc.value.source == str(tmp_path / name)
    path = tmp_path / "s.toml"
    path.write_text(KEEPING)
    assert_refused([*sitl(path), "--signing-key", str(tmp_path / "short.key")], str(tmp_path / "short.key"))


def test_zenoh_config_files_are_refused_before_zenoh_parses_them(tmp_path):
    from fleetctl.transport.zenoh_bus import ZenohConfigError, config_from_file

    (tmp_path / "dir.json5").mkdir()
    (tmp_path / "bin.json5").write_bytes(b"{mode: \xff}")
    # zenoh's parser segfaults the process on deep nesting (measured at 100000 levels)
    (tmp_path / "deep.json5").write_text('{mode: "peer", a: ' + "[" * 20000 + "]" * 20000 + "}")
    (tmp_path / "big.json5").write_text("{" + " " * (70 << 10) + "}")
    for name, expect in (("dir.json5", "directory"), ("bin.json5", "UTF-8"), ("deep.json5", "nested"), ("big.json5", "limit"), ("no.json5", "not found")):
        with pytest.raises(ZenohConfigError, match=expect) as exc:
            config_from_file(tmp_path / name)
        assert str(tmp_path / name) in str(exc.value)


def test_json5_nesting_ignores_brackets_in_strings_and_comments():
    from fleetctl.settings import json5_nesting

    assert json5_nesting('{a: "[[[[", b: \'{{\', // [[[[\n /* {{{{ */ c: [[1]]}') == 3
    assert json5_nesting('{a: "\\"[[["}') == 1


# ------------------------------------------------------------ physical sanity, as properties
@given(st.integers(3, 40), st.floats(0.1, 100.0), st.floats(0.0, 6.3))
def test_convex_polygons_are_simple_and_a_swapped_vertex_pair_is_not(m, radius, phase):
    from sim_backend.world import polygon_problem

    t = phase + np.linspace(0.0, 2.0 * np.pi, m, endpoint=False)
    poly = np.column_stack([np.cos(t), np.sin(t)]) * radius
    assert polygon_problem(poly) == ""
    assert polygon_problem(poly[::-1]) == ""  # either orientation
    if m >= 4:
        bow = poly.copy()
        bow[[1, 2]] = bow[[2, 1]]  # edges 0 and 2 now cross
        assert "cross" in polygon_problem(bow)


def test_degenerate_polygons():
    from sim_backend.world import polygon_problem

    assert "folds back" in polygon_problem(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]))
    assert "cross" in polygon_problem(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [2.0, 0.0], [0.0, 4.0]]))  # a vertex touching an edge


# ------------------------------------------------------------ progress of long runs
def test_progress_in_a_log_is_a_line_now_and_then_and_one_at_the_end():
    log = io.StringIO()  # not a terminal
    p = Progress("run", delay_s=0.0, stream=log, log_period_s=3600.0)
    for f in (0.1, 0.2, 0.5, 1.0):
        p(f)
    lines = log.getvalue().splitlines()
    assert len(lines) == 2 and lines[0].startswith("run:  10.0%") and "done" in lines[1]
    quiet = io.StringIO()
    p = Progress("run", delay_s=3600.0, stream=quiet)
    p(0.5)
    p(1.0)
    assert quiet.getvalue() == ""  # a short run says nothing


# ------------------------------------------------------------ fuzz
def _paths(node, prefix=()):
    """Every (path, value) below ``node`` (dicts and lists), the document itself excluded."""
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for k, v in items:
        yield prefix + (k,), v
        if isinstance(v, (dict, list)):
            yield from _paths(v, prefix + (k,))


def _wrong_for(value) -> list:
    """Values no key with this kind of value accepts (int and float keys take both kinds of number)."""
    if isinstance(value, bool):
        return [1, "yes", math.nan]
    if isinstance(value, (int, float)):
        return ["1.0", True, math.nan, math.inf, -math.inf, {"x": 1}]
    if isinstance(value, str):
        return [1, True, [1], math.nan]
    if isinstance(value, list):
        return [1, "x", True]
    return [1, "x", [1]]


def _replace(doc, path, value):
    doc = json.loads(json.dumps(doc))  # deep copy
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return doc


def _mutations(base: dict):
    paths = list(_paths(base))

    @st.composite
    def mutate(draw):
        path, old = draw(st.sampled_from(paths))
        if draw(st.booleans()) and isinstance(old, dict):
            return _replace(base, path, {**old, draw(st.sampled_from(["zz", "Name", "é"])): 1})  # an unknown key
        return _replace(base, path, draw(st.sampled_from(_wrong_for(old))))

    return mutate()


FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _check_both_commands(content: bytes, names=None, files: dict | None = None):
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = tmp / "fuzz.toml"
        path.write_bytes(content)
        for name, data in (files or {}).items():
            (tmp / name).write_bytes(data)
        who = [str(path), *(str(tmp / n) for n in (files or {}))]
        assert_refused(sim(path, tmp / "out"), who, tmp / "out")
        assert_refused(sitl(path), who)


@FUZZ
@given(st.binary(max_size=400))
def test_fuzz_random_bytes(content):
    _check_both_commands(content)


@FUZZ
@given(_mutations(narrowing_with()))
def test_fuzz_scenario_keys_with_wrong_types_and_values(doc):
    _check_both_commands(toml(doc).encode())


@FUZZ
@given(_mutations({k: v for k, v in LIBRARY.items()}))
def test_fuzz_library_keys_with_wrong_types_and_values(lib):
    scenario = toml(narrowing_with(decision={**NARROWING["decision"], "library": "lib.toml"})).encode()
    _check_both_commands(scenario, files={"lib.toml": toml(lib).encode()})


TRUNCATE = toml(narrowing_with(description="Table 2, rétréci")).encode()  # [fleet] last: every strict prefix is bad


@FUZZ
@given(st.integers(0, len(TRUNCATE) - 1))
def test_fuzz_truncations(cut):
    _check_both_commands(TRUNCATE[:cut])


def test_untruncated_fuzz_bases_are_valid(tmp_path):
    """The fuzz above is only meaningful if what it breaks was good."""
    path = tmp_path / "s.toml"
    path.write_bytes(TRUNCATE)
    assert load_scenario(str(path)).decision is not None
    (tmp_path / "lib.toml").write_text(toml(LIBRARY))
    path.write_text(toml(narrowing_with(decision={**NARROWING["decision"], "library": "lib.toml"})))
    from fleetctl.inputs import check_run

    assert check_run(load_scenario(str(path))).library.spec.vehicles == 5


@pytest.mark.parametrize("command", ["sim", "sitl"])
def test_real_process_prints_one_line_and_exits_2(tmp_path, command):
    path = tmp_path / "bad.toml"
    path.write_bytes(TRUNCATE[: len(TRUNCATE) // 2] + b"\xff")
    args = sim(path, tmp_path / "out") if command == "sim" else sitl(path)
    proc = subprocess.run([sys.executable, "-m", "fleetctl.cli", *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and str(path) in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


VEHICLE = tomllib.loads((Path(__file__).resolve().parents[1] / "deploy" / "vehicles" / "follower-sim.toml").read_text())
VEHICLE["zenoh"]["connect"] = ["tcp/127.0.0.1:1"]  # a good file still fails to connect: nothing may get that far


def _vehicle_refused(content: bytes):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "vehicle.toml"
        path.write_bytes(content)
        assert_refused(["vehicle", "--config", str(path), "--duration", "0.1", "--no-record"], str(path))


@FUZZ
@given(st.binary(max_size=400))
def test_fuzz_vehicle_config_random_bytes(content):
    _vehicle_refused(content)


@FUZZ
@given(_mutations(VEHICLE))
def test_fuzz_vehicle_config_keys_with_wrong_types_and_values(doc):
    _vehicle_refused(toml(doc).encode())


@FUZZ
@given(st.integers(0, len(toml(VEHICLE).encode()) - 1))
def test_fuzz_vehicle_config_truncations(cut):
    _vehicle_refused(toml(VEHICLE).encode()[:cut])
