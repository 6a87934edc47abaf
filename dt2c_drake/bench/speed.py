"""``dt2c bench speed SCENARIO``: how much faster than real time a run simulates.

Builds and simulates the scenario ``--runs`` times in this one process (each run a fresh
diagram, APVS + DT²C unless ``--strategy``), and prints each run's real-time factor
(simulated seconds per wall-clock second of the simulation, as ``dt2c run`` reports it), their
median and range, and the machine's load average (these machines are shared: a figure
includes what else ran). Each run also prints its CPU time (all of the process's threads,
the renderer's included) as simulated seconds per CPU second and the cores it kept busy
(CPU / wall-clock time). With the projected camera a run is single-threaded: fewer than 1
core means it waited for a core, and its real-time factor then measures the machine's load
as much as the code. ``--record`` adds the recording Meshcat visualizer, as
``examples/dynamic_target.py`` has it.
"""

import argparse
import os
import statistics

from dt2c_drake.commands.run import add_common_arguments
from dt2c_drake.experiment import build_experiment, configure, simulate
from dt2c_drake.sim.scenario import load_scenario


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c bench speed", description=__doc__)
    add_common_arguments(parser)
    parser.add_argument("--strategy", help="avs|apvs + dt2c|hmc|vdt2c")
    parser.add_argument("--runs", type=int, default=5, help="runs, one after the other")
    parser.add_argument("--record", action="store_true",
                        help="record the Meshcat playback, as the example does")
    args = parser.parse_args(argv)
    if args.runs < 1:
        raise ValueError("--runs must be at least 1")
    scenario = configure(load_scenario(args.scenario, args.set), args.strategy, camera=args.camera,
                         duration_s=args.duration, renderer=args.renderer)
    factors, cpu_factors, cores = [], [], []
    for k in range(args.runs):
        result = simulate(build_experiment(scenario, visualize=args.record))
        factors.append(result.sim_s / result.wall_s)
        cpu_factors.append(result.sim_s / result.cpu_s)
        cores.append(result.cores_used)
        print(f"run {k + 1}: {result.sim_s:.1f} s simulated in {result.wall_s:.2f} s "
              f"({factors[-1]:.2f}x real time); CPU {result.cpu_s:.2f} s "
              f"({cpu_factors[-1]:.2f}x, {cores[-1]:.2f} cores)", flush=True)
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"{scenario.name} {scenario.strategy.name}, {scenario.camera_label} camera"
          f"{', recording' if args.record else ''}: median {statistics.median(factors):.2f}x "
          f"real time (min {min(factors):.2f}x, max {max(factors):.2f}x, {args.runs} runs; "
          f"load average {load}); simulated time per CPU second: median "
          f"{statistics.median(cpu_factors):.2f}x on {statistics.median(cores):.2f} cores")
    return 0
