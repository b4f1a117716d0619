"""Both CANSimple codecs held to ODrive's published DBC (tests/data/odrive-cansimple.dbc).

The emulator's frames must decode with cantools as the DBC defines them; the
driver's commands must decode likewise; and commands encoded by cantools from
the DBC must drive the emulated wheels, so neither side can agree with the
other on a wrong layout.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from drivers.odrive_can import protocol as p
from sim_backend.odrive_axis import AxisConfig
from sim_backend.odrive_emulator import CanVehicleEmulator, WheelParams
from sim_backend.vehicle import ActuatorModel, FleetPhysics

DBC = Path(__file__).parent / "data" / "odrive-cansimple.dbc"
_channels = itertools.count()


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DBC))


@pytest.fixture
def wire():
    """An emulated vehicle on nodes 2/3 and a master-side bus, on a private virtual channel."""
    ch = f"dbc-{next(_channels)}"
    master = can.Bus(interface="virtual", channel=ch)
    emu_bus = can.Bus(interface="virtual", channel=ch)
    physics = FleetPhysics(np.zeros((1, 3)), ActuatorModel())
    emu = CanVehicleEmulator(emu_bus, 2, 3, WheelParams(0.1, 0.5, 1.0, 1, 1), physics, 0,
                             axis_config=AxisConfig(tau_s=0.0))
    yield master, emu, physics
    master.shutdown()
    emu_bus.shutdown()


def drain(bus):
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append(m)
    return out


def test_dbc_is_the_published_one(db):
    text = DBC.read_text()
    assert "odriverobotics/ODrive" in text and "tools/odrive-cansimple.dbc" in text
    assert db.get_message_by_name("Axis0_Heartbeat").frame_id == 0x001
    assert db.get_message_by_name("Axis1_Set_Input_Vel").frame_id == 1 << 5 | 0x0D
    assert db.get_message_by_name("Axis7_Clear_Errors").frame_id == 7 << 5 | 0x18


def test_emulator_frames_decode_with_the_dbc(db, wire):
    master, emu, _ = wire
    for i in range(30):  # 0.3 s at 10 ms, commanding the left wheel via cantools-encoded frames
        for name, sig in (("Axis2_Set_Controller_Mode", {"Control_Mode": 2, "Input_Mode": 1}),
                          ("Axis2_Set_Axis_State", {"Axis_Requested_State": 8}),
                          ("Axis2_Set_Input_Vel", {"Input_Vel": 3.5, "Input_Torque_FF": 0.0})):
            if i == 0 or name.endswith("Vel"):
                m = db.get_message_by_name(name)
                master.send(can.Message(arbitration_id=m.frame_id, data=m.encode(sig), is_extended_id=False))
        emu.step(i * 0.01)
    frames = drain(master)
    heartbeats = [db.decode_message(m.arbitration_id, m.data) for m in frames if m.arbitration_id == 2 << 5 | 1]
    estimates = [db.decode_message(m.arbitration_id, m.data) for m in frames if m.arbitration_id == 2 << 5 | 9]
    assert len(heartbeats) >= 3 and len(estimates) >= 25
    last = heartbeats[-1]
    assert str(last["Axis_State"]) == "CLOSED_LOOP_CONTROL" and str(last["Axis_Error"]) == "NONE"
    assert estimates[-1]["Vel_Estimate"] == pytest.approx(3.5)
    assert estimates[-1]["Pos_Estimate"] == pytest.approx(emu.left.pos, rel=1e-6)
    right_hb = [db.decode_message(m.arbitration_id, m.data) for m in frames if m.arbitration_id == 3 << 5 | 1]
    assert str(right_hb[-1]["Axis_State"]) == "IDLE"  # never asked to close the loop


def test_cantools_commands_drive_the_emulated_wheels(db, wire):
    master, emu, physics = wire
    send = lambda name, sig: master.send(  # noqa: E731
        can.Message(arbitration_id=db.get_message_by_name(name).frame_id,
                    data=db.get_message_by_name(name).encode(sig), is_extended_id=False))
    for axis in (2, 3):
        send(f"Axis{axis}_Clear_Errors", {})
        send(f"Axis{axis}_Set_Controller_Mode", {"Control_Mode": "VELOCITY_CONTROL", "Input_Mode": "PASSTHROUGH"})
        send(f"Axis{axis}_Set_Axis_State", {"Axis_Requested_State": "CLOSED_LOOP_CONTROL"})
    send("Axis2_Set_Input_Vel", {"Input_Vel": 1.0, "Input_Torque_FF": 0.0})
    send("Axis3_Set_Input_Vel", {"Input_Vel": 2.0, "Input_Torque_FF": 0.0})
    emu.step(0.0)
    emu.step(0.01)
    assert (emu.left.vel, emu.right.vel) == (1.0, 2.0)
    v, w = emu.body_speeds
    k = 2 * np.pi * 0.1
    assert physics.v_cmd[0] == pytest.approx(v) == pytest.approx(1.5 * k)
    assert physics.w_cmd[0] == pytest.approx(w) == pytest.approx(k / 0.5)
    # Get_Encoder_Estimates by RTR (remote frame, DLC 8 as in the DBC) is answered
    drain(master)
    master.send(can.Message(arbitration_id=3 << 5 | 9, is_remote_frame=True, dlc=8, is_extended_id=False))
    emu.step(0.011)
    replies = [m for m in drain(master) if m.arbitration_id == 3 << 5 | 9]
    assert replies and db.decode_message(replies[0].arbitration_id, replies[0].data)["Vel_Estimate"] == 2.0


def test_driver_commands_decode_with_the_dbc(db):
    arb, data = p.set_input_vel(5, -2.5, 0.25)
    assert db.decode_message(arb, data) == {"Input_Vel": -2.5, "Input_Torque_FF": 0.25}
    assert db.get_message_by_frame_id(arb).name == "Axis5_Set_Input_Vel"
    arb, data = p.set_controller_mode(1, p.CONTROL_MODE_VELOCITY_CONTROL, p.INPUT_MODE_VEL_RAMP)
    dec = db.decode_message(arb, data, decode_choices=True)
    assert str(dec["Control_Mode"]) == "VELOCITY_CONTROL" and str(dec["Input_Mode"]) == "VEL_RAMP"
    arb, data = p.set_axis_state(0, p.AXIS_STATE_CLOSED_LOOP_CONTROL)
    assert str(db.decode_message(arb, data)["Axis_Requested_State"]) == "CLOSED_LOOP_CONTROL"
    arb, data = p.clear_errors(7)
    assert db.get_message_by_frame_id(arb).name == "Axis7_Clear_Errors" and data == b""


def test_driver_decodes_what_the_dbc_encodes(db):
    hb = db.get_message_by_name("Axis6_Heartbeat")
    data = hb.encode({"Axis_Error": 0x800, "Axis_State": 1, "Motor_Error_Flag": 1, "Encoder_Error_Flag": 0,
                      "Controller_Error_Flag": 1, "Trajectory_Done_Flag": 1})
    out = p.decode(hb.frame_id, data)
    assert out == p.Heartbeat(6, 0x800, 1, True, False, True, True)
    assert p.axis_error_text(out.axis_error) == "WATCHDOG_TIMER_EXPIRED"
    est = db.get_message_by_name("Axis6_Get_Encoder_Estimates")
    out = p.decode(est.frame_id, est.encode({"Pos_Estimate": 12.25, "Vel_Estimate": -3.5}))
    assert out == p.EncoderEstimates(6, 12.25, -3.5)
    # the watchdog bit the emulator raises is the DBC's WATCHDOG_TIMER_EXPIRED
    choices = db.get_message_by_name("Axis0_Heartbeat").get_signal_by_name("Axis_Error").choices
    assert {str(v): k for k, v in choices.items()}["WATCHDOG_TIMER_EXPIRED"] == p.AXIS_ERROR_WATCHDOG_TIMER_EXPIRED
