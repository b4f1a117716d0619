"""Random worlds for ``fleetctl sweep``: roads, narrowings, obstacles and fleets.

:func:`generate_world` turns ``(seed, index)`` into one world: a scenario table
(the same keys as a hand-written scenario, docs/scenarios.md), a formation
library table when the fleet's library is generated rather than shipped, and
the world's class and feasibility.  Nothing is written here
(:mod:`fleetctl.sweep` writes the files) and only the shipped libraries are
read; the same ``(seed, index)`` always
gives the same world, whatever the number of worlds asked for.

Geometry.  A road is a centre line (straight, or straight-arc-straight) with
a left and a right half-width along its arc length ``s``.  Its features, in
this order along the road: an optional narrowing (symmetric: both edges close
in; one-sided: only the left edge does) and an optional obstacle (a block of
random width, length and lateral offset, in the full-width road) leaving a
left and a right channel.

Feasibility is decided here, from the geometry, never from a run: a
cross-section *admits* a formation of the library if its free width is at
least the formation's width at its smallest spacing, plus the library's
``width_margin_m`` on each side, plus on a curve the sag of the sampled
edges' chords.  No offtracking: a follower behind its leader drives in the
leader's tracks (its slot is read along the leader's trail, core/trail.py).  A world is feasible if its
narrowing admits some formation of ``reshape_order`` and, at its obstacle,
at least one channel admits the narrowest one (every vehicle through one
side).  Whether the split's sub-fleets fit both channels is reported as
``split_fits``, not required.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field as dc_field

import numpy as np

from fleetctl.core.formations import MIN_SLOT_GAP_M, Formation, FormationLibrary, paper_library_path
from fleetctl.settings import load_toml

SHIPPED = {"paper": (5, 2.0), "line7": (7, 2.0)}  # library name -> (vehicles, vehicle width) it is for
VEHICLES = (3, 9)
WIDTH_M = (0.5, 3.0)
CRUISE_MPS = 2.0
WIDTH_MARGIN_M = 0.5  # the shipped libraries' margin, used by the generated ones too
ARC_STEP_M = 10.0  # sampling of curved edges and routes: chord error < 9 cm at R >= 150 m; each segment costs every ray of every scan
START_S = 5.0  # the leader starts this far along the road
END_WIDEN_M = 15.0  # the taper of the last stretch's widening (see generate_world)
END_SLACK_M = 2.0  # room past l_0 each side of the last stretch's base formation (see generate_world)
TIER_GAP_M = 0.2  # a chosen width stays this far from the edge of its fit class
ROUTE_HOLD_M = 5.0  # the route is in a one-sided narrowing's middle this far before and past it (see _route_offsets)
ROUTE_TURN_DEG = 30.0  # and moves in and out no steeper than this
ROUTE_GRID_M = 0.5  # resolution of those moves


@dataclass(frozen=True)
class WorldClass:
    """What a world is made of, and what its geometry admits."""

    road: str  # straight | curved (the route turns by 10 degrees or more)
    narrowing: str  # none | symmetric | one-sided
    narrow_fits: str  # for a narrowing: the widest formation kind that fits, or "nothing"; else ""
    obstacle: bool
    channels: str  # with an obstacle: both | one | none (channels admitting the narrowest formation); else ""
    split_fits: bool  # the library's split fits the two channels (margins included)
    vehicles: int
    width_m: float
    library: str  # paper | line7 | generated
    feasible: bool
    why_infeasible: str
    road_width_m: float = 0.0
    narrow_width_m: float | None = None
    channels_m: tuple[float, float] | None = None  # (left, right) free widths beside the obstacle
    turn_deg: float = 0.0  # how far the route turns from start to end
    blocked_from_s_m: float | None = None  # infeasible: centre-line arc length where the free width first drops below the narrowest formation's need

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class GeneratedWorld:
    index: int
    name: str
    world_class: WorldClass
    scenario: dict  # the scenario table, library given by file name when generated
    library: dict | None  # the generated library table, None for a shipped one
    library_file: str | None
    centre: CentreLine  # the road's centre line, for reading where along the road a point is


# ------------------------------------------------------------------ fleets
def generated_library(vehicles: int, width_m: float) -> dict:
    """A library table in the style of paper.toml / line7.toml for any fleet.

    Followers 1..r are on the right (inside out), r+1..n-1 on the left, r =
    ceil((n-1)/2).  Spacings scale with the vehicle (5 m nominal, 3 m minimum
    for the paper's 2 m vehicles) but never below the vehicle width plus
    MIN_SLOT_GAP_M: line abreast; narrowed (inner pair beside the leader, the
    rest in two columns behind, as line7's); column (single file, outer
    followers to the back first); a split: the leader keeps the left side,
    follower 1 leads the right side."""
    e = float(width_m)
    d_min = round(max(1.5 * e, e + MIN_SLOT_GAP_M), 3)
    sp = round(max(2.5 * e, d_min + 1.0), 3)
    right = list(range(1, (vehicles - 1 + 1) // 2 + 1))
    left = list(range(len(right) + 1, vehicles))
    depth = {v: j for side in (right, left) for j, v in enumerate(side, start=1)}
    sign = {v: (-1.0 if v in right else 1.0) for v in depth}
    followers = list(range(1, vehicles))

    def row(name, kind, lx, ly, spacing, **extra):
        return {"name": name, "kind": kind, "spacing": spacing, "min_spacing": d_min, "max_spacing": spacing,
                "lx": [round(x, 4) for x in lx], "ly": [round(y, 4) for y in ly], **extra}

    # stages outermost first, both sides together
    stages = [[v for v in followers if depth[v] == j] for j in range(max(depth.values()), 0, -1)]
    base = row("line_abreast", "base", [0.0] * len(followers), [sign[v] * depth[v] * sp for v in followers], sp, path="straight")
    # the narrowed shape is given at d_min, like Table 2 (at spacing 3)
    narrowed = row(
        "narrowed", "narrowed",
        [-(depth[v] - 1) * d_min * 5.0 / 3.0 for v in followers],
        [sign[v] * d_min * (1.0 if depth[v] == 1 else 0.5) for v in followers],
        d_min, order=stages, path="x_then_y",
    )
    narrowed["max_spacing"] = sp
    column = row("column", "column", [-(2 * depth[v] - (1 if v in right else 0)) * sp for v in followers], [0.0] * len(followers), sp, order=stages, path="x_then_y")
    split = row("split", "split", base["lx"], base["ly"], sp)
    split["subfleet"] = [
        {"name": "A", "side": "left", "leader": 0, "members": left, "lx": [0.0] * len(left), "ly": [depth[v] * sp for v in left]},
        {"name": "B", "side": "right", "leader": 1, "members": right[1:], "lx": [0.0] * (len(right) - 1), "ly": [-(depth[v] - 1) * sp for v in right[1:]]},
    ]
    shapes = [base, narrowed, column] if vehicles >= 5 else [base, column]  # with one follower a side "narrowed" is the line abreast
    return {
        "vehicles": vehicles, "vehicle_width_m": e, "min_spacing_m": d_min, "width_margin_m": WIDTH_MARGIN_M,
        "base": "line_abreast", "reshape_order": [f["name"] for f in shapes], "split_order": ["split"],
        "formation": [*shapes, split],
    }


def _formation_need(f: Formation, margin: float, radius: float) -> float:
    """Free width ``f`` needs at its smallest spacing: width, margins, the chords' sag on a curve."""
    s = f.min_spacing
    if not math.isfinite(radius):
        return f.width(s) + 2.0 * margin
    # the sag of the sampled edges' chords (each side of a channel may cut in)
    return f.width(s) + 2.0 * margin + 2.0 * ARC_STEP_M**2 / (8.0 * radius)


def formation_needs(lib: FormationLibrary, radius: float = math.inf) -> list[tuple[str, float]]:
    """(kind, free width needed) of every formation of ``reshape_order``, widest first."""
    return [(lib.get(n).kind, _formation_need(lib.get(n), lib.spec.width_margin_m, radius)) for n in lib.spec.reshape_order]


def admits(lib: FormationLibrary, free_width: float, radius: float = math.inf) -> str:
    """The kind of the widest formation that fits ``free_width``, or "nothing"."""
    for kind, need in formation_needs(lib, radius):
        if free_width >= need - 1e-9:
            return kind
    return "nothing"


# ------------------------------------------------------------------ roads
@dataclass(frozen=True)
class CentreLine:
    """Straight to ``arc_start``, an arc of signed ``radius`` over ``arc_length``, straight on."""

    arc_start: float = math.inf
    arc_length: float = 0.0
    radius: float = math.inf  # > 0 turns left

    def heading(self, s: np.ndarray) -> np.ndarray:
        along = np.clip(np.asarray(s, dtype=float) - self.arc_start, 0.0, self.arc_length)
        return along / self.radius if math.isfinite(self.radius) else np.zeros_like(along)

    def point(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        if not math.isfinite(self.radius):
            return np.stack([s, np.zeros_like(s)], axis=-1)
        a, R = self.arc_start, self.radius
        on = np.clip(s - a, 0.0, self.arc_length)
        th = on / R
        x = np.minimum(s, a) + R * np.sin(th)
        y = R * (1.0 - np.cos(th))
        past = np.maximum(s - a - self.arc_length, 0.0)
        return np.stack([x + past * np.cos(th), y + past * np.sin(th)], axis=-1)

    def offset(self, s: np.ndarray, n: np.ndarray) -> np.ndarray:
        th = self.heading(s)
        return self.point(s) + np.asarray(n, dtype=float)[..., None] * np.stack([-np.sin(th), np.cos(th)], axis=-1)

    def arc_length_at(self, xy: np.ndarray, s0: float, s1: float, step: float = 0.05) -> np.ndarray:
        """Arc length in [s0, s1] of the centre-line point nearest each of the points ``xy`` (n x 2)."""
        ss = np.arange(s0, s1 + step, step)
        line = self.point(ss)
        d2 = ((np.asarray(xy, dtype=float)[:, None, :] - line[None, :, :]) ** 2).sum(axis=-1)
        return ss[np.argmin(d2, axis=1)]

    def radius_over(self, s0: float, s1: float) -> float:
        """|radius| if [s0, s1] touches the arc, else inf."""
        if s1 < self.arc_start or s0 > self.arc_start + self.arc_length:
            return math.inf
        return abs(self.radius)

    def arc_samples(self, s0: float, s1: float) -> list[float]:
        if not math.isfinite(self.radius):
            return []
        a, b = max(s0, self.arc_start), min(s1, self.arc_start + self.arc_length)
        return list(np.arange(a, b, ARC_STEP_M)) + [b] if b > a else []


def _uniform(rng, lo, hi, ndigits=2) -> float:
    return round(float(rng.uniform(lo, hi)), ndigits)


def _pick_width(rng, lo: float, hi: float) -> float:
    """A width inside [lo, hi] kept TIER_GAP_M off both ends where there is room."""
    if hi - lo > 2 * TIER_GAP_M:
        lo, hi = lo + TIER_GAP_M, hi - TIER_GAP_M
    return _uniform(rng, lo, hi)


@dataclass(frozen=True)
class _Fleet:
    name: str  # paper | line7 | generated
    vehicles: int
    width_m: float
    table: dict | None  # the generated library's table
    lib: FormationLibrary


@dataclass
class _Road:
    """The road as it is laid out, feature by feature, along the centre line."""

    centre: CentreLine
    half_width: float
    s: float = 60.0  # where the next feature may start
    knots_l: list[tuple[float, float]] = dc_field(default_factory=list)  # (s, lateral offset) of the left edge
    knots_r: list[tuple[float, float]] = dc_field(default_factory=list)
    why: list[str] = dc_field(default_factory=list)  # what makes the world infeasible
    blocked_from: float | None = None  # where the first feature no formation passes begins (see WorldClass)

    def block(self, why: str, s: float) -> None:
        self.why.append(why)
        if self.blocked_from is None:
            self.blocked_from = round(s, 2)

    def __post_init__(self):
        self.knots_l.append((-20.0, self.half_width))  # full width from behind the start
        self.knots_r.append((-20.0, -self.half_width))


def _pick_fleet(rng, index: int) -> _Fleet:
    if rng.random() < 0.3:
        name = "paper" if rng.random() < 0.5 else "line7"
        vehicles, e = SHIPPED[name]
        return _Fleet(name, vehicles, e, None, FormationLibrary.from_table(load_toml(paper_library_path().with_name(f"{name}.toml")), source=name))
    vehicles = int(rng.integers(VEHICLES[0], VEHICLES[1] + 1))
    e = round(float(rng.uniform(*WIDTH_M)), 1)
    table = generated_library(vehicles, e)
    return _Fleet("generated", vehicles, e, table, FormationLibrary.from_table(table, source=f"world {index} library"))


def _add_narrowing(rng, road: _Road, lib: FormationLibrary, kind: str, e: float) -> tuple[str, float]:
    """Lay a narrowing of ``kind`` out on ``road``: (widest formation kind that fits, its width)."""
    H = road.half_width
    taper, length, reopen = _uniform(rng, 40.0, 80.0), _uniform(rng, 40.0, 80.0), _uniform(rng, 20.0, 40.0)
    a, b = road.s, road.s + taper
    c, d = b + length, b + length + reopen
    radius = road.centre.radius_over(b, c)
    needs = formation_needs(lib, radius)
    # widths of the fit classes: [column, narrowed), [narrowed, line) ..., [line, 2H); below the column nothing
    bounds = sorted([max(0.5 * e, min(n for _, n in needs) - 3.0), *(n for _, n in needs), 2 * H])
    # below the narrowest formation ("nothing fits") in 15 % of narrowings, else any fit class
    tier = 0 if rng.random() < 0.15 else int(rng.integers(1, len(bounds) - 1))
    width = _pick_width(rng, bounds[tier], bounds[tier + 1])
    edge_l, edge_r = (width / 2.0, -width / 2.0) if kind == "symmetric" else (-H + width, -H)
    road.knots_l += [(a, H), (b, edge_l), (c, edge_l), (d, H)]
    road.knots_r += [(a, -H), (b, edge_r), (c, edge_r), (d, -H)]
    fits = admits(lib, width, radius)
    if fits == "nothing":
        # the free width falls linearly from 2H at a to width at b
        need = min(n for _, n in needs)
        road.block(f"narrowing {width:.2f} m < {need:.2f} m the narrowest formation needs", a + (2 * H - need) / (2 * H - width) * taper)
    road.s = d + 30.0
    return fits, width


def _add_obstacle(rng, road: _Road, lib: FormationLibrary) -> tuple[str, bool, tuple[float, float], np.ndarray]:
    """An obstacle on ``road``: (channels class, split fits, (left, right) channel widths, polygon)."""
    H, margin = road.half_width, lib.spec.width_margin_m
    length = _uniform(rng, 8.0, 40.0)
    a, b = road.s, road.s + length
    need = min(n for _, n in formation_needs(lib, road.centre.radius_over(a, b)))
    W = 2 * H
    channels = str(rng.choice(["both", "one", "none"], p=[0.45, 0.4, 0.15]))
    small = (max(0.3, need - 3.0), need)  # a channel that does not admit a column
    big = (need, W - 1.0 - need)  # one that does, leaving room for an obstacle >= 1 m and the other channel
    if channels == "both":
        c1 = _pick_width(rng, need, W - 1.0 - need)
        c2 = _pick_width(rng, need, W - 1.0 - c1)
    elif channels == "one":
        c1, c2 = _pick_width(rng, *big), _pick_width(rng, *small)
    else:
        c1, c2 = _pick_width(rng, *small), _pick_width(rng, *small)
    left_w, right_w = (c1, c2) if rng.random() < 0.5 else (c2, c1)
    if channels == "both" and lib.spec.split_order and rng.random() < 0.5:
        # half of the two-channel worlds are wide enough on both sides for the split's sub-fleets
        split = lib.get(lib.spec.split_order[0])
        sub = split.subfleet_widths(split.min_spacing)
        extra = need - _formation_need(lib.get(lib.spec.reshape_order[-1]), 0.0, math.inf) - 2 * margin  # the curve's share of need
        need_l, need_r = (sub.get(side, 0.0) + 2 * margin + max(extra, 0.0) for side in ("left", "right"))
        if need_l + need_r + 1.0 <= W:
            left_w = _pick_width(rng, need_l, W - 1.0 - need_r)
            right_w = _pick_width(rng, need_r, W - 1.0 - left_w)
    n_lo, n_hi = -H + right_w, H - left_w
    ss = np.array(sorted({a, b, *road.centre.arc_samples(a, b)}))
    ring = np.vstack([road.centre.offset(ss, np.full(len(ss), n_lo)), road.centre.offset(ss[::-1], np.full(len(ss), n_hi))])
    fits = sum(w >= need - 1e-9 for w in (left_w, right_w))
    if fits == 0:
        road.block(f"channels {left_w:.2f} / {right_w:.2f} m both < {need:.2f} m the narrowest formation needs", a)
    road.s = b + 30.0
    return {2: "both", 1: "one", 0: "none"}[fits], lib.split_fitting(left_w, right_w) is not None, (left_w, right_w), ring


def generate_world(seed: int, index: int) -> GeneratedWorld:
    """World ``index`` of the sweep seeded ``seed`` (independent of how many are generated)."""
    rng = np.random.default_rng([seed, index])
    fleet = _pick_fleet(rng, index)
    lib, e, vehicles, lib_name, lib_table = fleet.lib, fleet.width_m, fleet.vehicles, fleet.name, fleet.table
    margin = lib.spec.width_margin_m
    base = lib.base
    # the road: half-width on each side of the centre line
    H = round(max(base.half_widths()) + margin + float(rng.uniform(2.0, 8.0)), 2)
    curved = rng.random() < 0.5
    centre = CentreLine()
    if curved:
        R = float(rng.uniform(150.0, 400.0)) * (1 if rng.random() < 0.5 else -1)
        angle = math.radians(float(rng.uniform(20.0, 60.0)))
        centre = CentreLine(arc_start=_uniform(rng, 30.0, 100.0), arc_length=round(abs(R) * angle, 2), radius=round(R, 2))
    road = _Road(centre, H)
    narrowing = str(rng.choice(["none", "symmetric", "one-sided"]))
    narrow_fits, narrow_width = _add_narrowing(rng, road, lib, narrowing, e) if narrowing != "none" else ("", None)
    obstacle = rng.random() < 0.6
    channels, split_fits, channel_widths, obstacle_poly = _add_obstacle(rng, road, lib) if obstacle else ("", False, None, None)
    knots_l, knots_r, why, s = road.knots_l, road.knots_r, road.why, road.s
    end = s + 40.0  # room to restore and settle before the route ends
    # The last stretch lets the base formation stand at its nominal spacing: no
    # boundary within l_0 = w + d (eqs. 25-26, so eq. 31 restores the spacing
    # fully), plus the margin.  On a road narrower than that eq. 31 holds the
    # spacing below nominal for as long as the road goes on, and the mission
    # (which ends in the base formation at nominal spacing) could not end.
    # END_SLACK_M is for the leader, which stops at the end up to a metre or
    # so off the route when it came back from a channel late (a wide fleet's
    # slow leader turns slowly): 0.5 m held 0074's spacing at 5.8 of 6.0 m.
    H_end = max(H, round(max(base.half_widths()) + base.spec.spacing + margin + END_SLACK_M, 2))
    if H_end > H:
        knots_l += [(s, H), (s + END_WIDEN_M, H_end)]
        knots_r += [(s, -H), (s + END_WIDEN_M, -H_end)]
    knots_l.append((end + 40.0, H_end))
    knots_r.append((end + 40.0, -H_end))

    # --- sampled edges and mission route
    kl, kr = np.array(knots_l), np.array(knots_r)
    samples = np.array(sorted({*kl[:, 0], *kr[:, 0], *centre.arc_samples(-20.0, end + 40.0), START_S, end}))
    nl = np.interp(samples, kl[:, 0], kl[:, 1])
    nr = np.interp(samples, kr[:, 0], kr[:, 1])
    left_edge, right_edge = centre.offset(samples, nl), centre.offset(samples, nr)
    route_s, route_n = _route_offsets(samples, (nl + nr) / 2.0, end)
    route = centre.offset(route_s, route_n)
    start_xy = centre.offset(np.array([START_S]), np.interp([START_S], route_s, route_n))[0]
    start_th = float(centre.heading(np.array([START_S]))[0])
    feasible = not why and admits(lib, 2 * H) != "nothing"
    turn = round(math.degrees(abs(float(centre.heading(np.array([end]))[0]))), 1)  # the arc may start or end past the route

    name = f"{index:04d}"
    lib_file = f"{name}-library.toml" if lib_table is not None else None
    slots = base.slots()
    scenario = {
        "name": f"world-{name}",
        "description": _describe(turn, narrowing, narrow_fits, channels, vehicles, e, lib_name),
        "seed": int(rng.integers(0, 2**31 - 1)),
        "vehicle": {"width_m": e, "guide_offset_m": 0.5, "v_max_mps": 5.0, "w_max_radps": 2.0, "actuator": {"tau_s": 0.2, "accel_max_mps2": 3.0}},
        "sim": {"duration_s": round(2.0 * (end - START_S) / CRUISE_MPS + 40.0, 1), "physics_dt_s": 0.01, "control_period_s": 0.05,
                "command_latency_s": 0.1, "pose_noise_m": 0.02, "heading_noise_rad": 0.002},
        "controller": {"k1": 1.0, "k2": 1.0},
        "fleet": {"leader_start": [round(float(start_xy[0]), 3), round(float(start_xy[1]), 3), round(start_th, 5)],
                  "leader_speed_mps": CRUISE_MPS, "slots_x": [float(x) for x in slots[:, 0]], "slots_y": [float(y) for y in slots[:, 1]]},
        "mission": {"waypoints": _pts(route)},
        "sensor": {"sectors": 72, "max_range_m": 60.0, "noise_sigma_m": 0.05, "rate_hz": 10.0},
        "decision": {"cruise_speed_mps": CRUISE_MPS, "library": lib_file or lib_name},
        "world": {"boundaries": [{"points": _pts(right_edge)}, {"points": _pts(left_edge)}],
                  "obstacles": [{"points": _pts(obstacle_poly)}] if obstacle_poly is not None else []},
    }
    cls = WorldClass(
        road="curved" if turn >= 10.0 else "straight", narrowing=narrowing, narrow_fits=narrow_fits, obstacle=obstacle,
        channels=channels, split_fits=split_fits, vehicles=vehicles, width_m=e, library=lib_name,
        feasible=feasible, why_infeasible="; ".join(why),
        road_width_m=2 * H, narrow_width_m=narrow_width, channels_m=channel_widths, turn_deg=turn,
        blocked_from_s_m=road.blocked_from,
    )
    return GeneratedWorld(index, name, cls, scenario, lib_table, lib_file, centre)


def _route_offsets(samples: np.ndarray, mid: np.ndarray, end: float) -> tuple[np.ndarray, np.ndarray]:
    """The mission route from 0 to ``end`` along the centre line: (s, lateral
    offset) of its waypoints.  The road's middle, except at the ends of a
    one-sided narrowing's channel: there the middle bends at up to 63 degrees,
    and a route on it cut the channel's corners: it turned towards the inside
    corner it had just passed, 1.18 m from it in a 3.15 m channel (sweep seed
    1, world 0160), which the leader's lane then read as 2.7 m.  So the route
    is in the channel's middle from ``ROUTE_HOLD_M`` before the channel to as
    far past it, and moves in and out no steeper than ``ROUTE_TURN_DEG``.
    The middle of a one-sided narrowing is right of the centre line (only the
    left edge moves in), so the route keeps to the right of the middle: at
    least as far from the left edge, and no nearer the right one, than the
    channel's middle is."""
    grid = np.union1d(np.arange(0.0, end, ROUTE_GRID_M), samples[(samples >= 0.0) & (samples <= end)])
    m = np.interp(grid, samples, mid)
    n = np.minimum.reduce([m, np.interp(grid - ROUTE_HOLD_M, samples, mid), np.interp(grid + ROUTE_HOLD_M, samples, mid)])
    rise = math.tan(math.radians(ROUTE_TURN_DEG)) * np.diff(grid)
    for k in range(1, len(grid)):  # out of the channel no steeper than ROUTE_TURN_DEG
        n[k] = min(n[k], n[k - 1] + rise[k - 1])
    for k in range(len(grid) - 2, -1, -1):  # and into it
        n[k] = min(n[k], n[k + 1] + rise[k])
    # keep the samples and the grid points where the offset bends
    bend = np.zeros(len(grid), dtype=bool)
    bend[[0, -1]] = True
    d = np.diff(n) / np.diff(grid)
    bend[1:-1] = np.abs(np.diff(d)) > 1e-9
    keep = bend | np.isin(grid, samples)
    return grid[keep], n[keep]


def _pts(a: np.ndarray) -> list[list[float]]:
    return [[round(float(x), 3), round(float(y), 3)] for x, y in a]


def _describe(turn, narrowing, narrow_fits, channels, vehicles, e, lib) -> str:
    parts = [f"curved ({turn:.0f} deg)" if turn >= 10.0 else "straight"]
    if narrowing != "none":
        parts.append(f"{narrowing} narrowing ({narrow_fits} fits)")
    if channels:
        parts.append("obstacle (" + {"both": "both channels fit", "one": "one channel fits", "none": "no channel fits"}[channels] + ")")
    return ", ".join(parts) + f"; {vehicles} vehicles {e} m wide, {lib} library"
