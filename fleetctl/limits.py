"""Bounds on what an input file may ask for (documented in docs/scenarios.md).

Every number here caps something a file controls that would otherwise make
a run take unbounded time or memory; an error that trips one names it, so the
user knows which knob to turn.  The figures come from measured runs on a
2-core machine: a vehicle-pair or vehicle-segment contact test costs ~25 ns
inside the vectorised physics step, a recorded vehicle-tick ~150 bytes.
"""

from __future__ import annotations

# files
MAX_FILE_BYTES = 1 << 20  # scenario, formation library, vehicle config: real ones are < 20 KiB
MAX_ZENOH_CONFIG_BYTES = 64 << 10
MAX_SIGNING_KEY_BYTES = 4 << 10  # 32 raw bytes or 64 hex digits, with some whitespace

# geometry
MAX_COORDINATE_M = 1.0e6  # |x|, |y| of any point: squared distances stay far from overflow
MAX_POINTS_PER_POLYLINE = 2000  # one road edge, obstacle or mission route
MAX_WORLD_POINTS = 10000  # all road edges and obstacles together

# fleet and run
MAX_VEHICLES = 1000  # the contact broad phase is vehicles^2 per physics step
MAX_PHYSICS_STEPS = 1_000_000  # sim.duration_s / sim.physics_dt_s
MAX_RECORDED_VEHICLE_TICKS = 2_000_000  # vehicles x control ticks kept in memory (~300 MB)
MAX_CONTACT_TESTS = 10_000_000_000  # vehicles x (vehicles + world segments) x physics steps (~4 min)
MAX_SCAN_CELLS = 2_000_000  # vehicles x rays x world segments in one scan (the ray cast's arrays)
MAX_RAY_TESTS = 10_000_000_000  # scan cells x scans over the run (~4 min)
