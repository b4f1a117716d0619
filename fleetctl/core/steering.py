"""A (sub-)leader's speed and yaw rate from its lane (paper eqs. 25-30, 37-40).

The factor field of eqs. 25-26 pushes the fleet away from a boundary that is
closer than l_0 = w + d.  Used directly as a yaw rate (eq. 29) it makes the
lateral motion an undamped oscillator whose stiffness grows without bound as
l -> l_0 (d alpha / dl is infinite there): the oscillation the paper reports
and leaves open.  We keep the field's *equilibrium* and drive to it with a
damped law instead:

* the equilibrium: the fleet's footprint (half-widths w_l, w_r) keeps at
  least ``spacing`` (the paper's d in l_0 = w + d) from each boundary; if the
  lane is too narrow for that, the footprint is centred.  Where no boundary is
  within reach, the fleet goes to its preferred place (the pilot's: the route
  for the whole fleet, its place in the formation for a split sub-fleet), or
  holds its lateral position without one;
* the law: a desired heading relative to the route, atan(k_n (n* - n) / v),
  clipped, tracked by a proportional yaw-rate loop on top of the route's own
  turning.  With k_psi well above k_n the lateral error decays like exp(-k_n t)
  without overshoot.

Speed is eq. 30 with the forward factors beta (eqs. 27-28) and the obstacle's
beta_1 (eq. 38), clamped to [v_min, v_max].  The paper's B is tuned for its own
units (paper-notes.md); the default below is calibrated so a 12 m road costs
the five-abreast fleet about a third of its speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fleetctl.core import influence
from fleetctl.settings import field


@dataclass(frozen=True)
class SteeringSettings:
    lateral_gain: float = field(0.15, gt=0.0, le=5.0, doc="k_n: rate at which the lateral error closes (1/s)")
    heading_gain: float = field(1.5, gt=0.0, le=20.0, doc="k_psi: heading loop gain (1/s)")
    max_heading_offset_deg: float = field(15.0, gt=0.0, le=60.0, doc="largest heading off the route while moving laterally")
    lookahead_s: float = field(1.0, ge=0.0, le=10.0, doc="route heading taken this far ahead (anticipates bends)")
    deadband_m: float | None = field(None, ge=0.0, le=1.0, doc="lateral errors below this are not steered (noise); absent: a fortieth of the vehicle width (0.05 m for 2 m vehicles)")
    accel_mps2: float = field(0.3, gt=0.0, le=10.0, doc="the fleet's speed changes at most this fast: followers with lagging actuators keep up")
    brake_mps2: float = field(1.0, gt=0.0, le=10.0, doc="the hardest a leader brakes to stop before a surface first seen nearer than accel_mps2 would stop it in; keep it within the vehicle's actuator accel_max_mps2")
    yaw_filter_s: float = field(0.5, ge=0.0, le=5.0, doc="time constant smoothing the leader's yaw rate: rear followers amplify its jitter by l_x / d")


class CommandSmoother:
    """Rate-limits v and low-passes w of one leader's commands.

    A follower at l_x behind its leader must move sideways at l_x * w_l when the
    leader turns, which its guide point (offset d) turns into a yaw rate of
    l_x / d times the leader's: 10x for l_x = -5, d = 0.5.  Sensor noise in the
    leader's steering would be amplified the same way, so it is filtered here."""

    def __init__(self, st: SteeringSettings):
        self.st = st
        self.last: tuple[float, float] | None = None

    def __call__(self, v: float, w: float, dt: float, v_now: float, w_now: float, v_stop: float = math.inf) -> tuple[float, float]:
        """The smoothed (v, w).  ``v_stop``: the fastest the leader may drive and
        still stop before the surface ahead; when the smoothed speed is above it,
        the speed comes down at ``brake_mps2``.  A scanner's rays resolve a narrow
        fleet's strip only near it: 0.6 m robots first saw the walls of a
        narrowing in their 1.6 m strip 5.8 m ahead, at 1.8 m/s, and, slowing at
        accel_mps2, stopped 0.85 m into the stretch where their margin no
        longer fitted (sweep seed 1, world 0154)."""
        if self.last is None or not (math.isfinite(self.last[0]) and math.isfinite(self.last[1])):
            # start from the measured speeds; a vehicle whose speed is not known yet (no pose on the
            # first real-time ticks: NaN) starts from rest, or one NaN would hold the command forever
            self.last = (v_now if math.isfinite(v_now) else 0.0, w_now if math.isfinite(w_now) else 0.0)
        lv, lw = self.last
        dv = self.st.accel_mps2 * dt
        v = min(max(v, lv - dv), lv + dv)
        if v > v_stop:
            v = max(v_stop, lv - self.st.brake_mps2 * dt)
        if self.st.yaw_filter_s > 0.0:
            w = lw + (w - lw) * (1.0 - math.exp(-dt / self.st.yaw_filter_s)) if dt > 0.0 else lw
        self.last = (v, w)
        return v, w


@dataclass(frozen=True)
class SteeringOutput:
    v: float
    w: float
    n_target: float
    alpha_l: float
    alpha_r: float
    beta: float


def lateral_target(n: float, n_lo: float, n_hi: float, w_l: float, w_r: float, keep_m: float) -> float:
    """The equilibrium lateral position in a lane [n_lo, n_hi] (route frame)."""
    lo = n_lo + w_r + keep_m
    hi = n_hi - w_l - keep_m
    if lo <= hi:
        return min(max(n, lo), hi)
    return 0.5 * ((n_lo + w_r) + (n_hi - w_l))


def boundary_distances(n: float, n_lo: float, n_hi: float, w_l: float, w_r: float, spacing: float) -> tuple[float, float, float]:
    """(l_l, l_r, l_0) of eqs. 25-28 for a fleet at lateral ``n`` in lane [n_lo, n_hi].

    The paper measures l from the leader, who sits at the centre of its
    symmetric fleet.  A sub-fleet is not symmetric about its leader, so l is
    measured from the centre of the footprint (half-widths w_l, w_r) and
    l_0 = W + d uses its half-width W: the same numbers for the paper's fleet,
    the right ones for a sub-fleet."""
    centre, half = n + 0.5 * (w_l - w_r), 0.5 * (w_l + w_r)
    l_l, l_r = n_hi - centre, centre - n_lo
    # A fleet still moving into its lane (a sub-fleet heading for its channel)
    # can have a bound on the wrong side of its centre: that is a manoeuvre, not
    # a road pressing in, so it exerts no factor (inf: "no boundary").
    return (l_l if l_l > 0.0 else math.inf), (l_r if l_r > 0.0 else math.inf), influence.influence_distance(half, spacing)


def steer(
    n: float,
    heading_err: float,
    route_turn_w: float,
    n_lo: float,
    n_hi: float,
    w_l: float,
    w_r: float,
    spacing: float,
    v0: float,
    beta_extra: float,
    ist: influence.InfluenceSettings,
    st: SteeringSettings,
    tan_theta: float,
    n_pref: float | None = None,
    squeeze_m: float | None = None,
) -> SteeringOutput:
    """(v, w) of a leader at lateral ``n`` with heading error ``heading_err`` (rad,
    relative to the route) in lane [n_lo, n_hi].  ``n_pref``: the lateral
    place it returns to where the lane allows (the route, 0, for the whole
    fleet; a split sub-fleet's place in the formation); None: it holds its
    lateral position.  ``spacing`` is the d the
    lateral equilibrium keeps from a boundary; ``squeeze_m`` the d of the
    factors' l_0 = W + d (None: ``spacing``)."""
    l_l, l_r, l0 = boundary_distances(n, n_lo, n_hi, w_l, w_r, spacing if squeeze_m is None else squeeze_m)
    a_l = influence.lateral_factor(l_l, l0, ist.K1)
    a_r = influence.lateral_factor(l_r, l0, ist.K1)
    # k: forward projection of the +/-theta ray that meets a boundary at lateral l
    b_l = influence.forward_factor(l_l / tan_theta, l_l, l0, ist.K2)
    b_r = influence.forward_factor(l_r / tan_theta, l_r, l0, ist.K2)
    v = min(max(v0 + ist.B * (b_l + b_r) + ist.B1 * beta_extra, ist.v_min), ist.v_max)
    target = lateral_target(n if n_pref is None else n_pref, n_lo, n_hi, w_l, w_r, spacing)
    err = target - n
    if abs(err) < st.deadband_m:
        err = 0.0
    psi_max = math.radians(st.max_heading_offset_deg)
    psi_d = max(-psi_max, min(psi_max, math.atan2(st.lateral_gain * err, max(v, 0.2))))
    w = route_turn_w + st.heading_gain * (psi_d - heading_err)
    w = max(-ist.w_max, min(ist.w_max, w))
    return SteeringOutput(v, w, target, a_l, a_r, b_l + b_r)
