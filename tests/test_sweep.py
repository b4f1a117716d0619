"""fleetctl sweep: the world generator and the summary.

What must hold whatever the decision layer does: every generated world is a
valid scenario (the checks ``fleetctl sim`` runs), its feasibility flag agrees
with the geometry actually written to the file, the same seed gives the same
worlds, and the summary's counts add up.  Whether the decision layer finishes
the worlds is measured by the sweep (docs/sweep.md), not asserted here.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st

from fleetctl.cli import main
from fleetctl.core.formations import FormationLibrary
from fleetctl.inputs import check_run
from fleetctl.scenario import load_scenario
from fleetctl.montecarlo import map_runs
from fleetctl.sweep import dump_toml, generate_worlds, summarise, world_row, write_worlds
from fleetctl.worlds import WIDTH_M, admits, formation_needs, generate_world, generated_library

SAMPLE = generate_worlds(60, 0)  # the fixed sample


def test_sample_covers_every_class():
    classes = [w.world_class for w in SAMPLE]
    assert {c.road for c in classes} == {"straight", "curved"}
    assert {c.narrowing for c in classes} == {"none", "symmetric", "one-sided"}
    assert {c.channels for c in classes if c.obstacle} == {"both", "one", "none"}
    assert {c.library for c in classes} == {"paper", "line7", "generated"}
    assert {c.feasible for c in classes} == {True, False}
    assert all(3 <= c.vehicles <= 9 and WIDTH_M[0] <= c.width_m <= WIDTH_M[1] for c in classes)
    assert len({c.vehicles for c in classes}) >= 6


def test_every_world_file_passes_the_checks_of_fleetctl_sim(tmp_path):
    paths = write_worlds(SAMPLE, tmp_path)
    for w, path in zip(SAMPLE, paths):
        sc = load_scenario(str(path))
        inputs = check_run(sc)  # the library beside it, the route
        assert sc.vehicle_count == w.world_class.vehicles and sc.vehicle.width_m == w.world_class.width_m
        assert inputs.library.spec.vehicles == w.world_class.vehicles
        assert (w.library_file is None) == (w.world_class.library != "generated")
        assert tomllib.loads(path.read_text()) == w.scenario  # the writer round-trips


def test_same_seed_same_worlds_whatever_the_count():
    again = generate_worlds(10, 0)
    assert [w.scenario for w in again] == [w.scenario for w in SAMPLE[:10]]
    assert generate_world(0, 37).scenario == SAMPLE[37].scenario
    assert generate_world(1, 0).scenario != SAMPLE[0].scenario


def _edge_y(points, x: float) -> float:
    p = np.asarray(points)
    return float(np.interp(x, p[:, 0], p[:, 1]))


def test_feasibility_agrees_with_the_written_geometry():
    """Straight roads: measure the narrow width and the channels from the
    boundary and obstacle points in the scenario, and re-derive the flag."""
    checked = 0
    for w in SAMPLE:
        c = w.world_class
        if c.turn_deg != 0.0:
            continue  # the edges are y(x) only on a road without an arc
        lib = FormationLibrary.from_table(w.library) if w.library else load_scenario_library(c.library)
        need = min(n for _, n in formation_needs(lib))
        right, left = (b["points"] for b in w.scenario["world"]["boundaries"])
        xs = np.linspace(0.0, w.scenario["mission"]["waypoints"][-1][0], 2000)
        widths = np.array([_edge_y(left, x) - _edge_y(right, x) for x in xs])
        ok = True
        if c.narrowing != "none":
            assert widths.min() == pytest.approx(c.narrow_width_m, abs=0.01)
            assert (admits(lib, widths.min()) != "nothing") == (c.narrow_fits != "nothing")
            ok &= widths.min() >= need - 1e-6
        else:
            assert widths.min() == pytest.approx(c.road_width_m, abs=0.01)
        if c.obstacle:
            ob = np.asarray(w.scenario["world"]["obstacles"][0]["points"])
            x_mid = float(ob[:, 0].mean())
            left_ch = _edge_y(left, x_mid) - ob[:, 1].max()
            right_ch = ob[:, 1].min() - _edge_y(right, x_mid)
            assert (left_ch, right_ch) == pytest.approx(c.channels_m, abs=0.01)
            fits = sum(ch >= need - 1e-6 for ch in (left_ch, right_ch))
            assert c.channels == {2: "both", 1: "one", 0: "none"}[fits]
            ok &= fits > 0
        assert c.feasible == ok, (w.name, c)
        if not ok:  # where the first feature no formation passes begins
            s_block = c.blocked_from_s_m
            if c.narrowing != "none" and widths.min() < need - 1e-6:
                assert np.interp(s_block, xs, widths) == pytest.approx(need, abs=0.02)
            else:
                assert s_block == pytest.approx(float(np.asarray(w.scenario["world"]["obstacles"][0]["points"])[:, 0].min()), abs=0.01)
        else:
            assert c.blocked_from_s_m is None
        checked += 1
    assert checked >= 20


def _distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(((points[:, None, :] - a) * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    return np.hypot(*(a + t[..., None] * ab - points[:, None, :]).transpose(2, 0, 1)).min(axis=1)


def test_the_route_keeps_half_a_one_sided_channel_from_its_walls():
    # on the road's middle, the route cut the channel's corners where the left
    # edge bends in and out: 1.18 m from a corner of a 3.15 m channel (seed 1, 0160)
    checked = 0
    for w in SAMPLE:
        c = w.world_class
        if c.narrowing != "one-sided":
            continue
        wp = np.asarray(w.scenario["mission"]["waypoints"])
        dense = np.vstack([np.linspace(p, q, 20) for p, q in zip(wp[:-1], wp[1:])])
        clearance = min(_distance_to_polyline(dense, np.asarray(b["points"])).min() for b in w.scenario["world"]["boundaries"])
        assert clearance >= c.narrow_width_m / 2.0 - 0.05, (w.name, clearance, c.narrow_width_m)  # 5 cm: the sag of chords on a curve
        checked += 1
    assert checked >= 10


def load_scenario_library(name: str) -> FormationLibrary:
    from fleetctl.core.formations import paper_library_path
    from fleetctl.settings import load_toml

    return FormationLibrary.from_table(load_toml(paper_library_path().with_name(f"{name}.toml")))


@given(st.integers(3, 9), st.floats(0.5, 3.0))
def test_generated_library_is_valid_for_any_fleet(vehicles, width):
    lib = FormationLibrary.from_table(generated_library(vehicles, round(width, 1)))
    needs = [n for _, n in formation_needs(lib)]
    assert needs == sorted(needs, reverse=True)  # reshape_order is widest first
    assert lib.get(lib.spec.reshape_order[-1]).kind == "column"


@given(st.dictionaries(st.from_regex(r"[a-z_]{1,8}", fullmatch=True), st.one_of(
    st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=8),
    st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=4),
    st.dictionaries(st.from_regex(r"[a-z]{1,4}", fullmatch=True), st.integers(), max_size=3),
), max_size=6))
def test_toml_writer_round_trips(table):
    assert tomllib.loads(dump_toml(table)) == table


def _fake_metrics(completed: bool, blocked: bool, collisions: int) -> dict:
    return {
        "mission_completed": completed, "blocked": {"t": 1.0, "where": {}, "why": "x"} if blocked else None,
        "collisions": collisions, "collisions_vehicle_vehicle": collisions, "collisions_vehicle_world": 0, "progress": 1.0 if completed else 0.4, "time_to_complete_s": 9.0 if completed else None,
        "sim_time_s": 10.0, "final_formation": "column", "final_max_slot_error_m": 0.1, "min_clearance_m": 1.0,
        "min_vehicle_distance_m": 3.0, "formation_changes": [{"kind": "reshape"}], "wall_time_s": 1.0,
        "final_positions_m": [[0.0, 0.0]],
    }


def test_a_blocked_fleet_is_judged_short_of_the_block_by_its_foremost_front():
    w = next(w for w in SAMPLE if not w.world_class.feasible)
    c, s_block = w.world_class, w.world_class.blocked_from_s_m
    ahead, behind = w.centre.point(np.array([s_block - 3.0, s_block - 9.0]))
    m = _fake_metrics(False, True, 0) | {"final_positions_m": [behind.tolist(), ahead.tolist()]}
    row = world_row(w, m)
    assert row["short_of_block_m"] == pytest.approx(3.0 - c.width_m / 2.0, abs=0.06) and row["blocked_before"]
    past = w.centre.point(np.array([s_block + 0.5]))[0]
    row = world_row(w, m | {"final_positions_m": [behind.tolist(), past.tolist()]})
    assert row["short_of_block_m"] < 0.0 and not row["blocked_before"]
    assert summarise([row], 0)["infeasible_blocked_before"] == 0
    assert world_row(w, _fake_metrics(False, False, 0))["short_of_block_m"] is None  # not blocked: nothing to judge


def test_summary_counts_add_up():
    ends = [(True, False, 0), (False, True, 0), (False, False, 2), (True, False, 1)]
    rows = [world_row(w, _fake_metrics(*e)) for w, e in zip(SAMPLE, ends)]
    s = summarise(rows, 0)
    assert s["worlds"] == 4 and len(s["per_world"]) == 4
    assert s["completed"] == 2 and s["blocked"] == 1 and s["time_limit"] == 1 and s["collisions_total"] == 3
    assert s["feasible"] == sum(w.world_class.feasible for w in SAMPLE[:4])
    assert s["feasible_completed"] + s["infeasible_completed"] == s["completed"]
    for key, groups in s["by_class"].items():
        assert sum(g["worlds"] for g in groups.values()) == 4, key
    # a contact is never as expected; otherwise: completed exactly when feasible
    for r in rows:
        assert r["as_expected"] == (r["collisions"] == 0 and r["completed"] == r["feasible"])


def _square(x):
    return x * x


def test_worker_pool_keeps_order():
    assert map_runs(_square, list(range(7)), workers=2) == [x * x for x in range(7)]  # the sweep's executor


def test_cli_runs_a_world_and_writes_the_summary(tmp_path, capsys):
    # world 0 of seed 0 is an open road: a short run
    assert SAMPLE[0].world_class.narrowing == "none" and not SAMPLE[0].world_class.obstacle
    rc = main(["sweep", "--worlds", "1", "--seed", "0", "--out", str(tmp_path), "--jobs", "1"])
    s = json.loads((tmp_path / "summary.json").read_text())
    row = s["per_world"][0]
    metrics = json.loads((tmp_path / "runs" / "0000.json").read_text())
    assert row["completed"] == metrics["mission_completed"] and row["collisions"] == metrics["collisions"]
    assert s["worlds"] == 1 and s["feasible"] == 1
    assert rc == (0 if s["as_expected"] == 1 else 1)
    assert (tmp_path / "worlds" / "0000.toml").exists()


def test_cli_refuses_bad_counts(tmp_path, capsys):
    assert main(["sweep", "--worlds", "0", "--out", str(tmp_path)]) == 2
    assert "--worlds" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
