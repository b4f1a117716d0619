"""Formation change influence factors (paper section 2.3, eqs. 25-40).

Pure scalar functions of measured geometry; the decision layer composes them.
Sign conventions: body frame x forward, y left.  Distances ``l`` are lateral
projections l = S sin(theta) (positive magnitudes, one per side), ``k`` forward
projections k = S cos(theta).

What each equation drives (docs/decision-layer.md has the table):

* eqs. 25-28 (:func:`lateral_factor`, :func:`forward_factor`): evaluated by
  :func:`fleetctl.core.steering.steer` for every (sub-)leader each tick.
  l_0 = w + d (:func:`influence_distance`) has one definition: w the
  (sub-)fleet's half-width on that side and d its spacing, *as the fleet is*
  (the paper's l_l0 = w_l + d of Figs. 5 and 9); the factors are telemetered
  as ``alpha_l`` / ``alpha_r`` and feed eq. 31.
* eq. 30 with eq. 40's term (v = v_0 + B (beta_l + beta_r) + B1 beta_1,
  clamped to [v_min, v_max]; v_0 the initial *linear* speed): ``steer``.
  eq. 38 is :func:`obstacle_forward_factor`.
* eq. 31 (:func:`dynamic_spacing`) bounds the spacing of the current
  formation (decision.py).  The printed |alpha_r - alpha_l| gives no
  adjustment on a symmetric narrowing, so ``spacing_rule`` selects "sum"
  (default: d = d0 - C/2 (a_l + a_r), equal to the printed form when one side
  is zero), "max" (d = d0 - C max(a)) or "printed"; always clamped to
  [d_m, d0].  C defaults to the gain that reaches d_m exactly when both
  factors equal alpha_m (:func:`calibrated_spacing_gain`); the paper's C = 1
  moves the spacing by well under a metre.
* eq. 32 (:func:`alpha_limit`): alpha_m, the factor when the boundary is at the
  fleet's minimum half-width (spacing d_m, so l_0 = w(d_m) + d_m).  It
  calibrates C; the reshape itself is decided on the measured free width (the
  same event for a centred fleet, see docs/decision-layer.md).
* eqs. 29, 37, 39 are replaced by a damped lateral law to the factor field's
  equilibrium (steering.py), and eqs. 33-36 by the free gaps over the
  look-ahead (corridor.py, perception.py): see docs/decision-layer.md.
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
    B: float = field(0.55, ge=0.0, doc="speed gain of eq. 30, paper 0.55 (Table 3: 0.545)")
    C: float | None = field(None, doc="spacing gain of eq. 31; unset = calibrated to reach d_m at alpha_m (paper 1)")
    B1: float = field(0.545, ge=0.0, doc="speed gain of eq. 40 (not in the paper; B of Table 3)")
    v_min: float = field(0.3, ge=0.0, doc="the fleet never drives slower than this, m/s")
    v_max: float = field(5.0, gt=0.0, doc="maximum linear speed, m/s")
    w_max: float = field(1.0, gt=0.0, doc="a (sub-)leader's yaw rate command is clamped to +/- this, rad/s")
    spacing_rule: str = field("sum", choices=("sum", "max", "printed"), doc="form of eq. 31")

    def __post_init__(self):
        if self.v_min > self.v_max:
            raise ValueError(f"v_min ({self.v_min}) must be <= v_max ({self.v_max})")


def influence_distance(half_width: float, spacing: float) -> float:
    """l_0 = w + d: the farthest lateral distance at which a boundary matters."""
    return half_width + spacing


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


def alpha_limit(min_half_width: float, l0: float, K1: float) -> float:
    """eq. 32: the lateral factor when the boundary is at the fleet's minimum half-width.

    For five abreast ``min_half_width`` = 2 d_m + e/2, i.e. a road exactly
    4 d_m + e wide with the leader centred."""
    return lateral_factor(min_half_width, l0, K1)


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


def obstacle_forward_factor(S_end: float, theta_end: float, K2: float) -> float:
    """eq. 38: beta_1 = -K2 / (S_1 cos theta_1)^2 (0 for no obstacle)."""
    if not math.isfinite(S_end):
        return 0.0
    k = max(abs(S_end * math.cos(theta_end)), _L_FLOOR_M)
    return -K2 / (k * k)


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x
