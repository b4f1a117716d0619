"""``fleetctl bench``'s Zenoh figures: both measured over real sessions in one
run, every sample accounted for.  No assertion on how fast anything is (the
numbers belong to ``fleetctl bench``)."""

from __future__ import annotations

import argparse

from fleetctl.benchmarks_zenoh import bench_zenoh_latency
from fleetctl.commands import bench


def test_raw_rtt_and_command_latency_come_from_the_same_run():
    out = bench_zenoh_latency(argparse.Namespace(quick=True))
    assert out["zenoh_bench_samples"] == 100 and out["zenoh_bench_lost"] <= 5  # a reply lost on a loaded machine is counted, not fatal
    for key in ("zenoh_raw_rtt_us", "zenoh_cmd_latency_us"):
        fig = out[key]
        assert set(fig) == {"p50", "p99"}
        assert 0.0 < fig["p50"] <= fig["p99"]


def test_scale_50_runs_only_when_asked():
    p = argparse.ArgumentParser()
    bench.register(p.add_subparsers(dest="command"))
    args = p.parse_args(["bench", "--only", "scale"])
    assert not args.scale
    from fleetctl.benchmarks_scale import bench_scale

    assert bench_scale(args) == {}  # 51 processes are for `fleetctl bench --scale`, not for every bench
