"""The fleet physics' two steps: vehicle by vehicle in plain floats (small
fleets) and with arrays (large ones) must give the same numbers to the bit,
since a run's results may not depend on the fleet's size threshold."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fleetctl.core.prediction import integrate_unicycle, integrate_unicycle_one
from sim_backend.vehicle import SCALAR_STEP_MAX_VEHICLES, ActuatorModel, FleetPhysics

coord = st.floats(-1e4, 1e4)
angle = st.floats(-10.0, 10.0)
speed = st.floats(-5.0, 5.0)
yaw = st.one_of(st.just(0.0), st.floats(-3.0, 3.0), st.floats(-1e-9, 1e-9))


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@given(coord, coord, angle, speed, yaw, st.floats(0.0, 0.5))
def test_scalar_arc_is_the_array_arc_to_the_bit(x, y, th, v, w, dt):
    exact = integrate_unicycle(np.array([x, y, th]), v, w, dt)
    assert _same(np.array(integrate_unicycle_one(x, y, th, v, w, dt)), exact)


actuators = st.builds(
    ActuatorModel,
    tau_s=st.sampled_from([0.0, 0.05, 0.2]),
    accel_max_mps2=st.sampled_from([None, 0.5, 3.0]),
    yaw_accel_max_radps2=st.sampled_from([None, 1.0, 4.0]),
)


@settings(max_examples=60, deadline=None)
@given(actuators, st.integers(1, SCALAR_STEP_MAX_VEHICLES), st.integers(0, 2**32 - 1), st.sampled_from([0.005, 0.01, 0.025]))
def test_scalar_step_is_the_array_step_to_the_bit(actuator, n, seed, dt):
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.normal(0, 100, n), rng.normal(0, 100, n), rng.uniform(-math.pi, math.pi, n)])
    a, b = FleetPhysics(poses, actuator, v0=rng.normal(0, 1, n)), FleetPhysics(poses, actuator, v0=rng.normal(0, 1, n))
    b.v = a.v.copy()
    for _ in range(20):  # new commands now and then, some zero (no turn)
        v_cmd, w_cmd = rng.normal(0, 2, n), np.where(rng.random(n) < 0.3, 0.0, rng.normal(0, 1, n))
        a.command(slice(None), v_cmd, w_cmd)
        b.command(slice(None), v_cmd, w_cmd)
        for _ in range(3):
            a._step_scalar(dt)
            b._step_arrays(dt)
    assert _same(a.pose, b.pose) and _same(a.v, b.v) and _same(a.w, b.w)


def test_a_step_with_an_infinite_command_gives_numpys_nan_not_an_error():
    ph = FleetPhysics(np.zeros((2, 3)), ActuatorModel())
    ph.command(0, 1.0, math.inf)
    with np.errstate(invalid="ignore"):
        ph.step(0.01)  # math.sin(inf) raises: this step goes through the arrays
    assert np.isnan(ph.pose[0]).any() and np.isfinite(ph.pose[1]).all()
