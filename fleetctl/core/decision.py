"""The leader's decision layer (paper §2.2-2.3): a :class:`FleetBrain` that
senses, picks formation changes from the library and steers.

Each tick, for every (sub-)fleet:

1. its leader's :class:`~fleetctl.core.pilot.SubFleetPilot` digests the
   leader's newest scan (filtered road features + the free lane ahead); a
   promoted sub-fleet leader runs its pilot in its own vehicle program and
   this brain reads its :class:`~fleetctl.core.pilot.SubFleetReport`;
2. the library's change logic (:meth:`FormationLibrary.next_change`) decides
   keep / scale / reshape / restore from the width of the passage the fleet
   takes (:meth:`DecisionBrain._choose_passage`: its own lane while something
   fits it, else the free gap that admits the widest formation; none: the
   fleet is *blocked* and its pilot stops it before the obstacle), and split
   when an obstacle ahead leaves two channels that have fitted the library's
   split for ``SPLIT_CONFIRM_S`` and neither fits the fleet whole;
   eq. 31 bounds the spacing too (whichever is smaller wins: the factor is the
   paper's early warning, the measured width is the hard limit).  Widening
   waits until it has been possible for ``restore_hold_s``;
3. slots move towards the chosen formation, rate-limited and staged so paths
   never cross (:func:`step_slots`), with their rate fed forward to the
   followers' control law;
4. the decision-maker's own (v, w) come from its pilot (:func:`steer`, eqs.
   25-30 with a damped lateral law, along the mission route); every other
   sub-fleet leader gets a :class:`~fleetctl.core.pilot.SubFleetOrder`
   (formation, spacing, side, footprint, along-road gap) to pilot by.

Split sub-fleets each get their own leader (a promoted follower), which
perceives and steers itself from its own sensor; while split, the lagging sub-fleet speeds
up (bounded) and the leading one eases off to close the gap along the road.
They merge back into the base formation once both leaders see one common lane
that fits it, past the obstacle, with the sub-leaders close along the road.
A sub-leader that falls silent (no state for the fleet-state timeout) is
replaced by a survivor of its sub-fleet (:meth:`DecisionBrain._replace_silent_leaders`);
a successor that took over the fleet resumes in the formation it was last
told (:meth:`DecisionBrain._resume`), a split too.

``baseline=True`` is the paper's "traditional" fleet: the same leader on the
same route at the cruise speed, no influence factor, no formation change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field as dc_field
from typing import Mapping

import numpy as np

from fleetctl.core.decision_settings import DecisionSettings, FleetGeometry, resolve_lengths
from fleetctl.core.fleet import VEHICLE_FACTORS, FleetPlan, FormationChange
from fleetctl.core.formations import FormationLibrary, SlotTransition, remaining_path_m, step_slots
from fleetctl.core.frenet import Route
from fleetctl.core.geometry import relative_state, slots_where_they_stand
from fleetctl.core.staging import clear_transition
from fleetctl.core.trail import LeaderTrail
from fleetctl.core.influence import alpha_limit, calibrated_spacing_gain, dynamic_spacing, influence_distance
from fleetctl.core.interfaces import RangeScan
from fleetctl.core.lane_check import WallRoom, straight_way_inside, wall_room
from fleetctl.core.pilot import RemotePilot, SubFleetOrder, SubFleetPilot, SubFleetReport


SPACING_STEP_M = 0.25  # smallest spacing change worth moving the slots for
SPLIT_CONFIRM_S = 1.5  # the split must fit the narrowest channels seen this long (2-3 m of approach)
BLOCK_REPORT_GAP_S = 30.0  # a block declared again this soon after the last report is the same one
STANDING_MPS = 0.2  # a leader slower than this stands: its slots may move back at the slot speed (see _back_bound)
BLOCK_CONFIRM_S = 0.5  # nothing fits for this long before the fleet is declared blocked (one scan can be wrong)


@dataclass
class SubFleet:
    leader: int
    members: list[int]
    formation: str
    spacing: float
    side: str | None
    pilot: SubFleetPilot | RemotePilot  # the decision-maker's own, or a promoted leader's seen through its reports
    n_pref: float
    spec_leader: int = -1  # who leads this sub-fleet in the library (-1: ``leader``; another once a survivor replaced it)
    widen_since: float | None = None
    merge_since: float | None = None
    narrowed_at: float = -math.inf
    last_scale_spacing: float | None = None
    lane_hint: float | None = None  # route-frame n of the channel the whole fleet takes (the decision-maker's choice)
    blocked_since: float | None = None  # nothing in the library fits any passage ahead since then
    blocked: bool = False  # declared (reported once per episode)
    blocked_reported_at: float = -math.inf
    make_room: tuple[float, float] | None = None  # half-widths of a widening waiting for the fleet to move where it fits
    gaps_since: float | None = None  # more than one free gap ahead since then
    split_since: float | None = None  # an obstacle with a channel each side has been ahead since then
    split_fits_since: float | None = None  # the library's split has fitted its channels since then
    split_widths: tuple[float, float] = (math.nan, math.nan)  # the latest (left, right) channel widths

    def __post_init__(self) -> None:
        if self.spec_leader < 0:
            self.spec_leader = self.leader

    @property
    def perception(self):
        return self.pilot.perception

    @property
    def telemetry(self) -> dict:
        return self.pilot.telemetry


class DecisionBrain:
    needs_fleet_state = True  # followers' poses re-anchor their slots at a split or merge

    def __init__(
        self,
        library: FormationLibrary,
        route: Route,
        settings: DecisionSettings,
        geometry: FleetGeometry,
        baseline: bool = False,
        resume_in: str | None = None,
        pilot: SubFleetPilot | None = None,
    ):
        """``resume_in``: start mid-mission in that formation of the library (a
        successor's takeover: see :meth:`_resume`), piloting with ``pilot``
        (the successor's own, already warm, if it led a sub-fleet)."""
        self.lib = library
        self.route = route
        self.s = settings = resolve_lengths(settings, geometry)
        self.geometry = geometry
        self.e = geometry.vehicle_width_m
        self.d = geometry.guide_offset_m
        self.baseline = baseline
        n = library.spec.vehicles
        self.n = n
        base = library.base
        self.leader_of = base.leader_of()
        self.slots = base.vehicle_slots()
        self.slot_rate = np.zeros_like(self.slots)
        self.target = self.slots.copy()
        self.base_lx = self.slots[:, 0].copy()  # each vehicle's place along the road in the base formation
        self.base_spacing = base.spec.spacing
        self.gaps: dict[int, float] = {}
        self.tr: SlotTransition | None = None
        self.poses: np.ndarray | None = None  # the fleet's poses this tick: where a change starts from
        self.trail = LeaderTrail()  # the decision-maker's own path: where its followers' slots behind it lie
        self.lead_speed = 0.0  # the decision-maker's own speed this tick: how far it drives on while a change runs
        self.t_last: float | None = None
        self.groups = [SubFleet(0, list(range(1, n)), base.name, base.spec.spacing, None, pilot or self.new_pilot(), math.nan)]
        self._resume_in = resume_in
        self._telemetry_names: dict[int, dict[str, str]] = {}  # leader -> pilot telemetry key -> plan telemetry key
        self._extent_key: tuple | None = None  # (slots, target, members, (footprint, depth, fit)) of the last _extent
        self.tan_theta = math.tan(math.radians(settings.estimator.theta_deg))
        ist = settings.influence
        # eq. 32 with the one l_0 = w + d (steering.boundary_distances): at the
        # minimum spacing the base formation's half-width is w_min and l_0 = w_min + d_m
        d_m = library.spec.min_spacing_m
        w_min = base.half_widths(d_m)[0]
        self.alpha_m = alpha_limit(w_min, influence_distance(w_min, d_m), ist.K1)
        self.C = ist.C if ist.C is not None else calibrated_spacing_gain(base.spec.spacing, library.spec.min_spacing_m, self.alpha_m, ist.spacing_rule)

    def new_pilot(self) -> SubFleetPilot:
        """The perception and steering of one (sub-)fleet: its leader runs it."""
        return SubFleetPilot(self.route, self.s, self.geometry, self.baseline)

    # ------------------------------------------------------------------ plan
    def plan(
        self, t: float, poses: np.ndarray, speeds: np.ndarray, scans: Mapping[int, RangeScan], reports: Mapping[int, SubFleetReport] | None = None
    ) -> FleetPlan:
        """The fleet's plan: the decision-maker's own (v, w) in ``leader_cmd``, an
        order for every other sub-fleet leader, whose ``reports`` it reads."""
        dt = 0.0 if self.t_last is None else t - self.t_last
        self.t_last = t
        self.poses = poses
        self.trail.add(float(poses[0, 0]), float(poses[0, 1]), float(poses[0, 2]))
        self.lead_speed = float(speeds[0][0]) if math.isfinite(float(speeds[0][0])) else 0.0
        changes: list[FormationChange] = []
        if self._resume_in is not None:
            self._resume(self._resume_in, poses)
            self._resume_in = None
        if len(self.groups) > 1:
            changes += self._replace_silent_leaders(t, poses)
        for g in self.groups:
            if isinstance(g.pilot, RemotePilot):
                report = (reports or {}).get(g.leader)
                if report is not None:
                    g.pilot.update(report, t)
                continue
            scan = scans.get(g.leader)
            if scan is not None:
                if math.isnan(g.n_pref):
                    g.n_pref = self.route.heading_error(poses[g.leader])[1]
                g.pilot.sense(scan, poses[g.leader], self._strip(g), g.side, g.n_pref, self._fit_width(g), g.lane_hint)
        self.gaps = self._along_gaps(poses)
        catch_up = self._headway_capped(self.gaps, poses, speeds)
        if not self.baseline:
            changes += self._decide(t, poses)
        if self.tr is not None:
            self.slots, self.slot_rate, done = step_slots(self.slots, self.tr, dt, self.s.slot_speed_mps, self._back_bound(speeds))
            if done:
                self.tr = None
                self.slot_rate = np.zeros_like(self.slots)
        cmds, orders = {}, {}
        telemetry: dict[str, float] = {}
        for g in self.groups:
            footprint = self._footprint(g)
            gap = catch_up.get(g.leader, 0.0)
            if isinstance(g.pilot, RemotePilot):
                orders[g.leader] = SubFleetOrder(g.formation, g.spacing, g.side, *footprint, g.n_pref, gap, self._fit_width(g))
            else:
                steer_fp = footprint if g.make_room is None else (max(footprint[0], g.make_room[0]), max(footprint[1], g.make_room[1]))
                # within a step of its smallest spacing a formation has nothing left to give,
                # and one settled at eq. 31's spacing is not being squeezed any further
                floor = g.spacing if self._settled(g) else self.lib.get(g.formation).min_spacing + SPACING_STEP_M
                cmds[g.leader] = g.pilot.command(poses[g.leader], speeds[g.leader], dt, steer_fp, g.spacing, gap, self._depth(g), floor,
                                                 self._change_cap(g, poses[g.leader]))
            names = self._telemetry_names.get(g.leader)
            if names is None:
                names = self._telemetry_names[g.leader] = {}
            for key, val in g.telemetry.items():
                tkey = names.get(key)
                if tkey is None:  # formatted once per (leader, key), not a dozen times a tick
                    tkey = names[key] = f"{key}[{g.leader}]"
                telemetry[tkey] = val
        telemetry["groups"] = float(len(self.groups))
        telemetry["blocked"] = float(any(g.blocked for g in self.groups))
        if len(self.groups) == 1 and not self.baseline:  # what the reshape is decided on
            telemetry["reshape_width[0]"] = self.reshape_width(self.groups[0])
        name = "+".join(sorted({g.formation for g in self.groups}))
        # no copies: these arrays are replaced, never written in place, once handed out
        return FleetPlan(
            leader_of=self.leader_of,
            slots=self.slots,
            slot_rate=self.slot_rate,
            target_slots=self.target,
            leader_cmd=cmds,
            orders=orders,
            formation=name,
            in_transition=self.tr is not None,
            changes=tuple(changes),
            telemetry=telemetry,
        )

    def _back_bound(self, speeds: np.ndarray) -> np.ndarray:
        """How fast each slot may move back (l_x* decreasing): its leader's speed
        while that leader drives on, no bound once it stands (below
        ``STANDING_MPS``).  A follower may not reverse (v_min = 0): a slot moving
        back faster than its leader drives on turned a follower round on the
        spot, into its neighbour 1.2-1.6 m away in a column reshape behind a
        leader slowed to 0.3 m/s (sweep seed 1, 0039, 0060, 0176).  Bounded for a
        standing leader too, a change that needed slots to move back never
        ended where the leader waited at its stop point for it (14 more worlds blocked)."""
        lead_v = np.nan_to_num(np.asarray(speeds, dtype=float)[np.maximum(self.leader_of, 0), 0], nan=0.0)
        return np.where(lead_v >= STANDING_MPS, lead_v, np.inf)

    # -------------------------------------------------------------- steering
    def _footprint(self, g: SubFleet) -> tuple[float, float]:
        """(w_l, w_r): half-widths of the group as it is now and will be (the larger)."""
        return self._extent(g)[0]

    def _change_cap(self, g: SubFleet, pose: np.ndarray) -> float:
        """The fastest the whole fleet's leader may drive, while a change is under
        way and a surface lies in its strip or the mission's end is ahead, and
        still have the change done by its stop point (or the end): the room left
        over the time the slots still take.  An 8-vehicle fleet reshaping into a
        column at 1.3 m/s reached the stop point with its followers still beside
        the leader, and stood there 150 s (a stopped leader leaves them nowhere
        to drop back to; sweep seed 1, world 0021)."""
        if self.tr is None:
            return math.inf
        room = self._room_ahead(g, pose)
        if not math.isfinite(room):
            return math.inf
        left = remaining_path_m(self.slots, self.tr)
        return math.inf if left <= 0.0 else max(room, 0.0) * self.s.slot_speed_mps / left

    def _room_ahead(self, g: SubFleet, pose: np.ndarray | None) -> float:
        """Metres the whole fleet's leader may still drive (to its stop point or
        the mission's end); inf while split, or with nothing ahead."""
        if len(self.groups) != 1 or not isinstance(g.pilot, SubFleetPilot) or pose is None or not np.isfinite(pose[:2]).all():
            return math.inf
        return g.pilot.room_ahead(self.route.project_point(float(pose[0]), float(pose[1]))[0])

    def _strip(self, g: SubFleet) -> tuple[float, float]:
        """The half-widths of the strip the pilot keeps clear ahead (its stop point:
        :meth:`SubFleetPilot.stop_cap`): the footprint, and for a blocked fleet
        the library's margin as well (the pilot pads it by half the margin).
        A blocked column's 2.5 m strip fitted a 2.9 m channel its 3.0 m fit
        width did not: it crept 30 m into it at up to 0.3 m/s, 0.3 m from the
        walls (sweep seed 1, 0082)."""
        w_l, w_r = self._footprint(g)
        if not g.blocked:
            return w_l, w_r
        pad = 0.5 * self.lib.spec.width_margin_m
        return w_l + pad, w_r + pad

    def _fit_width(self, g: SubFleet) -> float:
        """The free width the group's target formation needs, margins included: what
        its lane must hold.  Not the footprint as it is now: just after a split the
        followers still stand where they were, wider than the channel the split
        was judged to fit at its spacing, and judged on that width a sub-fleet
        took the other sub-fleet's channel instead of its own."""
        return self._extent(g)[2]

    def _depth(self, g: SubFleet) -> float:
        """How far behind its leader the group's deepest slot is, now or after its change."""
        return self._extent(g)[1]

    def _extent(self, g: SubFleet) -> tuple[tuple[float, float], float, float]:
        """(footprint, depth, fit width) of ``g``, kept while the slot arrays and the
        members are the same: asked for several times a tick, and the slot
        arrays are replaced, never written in place (see :meth:`plan`)."""
        key = self._extent_key
        if key is not None and key[0] is self.slots and key[1] is self.target and key[2] == g.members:
            return key[3]
        # a handful of members: plain Python beats numpy's fancy indexing here
        now, then = self.slots.tolist(), self.target.tolist()
        ly = [now[i][1] for i in g.members] + [then[i][1] for i in g.members]
        e2 = 0.5 * self.e
        footprint = max(max(ly, default=0.0), 0.0) + e2, max(-min(ly, default=0.0), 0.0) + e2
        depth = max([-now[i][0] for i in g.members] + [-then[i][0] for i in g.members] + [0.0])
        target_ly = ly[len(g.members):]
        fit = max(max(target_ly, default=0.0), 0.0) + max(-min(target_ly, default=0.0), 0.0) + self.e + 2.0 * self.lib.spec.width_margin_m
        self._extent_key = (self.slots, self.target, list(g.members), (footprint, depth, fit))
        return footprint, depth, fit

    def _kept_apart(self, tr: SlotTransition, wall_room=None, within_s: float = math.inf) -> SlotTransition:
        """``tr``, or a plan between the same slots that keeps every two vehicles
        ``min_spacing_m`` apart (:func:`staging.clear_transition`; the quickest
        one when ``tr`` takes longer than ``within_s``), judged with every
        sub-leader where it stands now relative to the decision-maker."""
        anchors = np.zeros((self.n, 2))
        poses = self.poses
        for lead in np.flatnonzero(self.leader_of < 0).tolist():
            known = poses is not None and np.isfinite(poses[lead]).all() and np.isfinite(poses[0]).all()
            if lead and known:
                lx, ly, _ = relative_state(poses[lead], poses[0], 0.0)
                anchors[lead] = (float(lx), float(ly))
            elif lead:
                anchors[lead] = (0.0, 1e6 * lead)  # not heard: judged as far from everyone
        return clear_transition(tr, self.leader_of, anchors, self.d, self.lib.spec.min_spacing_m, wall_room, self.s.slot_speed_mps, within_s)

    def _along_gaps(self, poses: np.ndarray) -> dict[int, float]:
        """While split: metres each sub-leader is behind (> 0) or ahead (< 0)
        of its base-formation place along the road, relative to leader 0.
        Leader 0 gets minus the largest lag (it eases off for the laggard)."""
        if len(self.groups) < 2:
            return {}
        s_0 = self.route.heading_error(poses[0])[0]
        gaps = {g.leader: s_0 + self.base_lx[g.leader] - self.route.heading_error(poses[g.leader])[0]
                for g in self.groups if g.leader != 0 and np.isfinite(poses[g.leader]).all()}  # a silent leader: no gap known
        gaps[0] = -max(gaps.values(), default=0.0)
        return gaps

    def _headway_capped(self, gaps: dict[int, float], poses: np.ndarray, speeds: np.ndarray) -> dict[int, float]:
        """The gaps the sub-leaders are told to close, capped so that none closes
        on a vehicle of another sub-fleet ahead of it in its own lane strip
        (laterally within a vehicle width and the margin): behind it, a
        sub-leader keeps the library's ``min_spacing_m`` and matches its speed
        (``catch_up_gain`` per metre of headway; the pilot caps its speed at
        v_0 + gain * gap for a negative gap).  Split from a column, the sub-leader 3 m behind the leader
        was told to close the 3 m to its base place beside it before it had
        moved aside, and drove into the leader's back (sweep seed 1, world 0193)."""
        if not gaps:
            return gaps
        s = self.s
        v0 = s.cruise_speed_mps
        keep = self.lib.spec.min_spacing_m
        strip = self.e + self.lib.spec.width_margin_m
        group_of = {g.leader: g.leader for g in self.groups} | {m: g.leader for g in self.groups for m in g.members}
        known = [j for j in range(self.n) if j in group_of and np.isfinite(poses[j]).all()]
        frenet = {j: self.route.heading_error(poses[j])[:2] for j in known}
        capped = dict(gaps)
        for g in self.groups:
            if g.leader not in frenet:
                continue
            s_g, n_g = frenet[g.leader]
            for j in known:
                s_j, n_j = frenet[j]
                if group_of[j] == g.leader or s_j <= s_g or abs(n_j - n_g) >= strip:
                    continue
                v_j = float(speeds[j][0])
                v_j = v_j if math.isfinite(v_j) else 0.0  # not heard: as if it stood
                capped[g.leader] = min(capped.get(g.leader, 0.0), (v_j - v0) / s.catch_up_gain + s_j - s_g - keep)
        return capped

    # -------------------------------------------------------------- decisions
    def _decide(self, t: float, poses: np.ndarray) -> list[FormationChange]:
        changes: list[FormationChange] = []
        if len(self.groups) == 1:
            g = self.groups[0]
            lane = g.perception.lane
            if lane is None:
                return changes
            if len(g.perception.gaps) <= 1:
                g.gaps_since = None
            elif g.gaps_since is None:
                g.gaps_since = t
            split = self._maybe_split(t, g, poses)
            if split is not None:
                return [split]
            if g.perception.blockage_pending or self._split_pending(t, g):
                return changes  # channels ahead not confirmed yet: neither split nor scale
            width, block = self._choose_passage(t, g, poses)
            changes += block
            if width is not None:
                changes += self._formation_change(t, g, width)
        else:
            merged = self._maybe_merge(t, poses)
            if merged is not None:
                return [merged]
            for g in self.groups:
                if g.perception.lane is not None:
                    changes += self._subfleet_scale(t, g, g.perception.lane.width)
        return changes

    def _choose_passage(self, t: float, g: SubFleet, poses: np.ndarray) -> tuple[float | None, list[FormationChange]]:
        """Which passage the whole (unsplit) fleet takes, and the free width the
        formation logic fits the fleet to.

        The fleet's own lane (the gap it is in, or the nearest) is kept while
        some formation of the library fits it.  Otherwise the fleet takes the
        passage that admits the widest formation (the nearest of equals): the
        pilot is pointed at it and steers over, reshaping on the way.  When no
        passage admits even the narrowest formation at its smallest spacing,
        the fleet is *blocked*: it reshapes to the narrowest formation while
        there is room to finish before the stop point, else keeps its formation
        (width None: no change; reshaping while the leader brakes made followers
        of a 9-vehicle fleet collide), its pilot stops it ``stop_margin_m`` before the first surface
        in its strip (:meth:`SubFleetPilot.stop_cap`), and a ``blocked`` change
        says where and why.  It goes on as soon as a passage fits again."""
        p, lane = g.perception, g.perception.lane
        gaps = p.gaps
        if len(gaps) <= 1:
            g.lane_hint = None
        own = lane.width if lane is not None and gaps else 0.0
        if self.lib.widest_fitting(own) is not None:
            if g.lane_hint is not None and lane is not None:
                g.lane_hint = 0.5 * (lane.n_lo + lane.n_hi)  # follow the chosen channel as the window slides
            return self._unblock(g, own)
        _, n_now, _ = self.route.heading_error(poses[g.leader])
        fitting = [(self._rank(hit[0].name), abs(q.centre - n_now), q) for q in gaps if (hit := self.lib.widest_fitting(q.width)) is not None]
        if fitting:
            q = min(fitting, key=lambda r: (r[0], r[1]))[2]
            g.lane_hint = q.centre
            return self._unblock(g, q.width)
        widest = max((q.width for q in gaps), default=0.0)
        # reshape to the narrowest formation while there is room to finish before the stop point, never close to it
        width = widest if self._room_to_reshape(g) else None
        if g.blocked_since is None:
            g.blocked_since = t
        if g.blocked or t - g.blocked_since < BLOCK_CONFIRM_S:
            return width, []
        g.blocked = True
        if t - g.blocked_reported_at < BLOCK_REPORT_GAP_S:
            return width, []  # the same block seen again after a glimpse of a passage: reported already
        g.blocked_reported_at = t
        narrowest = self.lib.get(self.lib.spec.reshape_order[-1])
        need = narrowest.width(narrowest.min_spacing) + 2.0 * self.lib.spec.width_margin_m
        s_now = self.route.heading_error(poses[g.leader])[0]
        clear = g.pilot.clear_ahead_m if isinstance(g.pilot, SubFleetPilot) else math.inf
        factors = {"declared_s_m": round(s_now, 2), "widest_passage_m": round(widest, 3), "needs_m": round(need, 3)}
        if math.isfinite(clear):
            factors["declared_clear_ahead_m"] = round(clear, 2)
        widest_txt = f"the widest free gap ahead is {widest:.2f} m" if gaps else f"no free gap of {self.s.lane_min_width_m:.2f} m (lane_min_width_m) or more ahead"
        reason = (f"no passage fits: {widest_txt}, the narrowest formation '{narrowest.name}' needs {need:.2f} m; "
                  f"stopping {self.s.stop_margin_m:.1f} m before it")
        return width, [FormationChange(round(t, 3), "blocked", g.formation, reason, factors)]

    def _room_to_reshape(self, g: SubFleet) -> bool:
        """The strip ahead is clear for the stop margin, twice the braking
        distance from cruise and the narrowest formation's depth."""
        clear = g.pilot.clear_ahead_m if isinstance(g.pilot, SubFleetPilot) else math.inf
        narrowest = self.lib.get(self.lib.spec.reshape_order[-1])
        depth = -min(min(narrowest.spec.lx, default=0.0), 0.0) * narrowest.min_spacing / narrowest.spec.spacing
        v0 = self.s.cruise_speed_mps
        return clear > self.s.stop_margin_m + v0 * v0 / self.s.steering.accel_mps2 + depth

    def _unblock(self, g: SubFleet, width: float) -> tuple[float, list[FormationChange]]:
        g.blocked_since, g.blocked = None, False
        return width, []

    def _factors(self, g: SubFleet) -> tuple[float, float]:
        """alpha_l, alpha_r (eqs. 25-26) as the (sub-)fleet's pilot evaluated
        them on its last command (:func:`steer`): the one alpha, the one telemetered."""
        a_l, a_r = g.telemetry.get("alpha_l", 0.0), g.telemetry.get("alpha_r", 0.0)
        return (a_l if math.isfinite(a_l) else 0.0), (a_r if math.isfinite(a_r) else 0.0)

    def reshape_width(self, g: SubFleet) -> float:
        """The free width below which ``g``'s formation no longer fits at its
        minimum spacing (with margins): the reshape trigger, eq. 32's event in metres."""
        f = self.lib.get(g.formation)
        return f.width_range[0] + 2.0 * self.lib.spec.width_margin_m

    def _formation_change(self, t: float, g: SubFleet, width: float) -> list[FormationChange]:
        dec = self.lib.next_change(g.formation, g.spacing, width)
        f = self.lib.get(dec.formation)
        a_l, a_r = self._factors(g)
        spacing = dec.spacing
        if self.s.use_eq31 and dec.formation == g.formation:  # eq. 31 scales the current formation
            spacing = min(spacing, dynamic_spacing(f.max_spacing, a_l, a_r, self.C, f.min_spacing, self.s.influence.spacing_rule))
        if dec.formation != g.formation or spacing > g.spacing + SPACING_STEP_M:
            spacing = self._eq31_in(g, f, spacing)
        if f.width_range[0] >= f.width_range[1] - 1e-9:
            # a formation whose width does not depend on its spacing (a column)
            # gains nothing from spacing out and pays in depth: a longer column
            # takes longer to pass a narrow stretch and to fold back out of it.
            # It runs at its smallest spacing, the depth worlds.py judges
            # feasibility with (a column of 8 at 4.5 m was 31.5 m deep, and
            # eq. 31 scaled it between 2.7 and 4.5 m as the factors came and went)
            spacing = f.min_spacing
        spacing = f.clamp_spacing(spacing)
        if dec.formation == g.formation:
            # Measured widths jitter by tens of centimetres: spacing follows them
            # only in steps of SPACING_STEP_M, except that a spacing which no
            # longer fits is cut at once (safety before smoothness).
            unsafe = dec.spacing < g.spacing - 0.02
            home = abs(spacing - f.spec.spacing) < 1e-9 and abs(g.spacing - f.spec.spacing) > 1e-9  # the last step back to nominal
            if unsafe:
                spacing = f.clamp_spacing(min(spacing, dec.spacing - 0.1))
            elif abs(spacing - g.spacing) < SPACING_STEP_M and not home:
                # nothing to change: nor any room to make for a widening no longer asked for (left set,
                # a column in a 3.5 m channel steered with a 6.4 m footprint and crawled at v_min: sweep seed 1, 0157)
                g.widen_since, g.make_room = None, None
                return []
            widening = spacing > g.spacing
        else:
            widening = self._rank(dec.formation) < self._rank(g.formation)
        g.make_room = None
        if widening:
            if g.widen_since is None:
                g.widen_since = t
            if t - g.widen_since < self.s.restore_hold_s or t - g.narrowed_at < self.s.widen_dwell_s:
                return []
            if not self._fits_here(g, f, spacing):
                g.make_room = f.half_widths(spacing)  # the pilot steers to where it fits first
                return []
        else:
            g.narrowed_at = t
        g.widen_since = None
        base = self.lib.spec.base
        if dec.formation != g.formation:
            kind = "restore" if dec.formation == base else "reshape"
        else:
            kind = "scale"
        factors = {
            "alpha_l": round(a_l, 4), "alpha_r": round(a_r, 4), "alpha_m": round(self.alpha_m, 4),
            "lane_width_m": round(width, 3), "reshape_width_m": round(self.reshape_width(g), 3), "spacing_m": round(spacing, 3),
        }
        # a scaling episode is reported when it starts and every metre after; changes of shape always
        out = []
        if kind != "scale" or g.last_scale_spacing is None or abs(spacing - g.last_scale_spacing) >= 1.0:
            out.append(FormationChange(round(t, 3), kind, dec.formation, dec.reason, factors))
            g.last_scale_spacing = spacing if kind == "scale" else None
        self._retarget(g, dec.formation, spacing, widening)
        return out

    def _settled(self, g: SubFleet) -> bool:
        """The whole fleet holds the spacing eq. 31 gives it for the walls it
        feels (factors with l_0 = w + spacing, as eq. 31 reads them): no change
        under way and none a step smaller asked.  The paper slows the fleet
        into a narrowing so that it has time to adjust its formation (eqs.
        27-28); adjusted, it is no longer squeezed, and passes at the speed its
        clearance allows (:meth:`SubFleetPilot.squeeze_keep`: slowed only
        inside the library's margin).  Held at eq. 31's equilibrium spacing,
        2.5 m of a 1.95-3.25 m range with 0.8 m a side, three vehicles crawled
        down a 200 m narrowing at 0.3 m/s and ran out of time (sweep seed 1, 0120)."""
        if len(self.groups) != 1 or self.tr is not None or not self.s.use_eq31 or not isinstance(g.pilot, SubFleetPilot):
            return False
        f = self.lib.get(g.formation)
        a_l, a_r = g.pilot.factors_at(f.half_widths(g.spacing), g.spacing, False)
        held = dynamic_spacing(f.max_spacing, a_l, a_r, self.C, f.min_spacing, self.s.influence.spacing_rule)
        return held >= g.spacing - SPACING_STEP_M

    def _eq31_in(self, g: SubFleet, f, spacing: float) -> float:
        """``spacing`` capped by eq. 31 on the factors the fleet will feel in
        formation ``f`` at that spacing (a new shape, a wider spacing, a merge:
        wider, the walls press harder).  Judged on the factors of the fleet as
        it is, narrowing's reopening widened its formation to 5.0 m and eq. 31
        took it back to 3.1 m 50 ms later; reshapes, restores and the merge did
        the same."""
        if not self.s.use_eq31 or not isinstance(g.pilot, SubFleetPilot):
            return spacing
        a_l, a_r = g.pilot.factors_at(f.half_widths(spacing), spacing, f.kind == "split")
        return min(spacing, dynamic_spacing(f.max_spacing, a_l, a_r, self.C, f.min_spacing, self.s.influence.spacing_rule))

    def _fits_here(self, g: SubFleet, f, spacing: float) -> bool:
        """Formation ``f`` at ``spacing`` inside the lane with the library's margin
        around the leader where it is now, and the followers' straight way there
        inside the lane too (:func:`lane_check.straight_way_inside` on
        :meth:`_wall_room`, built only once the leader's own place fits: while
        a widening waits for room it is asked every tick).  A fleet still off
        to one side (past a channel it took) widens only once it has moved to
        where it fits, or its outer followers are pushed into the wall."""
        lane, n = g.perception.lane, g.telemetry.get("n", math.nan)
        if lane is None or not math.isfinite(n):
            return True
        w_l, w_r = f.half_widths(spacing)
        m = self.lib.spec.width_margin_m
        if not (lane.n_lo + m <= n - w_r and n + w_l <= lane.n_hi - m):
            return False
        target = f.vehicle_slots(spacing)
        walls = self._wall_room(g, target)
        return walls is None or straight_way_inside(walls, self.slots, target, self.s.slot_speed_mps)

    def _wall_room(self, g: SubFleet, target: np.ndarray) -> WallRoom | None:
        """:func:`lane_check.wall_room` for the whole fleet's slots on their way to
        ``target``, the leader driving on at its speed now within the room
        :meth:`_change_cap` gives it; None when there is nothing to judge on
        (split, no lane or pose yet)."""
        lane, poses = g.perception.lane, self.poses
        if len(self.groups) != 1 or g.leader != 0 or lane is None or poses is None or not np.isfinite(poses[0]).all():
            return None
        s_now = self.route.project_point(float(poses[0, 0]), float(poses[0, 1]))[0]
        room = g.pilot.room_ahead(s_now) if isinstance(g.pilot, SubFleetPilot) else math.inf
        return wall_room(self.route, self.trail, poses[0], lane, self.slots, target, self.e, self.lead_speed, room)

    def _rank(self, name: str) -> int:
        order = self.lib.spec.reshape_order
        return order.index(name) if name in order else len(order)

    def _retarget(self, g: SubFleet, formation: str, spacing: float, widening: bool = False) -> None:
        """Move ``g``'s slots to ``formation`` at ``spacing``.  A ``widening`` is
        staged inside the lane as well (:meth:`_wall_room`, built again for its
        one start tick); a narrowing is not: the lane is measured ahead, so a
        narrowing's lane is the narrower one still to come, which the fleet
        behind is not yet in."""
        src = self.lib.get(g.formation)
        dst = self.lib.get(formation)
        target = dst.vehicle_slots(spacing)
        if src.name == dst.name and self.tr is not None:
            # re-scaling while a reshape is still under way: keep its staging and
            # paths (only the end points move), or followers would cut corners
            stages, path = self.tr.stages, self.tr.path
        else:
            tr = self.lib.transition(src.name, g.spacing, dst.name, spacing)
            stages, path = tuple(tuple(r + 1 for r in st) for st in tr.stages), tr.path
        self.target = target
        walls = self._wall_room(g, target) if widening else None
        # the library's staging while the leader can keep cruising through it
        within = self._room_ahead(g, None if self.poses is None else self.poses[g.leader]) / self.s.cruise_speed_mps
        self.tr = self._kept_apart(SlotTransition(start=self.slots.copy(), target=target, stages=stages, path=path), walls, within)
        g.formation, g.spacing = formation, spacing

    # ---------------------------------------------------------- split / merge
    def _maybe_split(self, t: float, g: SubFleet, poses: np.ndarray) -> FormationChange | None:
        """Split when something stands in the fleet's path with a channel on each side.

        "In the path" is read off the free gaps over the look-ahead (the
        paper's safety zone): the fleet's footprint fits in no single gap, and
        an occupied stretch between two gaps overlaps it.  The estimator's
        S_1, theta_1, S_2, theta_2 and the channels W_1, W_2 it split on are
        reported with the change."""
        p = g.perception
        if not self.lib.spec.split_order or len(p.gaps) < 2:
            return None
        _, n_now, _ = self.route.heading_error(poses[g.leader])
        channels = p.channels(n_now, *self._footprint(g))  # eqs. 35-36: one definition, in perception
        if channels is None:
            g.split_since = None  # nothing in the way (or the fleet's own lane is clear: scaling handles the rest)
            return None
        left_gap, right_gap = channels
        whole = max(left_gap.width, right_gap.width) >= self._fit_width(g) + self.lib.spec.hysteresis_m
        hit = self._split_confirmed(t, g, left_gap.width, right_gap.width, whole)
        if hit is None:
            return None  # the formation logic takes the fleet into one channel instead
        f, spacing = hit
        w1, w2 = g.split_widths
        road = p.road
        self.leader_of = f.leader_of()
        # re-anchor every follower's slot on its new leader where it is now: no jump
        new_slots = self.slots.copy()
        known = np.isfinite(poses).all(axis=1)
        for i in range(1, self.n):
            lead = self.leader_of[i]
            if lead > 0 and known[i] and known[lead]:
                lx, ly, _ = relative_state(poses[i], poses[lead], self.d)
                new_slots[i] = (float(lx), float(ly))
        new_slots[self.leader_of < 0] = 0.0
        self.slots = new_slots
        self.target = f.vehicle_slots(spacing)
        self.tr = self._kept_apart(SlotTransition(start=self.slots.copy(), target=self.target, stages=(), path="straight"))
        self.groups = []
        for sf in f.spec.subfleet:
            pilot = g.pilot if sf.leader == g.leader else RemotePilot()  # a promoted leader pilots itself
            _, n_sf, _ = self.route.heading_error(poses[sf.leader])
            self.groups.append(SubFleet(sf.leader, list(sf.members), f.name, spacing, sf.side, pilot, n_sf))
        factors = {"W_1": round(w1, 3), "W_2": round(w2, 3)}
        if road is not None and road.obstacle_valid:
            factors.update({"S_1": round(road.S_1, 3), "theta_1": round(road.theta_1, 4), "S_2": round(road.S_2, 3), "theta_2": round(road.theta_2, 4)})
        return FormationChange(round(t, 3), "split", f.name, f"obstacle ahead, channels {w1:.1f} / {w2:.1f} m", factors)

    def _split_confirmed(self, t: float, g: SubFleet, left: float, right: float, whole: bool) -> tuple | None:
        """The library's split that fits the channels, once the channels have
        been in view for ``SPLIT_CONFIRM_S`` and it has fitted them throughout
        the last ``SPLIT_CONFIRM_S``.  An obstacle coming into the look-ahead
        is seen in part at first (its far corners beyond the window): its
        channels read metres off (10.4 m for a true 2.6 m, or for a true 18 m).

        No split while the fleet's formation (the one it holds or is changing
        to, at its spacing: :meth:`_fit_width`) fits one channel with the
        library's hysteresis to spare (``whole``): the passage rule takes the
        fleet through unsplit (:meth:`_choose_passage`: its own lane while some
        formation fits it, so a nearer, narrower channel can be taken, at a
        smaller spacing, before a wider one that fits it as it is).  Without the hysteresis, a line abreast
        needing 23.0 m beside a 21 m channel read 23.1 m for a scan, scaled down
        into it and never split.  Split instead, a
        column 3 cm across the right channel's edge sent its left sub-fleet
        20 m over to a channel it reached only at the obstacle's face (sweep
        seed 1, 0026; 0058, 0099, 0148 and 0155 stood before their obstacles
        the same way)."""
        if g.split_since is None:
            g.split_since, g.split_fits_since = t, None
        g.split_widths = (left, right)
        hit = None if whole else self.lib.split_fitting(left, right)
        if hit is None:
            g.split_fits_since = None
            return None
        if g.split_fits_since is None:
            g.split_fits_since = t
        settled = t - g.split_since >= SPLIT_CONFIRM_S and t - g.split_fits_since >= SPLIT_CONFIRM_S
        return hit if settled else None

    def _split_pending(self, t: float, g: SubFleet) -> bool:
        """Channels ahead still being confirmed: no reshape meanwhile (it would be
        judged on the first, partial view of the obstacle)."""
        if g.gaps_since is not None and t - g.gaps_since < SPLIT_CONFIRM_S:
            return True  # something just came into view between free gaps
        return g.split_since is not None and (t - g.split_since < SPLIT_CONFIRM_S or g.split_fits_since is not None)

    def _subfleet_scale(self, t: float, g: SubFleet, width: float) -> list[FormationChange]:
        f = self.lib.get(g.formation)
        sf = next(s for s in f.spec.subfleet if s.leader == g.spec_leader)
        ly = np.asarray(sf.ly) / f.spec.spacing
        span = float(ly.max(initial=0.0) - ly.min(initial=0.0))
        if span <= 0.0:
            return []
        room = width - 2.0 * self.lib.spec.width_margin_m - self.e
        fit = min(max(room / span, f.min_spacing), f.max_spacing)
        if fit < g.spacing - 0.02:  # no longer fits: shrink now, with a little to spare
            spacing = f.clamp_spacing(fit - 0.1)
            g.widen_since = None
        else:
            grow = f.clamp_spacing((room - self.lib.spec.hysteresis_m) / span)
            if grow < g.spacing + SPACING_STEP_M:
                g.widen_since = None
                return []
            if g.widen_since is None:
                g.widen_since = t
            if t - g.widen_since < self.s.restore_hold_s:
                return []
            g.widen_since = None
            spacing = grow
        k = spacing / f.spec.spacing
        # the library's places, relative to whoever leads the sub-fleet now (a survivor may have replaced its leader)
        places = dict(zip((sf.leader, *sf.members), np.vstack([[0.0, 0.0], np.stack([sf.lx, sf.ly], axis=1).reshape(-1, 2)])))
        target = self.target.copy()  # handed out in plans: replaced, never written in place
        target[g.members] = np.stack([places[m] - places[g.leader] for m in g.members]) * k
        self.target = target
        self.tr = self._kept_apart(SlotTransition(start=self.slots.copy(), target=target, stages=(), path="straight"))
        out = []
        if g.last_scale_spacing is None or abs(spacing - g.last_scale_spacing) >= 1.0:
            out.append(FormationChange(round(t, 3), "scale", f.name, f"sub-fleet {g.leader} lane {width:.1f} m", {"spacing_m": round(spacing, 3)}))
            g.last_scale_spacing = spacing
        g.spacing = spacing
        return out

    def _maybe_merge(self, t: float, poses: np.ndarray) -> FormationChange | None:
        main = next(g for g in self.groups if g.leader == 0)
        lane = main.perception.lane
        if lane is None:
            return None
        others = [g for g in self.groups if g is not main]
        _, n_0, _ = self.route.heading_error(poses[0])
        for g in others:
            _, n_g, _ = self.route.heading_error(poses[g.leader])
            if not (lane.n_lo <= n_g <= lane.n_hi) or g.perception.lane is None:
                return self._hold(main)
            if not (g.perception.lane.n_lo <= n_0 <= g.perception.lane.n_hi):
                return self._hold(main)
            if main.perception.obstacle_ahead(self.s.obstacle_trigger_m) or g.perception.obstacle_ahead(self.s.obstacle_trigger_m):
                return self._hold(main)
            if abs(self.gaps.get(g.leader, 0.0)) > self.s.merge_gap_spacings * self.base_spacing:
                return self._hold(main)  # still strung out along the road: merging now leaves followers far from their slots
        best = self.lib.widest_fitting(lane.width - self.lib.spec.hysteresis_m)
        if best is None:
            return self._hold(main)
        if main.merge_since is None:
            main.merge_since = t
        if t - main.merge_since < self.s.restore_hold_s:
            return None
        f, spacing = best
        spacing = self._eq31_in(main, f, spacing)  # the merged fleet is wider than either sub-fleet was
        self.leader_of = f.leader_of()
        self.target = f.vehicle_slots(spacing)
        # where a vehicle is not heard (a lost one), its place in the base
        self.slots = slots_where_they_stand(self.leader_of, poses, self.d, self.target)[0]
        self.tr = self._kept_apart(SlotTransition(start=self.slots.copy(), target=self.target.copy(), stages=(), path="straight"))
        self.groups = [SubFleet(0, list(range(1, self.n)), f.name, spacing, None, main.pilot, math.nan)]
        return FormationChange(round(t, 3), "merge", f.name, f"one lane of {lane.width:.1f} m again", {"lane_width_m": round(lane.width, 3), "spacing_m": round(spacing, 3)})

    def _hold(self, g: SubFleet) -> None:
        g.merge_since = None
        return None

    # ------------------------------------------------------------ leader loss
    def _resume(self, name: str, poses: np.ndarray) -> None:
        """Start mid-mission in formation ``name`` (a successor took over the
        fleet): roles as the library gives them, every follower's slot
        re-anchored where it is now (nobody moves at the takeover), the target
        that formation at the spacing the fleet holds (a least-squares fit of
        the places it is in; the scaling logic moves it on from there).  A
        sub-fleet led by the lost decision-maker gets a survivor as leader on
        this same tick (:meth:`_replace_silent_leaders`)."""
        f = self.lib.get(name)
        leader_of = f.leader_of()
        known = np.isfinite(poses).all(axis=1)
        nominal = f.vehicle_slots()
        held, placed = slots_where_they_stand(leader_of, poses, self.d, nominal)
        norm = float((nominal[placed] ** 2).sum())
        scale = float((held[placed] * nominal[placed]).sum()) / norm if norm > 0.0 else 1.0
        spacing = f.clamp_spacing(scale * f.spec.spacing)
        target = f.vehicle_slots(spacing)
        lost = [i for i in np.flatnonzero(leader_of >= 0).tolist() if i not in placed]
        held[lost] = target[lost]  # a vehicle (or leader) not heard: its place as the library has it
        self.leader_of, self.slots, self.target = leader_of, held, target
        stages, path = self._resume_staging(f, held, spacing)
        self.tr = self._kept_apart(SlotTransition(start=held.copy(), target=target, stages=stages, path=path))
        own = self.groups[0].pilot
        if f.kind != "split":
            self.groups = [SubFleet(0, list(range(1, self.n)), f.name, spacing, None, own, math.nan)]
            return
        self.groups = []
        for sf in f.spec.subfleet:
            n_sf = self.route.heading_error(poses[sf.leader])[1] if known[sf.leader] else math.nan
            self.groups.append(SubFleet(sf.leader, list(sf.members), f.name, spacing, sf.side, own if sf.leader == 0 else RemotePilot(), n_sf))

    def _resume_staging(self, f, held: np.ndarray, spacing: float) -> tuple[tuple, str]:
        """How the followers finish a change into ``f`` that the takeover may
        have interrupted, staged as the library stages it (moving straight,
        two followers crossed mid-restore): into a narrower formation by its
        own order; back to the base by retracing the narrower formation the
        fleet's places are nearest to (the one it came from)."""
        if f.kind == "split":
            return (), "straight"
        if f.name != self.lib.spec.base:
            return f.spec.order, f.spec.path
        others = [self.lib.get(n) for n in self.lib.spec.reshape_order if n != f.name]
        if not others:
            return (), "straight"
        src = min(others, key=lambda g: float(((g.vehicle_slots(g.clamp_spacing(spacing)) - held) ** 2).sum()))
        tr = self.lib.transition(src.name, src.clamp_spacing(spacing), f.name, spacing)
        return tuple(tuple(r + 1 for r in st) for st in tr.stages), tr.path

    def _replace_silent_leaders(self, t: float, poses: np.ndarray) -> list[FormationChange]:
        """While split: a sub-fleet whose leader has sent no state for the fleet
        state timeout (its lease) is led from now on by its lowest-numbered
        member still heard, from where everyone is: each member's slot is held,
        shifted to the new leader, the silent leader's among them (back in
        touch, it rejoins as a follower; a returning leader is never a second
        one, since this brain names one leader per sub-fleet).  A sub-fleet
        with no member left is kept as it is: the fleet never merges, the
        mission does not complete (nobody is left to tell where it is)."""
        out = []
        known = np.isfinite(poses).all(axis=1)
        for g in self.groups:
            if g.leader == 0 or known[g.leader]:
                continue
            heard = [m for m in sorted(g.members) if known[m]]
            if not heard:
                continue
            new, silent = heard[0], g.leader
            members = sorted([m for m in g.members if m != new] + [silent])
            leader_of = self.leader_of.copy()
            leader_of[new], leader_of[members] = -1, new
            slots, target = self.slots.copy(), self.target.copy()  # handed out in plans: replaced, never written in place
            for places in (slots, target):
                places[members] -= places[new]  # the silent leader's row is zero: it is held where it was
                places[new] = 0.0
            self.leader_of, self.slots, self.target = leader_of, slots, target
            if self.tr is not None:
                self.tr = self._kept_apart(SlotTransition(start=slots.copy(), target=target, stages=(), path="straight"))
            g.leader, g.members, g.pilot = new, members, RemotePilot()
            g.n_pref = self.route.heading_error(poses[new])[1]
            g.merge_since = g.widen_since = None
            out.append(FormationChange(round(t, 3), "promote", g.formation, "a sub-fleet leader fell silent: its lowest-numbered member still heard leads it",
                                       {VEHICLE_FACTORS[0]: silent, VEHICLE_FACTORS[1]: new}))
        return out
