"""PNG plots of a run, matching the paper's figures (see docs/metrics.md).

Figures 12-19 (formation keeping): trajectories; l_x, l_y, e_theta per
follower; v and w of the leader and the followers.  Runs with formation changes
add the road, the (sub-)leaders' theta and the decision layer's telemetry
(influence factors, spacing) when the brain reports them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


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

    fig, ax = plt.subplots(figsize=(9, 6))
    _draw_world(ax, result.scenario.world)
    for i in range(n):
        lw = 2.0 if i in leaders_ever else (0.6 if many else 1.2)
        ax.plot(result.pose[:, i, 0], result.pose[:, i, 1], lw=lw, label=None if many else _label(i, leaders_ever))
        ax.plot(result.pose[0, i, 0], result.pose[0, i, 1], "o", ms=3, color="k")
    for k in np.linspace(0, len(t) - 1, 6).astype(int):
        ax.plot(result.pose[k, :, 0], result.pose[k, :, 1], ".", color="0.3", ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"{result.scenario.name}: trajectories")
    if not many:
        ax.legend(fontsize=8)
    save(fig, "trajectories.png")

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

    if result.telemetry:
        keys = sorted(result.telemetry)
        fig, axes = plt.subplots(len(keys), 1, figsize=(8, 1.8 * len(keys) + 1), sharex=True, squeeze=False)
        for ax, key in zip(axes[:, 0], keys):
            ax.plot(t, result.telemetry[key], lw=0.9)
            ax.set_ylabel(key, fontsize=8)
        axes[-1, 0].set_xlabel("t (s)")
        fig.suptitle("decision layer telemetry")
        save(fig, "decision.png")
    return written


def _label(i: int, leaders: list[int]) -> str:
    return "leader 0" if i == 0 else (f"vehicle {i} (sub-leader)" if i in leaders else f"follower {i}")


def _draw_world(ax, world) -> None:
    for line in world.boundaries:
        p = np.asarray(line.points)
        ax.plot(p[:, 0], p[:, 1], color="k", lw=1.5)
    for poly in world.obstacles:
        p = np.asarray(poly.points)
        ax.fill(p[:, 0], p[:, 1], color="0.6", edgecolor="k")
