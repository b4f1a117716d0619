"""Slot transitions that keep the vehicles apart, from wherever they stand.

The library stages its own changes (formation to formation, at the spacings
it was written for) so that no two paths cross.  A change that starts
elsewhere has no such guarantee: a split or a merge re-anchors every
follower where it stands, and a change decided while another is under way
starts from the slots half-way.  Moving everyone straight at once from there,
two followers of a fleet split in the middle of a restore swapped sides and
touched (sweep seed 1, world 0000); a column split into two sub-fleets sent
the last vehicle up the column through the vehicle ahead of it (0193).

:func:`clear_transition` tries the plans in turn (the one asked for, then
every follower at once straight, sideways first or along first, then one
stage after another) and keeps the first whose paths never bring two
vehicles closer than ``clearance_m``, or than the closest two stand at the
start or will stand at the end when that is closer.  Positions are compared
in the decision-maker's frame, every sub-leader held where it is now
relative to it: leaders steer on their own, and what is checked is that the
slots, as the followers are told them, keep clear of each other and of the
leaders, and (given the walls) inside the lane.  When no plan keeps them
apart, the one that comes nearest is taken.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from fleetctl.core.formations import SlotTransition, remaining_path_m

# How far the fastest slot moves between two checks of the distances, as a
# fraction of the clearance asked for (bounded: 0.5 m vehicles to 3 m ones).
CHECK_STEP_FRACTION = 0.1
CHECK_STEP_M = (0.02, 0.25)
# A stage longer than this many steps is checked at this many points.
MAX_CHECK_STEPS = 2000
# At most this many plans and stage trials are checked for one change (then the
# best so far is taken): a reversed column of nine 10 m apart at 0.5 m took
# 0.69 s with no bound, 0.17 s with this one (on this 2-core machine).
MAX_CHECKS = 60


def clear_transition(
    tr: SlotTransition, leader_of: np.ndarray, anchors: np.ndarray, guide_offset_m: float, clearance_m: float,
    wall_room: Callable[[np.ndarray, np.ndarray, float], float] | None = None, slot_speed_mps: float = 1.0,
    within_s: float = math.inf,
) -> SlotTransition:
    """``tr`` or another plan between the same slots that keeps the vehicles apart.

    Rows of ``tr`` are vehicles (a leader's row stays at the origin of its own
    frame); ``anchors[i]`` is where leader ``i``'s axle stands in the common
    frame (rows of followers are not read).  A slot is a follower's guide
    point, ``guide_offset_m`` ahead of its axle.  Every pair is held to one
    threshold: the clearance, or the closest any two stand at the start or
    will at the end.  Held each to its own (two sub-leaders standing close
    lowering no one else's), more plans were refused and the staged ones
    taken instead touched where straight ones had not (sweep seed 1, world
    0124: 2 contacts); and the sub-leaders' headings are left out: a slot
    behind is read along its leader's trail, which the heading does not turn
    (with them, 0148 touched twice).  The check is a model of the motion;
    the sweep is what judges it.

    ``wall_room(slots[k, n, 2], tau[k], duration)``, when given, is how far
    inside its lane the vehicle nearest a wall stays over those slots, asked
    ``tau`` seconds into a plan that takes ``duration`` (slots moving at
    ``slot_speed_mps``; the leader drives on meanwhile): metres, < 0 past it.
    A plan must also keep that >= 0, or no worse than at its start or end.

    ``within_s``: the time the change has (the leader's room ahead at
    cruise).  A plan that keeps everyone apart but takes longer is kept only
    until a quicker one that does is found, and the quickest is taken.  The
    library's staging of a line of seven into a column (outer pair first,
    then the next) takes twice as long as every follower moving at once; with
    an obstacle 55 m ahead the decision-maker held the leader to 0.5 m/s for
    95 s while the pairs dropped back in turn (sweep seed 1, world 0159)."""
    start = np.asarray(tr.start, dtype=float)
    target = np.asarray(tr.target, dtype=float)
    follower = np.asarray(leader_of) >= 0
    if not follower.any() or not (np.isfinite(start).all() and np.isfinite(target).all()):
        return tr  # nothing to move, or slots not known: nothing to judge a plan on
    axle = _axle_frame(leader_of, anchors, guide_offset_m)
    step = min(max(CHECK_STEP_FRACTION * clearance_m, CHECK_STEP_M[0]), CHECK_STEP_M[1])
    need = min(clearance_m, _closest(axle(start)), _closest(axle(target))) - 1e-6

    zero = np.zeros(1)
    wall_need = 0.0 if wall_room is None else min(0.0, wall_room(start[None], zero, 0.0), wall_room(target[None], zero, 0.0)) - 1e-6

    def judge(slots: np.ndarray, tau: np.ndarray, duration: float) -> tuple[float, float]:
        apart = _closest(axle(slots)) - need
        if wall_room is None:
            return apart, math.inf
        return apart, wall_room(slots.reshape(-1, *start.shape), tau, duration) - wall_need

    best, best_room = tr, -math.inf
    apart_best, apart_walls = None, -math.inf  # the plan keeping the vehicles apart that comes nearest to keeping inside
    clear_best, clear_s = None, math.inf  # the quickest plan that keeps it all, when none is within_s
    budget = [MAX_CHECKS]
    for plan in _plans(tr, start, target, follower, judge, step, slot_speed_mps, budget):
        if budget[0] <= 0:
            break
        budget[0] -= 1
        apart, walls = _room_along(plan, judge, step, slot_speed_mps)
        if min(apart, walls) >= 0.0:
            took = remaining_path_m(start, plan) / slot_speed_mps
            if took <= within_s:
                return plan
            if took < clear_s:
                clear_best, clear_s = plan, took
            continue
        if apart >= 0.0 and walls > apart_walls:
            apart_best, apart_walls = plan, walls
        if min(apart, walls) > best_room:
            best, best_room = plan, min(apart, walls)
    # two slots too close is a contact as the followers are told; a wall is
    # where the leader's lane, measured ahead, puts it: apart comes first
    # (a restore kept inside by 0.8 m more brought two followers 0.2 m too close, and they touched: 0189)
    if clear_best is not None:
        return clear_best
    return apart_best if apart_best is not None else best


# ---------------------------------------------------------------- internals
def _axle_frame(leader_of: np.ndarray, anchors: np.ndarray, d: float):
    """slots (..., n, 2) -> every vehicle's axle (..., n, 2) in the common frame."""
    lead = np.asarray(leader_of)
    follower = lead >= 0
    base = np.asarray(anchors, dtype=float).copy()  # a leader's own axle
    base[follower] = base[lead[follower]] - (d, 0.0)  # a follower's axle is d behind its guide point
    moves = follower[:, None].astype(float)

    def axle(slots: np.ndarray) -> np.ndarray:
        return base + slots * moves

    return axle


def _closest(points: np.ndarray) -> float:
    """Smallest distance between two of ``points`` (..., n, 2), over everything."""
    diff = points[..., :, None, :] - points[..., None, :, :]
    dist = np.sqrt((diff**2).sum(axis=-1))
    n = points.shape[-2]
    dist[..., np.arange(n), np.arange(n)] = math.inf
    return float(dist.min())


def _room_along(tr: SlotTransition, judge, step: float, slot_speed: float) -> tuple[float, float]:
    """The least room ``judge`` finds while ``tr`` runs as ``step_slots`` runs it
    (stage after stage, the followers of a stage arriving together): how much
    farther apart than asked the two closest vehicles stay, and how far inside
    the lane the one nearest a wall; >= 0 when the plan keeps it.  Sampled
    every ``step`` metres of the longest path of a stage; the longest path of
    each stage is run at ``slot_speed``, which gives each sample its time."""
    cur = np.asarray(tr.start, dtype=float)
    tgt = np.asarray(tr.target, dtype=float)
    duration = remaining_path_m(cur, tr) / slot_speed
    apart, walls = judge(cur[None], np.zeros(1), duration)
    clock = 0.0
    for stage in tr.all_stages():
        rows = [r for r in stage if np.abs(cur[r] - tgt[r]).max() > 1e-9]
        if not rows:
            continue
        first, second = _legs(tgt[rows] - cur[rows], tr.path)
        l1, l2 = np.hypot(*first.T), np.hypot(*second.T)
        length = l1 + l2
        k = min(int(math.ceil(float(length.max()) / step)) + 1, MAX_CHECK_STEPS)
        along = np.linspace(0.0, 1.0, k)[:, None] * length[None, :]  # (k, rows) metres travelled
        f1 = np.divide(np.minimum(along, l1), l1, out=np.ones_like(along), where=l1 > 0.0)
        f2 = np.divide(np.clip(along - l1, 0.0, None), l2, out=np.ones_like(along), where=l2 > 0.0)
        slots = np.broadcast_to(cur, (k, *cur.shape)).copy()
        slots[:, rows] = cur[rows] + first * f1[..., None] + second * f2[..., None]
        tau = clock + np.linspace(0.0, 1.0, k) * float(length.max()) / slot_speed
        clock = float(tau[-1])
        a, w = judge(slots, tau, duration)
        apart, walls = min(apart, a), min(walls, w)
        cur = cur.copy()
        cur[rows] = tgt[rows]
    return apart, walls


def _legs(delta: np.ndarray, path: str) -> tuple[np.ndarray, np.ndarray]:
    """(first, second) leg of each row's path, as ``formations`` moves slots."""
    along, across = delta * (1.0, 0.0), delta * (0.0, 1.0)
    if path == "x_then_y":
        return along, across
    if path == "y_then_x":
        return across, along
    return delta, np.zeros_like(delta)


def _plans(tr: SlotTransition, start: np.ndarray, target: np.ndarray, follower: np.ndarray, judge, step: float,
           slot_speed: float, budget: list[int]):
    """The plans to try, in order of preference: the one asked for, everyone at
    once on each path, then stages built one follower at a time.  ``budget``:
    the checks left (each stage trial of the greedy plans spends one)."""
    yield tr
    for path in ("straight", "y_then_x", "x_then_y"):
        if tr.stages or tr.path != path:
            yield SlotTransition(start=start, target=target, stages=(), path=path)
    for path in ("y_then_x", "x_then_y", "straight"):
        yield _greedy_stages(start, target, follower, judge, path, step, slot_speed, budget)


def _greedy_stages(start: np.ndarray, target: np.ndarray, follower: np.ndarray, judge, path: str, step: float,
                   slot_speed: float, budget: list[int]) -> SlotTransition:
    """Stages built greedily: the next stage takes every follower still to move
    that can move together with the others of the stage (everyone else
    standing where they are, at their start or already arrived) without
    two coming closer than asked (or a wall); the one that keeps the most room when none
    can.  Shortest paths first: they clear the way soonest.  With the budget
    spent, whoever is left moves last, together."""
    todo = sorted((int(r) for r in np.flatnonzero(follower) if np.abs(start[r] - target[r]).max() > 1e-9),
                  key=lambda r: float(np.hypot(*(target[r] - start[r]))))
    now = start.copy()
    stages: list[tuple[int, ...]] = []
    while todo:
        if budget[0] < 2 * len(todo) + 1:  # a round costs up to twice the rows left; the plan's own check one more
            stages.append(tuple(todo))
            break
        stage: list[int] = []
        for r in todo:
            budget[0] -= 1
            trial = SlotTransition(start=now, target=_moved(now, target, stage + [r]), stages=(), path=path)
            if min(_room_along(trial, judge, step, slot_speed)) >= 0.0:
                stage.append(r)
        if not stage:
            budget[0] -= len(todo)
            alone = {r: SlotTransition(start=now, target=_moved(now, target, [r]), stages=(), path=path) for r in todo}
            stage = [max(todo, key=lambda r: min(_room_along(alone[r], judge, step, slot_speed)))]
        stages.append(tuple(stage))
        now = _moved(now, target, stage)
        todo = [r for r in todo if r not in stage]
    return SlotTransition(start=start, target=target, stages=tuple(stages), path=path)


def _moved(now: np.ndarray, target: np.ndarray, rows: list[int]) -> np.ndarray:
    out = now.copy()
    out[rows] = target[rows]
    return out
