"""A recorded lockstep run back into a :class:`~fleetctl.runner.SimResult`.

The run's per-tick ground truth (/sim/truth) and plan (/decision) go through
the runner's own per-tick recorder, so the arrays, the telemetry padding and
the derived relative states are built by the same code as in the original
run, from the same floats; metrics and plots computed from the result are
the original run's.  The scenario is parsed again from the text the
recording holds (so a scenario file edited since does not change a replay).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from fleetctl.recording.channels import DECISION, SIM_END, SIM_START, SIM_TRUTH
from fleetctl.recording.decision import plan_from_json
from fleetctl.recording.mcap_file import read_messages
from fleetctl.recording.recorder import number
from fleetctl.recording.sim_recorder import CONTACT_FIELDS
from fleetctl.runner import SimResult, _Recorder
from fleetctl.scenario import parse_scenario, with_vehicles
from fleetctl.settings import SettingsError


def _scenario(start: dict, where: str):
    if not start["scenario_toml"]:
        raise SettingsError(where, f"{SIM_START} scenario_toml", "empty: the run's scenario was built in code, not read from a file")
    try:
        table = tomllib.loads(start["scenario_toml"])
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(where, f"{SIM_START} scenario_toml", str(exc)) from None
    sc = parse_scenario(table, source=start.get("source") or where)
    if start.get("source_dir") and Path(start["source_dir"]).is_dir():
        object.__setattr__(sc, "source_dir", start["source_dir"])  # route and formation files next to the scenario
    if start.get("vehicles") is not None:
        sc = with_vehicles(sc, int(start["vehicles"]))
    return sc


def load_sim_result(path: str | Path) -> SimResult:
    """The :class:`SimResult` of the lockstep run recorded in ``path``; SettingsError naming the file and the channel."""
    where = str(path)
    start = end = None
    truth: dict[int, dict] = {}
    plans: dict[int, dict] = {}
    try:
        messages, info = read_messages(path)
        for m in messages:
            if m.topic == SIM_TRUTH:
                obj = m.json()
                truth[int(obj["tick"])] = obj
            elif m.topic == DECISION:
                obj = m.json()
                if "tick" in obj:
                    plans[int(obj["tick"])] = obj
            elif m.topic == SIM_START:
                start = m.json()
            elif m.topic == SIM_END:
                end = m.json()
    except OSError as exc:
        raise SettingsError(where, "file", str(exc)) from None
    except (ValueError, KeyError, TypeError) as exc:  # a message that is not what our schema says
        raise SettingsError(where, "message", f"{type(exc).__name__}: {exc}") from None
    if start is None:
        raise SettingsError(where, SIM_START, "missing: not a recording of `fleetctl sim`" + (f" ({info['error']})" if info["truncated"] else ""))
    if end is None:
        raise SettingsError(where, SIM_END, "missing: the run did not finish (killed?); its metrics cannot be rebuilt")
    ticks = int(end["ticks"])
    missing = [k for k in range(ticks) if k not in truth or k not in plans]
    if missing:
        raise SettingsError(where, SIM_TRUTH, f"{len(missing)} of {ticks} ticks missing, first {missing[0]}")
    try:
        return _rebuild(_scenario(start, where), start, end, truth, plans, ticks)
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        raise SettingsError(where, "message", f"{type(exc).__name__}: {exc}") from None


def _rebuild(sc, start: dict, end: dict, truth: dict, plans: dict, ticks: int) -> SimResult:
    n = int(start["fleet_size"])
    rec = _Recorder(ticks, n)
    for k in range(ticks):
        tr = truth[k]
        physics = SimpleNamespace(pose=np.array([[number(v) for v in row] for row in tr["pose"]]),
                                  v=np.array([number(v) for v in tr["v"]]), w=np.array([number(v) for v in tr["w"]]))
        lost = np.zeros(n, dtype=bool)
        lost[tr.get("lost", [])] = True
        rec.record(k, SimpleNamespace(physics=physics), plan_from_json(plans[k]), lost)
    contacts = SimpleNamespace(**{name: number(end["contacts"][name]) for name in CONTACT_FIELDS}, events=end["contact_events"])
    for name in ("collisions", "vehicle_events", "world_events"):
        setattr(contacts, name, int(getattr(contacts, name)))
    return rec.result(sc, int(start["seed"]), float(start["control_period_s"]), contacts, float(end["wall_time_s"]), int(end["stale_commands"]),
                      end["events"])
