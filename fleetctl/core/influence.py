"""Formation change influence factors (paper section 2.3, eqs. 25-40).

Pure scalar functions of measured geometry; the decision layer composes them.
Sign conventions: body frame x forward, y left, w counter-clockwise (so a
positive w turns the fleet left, away from the right boundary).  Distances
``l`` are lateral projections l = S sin(theta) (positive magnitudes, one per
side), ``k`` forward projections k = S cos(theta).

Interpretations of the printed paper (see paper-notes.md and docs/decision-layer.md):

* l_0 = w + d (eqs. 25-28), w the fleet's half-width on that side *of the
  base formation at its nominal spacing*: keeping l_0 fixed while the spacing
  shrinks avoids a feedback loop in which shrinking moves the threshold.
* eq. 30: v_0 is the initial *linear* speed; the result is clamped to
  [v_min, v_max].  eq. 29 is clamped to +/- w_max (the paper has no clamp; a
  real vehicle has one).
* eq. 31: the printed |alpha_r - alpha_l| gives no adjustment on a symmetric
  narrowing.  ``spacing_rule`` selects "sum" (default: d = d0 - C/2 (a_l + a_r),
  equal to the printed form when one side is zero), "max" (d = d0 - C max(a)),
  or "printed".  All are clamped to [d_m, d0].  With the paper's C = 1 the
  spacing moves by well under a metre before alpha reaches alpha_m, so the
  default C is *calibrated*: the C for which the rule reaches d_m exactly when
  both factors equal alpha_m (:func:`calibrated_spacing_gain`).  Pass C = 1.0 to
  get the paper's value.  :func:`fitting_spacing` is the alternative a robust
  decision layer may prefer: the spacing that exactly fits a measured free width.
* eq. 32: the condition "(alpha_r, alpha_f) > alpha_m" reads alpha_l for
  alpha_f; :func:`needs_reshape` takes "either factor" by default (a boundary is
  inside the fleet's minimum half-width on that side, which is the collision
  relevant event) and offers "both".
* eqs. 37-40: eq. 37 is written for the sub-fleet passing on the left of the
  obstacle (its relevant end is the left one, l_1 > 0 while the end is still
  left of the sub-leader).  The sub-fleet passing on the right mirrors it:
  alpha = -K3 l_2^2 while l_2 < 0, so w = w_0 + A1 alpha turns right.  An
  optional ``clearance`` (the sub-fleet's half-width on the obstacle side plus
  a margin) is added, because with the paper's form the sub-leader's centre,
  not its body, clears the end.  K3, A1 and B1 are not given by the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fleetctl.settings import field

_L_FLOOR_M = 1e-3  # a boundary at or inside the vehicle: evaluate at 1 mm, never divide by zero


@dataclass(frozen=True)
class InfluenceSettings:
    K1: float = field(1.0, gt=0.0, doc="lateral factor gain (eqs. 25-26), paper 1")
    K2: float = field(2.0, gt=0.0, doc="forward factor gain (eqs. 27-28, 38), paper 2")
    A: float = field(0.0062, ge=0.0, doc="yaw-rate gain of eq. 29, paper 0.0062 (Table 3: 0.006)")
    B: float = field(0.55, ge=0.0, doc="speed gain of eq. 30, paper 0.55 (Table 3: 0.545)")
    C: float | None = field(None, doc="spacing gain of eq. 31; unset = calibrated to reach d_m at alpha_m (paper 1)")
    A1: float = field(0.006, ge=0.0, doc="yaw-rate gain of eq. 39 (not in the paper; A of Table 3)")
    B1: float = field(0.545, ge=0.0, doc="speed gain of eq. 40 (not in the paper; B of Table 3)")
    K3: float = field(0.1, ge=0.0, doc="obstacle lateral gain of eq. 37 (not in the paper)")
    d_m: float = field(3.0, gt=0.0, doc="minimum spacing between vehicles, m")
    v_min: float = field(0.3, ge=0.0, doc="the fleet never drives slower than this, m/s")
    v_max: float = field(5.0, gt=0.0, doc="maximum linear speed, m/s")
    w_max: float = field(1.0, gt=0.0, doc="yaw rate clamp of eqs. 29 and 39, rad/s")
    spacing_rule: str = field("sum", choices=("sum", "max", "printed"), doc="form of eq. 31")
    reshape_rule: str = field("any", choices=("any", "both"), doc="eq. 32 condition on alpha_l, alpha_r")

    def __post_init__(self):
        if self.v_min > self.v_max:
            raise ValueError(f"v_min ({self.v_min}) must be <= v_max ({self.v_max})")


def influence_distance(half_width: float, spacing: float) -> float:
    """l_0 = w + d: the farthest lateral distance at which a boundary matters."""
    return half_width + spacing


def abreast_half_width(n_side: int, spacing: float, vehicle_width: float) -> float:
    """Half-width on one side of a line abreast with ``n_side`` followers there: n d + e/2."""
    return n_side * spacing + 0.5 * vehicle_width


def lateral_factor(l: float, l0: float, K1: float) -> float:
    """alpha of eqs. 25-26: K1 sqrt(1/l - 1/l0) for l < l0, else 0 (l = inf: no boundary seen)."""
    if not (l < l0):  # also catches l = inf and NaN: no measured boundary has no influence
        return 0.0
    l = max(l, _L_FLOOR_M)
    return K1 * math.sqrt(1.0 / l - 1.0 / l0)


def forward_factor(k: float, l: float, l0: float, K2: float) -> float:
    """beta of eqs. 27-28: -K2 / k^2 while the boundary is inside l0, else 0."""
    if not (l < l0):
        return 0.0
    k = max(abs(k), _L_FLOOR_M)
    return -K2 / (k * k)


def fleet_yaw_rate(w0: float, alpha_l: float, alpha_r: float, s: InfluenceSettings) -> float:
    """eq. 29: w = w0 + A (alpha_r - alpha_l), clamped to +/- w_max."""
    return _clamp(w0 + s.A * (alpha_r - alpha_l), -s.w_max, s.w_max)


def fleet_speed(v0: float, beta_l: float, beta_r: float, s: InfluenceSettings) -> float:
    """eq. 30: v = v0 + B (beta_r + beta_l), v0 the initial linear speed, clamped to [v_min, v_max]."""
    return _clamp(v0 + s.B * (beta_r + beta_l), s.v_min, s.v_max)


def alpha_limit(min_half_width: float, l0: float, K1: float) -> float:
    """eq. 32: the lateral factor when the boundary is at the fleet's minimum half-width.

    For five abreast ``min_half_width`` = 2 d_m + e/2, i.e. a road exactly
    4 d_m + e wide with the leader centred."""
    return lateral_factor(min_half_width, l0, K1)


def needs_reshape(alpha_l: float, alpha_r: float, alpha_m: float, rule: str = "any") -> bool:
    """eq. 32 condition: scaling cannot absorb the narrowing any more."""
    if rule == "both":
        return alpha_l > alpha_m and alpha_r > alpha_m
    return alpha_l > alpha_m or alpha_r > alpha_m


def calibrated_spacing_gain(d0: float, d_m: float, alpha_m: float, rule: str = "sum") -> float:
    """C such that eq. 31 (in ``rule``'s form) reaches d_m when both factors equal alpha_m.

    For "printed" the symmetric case gives nothing, so it is calibrated for one
    side at alpha_m and the other at zero."""
    if alpha_m <= 0.0:
        return 0.0
    per_alpha = {"sum": alpha_m, "max": alpha_m, "printed": alpha_m / 2.0}[rule]
    return max(d0 - d_m, 0.0) / per_alpha


def dynamic_spacing(d0: float, alpha_l: float, alpha_r: float, C: float, d_m: float, rule: str = "sum") -> float:
    """eq. 31 in the chosen form, clamped to [d_m, d0] (never below the minimum spacing)."""
    if rule == "sum":
        shrink = 0.5 * C * (alpha_l + alpha_r)
    elif rule == "max":
        shrink = C * max(alpha_l, alpha_r)
    elif rule == "printed":
        shrink = 0.5 * C * abs(alpha_r - alpha_l)
    else:
        raise ValueError(f"unknown spacing rule {rule!r}")
    return _clamp(d0 - shrink, min(d_m, d0), d0)


def fitting_spacing(free_width: float, gaps: int, vehicle_width: float, margin: float, d_m: float, d0: float) -> float:
    """Spacing at which a formation ``gaps`` spacings wide (plus one vehicle width and
    a margin on each side) exactly fills ``free_width``, clamped to [d_m, d0].

    A measured width is a direct statement of what fits, where eq. 31 is a gain
    on a nonlinear factor; the clamp at d_m means "does not fit: reshape"."""
    if gaps <= 0 or not math.isfinite(free_width):
        return d0
    return _clamp((free_width - vehicle_width - 2.0 * margin) / gaps, min(d_m, d0), d0)


def obstacle_lateral_factor(l_end: float, side: int, K3: float, clearance: float = 0.0) -> float:
    """eq. 37 (signed): the sub-fleet passing on ``side`` (+1 left, -1 right) of the obstacle.

    ``l_end`` is the lateral offset S_i sin(theta_i) of the obstacle end on that
    side.  Positive result turns left.  Zero once the end (plus clearance) is
    no longer in front of the sub-fleet."""
    if side not in (1, -1):
        raise ValueError("side must be +1 (left) or -1 (right)")
    if not math.isfinite(l_end):
        return 0.0
    reach = side * l_end + clearance
    return side * K3 * reach * reach if reach > 0.0 else 0.0


def obstacle_forward_factor(S_end: float, theta_end: float, K2: float) -> float:
    """eq. 38: beta_1 = -K2 / (S_1 cos theta_1)^2 (0 for no obstacle)."""
    if not math.isfinite(S_end):
        return 0.0
    k = max(abs(S_end * math.cos(theta_end)), _L_FLOOR_M)
    return -K2 / (k * k)


def subfleet_yaw_rate(w0: float, alpha_1: float, s: InfluenceSettings) -> float:
    """eq. 39: w_1 = w_0 + A1 alpha_1, clamped to +/- w_max."""
    return _clamp(w0 + s.A1 * alpha_1, -s.w_max, s.w_max)


def subfleet_speed(v0: float, beta_1: float, s: InfluenceSettings) -> float:
    """eq. 40: v_1 = v_0 + B1 beta_1, clamped to [v_min, v_max]."""
    return _clamp(v0 + s.B1 * beta_1, s.v_min, s.v_max)


def channel_width(boundary_lateral: float, end_lateral: float) -> float:
    """eqs. 35-36 with signs: |free lateral gap| between a boundary and the obstacle end on that side."""
    return abs(boundary_lateral - end_lateral)


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x
