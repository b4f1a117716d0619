"""FleetView (what `fleetctl status` shows): roles from who commands whom,
slot errors from the states and the commanded slots, faults from the health
in the states, rejected payloads counted; bad arguments exit 2."""

from __future__ import annotations

import pytest

from fleetctl.cli import main
from fleetctl.core.messages import HEALTH_CODE, FormationCommand, VehicleState, encode_formation, encode_vehicle_state
from fleetctl.recording.fleet_view import FleetView


class Clock:
    t = 100.0

    def __call__(self) -> float:
        return self.t


def _state(i, x, y, leader, health="ok", stamp=1.0):
    return encode_vehicle_state(VehicleState(i, 1, stamp, x, y, 0.0, 1.0, 0.0, leader=leader, health=HEALTH_CODE[health], epoch=3))


def test_roles_slot_errors_ages_and_faults():
    clock = Clock()
    view = FleetView("f", guide_offset_m=0.5, clock=clock)
    view.on_payload(_state(0, 10.0, 0.0, 0))
    view.on_payload(_state(1, 9.5 - 0.2, -5.0, 0))  # guide point 0.5 ahead: lx = -0.2 from its slot (0, -5)
    view.on_payload(_state(2, 0.0, 20.0, 2, health="fault"))  # leads itself: a sub-fleet leader
    for i, (leader, ly) in enumerate(((0, 0.0), (0, -5.0), (2, 0.0))):
        view.on_payload(encode_formation(FormationCommand(0, 1, 1.0, i, leader, 0.0, ly, formation="wedge", epoch=3)))
    view.on_payload(b"FC\x02 not a message")
    clock.t = 100.25
    snap = view.snapshot()
    v = {x["id"]: x for x in snap["vehicles"]}
    assert [v[i]["role"] for i in (0, 1, 2)] == ["decision-maker", "follower", "sub-fleet leader"]
    assert v[1]["slot_error_m"] == pytest.approx(0.2, abs=1e-9) and v[0]["slot_error_m"] is None
    assert v[1]["state_age_s"] == pytest.approx(0.25)
    assert snap["faults"] == [{"vehicle": 2, "health": "fault"}]
    assert snap["epoch"] == 3 and snap["formation"] == "wedge" and snap["decision_maker"] == 0
    assert sum(n for k, n in snap["counters"].items() if k.startswith("rejected_")) == 1


def test_an_older_state_does_not_replace_a_newer_one():
    view = FleetView("f")
    view.on_payload(_state(1, 5.0, 0.0, 0, stamp=2.0))
    view.on_payload(_state(1, 1.0, 0.0, 0, stamp=1.0))
    assert view.snapshot()["vehicles"][0]["pose"][0] == 5.0


@pytest.mark.parametrize("argv", [
    ["status", "--fleet", "f"],  # no endpoint
    ["status", "--fleet", "a/b", "--connect", "tcp/127.0.0.1:1"],
    ["status", "--fleet", "f", "--connect", "tcp/127.0.0.1:1", "--wait", "-1"],
    ["status", "--fleet", "f", "--connect", "tcp/127.0.0.1:1", "--once"],  # nobody listens on port 1
])
def test_bad_status_arguments_exit_2(argv, capsys):
    assert main(argv) == 2
    assert capsys.readouterr().err.count("\n") == 1
