"""The Ray backend of the many-run commands (``--backend ray``): a clear line without Ray, the
same results as local worker processes, a dying worker retried once, then recorded."""

import json
import os
import sys

import pytest

from dt2c_drake import parallel
from dt2c_drake.cli import main as dt2c

BENCHMARK = ["benchmark", "static_target", "--strategies", "apvs+hmc,apvs+dt2c", "--runs", "2",
             "--jobs", "2", "--duration", "1", "--camera", "projected"]


def test_without_ray_the_backend_is_one_line_saying_how_to_install_it(monkeypatch, capsys,
                                                                     tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray: ImportError
    assert dt2c([*BENCHMARK, "--backend", "ray", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and 'pip install -e ".[cluster]"' in err


def test_an_address_needs_the_ray_backend(capsys, tmp_path):
    assert dt2c(["stress", "--address", "10.0.0.1:6379", "--out", str(tmp_path)]) == 2
    assert "--address 10.0.0.1:6379: needs --backend ray" in capsys.readouterr().err


def _without_times(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in ("wall_s", "cpu_s")}


@pytest.mark.slow
def test_a_benchmark_gives_the_same_results_on_both_backends(tmp_path):
    pytest.importorskip("ray")
    for backend in ("local", "ray"):
        assert dt2c([*BENCHMARK, "--backend", backend, "--out", str(tmp_path / backend)]) == 0
    local, ray_ = (json.loads((tmp_path / b / "results.json").read_text())
                   for b in ("local", "ray"))
    assert local == ray_ and local["complete"]
    for run in sorted((tmp_path / "local" / "runs").glob("*.json")):
        other = tmp_path / "ray" / "runs" / run.name
        assert _without_times(json.loads(run.read_text())) == _without_times(
            json.loads(other.read_text())), run.name  # to the last digit


def die_once(marker: str, value: int) -> int:
    """Kills its worker process the first time (``marker`` absent), returns ``value`` then."""
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return value


def always_die(value: int) -> int:
    os._exit(1)


@pytest.mark.slow
def test_a_dying_worker_is_retried_once_then_recorded_and_the_campaign_goes_on(tmp_path):
    ray = pytest.importorskip("ray")
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # tests/ is no package
    results, crashes = [], []
    assert parallel.run_on_ray(die_once, [(str(tmp_path / "marker"), 7)], 2, results.append,
                               "retry", "interrupted")
    assert results == [7]  # died once, retried, finished
    log = parallel.CrashLog(tmp_path / "crashed.json")

    def record(args, error):
        crashes.append(args)
        return log(args, error)

    assert parallel.run_on_ray(always_die, [(1,), (2,)], 2, results.append, "crash",
                               "interrupted", on_crash=record)
    assert sorted(crashes) == [(1,), (2,)] and results == [7]  # both died twice: recorded
    recorded = json.loads((tmp_path / "crashed.json").read_text())
    assert len(recorded) == 2 and all("Worker" in r["error"] or "died" in r["error"].lower()
                                      for r in recorded)


def _no_pool(*args, **kwargs):
    raise AssertionError("a run was started")


@pytest.mark.slow
def test_a_rerun_skips_the_finished_runs_of_a_benchmark_and_a_sweep(tmp_path, monkeypatch):
    benchmark = ["benchmark", "static_target", "--strategies", "apvs+hmc", "--runs", "1",
                 "--jobs", "1", "--duration", "0.5", "--camera", "projected",
                 "--out", str(tmp_path / "b")]
    sweep = ["sweep", "--scenario", "static_target", "--strategies", "apvs+hmc", "--speeds",
             "1.0", "--paths", "1", "--duration", "0.5", "--jobs", "1",
             "--out", str(tmp_path / "s")]
    assert dt2c(benchmark) == 0 and dt2c(sweep) == 0
    saved = (tmp_path / "b" / "runs" / "apvs+hmc_seed1.json").read_text()
    results = (tmp_path / "b" / "results.json").read_text()
    monkeypatch.setattr(parallel, "run_in_processes", _no_pool)
    monkeypatch.setattr("dt2c_drake.commands.benchmark.run_in_processes", _no_pool)
    monkeypatch.setattr("dt2c_drake.commands.sweep.run_in_processes", _no_pool)
    assert dt2c(benchmark) == 0 and dt2c(sweep) == 0  # all done: nothing runs
    assert (tmp_path / "b" / "runs" / "apvs+hmc_seed1.json").read_text() == saved
    assert (tmp_path / "b" / "results.json").read_text() == results
    assert len(json.loads((tmp_path / "s" / "sweep.json").read_text())) == 1
    # other options: the saved run is not this benchmark's, so it runs again
    with pytest.raises(AssertionError, match="a run was started"):
        dt2c([*benchmark[:-2], "--set", "seed=3", "--out", str(tmp_path / "b")])
    assert not (tmp_path / "b" / "runs" / "apvs+hmc_seed1.json").exists()
