"""Files a simulation run writes: metrics.json and the per-tick trajectory CSV."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

TRAJECTORY_COLUMNS = (
    "time", "vehicle", "x", "y", "theta", "v", "w", "l_x", "l_y", "e_theta", "slot_x", "slot_y", "leader", "formation",
)


def write_json(path: Path, obj: dict) -> None:
    path.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_trajectory(path: Path, result) -> None:
    """One row per vehicle per control tick. Relative columns are empty for
    (sub-)leaders, whose slot is not defined."""
    K, n = result.v.shape
    with path.open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(TRAJECTORY_COLUMNS)
        for k in range(K):
            t = f"{result.t[k]:.3f}"
            form = result.formation[k] if k < len(result.formation) else ""
            for i in range(n):
                p = result.pose[k, i]
                lead = int(result.leader_of[k, i])
                rel = ("", "", "", "", "") if lead < 0 else (
                    _f(result.lx[k, i]), _f(result.ly[k, i]), _f(result.e_theta[k, i]), _f(result.slots[k, i, 0]), _f(result.slots[k, i, 1]),
                )
                wr.writerow((t, i, _f(p[0]), _f(p[1]), _f(p[2]), _f(result.v[k, i]), _f(result.w[k, i]), *rel, lead, form))


def _f(x: float) -> str:
    return "" if not np.isfinite(x) else f"{x:.5f}"
