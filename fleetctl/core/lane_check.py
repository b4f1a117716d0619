"""Whether a widening's followers stay inside the lane on their way there.

A slot behind the leader is where its follower will be once it reaches the
point of the leader's trail that far back (:mod:`fleetctl.core.trail`): the
followers of a fleet that came back from a channel a moment ago are still
spread across the trail where the leader was, not around the leader.
:func:`wall_room` reads every slot that way while the leader drives on along
the road; :func:`straight_way_inside` asks it about the slots moved straight
to their targets.  The decision layer checks widenings with both (restores,
reshapes to a wider shape, larger spacings: ``DecisionBrain._fits_here``)
and hands :func:`wall_room` to :func:`fleetctl.core.staging.clear_transition`,
which keeps the plans that stay inside.  Judged around the leader alone, a
column restoring while its leader crawled to the mission's end, 30 m after it
came back from a channel, spread its rear followers past the wall (sweep
seed 1, 0074 and 0196).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from fleetctl.core.frenet import Route
from fleetctl.core.perception import Lane
from fleetctl.core.trail import LeaderTrail

TRAIL_CHECK_STEP_M = 0.5  # the leader's trail is read at this step when slots are checked against the walls
WALL_CHECK_POINTS = 21  # points of the followers' straight way to a wider formation checked against the walls

WallRoom = Callable[[np.ndarray, np.ndarray, float], float]


def wall_room(route: Route, trail: LeaderTrail, pose: np.ndarray, lane: Lane, slots: np.ndarray, target: np.ndarray,
              vehicle_width_m: float, lead_speed_mps: float, room_m: float) -> WallRoom:
    """``(slots[k, n, 2], tau[k], duration) -> metres``: how far inside ``lane``
    (route frame, measured at the leader) the follower nearest a wall stays
    over those slots (row 0 the leader's), asked ``tau`` seconds into a change
    that takes ``duration``; < 0 past it.

    ``slots`` and ``target`` (the change's start and end) bound how deep the
    trail is read.  Meanwhile the leader (at ``pose``) drives on along the
    road, where it is across it, at ``lead_speed_mps`` or slower as the
    decision-maker holds it to finish the change within ``room_m`` (the room
    to its stop point or the mission's end: ``DecisionBrain._change_cap``): a
    slot not yet as deep as it has driven by then, and one beside it, lies
    that far across the road from it.  Taken straight along the leader's
    heading instead, on curved roads slots were judged past the wall and plans
    that touched were taken (sweep seed 1, 0021 and 0023)."""
    x0, y0, th0 = (float(v) for v in pose[:3])
    _, n_now, _ = route.project_point(x0, y0)
    deepest = max(0.0, -float(min(slots[:, 0].min(), target[:, 0].min())))
    depths = np.linspace(0.0, deepest, max(2, int(math.ceil(deepest / TRAIL_CHECK_STEP_M)) + 1))
    behind = trail.points_back((x0, y0, th0), depths)
    behind[:, 2] = np.unwrap(behind[:, 2])
    half = 0.5 * vehicle_width_m
    lo, hi = lane.n_lo + half, lane.n_hi - half
    v_now = max(lead_speed_mps, 0.0)
    room = max(room_m, 0.0)

    def walls(at: np.ndarray, tau: np.ndarray, duration: float) -> float:
        k, n = at.shape[0], at.shape[1] - 1
        driven = v_now * np.asarray(tau, dtype=float)
        if math.isfinite(room) and duration > 0.0:
            driven = np.minimum(driven, room * np.asarray(tau, dtype=float) / duration)
        driven = np.broadcast_to(driven[:, None], (k, n)).ravel()
        lx, ly = at[:, 1:, 0].ravel(), at[:, 1:, 1].ravel()
        back = -lx - driven  # metres of trail behind the leader now (<= 0: where it has yet to drive)
        out = n_now + ly  # not on the trail yet: the leader is taken to drive on along the road where it is
        on_trail = back > 0.0
        if on_trail.any():
            b, across = back[on_trail], ly[on_trail]
            px, py, th = (np.interp(b, depths, behind[:, j]) for j in range(3))
            out[on_trail] = route.project(np.stack([px - across * np.sin(th), py + across * np.cos(th)], axis=1))[1]
        return float(min((out - lo).min(), (hi - out).min()))

    return walls


def straight_way_inside(walls: WallRoom, slots: np.ndarray, target: np.ndarray, slot_speed_mps: float) -> bool:
    """The slots moved straight at once from ``slots`` to ``target`` (at
    ``slot_speed_mps``, the longest path setting the time) stay inside the
    lane, or come no nearer a wall than they start.  Checked on the library's
    own staged path instead, restores waited for room they then lacked time
    for (sweep seed 1: 0034 blocked, 0196 ran out of time)."""
    u = np.linspace(0.0, 1.0, WALL_CHECK_POINTS)
    way = slots[None] + u[:, None, None] * (target - slots)[None]
    duration = float(np.hypot(*(target - slots).T).max()) / slot_speed_mps
    return walls(way, u * duration, duration) >= min(0.0, walls(slots[None], np.zeros(1), 0.0))
