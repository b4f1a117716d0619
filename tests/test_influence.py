import math

from hypothesis import given, strategies as st

from fleetctl.core import influence as inf

S = inf.InfluenceSettings()
pos = st.floats(0.01, 100.0)


@given(l=pos, l0=pos)
def test_lateral_factor_zero_beyond_l0(l, l0):
    if l >= l0:
        assert inf.lateral_factor(l, l0, 1.0) == 0.0
        assert inf.forward_factor(10.0, l, l0, 2.0) == 0.0
    else:
        assert inf.lateral_factor(l, l0, 1.0) > 0.0
        assert inf.forward_factor(10.0, l, l0, 2.0) < 0.0


@given(a=pos, b=pos, l0=pos)
def test_lateral_factor_monotone_inside(a, b, l0):
    lo, hi = sorted((a, b))
    assert inf.lateral_factor(lo, l0, 1.0) >= inf.lateral_factor(hi, l0, 1.0)


def test_no_boundary_no_influence():
    assert inf.lateral_factor(math.inf, 16.0, 1.0) == 0.0
    assert inf.lateral_factor(math.nan, 16.0, 1.0) == 0.0


@given(al=st.floats(0, 10), ar=st.floats(0, 10), rule=st.sampled_from(["sum", "max", "printed"]), C=st.floats(0, 50))
def test_spacing_never_below_minimum(al, ar, rule, C):
    d = inf.dynamic_spacing(5.0, al, ar, C, 3.0, rule)
    assert 3.0 <= d <= 5.0


def test_symmetric_narrowing_shrinks_spacing_unlike_printed_form():
    assert inf.dynamic_spacing(5.0, 0.2, 0.2, 4.0, 3.0, "printed") == 5.0
    assert inf.dynamic_spacing(5.0, 0.2, 0.2, 4.0, 3.0, "sum") < 5.0


@given(dm=st.floats(1.0, 5.0), e=st.floats(0.5, 3.0), extra=st.floats(0.1, 5.0))
def test_alpha_m_consistent_with_minimum_width(dm, e, extra):
    d0 = dm + extra
    l0 = inf.influence_distance(inf.abreast_half_width(2, d0, e), d0)
    a_m = inf.alpha_limit(2 * dm + e / 2, l0, 1.0)
    # road exactly 4 d_m + e wide, leader centred
    half = (4 * dm + e) / 2
    assert math.isclose(inf.lateral_factor(half, l0, 1.0), a_m)
    assert not inf.needs_reshape(a_m, a_m, a_m)
    assert inf.needs_reshape(inf.lateral_factor(half * 0.99, l0, 1.0), a_m, a_m)
    # the calibrated gain reaches d_m exactly at alpha_m
    C = inf.calibrated_spacing_gain(d0, dm, a_m)
    assert math.isclose(inf.dynamic_spacing(d0, a_m, a_m, C, dm), dm, abs_tol=1e-9)


def test_paper_alpha_m_value():
    l0 = inf.influence_distance(inf.abreast_half_width(2, 5.0, 2.0), 5.0)
    assert l0 == 16.0
    assert math.isclose(inf.alpha_limit(7.0, l0, 1.0), math.sqrt(1 / 7 - 1 / 16))


@given(free=st.floats(0, 60))
def test_fitting_spacing_clamped(free):
    d = inf.fitting_spacing(free, 4, 2.0, 0.5, 3.0, 5.0)
    assert 3.0 <= d <= 5.0
    if 4 * 3.0 + 3.0 <= free <= 4 * 5.0 + 3.0:
        assert math.isclose(4 * d + 3.0, free)


def test_speed_and_yaw_rate_clamped():
    assert inf.fleet_speed(2.0, -100.0, -100.0, S) == S.v_min
    assert inf.fleet_speed(10.0, 0.0, 0.0, S) == S.v_max
    # the closer right boundary (larger alpha_r) turns the fleet left (w > 0)
    assert inf.fleet_yaw_rate(0.0, 0.1, 0.5, S) > 0.0
    assert abs(inf.fleet_yaw_rate(0.0, 0.0, 1e6, S)) == S.w_max


@given(l=st.floats(-30, 30))
def test_obstacle_factor_signs(l):
    a_left = inf.obstacle_lateral_factor(l, +1, 0.1)
    a_right = inf.obstacle_lateral_factor(l, -1, 0.1)
    assert a_left >= 0.0 and a_right <= 0.0
    if abs(l) > 1e-3:
        assert (a_left > 0) == (l > 0)
        assert (a_right < 0) == (l < 0)
    assert inf.subfleet_speed(2.0, inf.obstacle_forward_factor(5.0, 0.2, 2.0), S) <= 2.0
