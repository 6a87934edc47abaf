"""``dt2c study``: beyond the paper — where each controller loses the moving target, and why.

The family of target paths, fixed in advance of the results (the family, the gains and the
scenario stay fixed whatever the outcomes):

- The shipped dynamic scenario (``diagrams/dynamic_target.yaml``): its robot, its target's
  start pose, its hold (6 s) and everything else; only the target's waypoints, its cubic
  law's duration and the run's duration change. Projected camera by default (``--camera``).
- Path: 3.0 m straight along the target's initial heading, a circular arc of angle phi and
  radius r turning left or right, 3.0 m straight (``trajectory.line_arc_line``: waypoints
  every 0.25 m and at most 10 degrees apart on the arc, through which the target's spline
  runs).
- Timing: the hold, then the cubic law over D = 1.5 L / v_peak (L the path's length), whose
  peak speed is v_peak. A run lasts hold + D + 14 s: the time the shipped 30 s run leaves
  after its target stops at 6 + 10 s (``--after-stop`` overrides it, for quick checks).
- Strategies: DT2C, HMC and vDT2C (``--controllers``), with APVS (``--servos``, e.g.
  apvs,avs,ipvs). The seed perturbs the robot's start pose and the camera's noise.

Default grid: v_peak 1.0, 1.5, 2.0 m/s x phi 45, 90, 135, 180 deg x r 0.5, 1, 2, 4 m x left,
right x seed 1 x DT2C, HMC, vDT2C: 288 runs, 8781 s simulated (a run 25 to 48 s); its measured
time is in docs/comparison.md (``--plan`` estimates it from the runs in ``--out``). A
second seed would double it.
``--full``: v_peak 1.0 to 2.0 every 0.25 m/s x phi 45 to 180 every 22.5 deg x r 0.5, 0.75,
1, 1.5, 2, 3, 4 m x left, right x seeds 1, 2, 3 x DT2C, HMC, vDT2C: 4410 runs, 133026 s
simulated (15 times the default grid).
A check grid: ``--speeds 1.5 --angles 90,180 --radii 1 --seeds 1`` (8 runs, 227 s simulated).
``--speeds``, ``--angles``, ``--radii``, ``--sides``, ``--seeds``, ``--controllers`` and
``--servos`` override an axis of either (comma-separated). ``--plan`` prints the grid's size
and the simulated time left and, from the wall times of the runs in ``--out``, its duration.
``--set KEY=VALUE`` runs the grid on a variant of the scenario (e.g.
``whole_body.reference_scaling=slack_box``), its runs keyed apart.

Per run, one record: its parameters; ``success`` (the success criterion of
``metrics.success_failures``) and, from ground truth, ``failure_cause`` (``loss.
classify_failure``: the first loss of the target longer than ``success_lost_max_s``,
classified at its first sample without a detection as ``left_fov``, ``too_oblique``,
``too_small_or_far`` or ``undetected_while_visible``; else ``qp_failure`` or
``never_converged``; ``simulation_error`` for a run the simulation stopped, unless it lost the
target first; null for a success) and ``failure_time_s``; ``peak_bearing_deg`` (of {T} off the
optical axis) and ``peak_view_angle_deg`` (of the board), up to the loss's sample (the whole
run if it never loses the target); at the loss's sample, the distance {C} to {T}
(``loss_distance_m``), the speed the camera would need to keep its place in {T}
(``loss_hold_speed_mps``, ``loss.view_hold_speed``) and its own (``loss_camera_speed_mps``);
``undetected_s`` (in all), ``lost_max_s``; per position
and yaw, the RMSE from t = 0 to the run's own settling time (Sec. VI tolerances) and over the
whole run; final errors; ``qp_failures``; ``wall_s``; for a predictive servo (APVS, IPVS)
``prediction``, its prediction errors of C_t_C* 0.1-0.5 s ahead (``analysis.prediction``:
per horizon ``rmse_m``, ``median_m``, ``p95_m``, ``n``), else null.

Writes into ``--out`` (default ``out/study``): ``runs/<key>.json`` as each run finishes (the
key names all of its parameters; a rerun with the same ``--out`` skips the runs done),
``study.json`` (``{"grid": ..., "runs": [...]}``, rewritten as runs arrive) and
``study_maps.png`` (success maps: rows = speeds, columns = strategies, phi across, r up, a
tile per side and seed coloured by the failure cause); prints per strategy and speed the
successes and the causes.
"""

import argparse
import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dt2c_drake import parallel
from dt2c_drake.analysis.report import plot_study_maps
from dt2c_drake.analysis.study import (
    EXIT_M,
    GRIDS,
    LEAD_IN_M,
    SCENARIO,
    after_stop_s,
    grid_cases,
    study_one,
    study_scenario,
    study_target,
    summary_counts,
)
from dt2c_drake.control.pbvs import SERVOS
from dt2c_drake.control.policies import CONTROLLERS
from dt2c_drake.sim.camera import CAMERA_MODES
from dt2c_drake.sim.scenario import load_scenario
from dt2c_drake.sim.trajectory import SIDES


def _number(option: str, text: str, kind: Callable[[str], Any] = float) -> Any:
    try:
        value = kind(text)
    except ValueError:
        raise ValueError(f"{option} {text!r}: not a{'n integer' if kind is int else ' number'}"
                         ) from None
    if kind is float and not math.isfinite(value):
        raise ValueError(f"{option} {text}: must be finite")
    return value


def _axis(option: str, text: str, parse: Callable[[str], Any],
          valid: Callable[[Any], bool], rule: str) -> list:
    """The comma-separated values of ``option``, each parsed and checked (a ValueError naming
    the option and the value otherwise); repeated values once."""
    values = []
    for item in text.split(","):
        value = parse(item.strip())
        if not valid(value):
            raise ValueError(f"{option} {item.strip()}: {rule}")
        if value not in values:
            values.append(value)
    return values


def _choice(option: str, choices: Sequence[str]) -> tuple:
    return (lambda s: s.lower(), lambda s: s in choices,
            f"must be one of {', '.join(choices)}")


AXES: dict[str, tuple[Callable[[str], Any], Callable[[Any], bool], str]] = {
    "speeds": (lambda s: _number("--speeds", s), lambda v: v > 0, "must be positive"),
    "angles": (lambda s: _number("--angles", s), lambda v: 0 < v <= 360,
               "must be in (0, 360] degrees"),
    "radii": (lambda s: _number("--radii", s), lambda v: v > 0, "must be positive"),
    "sides": _choice("--sides", SIDES),
    "seeds": (lambda s: _number("--seeds", s, int), lambda v: v >= 0, "must be >= 0"),
    "controllers": _choice("--controllers", CONTROLLERS),
    "servos": _choice("--servos", SERVOS),
}


def parse_grid(args: argparse.Namespace) -> dict[str, list]:
    """The grid's axes: ``--full``'s or the default's, with the options given overriding."""
    grid = {name: list(values) for name, values in GRIDS["full" if args.full else
                                                         "default"].items()}
    for name, (parse, valid, rule) in AXES.items():
        text = getattr(args, name)
        if text is not None:
            grid[name] = _axis(f"--{name}", text, parse, valid, rule)
    return grid


def _pace(folder: Path) -> float | None:
    """Wall time per simulated second of the runs recorded in ``folder`` (None: none)."""
    records = [json.loads(p.read_text()) for p in folder.glob("*.json")]
    sim = sum(r["sim_s"] for r in records)
    return sum(r["wall_s"] for r in records) / sim if sim > 0 else None


def summary_lines(records: Sequence[dict]) -> list[str]:
    """Per strategy and peak speed: successes / runs and the failure causes counted."""
    return [f"{c['strategy']:10s} {c['peak_speed']:4g} m/s: {c['successes']:3d}/"
            f"{c['runs']:<3d} succeed"
            + "".join(f", {cause} {n}" for cause, n in c["causes"].items())
            for c in summary_counts(records)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c study", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--full", action="store_true", help="the denser grid")
    parser.add_argument("--speeds", help="peak speeds v_peak (m/s), e.g. 1.0,1.5")
    parser.add_argument("--angles", help="arc angles phi (deg) in (0, 360], e.g. 90,180")
    parser.add_argument("--radii", help="arc radii r (m), e.g. 0.5,1")
    parser.add_argument("--sides", help="turning sides: left, right")
    parser.add_argument("--seeds", help="seeds, e.g. 1,2,3")
    parser.add_argument("--controllers", help="dt2c, hmc, vdt2c")
    parser.add_argument("--servos", help="apvs, avs, ipvs")
    parser.add_argument("--camera", choices=CAMERA_MODES, default="projected")
    parser.add_argument("--after-stop", type=float,
                        help="simulated time after the target stops (s; default: the shipped "
                             "scenario's, 14 s)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a key of the scenario (YAML value; repeatable), e.g. "
                             "--set whole_body.reference_scaling=slack_box: a variant of the "
                             "study (its runs keyed apart)")
    parser.add_argument("--jobs", type=int, default=2, help="parallel worker processes")
    parser.add_argument("--out", default="out/study", help="output folder")
    parser.add_argument("--plan", action="store_true",
                        help="print the grid's size and time left, run nothing")
    parallel.add_backend_arguments(parser)
    args = parser.parse_args(argv)
    backend = parallel.Backend.from_args(args)

    # every check here, before a worker starts
    grid = parse_grid(args)
    if args.jobs < 1:
        raise ValueError(f"--jobs {args.jobs}: must be at least 1")
    base = load_scenario(SCENARIO, args.set)
    after_s = after_stop_s(base) if args.after_stop is None else args.after_stop
    if not after_s >= 0.0:
        raise ValueError(f"--after-stop {args.after_stop}: must be >= 0")
    cases = grid_cases(grid)
    study_scenario(base, cases[0], args.camera, after_s)
    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    keys = [c.key(args.camera, after_s, args.set) for c in cases]
    records = parallel.load_records(out / "runs", keys)
    todo = [(c, k) for c, k in zip(cases, keys, strict=True) if k not in records]
    # a run's simulated time, from its path's cubic-law duration at 1 m/s per geometry
    duration_1mps: dict[tuple, float] = {}
    for c, _ in todo:
        geometry = (c.turn_deg, c.radius_m, c.side)
        if geometry not in duration_1mps:
            duration_1mps[geometry] = study_target(
                base, dataclasses.replace(c, peak_speed=1.0)).duration_s
    sim_left = sum(base.target.hold_s + duration_1mps[(c.turn_deg, c.radius_m, c.side)]
                   / c.peak_speed + after_s for c, _ in todo)
    print(f"{len(cases)} runs in the grid, {len(records)} done in {out}, {len(todo)} to run: "
          f"{sim_left:.0f} s simulated")
    if args.plan:
        pace = _pace(out / "runs")
        if pace is not None:
            print(f"at the pace of the runs in {out / 'runs'} ({pace:.3f} s per simulated s): "
                  f"about {sim_left * pace / args.jobs / 60:.1f} min with {args.jobs} jobs")
        return 0

    grid_json = {"scenario": SCENARIO, "camera": args.camera, "lead_in_m": LEAD_IN_M,
                 "exit_m": EXIT_M, "hold_s": base.target.hold_s, "after_stop_s": after_s,
                 "speeds_mps": grid["speeds"], "turns_deg": grid["angles"],
                 "radii_m": grid["radii"], "sides": grid["sides"], "seeds": grid["seeds"],
                 "controllers": grid["controllers"], "servos": grid["servos"],
                 "strategies": sorted({c.strategy for c in cases}), "runs": len(cases),
                 "overrides": args.set}

    def write_study() -> list[dict]:
        finished = [records[k] for k in keys if k in records]
        parallel.write_json(out / "study.json", {"grid": grid_json, "runs": finished})
        return finished

    def save(record: dict) -> str:
        parallel.write_json(out / "runs" / f"{record['key']}.json", record)
        records[record["key"]] = record
        write_study()
        return (f"{record['strategy']} phi {record['turn_deg']:g} r {record['radius_m']:g} "
                f"{record['side']} v {record['peak_speed']:g}: "
                f"{'ok' if record['success'] else record['failure_cause']}")

    start = time.perf_counter()
    complete = True
    if todo:
        # looked up in its module at the call: a test can stand in for the pool
        complete = parallel.run_in_processes(
            study_one, [(c, args.camera, after_s, args.set) for c, _ in todo], args.jobs, save,
            desc="study", interrupt_message="interrupted: writing the finished runs",
            backend=backend, on_crash=parallel.CrashLog(out / "crashed.json"))
    finished = write_study()
    if finished:
        plot_study_maps(finished, grid_json, out / "study_maps.png",
                        title=f"{SCENARIO}, {args.camera} camera")
    print("\n".join(summary_lines(finished)))
    print(f"{len(todo)} runs in {time.perf_counter() - start:.0f} s with {args.jobs} jobs; "
          f"wrote {out}/study.json" + (", study_maps.png" if finished else ""))
    return 0 if complete else 130
