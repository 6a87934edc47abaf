"""``dt2c sweep``: beyond the paper — success rate against the target's peak speed.

For each peak speed (default 0.5 to 2.5 m/s) and each of ``--paths`` random paths, the
dynamic scenario's target drives a random smooth path (``trajectory.random_path``: three
turns of up to +-60 degrees) whose length gives that peak speed with the scenario's cubic law
(L = peak x duration / 1.5), and every strategy tries to track it, with the projected camera
by default. Writes ``runs/<key>.json`` as each run finishes (a rerun with the same ``--out``
skips the runs done), ``sweep.json`` (one entry per run) and ``sweep.png`` (success rate
against peak speed per strategy) into ``--out``.
"""

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from dt2c_drake.analysis.report import plot_sweep
from dt2c_drake.commands.benchmark import parse_strategies
from dt2c_drake.experiment import configure, run
from dt2c_drake.parallel import (
    Backend,
    CrashLog,
    add_backend_arguments,
    load_records,
    run_in_processes,
    write_json,
)
from dt2c_drake.sim.camera import CAMERA_MODES
from dt2c_drake.sim.scenario import load_scenario
from dt2c_drake.sim.trajectory import CUBIC_PEAK_TO_MEAN, random_path


def run_key(scenario_file: str, strategy: str, peak_speed: float, path_seed: int,
            camera: str, duration_s: float | None) -> str:
    """A run's file name in ``runs/``, naming every parameter of it."""
    return (f"{Path(scenario_file).stem}_{strategy}_v{peak_speed:g}_path{path_seed}_{camera}"
            f"_duration{duration_s if duration_s is not None else 'default'}")


def sweep_one(scenario_file: str, strategy: str, peak_speed: float, path_seed: int,
              camera: str, duration_s: float | None) -> dict:
    """One run of the sweep in a worker: the strategy on path ``path_seed`` at ``peak_speed``."""
    scenario = configure(load_scenario(scenario_file), strategy, path_seed, camera, duration_s)
    target = scenario.target
    length = peak_speed * target.duration_s / CUBIC_PEAK_TO_MEAN
    waypoints = random_path(np.random.default_rng(path_seed), np.asarray(target.initial_pose),
                            length)
    scenario.target = dataclasses.replace(target, waypoints=waypoints.tolist())
    _, summary = run(scenario)
    return {"task": [strategy, peak_speed, path_seed, camera, duration_s],
            "strategy": strategy, "peak_speed": peak_speed, "path_seed": path_seed,
            "success": summary["success"], "failure_reasons": summary["failure_reasons"],
            "final_position_error_m": summary["final_position_error_m"],
            "lost_max_s": summary["lost_max_s"], "wall_s": summary["wall_s"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c sweep", description=__doc__)
    parser.add_argument("--scenario", default="dynamic_target")
    parser.add_argument("--strategies", default="all")
    parser.add_argument("--speeds", default="0.5,1.0,1.5,2.0,2.5",
                        help="comma-separated peak speeds (m/s)")
    parser.add_argument("--paths", type=int, default=5, help="random paths per speed")
    parser.add_argument("--camera", choices=CAMERA_MODES, default="projected")
    parser.add_argument("--duration", type=float, help="override the simulated time (s)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default="out/sweep")
    add_backend_arguments(parser)
    args = parser.parse_args(argv)
    backend = Backend.from_args(args)
    # fail here, not in every worker
    configure(load_scenario(args.scenario), camera=args.camera, duration_s=args.duration)
    speeds = [float(s) for s in args.speeds.split(",")]
    if any(s <= 0 for s in speeds) or args.paths < 1 or args.jobs < 1:
        raise ValueError("--speeds must be positive, --paths and --jobs at least 1")
    strategies = parse_strategies(args.strategies)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [(s, v, k) for v in speeds for k in range(1, args.paths + 1) for s in strategies]
    keys = [run_key(args.scenario, s, v, k, args.camera, args.duration) for s, v, k in tasks]
    (out / "runs").mkdir(exist_ok=True)
    done = load_records(out / "runs", keys)
    results: list[dict] = [done[k] for k in keys if k in done]
    todo = [task for task, key in zip(tasks, keys, strict=True) if key not in done]
    print(f"{len(tasks)} runs, {len(results)} done in {out}, {len(todo)} to run")
    start = time.perf_counter()

    def record(result: dict) -> None:
        write_json(out / "runs" / f"{run_key(args.scenario, *result['task'])}.json", result)
        results.append(result)
        write_json(out / "sweep.json", results)

    write_json(out / "sweep.json", results)
    if todo:
        run_in_processes(sweep_one,
                         [(args.scenario, s, v, k, args.camera, args.duration) for s, v, k in todo],
                         args.jobs, record, desc="sweep",
                         interrupt_message="interrupted: plotting the finished runs",
                         backend=backend, on_crash=CrashLog(out / "crashed.json"))
    if results:
        plot_sweep(results, out / "sweep.png", title=f"{args.scenario}, {args.camera} camera")
    for strategy in strategies:
        rates = []
        for v in speeds:
            outcomes = [r["success"] for r in results
                        if r["strategy"] == strategy and r["peak_speed"] == v]
            if outcomes:
                rates.append(f"{v:.1f} m/s: {np.mean(outcomes):.0%}")
        print(f"{strategy:10s} " + ", ".join(rates))
    print(f"{len(results)} runs in {time.perf_counter() - start:.0f} s; wrote {out}/sweep.json, "
          "sweep.png")
    return 0 if len(results) == len(tasks) else 130
