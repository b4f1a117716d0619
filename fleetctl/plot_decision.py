"""decision.png: what the decision layer saw and did, in four labelled panels.

1. influence factors alpha_l (solid) and alpha_r (dashed) of each (sub-)leader
   (eqs. 25-26, the telemetry keys ``alpha_l[i]``, ``alpha_r[i]``: the values
   eq. 31 scales the spacing by), beta (dotted) where it slowed the leader,
   and alpha_m (eq. 32), where eq. 31 reaches the minimum spacing;
2. speeds: each (sub-)leader's, and the band the followers' speeds span;
3. widths, what the changes are decided on: the free lane width each
   (sub-)leader measured (``lane_width[i]``) against ``reshape_width[0]``, the
   width below which the formation no longer fits at its minimum spacing (the
   reshape trigger), the channels ``W_1[i]``, ``W_2[i]`` beside an obstacle in
   the way (the split trigger), and the width the (sub-)fleet occupies (target
   slots plus a vehicle); spacing on the right;
4. the formation (sub-fleet names joined by +) over time.
Every formation change is a vertical line in every panel: shape changes
(reshape, split, merge, restore, promote, blocked) coloured and named in the top panel, scale
changes thin and grey.
"""

from __future__ import annotations

import numpy as np

SHAPE_COLOURS = {"reshape": "tab:purple", "split": "tab:red", "merge": "tab:green", "restore": "tab:blue", "promote": "tab:orange", "blocked": "black"}


def alpha_m_of(result) -> float | None:
    """alpha_m (eq. 32): from a change that reported it, else the scenario's brain."""
    for ch in result.changes:
        if "alpha_m" in ch.factors:
            return float(ch.factors["alpha_m"])
    if result.scenario.decision is None:
        return None
    from fleetctl.brains import build_brain

    return getattr(build_brain(result.scenario), "alpha_m", None)


def fleet_widths(result, leader: int) -> np.ndarray:
    """(K,) width the (sub-)fleet of ``leader`` occupies (target slots, its leader, a vehicle), NaN while it does not lead."""
    ly = np.where(result.leader_of == leader, result.target_slots[..., 1], np.nan)
    ly[:, leader] = 0.0
    with np.errstate(all="ignore"):
        w = np.fmax(np.nanmax(ly, axis=1), 0.0) - np.fmin(np.nanmin(ly, axis=1), 0.0) + result.scenario.vehicle.width_m
    return np.where(result.leader_of[:, leader] < 0, w, np.nan)


def decision_figure(plt, result):
    t, tel = result.t, result.telemetry
    n = result.pose.shape[1]
    leaders = sorted({int(i) for i in np.flatnonzero((result.leader_of < 0).any(axis=0))})
    colours = {i: f"C{i % 10}" for i in range(n)}
    fig, axes = plt.subplots(4, 1, figsize=(12.5, 9.5), sharex=True, gridspec_kw={"height_ratios": [1.2, 1.0, 1.2, 0.8]})
    ax_f, ax_v, ax_w, ax_s = axes

    # 1. factors
    drawn = False
    for i in leaders:
        for key, style in (("alpha_l", "-"), ("alpha_r", "--"), ("beta", ":")):
            series = tel.get(f"{key}[{i}]")
            if series is None or not np.isfinite(series).any() or (key == "beta" and np.nanmax(series) <= 0.0):
                continue
            ax_f.plot(t, series, style, color=colours[i], lw=1.1, label=f"{key} leader {i}")
            drawn = True
    alpha_m = alpha_m_of(result)
    if alpha_m is not None and drawn:
        ax_f.axhline(alpha_m, color="k", lw=1.0, ls="-.", label=f"alpha_m = {alpha_m:.3f} (eq. 31 reaches d_m)")
        # spikes as a boundary or the obstacle appears can be many times alpha_m: keep the limit readable
        peak = max(np.nanmax(tel[k]) for k in tel if k.split("[")[0] in ("alpha_l", "alpha_r", "beta") and np.isfinite(tel[k]).any())
        top = max(4.0 * alpha_m, 1.0)
        if peak > top:
            ax_f.set_ylim(-0.02 * top, top)
            ax_f.text(0.005, 0.97, f"clipped at {top:.2f} (peak {peak:.2f})", transform=ax_f.transAxes, fontsize=7, va="top", color="0.4")
    if not drawn:
        ax_f.text(0.5, 0.5, "no influence factors (traditional fleet: no perception, no change)", transform=ax_f.transAxes, ha="center", fontsize=9)
    ax_f.set_ylabel("factor")
    ax_f.set_title("influence factors (alpha_l solid, alpha_r dashed, beta dotted)", fontsize=9, loc="left")

    # 2. speeds
    followers = np.where(result.leader_of >= 0, result.v, np.nan)
    if np.isfinite(followers).any():
        with np.errstate(all="ignore"):
            ax_v.fill_between(t, np.nanmin(followers, axis=1), np.nanmax(followers, axis=1), color="0.8", label="followers (min..max)")
    for i in leaders:
        ax_v.plot(t, np.where(result.leader_of[:, i] < 0, result.v[:, i], np.nan), color=colours[i], lw=1.3, label=f"leader {i}")
    ax_v.set_ylabel("v (m/s)")
    ax_v.set_title("speeds", fontsize=9, loc="left")

    # 3. widths and spacing
    ax_sp = ax_w.twinx()
    for i in leaders:
        lane = tel.get(f"lane_width[{i}]")
        if lane is not None:
            ax_w.plot(t, lane, color=colours[i], lw=0.9, alpha=0.7, label=f"lane_width, leader {i}")
        for key, style in (("W_1", "--"), ("W_2", (0, (3, 1, 1, 1)))):
            ch = tel.get(f"{key}[{i}]")
            if ch is not None and np.isfinite(ch).any():
                ax_w.plot(t, ch, color=colours[i], lw=0.9, ls=style, label=f"{key} (channel), leader {i}")
        ax_w.plot(t, fleet_widths(result, i), color=colours[i], lw=2.0, label=f"fleet width, leader {i}")
        sp = tel.get(f"spacing[{i}]")
        if sp is not None:
            ax_sp.plot(t, sp, ":", color=colours[i], lw=1.2)
    trigger = tel.get("reshape_width[0]")
    if trigger is not None and np.isfinite(trigger).any():
        ax_w.plot(t, trigger, color="k", lw=1.0, ls="-.", label="reshape_width (reshape below)")
    ax_w.set_ylabel("width (m)")
    ax_sp.set_ylabel("spacing (m), dotted", fontsize=8)
    sp_all = [tel[k] for k in tel if k.startswith("spacing[") and np.isfinite(tel[k]).any()]
    if sp_all:  # from 0, so a 0.3 m step does not look like a collapse
        ax_sp.set_ylim(0.0, 1.15 * max(np.nanmax(x) for x in sp_all))
    ax_w.set_title("free lane width and channels (thin) vs the reshape trigger (dash-dot) and the width the fleet occupies (thick)", fontsize=9, loc="left")
    lane_all = [tel[k] for k in tel if k.startswith("lane_width[")]
    if lane_all:  # the lane estimate can be the whole scan range in the open: keep the fleet's scale readable
        top = max(np.nanmax(fleet_widths(result, i)) for i in leaders) * 2.5
        finite = [np.nanmax(x) for x in lane_all if np.isfinite(x).any()]
        if finite and max(finite) > top:
            ax_w.set_ylim(0.0, top)

    # 4. formation timeline
    names = list(dict.fromkeys(result.formation))
    idx = np.array([names.index(f) for f in result.formation[: len(t)]])
    ax_s.step(t[: len(idx)], idx, where="post", color="k", lw=1.5)
    ax_s.set_yticks(range(len(names)), names, fontsize=8)
    ax_s.set_ylim(-0.5, len(names) - 0.5)
    ax_s.set_ylabel("formation")
    ax_s.set_title("formation (sub-fleets joined by +)", fontsize=9, loc="left")
    ax_s.set_xlabel("t (s)")

    _mark_changes(axes, result.changes, float(t[-1]))
    for ax in (ax_f, ax_v, ax_w):
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.06, 1.0), borderaxespad=0.0)  # outside: never over a change label
    fig.suptitle(f"{result.scenario.name}: decision layer", fontsize=11)
    fig.align_ylabels(axes)
    return fig


LABEL_GAP = 0.04  # shape changes closer than this fraction of the run share one label


def _mark_changes(axes, changes, t_end: float) -> None:
    top = axes[0]
    clusters: list[list] = []
    for ch in changes:
        colour = SHAPE_COLOURS.get(ch.kind)
        for ax in axes:
            if colour is None:
                ax.axvline(ch.t, color="0.6", lw=0.5, ls=":")
            else:
                ax.axvline(ch.t, color=colour, lw=1.2, ls="--", alpha=0.9)
        if colour is not None:
            if clusters and ch.t - clusters[-1][-1].t < LABEL_GAP * max(t_end, 1e-9):
                clusters[-1].append(ch)
            else:
                clusters.append([ch])
    for group in clusters:
        first = group[0]
        if len(group) == 1:
            text = f"{first.kind}\n{first.formation}"
        else:  # a burst (e.g. split/merge chatter): one label saying how many
            text = f"{len(group)} changes\n" + "/".join(dict.fromkeys(c.kind for c in group))
        top.annotate(text, (first.t, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -2),
                     textcoords="offset points", ha="left", va="top", fontsize=7, color=SHAPE_COLOURS[first.kind])
    top.set_xlim(left=0.0)
