"""Lockstep simulation: determinism, the metrics contract and the CLI end to end."""

import csv
import json
from importlib import resources

import pytest

from fleetctl.cli import main
from fleetctl.runner import run_once
from fleetctl.scenario import Scenario, load_scenario, parse_scenario
from fleetctl.settings import from_table, load_toml

METRIC_KEYS = {
    "scenario", "seed", "sim_time_s", "wall_time_s", "passed", "collisions", "min_vehicle_distance_m",
    "min_clearance_m", "formation_rms_error_m", "formation_max_error_m", "settling_time_s", "formation_changes", "events",
    "mission_completed", "time_to_complete_s", "progress", "final_formation", "final_max_slot_error_m", "blocked",
    "transition_max_error_m",
}


def short(name, duration, **sim):
    table = load_toml(resources.files("fleetctl.scenarios") / f"{name}.toml")
    table["sim"]["duration_s"] = duration
    table["sim"].update(sim)
    return parse_scenario(table, source=name)


def test_same_seed_same_metrics_to_the_last_digit():
    sc = short("formation-keeping-realistic", 20.0)
    a, b = run_once(sc, 7, None, plots=False), run_once(sc, 7, None, plots=False)
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a == b
    c = run_once(sc, 8, None, plots=False)
    c.pop("wall_time_s")
    assert c["formation_rms_error_m"] != a["formation_rms_error_m"]  # the seed matters (pose noise)


def test_cli_writes_metrics_csv_and_plots(tmp_path):
    text = (resources.files("fleetctl.scenarios") / "formation-keeping.toml").read_text().replace("duration_s = 100.0", "duration_s = 12.0")
    path = tmp_path / "short.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert main(["sim", str(path), "--out", str(out), "--seed", "3"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert METRIC_KEYS <= set(metrics)
    assert metrics["seed"] == 3 and metrics["sim_time_s"] == pytest.approx(12.0)
    assert metrics["passed"] is True and metrics["collisions"] == 0 and metrics["formation_changes"] == []
    with (out / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert rows[0].keys() >= {"time", "vehicle", "x", "y", "theta", "v", "w", "l_x", "l_y", "e_theta", "slot_x", "slot_y"}
    assert len(rows) == 5 * (int(round(12.0 / 0.02)) + 1)
    for png in ("trajectories.png", "lx.png", "ly.png", "e_theta.png", "v_leader.png", "v_followers.png", "w_leader.png", "w_followers.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_collisions_are_counted_as_events_not_ticks():
    # two followers given the same slot drive into each other and stay in contact; parse_scenario
    # refuses such a fleet, so the table is built without its physical checks
    sc = from_table(Scenario, {
        "name": "crash", "sim": {"duration_s": 20.0, "physics_dt_s": 0.02, "control_period_s": 0.02},
        "fleet": {"leader_start": [0.0, 0.0, 0.0], "leader_speed_mps": 1.0, "slots_x": [0.0, 0.0], "slots_y": [-5.0, -5.0],
                  "follower_starts": [[-3.0, -12.0, 0.0], [-3.0, 2.0, 0.0]]},
        "route": {"segments": [{"duration_s": 20.0, "v_mps": 1.0}]},
    })
    m = run_once(sc, 0, None, plots=False)
    assert m["passed"] is False
    assert 1 <= m["collisions"] <= 3  # one contact event, maybe a bounce or two, never one per tick
    assert m["min_vehicle_distance_m"] < 2.0
    assert any(e["kind"] == "collision" for e in m["events"])


def test_world_clearance_and_contact():
    wall = {"boundaries": [{"points": [[-10.0, -3.0], [100.0, -3.0]]}]}
    table = {
        "name": "wall", "sim": {"duration_s": 10.0, "physics_dt_s": 0.02, "control_period_s": 0.02}, "world": wall,
        "fleet": {"leader_start": [0.0, 0.0, 0.0], "leader_speed_mps": 1.0, "slots_x": [0.0], "slots_y": [-5.0],
                  "follower_starts": [[-2.0, 3.0, 0.0]]},
        "route": {"segments": [{"duration_s": 10.0, "v_mps": 1.0}]},
    }
    m = run_once(parse_scenario(table), 0, None, plots=False)  # the follower's slot is beyond the wall
    assert m["collisions"] >= 1 and m["min_clearance_m"] <= 0.0
    table["fleet"]["slots_y"] = [5.0]
    del table["fleet"]["follower_starts"]
    m = run_once(parse_scenario(table), 0, None, plots=False)
    assert m["collisions"] == 0 and m["min_clearance_m"] == pytest.approx(2.0, abs=0.05)  # leader: 3 m - 1 m radius
    table["vehicle"] = {"length_m": 4.0}
    m = run_once(parse_scenario(table), 0, None, plots=False)
    assert m["min_clearance_m"] == pytest.approx(2.0, abs=0.05)  # rectangle, heading along the wall: half-width 1 m


@pytest.mark.slow
def test_formation_keeping_meets_the_paper_thresholds():
    m = run_once(load_scenario("formation-keeping"), 0, None, plots=False)
    assert m["collisions"] == 0 and m["passed"] and m["mission_completed"]
    assert m["time_to_complete_s"] == pytest.approx(100.0) and m["final_max_slot_error_m"] <= 0.5
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 20.0
    assert m["formation_rms_error_m"] <= 0.01


@pytest.mark.slow
def test_realistic_needs_and_gets_latency_compensation():
    import dataclasses

    sc = load_scenario("formation-keeping-realistic")
    on = run_once(sc, 0, None, plots=False)
    off = run_once(dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, latency_compensation=False)), 0, None, plots=False)
    assert on["collisions"] == 0 and on["passed"] and on["formation_rms_error_m"] <= 0.05
    assert off["formation_rms_error_m"] > 2.5 * on["formation_rms_error_m"]
