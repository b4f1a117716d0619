"""Leader-frame geometry (paper eqs. 1-2, corrected as in paper-notes.md).

Conventions used everywhere in fleetctl: a world frame that is ENU-like
(x east, y north, heading theta counter-clockwise from +x, radians), a vehicle
pose (x, y, theta) at the midpoint of its wheel axle, and a *guide point* at
distance d ahead of the axle.  (l_x, l_y) are the coordinates of a follower's
guide point in its leader's body frame (x forward, y left).

All functions broadcast over leading axes so one call serves a whole fleet.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def wrap_angle(a: ArrayLike) -> Array:
    """Wrap angles to [-pi, pi)."""
    a = np.asarray(a, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def guide_point(pose: ArrayLike, d: float) -> Array:
    """World position of the guide point of vehicles ``pose[..., (x, y, theta)]``."""
    p = np.asarray(pose, dtype=float)
    th = p[..., 2]
    return np.stack([p[..., 0] + d * np.cos(th), p[..., 1] + d * np.sin(th)], axis=-1)


def world_to_leader(points: ArrayLike, leader_pose: ArrayLike) -> Array:
    """World points ``[..., (x, y)]`` into the leader's body frame (eqs. 1-2)."""
    pts = np.asarray(points, dtype=float)
    lp = np.asarray(leader_pose, dtype=float)
    dx = pts[..., 0] - lp[..., 0]
    dy = pts[..., 1] - lp[..., 1]
    c, s = np.cos(lp[..., 2]), np.sin(lp[..., 2])
    return np.stack([dx * c + dy * s, -dx * s + dy * c], axis=-1)


def leader_to_world(local: ArrayLike, leader_pose: ArrayLike) -> Array:
    """Inverse of :func:`world_to_leader`."""
    loc = np.asarray(local, dtype=float)
    lp = np.asarray(leader_pose, dtype=float)
    c, s = np.cos(lp[..., 2]), np.sin(lp[..., 2])
    x = lp[..., 0] + loc[..., 0] * c - loc[..., 1] * s
    y = lp[..., 1] + loc[..., 0] * s + loc[..., 1] * c
    return np.stack([x, y], axis=-1)


def relative_state(follower_pose: ArrayLike, leader_pose: ArrayLike, d: float) -> tuple[Array, Array, Array]:
    """(l_x, l_y, e_theta) of followers relative to their leaders.

    e_theta = theta_f - theta_l, wrapped.  ``leader_pose`` broadcasts against
    ``follower_pose`` so each follower may have its own leader (sub-fleets).
    """
    fp = np.asarray(follower_pose, dtype=float)
    lp = np.asarray(leader_pose, dtype=float)
    # guide_point then world_to_leader, written out: this runs every control
    # tick for every follower, and the intermediate stacks were half its cost
    thf, thl = fp[..., 2], lp[..., 2]
    dx = fp[..., 0] + d * np.cos(thf) - lp[..., 0]
    dy = fp[..., 1] + d * np.sin(thf) - lp[..., 1]
    c, s = np.cos(thl), np.sin(thl)
    return dx * c + dy * s, -dx * s + dy * c, wrap_angle(thf - thl)


def slots_where_they_stand(leader_of: np.ndarray, poses: np.ndarray, d: float, fallback: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Every follower's slot (guide point in its leader's frame) where it stands
    now, and the followers so placed; ``fallback``'s row where the follower or
    its leader has no known pose (NaN), and for the leaders (``leader_of < 0``).
    What a formation is re-anchored on when nobody must move (a merge, a
    takeover, a fleet held before a wreck)."""
    slots = np.array(fallback, dtype=float)
    known = np.isfinite(poses).all(axis=1)
    placed = []
    for i in np.flatnonzero(leader_of >= 0).tolist():
        lead = int(leader_of[i])
        if known[i] and known[lead]:
            lx, ly, _ = relative_state(poses[i], poses[lead], d)
            slots[i] = (float(lx), float(ly))
            placed.append(i)
    return slots, placed


def slot_pose_world(slots: ArrayLike, leader_pose: ArrayLike, d: float) -> Array:
    """Axle pose (x, y, theta) a follower would have sitting exactly in ``slots``
    with the leader's heading: used to place vehicles and to draw targets."""
    gp = leader_to_world(slots, leader_pose)
    lp = np.asarray(leader_pose, dtype=float)
    th = np.broadcast_to(lp[..., 2], gp.shape[:-1])
    return np.stack([gp[..., 0] - d * np.cos(th), gp[..., 1] - d * np.sin(th), th], axis=-1)
