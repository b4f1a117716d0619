"""Latency compensation: predict a stamped leader state forward to "now".

The leader broadcasts (pose, v, w) stamped with its own clock.  By the time a
follower acts on it the leader has moved on; with 100 ms of link latency at
1 m/s that is 10 cm of slot error, more on turns.  We integrate the unicycle
forward at constant (v, w) over the message age (an exact arc, not an Euler
step).  Ages are clamped to ``max_age_s``: a stale message is a fault for the
watchdog to handle, not something to extrapolate indefinitely.
"""

from __future__ import annotations

import math

import numpy as np

from fleetctl.core.geometry import Array, wrap_angle


def integrate_unicycle(pose: Array, v: Array | float, w: Array | float, dt: Array | float) -> Array:
    """Exact constant-(v, w) motion of axle poses ``pose[..., 3]`` over ``dt``."""
    p = np.asarray(pose, dtype=float)
    v = np.asarray(v, dtype=float)
    w = np.asarray(w, dtype=float)
    dt = np.asarray(dt, dtype=float)
    th = p[..., 2]
    dth = w * dt
    # chord form, dist = v dt sin(h)/h: exact for any w and well conditioned as w -> 0
    half = 0.5 * dth
    safe = np.where(half == 0.0, 1e-20, half)  # sin(h)/h is exact to rounding down to tiny h
    dist = v * dt * (np.sin(safe) / safe)
    mid = th + half
    # the physics steps a fleet every few milliseconds: skip broadcast_shapes when the shapes agree
    out = np.empty(p.shape if dist.shape == th.shape else np.broadcast_shapes(p.shape, dist.shape + (3,)))
    out[..., 0] = p[..., 0] + dist * np.cos(mid)
    out[..., 1] = p[..., 1] + dist * np.sin(mid)
    out[..., 2] = wrap_angle(th + dth)
    return out


def integrate_unicycle_one(x: float, y: float, th: float, v: float, w: float, dt: float) -> tuple[float, float, float]:
    """:func:`integrate_unicycle` of one pose in plain floats, the same operations
    in the same order (so the same result to the bit): for fleets so small
    that numpy's per-call overhead is most of a physics step.  ``math`` raises
    ValueError on an infinite angle where numpy gives NaN."""
    dth = w * dt
    half = 0.5 * dth
    safe = 1e-20 if half == 0.0 else half
    dist = v * dt * (math.sin(safe) / safe)
    mid = th + half
    return x + dist * math.cos(mid), y + dist * math.sin(mid), (th + dth + math.pi) % (2.0 * math.pi) - math.pi


def predict_leader(
    pose: Array, v: Array | float, w: Array | float, stamp_s: Array | float, now_s: float, max_age_s: float = 0.5
) -> Array:
    """Leader pose at ``now_s`` from a state stamped at ``stamp_s`` (leader clock,
    assumed synchronised to ours to well under the latency)."""
    age = np.clip(now_s - np.asarray(stamp_s, dtype=float), 0.0, max_age_s)
    return integrate_unicycle(pose, v, w, age)


def predict_leader_one(
    pose: tuple[float, float, float], v: float, w: float, stamp_s: float, now_s: float, max_age_s: float = 0.5
) -> tuple[float, float, float]:
    """:func:`predict_leader` for one leader in plain floats (the follower node's hot path)."""
    age = now_s - stamp_s  # clamped to [0, max_age_s] as min(max(...)) does, without two builtin calls
    if age < 0.0:
        age = 0.0
    elif age > max_age_s:
        age = max_age_s
    half = 0.5 * w * age
    k = 1.0 - half * half / 6.0 if abs(half) < 1e-4 else math.sin(half) / half
    dist = v * age * k
    mid = pose[2] + half
    th = (pose[2] + 2.0 * half + math.pi) % (2.0 * math.pi) - math.pi
    return pose[0] + dist * math.cos(mid), pose[1] + dist * math.sin(mid), th
