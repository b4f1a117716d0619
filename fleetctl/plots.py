"""PNG plots of a run, matching the paper's figures (see docs/metrics.md).

Figures 12-19 (formation keeping): trajectories (a map zoomed to the fleet's
corridor with footprints at each change, :mod:`fleetctl.plot_maps`); l_x,
l_y, e_theta per follower; v and w of the leader and the followers; the
(sub-)leaders' theta.  Runs with a decision layer add decision.png
(:mod:`fleetctl.plot_decision`).  :func:`write_comparison` adds
comparison.png: the run beside the paper's traditional fleet on the same world.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from fleetctl.plot_decision import decision_figure
from fleetctl.plot_maps import Track, map_figure, track_of


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # never open a window, whatever the user's backend
    import matplotlib.pyplot as plt

    return plt


def write_plots(out: Path, result) -> list[Path]:
    plt = _pyplot()
    written: list[Path] = []

    def save(fig, name):
        path = out / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    t = result.t
    n = result.pose.shape[1]
    leaders_ever = sorted({int(i) for i in np.flatnonzero((result.leader_of < 0).any(axis=0))})
    followers_ever = [i for i in range(n) if (result.leader_of[:, i] >= 0).any()]
    many = n > 12  # for big fleets draw thin lines without a legend

    save(map_figure(plt, [track_of(result, "vehicle paths, footprints at the start, each formation change and the end")], result.scenario,
                    f"{result.scenario.name}: trajectories"), "trajectories.png")

    for key, ylabel, name in (("lx", "l_x (m)", "lx.png"), ("ly", "l_y (m)", "ly.png"), ("e_theta", "e_theta (rad)", "e_theta.png")):
        fig, ax = plt.subplots(figsize=(8, 4))
        data = getattr(result, key)
        for i in followers_ever:
            ax.plot(t, data[:, i], lw=0.8, label=None if many else f"follower {i}")
            if key != "e_theta":
                col = 0 if key == "lx" else 1
                target = np.where(result.leader_of[:, i] >= 0, result.slots[:, i, col], np.nan)
                ax.plot(t, target, "--", lw=0.6, color="0.5")
        ax.set(xlabel="t (s)", ylabel=ylabel, title=f"{ylabel} per follower (dashed: slot)")
        if not many:
            ax.legend(fontsize=8)
        save(fig, name)

    for key, ylabel, unit in (("v", "v", "m/s"), ("w", "w", "rad/s")):
        data = getattr(result, key)
        fig, ax = plt.subplots(figsize=(8, 4))
        for i in leaders_ever:
            ax.plot(t, data[:, i], lw=1.2, label=f"leader {i}")
        ax.set(xlabel="t (s)", ylabel=f"{ylabel}_l ({unit})", title=f"{ylabel} of the (sub-)leaders")
        ax.legend(fontsize=8)
        save(fig, f"{key}_leader.png")
        fig, ax = plt.subplots(figsize=(8, 4))
        for i in followers_ever:
            ax.plot(t, data[:, i], lw=0.8, label=None if many else f"follower {i}")
        ax.set(xlabel="t (s)", ylabel=f"{ylabel}_f ({unit})", title=f"{ylabel} of the followers")
        if not many:
            ax.legend(fontsize=8)
        save(fig, f"{key}_followers.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    for i in leaders_ever:
        ax.plot(t, np.unwrap(result.pose[:, i, 2]), lw=1.2, label=f"leader {i}")
    ax.set(xlabel="t (s)", ylabel="theta_l (rad)", title="heading of the (sub-)leaders")
    ax.legend(fontsize=8)
    save(fig, "theta_leader.png")

    if result.scenario.decision is not None:
        save(decision_figure(plt, result), "decision.png")
    return written


def _outcome(m: dict) -> str:
    end = f"completed in {m['time_to_complete_s']:.0f} s" if m["mission_completed"] else ("blocked" if m["blocked"] else "not completed") + f" (progress {m['progress']:.2f})"
    return f"{end}, {m['collisions']} collisions, final formation {m['final_formation'] or '-'}"


def write_comparison(out: Path, baseline_result) -> Path:
    """comparison.png: the run ``fleetctl sim`` just wrote to ``out``
    (trajectory.csv, metrics.json) above ``baseline_result``, the paper's
    traditional fleet (no influence factor, no formation change) on the same
    world and seed, at the same zoom."""
    from fleetctl.metrics import compute_metrics

    metrics = json.loads((out / "metrics.json").read_text())
    sc, seed = baseline_result.scenario, baseline_result.seed
    tracks = [
        track_from_files(out / "trajectory.csv", metrics, "influence-factor fleet"),
        track_of(baseline_result, "traditional fleet (--baseline traditional)", outcome_line(compute_metrics(baseline_result))),
    ]
    plt = _pyplot()
    fig = map_figure(plt, tracks, sc, f"{sc.name} seed {seed}: influence factors vs traditional (red x: contact)")
    path = out / "comparison.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def track_from_files(csv_path: Path, metrics: dict, title: str) -> Track:
    """A map Track from a run's trajectory.csv and metrics.json."""
    with csv_path.open(newline="") as fh:
        rows = [(float(r["time"]), int(r["vehicle"]), float(r["x"]), float(r["y"]), float(r["theta"]), int(r["leader"])) for r in csv.DictReader(fh)]
    data = np.array(rows)
    n = int(data[:, 1].max()) + 1
    frames = data.reshape(-1, n, 6)  # rows are tick-major, vehicles in order
    leaders = sorted({int(i) for i in np.flatnonzero((frames[..., 5] < 0).any(axis=0))})
    return Track(title, frames[:, 0, 0], frames[..., 2:5], leaders, metrics["formation_changes"], metrics["events"], outcome_line(metrics))


def outcome_line(m: dict) -> str:
    end = f"completed in {m['time_to_complete_s']:.0f} s" if m["mission_completed"] else ("blocked" if m["blocked"] else "not completed") + f", progress {m['progress']:.2f}"
    return f"{end}, {m['collisions']} collisions, final formation {m['final_formation'] or '-'}"
