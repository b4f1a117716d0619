"""The ODrive CAN driver against the emulated axes over python-can's in-process
``virtual`` bus, in lockstep on a fake clock (no sleeps, no timed assertions)."""

from __future__ import annotations

import itertools
import math

import can
import numpy as np
import pytest

from drivers.odrive_can import BusConfig, BusOpenError, DiffDriveGeometry, OdriveCanConfig, OdriveCanDriver
from fleetctl import registry
from fleetctl.core.interfaces import HealthState, MotionDriver, PoseSource
from fleetctl.settings import SettingsError
from sim_backend.odrive_axis import AxisConfig
from sim_backend.odrive_emulator import CanVehicleEmulator, WheelParams
from sim_backend.vehicle import ActuatorModel, FleetPhysics

_channels = itertools.count()
DT = 0.01


class Rig:
    """Driver + one emulated vehicle + physics on a private virtual channel."""

    def __init__(self, *, wheels=(0.1, 0.5, 1.0, 1, 1), axis=AxisConfig(), **driver_kw):
        channel = f"odrive-test-{next(_channels)}"
        self.t = 0.0
        self.driver_bus = can.Bus(interface="virtual", channel=channel)
        self.emu_bus = can.Bus(interface="virtual", channel=channel)
        r, track, gear, ls, rs = wheels
        self.physics = FleetPhysics(np.zeros((1, 3)), ActuatorModel())
        self.emu = CanVehicleEmulator(self.emu_bus, 4, 5, WheelParams(r, track, gear, ls, rs), self.physics, 0,
                                      axis_config=axis)
        cfg = OdriveCanConfig(bus=BusConfig(interface="virtual", channel=channel), left_node_id=4, right_node_id=5,
                              wheels=DiffDriveGeometry(r, track, gear, ls, rs), **driver_kw)
        self.driver = OdriveCanDriver(cfg, bus=self.driver_bus, clock=lambda: self.t, threaded=False)

    def run(self, seconds: float, v: float | None = None, w: float = 0.0) -> None:
        """Advance in 10 ms ticks; command (v, w) each tick unless v is None (control loop silent)."""
        for _ in range(round(seconds / DT)):
            self.emu.step(self.t)
            self.driver.poll()
            if v is not None:
                self.driver.command(v, w, self.t)
            self.physics.step(DT)
            self.t += DT

    def close(self) -> None:
        self.driver.close()
        self.emu.close()
        self.driver_bus.shutdown()
        self.emu_bus.shutdown()


@pytest.fixture
def rig():
    made = []

    def make(**kw):
        made.append(Rig(**kw))
        return made[-1]

    yield make
    for r in made:
        r.close()


def test_protocols_and_registry():
    cls = registry.load("odrive-can")
    assert cls is OdriveCanDriver
    assert issubclass(cls, object) and cls.name == "odrive-can"


def test_round_trip_connects_drives_and_tracks_pose(rig):
    r = rig(wheels=(0.15, 0.6, 10.0, 1, -1))  # geared, right motor mirrored
    assert isinstance(r.driver, MotionDriver) and isinstance(r.driver, PoseSource)
    assert r.driver.health().state is HealthState.CONNECTING
    assert r.driver.pose() is None
    r.run(3.0, v=0.8, w=0.3)
    h = r.driver.health()
    assert h.state is HealthState.OK, h.detail
    assert r.emu.left.vel > 0 > r.emu.right.vel  # mirrored right motor spins backwards to drive forward
    pose = r.driver.pose()
    truth = r.physics.pose[0]
    assert pose is not None and pose.x > 1.5 and pose.y > 0.2
    # dead reckoning from the encoders follows the emulated vehicle to within a tick of motion
    assert math.hypot(pose.x - truth[0], pose.y - truth[1]) < 0.03
    assert abs(pose.theta - truth[2]) < 0.01
    assert pose.v == pytest.approx(0.8, abs=0.01) and pose.w == pytest.approx(0.3, abs=0.01)
    assert h.counters["heartbeats"] > 0 and h.counters["encoder_estimates"] > 0


def test_start_pose_is_where_dead_reckoning_begins(rig):
    r = rig(start_pose=(5.0, -2.0, math.pi / 2))
    r.run(1.0, v=0.5)
    p = r.driver.pose()
    assert p.x == pytest.approx(5.0, abs=0.02) and p.y > -2.0 + 0.3


def test_watchdog_expires_when_control_loop_stops_and_telemetry_does_not_feed_it(rig):
    r = rig(axis=AxisConfig(watchdog_timeout_s=0.2), encoder_mode="rtr", encoder_period_s=0.01, rearm_after_watchdog=False)
    r.run(1.0, v=1.0)
    assert r.driver.health().state is HealthState.OK
    r.run(1.0, v=None)  # control loop silent; RTR telemetry still flowing
    assert r.driver.counters["encoder_estimates"] > 150
    h = r.driver.health()
    assert h.state is HealthState.FAULT and "WATCHDOG_TIMER_EXPIRED" in h.detail
    assert r.emu.left.axis_error == 0x800 and abs(r.emu.left.vel) < 1e-3
    assert abs(r.physics.v[0]) < 1e-2
    # latched until the node re-arms
    r.run(0.5, v=1.0)
    assert r.driver.health().state is HealthState.FAULT
    assert abs(r.emu.left.vel) < 1e-6 and r.emu.left.counts["closed_loop_refused"] == 0
    r.driver.arm()
    r.run(0.5, v=1.0)
    assert r.driver.health().state is HealthState.OK
    assert r.emu.left.vel > 0.5


def test_a_control_loop_back_from_a_stall_re_arms_a_watchdog_latch_but_no_other_error(rig):
    """A frozen vehicle program (SIGSTOP for 2 s): its wheels stop on the board's watchdog; when
    it commands again the driver clears that latch and drives on.  A motor error is not cleared."""
    r = rig()
    r.run(1.0, v=1.0)
    r.run(2.0, v=None)  # the program is frozen
    assert r.driver.health().state is HealthState.FAULT and r.emu.left.axis_error == 0x800 and abs(r.physics.v[0]) < 0.02
    r.run(1.0, v=1.0)  # it runs again
    assert r.driver.health().state is HealthState.OK and r.physics.v[0] > 0.9
    assert r.driver.counters["watchdog_rearms"] == 2 and r.emu.left.counts["watchdog_expired"] == 1
    r.emu.left.inject_error(0x800 | 0x1)  # the watchdog's bit with another (INVALID_STATE): not the watchdog's alone
    r.run(1.0, v=1.0)
    assert r.driver.health().state is HealthState.FAULT and r.driver.counters["watchdog_rearms"] == 2
    assert abs(r.emu.left.vel) < 1e-6


def test_a_slow_starting_control_loop_does_not_trip_the_watchdog(rig):
    """A vehicle program opens its driver, then its Zenoh session and brain: the
    axes enter closed loop (and start their watchdog) only when the loop first speaks."""
    r = rig()
    r.run(1.0, v=None)  # four watchdog periods before the first command
    assert r.emu.left.axis_error == r.emu.right.axis_error == 0
    assert r.driver.health().state is HealthState.CONNECTING and r.driver.counters.get("arm_requests", 0) == 0
    r.driver.stop()  # a waiting node's stop arms
    r.run(0.5, v=0.0)
    assert r.driver.health().state is HealthState.OK and r.emu.left.counts["watchdog_expired"] == 0
    r.run(0.5, v=1.0)
    assert r.emu.left.vel > 1.0


def test_heartbeat_loss_is_fault_after_three_periods(rig):
    r = rig()
    r.run(1.0, v=0.5)
    r.emu.right.faults.drop_heartbeats = True
    r.run(0.15, v=0.5)  # the last heartbeat is at most 0.25 s (2.5 periods) old: not yet
    assert r.driver.health().state is HealthState.OK
    r.run(0.25, v=0.5)  # now at least 0.4 s
    h = r.driver.health()
    assert h.state is HealthState.FAULT and "right axis (node 5): heartbeat lost" in h.detail
    r.emu.right.faults.drop_heartbeats = False
    r.run(0.2, v=0.5)
    assert r.driver.health().state is HealthState.OK


def test_silent_axes_never_reach_ok(rig):
    r = rig()
    r.emu.left.faults.mute = True
    r.run(0.2, v=0.0)
    assert r.driver.health().state is HealthState.CONNECTING
    r.run(0.2, v=0.0)
    h = r.driver.health()
    assert h.state is HealthState.FAULT and "left axis (node 4): no heartbeat yet" in h.detail


def test_axis_error_is_fault_and_idle_axis_is_not_ok(rig):
    r = rig()
    r.run(0.5, v=0.5)
    r.emu.left.inject_error(0x40)  # MOTOR_FAILED
    r.run(0.2, v=0.5)
    h = r.driver.health()
    assert h.state is HealthState.FAULT and "MOTOR_FAILED" in h.detail
    r2 = rig()
    r2.run(0.5, v=0.5)
    r2.driver_bus.send(can.Message(arbitration_id=5 << 5 | 0x07, data=(1).to_bytes(4, "little") + bytes(4),
                                   is_extended_id=False))  # someone idles the right axis
    r2.run(0.3, v=0.5)
    h2 = r2.driver.health()
    assert h2.state is HealthState.DEGRADED and "IDLE, not closed loop" in h2.detail


def test_bus_off_surfaces_as_fault_and_recovers(rig):
    r = rig()
    r.run(0.5, v=0.5)
    r.emu.bus_off = True
    r.run(0.15, v=0.5)
    h = r.driver.health()
    assert h.state is HealthState.FAULT and "bus-off" in h.detail
    assert h.counters["bus_off_events"] >= 1
    r.emu.bus_off = False
    r.run(0.5, v=0.5)  # commands were lost during bus-off: the emulated watchdog may have expired
    r.driver.arm()
    r.run(0.5, v=0.5)
    assert r.driver.health().state is HealthState.OK


def test_garbage_frames_are_counted_and_degrade_health(rig):
    r = rig()
    r.run(0.5, v=0.5)
    r.emu.garbage_per_step = 5
    r.run(0.5, v=0.5)
    h = r.driver.health()
    assert h.state is HealthState.DEGRADED, h.detail
    rejects = sum(h.counters.get(k, 0) for k in ("bad_dlc", "non_finite", "unknown_cmd"))
    assert rejects >= 100 and h.counters.get("internal_errors", 0) == 0
    pose = r.driver.pose()
    assert all(math.isfinite(c) for c in (pose.x, pose.y, pose.theta, pose.v, pose.w))
    r.emu.garbage_per_step = 0
    r.run(1.1, v=0.5)
    assert r.driver.health().state is HealthState.OK


def test_dropped_and_delayed_frames_keep_odometry(rig):
    r = rig(axis=AxisConfig(tau_s=0.0))
    r.emu.drop_probability = 0.3
    r.emu.delay_s = 0.02
    r.run(2.0, v=1.0)
    assert r.driver.health().state in (HealthState.OK, HealthState.DEGRADED)
    p = r.driver.pose()
    assert p.x == pytest.approx(r.physics.pose[0, 0], abs=0.08)  # positions, not speeds: no distance lost
    assert r.emu.counts["tx_dropped"] > 100


def test_non_finite_command_sends_zero(rig):
    r = rig(axis=AxisConfig(tau_s=0.0))
    r.run(0.3, v=1.0)
    r.run(0.1, v=math.nan)
    assert r.emu.left.input_vel == 0.0 and r.driver.counters["rejected_commands"] == 10


def test_speed_limit_keeps_curvature(rig):
    r = rig(axis=AxisConfig(tau_s=0.0), max_motor_turns_s=2.0)
    r.run(0.3, v=5.0, w=2.0)
    left, right = r.emu.left.input_vel, r.emu.right.input_vel
    assert max(abs(left), abs(right)) == pytest.approx(2.0, rel=1e-6)
    # ratio of wheel speeds is that of the unlimited command: (v - w b/2) / (v + w b/2)
    assert left / right == pytest.approx((5.0 - 2.0 * 0.25) / (5.0 + 2.0 * 0.25), rel=1e-5)


def test_socketcan_without_kernel_support_fails_clearly():
    cfg = OdriveCanConfig(bus=BusConfig(interface="socketcan", channel="vcan0"))
    with pytest.raises(BusOpenError) as e:
        OdriveCanDriver(cfg)
    msg = str(e.value)
    assert "interface='socketcan'" in msg and "channel='vcan0'" in msg
    assert e.value.channel == "vcan0"


def test_config_from_table_validates():
    d = OdriveCanDriver.from_table({"bus": {"interface": "virtual", "channel": "cfg-test"}, "left_node_id": 2,
                                    "right_node_id": 3, "wheels": {"right_sign": -1}}, threaded=True)
    try:
        assert d.config.wheels.right_sign == -1
        assert d.health().state is HealthState.CONNECTING
    finally:
        d.close()
    assert d.health().state is HealthState.STOPPED
    with pytest.raises(SettingsError, match="right_node_id"):
        OdriveCanDriver.from_table({"left_node_id": 1, "right_node_id": 1}, source="node.toml")
    with pytest.raises(SettingsError, match="bus.interface"):
        OdriveCanDriver.from_table({"bus": {"interface": "pcan"}})
    with pytest.raises(SettingsError, match="left_node_id"):
        OdriveCanDriver.from_table({"left_node_id": 64})


def test_two_vehicles_share_one_bus_object():
    from collections import Counter

    from sim_backend.odrive_emulator import fleet_node_ids, step_shared

    ch = f"odrive-test-{next(_channels)}"
    emu_bus = can.Bus(interface="virtual", channel=ch)
    physics = FleetPhysics(np.zeros((2, 3)), ActuatorModel())
    emus = [CanVehicleEmulator(emu_bus, *fleet_node_ids(i), WheelParams(), physics, i) for i in range(2)]
    t = [0.0]
    drivers = [OdriveCanDriver(OdriveCanConfig(bus=BusConfig(interface="virtual", channel=ch),
                                               left_node_id=2 * i, right_node_id=2 * i + 1),
                               clock=lambda: t[0], threaded=False) for i in range(2)]
    try:
        for _ in range(100):
            step_shared(emu_bus, emus, t[0], Counter())
            for i, d in enumerate(drivers):
                d.poll()
                d.command(0.5 * (i + 1), 0.0, t[0])
            physics.step(DT)
            t[0] += DT
        assert [d.health().state for d in drivers] == [HealthState.OK, HealthState.OK]
        assert physics.v[1] == pytest.approx(2 * physics.v[0], rel=1e-3) and physics.v[0] > 0.45
        assert drivers[0].counters["foreign_frames"] > 0
    finally:
        for d in drivers:
            d.close()
        emu_bus.shutdown()
    with pytest.raises(ValueError, match="0..31"):
        fleet_node_ids(32)


def test_attach_to_realtime_runner_drives_the_fleet_physics():
    from sim_backend.odrive_emulator import attach_can_vehicles
    from sim_backend.realtime import RealtimeRunner, RealtimeSpec

    ch = f"odrive-test-{next(_channels)}"
    runner = RealtimeRunner(RealtimeSpec(2, np.zeros((2, 3)), ActuatorModel(), DT))
    emus = attach_can_vehicles(runner, "virtual", ch, now_s=0.0)
    t = [0.0]
    d = OdriveCanDriver(OdriveCanConfig(bus=BusConfig(interface="virtual", channel=ch), left_node_id=2,
                                        right_node_id=3), clock=lambda: t[0], threaded=False)
    try:
        for _ in range(100):  # lockstep ticks of the runner, no wall clock
            runner.tick(t[0])
            d.poll()
            d.command(0.7, 0.0, t[0])
            t[0] += DT
        assert d.health().state is HealthState.OK and runner.hardware_errors == 0
        assert runner.physics.pose[1, 0] > 0.4 and runner.physics.pose[0, 0] == 0.0  # only vehicle 1 commanded
    finally:
        d.close()
        runner.close()
    assert all(e._closed for e in emus)


def test_vel_ramp_input_mode_reaches_the_axis(rig):
    r = rig(input_mode="vel_ramp", axis=AxisConfig(tau_s=0.0, vel_ramp_rate_turns_s2=2.0))
    r.run(0.5, v=1.0)  # 1.59 turns/s wanted; the ramp allows 2 turns/s^2
    assert r.emu.left.input_mode == 2 and r.emu.left.control_mode == 2
    assert 0.5 < r.emu.left.vel < 1.2
    r.run(1.0, v=1.0)
    assert r.emu.left.vel == pytest.approx(1.0 / (2 * math.pi * 0.1), rel=1e-6)


def test_a_dead_driver_leaves_the_wheels_stopped_within_half_a_second(rig):
    """The commissioned board's watchdog (the emulator's default): once the last
    Set_Input_Vel is 0.5 s old, both wheels have stopped."""
    r = rig()
    r.run(1.0, v=1.0)
    driven = r.emu.left.vel
    assert driven > 1.0 and r.emu.right.vel > 1.0 and r.physics.v[0] > 0.95
    r.run(0.5, v=None)  # the driver's process is gone: nothing more on the bus from it
    assert abs(r.emu.left.vel) < 0.02 * driven and abs(r.emu.right.vel) < 0.02 * driven
    assert r.emu.left.axis_error == r.emu.right.axis_error == 0x800
    assert abs(r.physics.v[0]) < 0.02
