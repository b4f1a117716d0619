"""The figures a person reads: decision.png, trajectories.png, comparison.png.

Checked on a real run of the obstruction scenario (split and merge): the
decision figure is four labelled panels with every shape change marked, the
map is zoomed to the fleet's corridor (not the whole world) with footprints
at the start, each change and the end, and ``fleetctl sim --compare`` writes
the comparison with the traditional fleet.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from fleetctl.cli import main
from fleetctl.plot_maps import MAX_STRIPS, corridor_strips, map_figure, marks, track_of
from fleetctl.plots import _pyplot, track_from_files
from fleetctl.plot_decision import decision_figure
from fleetctl.sweep import generate_worlds, write_worlds


@functools.cache
def _obstruction():
    from fleetctl.missions import mission_monitor
    from fleetctl.runner import simulate
    from fleetctl.scenario import load_scenario

    sc = load_scenario("obstruction")
    return simulate(sc, 0, until=mission_monitor(sc))


@pytest.mark.slow
def test_decision_figure_is_four_labelled_panels_with_the_changes_marked():
    plt = _pyplot()
    result = _obstruction()
    fig = decision_figure(plt, result)
    panels = [ax for ax in fig.axes if ax.get_title(loc="left")]
    assert [ax.get_title(loc="left").split(" ")[0] for ax in panels] == ["influence", "speeds", "free", "formation"]
    assert all(ax.get_ylabel() for ax in panels)
    factors = panels[0]
    labels = factors.get_legend().get_texts() if factors.get_legend() else []
    assert any(t.get_text().startswith("alpha_m = ") for t in labels)
    shape_changes = [c for c in result.changes if c.kind != "scale"]
    assert {c.kind for c in shape_changes} == {"split", "merge"}
    named = [t.get_text() for t in factors.texts if "\n" in t.get_text()]
    assert sorted(n.split("\n")[0] for n in named) == sorted(c.kind for c in shape_changes)
    width, height = fig.get_size_inches() * 110
    assert height < 1200 and width < 1500  # a page, not a 3872 px column of panels
    plt.close(fig)


@pytest.mark.slow
def test_map_is_zoomed_to_the_corridor_with_footprints_at_each_change():
    plt = _pyplot()
    result = _obstruction()
    track = track_of(result, "run")
    fig = map_figure(plt, [track], result.scenario, "t")
    axes = fig.axes
    assert len(axes) >= 2  # a 300 m x 30 m corridor is cut into strips
    xy = result.pose[..., :2].reshape(-1, 2)
    xs = sorted(ax.get_xlim() for ax in axes)
    assert xs[0][0] <= xy[:, 0].min() and xs[-1][1] >= xy[:, 0].max()  # the strips cover the run
    world_y = np.concatenate([np.asarray(b.points)[:, 1] for b in result.scenario.world.boundaries])
    for ax in axes:
        lo, hi = ax.get_ylim()
        assert hi - lo < 0.6 * (world_y.max() - world_y.min())  # not the whole 80 m road
    m = marks(track)
    # the scale 20 s after the merge (walls receding) is a change of its own; changes closer than MARK_MIN_GAP_S share one mark
    assert [label.split(" ")[0] for _, label in m] == ["start", "split", "merge", "scale", "end"]
    n = result.pose.shape[1]
    from matplotlib.patches import Circle

    discs = sum(isinstance(p, Circle) for ax in axes for p in ax.patches)
    assert discs == len(m) * n * len(axes)  # every footprint on every strip (clipped where outside)
    plt.close(fig)


def test_strips_follow_the_longer_side():
    from fleetctl.plot_maps import Track

    t = np.arange(3.0)
    long_x = Track("a", t, np.array([[[0, 0, 0]], [[150, 1, 0]], [[300, 2, 0]]], dtype=float), [0], [], [])
    assert len(corridor_strips([long_x], pad=5.0)) == MAX_STRIPS  # 310 m x 12 m: as many as allowed
    square = Track("b", t, np.array([[[0, 0, 0]], [[30, 30, 0]], [[60, 60, 0]]], dtype=float), [0], [], [])
    assert len(corridor_strips([square], pad=5.0)) == 1


def test_sim_compare_writes_the_comparison_from_the_run_it_wrote(tmp_path, capsys):
    world = generate_worlds(1, 0)[0]  # an open road, a short run
    path = write_worlds([world], tmp_path)[0]
    out = tmp_path / "out"
    rc = main(["sim", str(path), "--out", str(out), "--compare"])
    metrics = json.loads((out / "metrics.json").read_text())
    assert rc == (0 if metrics["passed"] else 1)
    for png in ("comparison.png", "decision.png", "trajectories.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    track = track_from_files(out / "trajectory.csv", metrics, "x")
    assert track.pose.shape[1] == world.world_class.vehicles and track.t[-1] == pytest.approx(metrics["sim_time_s"])


def test_compare_refuses_a_scripted_scenario(tmp_path, capsys):
    assert main(["sim", "formation-keeping", "--out", str(tmp_path / "o"), "--compare"]) == 2
    assert "--compare" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_changes_closer_than_the_mark_gap_share_one_mark():
    from fleetctl.plot_maps import MARK_MIN_GAP_S, Track, marks

    t = np.arange(0.0, 60.0, 0.05)
    changes = [{"t": 10.0, "kind": "merge", "formation": "a"}, {"t": 10.05, "kind": "scale", "formation": "a"},
               {"t": 10.0 + MARK_MIN_GAP_S, "kind": "scale", "formation": "a"}, {"t": 58.0, "kind": "restore", "formation": "b"}]
    m = marks(Track("x", t, np.zeros((len(t), 2, 3)), [0], changes, []))
    assert [label for _, label in m] == ["start", "merge a", "scale a", "restore b"]  # no "end" 2 s after the last mark
    assert m[1][0] == int(np.searchsorted(t, 10.0))
