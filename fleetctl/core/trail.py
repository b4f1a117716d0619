"""A leader's trail: where a follower's slot behind its leader lies on a curve.

The paper's slots (l_x*, l_y*) are rigid in the leader's frame.  On a curve of
curvature k that puts a column's follower x metres back on the tangent, about
x^2 k / 2 off the leader's path (outside it on the curve, inside where the
leader leaves it): in a curved channel with half a metre a side, into the wall.
A follower of ``slot_frame = "trail"`` reads a slot behind its leader along the
leader's trail instead: the point |l_x*| metres of path back, offset l_y*
across the leader's heading *there*, expressed in the leader's frame now.  The
control law (eqs. 23-24) then tracks that point as it would any slot.

- On a straight trail it is the rigid slot; a slot beside or ahead of the
  leader (l_x* >= 0) stays rigid, so the two agree where they meet.
- A leader turning on the spot leaves its column standing (the trail does not
  move), where rigid slots swing the tail around.
- Where the trail is shorter than the slot is deep (a new leader, the start),
  it is extended straight back from its oldest point along the heading there:
  rigid, until the leader has driven that far.  A leader that backs up (a
  step against its heading) starts a new trail: its old track is not behind it.

Pure: the follower feeds it the leader states it accepts, in order.
"""

from __future__ import annotations

import math
from bisect import bisect_left

import numpy as np


MIN_STEP_M = 0.2  # a trail point per this much path: 200 points cover a 40 m column
MIN_SPAN_M = 60.0  # path always kept: a slot that moves back in a reshape finds the trail already there
SPAN_MARGIN_M = 5.0  # path kept beyond the deepest slot asked for


class LeaderTrail:
    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        self._x: list[float] = []
        self._y: list[float] = []
        self._th: list[float] = []
        self._s: list[float] = []  # path length at each point (grows from 0)
        self._span = MIN_SPAN_M  # path to keep: at least the deepest slot asked for, plus the margin

    def __len__(self) -> int:
        return len(self._s)

    def add(self, x: float, y: float, theta: float) -> None:
        """A leader pose, in the order the leader reported them."""
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)):
            return  # a pose that is no place: the trail goes on from the last good one
        xs, ys, ss = self._x, self._y, self._s
        if xs:
            step = math.hypot(x - xs[-1], y - ys[-1])
            if step < MIN_STEP_M:
                return  # standing or creeping: the heading it turns to now is the head's (see slot)
            if (x - xs[-1]) * math.cos(theta) + (y - ys[-1]) * math.sin(theta) < 0.0:
                self.clear()  # reversing: re-read, its old track would put the slot ahead of it
                return self.add(x, y, theta)
            s = ss[-1] + step
        else:
            s = 0.0
        xs.append(x)
        ys.append(y)
        self._th.append(theta)
        ss.append(s)
        if s - ss[0] > 2.0 * self._span:  # drop the far tail in one slice, not a point a tick
            keep = bisect_left(ss, s - self._span)
            del xs[:keep], ys[:keep], self._th[:keep], ss[:keep]

    def slot_and_rate(self, leader: tuple[float, float, float], v_l: float, w_l: float, lx: float, ly: float,
                      rate_x: float, rate_y: float) -> tuple[float, float, float, float]:
        """(l_x*, l_y*, their rates) read along the trail, in the frame of ``leader``
        (its pose now, predicted past its last report) moving at (``v_l``, ``w_l``).

        The rate is what the law feeds forward.  The law's own terms move a slot
        with the leader's frame (rigidly: turning at w, a slot l_y* beside the
        leader drives l_y* w faster or slower); a point on the trail moves along
        the trail at the leader's speed instead (v_p = v_l (1 - l_y* k) where it
        is l_y* across a trail of curvature k).  With Delta the trail's heading
        there less the leader's and q the point in the leader's frame, its rate
        in that frame is (v_p cos Delta - v_l + w_l q_y, v_p sin Delta - w_l q_x),
        zero on a straight trail and on a steady curve, and it cancels the law's
        rigid turn where the leader turns on the spot.  The slot's own rate (a
        change under way) moves the point along and across the trail there:
        rotated by Delta.  Without this a column's tail at a 1.3 rad bend drove
        at the catch-up limit and cut the corner (sweep world 0023)."""
        if lx >= 0.0 or not self._s:
            return lx, ly, rate_x, rate_y
        depth = -lx
        if depth + SPAN_MARGIN_M > self._span:
            self._span = depth + SPAN_MARGIN_M
        xl, yl, thl = leader
        px, py, th, curvature = self._point_back(leader, depth)
        # the slot's point: l_y* across the heading there; then into the leader's frame now
        qx, qy = px - ly * math.sin(th) - xl, py + ly * math.cos(th) - yl
        cl, sl = math.cos(thl), math.sin(thl)
        qx, qy = qx * cl + qy * sl, -qx * sl + qy * cl
        cd, sd = math.cos(th - thl), math.sin(th - thl)
        # clamped: a pivot leaves a 0.2 m segment of a radian's turn, whose curvature would spike the feed-forward
        v_p = v_l * min(max(1.0 - ly * curvature, 0.0), 2.0)
        return (qx, qy, v_p * cd - v_l + w_l * qy + rate_x * cd - rate_y * sd,
                v_p * sd - w_l * qx + rate_x * sd + rate_y * cd)

    def points_back(self, leader: tuple[float, float, float], depths: np.ndarray) -> np.ndarray:
        """(len(depths), 3): the trail's point (x, y, heading there) ``depths``
        metres of path behind ``leader`` (its pose now), world frame: where a
        slot that deep lies before its l_y* across.  Read only: what the
        decision-maker checks a change's slots against (it asks no slot, so the
        span kept is not changed)."""
        xl, yl, thl = leader
        out = np.empty((len(depths), 3))
        for j, depth in enumerate(np.asarray(depths, dtype=float).tolist()):
            if depth > 0.0 and self._s:
                out[j] = self._point_back(leader, depth)[:3]
            else:  # at the leader, or no trail yet: rigid, straight back
                back = max(depth, 0.0)
                out[j] = (xl - back * math.cos(thl), yl - back * math.sin(thl), thl)
        return out

    def _point_back(self, leader: tuple[float, float, float], depth: float) -> tuple[float, float, float, float]:
        """(x, y, heading, curvature) of the trail ``depth`` > 0 metres of path behind ``leader``."""
        xl, yl, thl = leader
        xs, ys, ths, ss = self._x, self._y, self._th, self._s
        head = math.hypot(xl - xs[-1], yl - ys[-1])  # the path from the last point to the leader now
        s_now = ss[-1] + head
        want = s_now - depth
        curvature = 0.0  # the trail's, where the slot is: a point l_y* across it moves at v_l (1 - l_y* k)
        if want >= ss[-1]:  # between the last point and the leader now
            f = (want - ss[-1]) / head if head > 1e-9 else 0.0
            px, py = xs[-1] + f * (xl - xs[-1]), ys[-1] + f * (yl - ys[-1])
            turn = _wrap(thl - ths[-1])
            th = ths[-1] + f * turn
            if head >= MIN_STEP_M:  # (a leader turning on the spot has no path to bend)
                curvature = turn / head
        elif want <= ss[0]:  # past the oldest point: straight back along its heading
            back = ss[0] - want
            th = ths[0]
            px, py = xs[0] - back * math.cos(th), ys[0] - back * math.sin(th)
        else:
            j = bisect_left(ss, want)  # ss[j-1] < want <= ss[j]
            step = ss[j] - ss[j - 1]
            f = (want - ss[j - 1]) / step
            px, py = xs[j - 1] + f * (xs[j] - xs[j - 1]), ys[j - 1] + f * (ys[j] - ys[j - 1])
            turn = _wrap(ths[j] - ths[j - 1])
            th = ths[j - 1] + f * turn
            curvature = turn / step
        return px, py, th, curvature


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def slots_along_path(path: np.ndarray, ticks: np.ndarray, lx: np.ndarray, ly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The slots of :meth:`LeaderTrail.slot_and_rate` over a recorded path at once: the slots (``lx``, ``ly``)
    asked at ``ticks`` of the leader's poses ``path[K, 3]``, read along the path
    driven up to each tick.  What the metrics measure a follower of
    ``slot_frame = "trail"`` against (on the true path, not the reported one)."""
    path = np.asarray(path, dtype=float)
    ticks = np.asarray(ticks, dtype=int)
    lx, ly = np.asarray(lx, dtype=float), np.asarray(ly, dtype=float)
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(path[:, 0]), np.diff(path[:, 1])))))
    heading = np.unwrap(path[:, 2])
    want = s[ticks] + np.minimum(lx, 0.0)
    before = np.minimum(want, 0.0)  # past the first pose: straight back along its heading
    px = np.interp(want, s, path[:, 0]) + before * math.cos(heading[0])
    py = np.interp(want, s, path[:, 1]) + before * math.sin(heading[0])
    th = np.interp(want, s, heading)
    qx, qy = px - ly * np.sin(th) - path[ticks, 0], py + ly * np.cos(th) - path[ticks, 1]
    cl, sl = np.cos(path[ticks, 2]), np.sin(path[ticks, 2])
    ahead = lx >= 0.0
    return np.where(ahead, lx, qx * cl + qy * sl), np.where(ahead, ly, -qx * sl + qy * cl)
