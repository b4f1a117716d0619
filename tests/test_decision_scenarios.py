"""The decision layer on the paper's two terrains (§3.2, §3.3), against the
Done-when thresholds, and the traditional baseline that must fail."""

import numpy as np
import pytest

from fleetctl.metrics import compute_metrics
from fleetctl.missions import mission_monitor
from fleetctl.runner import run_once, simulate
from fleetctl.scenario import load_scenario


def run(name, seed=0):
    """One run that stops when the mission monitor says the mission is complete."""
    sc = load_scenario(name)
    res = simulate(sc, seed, until=mission_monitor(sc))
    return res, compute_metrics(res)


def assert_completed(res, m):
    """Finished: in the base formation at nominal spacing, every follower within 0.5 m, run stopped there."""
    assert m["passed"] and m["mission_completed"] and m["collisions"] == 0, {k: m[k] for k in ("progress", "final_formation", "final_max_slot_error_m", "blocked")}
    assert m["final_formation"] == "line_abreast" and m["final_max_slot_error_m"] <= 0.5
    assert m["progress"] == 1.0 and m["blocked"] is None
    assert m["sim_time_s"] == pytest.approx(m["time_to_complete_s"]) and m["time_to_complete_s"] < res.scenario.sim.duration_s


def kinds(m):
    return [c["kind"] for c in m["formation_changes"]]


@pytest.fixture(scope="module")
def narrowing():
    return run("narrowing")


@pytest.fixture(scope="module")
def obstruction():
    return run("obstruction")


@pytest.mark.slow
def test_narrowing_passes_safely_with_scale_reshape_restore(narrowing):
    res, m = narrowing
    assert_completed(res, m)
    assert m["min_clearance_m"] >= 0.5 and m["min_vehicle_distance_m"] >= 2.5
    k = kinds(m)
    assert "scale" in k and "reshape" in k and k.index("scale") < k.index("reshape")
    shape_changes = [x for x in k if x != "scale"]
    assert shape_changes[-1] == "restore"
    assert m["leader_lateral_oscillation_m"] is not None and m["leader_lateral_oscillation_m"] <= 0.2
    # the reshape is the paper's Table 2 formation, reached before the narrow section (x >= 130)
    reshape = next(c for c in m["formation_changes"] if c["kind"] == "reshape")
    assert reshape["formation"] == "narrowed"
    k_reshape = int(np.searchsorted(res.t, reshape["t"]))
    assert res.pose[k_reshape, 0, 0] < 130.0
    # every change reports the factor values that triggered it
    assert all("alpha_l" in c["factors"] and "alpha_r" in c["factors"] for c in m["formation_changes"] if c["kind"] != "restore" or c["factors"])


@pytest.mark.slow
def test_narrowing_slots_change_smoothly(narrowing):
    res, _ = narrowing
    dt = res.t[1] - res.t[0]
    step = np.abs(np.diff(res.slots, axis=0)).max()
    assert step <= 1.0 * dt * 1.0001 + 1e-9  # slot speed limit 1 m/s: slots never jump


@pytest.mark.slow
def test_obstruction_splits_through_both_channels_and_merges(obstruction):
    res, m = obstruction
    assert_completed(res, m)
    assert m["min_clearance_m"] >= 0.5
    k = kinds(m)
    assert "split" in k and "merge" in k and k.index("split") < k.index("merge")
    # the merge waits until the sub-fleets are side by side again: sub-leaders within 2 spacings along the road
    merge = next(c for c in m["formation_changes"] if c["kind"] == "merge")
    k_merge = int(np.searchsorted(res.t, merge["t"]))
    assert abs(res.pose[k_merge, 0, 0] - res.pose[k_merge, 1, 0]) <= 10.0
    assert res.pose[k_merge, 1, 0] > 190.0  # both past the obstacle (x 150..190)
    # the lagging sub-fleet closed the gap at a bounded speed: cruise + catch_up_mps at most
    split = res.leader_of[:, 1] == -1
    d = res.scenario.decision
    assert split.any() and res.v[split, 1].max() <= d.cruise_speed_mps + d.catch_up_mps + 0.02
    # while passing the obstacle (x 150..190, y 33.5..43.5) the two sub-leaders are on different sides
    beside = (res.pose[:, 0, 0] > 155.0) & (res.pose[:, 0, 0] < 185.0)
    assert beside.any()
    assert np.all(res.pose[beside, 0, 1] > 43.5)  # leader 0 and its sub-fleet: left channel
    k1 = (res.pose[:, 1, 0] > 155.0) & (res.pose[:, 1, 0] < 185.0)
    assert k1.any() and np.all(res.pose[k1, 1, 1] < 33.5)  # promoted leader 1: right channel
    assert np.all(res.leader_of[beside, 1] == -1) and np.all(res.leader_of[beside, 2] == 1)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["narrowing", "obstruction"])
def test_traditional_baseline_collides(name):
    m = run_once(load_scenario(name), 0, None, plots=False, baseline="traditional")
    assert not m["passed"] and m["collisions"] > 0 and m["formation_changes"] == []


@pytest.mark.slow
def test_monte_carlo_summary(tmp_path):
    from fleetctl.montecarlo import run_many

    summary = run_many(load_scenario("narrowing"), 10, 2, tmp_path, jobs=2)
    assert summary["runs"] == 2 and len(summary["per_run"]) == 2
    assert [r["seed"] for r in summary["per_run"]] == [10, 11]
    assert summary["pass_rate"] == 1.0 and summary["collisions_total"] == 0
    assert (tmp_path / "summary.json").exists()
    # different seeds, different noise: the runs are not copies of each other
    a, b = summary["per_run"]
    assert a["formation_rms_error_m"] != b["formation_rms_error_m"]
