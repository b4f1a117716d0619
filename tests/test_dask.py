"""Monte Carlo beyond one machine: the same runs on a dask.distributed cluster
(a real 2-worker LocalCluster on loopback, worker processes) as in the local
pool, seed for seed; and the CLI's --scheduler path end to end."""

from __future__ import annotations

import dataclasses
import logging
import json

import pytest
from dask import distributed

from fleetctl import cli, montecarlo
from fleetctl.montecarlo import _one, map_runs, run_many
from fleetctl.scenario import load_scenario
from fleetctl.settings import SettingsError

RUNS = 20
TIMING_KEYS = ("wall_time_s",)  # the only per-run figure that depends on the machine, not the seed


def _short_noisy():
    """formation-keeping-realistic (pose noise: each seed drives differently), cut to 15 s."""
    sc = load_scenario("formation-keeping-realistic")
    return dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, duration_s=15.0))


def _seed_figures(summary: dict) -> list[dict]:
    return [{k: v for k, v in run.items() if k not in TIMING_KEYS} for run in summary["per_run"]]


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=logging.ERROR) as c:
        yield c


def test_twenty_runs_on_two_dask_workers_equal_the_local_run(cluster, tmp_path):
    sc = _short_noisy()
    for name in ("local", "dask"):
        (tmp_path / name).mkdir()
    local = run_many(sc, 7, RUNS, tmp_path / "local", jobs=1)
    remote = run_many(sc, 7, RUNS, tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert [r["seed"] for r in remote["per_run"]] == list(range(7, 7 + RUNS))
    assert _seed_figures(remote) == _seed_figures(local)
    assert {k: v for k, v in remote.items() if k != "per_run"} == {k: v for k, v in local.items() if k != "per_run"}
    # the comparison means something: the seeds do drive differently
    assert len({r["formation_rms_error_m"] for r in local["per_run"]}) > RUNS // 2
    # on the two workers asked for
    assert len(cluster.workers) == 2


def test_map_runs_keeps_job_order_and_reports_progress(cluster):
    sc = _short_noisy()
    jobs = [(sc, seed, None) for seed in (3, 1, 2)]
    seen: list[float] = []
    out = map_runs(_one, jobs, scheduler=cluster.scheduler_address, progress=seen.append)
    assert [m["seed"] for m in out] == [3, 1, 2]
    assert seen == pytest.approx([1 / 3, 2 / 3, 1.0])


def test_cli_runs_on_the_scheduler(cluster, tmp_path, capsys):
    out = tmp_path / "cli"
    code = cli.main(["sim", "formation-keeping", "--runs", "2", "--seed", "4", "--out", str(out),
                     "--scheduler", cluster.scheduler_address])
    summary = json.loads((out / "summary.json").read_text())
    assert [r["seed"] for r in summary["per_run"]] == [4, 5]
    assert code == (0 if summary["pass_rate"] == 1.0 else 1)
    assert "2 runs" in capsys.readouterr().out


def test_an_unreachable_scheduler_is_one_clear_error(monkeypatch):
    monkeypatch.setattr(montecarlo, "SCHEDULER_CONNECT_TIMEOUT_S", 1.0)  # the refusal is the point, not the wait
    with pytest.raises(SettingsError, match="cannot reach the dask scheduler"):
        map_runs(_one, [None], scheduler="tcp://127.0.0.1:9")  # port 9 (discard): nothing listens


def test_scheduler_without_runs_is_refused(capsys, tmp_path):
    assert cli.main(["sim", "formation-keeping", "--out", str(tmp_path), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "--scheduler" in capsys.readouterr().err
