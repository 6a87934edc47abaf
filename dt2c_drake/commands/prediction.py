"""``dt2c prediction``: APVS against IPVS, from runs already made — how far ahead each
servo's predictor foresees the goal, and what the closed loop makes of it.

From benchmark folders (``--benchmark``, ``dt2c benchmark``'s ``--out``: its ``runs/*.npz``
logs and ``results.json``): per predictive strategy, the prediction errors 0.1-0.5 s ahead
(:mod:`dt2c_drake.analysis.prediction`, pooled over the runs' samples: RMSE, median, p95),
the successes, the mean settling-time position RMSE (Table IV's: over the successful runs)
and the whole-run position RMSE over all runs. From a study folder
(``--study``, ``dt2c study``'s ``--out``: its ``study.json``): per strategy, the mean over
the runs of each run's prediction RMSE per horizon, the successes, and over the cells
where both servos succeed with the same controller, the mean settling-time position RMSE
of each and the cells where IPVS's is the lower. Prints the Markdown tables and writes them
and their figures to ``--out`` (JSON).
"""

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from dt2c_drake.analysis.prediction import HORIZONS_S, error_figures, prediction_errors
from dt2c_drake.control.pbvs import PREDICTIVE_SERVOS
from dt2c_drake.params import paper_params
from dt2c_drake.sim.scenario import parse_strategy

_CELL = ("controller", "turn_deg", "radius_m", "side", "peak_speed", "seed")


def benchmark_figures(folder: Path) -> dict[str, dict[str, Any]]:
    """Per predictive strategy of a benchmark folder: ``runs``, ``successes``,
    ``settling_rmse_position_m`` (its results.json's) and ``prediction`` (error_figures of
    the pooled samples), each run's goal on the vehicle as its board stood (its summary's
    ``target_board``)."""
    results = json.loads((folder / "results.json").read_text())
    X_TCstar = paper_params().frames.X_TCstar()
    pooled: dict[str, dict[float, list]] = defaultdict(lambda: defaultdict(list))
    for path in sorted((folder / "runs").glob("*.npz")):
        strategy = path.stem.rsplit("_seed", 1)[0]
        servo = parse_strategy(strategy).servo
        if servo not in PREDICTIVE_SERVOS:
            continue
        with np.load(path) as data:
            log = dict(data)
        summary = path.with_suffix(".json")
        board = (json.loads(summary.read_text()).get("target_board") if summary.exists()
                 else None)
        for tau, errors in prediction_errors(log, servo, X_TCstar, board=board).items():
            pooled[strategy][tau].append(errors)
    figures = {}
    for strategy, by_tau in pooled.items():
        entry = results[strategy]
        figures[strategy] = {
            "runs": entry["runs"], "successes": entry["successes"],
            "settling_rmse_position_m": entry["position_m"].get("mean"),
            "whole_run_rmse_position_all_m": entry["position_m"].get("whole_run_all_mean"),
            "prediction": error_figures({tau: np.concatenate(e) for tau, e in by_tau.items()})}
    return figures


def study_figures(folder: Path) -> dict[str, Any]:
    """A study folder's per-strategy figures and the paired APVS-IPVS comparison."""
    records = json.loads((folder / "study.json").read_text())["runs"]
    by_strategy: dict[str, list[dict]] = defaultdict(list)
    for r in records:
        by_strategy[r["strategy"]].append(r)
    strategies = {}
    for strategy, runs in sorted(by_strategy.items()):
        entry: dict[str, Any] = {"runs": len(runs), "successes": sum(r["success"] for r in runs)}
        if runs[0]["prediction"] is not None:
            entry["prediction_rmse_m"] = {
                label: float(np.nanmean([r["prediction"][label]["rmse_m"] for r in runs]))
                for label in runs[0]["prediction"]}
        strategies[strategy] = entry
    cells: dict[tuple, dict[str, dict]] = defaultdict(dict)
    for r in records:
        cells[tuple(r[k] for k in _CELL)][r["servo"]] = r
    paired: dict[str, dict[str, Any]] = {}
    for controller in sorted({r["controller"] for r in records}):
        both = [c for key, c in cells.items() if key[0] == controller and "apvs" in c
                and "ipvs" in c and c["apvs"]["success"] and c["ipvs"]["success"]]
        if not both:
            continue
        apvs = [c["apvs"]["rmse_to_settling_position_m"] for c in both]
        ipvs = [c["ipvs"]["rmse_to_settling_position_m"] for c in both]
        paired[controller] = {"cells": len(both), "apvs_mean_m": float(np.mean(apvs)),
                              "ipvs_mean_m": float(np.mean(ipvs)),
                              "ipvs_lower": int(sum(i < a for a, i in zip(apvs, ipvs,
                                                                          strict=True)))}
    return {"strategies": strategies, "paired": paired}


def _prediction_header() -> list[str]:
    return [f"{tau:g} s" for tau in HORIZONS_S]


def markdown(benchmarks: dict[str, dict], study: dict | None) -> str:
    lines = []
    for name, figures in benchmarks.items():
        lines += [f"Prediction error of C_t_C* ({name}; RMSE / p95 over the runs' samples, m) "
                  "and the closed loop (Table IV's settling-time position RMSE of the successful "
                  "runs; the whole-run one of all runs):", "",
                  "| Strategy | " + " | ".join(_prediction_header())
                  + " | Success | Settling RMSE [m] | Whole-run RMSE, all runs [m] |",
                  "|---" * (len(HORIZONS_S) + 4) + "|"]
        for strategy, f in figures.items():
            cells = [f"{p['rmse_m']:.3f} / {p['p95_m']:.3f}" for p in f["prediction"].values()]
            rmse = f["settling_rmse_position_m"]
            lines.append(f"| {strategy} | " + " | ".join(cells)
                         + f" | {f['successes']}/{f['runs']} | "
                         + ("-" if rmse is None else f"{rmse:.3f}")
                         + f" | {f['whole_run_rmse_position_all_m']:.3f} |")
        lines.append("")
    if study is not None:
        lines += ["Study: mean of the runs' prediction RMSE of C_t_C* (m), and the successes:",
                  "",
                  "| Strategy | " + " | ".join(_prediction_header()) + " | Success |",
                  "|---" * (len(HORIZONS_S) + 2) + "|"]
        for strategy, f in study["strategies"].items():
            rmse = f.get("prediction_rmse_m")
            cells = ([f"{v:.3f}" for v in rmse.values()] if rmse
                     else ["-"] * len(HORIZONS_S))
            lines.append(f"| {strategy} | " + " | ".join(cells)
                         + f" | {f['successes']}/{f['runs']} |")
        lines += ["", "Study: settling-time position RMSE over the cells where both servos "
                  "succeed with the controller:", "",
                  "| Controller | Cells | APVS [m] | IPVS [m] | IPVS lower in |",
                  "|---|---|---|---|---|"]
        for controller, p in study["paired"].items():
            lines.append(f"| {controller} | {p['cells']} | {p['apvs_mean_m']:.3f} | "
                         f"{p['ipvs_mean_m']:.3f} | {p['ipvs_lower']} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c prediction", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--benchmark", action="append", default=[], type=Path,
                        help="a dt2c benchmark --out folder (repeatable)")
    parser.add_argument("--study", type=Path, help="a dt2c study --out folder")
    parser.add_argument("--out", type=Path, help="write the figures and tables here (JSON)")
    args = parser.parse_args(argv)
    if not args.benchmark and args.study is None:
        parser.error("give --benchmark and/or --study")
    for folder in [*args.benchmark, *([args.study] if args.study else [])]:
        if not folder.is_dir():
            raise ValueError(f"{folder}: not a folder")
    benchmarks = {folder.name: benchmark_figures(folder) for folder in args.benchmark}
    study = study_figures(args.study) if args.study else None
    text = markdown(benchmarks, study)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"benchmarks": benchmarks, "study": study,
                                        "markdown": text}, indent=1))
    return 0
