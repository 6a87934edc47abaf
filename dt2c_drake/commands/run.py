"""``dt2c run SCENARIO``: one experiment run, with a summary, time series, plots, playback.

Writes into ``--out`` (default ``out/<scenario>_<strategy>_seed<N>``): ``summary.json``,
``timeseries.npz`` (every logged signal, one row per 1/50 s), ``run.png`` (Fig. 3/5-style:
top-view paths, e_p* and yaw error against time) and ``visibility.png`` (the target's
bearing, the board's viewing angle, the markers used, the reference's scale);
``--record`` saves the Meshcat playback.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from dt2c_drake.analysis.report import plot_run, plot_visibility
from dt2c_drake.experiment import configure, run
from dt2c_drake.perception.camera_model import RENDERERS
from dt2c_drake.sim.camera import CAMERA_MODES
from dt2c_drake.sim.scenario import camera_label, load_scenario
from dt2c_drake.sim.visualization import start_meshcat


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="a scenario file, or the name of one in diagrams/")
    parser.add_argument("--camera", choices=CAMERA_MODES, help="override the scenario's camera")
    parser.add_argument("--renderer", choices=RENDERERS,
                        help="override the rendered camera's renderer (gl: needs an X display)")
    parser.add_argument("--duration", type=float, help="override the simulated time (s)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario key (YAML value; repeatable), e.g. --set "
                             "detector.method=markers --set loss_policy=hold_fov")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c run", description=__doc__)
    add_common_arguments(parser)
    parser.add_argument("--strategy", help="avs|apvs + dt2c|hmc|vdt2c, e.g. apvs+vdt2c")
    parser.add_argument("--seed", type=int, help="image noise and initial-pose perturbation")
    parser.add_argument("--meshcat", action="store_true", help="serve the scene live")
    parser.add_argument("--record", help="save the Meshcat playback to this HTML file")
    parser.add_argument("--out", help="output folder")
    args = parser.parse_args(argv)

    scenario = configure(load_scenario(args.scenario, args.set), args.strategy, args.seed,
                         args.camera, args.duration, args.renderer)
    out = Path(args.out or f"out/{scenario.name}_{scenario.strategy.name}_seed{scenario.seed}")
    out.mkdir(parents=True, exist_ok=True)  # both output places before the run: fail now
    if args.record:
        record = Path(args.record)
        record.parent.mkdir(parents=True, exist_ok=True)
        if record.is_dir():
            raise ValueError(f"--record {record}: is a folder, expected an HTML file name")
    meshcat = start_meshcat() if args.meshcat else None
    if meshcat is not None:
        print(f"Meshcat: {meshcat.web_url()}")
    result, summary = run(scenario, meshcat=meshcat, record=args.record)
    np.savez_compressed(out / "timeseries.npz", **result.log)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    title = f"{scenario.name}: {scenario.strategy.name} ({scenario.camera_label} camera)"
    plot_run(result.log, out / "run.png", title=title)
    plot_visibility({scenario.strategy.name: result.log}, out / "visibility.png", title=title)
    print(format_summary(summary))
    print(f"wrote {out}/summary.json, timeseries.npz, run.png, visibility.png"
          + (f"; playback {result.playback}" if result.playback else ""))
    if args.record and result.playback is None:
        print(f"dt2c run: error: the playback could not be written to {args.record} (the "
              "run's other outputs are written)", file=sys.stderr)
        return 1
    return 0


def format_summary(summary: dict) -> str:
    verdict = "success" if summary["success"] else "FAILURE: " + "; ".join(
        summary["failure_reasons"])
    camera = camera_label(summary["camera"], summary.get("renderer"))
    return (f"{summary['scenario']} {summary['strategy']} seed {summary['seed']} "
            f"({camera} camera): {verdict}\n"
            f"  final e_p* {summary['final_position_error_m']:.4f} m, final yaw error "
            f"{summary['final_yaw_error_deg']:.2f} deg, target lost at most "
            f"{summary['lost_max_s']:.2f} s\n"
            f"  RMSE e_p* {summary['rmse_position_m']:.3f} m, yaw {summary['rmse_yaw_deg']:.2f} "
            f"deg (whole run)\n"
            f"  {summary['sim_s']:.1f} s simulated in {summary['wall_s']:.1f} s "
            f"({summary['sim_s'] / summary['wall_s']:.2f}x real time; CPU "
            f"{summary['cpu_s']:.1f} s)")


def example_main(scenario: str, strategy: str, argv: list[str]) -> int:
    """An example script's run: ``dt2c run`` with the example's scenario and strategy, its
    outputs (and the playback) in ``out/<scenario>_demo/`` unless ``argv`` says otherwise."""
    argv = list(argv)
    if "--out" not in argv:
        argv += ["--out", f"out/{scenario}_demo"]
    if "--record" not in argv:
        argv += ["--record", f"{argv[argv.index('--out') + 1]}/playback.html"]
    return main([scenario, "--strategy", strategy, *argv])
