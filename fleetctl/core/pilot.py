"""One (sub-)fleet's perception and steering, run by its own leader.

The decision-maker's brain (:class:`~fleetctl.core.decision.DecisionBrain`)
decides what the fleet is (formation, spacing, split, merge); each (sub-)fleet
leader senses the road with its own scanner and steers itself with a
:class:`SubFleetPilot` (eqs. 25-30, 38, 40 through :func:`steer`).  The
decision-maker pilots its own (sub-)fleet in its own brain; after a split a
promoted leader runs a pilot in its own vehicle program, on the
:class:`SubFleetOrder` the decision-maker sends it (formation, spacing, side,
footprint, the along-road gap to close), and answers with a
:class:`SubFleetReport` (its lane, whether an obstacle is ahead, its factors),
which the decision-maker reads through a :class:`RemotePilot` to scale the
sub-fleet and to decide the merge.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fleetctl.core.decision_settings import DecisionSettings
from fleetctl.core.frenet import Route
from fleetctl.core.influence import obstacle_forward_factor
from fleetctl.core.interfaces import RangeScan
from fleetctl.core.perception import Lane, LeaderPerception
from fleetctl.core.steering import CommandSmoother, steer


class SubFleetOrder(NamedTuple):
    """What the decision-maker tells a sub-fleet leader to pilot."""

    formation: str
    spacing: float
    side: str | None  # the channel side it takes ("left" / "right"), None: the fleet's own lane
    w_l: float  # footprint half-widths of the sub-fleet (now and after its change, the larger)
    w_r: float
    n_pref: float  # lateral position it prefers in the route frame (where it was when split)
    gap_m: float  # metres behind (> 0) or ahead (< 0) of its base-formation place along the road


class SubFleetReport(NamedTuple):
    """What a sub-fleet leader's pilot tells the decision-maker (NaN: not known yet)."""

    n_lo: float  # its lane in the route frame
    n_hi: float
    obstacle_ahead: bool  # an obstacle confirmed within the decision's trigger distance
    n: float  # its own lateral position
    n_target: float
    alpha_l: float
    alpha_r: float
    beta: float
    W_1: float = math.nan
    W_2: float = math.nan


class SubFleetPilot:
    def __init__(self, route: Route, settings: DecisionSettings, width_margin_m: float, baseline: bool = False):
        self.route = route
        self.settings = settings
        self.width_margin_m = width_margin_m
        self.baseline = baseline
        self.perception = LeaderPerception(route, settings.corridor, settings.estimator)
        self.tan_theta = math.tan(math.radians(settings.estimator.theta_deg))
        self.smoother = CommandSmoother(settings.steering)
        self.telemetry: dict[str, float] = {}

    def sense(self, scan: RangeScan, pose: np.ndarray, footprint: tuple[float, float], side: str | None, n_pref: float) -> None:
        """Digest the leader's newest scan: the free lane that fits the footprint."""
        _, n_now, _ = self.route.heading_error(pose)
        fit = footprint[0] + footprint[1] + 2.0 * self.width_margin_m
        self.perception.update(scan, pose, n_now if side is None else n_pref, side, self.settings.lane_min_width_m, fit)

    def command(self, pose: np.ndarray, speed: tuple[float, float], dt: float, footprint: tuple[float, float], spacing: float, gap_m: float) -> tuple[float, float]:
        """(v, w) along the route between the perceived lane's bounds, smoothed."""
        v, w = self._steer(pose, footprint, spacing, gap_m)
        return self.smoother(v, w, dt, float(speed[0]), float(speed[1]))

    def _steer(self, pose: np.ndarray, footprint: tuple[float, float], spacing: float, gap_m: float) -> tuple[float, float]:
        s = self.settings
        s_now, n_now, psi = self.route.heading_error(pose)
        v0 = s.cruise_speed_mps
        ahead = self.route.heading_at(s_now + v0 * s.steering.lookahead_s)
        turn = (ahead - self.route.heading_at(s_now) + math.pi) % (2 * math.pi) - math.pi
        route_w = turn / max(s.steering.lookahead_s, 1e-3)
        lane = self.perception.lane
        if self.baseline or lane is None:
            # no perception (baseline, or before the first scan): hold the lateral position
            out = steer(n_now, psi, route_w, n_now - 1e3, n_now + 1e3, 1.0, 1.0, 1.0, v0, 0.0, s.influence, s.steering, self.tan_theta)
            self.telemetry = {"n": n_now}
            return out.v, out.w
        w_l, w_r = footprint
        beta1 = 0.0
        road = self.perception.road
        clear = 2.0 * self.width_margin_m  # keep slowing until the fleet clears it with margin
        if road is not None and road.obstacle_valid and road.l_2 < w_l + clear and road.l_1 > -(w_r + clear):
            # eq. 38 while the obstacle is in this (sub-)fleet's path; once the
            # fleet is beside it, in its own channel, it no longer slows it
            beta1 = min(obstacle_forward_factor(road.S_1, road.theta_1, s.influence.K2), obstacle_forward_factor(road.S_2, road.theta_2, s.influence.K2))
        out = steer(n_now, psi, route_w, lane.n_lo, lane.n_hi, w_l, w_r, spacing, v0, beta1, s.influence, s.steering, self.tan_theta)
        # split: close the along-road gap between the sub-fleets.  Scaling the
        # steering speed (not adding to it) keeps every slow-down the factors
        # ask for near a boundary or the obstacle, and bounds the speed by
        # v_0 + catch_up_mps.
        dv = min(max(s.catch_up_gain * gap_m, -s.catch_up_mps), s.catch_up_mps)
        v = out.v * (v0 + dv) / v0
        self.telemetry = {
            "alpha_l": out.alpha_l, "alpha_r": out.alpha_r, "beta": out.beta, "spacing": spacing,
            "lane_width": lane.width, "n": n_now, "n_target": out.n_target, "gap": gap_m,
        }
        channels = self.perception.channels(n_now, w_l, w_r)  # [faithful] what the split is decided on
        self.telemetry.update({"W_1": channels[0].width if channels else math.nan, "W_2": channels[1].width if channels else math.nan})
        return v, out.w

    def report(self) -> SubFleetReport:
        lane, tel = self.perception.lane, self.telemetry
        nan = math.nan
        return SubFleetReport(
            lane.n_lo if lane else nan, lane.n_hi if lane else nan,
            self.perception.obstacle_ahead(self.settings.obstacle_trigger_m),
            tel.get("n", nan), tel.get("n_target", nan), tel.get("alpha_l", nan), tel.get("alpha_r", nan),
            tel.get("beta", nan), tel.get("W_1", nan), tel.get("W_2", nan),
        )


class RemotePerception:
    """The decision-maker's view of a sub-fleet leader's perception: its last report."""

    def __init__(self) -> None:
        self.lane: Lane | None = None
        self.road = None
        self.gaps: list = []
        self._obstacle = False

    def update(self, report: SubFleetReport, t: float) -> None:
        ok = math.isfinite(report.n_lo) and math.isfinite(report.n_hi) and report.n_lo < report.n_hi
        self.lane = Lane(report.n_lo, report.n_hi, t) if ok else None
        self._obstacle = bool(report.obstacle_ahead)

    def obstacle_ahead(self, within_m: float) -> bool:
        return self._obstacle  # judged by the pilot at the decision's own trigger distance


class RemotePilot:
    """A (sub-)fleet another vehicle pilots, seen through its reports."""

    def __init__(self) -> None:
        self.perception = RemotePerception()
        self.telemetry: dict[str, float] = {}

    def update(self, report: SubFleetReport, t: float) -> None:
        self.perception.update(report, t)
        lane = self.perception.lane
        self.telemetry = {
            "alpha_l": report.alpha_l, "alpha_r": report.alpha_r, "beta": report.beta, "n": report.n,
            "n_target": report.n_target, "lane_width": lane.width if lane else math.nan, "W_1": report.W_1, "W_2": report.W_2,
        }
