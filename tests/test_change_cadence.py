"""No formation change is taken back at once: eq. 31 is judged on the factors
of the formation the fleet changes to (DecisionBrain._eq31_in), so a widening,
a reshape, a restore or a merge is not followed 50 ms later by the scale that
eq. 31 would have asked for in the first place."""

from __future__ import annotations

import pytest

from fleetctl.metrics import compute_metrics
from fleetctl.missions import mission_monitor
from fleetctl.runner import simulate
from fleetctl.scenario import load_scenario

MIN_GAP_S = 0.5  # two changes of the unsplit fleet this close: the second undid part of the first


@pytest.mark.parametrize("name", ["narrowing", "obstruction"])
def test_no_change_is_followed_at_once_by_another(name):
    sc = load_scenario(name)
    m = compute_metrics(simulate(sc, 0, until=mission_monitor(sc)))
    assert m["mission_completed"] and m["collisions"] == 0
    changes = [c for c in m["formation_changes"] if c["kind"] not in ("promote", "blocked")]
    close = [(a["t"], a["kind"], b["t"], b["kind"]) for a, b in zip(changes, changes[1:]) if b["t"] - a["t"] < MIN_GAP_S]
    assert not close, close
