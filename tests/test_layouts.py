"""Road layouts beyond the paper's: does the decision layer generalise?

Each layout in tests/data/layouts/ runs once with the decision layer and once
as the paper's "traditional" fleet.  The decision layer must get through
without a contact and with the formation changes the layout calls for; the
traditional fleet must not (otherwise the layout tests nothing).  The
seven-vehicle layout uses fleetctl/formations/line7.toml, whose transitions
are checked here too.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from pathlib import Path

import numpy as np
import pytest

from fleetctl.core.formations import FormationLibrary, segments_cross, step_slots, transition_paths
from fleetctl.metrics import compute_metrics
from fleetctl.missions import mission_monitor
from fleetctl.runner import run_once, simulate
from fleetctl.scenario import load_scenario
from fleetctl.settings import load_toml

REPO = Path(__file__).resolve().parents[1]
LAYOUTS = REPO / "tests" / "data" / "layouts"
LINE7 = REPO / "fleetctl" / "formations" / "line7.toml"
NARROWINGS = ["asymmetric-narrowing", "curved-road", "seven-vehicle-narrowing"]
OBSTACLES = ["off-centre-obstacle", "wide-block"]
SHAPE_CHANGES = ("reshape", "restore", "split", "merge")
OWN_RUNS = ["one-channel-fits", "none-fits", "column-only", "small-robots", "wide-channel-whole"]  # layouts whose tests read the trajectories


@functools.cache
def _run(name: str, baseline: str | None = None):
    """(SimResult, metrics) of one seed-0 run, as fleetctl.runner.run_once makes them."""
    sc = load_scenario(str(LAYOUTS / f"{name}.toml"))
    result = simulate(sc, 0, baseline, until=mission_monitor(sc))  # stops at completion, as run_once does
    return result, compute_metrics(result)


@functools.cache
def _metrics(name: str, baseline: str | None = None) -> dict:
    if name in OBSTACLES + OWN_RUNS and baseline is None:
        return _run(name)[1]  # the side test needs the trajectories: one run serves both
    return run_once(load_scenario(str(LAYOUTS / f"{name}.toml")), 0, None, plots=False, baseline=baseline)


def _kinds(metrics: dict) -> list[str]:
    return [c["kind"] for c in metrics["formation_changes"]]


def _summary(metrics: dict) -> str:
    keys = ("passed", "mission_completed", "progress", "final_formation", "final_max_slot_error_m", "blocked", "collisions", "min_clearance_m", "min_vehicle_distance_m")
    changes = [(c["t"], c["kind"], c["formation"]) for c in metrics["formation_changes"]]
    return f"{ {k: metrics[k] for k in keys} } changes={changes} events={metrics.get('events', [])[:4]}"


# ------------------------------------------------------------- the runs
@pytest.mark.slow
@pytest.mark.parametrize("name", NARROWINGS + OBSTACLES)
def test_layout_passes_without_contact(name):
    m = _metrics(name)
    assert m["passed"] and m["mission_completed"], _summary(m)
    assert m["collisions"] == 0, _summary(m)
    assert m["final_formation"] == "line_abreast" and m["final_max_slot_error_m"] <= 0.5, _summary(m)
    assert m["min_clearance_m"] is not None and m["min_clearance_m"] >= 0.5, _summary(m)


@pytest.mark.slow
@pytest.mark.parametrize("name", NARROWINGS)
def test_narrowing_scales_reshapes_and_restores(name):
    m = _metrics(name)
    kinds = _kinds(m)
    assert m["min_vehicle_distance_m"] >= 2.5, _summary(m)
    assert "reshape" in kinds and "scale" in kinds[: kinds.index("reshape")], _summary(m)
    shapes = [k for k in kinds if k in SHAPE_CHANGES]
    assert shapes and shapes[-1] == "restore", _summary(m)


@pytest.mark.slow
@pytest.mark.parametrize("name", OBSTACLES)
def test_obstacle_splits_passes_on_both_sides_and_merges(name):
    result, m = _run(name)
    kinds = _kinds(m)
    assert "split" in kinds and "merge" in kinds[kinds.index("split") :], _summary(m)
    shapes = [k for k in kinds if k in SHAPE_CHANGES]
    assert shapes[-1] in ("merge", "restore"), _summary(m)
    # the two sub-fleet leaders: vehicle 0 and the follower promoted at the split
    split = int(np.flatnonzero((result.leader_of < 0).sum(axis=1) >= 2)[0])
    sub_leaders = [int(i) for i in np.flatnonzero(result.leader_of[split] < 0)]
    assert len(sub_leaders) == 2 and 0 in sub_leaders
    ob = np.asarray(result.scenario.world.obstacles[0].points, dtype=float)
    x_mid = 0.5 * (ob[:, 0].min() + ob[:, 0].max())
    sides = {}
    for v in sub_leaders:
        xy = result.pose[split:, v, :2]
        k = int(np.flatnonzero(xy[:, 0] >= x_mid)[0])  # where it is abeam the obstacle's middle
        y = xy[k, 1]
        sides[v] = "left" if y > ob[:, 1].max() else "right" if y < ob[:, 1].min() else f"through the obstacle (y = {y:.2f})"
    assert sorted(sides.values()) == ["left", "right"], f"{sides} {_summary(m)}"


@pytest.mark.slow
@pytest.mark.parametrize("name", NARROWINGS + OBSTACLES)
def test_traditional_fleet_does_not_get_through(name):
    """The paper's comparison fleet hits the narrowing or the obstacle: it is in
    the narrow part within 130 s on every layout, so the run stops there."""
    sc = load_scenario(str(LAYOUTS / f"{name}.toml"))
    sc = dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, duration_s=min(sc.sim.duration_s, 130.0)))
    m = run_once(sc, 0, None, plots=False, baseline="traditional")
    assert not m["passed"] and m["collisions"] > 0, _summary(m)


# ----------------------------------------------------- the 7-vehicle library
def _line7() -> FormationLibrary:
    return FormationLibrary.from_table(load_toml(LINE7), source=str(LINE7))


def _crossings(tr) -> list[tuple[int, int]]:
    paths = transition_paths(tr)
    out = []
    for i, j in itertools.combinations(range(len(paths)), 2):
        for a, b in itertools.product(range(len(paths[i]) - 1), range(len(paths[j]) - 1)):
            if segments_cross(paths[i][a], paths[i][a + 1], paths[j][b], paths[j][b + 1]):
                out.append((i + 1, j + 1))
    return sorted(set(out))


def _min_gap(slots: np.ndarray) -> float:
    pts = np.vstack([[0.0, 0.0], slots])
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    return float(d[np.triu_indices(len(pts), 1)].min())


def _closest_approach(tr, speed: float = 1.0, dt: float = 0.1) -> float:
    """Smallest distance between any two slots (leader at the origin included) along a staged transition."""
    cur, best = np.array(tr.start, dtype=float), np.inf
    for _ in range(200_000):
        best = min(best, _min_gap(cur))
        cur, _, done = step_slots(cur, tr, dt, speed)
        if done:
            return min(best, _min_gap(cur))
    raise AssertionError("transition never finished")


def test_line7_library_loads_for_seven_vehicles():
    lib = _line7()
    assert lib.spec.vehicles == 7
    assert lib.base.width() == pytest.approx(32.0)
    assert lib.get("narrowed").width(3.0) == pytest.approx(8.0)
    split = lib.get("split_4_3")
    assert sorted(split.leader_of().tolist()) == [-1, -1, 0, 0, 0, 1, 1]
    # fits the Table 3 channels (18 / 15 m) either way round at the nominal spacing
    assert lib.split_fitting(18.0, 15.0) is not None and lib.split_fitting(15.0, 18.0) is not None


SPACINGS = [(a, b) for a in (3.0, 4.0, 5.0) for b in (3.0, 4.0, 5.0)]


@pytest.mark.parametrize("shape", ["narrowed", "column"])
def test_line7_paths_between_base_and_shape_never_cross(shape):
    lib = _line7()
    for s_base, s_shape in SPACINGS:
        for tr in (lib.transition("line_abreast", s_base, shape, s_shape), lib.transition(shape, s_shape, "line_abreast", s_base)):
            assert _crossings(tr) == [], (s_base, s_shape)
            assert _closest_approach(tr) >= lib.spec.min_spacing_m - 1e-6, (s_base, s_shape)


def test_line7_narrowed_to_column_keeps_min_spacing():
    # two columns into one: the paths do cross as lines (they do in paper.toml
    # too); the staging keeps the followers apart in time
    lib = _line7()
    for s_a, s_b in SPACINGS:
        for tr in (lib.transition("narrowed", s_a, "column", s_b), lib.transition("column", s_b, "narrowed", s_a)):
            assert _closest_approach(tr) >= lib.spec.min_spacing_m - 1e-6, (s_a, s_b)


# ------------------------------------------- the rules of any layout / size
def _obstacle_x(result) -> tuple[float, float]:
    xs = np.concatenate([np.asarray(o.points, dtype=float)[:, 0] for o in result.scenario.world.obstacles])
    return float(xs.min()), float(xs.max())


@pytest.mark.slow
def test_one_channel_fits_the_whole_fleet_takes_it_without_splitting():
    """The left channel (2.6 m) admits nothing: no split; the fleet reshapes and
    takes the right one (14 m) whole, then restores."""
    result, m = _run("one-channel-fits")
    kinds = _kinds(m)
    assert "split" not in kinds and "reshape" in kinds and "restore" in kinds, _summary(m)
    assert m["passed"] and m["collisions"] == 0, _summary(m)
    assert m["final_formation"] == "line_abreast" and m["final_max_slot_error_m"] <= 0.5, _summary(m)
    x0, x1 = _obstacle_x(result)
    abeam = (result.pose[:, :, 0] > x0) & (result.pose[:, :, 0] < x1)
    assert abeam.any() and (result.pose[:, :, 1][abeam] < 14.0).all(), "a vehicle passed the block on the left"


@pytest.mark.slow
def test_a_fleet_that_fits_one_channel_whole_passes_it_unsplit():
    """Both channels fit the split, but the line abreast fits the 26 m left one as
    it is: no split, every vehicle passes the block on the left (split, a column
    beside a channel it fitted sent half the fleet across the road: sweep seed 1, 0026)."""
    result, m = _run("wide-channel-whole")
    assert "split" not in _kinds(m), _summary(m)
    assert m["passed"] and m["collisions"] == 0 and m["final_formation"] == "line_abreast", _summary(m)
    x0, x1 = _obstacle_x(result)
    abeam = (result.pose[:, :, 0] > x0) & (result.pose[:, :, 0] < x1)
    assert abeam.any() and (result.pose[:, :, 1][abeam] > 54.0).all(), "a vehicle passed the block on the right"


@pytest.mark.slow
def test_none_fits_the_fleet_stops_before_the_block_and_says_why():
    result, m = _run("none-fits")
    assert not m["mission_completed"] and m["collisions"] == 0, _summary(m)
    blocked = m["blocked"]
    assert blocked is not None and "no passage fits" in blocked["why"], _summary(m)
    assert blocked["where"]["widest_passage_m"] < blocked["where"]["needs_m"], blocked
    x0, _ = _obstacle_x(result)
    front = result.pose[:, :, 0].max() + result.scenario.vehicle.bounding_radius_m
    assert front < x0 - 1.0, f"the fleet's front reached x = {front:.2f}, the block starts at {x0}"
    assert "blocked" in _kinds(m)


@pytest.mark.slow
def test_column_only_channel_passes_at_speed_without_weaving():
    """A 4 m channel (a column with 1 m a side) for 80 m: the paper's slowdown
    is for squeezing, so the column keeps at least half its cruise speed and
    a steady heading."""
    result, m = _run("column-only")
    assert m["passed"] and m["collisions"] == 0 and m["final_formation"] == "line_abreast", _summary(m)
    assert m["final_max_slot_error_m"] <= 0.5, _summary(m)
    inside = (result.pose[:, 0, 0] > 115.0) & (result.pose[:, 0, 0] < 185.0)
    assert inside.any() and set(np.asarray(result.formation)[inside]) == {"column"}
    cruise = result.scenario.decision.cruise_speed_mps
    assert result.v[inside, 0].min() >= 0.5 * cruise, f"min speed in the channel {result.v[inside, 0].min():.2f} m/s"
    heading = result.pose[inside, 0, 2]
    assert heading.std() < 0.02 and np.abs(heading).max() < 0.05, f"weaving: heading std {heading.std():.4f} rad"


@pytest.mark.slow
def test_small_robots_pass_a_1_m_doorway_with_derived_lengths():
    """0.6 m robots, a 1.1-1.5 m spacing library, a 1 m doorway; the scenario
    names no [decision.*] sub-table, so every length is derived."""
    table = load_toml(LAYOUTS / "small-robots.toml")
    assert set(table["decision"]) <= {"cruise_speed_mps", "library"}
    result, m = _run("small-robots")
    assert m["passed"] and m["collisions"] == 0, _summary(m)
    assert m["final_formation"] == "line_abreast" and m["final_max_slot_error_m"] <= 0.5, _summary(m)
    assert "reshape" in _kinds(m) and "restore" in _kinds(m)
    x0, x1 = _obstacle_x(result)
    through = (result.pose[:, :, 0] > x0) & (result.pose[:, :, 0] < x1)
    assert through[:, 1:].any(axis=0).all(), "every follower went through the doorway"


@pytest.mark.slow
def test_the_fleet_stops_at_the_mission_end_and_stays_complete():
    """Past its last waypoint a leader would follow whatever road it sees, off the mission's map:
    it stops at the end, and the fleet stands there in its base formation."""
    name = "one-channel-fits"
    done = _run(name)[1]["time_to_complete_s"]
    sc = load_scenario(str(LAYOUTS / f"{name}.toml"))
    res = simulate(sc, 0, until=lambda t, *_: t >= done + 20.0)
    mon = mission_monitor(sc)
    route, tol = mon.end.route, mon.tolerance_m
    after = np.flatnonzero(res.t >= done)
    s_end = np.array([route.project_point(*res.pose[k, 0, :2])[0] for k in after])
    assert np.all(s_end >= route.total - tol) and np.all(s_end <= route.total + 0.1), (s_end.min(), s_end.max(), route.total)
    assert abs(res.v[-1, 0]) < 0.02 and np.abs(res.v[-1]).max() < 0.05  # the whole fleet stands
    followers = res.leader_of[-1] >= 0
    err = np.hypot(res.target_slots[-1, followers, 0] - res.lx[-1, followers], res.target_slots[-1, followers, 1] - res.ly[-1, followers])
    assert res.formation[-1] == "line_abreast" and err.max() <= tol, err
