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

from fleetctl.core.trail import slots_along_path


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


OSC_ENTRY_S = 10.0  # entry transient skipped at the start of each narrow-section window
OSC_SMOOTH_S = 10.0
OSC_TARGET_MOVE_M = 0.5  # a lateral target that moved this much in OSC_ENTRY_S is a new entry  # centred moving average that defines a leader's "own smoothed path"


def leader_oscillation(t: np.ndarray, pose: np.ndarray, leader_of: np.ndarray, telemetry: dict, changing: np.ndarray) -> dict[int, float]:
    """Peak-to-peak lateral deviation of each (sub-)leader from its own smoothed path
    inside a narrow section: where a road boundary is within l_0 = w + d of its
    fleet with d its lateral keep (its spacing; the margin for a column) (the paper's own definition of "narrow":
    telemetry ``narrow``, or alpha_l, alpha_r > 0), outside formation changes,
    after an entry transient of OSC_ENTRY_S."""
    if len(t) < 3:
        return {}
    dt = float(t[1] - t[0])
    half = max(1, int(round(OSC_SMOOTH_S / (2.0 * dt))))
    kernel = np.ones(2 * half + 1) / (2 * half + 1)
    out: dict[int, float] = {}
    for i in np.flatnonzero((leader_of < 0).any(axis=0)):
        a_l, a_r = telemetry.get(f"alpha_l[{i}]"), telemetry.get(f"alpha_r[{i}]")
        if a_l is None or a_r is None:
            continue
        narrow = (np.nan_to_num(a_l) > 0.0) | (np.nan_to_num(a_r) > 0.0) | (np.nan_to_num(telemetry.get(f"narrow[{i}]", 0.0)) > 0.0)
        mask = narrow & ~changing & (leader_of[:, i] < 0)
        target = telemetry.get(f"n_target[{i}]")
        if target is not None:
            # a new lateral target (entering a channel, leaving it) starts a new
            # entry transient: a lane change is a manoeuvre, not an oscillation
            lag = int(round(OSC_ENTRY_S / dt))
            moved = np.zeros(len(t), dtype=bool)
            tt = np.nan_to_num(target)
            for j in range(1, lag + 1):
                moved[j:] |= np.abs(tt[j:] - tt[:-j]) > OSC_TARGET_MOVE_M
            mask &= ~moved
        starts = np.flatnonzero(mask & ~np.concatenate([[False], mask[:-1]]))
        ends = np.flatnonzero(mask & ~np.concatenate([mask[1:], [False]]))
        worst = None
        for a, b in zip(starts, ends):
            a2 = a + int(round(OSC_ENTRY_S / dt))
            if b - a2 < 2 * half + 2:
                continue  # too short to separate weaving from the path itself
            xy = pose[a:b + 1, i, :2]
            smooth = np.column_stack([np.convolve(xy[:, 0], kernel, "same"), np.convolve(xy[:, 1], kernel, "same")])
            tangent = np.gradient(smooth, axis=0)
            norm = np.linalg.norm(tangent, axis=1)
            ok = norm > 1e-9
            rel = xy - smooth
            cross = (tangent[:, 0] * rel[:, 1] - tangent[:, 1] * rel[:, 0]) / np.where(ok, norm, 1.0)
            lo, hi = a2 - a, b - a - half  # skip the entry transient and the filter's tail
            seg = cross[lo:hi][ok[lo:hi]]
            if seg.size:
                p2p = float(seg.max() - seg.min())
                worst = p2p if worst is None else max(worst, p2p)
        if worst is not None:
            out[int(i)] = worst
    return out


def target_slot_error(result: Any) -> np.ndarray:
    """(K, n) true distance of each follower from its *target* slot (the
    formation the fleet is changing to, not the slot on its way there); NaN
    for leaders."""
    target = result.target_slots
    if result.scenario.controller.slot_frame == "trail":  # a slot behind its leader is read along the leader's path
        target = target.copy()
        for j in np.unique(result.leader_of[result.leader_of >= 0]):
            ticks, who = np.nonzero((result.leader_of == j) & (target[..., 0] < 0.0))
            if ticks.size:
                target[ticks, who, 0], target[ticks, who, 1] = slots_along_path(
                    result.pose[:, j], ticks, target[ticks, who, 0], target[ticks, who, 1])
    err = np.hypot(target[..., 0] - result.lx, target[..., 1] - result.ly)
    err[result.lost] = np.nan  # a vehicle whose program is dead follows nothing
    return err


def transition_max_error(err: np.ndarray, changing: np.ndarray) -> float | None:
    """Largest target-slot error over all ticks of formation changes (+ grace)."""
    sample = err[changing]
    sample = sample[np.isfinite(sample)]
    return float(sample.max()) if sample.size else None


def mission_outcome(result: Any) -> dict:
    """Replay the scenario's :class:`~fleetctl.core.mission.MissionMonitor` over
    the recorded ground truth: the same ticks the simulator's early stop saw.
    "final" is the completion tick, or the last tick if the mission was not completed."""
    from fleetctl.core.mission import explain_block
    from fleetctl.missions import mission_monitor

    monitor = mission_monitor(result.scenario)
    k_final = len(result.t) - 1
    for k in range(len(result.t)):
        if monitor.observe(float(result.t[k]), result.pose[k], result.leader_of[k], result.target_slots[k], bool(result.in_transition[k]), result.lost[k]):
            k_final = k
            break
    done = monitor.completed_at is not None
    last = monitor.last
    return {
        "mission_completed": done,
        "time_to_complete_s": None if monitor.completed_at is None else round(monitor.completed_at, 3),
        "progress": 1.0 if done else round(last.progress, 4),
        "final_formation": result.formation[k_final] if k_final < len(result.formation) else "",
        "final_max_slot_error_m": last.max_slot_error_m,
        "final_positions_m": [[round(float(x), 3), round(float(y), 3)] for x, y in result.pose[k_final][:, :2]],
        "completion_tolerance_m": monitor.tolerance_m,
        "blocked": explain_block(monitor.blocked, result.changes, monitor.drove_on_at),
    }


def compute_metrics(result: Any) -> dict:
    """The metrics.json object for a :class:`fleetctl.runner.SimResult`."""
    sc = result.scenario
    err = target_slot_error(result)
    changing = transition_window(result.t, result.in_transition, 3.0 / min(sc.controller.k1, sc.controller.k2))
    settle = settling_time(result.t, err, sc.sim.settle_tolerance_m, changing)
    entry = first_entry_time(result.t, err, sc.sim.settle_tolerance_m)
    rms, peak = formation_errors(result.t, err, changing, settle, entry)
    c = result.contacts
    osc = leader_oscillation(result.t, result.pose, result.leader_of, result.telemetry, changing)
    mission = mission_outcome(result)
    return {
        "scenario": sc.name,
        "seed": result.seed,
        "sim_time_s": float(result.t[-1]),
        "wall_time_s": round(result.wall_time_s, 4),
        "passed": bool(c.collisions == 0 and mission["mission_completed"]),
        **mission,
        "collisions": int(c.collisions),
        "collisions_vehicle_vehicle": c.vehicle_events,
        "collisions_vehicle_world": c.world_events,
        "min_vehicle_distance_m": _finite_or_none(c.min_vehicle_distance),
        "min_clearance_m": _finite_or_none(c.min_clearance),
        "formation_rms_error_m": rms,
        "formation_max_error_m": peak,
        "transition_max_error_m": transition_max_error(err, changing),
        "settling_time_s": settle,
        "stale_follower_commands": result.stale_commands,
        "leader_lateral_oscillation_m": max(osc.values()) if osc else None,
        "leader_lateral_oscillation_by_leader_m": {str(k): round(v, 4) for k, v in osc.items()},
        "formation_changes": [ch.as_dict() for ch in result.changes],
        "events": result.events,
    }
