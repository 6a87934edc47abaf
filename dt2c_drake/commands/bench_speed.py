"""``dt2c bench speed SCENARIO``: how much faster than real time a run simulates.

Builds and simulates the scenario ``--runs`` times in this one process (each run a fresh
diagram, APVS + DT²C unless ``--strategy``), and prints each run's real-time factor
(simulated seconds per wall-clock second of the simulation, as ``dt2c run`` reports it), their
median and range, and the machine's load average (these machines are shared: a figure
includes what else ran). ``--record`` adds the recording Meshcat visualizer, as
``examples/dynamic_target.py`` has it.
"""

import argparse
import os
import statistics

from dt2c_drake.commands.run import add_common_arguments
from dt2c_drake.experiment import build_experiment, configure, simulate
from dt2c_drake.scenario import load_scenario


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c bench speed", description=__doc__)
    add_common_arguments(parser)
    parser.add_argument("--strategy", help="avs|apvs + hmc|dt2c")
    parser.add_argument("--runs", type=int, default=5, help="runs, one after the other")
    parser.add_argument("--record", action="store_true",
                        help="record the Meshcat playback, as the example does")
    args = parser.parse_args(argv)
    if args.runs < 1:
        raise ValueError("--runs must be at least 1")
    scenario = configure(load_scenario(args.scenario), args.strategy, camera=args.camera,
                         duration_s=args.duration, renderer=args.renderer)
    factors = []
    for k in range(args.runs):
        result = simulate(build_experiment(scenario, visualize=args.record))
        factors.append(result.sim_s / result.wall_s)
        print(f"run {k + 1}: {result.sim_s:.1f} s simulated in {result.wall_s:.2f} s "
              f"({factors[-1]:.2f}x real time)", flush=True)
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"{scenario.name} {scenario.strategy.name}, {scenario.camera_label} camera"
          f"{', recording' if args.record else ''}: median {statistics.median(factors):.2f}x "
          f"real time (min {min(factors):.2f}x, max {max(factors):.2f}x, {args.runs} runs; "
          f"load average {load})")
    return 0
