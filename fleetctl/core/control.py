"""Leader-follower control law (paper eqs. 23-24) with saturation.

With the corrected kinematics (paper-notes.md)

    l_x' = l_y w_l - v_l + v_f cos e - d w_f sin e
    l_y' = -l_x w_l + v_f sin e + d w_f cos e

the law below makes the slot error z = (l_x* - l_x, l_y* - l_y) obey
z' = -diag(k1, k2) z exactly while no limit is hit.  We add the slot-rate
feed-forward terms (dl_x*/dt, dl_y*/dt) the paper drops by assuming constant
slots (eq. 17): formation changes move slots smoothly, and without the
feed-forward a moving slot is tracked with a lag of rate/k.

Saturation: v is clipped to [v_min, v_max] and w to [-w_max, w_max]
independently.  Clipping breaks exact linearisation, so under saturation the
error no longer decays like exp(-k t); it stays bounded because the clipped
command still points the guide point towards its slot (tests check both).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleetctl.core.geometry import Array, relative_state
from fleetctl.settings import field


@dataclass(frozen=True)
class ControllerGains:
    k1: float = field(1.0, gt=0.0, le=50.0, doc="longitudinal slot-error gain (1/s)")
    k2: float = field(1.0, gt=0.0, le=50.0, doc="lateral slot-error gain (1/s)")
    slot_frame: str = field("trail", choices=("trail", "rigid"),
                            doc="a slot behind the leader: along the leader's trail (core/trail.py), or rigid in its frame (the paper)")


@dataclass(frozen=True)
class VehicleLimits:
    guide_offset_m: float = field(0.5, gt=0.0, le=10.0, doc="d: axle midpoint to guide point (m)")
    v_max_mps: float = field(5.0, gt=0.0, le=50.0, doc="maximum forward speed (m/s)")
    v_min_mps: float = field(0.0, ge=-50.0, le=0.0, doc="minimum speed (m/s); 0 forbids reversing")
    w_max_radps: float = field(2.0, gt=0.0, le=20.0, doc="maximum yaw rate (rad/s)")


@dataclass(frozen=True)
class LawOutput:
    v: Array
    w: Array
    saturated: Array  # bool per follower: True where a limit clipped the command


def follower_law(
    follower_pose: Array,
    leader_pose: Array,
    leader_v: Array | float,
    leader_w: Array | float,
    slots: Array,
    gains: ControllerGains,
    limits: VehicleLimits,
    slot_rate: Array | None = None,
) -> LawOutput:
    """Commands (v_f, w_f) for followers at ``follower_pose[n, 3]``.

    ``leader_pose`` is (3,) or (n, 3): each follower may track its own
    (sub-)leader.  ``slots[n, 2]`` are (l_x*, l_y*), ``slot_rate`` their time
    derivative (zero when omitted).
    """
    d = limits.guide_offset_m
    lx, ly, e = relative_state(follower_pose, leader_pose, d)
    slots = np.asarray(slots, dtype=float)
    lxs, lys = slots[..., 0], slots[..., 1]
    ex, ey = lxs - lx, lys - ly
    wl = np.asarray(leader_w, dtype=float)
    vl = np.asarray(leader_v, dtype=float)
    g1 = vl - lys * wl
    g2 = lxs * wl
    a = gains.k1 * ex + ey * wl + g1
    b = -gains.k2 * ey + ex * wl - g2
    if slot_rate is not None:
        rate = np.asarray(slot_rate, dtype=float)
        a = a + rate[..., 0]
        b = b - rate[..., 1]
    c, s = np.cos(e), np.sin(e)
    v = a * c - b * s
    w = (-a * s - b * c) / d
    # minimum/maximum rather than np.clip: same result, a third of the overhead
    v_sat = np.minimum(np.maximum(v, limits.v_min_mps), limits.v_max_mps)
    w_sat = np.minimum(np.maximum(w, -limits.w_max_radps), limits.w_max_radps)
    saturated = (v_sat != v) | (w_sat != w)
    return LawOutput(v=v_sat, w=w_sat, saturated=saturated)


def follower_law_one(
    follower_pose: tuple[float, float, float],
    leader_pose: tuple[float, float, float],
    leader_v: float,
    leader_w: float,
    slot: tuple[float, float],
    gains: ControllerGains,
    limits: VehicleLimits,
    slot_rate: tuple[float, float] = (0.0, 0.0),
) -> tuple[float, float, bool]:
    """:func:`follower_law` for one follower in plain floats: (v, w, saturated).

    A follower node runs the law for its own vehicle only, where numpy's
    per-call overhead would be most of the cost (about 25 us against 2 us).
    The two implementations are checked against each other by property tests.
    """
    d = limits.guide_offset_m
    xf, yf, thf = follower_pose
    xl, yl, thl = leader_pose
    px, py = xf + d * math.cos(thf) - xl, yf + d * math.sin(thf) - yl
    cl, sl = math.cos(thl), math.sin(thl)
    lx, ly = px * cl + py * sl, -px * sl + py * cl
    e = (thf - thl + math.pi) % (2.0 * math.pi) - math.pi
    ex, ey = slot[0] - lx, slot[1] - ly
    a = gains.k1 * ex + ey * leader_w + leader_v - slot[1] * leader_w + slot_rate[0]
    b = -gains.k2 * ey + ex * leader_w - slot[0] * leader_w - slot_rate[1]
    c, s = math.cos(e), math.sin(e)
    v = a * c - b * s
    w = (-a * s - b * c) / d
    # min(max(v, lo), hi) by comparisons: the same value for every v, NaN included (lo < hi), a tenth of the cost
    v_lo, v_hi, w_hi = limits.v_min_mps, limits.v_max_mps, limits.w_max_radps
    v_sat = v_lo if v < v_lo else v_hi if v > v_hi else v
    w_sat = -w_hi if w < -w_hi else w_hi if w > w_hi else w
    return v_sat, w_sat, (v_sat != v) or (w_sat != w)
