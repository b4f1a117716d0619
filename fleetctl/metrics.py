"""metrics.json: the contract documented in docs/metrics.md.

Computed from a run's ground truth only (never from the estimates the
vehicles had), so a run cannot look good by fooling itself.  JSON has no
infinity: a distance that was never defined (no world, a single vehicle) is
``null``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def settling_time(t: np.ndarray, err: np.ndarray, tol: float, in_transition: np.ndarray | None = None) -> float | None:
    """First time after which every follower's error stays within ``tol``,
    ticks of formation-change transitions (slots on the move) excepted.

    ``err[K, n]`` with NaN for vehicles that are not following at that tick.
    None if the fleet never settles (or is still outside at the last tick).
    """
    bad = np.nan_to_num(err, nan=0.0) > tol
    if in_transition is not None:
        bad &= ~in_transition[:, None]
    bad_any = bad.any(axis=1)
    if not bad_any.any():
        return float(t[0])
    last_bad = int(np.flatnonzero(bad_any)[-1])
    if last_bad == len(t) - 1:
        return None
    return float(t[last_bad + 1])


def formation_errors(
    t: np.ndarray, err: np.ndarray, in_transition: np.ndarray, settle_t: float | None, first_entry: float | None = None
) -> tuple[float | None, float | None]:
    """RMS and max follower slot error over ticks after settling, outside transitions.

    If the fleet never settles, the window starts at the first tick at which
    every follower was within tolerance at once (so a fleet that converges
    but keeps leaving its slots is measured on its steady behaviour, not on
    its start-up approach); if that never happens either, the whole run.
    """
    keep = ~in_transition
    start = settle_t if settle_t is not None else first_entry
    if start is not None:
        keep &= t >= start
    sample = err[keep]
    sample = sample[np.isfinite(sample)]
    if sample.size == 0:
        return None, None
    return float(np.sqrt(np.mean(sample**2))), float(sample.max())


def first_entry_time(t: np.ndarray, err: np.ndarray, tol: float) -> float | None:
    """First tick at which every follower is within ``tol`` at once."""
    inside = ~(np.nan_to_num(err, nan=0.0) > tol).any(axis=1)
    idx = np.flatnonzero(inside)
    return float(t[idx[0]]) if idx.size else None


def _finite_or_none(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def transition_window(t: np.ndarray, in_transition: np.ndarray, grace_s: float) -> np.ndarray:
    """Ticks of a formation change: while slots move, and ``grace_s`` after,
    the time the followers need to close the last of the gap (3 / k)."""
    out = in_transition.copy()
    ends = np.flatnonzero(in_transition[:-1] & ~in_transition[1:])
    for k in ends:
        out |= (t > t[k]) & (t <= t[k] + grace_s)
    return out


def compute_metrics(result: Any) -> dict:
    """The metrics.json object for a :class:`sim_backend.lockstep.SimResult`."""
    sc = result.scenario
    err = result.slot_error
    changing = transition_window(result.t, result.in_transition, 3.0 / min(sc.controller.k1, sc.controller.k2))
    settle = settling_time(result.t, err, sc.sim.settle_tolerance_m, changing)
    entry = first_entry_time(result.t, err, sc.sim.settle_tolerance_m)
    rms, peak = formation_errors(result.t, err, changing, settle, entry)
    c = result.contacts
    return {
        "scenario": sc.name,
        "seed": result.seed,
        "sim_time_s": float(result.t[-1]),
        "wall_time_s": round(result.wall_time_s, 4),
        "passed": bool(c.collisions == 0 and result.t[-1] >= sc.sim.duration_s - 1e-9),
        "collisions": int(c.collisions),
        "collisions_vehicle_vehicle": c.vehicle_events,
        "collisions_vehicle_world": c.world_events,
        "min_vehicle_distance_m": _finite_or_none(c.min_vehicle_distance),
        "min_clearance_m": _finite_or_none(c.min_clearance),
        "formation_rms_error_m": rms,
        "formation_max_error_m": peak,
        "settling_time_s": settle,
        "stale_follower_commands": result.stale_commands,
        "formation_changes": [ch.as_dict() for ch in result.changes],
        "events": result.events,
    }
