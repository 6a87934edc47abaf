"""``dt2c recovery``: target-loss recovery against the paper's stop, through an occlusion of
the board during the target's turn (beyond the paper).

The declared grid (fixed before its first run): the shipped dynamic scenario
(``diagrams/dynamic_target.yaml``, the paper's path: its turn spans about 9.5-14 s) with one
full occlusion of the board from 11.0 s (mid-turn, the target at its peak speed) lasting 0
(none), 0.5, 1, 2 or 3 s (``--durations``); APVS with DT2C, HMC and vDT2C
(``--strategies``); ``loss_policy`` stop and recover; seeds 1-5 (``--runs``); the projected
camera (``--camera``).

Per run: ``success`` by the policy's own criterion (stop: the paper's, never lost for longer
than ``success_lost_max_s``; recover: re-acquired and converged) and
``reacquired_and_converged`` for both policies alike (``metrics.success_failures``), the
longest loss and the final errors. Writes ``runs/<key>.json`` as each run finishes (a rerun
skips the runs done), ``recovery.json`` and ``table.md`` (per strategy and occlusion: the
successes out of the runs with each policy, by both criteria) into ``--out`` (default
``out/recovery``).
"""

import argparse
import time
from pathlib import Path
from typing import Any

from dt2c_drake import parallel
from dt2c_drake.commands.benchmark import parse_strategies
from dt2c_drake.experiment import configure, run
from dt2c_drake.sim.camera import CAMERA_MODES
from dt2c_drake.sim.scenario import load_scenario

SCENARIO = "dynamic_target"
OCCLUSION_START_S = 11.0
DURATIONS_S = (0.0, 0.5, 1.0, 2.0, 3.0)
STRATEGIES = "apvs+dt2c,apvs+hmc,apvs+vdt2c"
POLICIES = ("stop", "recover")


def run_key(strategy: str, policy: str, duration_s: float, seed: int, camera: str) -> str:
    return f"{strategy}_{policy}_occluded{duration_s:g}_seed{seed}_{camera}"


def recovery_one(strategy: str, policy: str, duration_s: float, seed: int, camera: str
                 ) -> dict[str, Any]:
    """One run in a worker: its record."""
    overrides = [f"loss_policy={policy}"]
    if duration_s > 0.0:
        overrides.append(f"faults.occlusions=[[{OCCLUSION_START_S}, {duration_s}]]")
    scenario = configure(load_scenario(SCENARIO, overrides), strategy, seed, camera)
    _, summary = run(scenario)
    return {"key": run_key(strategy, policy, duration_s, seed, camera), "strategy": strategy,
            "loss_policy": policy, "occlusion_s": duration_s, "seed": seed, "camera": camera,
            **{k: summary[k] for k in (
                "success", "reacquired_and_converged", "failure_reasons", "lost_max_s",
                "final_position_error_m", "final_yaw_error_deg", "sim_s", "wall_s")}}


def table_lines(records: list[dict[str, Any]], strategies: list[str],
                durations: list[float]) -> list[str]:
    """Markdown: per strategy and occlusion, successes / runs with stop and with recover, by
    each policy's own criterion, then both re-acquired and converged."""
    lines = ["| strategy | occlusion (s) | stop: success | recover: success | "
             "stop: re-acquired and converged | recover: re-acquired and converged |",
             "|---|---|---|---|---|---|"]
    for strategy in strategies:
        for d in durations:
            cells = []
            for field in ("success", "reacquired_and_converged"):
                for policy in POLICIES:
                    group = [r for r in records if r["strategy"] == strategy
                             and r["loss_policy"] == policy and r["occlusion_s"] == d]
                    cells.append(f"{sum(r[field] for r in group)}/{len(group)}")
            lines.append(f"| {strategy} | {d:g} | " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c recovery", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--durations", default=",".join(f"{d:g}" for d in DURATIONS_S),
                        help="occlusion durations (s), 0: none")
    parser.add_argument("--strategies", default=STRATEGIES)
    parser.add_argument("--runs", type=int, default=5, help="seeds 1..N")
    parser.add_argument("--camera", choices=CAMERA_MODES, default="projected")
    parser.add_argument("--jobs", type=int, default=2, help="parallel worker processes")
    parser.add_argument("--out", default="out/recovery", help="output folder")
    parallel.add_backend_arguments(parser)
    args = parser.parse_args(argv)
    backend = parallel.Backend.from_args(args)
    try:
        durations = [float(d) for d in args.durations.split(",")]
    except ValueError:
        raise ValueError(f"--durations {args.durations!r}: expected numbers, e.g. 0,1,2"
                         ) from None
    if any(not d >= 0.0 for d in durations):
        raise ValueError(f"--durations {args.durations}: must be >= 0")
    for option, value in (("--runs", args.runs), ("--jobs", args.jobs)):
        if value < 1:
            raise ValueError(f"{option} {value}: must be at least 1")
    strategies = parse_strategies(args.strategies)
    tasks = [(s, p, d, seed, args.camera) for s in strategies for d in durations
             for p in POLICIES for seed in range(1, args.runs + 1)]
    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    keys = [run_key(*task) for task in tasks]
    records = parallel.load_records(out / "runs", keys)
    todo = [task for task, key in zip(tasks, keys, strict=True) if key not in records]
    print(f"{len(tasks)} runs, {len(records)} done in {out}, {len(todo)} to run")

    def write() -> list[dict]:
        finished = [records[k] for k in keys if k in records]
        parallel.write_json(out / "recovery.json", {
            "scenario": SCENARIO, "occlusion_start_s": OCCLUSION_START_S,
            "durations_s": durations, "strategies": strategies, "camera": args.camera,
            "runs": finished})
        return finished

    def save(record: dict) -> str:
        parallel.write_json(out / "runs" / f"{record['key']}.json", record)
        records[record["key"]] = record
        write()
        return f"{record['key']}: {'ok' if record['success'] else 'fail'}"

    start = time.perf_counter()
    complete = True
    if todo:
        complete = parallel.run_in_processes(
            recovery_one, todo, args.jobs, save, desc="recovery",
            interrupt_message="interrupted: writing the finished runs",
            backend=backend, on_crash=parallel.CrashLog(out / "crashed.json"))
    table = "\n".join(table_lines(write(), strategies, durations)) + "\n"
    (out / "table.md").write_text(table)
    print(table)
    print(f"{len(todo)} runs in {time.perf_counter() - start:.0f} s with {args.jobs} jobs; "
          f"wrote {out}/recovery.json, table.md")
    return 0 if complete else 130
