"""ScriptedRoute.command in plain floats against the array formula it replaced:
the same (v, w) to the bit (a run's numbers may not change with it)."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from fleetctl.core.route import ScriptedRoute

SEGMENTS = [(20.0, 1.0, 0.0), (25.0, 0.8, 0.04), (5.0, 1.0, 0.0), (25.0, 0.8, -0.04), (25.0, 1.0, 0.0)]


def _array_command(segments, blend_s: float, v0: float, t: float) -> tuple[float, float]:
    starts = np.cumsum([0.0] + [s[0] for s in segments])[:-1]
    values = np.array([(s[1], s[2]) for s in segments], dtype=float)
    i = int(np.searchsorted(starts, t, side="right")) - 1
    if i < 0:
        return v0, 0.0
    prev = np.array([v0, 0.0]) if i == 0 else values[i - 1]
    cur = values[i]
    since = t - starts[i]
    if blend_s > 0.0 and since < blend_s:
        v, w = prev + (cur - prev) * (0.5 - 0.5 * np.cos(np.pi * since / blend_s))
        return float(v), float(w)
    return float(cur[0]), float(cur[1])


@given(st.floats(-5.0, 120.0), st.sampled_from([0.0, 0.5, 3.0]), st.floats(0.0, 2.0))
def test_command_is_the_array_formula_to_the_bit(t, blend_s, v0):
    route = ScriptedRoute(SEGMENTS, blend_s, v0, np.array([[0.0, -5.0]]))
    assert route.command(t) == _array_command(SEGMENTS, blend_s, v0, t)


def test_a_route_without_segments_holds_the_start_speed():
    assert ScriptedRoute([], 3.0, 1.5, np.zeros((1, 2))).command(10.0) == (1.5, 0.0)
