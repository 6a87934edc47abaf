"""``dt2c stress``: a fault-injection campaign of randomized runs, each checked against
invariants from ground truth (beyond the paper).

Run i of the campaign ``--seed S`` draws its strategy, loss policy (stop or recover), target
path (turns up to 180 degrees, peak speed 0.5-2.0 m/s), start offset and faults from (S, i);
robot-target contact is simulated. After each run it checks, at every control period: no
exception, no non-finite state or command, every command within kappa, every arm joint within
its limits, every QP failure answered by a zero command and counted; and no robot-target
contact at any logged sample. The draws, ranges and invariants:
:mod:`dt2c_drake.analysis.stress`. A violation is a bug, not a figure.

Writes into ``--out`` (default ``out/stress``): ``runs/<key>.json`` as each run finishes (a
rerun with the same ``--out`` and ``--seed`` skips the runs done; ``--runs`` larger than
before adds runs; a run whose worker process died twice, ``--backend ray``, is recorded as a
crash) and ``stress.json``: ``runs``, ``crashes``, ``nonfinite``,
``velocity_bound_violations``, ``joint_limit_violations``, ``unanswered_qp_failures``,
``contacts`` (each: the runs with that violation), ``successes`` and ``per_run`` (seed,
strategy, faults, outcome, violations of each run). Prints the counts; exits 1 if any run
violated an invariant.
"""

import argparse
import time
from pathlib import Path

from dt2c_drake import parallel
from dt2c_drake.analysis.stress import (
    SCENARIO,
    VIOLATION_COUNTS,
    VIOLATIONS,
    campaign_counts,
    crash_record,
    draw_case,
    stress_one,
    stress_scenario,
)
from dt2c_drake.sim.camera import CAMERA_MODES
from dt2c_drake.sim.scenario import load_scenario

AFTER_STOP_S = 14.0  # simulated after the target stops: the loss study's (its shipped scenario's)


def _per_run(record: dict) -> dict:
    return {key: record.get(key) for key in (
        "index", "seed", "strategy", "loss_policy", "turn_deg", "radius_m", "side",
        "peak_speed", "start_offset", "faults", "outcome", "violations", "error")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c stress", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=24, help="runs in the campaign")
    parser.add_argument("--jobs", type=int, default=2, help="parallel worker processes")
    parser.add_argument("--seed", type=int, default=0, help="the campaign's seed")
    parser.add_argument("--camera", choices=CAMERA_MODES, default="projected")
    parser.add_argument("--after-stop", type=float, default=AFTER_STOP_S,
                        help=f"simulated time after the target stops (s; {AFTER_STOP_S:g})")
    parser.add_argument("--out", default="out/stress", help="output folder")
    parallel.add_backend_arguments(parser)
    args = parser.parse_args(argv)
    backend = parallel.Backend.from_args(args)
    if args.runs < 1:
        raise ValueError(f"--runs {args.runs}: must be at least 1")
    if args.jobs < 1:
        raise ValueError(f"--jobs {args.jobs}: must be at least 1")
    if args.seed < 0:
        raise ValueError(f"--seed {args.seed}: must be >= 0")
    if not args.after_stop >= 0.0:
        raise ValueError(f"--after-stop {args.after_stop}: must be >= 0")

    base = load_scenario(SCENARIO)
    cases = [draw_case(args.seed, i, base) for i in range(args.runs)]
    for case in cases:  # every drawn scenario checked before a worker starts
        stress_scenario(base, case, args.camera, args.after_stop)
    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    keys = [c.key(args.camera, args.after_stop) for c in cases]
    records = parallel.load_records(out / "runs", keys)
    todo = [c for c, k in zip(cases, keys, strict=True) if k not in records]
    print(f"{len(cases)} runs in the campaign, {len(records)} done in {out}, {len(todo)} to run")

    def write() -> dict:
        finished = [records[k] for k in keys if k in records]
        summary = {"seed": args.seed, "camera": args.camera, "after_stop_s": args.after_stop,
                   **campaign_counts(finished), "per_run": [_per_run(r) for r in finished]}
        parallel.write_json(out / "stress.json", summary)
        return summary

    def save(record: dict) -> str:
        parallel.write_json(out / "runs" / f"{record['key']}.json", record)
        records[record["key"]] = record
        write()
        bad = [name for name in VIOLATIONS if record["violations"][name]]
        return f"run {record['index']} {record['strategy']}: {record['outcome']}" + (
            f" VIOLATES {', '.join(bad)}" if bad else "")

    start = time.perf_counter()
    complete = True
    if todo:
        complete = parallel.run_in_processes(
            stress_one, [(c, args.camera, args.after_stop) for c in todo], args.jobs, save,
            desc="stress", interrupt_message="interrupted: writing the finished runs",
            backend=backend, on_crash=lambda task, error: save(crash_record(*task, error)))
    summary = write()
    print(" ".join(f"{key} {summary[key]}" for key in ("runs", *VIOLATION_COUNTS, "successes")))
    for r in summary["per_run"]:
        bad = {name: n for name, n in r["violations"].items() if n}
        if bad:
            print(f"  run {r['index']} ({r['strategy']}, {r['loss_policy']}): {bad}"
                  + (f" {r['error']}" if r["error"] else ""))
    print(f"{len(todo)} runs in {time.perf_counter() - start:.0f} s with {args.jobs} jobs; "
          f"wrote {out}/stress.json")
    if not complete:
        return 130
    return 1 if any(summary[k] for k in VIOLATION_COUNTS) else 0
