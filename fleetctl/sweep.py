"""``fleetctl sweep``: many random worlds, each run once, summarised.

:func:`write_worlds` writes the worlds of :mod:`fleetctl.worlds` as runnable
scenarios ``DIR/worlds/NNNN.toml`` (a generated formation library beside its
scenario as ``NNNN-library.toml``); :func:`run_sweep` also runs them in worker
processes and writes each run's metrics to ``DIR/runs/NNNN.json`` and the
summary to ``DIR/summary.json`` (keys in docs/sweep.md).

A world's ``feasible`` comes from its generator's geometry, never from the
run, so the summary can say how often the decision layer finished a job that
could be finished, and whether it got stuck cleanly where none could.
"""

from __future__ import annotations

import json
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Iterable

import numpy as np

from fleetctl.inputs import check_run
from fleetctl.montecarlo import map_runs
from fleetctl.outputs import write_json
from fleetctl.progress import Progress
from fleetctl.runner import run_once
from fleetctl.scenario import load_scenario
from fleetctl.worlds import GeneratedWorld, generate_world

CLASS_KEYS = ("road", "narrowing", "narrow_fits", "obstacle", "channels", "split_fits", "library", "vehicles", "width_class")
WIDTH_CLASSES = ((1.0, "0.5-1.0 m"), (2.0, "1.0-2.0 m"), (math.inf, "2.0-3.0 m"))  # the decision layer's thresholds were tuned at 2 m


# ------------------------------------------------------------------ files
def dump_toml(table: dict) -> str:
    """TOML text of a table of scalars, lists, sub-tables and arrays of tables
    (the shapes a scenario and a library use); parsing it gives ``table`` back."""
    lines: list[str] = []
    _dump_table(table, [], lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def _dump_table(table: dict, path: list[str], lines: list[str]) -> None:
    subs = []
    for key, val in table.items():
        if isinstance(val, dict) or (isinstance(val, list) and val and all(isinstance(v, dict) for v in val)):
            subs.append((key, val))
        else:
            lines.append(f"{key} = {_value(val)}")
    for key, val in subs:
        if isinstance(val, dict):
            lines += ["", f"[{'.'.join([*path, key])}]"]
            _dump_table(val, [*path, key], lines)
        else:
            for item in val:
                lines += ["", f"[[{'.'.join([*path, key])}]]"]
                _dump_table(item, [*path, key], lines)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"TOML has no {v}")
        return repr(v)
    if isinstance(v, str):
        # a JSON string is a TOML basic string, but for surrogate-pair escapes (so: no ASCII escaping) and a raw DEL
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def generate_worlds(n: int, seed: int) -> list[GeneratedWorld]:
    return [generate_world(seed, i) for i in range(n)]


def write_worlds(worlds: Iterable[GeneratedWorld], out: Path) -> list[Path]:
    """``out/worlds/NNNN.toml`` (+ ``NNNN-library.toml``) per world; their paths."""
    folder = out / "worlds"
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for w in worlds:
        header = f"# fleetctl sweep world {w.name}: {w.scenario['description']}\n# feasible (from the geometry): {w.world_class.feasible}"
        if w.world_class.why_infeasible:
            header += f" ({w.world_class.why_infeasible})"
        (folder / f"{w.name}.toml").write_text(header + "\n" + dump_toml(w.scenario))
        if w.library is not None:
            (folder / w.library_file).write_text(f"# formation library of sweep world {w.name} (fleetctl.worlds.generated_library)\n" + dump_toml(w.library))
        paths.append(folder / f"{w.name}.toml")
    return paths


# ------------------------------------------------------------------ runs
def run_world(path: Path) -> dict:
    """Load, check and run one world file to completion (or its time limit): its metrics."""
    sc = load_scenario(str(path))
    check_run(sc)
    return run_once(sc, sc.seed, None, plots=False)


def short_of_block(w: GeneratedWorld, metrics: dict) -> float | None:
    """For a fleet that ended blocked in an infeasible world: how far (m, along
    the road) its foremost vehicle's front stopped short of where the free width
    first drops below what the narrowest formation needs (negative: past it).
    Read from the generator's geometry and the run's final positions, not from
    what the fleet perceived."""
    s_block = w.world_class.blocked_from_s_m
    if s_block is None or metrics["blocked"] is None:
        return None
    along = w.centre.arc_length_at(np.array(metrics["final_positions_m"]), s_block - 400.0, s_block + 100.0)
    return round(float(s_block - (along.max() + w.world_class.width_m / 2.0)), 2)


def world_row(w: GeneratedWorld, metrics: dict) -> dict:
    """One row of summary.json: the world's class and how its run ended."""
    cls = w.world_class
    completed = bool(metrics["mission_completed"])
    blocked = metrics["blocked"]
    short = short_of_block(w, metrics)
    outcome = "completed" if completed else "blocked" if blocked else "time limit"
    # the right end for the geometry: finish what can be finished, stop without contact where nothing fits
    ok = metrics["collisions"] == 0 and completed == cls.feasible
    return {
        "world": w.name, "file": f"worlds/{w.name}.toml", **cls.as_dict(),
        "width_class": next(name for top, name in WIDTH_CLASSES if cls.width_m < top),
        "outcome": outcome, "as_expected": ok,
        "completed": completed, "blocked": blocked is not None, "blocked_at": blocked,
        "short_of_block_m": short, "blocked_before": short is not None and short >= 0.0,
        "collisions": metrics["collisions"], "collisions_vehicle_vehicle": metrics["collisions_vehicle_vehicle"],
        "collisions_vehicle_world": metrics["collisions_vehicle_world"], "progress": metrics["progress"],
        "time_to_complete_s": metrics["time_to_complete_s"], "sim_time_s": round(metrics["sim_time_s"], 2),
        "final_formation": metrics["final_formation"], "final_max_slot_error_m": metrics["final_max_slot_error_m"],
        "min_clearance_m": metrics["min_clearance_m"], "min_vehicle_distance_m": metrics["min_vehicle_distance_m"],
        "changes": [c["kind"] for c in metrics["formation_changes"]],
        "wall_time_s": metrics["wall_time_s"],
    }


def summarise(rows: list[dict], seed: int) -> dict:
    feasible = [r for r in rows if r["feasible"]]
    by_class: dict[str, dict] = {}
    for key in CLASS_KEYS:
        groups: dict[str, Counter] = {}
        for r in rows:
            c = groups.setdefault(str(r[key]), Counter())
            c["worlds"] += 1
            c["feasible"] += r["feasible"]
            c["completed"] += r["completed"]
            c["feasible_completed"] += r["feasible"] and r["completed"]
            c["blocked"] += r["blocked"]
            c["collided"] += r["collisions"] > 0
        by_class[key] = {k: dict(v) for k, v in sorted(groups.items())}
    return {
        "seed": seed,
        "worlds": len(rows),
        "feasible": len(feasible),
        "completed": sum(r["completed"] for r in rows),
        "feasible_completed": sum(r["completed"] for r in feasible),
        "infeasible_completed": sum(r["completed"] for r in rows if not r["feasible"]),
        "blocked": sum(r["blocked"] for r in rows),
        "infeasible_blocked_before": sum(r["blocked_before"] for r in rows if not r["feasible"]),
        "time_limit": sum(r["outcome"] == "time limit" for r in rows),
        "collisions_total": sum(r["collisions"] for r in rows),
        "worlds_with_collisions": sum(r["collisions"] > 0 for r in rows),
        "as_expected": sum(r["as_expected"] for r in rows),
        "by_class": by_class,
        "per_world": rows,
    }


def summary_table(summary: dict) -> str:
    """summary.md: per class, how the worlds ended (markdown)."""
    lines = [
        f"{summary['worlds']} worlds (seed {summary['seed']}): {summary['feasible']} feasible, {summary['feasible_completed']} of them completed; "
        f"{summary['worlds'] - summary['feasible']} infeasible, {summary['infeasible_completed']} of them 'completed' anyway; "
        f"{summary['blocked']} blocked, {summary['time_limit']} ran out of time; {summary['collisions_total']} collisions in "
        f"{summary['worlds_with_collisions']} worlds; {summary['as_expected']} ended as their geometry says they should.",
        "",
        "| class | value | worlds | feasible | feasible completed | blocked | with collisions |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, groups in summary["by_class"].items():
        for value, g in groups.items():
            if value == "":
                continue
            lines.append(f"| {key} | {value} | {g['worlds']} | {g['feasible']} | {g['feasible_completed']} | {g['blocked']} | {g['collided']} |")
    return "\n".join(lines) + "\n"


def run_sweep(n: int, seed: int, out: Path, jobs: int | None = None, scheduler: str | None = None) -> dict:
    """Generate, write and run ``n`` worlds (on ``jobs`` local processes, or the
    dask scheduler at ``scheduler``: :func:`fleetctl.montecarlo.map_runs`); write
    and return summary.json."""
    worlds = generate_worlds(n, seed)
    paths = write_worlds(worlds, out)
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    results = map_runs(run_world, paths, workers=jobs, scheduler=scheduler, progress=Progress(f"sweep x{n}", delay_s=0.0))
    rows = []
    for w, metrics in zip(worlds, results):
        write_json(runs / f"{w.name}.json", metrics)
        rows.append(world_row(w, metrics))
    summary = summarise(rows, seed)
    write_json(out / "summary.json", summary)
    (out / "summary.md").write_text(summary_table(summary))
    print(f"wrote {out / 'summary.json'}", file=sys.stderr)
    return summary
