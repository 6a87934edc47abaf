"""``dt2c benchmark SCENARIO``: the paper's comparison (Table IV) — every strategy, several
seeded runs each, in parallel worker processes.

Writes into ``--out`` (default ``out/benchmark_<scenario>``): ``runs/<strategy>_seed<k>.json``
and ``.npz`` as each run finishes (an interrupted benchmark keeps them and still writes the
tables of what it has; a rerun with the same options skips them, and drops the runs of other
options), ``results.json`` (``complete``, the ``--set`` ``overrides``, and per
strategy: ``runs``, ``successes`` and, per metric, the settling-time RMSE ``mean``/``sd``
(or ``settled_at_start``) and the whole-run RMSE), ``table.md`` (Table
IV's layout) and ``strategies.png`` (one representative run per strategy, like Fig. 5).
The runs of a strategy differ by seed: initial-pose perturbation and projected-camera noise.
"""

import argparse
import contextlib
import json
import time
from pathlib import Path

import numpy as np

from dt2c_drake.analysis.benchmark import save_run, write_report
from dt2c_drake.commands.run import add_common_arguments
from dt2c_drake.control.pbvs import PAPER_SERVOS
from dt2c_drake.control.policies import CONTROLLERS
from dt2c_drake.experiment import configure, run
from dt2c_drake.parallel import Backend, CrashLog, add_backend_arguments, run_in_processes
from dt2c_drake.sim.scenario import load_scenario, parse_strategy

# "all": Table IV's servos (the paper's AVS and APVS) with every controller; IPVS by name.
ALL_STRATEGIES = tuple(f"{s}+{c}" for c in CONTROLLERS for s in reversed(PAPER_SERVOS))


def parse_strategies(text: str) -> list[str]:
    if text == "all":
        return list(ALL_STRATEGIES)
    return [parse_strategy(s).name for s in text.split(",")]


def run_one(scenario_file: str, overrides: list[str], strategy: str, seed: int,
            camera: str | None, duration_s: float | None, renderer: str | None
            ) -> tuple[dict, dict[str, np.ndarray]]:
    """One run in a worker process: its summary and its log."""
    scenario = configure(load_scenario(scenario_file, overrides), strategy, seed, camera,
                         duration_s, renderer)
    result, summary = run(scenario)
    summary["run_config"] = run_config(scenario_file, overrides, camera, duration_s, renderer)
    return summary, result.log


def run_config(scenario_file: str, overrides: list[str], camera: str | None,
               duration_s: float | None, renderer: str | None) -> dict:
    """What a saved run was run with, besides its strategy and seed: a run saved with another
    configuration is not one of this benchmark's."""
    return {"scenario": scenario_file, "overrides": list(overrides), "camera": camera,
            "duration_s": duration_s, "renderer": renderer}


def finished_runs(folder: Path, stems: set[str], config: dict) -> set[str]:
    """The runs of ``stems`` saved whole in ``folder`` with ``config``; every other file
    there (another configuration, another strategy or seed, a run cut short) is removed, so
    that the report is of this benchmark's runs only."""
    done = set()
    for path in folder.glob("*.json"):
        with contextlib.suppress(json.JSONDecodeError):
            if (path.stem in stems and path.with_suffix(".npz").exists()
                    and json.loads(path.read_text()).get("run_config") == config):
                done.add(path.stem)
    for path in folder.iterdir():
        if path.stem not in done:
            path.unlink()
    return done


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c benchmark", description=__doc__)
    add_common_arguments(parser)
    parser.add_argument("--strategies", default="all",
                        help="'all' (AVS and APVS with every controller: Table IV's) or a "
                        "comma-separated list, e.g. apvs+dt2c,ipvs+hmc")
    parser.add_argument("--runs", type=int, default=5, help="runs per strategy (seeds 1..N)")
    parser.add_argument("--jobs", type=int, default=2, help="parallel worker processes")
    parser.add_argument("--out", help="output folder")
    add_backend_arguments(parser)
    args = parser.parse_args(argv)
    backend = Backend.from_args(args)
    if args.runs < 1 or args.jobs < 1:
        raise ValueError("--runs and --jobs must be at least 1")

    # fail here, not in every worker
    scenario = configure(load_scenario(args.scenario, args.set), camera=args.camera,
                         duration_s=args.duration, renderer=args.renderer)
    strategies = parse_strategies(args.strategies)
    out = Path(args.out or f"out/benchmark_{scenario.name}")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    scenario_file = str(args.scenario)
    config = run_config(scenario_file, args.set, args.camera, args.duration, args.renderer)
    tasks = [(s, seed) for s in strategies for seed in range(1, args.runs + 1)]
    done = finished_runs(out / "runs", {f"{s}_seed{seed}" for s, seed in tasks}, config)
    todo = [(s, seed) for s, seed in tasks if f"{s}_seed{seed}" not in done]
    print(f"{len(tasks)} runs, {len(done)} done in {out}, {len(todo)} to run")
    start = time.perf_counter()

    def save(result: tuple[dict, dict[str, np.ndarray]]) -> str:
        summary, log = result
        save_run(out / "runs", summary, log)
        return (f"{summary['strategy']} seed {summary['seed']}: "
                f"{'ok' if summary['success'] else 'fail'}")

    complete = not todo or run_in_processes(
        run_one, [(scenario_file, args.set, s, seed, args.camera, args.duration, args.renderer)
                  for s, seed in todo],
        args.jobs, save, desc="runs",
        interrupt_message="interrupted: writing the tables of the finished runs",
        backend=backend, on_crash=CrashLog(out / "crashed.json"))
    table = write_report(out, strategies, complete, args.set)
    print((out / "table.md").read_text())
    print(f"{sum(e['runs'] for e in table.values())} runs in "
          f"{time.perf_counter() - start:.0f} s with {args.jobs} jobs; wrote {out}/results.json, "
          "table.md, strategies.png")
    return 0 if complete else 130
