"""Maps of a run: the road and the fleet, zoomed to the corridor it drove.

Drawn at equal aspect so a footprint looks like one; a long corridor is cut
into strips along its longer axis (stacked, each zoomed to the part of the
fleet inside it) so the formation is metres wide on the page, not a line.
Footprints (disc of the vehicle width, or its length x width rectangle) are
drawn at the start, at each formation change and at the end.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

MAX_STRIP_ASPECT = 3.5  # a strip at most this many times longer than wide
MAX_STRIPS = 4
FIG_WIDTH_IN = 12.0
MARK_MIN_GAP_S = 4.0  # footprints at two changes closer in time than this are drawn once


@dataclass
class Track:
    """What a map draws of one run."""

    title: str
    t: np.ndarray  # (K,)
    pose: np.ndarray  # (K, n, 3)
    leaders: list[int]  # vehicles that led a (sub-)fleet at some tick
    changes: list[dict]  # {t, kind, formation}
    events: list[dict]  # {t, kind, detail}
    note: str = ""  # a line of outcome under the title


def track_of(result, title: str, note: str = "") -> Track:
    """A Track from a :class:`fleetctl.runner.SimResult`."""
    leaders = sorted({int(i) for i in np.flatnonzero((result.leader_of < 0).any(axis=0))})
    return Track(title, result.t, result.pose, leaders, [c.as_dict() for c in result.changes], result.events, note)


def marks(track: Track) -> list[tuple[int, str]]:
    """(tick, label) where footprints go: start, each change (close ones merged), end."""
    out = [(0, "start")]
    last_t = 0.0
    for ch in track.changes:
        if ch["t"] - last_t < MARK_MIN_GAP_S:
            continue
        k = int(np.searchsorted(track.t, ch["t"]))
        out.append((min(k, len(track.t) - 1), f"{ch['kind']} {ch['formation']}"))
        last_t = ch["t"]
    if track.t[-1] - last_t >= MARK_MIN_GAP_S:
        out.append((len(track.t) - 1, "end"))
    return out


def corridor_strips(tracks: list[Track], pad: float) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """(xlim, ylim) of each strip covering every track's vehicles, padded."""
    xy = np.concatenate([tr.pose[..., :2].reshape(-1, 2) for tr in tracks])
    lo, hi = xy.min(axis=0) - pad, xy.max(axis=0) + pad
    span = hi - lo
    along = 0 if span[0] >= span[1] else 1
    k = int(min(MAX_STRIPS, max(1, math.ceil(span[along] / (MAX_STRIP_ASPECT * span[1 - along])))))
    edges = np.linspace(lo[along], hi[along], k + 1)
    strips = []
    for a, b in zip(edges[:-1], edges[1:]):
        inside = xy[(xy[:, along] >= a - pad) & (xy[:, along] <= b + pad)]
        c_lo, c_hi = (inside[:, 1 - along].min() - pad, inside[:, 1 - along].max() + pad) if len(inside) else (lo[1 - along], hi[1 - along])
        box = [(a, b), (c_lo, c_hi)] if along == 0 else [(c_lo, c_hi), (a, b)]
        strips.append((box[0], box[1]))
    return strips


def strip_heights(strips) -> list[float]:
    """Height of each strip at FIG_WIDTH_IN wide and equal aspect (bounded for a readable page)."""
    return [min(max(FIG_WIDTH_IN * (y[1] - y[0]) / (x[1] - x[0]), 1.6), 9.0) for x, y in strips]


def draw_track(ax, track: Track, scenario, xlim, ylim, *, footprints: bool = True, legend: bool = True) -> None:
    """Road, trajectories, footprints at the marks and contacts (red x) on ``ax``."""
    import matplotlib.patches as mpatches

    draw_world(ax, scenario.world)
    n = track.pose.shape[1]
    many = n > 12
    colours = [f"C{i % 10}" for i in range(n)]
    for i in range(n):
        lead = i in track.leaders
        ax.plot(track.pose[:, i, 0], track.pose[:, i, 1], lw=2.0 if lead else (0.6 if many else 1.1), color=colours[i],
                label=None if many else vehicle_label(i, track.leaders))
    veh = scenario.vehicle
    if footprints:
        for j, (k, label) in enumerate(marks(track)):
            for i in range(n):
                ax.add_patch(_footprint(mpatches, track.pose[k, i], veh.width_m, veh.length_m, colours[i]))
            x, y = track.pose[k, :, 0], track.pose[k, :, 1]
            if xlim[0] <= x.mean() <= xlim[1] and ylim[0] <= y.mean() <= ylim[1]:
                ax.annotate(f"{label}\nt = {track.t[k]:.0f} s", (x.mean(), y.max()), xytext=(0, 6 + 20 * (j % 2)), textcoords="offset points",  # alternate heights: neighbours do not overlap
                            ha="center", va="bottom", fontsize=7, color="0.15",
                            bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.7", "alpha": 0.85})
    for ev in track.events:
        if ev.get("kind") != "collision":
            continue
        k = min(int(np.searchsorted(track.t, ev["t"])), len(track.t) - 1)
        for i in {int(v) for v in re.findall(r"\d+", ev.get("detail", "")) if int(v) < n}:
            ax.plot(track.pose[k, i, 0], track.pose[k, i, 1], "x", color="red", ms=8, mew=2)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    if legend and not many:
        ax.legend(fontsize=7, loc="best", ncol=2 if n > 5 else 1, framealpha=0.85)


def _footprint(mpatches, pose, width: float, length: float | None, colour: str):
    x, y, th = (float(v) for v in pose)
    style = {"fc": colour, "ec": "k", "lw": 0.6, "alpha": 0.55, "zorder": 3}
    if length is None:
        return mpatches.Circle((x, y), width / 2.0, **style)
    # rectangle centred on the axle midpoint, rotated to the heading
    cx = x - (length / 2.0) * math.cos(th) + (width / 2.0) * math.sin(th)
    cy = y - (length / 2.0) * math.sin(th) - (width / 2.0) * math.cos(th)
    return mpatches.Rectangle((cx, cy), length, width, angle=math.degrees(th), **style)


def vehicle_label(i: int, leaders: list[int]) -> str:
    return "leader 0" if i == 0 else (f"vehicle {i} (sub-leader)" if i in leaders else f"follower {i}")


def draw_world(ax, world) -> None:
    for line in world.boundaries:
        p = np.asarray(line.points)
        ax.plot(p[:, 0], p[:, 1], color="k", lw=1.5)
    for poly in world.obstacles:
        p = np.asarray(poly.points)
        ax.fill(p[:, 0], p[:, 1], color="0.6", edgecolor="k")


def map_figure(plt, tracks: list[Track], scenario, title: str):
    """One map per track (rows), each cut into the same strips; returns the figure."""
    pad = max(4.0, 3.0 * scenario.vehicle.width_m)
    strips = corridor_strips(tracks, pad)
    heights = strip_heights(strips)
    rows = [(tr, s, h) for tr in tracks for s, h in zip(strips, heights)]
    fig, axes = plt.subplots(len(rows), 1, figsize=(FIG_WIDTH_IN, sum(h for *_, h in rows) + 0.6 * len(tracks) + 0.6),
                             gridspec_kw={"height_ratios": [h for *_, h in rows]}, squeeze=False)
    for j, (ax, (tr, (xlim, ylim), _)) in enumerate(zip(axes[:, 0], rows)):
        first = j == 0 or rows[j - 1][0] is not tr
        draw_track(ax, tr, scenario, xlim, ylim, legend=first)
        if first:
            ax.set_title(tr.title + (f"\n{tr.note}" if tr.note else ""), fontsize=9, loc="left")
    fig.suptitle(title, fontsize=11)
    return fig
