"""The `sim` driver: the same MotionDriver/PoseSource contract as the hardware
drivers, with its watchdog and fault injection."""

import math

import numpy as np
import pytest

from fleetctl import registry
from fleetctl.core.follower import FollowerController
from fleetctl.core.control import ControllerGains, VehicleLimits
from fleetctl.core.interfaces import HealthState, MotionDriver, PoseSource
from fleetctl.core.messages import FormationCommand, VehicleState
from sim_backend.sim_driver import SimDriver, SimDriverConfig
from sim_backend.vehicle import ActuatorModel, FleetPhysics


def make(n=2, **cfg):
    ph = FleetPhysics(np.zeros((n, 3)), ActuatorModel())
    return ph, SimDriver(ph, n - 1, SimDriverConfig(**cfg))


def run(ph, drv, seconds, v=None, w=0.0, dt=0.02, t0=0.0):
    t = t0
    for _ in range(int(round(seconds / dt))):
        if v is not None:
            drv.command(v, w, t)
        ph.step(dt)
        t += dt
        drv.tick(t)
    return t


def test_registered_and_implements_the_interfaces():
    assert registry.load("sim") is SimDriver
    _, drv = make()
    assert isinstance(drv, MotionDriver) and isinstance(drv, PoseSource)


def test_connecting_until_ticked_then_ok_and_moving():
    ph, drv = make()
    assert drv.health().state is HealthState.CONNECTING and drv.pose() is None
    run(ph, drv, 1.0, v=1.0)
    assert drv.health().state is HealthState.OK
    assert drv.pose().x == pytest.approx(1.0, abs=0.03)


def test_watchdog_stops_the_vehicle_and_reports_fault():
    ph, drv = make(command_timeout_s=0.3)
    t = run(ph, drv, 1.0, v=1.0)
    x = drv.pose().x
    t = run(ph, drv, 1.0, v=None, t0=t)  # commands stop
    assert drv.health().state is HealthState.FAULT and drv.counters["watchdog_stops"] == 1
    assert drv.pose().x - x < 0.35  # moved at most until the watchdog bit
    run(ph, drv, 0.5, v=1.0, t0=t)
    assert drv.health().state is HealthState.OK  # commands resumed


def test_bad_commands_are_counted_not_executed():
    ph, drv = make(max_speed_mps=2.0)
    drv.tick(0.0)
    drv.command(math.nan, 0.0, 0.0)
    drv.command(10.0, 0.0, 0.0)
    assert drv.counters["rejected_nonfinite"] == 1 and drv.counters["clipped"] == 1
    assert ph.v_cmd[1] == 2.0
    assert drv.health().state is HealthState.DEGRADED


def test_injected_faults():
    ph, drv = make()
    t = run(ph, drv, 0.5, v=1.0)
    drv.faults.freeze_pose = True
    stale = drv.pose()
    t = run(ph, drv, 0.5, v=1.0, t0=t)
    assert drv.pose() is stale  # a frozen localisation source keeps its old stamp
    drv.faults.freeze_pose = False
    drv.faults.hardware_error = "motor overtemperature"
    t = run(ph, drv, 0.5, v=1.0, t0=t)
    assert drv.health().state is HealthState.FAULT and "overtemperature" in drv.health().detail
    assert ph.v_cmd[1] == 0.0
    drv.faults.hardware_error = ""
    drv.faults.drop_commands = True
    run(ph, drv, 1.0, v=1.0, t0=t)
    assert drv.health().state is HealthState.FAULT and drv.counters["dropped"] > 0  # lost commands: watchdog


def test_follower_controller_keeps_its_slot_through_the_sim_driver():
    """The follower's node logic against the driver: leader drives straight at 1 m/s."""
    ph = FleetPhysics(np.array([[0.0, 0.0, 0.0], [-1.0, -4.0, 0.0]]), ActuatorModel(tau_s=0.2))
    drv = SimDriver(ph, 1, SimDriverConfig(pose_noise_m=0.01), seed=3)
    fc = FollowerController(ControllerGains(), VehicleLimits())
    fc.on_slot(FormationCommand(0, 1, 0.0, 1, 0, 0.0, -5.0))
    t, dt = 0.0, 0.02
    errs = []
    for k in range(1500):
        ph.command(0, 1.0, 0.0)
        if k % 2 == 0:  # 25 Hz control
            lp = ph.pose[0]
            fc.on_leader_state(VehicleState(0, k, t, float(lp[0]), float(lp[1]), float(lp[2]), 1.0, 0.0))
            cmd = fc.step(t, drv.pose())
            drv.command(cmd.v, cmd.w, t)
        ph.step(dt)
        t += dt
        drv.tick(t)
        f, lead = ph.pose[1], ph.pose[0]
        gx = f[0] + 0.5 * math.cos(f[2]) - lead[0]
        gy = f[1] + 0.5 * math.sin(f[2]) - lead[1]
        errs.append(math.hypot(gx, gy + 5.0))
    assert max(errs[-500:]) < 0.05


def test_pose_noise_is_one_three_draw_call_per_tick_of_the_seeded_rng():
    """The noise is drawn ahead in blocks; the poses must still be those of one
    rng.normal(0, 1, 3) per tick from the driver's seed (what runs compare against)."""
    cfg = SimDriverConfig(pose_noise_m=0.1, heading_noise_rad=0.01)
    driver = SimDriver(FleetPhysics(np.array([[1.0, 2.0, 0.3]]), ActuatorModel()), 0, cfg, seed=[5, 2, 0])
    reference = np.random.default_rng([5, 2, 0])
    for k in range(150):  # across block boundaries
        driver.tick(0.01 * k)
        nx, ny, nth = reference.normal(0.0, 1.0, 3).tolist()
        pose = driver.pose()
        assert (pose.x, pose.y) == (1.0 + nx * 0.1, 2.0 + ny * 0.1)
        assert pose.theta == (0.3 + nth * 0.01 + math.pi) % math.tau - math.pi
