"""The formation change library as data (paper section 2.2, Figure 4, Tables 1-3).

A library holds, per formation, what section 2.2 asks of it:

1. geometry: the slots (l_x, l_y) of followers 1..n-1 in the leader's frame
   at a nominal ``spacing``, and the range [min_spacing, max_spacing] over which
   the formation is *scalable* (slots = pattern * s / spacing).  The width
   (left/right half-widths including half a vehicle width e) follows from it.
2. how it is generated: ``order``, the stages in which followers move when the
   formation is entered (followers of one stage move together, the next stage
   starts when they have arrived), and ``path``: "straight", "x_then_y" (drop
   back first, then close in: the paper's "move the outermost two vehicles
   backwards") or "y_then_x".  Leaving a formation for a wider one replays
   its stages in reverse with the mirrored path, so the way out retraces the
   way in.
3. the change logic (:meth:`FormationLibrary.next_change`): scale the current
   formation first; when it does not fit even at its minimum spacing, reshape
   to the widest formation of ``reshape_order`` that fits; split when an
   obstacle leaves two channels each wide enough for a sub-fleet; merge or
   restore to the base as soon as the base fits again (with hysteresis).

A split formation lists its sub-fleets: each has a ``leader`` (vehicle index;
0 is the fleet's leader, any other is a promoted follower), its ``members``
and their slots relative to that sub-leader, and the ``side`` of the obstacle
it passes.  Its own lx/ly are the slots at the instant of the split in the main
leader's frame, so a split that needs no motion (Table 3) says so in data.

Pure: :meth:`FormationLibrary.from_table` takes a parsed TOML table; read the
file with :func:`fleetctl.settings.load_toml`.  :func:`paper_library_path`
only names the shipped file.
"""

from __future__ import annotations

import dataclasses
import functools

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fleetctl.limits import MAX_COORDINATE_M, MAX_VEHICLES
from fleetctl.settings import FieldError, SettingsError, field, from_table

MAX_FORMATIONS = 100  # a library with more is not a library, and each costs a slots^2 check
MAX_SPACING_M = 1000.0
MIN_SLOT_GAP_M = 0.5  # free space between two vehicles (and the leader) at their slots
PATHS = ("straight", "x_then_y", "y_then_x")
_MIRROR = {"straight": "straight", "x_then_y": "y_then_x", "y_then_x": "x_then_y"}
_TOL = 1e-9
BACK_BISECTIONS = 20  # a bounded step is found to a millionth of itself


@dataclass(frozen=True)
class SubFleetSpec:
    name: str = field(doc="sub-fleet name")
    side: str = field(choices=("left", "right"), doc="side of the obstacle it passes")
    leader: int = field(ge=0, doc="vehicle index of its leader (0 = the fleet's leader)")
    members: tuple[int, ...] = field(min_len=0, max_len=MAX_VEHICLES, limit="MAX_VEHICLES", doc="followers (vehicle indices) of this sub-fleet")
    lx: tuple[float, ...] = field((), max_len=MAX_VEHICLES, limit="MAX_VEHICLES", ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M, doc="slots of the members relative to the sub-leader, m")
    ly: tuple[float, ...] = field((), max_len=MAX_VEHICLES, limit="MAX_VEHICLES", ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M, doc="")


@dataclass(frozen=True)
class FormationSpec:
    name: str = field(doc="unique name")
    kind: str = field(choices=("base", "narrowed", "column", "split"), doc="role in the change logic")
    spacing: float = field(gt=0.0, le=MAX_SPACING_M, doc="nominal spacing the slots are given at, m")
    lx: tuple[float, ...] = field(max_len=MAX_VEHICLES, limit="MAX_VEHICLES", ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M, doc="l_x of followers 1..n-1 at the nominal spacing, m")
    ly: tuple[float, ...] = field(max_len=MAX_VEHICLES, limit="MAX_VEHICLES", ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M, doc="l_y of followers 1..n-1 at the nominal spacing, m")
    min_spacing: float | None = field(None, gt=0.0, le=MAX_SPACING_M, doc="smallest spacing it scales to (default: spacing)")
    max_spacing: float | None = field(None, gt=0.0, le=MAX_SPACING_M, doc="largest spacing it scales to (default: spacing)")
    order: tuple[tuple[int, ...], ...] = field((), max_len=MAX_VEHICLES, limit="MAX_VEHICLES", doc="stages of followers (vehicle indices) moving together")
    path: str = field("straight", choices=PATHS, doc="how a follower moves to its new slot")
    subfleet: tuple[SubFleetSpec, ...] = field((), max_len=MAX_VEHICLES, limit="MAX_VEHICLES", doc="sub-fleets of a split formation")


@dataclass(frozen=True)
class LibrarySpec:
    vehicles: int = field(ge=2, le=MAX_VEHICLES, limit="MAX_VEHICLES", doc="fleet size, leader included")
    vehicle_width_m: float = field(gt=0.0, le=20.0, doc="e, m")
    min_spacing_m: float = field(gt=0.0, doc="d_m: no two slots closer than this (at least e)")
    base: str = field(doc="name of the base formation")
    reshape_order: tuple[str, ...] = field(min_len=1, doc="formations tried widest to narrowest")
    split_order: tuple[str, ...] = field((), doc="split formations tried in order")
    width_margin_m: float = field(0.5, ge=0.0, doc="clearance each side when checking a fit")
    hysteresis_m: float = field(1.0, ge=0.0, doc="extra free width needed before widening again")

    def __post_init__(self):
        if self.min_spacing_m < self.vehicle_width_m:
            raise FieldError("min_spacing_m", f"{self.min_spacing_m} m is less than the vehicle width vehicle_width_m = {self.vehicle_width_m} m: slots that close put vehicles on top of each other")

    @property
    def slot_separation_m(self) -> float:
        """No two slots (nor a slot and the leader) closer than this in any formation."""
        return max(self.min_spacing_m, self.vehicle_width_m + MIN_SLOT_GAP_M)


@dataclass(frozen=True)
class Formation:
    spec: FormationSpec
    vehicle_width: float

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def kind(self) -> str:
        return self.spec.kind

    # Cached: the spec is frozen, and the decision layer asks for these (and the
    # widths at both ends) tens of times a tick across the library
    @functools.cached_property
    def min_spacing(self) -> float:
        return self.spec.min_spacing if self.spec.min_spacing is not None else self.spec.spacing

    @functools.cached_property
    def max_spacing(self) -> float:
        return self.spec.max_spacing if self.spec.max_spacing is not None else self.spec.spacing

    @functools.cached_property
    def width_range(self) -> tuple[float, float]:
        """(width at min_spacing, width at max_spacing)."""
        return self.width(self.min_spacing), self.width(self.max_spacing)

    def clamp_spacing(self, spacing: float) -> float:
        return min(max(spacing, self.min_spacing), self.max_spacing)

    def slots(self, spacing: float | None = None) -> np.ndarray:
        """(n-1, 2) slots of followers 1..n-1 in the main leader's frame at ``spacing``."""
        k = self._k(spacing)
        return np.stack([np.asarray(self.spec.lx), np.asarray(self.spec.ly)], axis=1) * k

    def half_widths(self, spacing: float | None = None) -> tuple[float, float]:
        """(left, right) half-widths from the leader's centre line, incl. e/2.

        Slots scale linearly with the spacing, so the extremes at nominal
        spacing, scaled, are the extremes at any spacing: no array work on the
        decision layer's hot path (it asks several times a tick)."""
        k = self._k(spacing)
        left, right = self._unit_extent
        return left * k + self.vehicle_width / 2.0, right * k + self.vehicle_width / 2.0

    @functools.cached_property
    def _unit_extent(self) -> tuple[float, float]:
        ly = self.spec.ly
        return max(max(ly, default=0.0), 0.0), max(-min(ly, default=0.0), 0.0)

    def width(self, spacing: float | None = None) -> float:
        left, right = self.half_widths(spacing)
        return left + right

    def leader_of(self) -> np.ndarray:
        """(n,) leader of each vehicle, -1 for a (sub-)leader."""
        n = len(self.spec.lx) + 1
        out = np.zeros(n, dtype=int)
        out[0] = -1
        for sf in self.spec.subfleet:
            out[sf.leader] = -1
            out[list(sf.members)] = sf.leader
        return out

    def vehicle_slots(self, spacing: float | None = None) -> np.ndarray:
        """(n, 2) slot of every vehicle in *its own* leader's frame (rows of leaders zero)."""
        out = np.zeros((len(self.spec.lx) + 1, 2))
        if not self.spec.subfleet:
            out[1:] = self.slots(spacing)
            return out
        k = self._k(spacing)
        for sf in self.spec.subfleet:
            out[list(sf.members)] = np.stack([sf.lx, sf.ly], axis=1) * k
        return out

    def subfleet_widths(self, spacing: float | None = None) -> dict[str, float]:
        """side -> total width of the sub-fleet passing on that side."""
        k = self._k(spacing)
        return {sf.side: sum(_half_widths(np.asarray(sf.ly) * k, self.vehicle_width)) for sf in self.spec.subfleet}

    def _k(self, spacing: float | None) -> float:
        s = self.spec.spacing if spacing is None else self.clamp_spacing(spacing)
        return s / self.spec.spacing


@dataclass(frozen=True)
class ChangeDecision:
    kind: str  # keep | scale | reshape | split | merge | restore
    formation: str
    spacing: float
    reason: str


class FormationLibrary:
    def __init__(self, spec: LibrarySpec, formations: tuple[Formation, ...]):
        self.spec = spec
        self._by_name = {f.name: f for f in formations}
        self.formations = formations

    @classmethod
    def from_table(cls, table: Any, *, source: str = "") -> FormationLibrary:
        """Validate a parsed library table; errors name the formation at fault."""
        if not isinstance(table, dict):
            raise SettingsError(source, "", "expected a table")
        rows = table.get("formation", [])
        if not isinstance(rows, list) or not rows:
            raise SettingsError(source, "formation", "needs at least one [[formation]] table")
        if len(rows) > MAX_FORMATIONS:
            raise SettingsError(source, "formation", f"{len(rows)} formations, more than the limit of {MAX_FORMATIONS} (MAX_FORMATIONS)")
        head = {k: v for k, v in table.items() if k != "formation"}
        spec = from_table(LibrarySpec, head, source=source)
        formations = []
        for i, row in enumerate(rows):
            name = row.get("name", f"#{i}") if isinstance(row, dict) else f"#{i}"
            key = f"formation[{i}]"
            try:
                fs = from_table(FormationSpec, row, source=source, prefix=key)
            except SettingsError as exc:
                raise SettingsError(source, exc.key, f"formation '{name}': {exc.message}") from None
            problem = _check_formation(fs, spec)
            if problem:
                raise SettingsError(source, key, f"formation '{name}': {problem}")
            formations.append(Formation(fs, spec.vehicle_width_m))
        names = [f.name for f in formations]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise SettingsError(source, "formation", f"formation '{dup[0]}' is defined twice")
        lib = cls(spec, tuple(formations))
        for key, wanted in (("base", (spec.base,)), ("reshape_order", spec.reshape_order), ("split_order", spec.split_order)):
            for n in wanted:
                if n not in lib._by_name:
                    raise SettingsError(source, key, f"formation '{n}' is not defined")
                is_split = lib.get(n).kind == "split"
                if is_split != (key == "split_order"):
                    raise SettingsError(source, key, f"formation '{n}' has kind {lib.get(n).kind!r}, not allowed here")
        return lib

    def rerooted(self, leader: int) -> FormationLibrary:
        """This library led by vehicle ``leader`` (a successor after leader loss),
        in role space: role 0 is ``leader``, role ``leader`` the lost old
        leader, every other vehicle keeps its role.  Each formation keeps its
        shape, held around the new leader (slots shifted by the new leader's
        own), so nobody moves at the takeover.  A split keeps its sub-fleets:
        the new leader leads its own (a member until now, it leads it from
        its place, the others' places held relative to it), the old leader's
        is led by role ``leader`` until a survivor replaces it (see
        :meth:`~fleetctl.core.decision.DecisionBrain._replace_silent_leaders`)."""
        if not 0 < leader < self.spec.vehicles:
            raise ValueError(f"leader {leader}: not a follower of this {self.spec.vehicles}-vehicle library")

        def role(v: int) -> int:  # role 0 <-> role `leader`
            return leader if v == 0 else 0 if v == leader else v

        formations = []
        for f in self.formations:
            full = np.vstack([np.zeros((1, 2)), np.stack([np.asarray(f.spec.lx), np.asarray(f.spec.ly)], axis=1)])
            held = full - full[leader]
            held[[0, leader]] = held[[leader, 0]]  # the stages keep their numbers
            subfleets = tuple(_led_by(sf, leader, role) for sf in f.spec.subfleet)
            spec = dataclasses.replace(f.spec, lx=tuple(held[1:, 0].tolist()), ly=tuple(held[1:, 1].tolist()), subfleet=subfleets)
            formations.append(Formation(spec, f.vehicle_width))
        return FormationLibrary(self.spec, tuple(formations))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    @property
    def base(self) -> Formation:
        return self._by_name[self.spec.base]

    def get(self, name: str) -> Formation:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no formation {name!r} (have: {', '.join(self._by_name)})") from None

    def fitting_spacing(self, formation: Formation, free_width: float, extra: float = 0.0) -> float | None:
        """Largest spacing at which ``formation`` fits ``free_width`` (with margins), or None."""
        room = free_width - 2.0 * self.spec.width_margin_m - extra
        w_min, w_max = formation.width_range
        if room < w_min - _TOL:
            return None
        if room >= w_max or w_max - w_min < _TOL:
            return formation.max_spacing
        # width is affine in the spacing between its two ends
        frac = (room - w_min) / (w_max - w_min)
        return formation.min_spacing + frac * (formation.max_spacing - formation.min_spacing)

    def widest_fitting(self, free_width: float) -> tuple[Formation, float] | None:
        """First formation of ``reshape_order`` (widest first) that fits, at its largest fitting spacing."""
        for name in self.spec.reshape_order:
            f = self.get(name)
            s = self.fitting_spacing(f, free_width)
            if s is not None:
                return f, s
        return None

    def split_fitting(self, left_width: float, right_width: float) -> tuple[Formation, float] | None:
        """First split formation whose sub-fleets fit the channels on their sides, and its spacing."""
        m = 2.0 * self.spec.width_margin_m
        for name in self.spec.split_order:
            f = self.get(name)
            for s in (f.max_spacing, f.min_spacing):
                w = f.subfleet_widths(s)
                if w.get("left", 0.0) + m <= left_width and w.get("right", 0.0) + m <= right_width:
                    return f, s
        return None

    def next_change(
        self,
        current: str,
        spacing: float,
        free_width: float,
        channels: tuple[float, float] | None = None,
    ) -> ChangeDecision:
        """The change logic of section 2.2 for one decision tick.

        ``free_width`` is the road's free width at the look-ahead (l_l + l_r);
        ``channels`` the (left, right) free widths beside an obstacle ahead, or
        None.  Widening (larger spacing, a wider formation, restore, merge)
        needs ``hysteresis_m`` more room than narrowing, so the fleet does not
        chatter at a threshold."""
        cur = self.get(current)
        if channels is not None:
            if cur.kind == "split":
                return ChangeDecision("keep", current, spacing, "passing the obstacle")
            hit = self.split_fitting(*channels)
            if hit is not None:
                return ChangeDecision("split", hit[0].name, hit[1], f"channels {channels[0]:.1f} / {channels[1]:.1f} m")
        order = self.spec.reshape_order
        rank = {n: i for i, n in enumerate(order)}
        best = self.widest_fitting(free_width)
        if best is None:
            narrowest = self.get(order[-1])
            kind = "keep" if current == narrowest.name else "reshape"
            return ChangeDecision(kind, narrowest.name, narrowest.min_spacing, f"nothing fits {free_width:.1f} m")
        f, s = best
        widen = cur.kind == "split" or rank.get(f.name, 0) < rank.get(current, len(order))
        if widen:
            s_h = self.fitting_spacing(f, free_width, extra=self.spec.hysteresis_m)
            if s_h is None:  # wider fits only without hysteresis: stay, scaled if possible
                s_cur = self.fitting_spacing(cur, free_width) if cur.kind != "split" else spacing
                return ChangeDecision("keep", current, s_cur if s_cur is not None else spacing, "hysteresis")
            kind = "merge" if cur.kind == "split" else "restore" if f.name == self.spec.base else "reshape"
            return ChangeDecision(kind, f.name, s_h, f"free width {free_width:.1f} m")
        if f.name != current:
            return ChangeDecision("reshape", f.name, s, f"{current} does not fit {free_width:.1f} m")
        if s > spacing + _TOL:
            s_h = self.fitting_spacing(f, free_width, extra=self.spec.hysteresis_m)
            s = max(spacing, s_h) if s_h is not None else spacing
        if abs(s - spacing) <= 1e-6:
            return ChangeDecision("keep", current, spacing, "fits")
        return ChangeDecision("scale", current, s, f"free width {free_width:.1f} m")

    def transition(self, src: str, src_spacing: float, dst: str, dst_spacing: float) -> SlotTransition:
        """How followers move from ``src`` to ``dst`` (same slot numbering)."""
        a, b = self.get(src), self.get(dst)
        start, target = a.slots(src_spacing), b.slots(dst_spacing)
        rank = {n: i for i, n in enumerate(self.spec.reshape_order)}
        if src == dst:
            stages, path = (), "straight"  # scaling: everyone at once, radially
        elif rank.get(dst, -1) < rank.get(src, -1) or b.name == self.spec.base:
            stages, path = tuple(reversed(a.spec.order)), _MIRROR[a.spec.path]  # retrace the way in
        else:
            stages, path = b.spec.order, b.spec.path
        rows = tuple(tuple(v - 1 for v in st) for st in stages)
        return SlotTransition(start=start, target=target, stages=rows, path=path)


@dataclass(frozen=True)
class SlotTransition:
    """A change of slots: rows of ``start``/``target`` are followers 1..n-1.

    ``stages`` are tuples of rows moving together (rows in no stage move last,
    together); ``path`` as in :data:`PATHS`."""

    start: np.ndarray
    target: np.ndarray
    stages: tuple[tuple[int, ...], ...] = ()
    path: str = "straight"

    def all_stages(self) -> tuple[tuple[int, ...], ...]:
        listed = {r for st in self.stages for r in st}
        rest = tuple(r for r in range(len(self.start)) if r not in listed)
        return self.stages + ((rest,) if rest else ())


def step_slots(current: np.ndarray, tr: SlotTransition, dt: float, max_speed: float,
               max_back_mps: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, bool]:
    """Advance slots by ``dt`` along ``tr``: returns (slots, slot_rate, done).

    Rate limited and continuous: no slot moves more than ``max_speed * dt``
    along its path in one step, so slots never jump.  The followers of the
    active stage (the first with someone not yet arrived) move synchronously,
    each at the speed that brings all of them in at the same time, which for a
    pure scaling keeps the formation a scaled copy of itself throughout.

    ``max_back_mps[r]``: the fastest row ``r``'s slot may move back (l_x*
    decreasing; inf: no bound).  A follower keeps up with a slot that moves
    back no faster than its leader drives on, and with a faster one only by
    reversing.  The stage slows as a whole, so its paths stay the ones staged."""
    cur = np.array(current, dtype=float)
    tgt = np.asarray(tr.target, dtype=float)
    rate = np.zeros_like(cur)
    if dt <= 0.0:
        return cur, rate, bool(np.all(np.abs(cur - tgt) <= _TOL))
    # who has not arrived, for every row at once (cur only changes in the stage that moves)
    away = (np.abs(cur - tgt) > _TOL).any(axis=1).tolist()
    for stage in tr.all_stages():
        rows = [r for r in stage if away[r]]
        if not rows:
            continue
        legs = {r: _legs(cur[r], tgt[r], tr.path) for r in rows}
        # each leg's length, once: np.linalg.norm of a vector is sqrt(x.dot(x)), here without its checks
        norms = {r: [math.sqrt(leg.dot(leg)) for leg in legs[r]] for r in rows}
        lengths = {r: sum(norms[r]) for r in rows}
        longest = max(lengths.values())
        frac = min(1.0, max_speed * dt / longest) if longest > 0.0 else 1.0
        new = {r: _advance(cur[r], legs[r], norms[r], lengths[r] * frac) for r in rows}
        if max_back_mps is not None and _too_far_back(cur, new, rows, max_back_mps, dt):
            # the largest step that keeps every slot within its bound (a path's corner can lie inside the step)
            lo, hi = 0.0, frac
            for _ in range(BACK_BISECTIONS):
                mid = 0.5 * (lo + hi)
                trial = {r: _advance(cur[r], legs[r], norms[r], lengths[r] * mid) for r in rows}
                lo, hi = (lo, mid) if _too_far_back(cur, trial, rows, max_back_mps, dt) else (mid, hi)
            frac = lo
            new = {r: _advance(cur[r], legs[r], norms[r], lengths[r] * frac) for r in rows}
        for r in rows:
            if frac >= 1.0:
                new[r] = tgt[r].copy()  # land exactly, no rounding residue
            rate[r] = (new[r] - cur[r]) / dt
            cur[r] = new[r]
        return cur, rate, bool(np.all(np.abs(cur - tgt) <= _TOL))
    return cur, rate, True


def _too_far_back(cur: np.ndarray, new: dict, rows: list[int], max_back_mps: np.ndarray, dt: float) -> bool:
    return any(cur[r][0] - new[r][0] > max(float(max_back_mps[r]), 0.0) * dt for r in rows)


def remaining_path_m(current: np.ndarray, tr: SlotTransition) -> float:
    """How far the slots still move along ``tr``, stage after stage (each stage
    as long as its longest remaining path): at the slot speed, the time the
    change still takes is this over the speed."""
    cur = np.asarray(current, dtype=float)
    tgt = np.asarray(tr.target, dtype=float)
    total = 0.0
    for stage in tr.all_stages():
        lengths = [sum(math.hypot(*leg) for leg in _legs(cur[r], tgt[r], tr.path)) for r in stage]
        total += max(lengths, default=0.0)
    return total


def transition_paths(tr: SlotTransition) -> list[np.ndarray]:
    """Waypoints (k, 2) of each follower's path from start to target."""
    out = []
    for p, q in zip(np.asarray(tr.start, dtype=float), np.asarray(tr.target, dtype=float)):
        pts = [p]
        for leg in _legs(p, q, tr.path):
            pts.append(pts[-1] + leg)
        out.append(np.array(pts))
    return out


def segments_cross(p0, p1, q0, q1) -> bool:
    """True if segments p0-p1 and q0-q1 intersect (touching counts, shared end points too)."""
    p0, p1, q0, q1 = (np.asarray(v, dtype=float) for v in (p0, p1, q0, q1))

    def orient(a, b, c) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    def on_seg(a, b, c) -> bool:
        return min(a[0], b[0]) - _TOL <= c[0] <= max(a[0], b[0]) + _TOL and min(a[1], b[1]) - _TOL <= c[1] <= max(a[1], b[1]) + _TOL

    d1, d2 = orient(q0, q1, p0), orient(q0, q1, p1)
    d3, d4 = orient(p0, p1, q0), orient(p0, p1, q1)
    if ((d1 > _TOL and d2 < -_TOL) or (d1 < -_TOL and d2 > _TOL)) and ((d3 > _TOL and d4 < -_TOL) or (d3 < -_TOL and d4 > _TOL)):
        return True
    return any(
        abs(d) <= _TOL and on_seg(a, b, c)
        for d, a, b, c in ((d1, q0, q1, p0), (d2, q0, q1, p1), (d3, p0, p1, q0), (d4, p0, p1, q1))
    )


def paper_library_path() -> Path:
    """Where the shipped library of the paper is (reading it is the caller's I/O)."""
    return Path(__file__).resolve().parents[1] / "formations" / "paper.toml"


# ---------------------------------------------------------------- internals
def _half_widths(ly: np.ndarray, e: float) -> tuple[float, float]:
    ly = np.append(np.asarray(ly, dtype=float), 0.0)  # the leader is at the origin
    return float(max(ly.max(), 0.0) + e / 2.0), float(max(-ly.min(), 0.0) + e / 2.0)


def _legs(p: np.ndarray, q: np.ndarray, path: str) -> list[np.ndarray]:
    d = q - p
    if path == "straight":
        return [d]
    dx, dy = np.array([d[0], 0.0]), np.array([0.0, d[1]])
    return [dx, dy] if path == "x_then_y" else [dy, dx]


def _advance(p: np.ndarray, legs: list[np.ndarray], norms: list[float], dist: float) -> np.ndarray:
    """``p`` moved ``dist`` along its ``legs`` (of lengths ``norms``)."""
    out = p.copy()
    for leg, n in zip(legs, norms):
        if n <= 0.0:
            continue
        take = min(dist, n)
        out = out + leg * (take / n)
        dist -= take
        if dist <= 0.0:
            break
    return out


def _led_by(sf: SubFleetSpec, leader: int, role) -> SubFleetSpec:
    """Sub-fleet ``sf`` in the role space of a library rerooted around
    ``leader`` (``role`` maps old roles to new): a sub-fleet with ``leader``
    among its members is led by it from its place (the others' places, and
    the old sub-leader's, held relative to it)."""
    if leader in sf.members:
        places = dict(zip((sf.leader, *sf.members), [(0.0, 0.0), *zip(sf.lx, sf.ly)]))
        ox, oy = places[leader]
        members = [v for v in (sf.leader, *sf.members) if v != leader]
        sf = dataclasses.replace(sf, leader=leader, members=tuple(members),
                                 lx=tuple(places[v][0] - ox for v in members), ly=tuple(places[v][1] - oy for v in members))
    return dataclasses.replace(sf, leader=role(sf.leader), members=tuple(role(m) for m in sf.members))


def _check_formation(fs: FormationSpec, lib: LibrarySpec) -> str:
    """A readable problem with formation ``fs``, or '' if it is valid."""
    n_f = lib.vehicles - 1
    if len(fs.lx) != n_f or len(fs.ly) != n_f:
        return f"expected {n_f} slots (vehicles - 1) in lx and ly, got {len(fs.lx)} and {len(fs.ly)}"
    lo = fs.min_spacing if fs.min_spacing is not None else fs.spacing
    hi = fs.max_spacing if fs.max_spacing is not None else fs.spacing
    if not lo <= fs.spacing <= hi:
        return f"needs min_spacing <= spacing <= max_spacing, got {lo} <= {fs.spacing} <= {hi}"
    k = lo / fs.spacing
    pts = np.vstack([[0.0, 0.0], np.stack([fs.lx, fs.ly], axis=1) * k])
    problem = _too_close(pts, ["the leader", *(f"follower {v}" for v in range(1, len(pts)))], lib, f"at spacing {lo}")
    if problem:
        return problem
    seen: list[int] = [v for st in fs.order for v in st]
    bad = [v for v in seen if not 1 <= v <= n_f]
    if bad or len(set(seen)) != len(seen):
        return f"order must list followers 1..{n_f} at most once each, got {[list(s) for s in fs.order]}"
    if fs.kind == "split":
        return _check_split(fs, lib, k)
    if fs.subfleet:
        return "only a formation of kind 'split' has sub-fleets"
    return ""


def _check_split(fs: FormationSpec, lib: LibrarySpec, k: float) -> str:
    if len(fs.subfleet) < 2:
        return "a split needs at least two sub-fleets"
    covered = [v for sf in fs.subfleet for v in (sf.leader, *sf.members)]
    if sorted(covered) != list(range(lib.vehicles)):
        return f"sub-fleets must hold every vehicle 0..{lib.vehicles - 1} exactly once, got {sorted(covered)}"
    if not any(sf.leader == 0 for sf in fs.subfleet):
        return "the fleet's leader (vehicle 0) must lead one sub-fleet"
    if len({sf.side for sf in fs.subfleet}) != len(fs.subfleet):
        return "each sub-fleet needs its own side"
    for sf in fs.subfleet:
        if len(sf.lx) != len(sf.members) or len(sf.ly) != len(sf.members):
            return f"sub-fleet '{sf.name}': expected {len(sf.members)} slots, got {len(sf.lx)} and {len(sf.ly)}"
        pts = np.vstack([[0.0, 0.0], np.stack([sf.lx, sf.ly], axis=1).reshape(-1, 2) * k])
        names = [f"vehicle {sf.leader}", *(f"vehicle {v}" for v in sf.members)]
        problem = _too_close(pts, names, lib, f"in sub-fleet '{sf.name}'")
        if problem:
            return problem
    return ""


def _too_close(pts: np.ndarray, names: list[str], lib: LibrarySpec, where: str) -> str:
    """Which two of ``pts`` (named by ``names``) are closer than the library allows, or ''."""
    if len(pts) < 2:
        return ""
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    d[np.tril_indices(len(pts))] = np.inf
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    need = lib.slot_separation_m
    if d[i, j] >= need - 1e-6:
        return ""
    why = f"min_spacing_m = {lib.min_spacing_m}" if need == lib.min_spacing_m else f"vehicle_width_m + {MIN_SLOT_GAP_M} m = {need}"
    return f"{names[i]} and {names[j]} are {d[i, j]:.2f} m apart {where}, closer than {why}"
