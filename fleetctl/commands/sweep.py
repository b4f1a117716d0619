"""``fleetctl sweep --worlds N --seed S --out DIR``: random worlds, each run
once in parallel, summarised in DIR/summary.json (docs/sweep.md).  Exit 0 if
every world ended as its geometry says it should (feasible: completed;
infeasible: not completed) without a contact, 1 if not, 2 on bad input."""

from __future__ import annotations

from pathlib import Path

from fleetctl.settings import SettingsError
from fleetctl.sweep import generate_worlds, run_sweep, write_worlds

MAX_WORLDS = 100000


def register(sub) -> None:
    p = sub.add_parser("sweep", help="generate random worlds, run them, summarise")
    p.add_argument("--worlds", type=int, required=True, help="number of worlds")
    p.add_argument("--seed", type=int, default=0, help="sweep seed: world i is the same for the same seed, whatever --worlds")
    p.add_argument("--out", type=Path, required=True, help="output directory (worlds/, runs/, summary.json)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the worlds on this dask.distributed scheduler (tcp://HOST:PORT) instead of local processes")
    p.add_argument("--generate-only", action="store_true", help="write the world files, run nothing")
    p.set_defaults(func=run)


def run(args) -> int:
    if not 1 <= args.worlds <= MAX_WORLDS:
        raise SettingsError("fleetctl sweep", "--worlds", f"must be between 1 and {MAX_WORLDS}")
    if args.seed < 0:
        raise SettingsError("fleetctl sweep", "--seed", "must be >= 0")
    if args.jobs is not None and args.jobs < 1:
        raise SettingsError("fleetctl sweep", "--jobs", "must be >= 1")
    if args.generate_only:
        paths = write_worlds(generate_worlds(args.worlds, args.seed), args.out)
        print(f"wrote {len(paths)} worlds -> {args.out}/worlds/")
        return 0
    s = run_sweep(args.worlds, args.seed, args.out, jobs=args.jobs, scheduler=args.scheduler)
    print(
        f"sweep seed {args.seed}: {s['worlds']} worlds, {s['feasible']} feasible, {s['completed']} completed "
        f"({s['feasible_completed']} of the feasible), {s['blocked']} blocked, {s['time_limit']} ran out of time, "
        f"collisions_total={s['collisions_total']}, as expected {s['as_expected']}/{s['worlds']} -> {args.out}/summary.json"
    )
    return 0 if s["as_expected"] == s["worlds"] else 1
