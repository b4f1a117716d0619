import copy
import itertools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fleetctl.core.formations import (
    FormationLibrary,
    SlotTransition,
    paper_library_path,
    segments_cross,
    step_slots,
    transition_paths,
)
from fleetctl.settings import SettingsError, load_toml

TABLE = load_toml(paper_library_path())
LIB = FormationLibrary.from_table(TABLE, source="paper.toml")


def with_formation(**changes):
    t = copy.deepcopy(TABLE)
    t["formation"][1].update(changes)  # "narrowed"
    return t


def test_paper_library_geometry():
    base = LIB.base
    assert base.name == "line_abreast"
    np.testing.assert_allclose(base.slots()[:, 1], [-5, -10, 5, 10])
    assert base.width(5.0) == pytest.approx(22.0) and base.width(3.0) == pytest.approx(14.0)  # 4 d + e
    assert LIB.get("narrowed").width() == pytest.approx(8.0)
    split = LIB.get("split_3_2")
    assert list(split.leader_of()) == [-1, -1, 1, 0, 0]
    np.testing.assert_allclose(split.vehicle_slots()[2:], [[0, -5], [0, 5], [0, 10]])
    assert split.subfleet_widths() == {"left": 12.0, "right": 7.0}


def test_change_logic_scale_then_reshape_then_restore():
    assert LIB.next_change("line_abreast", 5.0, 40.0).kind == "keep"
    d = LIB.next_change("line_abreast", 5.0, 18.0)
    assert d.kind == "scale" and 3.0 <= d.spacing < 5.0
    d = LIB.next_change("line_abreast", 3.0, 12.0)  # paper Table 2: 12 m road
    assert (d.kind, d.formation) == ("reshape", "narrowed")
    assert LIB.next_change("narrowed", 3.0, 5.0).formation == "column"
    assert LIB.next_change("narrowed", 3.0, 80.0).kind == "restore"
    assert LIB.next_change("line_abreast", 5.0, 80.0, channels=(18.0, 15.0)).kind == "split"
    assert LIB.next_change("line_abreast", 5.0, 80.0, channels=(18.0, 4.0)).kind != "split"
    assert LIB.next_change("split_3_2", 5.0, 80.0).kind == "merge"


def test_widening_has_hysteresis():
    need = LIB.base.width(3.0) + 2 * LIB.spec.width_margin_m
    assert LIB.next_change("narrowed", 3.0, need + 0.1).kind == "keep"
    assert LIB.next_change("narrowed", 3.0, need + LIB.spec.hysteresis_m + 0.1).kind == "restore"


@given(free=st.floats(0.0, 60.0))
def test_widest_fitting_fits(free):
    hit = LIB.widest_fitting(free)
    if hit is None:
        assert free < LIB.get("column").width() + 2 * LIB.spec.width_margin_m
    else:
        f, s = hit
        assert f.width(s) + 2 * LIB.spec.width_margin_m <= free + 1e-9
        assert f.min_spacing <= s <= f.max_spacing


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"ly": [-3.0, -1.5, 3.0]}, "expected 4 slots"),
        ({"ly": [-3.0, -1.0, 3.0, 1.5], "lx": [0.0, -1.0, 0.0, -5.0]}, "closer than min_spacing_m"),
        ({"colour": "red"}, "unknown key"),
        ({"path": "zigzag"}, "must be one of"),
        ({"order": [[2, 2]]}, "order must list"),
        ({"spacing": 2.0}, "min_spacing <= spacing"),
    ],
)
def test_validation_errors_name_the_formation(changes, words):
    with pytest.raises(SettingsError) as exc:
        FormationLibrary.from_table(with_formation(**changes), source="lib.toml")
    msg = str(exc.value)
    assert "formation 'narrowed'" in msg and words in msg and "lib.toml" in msg


def test_split_validation():
    t = copy.deepcopy(TABLE)
    t["formation"][3]["subfleet"][1]["members"] = [2, 3]
    t["formation"][3]["subfleet"][1]["lx"] = [0.0, 0.0]
    t["formation"][3]["subfleet"][1]["ly"] = [-5.0, 5.0]
    with pytest.raises(SettingsError, match="formation 'split_3_2': sub-fleets must hold every vehicle"):
        FormationLibrary.from_table(t)
    t = copy.deepcopy(TABLE)
    t["reshape_order"] = ["line_abreast", "nope"]
    with pytest.raises(SettingsError, match="formation 'nope' is not defined"):
        FormationLibrary.from_table(t)


def execute(tr, dt=0.05, vmax=1.0, steps=5000):
    cur = np.array(tr.start, dtype=float)
    traj = [cur.copy()]
    rates = []
    for _ in range(steps):
        cur, rate, done = step_slots(cur, tr, dt, vmax)
        traj.append(cur.copy())
        rates.append(rate)
        if done:
            break
    return np.array(traj), np.array(rates), done


@pytest.mark.parametrize(
    "a, sa, b, sb",
    [
        ("line_abreast", 5.0, "line_abreast", 3.0),
        ("line_abreast", 3.0, "narrowed", 3.0),
        ("line_abreast", 5.0, "narrowed", 3.0),
        ("narrowed", 3.0, "column", 5.0),
        ("line_abreast", 5.0, "column", 5.0),
        ("narrowed", 3.0, "line_abreast", 5.0),
        ("column", 5.0, "line_abreast", 5.0),
    ],
)
def test_generated_changes_keep_vehicles_apart_and_paths_uncrossed(a, sa, b, sb):
    tr = LIB.transition(a, sa, b, sb)
    traj, rates, done = execute(tr)
    assert done
    np.testing.assert_allclose(traj[-1], tr.target, atol=1e-9)
    # vehicles (leader at the origin) never closer than d_m during the change
    pts = np.concatenate([np.zeros((len(traj), 1, 2)), traj], axis=1)
    d = np.linalg.norm(pts[:, :, None] - pts[:, None], axis=-1)
    iu = np.triu_indices(pts.shape[1], 1)
    assert d[:, iu[0], iu[1]].min() >= LIB.spec.min_spacing_m - 1e-6
    # followers moving in the same stage never have crossing paths
    paths = transition_paths(tr)
    for stage in tr.all_stages():
        for i, j in itertools.combinations(stage, 2):
            for p0, p1 in zip(paths[i][:-1], paths[i][1:]):
                for q0, q1 in zip(paths[j][:-1], paths[j][1:]):
                    if np.allclose(p0, p1) or np.allclose(q0, q1):
                        continue
                    assert not segments_cross(p0, p1, q0, q1)


slot = st.tuples(st.floats(-20, 20), st.floats(-20, 20))
slot_path = st.sampled_from(["straight", "x_then_y", "y_then_x"])


@st.composite
def slot_change(draw, min_size: int, max_size: int):
    """(start, target) slots of a change, the same number of rows."""
    start = draw(st.lists(slot, min_size=min_size, max_size=max_size))
    target = draw(st.lists(slot, min_size=len(start), max_size=len(start)))
    return np.array(start, dtype=float), np.array(target, dtype=float)


@settings(max_examples=60, deadline=None)
@given(change=slot_change(1, 5), path=slot_path, dt=st.floats(0.01, 0.5), vmax=st.floats(0.1, 3.0))
def test_slot_interpolation_rate_limited_and_continuous(change, path, dt, vmax):
    a, b = change
    tr = SlotTransition(start=a, target=b, stages=((0,),) if len(a) > 1 else (), path=path)
    budget = int(np.abs(b - a).sum() / (vmax * dt)) + 10 * len(a)  # stages run one after another
    traj, rates, done = execute(tr, dt=dt, vmax=vmax, steps=budget)
    assert done
    steps = np.linalg.norm(np.diff(traj, axis=0), axis=-1)
    assert steps.max() <= vmax * dt * (1 + 1e-9) + 1e-12  # never a jump
    assert np.linalg.norm(rates, axis=-1).max() <= vmax * (1 + 1e-9) + 1e-12
    np.testing.assert_allclose(np.diff(traj, axis=0), rates * dt, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(change=slot_change(2, 4), path=slot_path, lead_v=st.floats(0.05, 2.0))
def test_a_slot_moves_back_no_faster_than_its_bound(change, path, lead_v):
    """A follower may not reverse: a slot moving back (l_x* decreasing) faster
    than its leader drives on would ask it to.  Bounded, the stage slows as a
    whole along the same paths, still arrives, and an unbounded row is as before."""
    a, b = change
    tr = SlotTransition(start=a, target=b, stages=(), path=path)
    dt, vmax = 0.05, 1.5
    back = np.full(len(a), lead_v)
    cur, done = a.copy(), False
    for _ in range(20000):
        nxt, rate, done = step_slots(cur, tr, dt, vmax, back)
        assert (cur[:, 0] - nxt[:, 0]).max() <= lead_v * dt * (1 + 1e-9) + 1e-12
        assert np.linalg.norm(nxt - cur, axis=-1).max() <= vmax * dt * (1 + 1e-9) + 1e-12
        np.testing.assert_allclose(nxt - cur, rate * dt, atol=1e-9)
        cur = nxt
        if done:
            break
    assert done and np.allclose(cur, b)
    free = step_slots(a, tr, dt, vmax)[0]
    np.testing.assert_allclose(step_slots(a, tr, dt, vmax, np.full(len(a), np.inf))[0], free)
