import json
import subprocess
import sys
import tomllib
from importlib import resources

import numpy as np
import pytest

from fleetctl.cli import main
from fleetctl.scenario import builtin_names, load_scenario, parse_scenario
from fleetctl.settings import SettingsError

BASE = (resources.files("fleetctl.scenarios") / "formation-keeping.toml").read_text()


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_builtins_all_load_and_are_listed(capsys):
    names = builtin_names()
    assert {"formation-keeping", "formation-keeping-realistic", "fleet-100"} <= set(names)
    for name in names:
        sc = load_scenario(name)
        assert sc.name == name and sc.vehicle_count >= 1
    assert main(["sim", "--list"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in names)


def test_table1_values():
    sc = load_scenario("formation-keeping")
    assert sc.vehicle_count == 5 and sc.vehicle.width_m == 2.0 and sc.vehicle.v_max_mps == 5.0
    assert sc.fleet.leader_start == (20.0, 20.0, 0.0)
    assert np.array_equal(sc.fleet.slots(), [[0, -5], [0, -10], [0, 5], [0, 10]])


@pytest.mark.parametrize(
    "edit,key",
    [
        (("[sim]\n", "[sim]\nbogus_key = 1\n"), "sim.bogus_key"),
        (("width_m = 2.0", "width_m = \"wide\""), "vehicle.width_m"),
        (("width_m = 2.0", "width_m = -1.0"), "vehicle.width_m"),
        (("k1 = 1.0", "k1 = true"), "controller.k1"),
        (("leader_start = [20.0, 20.0, 0.0]", "leader_start = [20.0, 20.0]"), "fleet.leader_start"),
        (("control_period_s = 0.02", "control_period_s = 0.03"), "sim"),  # not a multiple: cross-field
        (("slots_y = [-5.0, -10.0, 5.0, 10.0]", "slots_y = [-5.0, -10.0, 5.0]"), "fleet"),
    ],
)
def test_invalid_scenarios_name_file_and_key(tmp_path, edit, key):
    old, new = edit
    assert old in BASE
    path = write(tmp_path, BASE.replace(old, new, 1))
    with pytest.raises(SettingsError) as exc:
        load_scenario(str(path))
    assert str(path) in str(exc.value)
    assert exc.value.key == key or (key and exc.value.key.startswith(key))


def test_unknown_key_exits_2_naming_the_key(tmp_path):
    path = write(tmp_path, BASE.replace("[fleet]\n", "[fleet]\nspeling_mistake = 3\n"))
    proc = subprocess.run([sys.executable, "-m", "fleetctl.cli", "sim", str(path), "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "fleet.speling_mistake" in proc.stderr and str(path) in proc.stderr


def test_bad_toml_and_missing_file_exit_2(tmp_path, capsys):
    assert main(["sim", str(write(tmp_path, "name = [", "broken.toml"))]) == 2
    assert "TOML syntax error" in capsys.readouterr().err
    assert main(["sim", str(tmp_path / "nope.toml")]) == 2
    assert main(["sim", "no-such-builtin"]) == 2


def test_generated_fleet_layout():
    sc = parse_scenario({"name": "g", "fleet": {"leader_start": [0.0, 0.0, 0.0], "vehicles": 6, "spacing_m": 4.0}})
    assert np.array_equal(sc.fleet.slots()[:, 1], [-4, 4, -8, 8, -12])
    assert sc.initial_poses().shape == (6, 3)


def test_library_names_resolve_to_shipped_files_and_paths_to_the_scenario_folder(tmp_path):
    import shutil

    from fleetctl.brains import build_brain
    from fleetctl.core.formations import paper_library_path

    text = (resources.files("fleetctl.scenarios") / "narrowing.toml").read_text()
    shutil.copy(paper_library_path(), tmp_path / "mine.toml")
    for lib in ('"paper"', '"mine.toml"'):
        p = write(tmp_path, text.replace('library = "paper"', f"library = {lib}"), "n.toml")
        assert build_brain(load_scenario(str(p))).lib.spec.vehicles == 5
    p = write(tmp_path, text.replace('library = "paper"', 'library = "nope"'), "n.toml")
    with pytest.raises(SettingsError, match="decision.library"):
        build_brain(load_scenario(str(p)))


def test_builtin_missions_end_within_their_time_limit_at_cruise_speed():
    """A mission whose end the fleet cannot reach in sim.duration_s at its cruise speed can never pass."""
    from fleetctl.core.frenet import Route

    for name in builtin_names():
        sc = load_scenario(name)
        if sc.mission is None:
            continue
        length = Route(np.asarray(sc.mission.waypoints)).total
        assert length / sc.decision.cruise_speed_mps < 0.85 * sc.sim.duration_s, name


def test_a_sub_table_changes_only_the_keys_it_names():
    """[decision.influence] K1 = 1.0 used to reset the tuned B = 20 to the class default 0.55."""
    table = tomllib.loads((resources.files("fleetctl.scenarios") / "narrowing.toml").read_text())
    table["decision"]["influence"] = {"K1": 1.0}
    influence = parse_scenario(table, source="t").decision.influence
    assert (influence.K1, influence.K2, influence.B, influence.B1) == (1.0, 2.0, 20.0, 20.0)
