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
def test_alpha_m_is_the_factor_at_the_minimum_width(dm, e, extra):
    """eq. 32 with l_0 = w + d at the spacing d_m the fleet has when the road is
    exactly 4 d_m + e wide (leader centred): alpha there is alpha_m, any
    narrower road gives more, and the calibrated eq. 31 reaches d_m there."""
    d0 = dm + extra
    w_min = 2 * dm + e / 2
    l0 = inf.influence_distance(w_min, dm)
    a_m = inf.alpha_limit(w_min, l0, 1.0)
    half = (4 * dm + e) / 2
    assert math.isclose(inf.lateral_factor(half, l0, 1.0), a_m)
    assert inf.lateral_factor(half * 0.99, l0, 1.0) > a_m
    C = inf.calibrated_spacing_gain(d0, dm, a_m)
    assert math.isclose(inf.dynamic_spacing(d0, a_m, a_m, C, dm), dm, abs_tol=1e-9)
    assert inf.dynamic_spacing(d0, 0.0, 0.0, C, dm) == d0


def test_paper_alpha_m_value():
    # five abreast, e = 2, d_m = 3: w = 2 d_m + e/2 = 7, l_0 = w + d_m = 10
    assert inf.influence_distance(7.0, 3.0) == 10.0
    assert math.isclose(inf.alpha_limit(7.0, 10.0, 1.0), math.sqrt(1 / 7 - 1 / 10))


@given(S=st.floats(0.5, 60.0), th=st.floats(-1.4, 1.4), K2=st.floats(0.1, 5.0))
def test_obstacle_forward_factor_slows_more_when_closer(S, th, K2):
    b = inf.obstacle_forward_factor(S, th, K2)
    assert b < 0.0
    assert inf.obstacle_forward_factor(0.5 * S, th, K2) <= b
    assert inf.obstacle_forward_factor(math.nan, th, K2) == 0.0
