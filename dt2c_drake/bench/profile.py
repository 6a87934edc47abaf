"""``dt2c profile SCENARIO``: where a simulated second goes, per stage.

Simulates the scenario with every stage's periodic event callback (the ``_update``,
``_release_update`` or ``_publish`` of the project's LeafSystems) wrapped by a timer, and
prints each one's time per call and per simulated second; what is left is the C++ plant
step and Drake's own per-event work. The timers cost well under a microsecond per call.
"""

import argparse
import collections
import contextlib
import time
from collections.abc import Callable, Iterator

from pydrake.systems.framework import LeafSystem

from dt2c_drake.commands.run import add_common_arguments
from dt2c_drake.experiment import build_experiment, configure, simulate
from dt2c_drake.perception.detector import MarkerDetector
from dt2c_drake.sim.scenario import load_scenario

_EVENT_CALLBACKS = ("_update", "_release_update", "_publish")


def _project_systems(cls: type = LeafSystem) -> Iterator[type]:
    for sub in cls.__subclasses__():
        if sub.__module__.startswith("dt2c_drake"):
            yield sub
        yield from _project_systems(sub)


@contextlib.contextmanager
def timed_callbacks(totals: collections.Counter, calls: collections.Counter) -> Iterator[None]:
    """Wraps the event callbacks of every project LeafSystem class (systems built inside the
    block register the wrappers); restores them on exit."""
    originals: list[tuple[type, str, Callable]] = []

    def wrap(cls: type, name: str, callback: Callable) -> Callable:
        label = f"{cls.__name__}.{name}"

        def timed(self: LeafSystem, *args: object) -> object:
            start = time.perf_counter()
            try:
                return callback(self, *args)
            finally:
                totals[label] += time.perf_counter() - start
                calls[label] += 1
        return timed

    for cls in set(_project_systems()):
        for name in _EVENT_CALLBACKS:
            if name in cls.__dict__:
                originals.append((cls, name, cls.__dict__[name]))
                setattr(cls, name, wrap(cls, name, cls.__dict__[name]))
    try:
        yield
    finally:
        for cls, name, callback in originals:
            setattr(cls, name, callback)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c profile", description=__doc__)
    add_common_arguments(parser)
    parser.add_argument("--strategy", help="avs|apvs + dt2c|hmc|vdt2c")
    args = parser.parse_args(argv)
    scenario = configure(load_scenario(args.scenario, args.set), args.strategy, camera=args.camera,
                         duration_s=6.0 if args.duration is None else args.duration,
                         renderer=args.renderer)
    totals: collections.Counter = collections.Counter()
    calls: collections.Counter = collections.Counter()
    with timed_callbacks(totals, calls):
        experiment = build_experiment(scenario)
        result = simulate(experiment)
    sim_s = result.sim_s
    print(f"{scenario.name} {scenario.strategy.name}, {scenario.camera_label} camera: "
          f"{sim_s:.1f} s simulated in {result.wall_s:.2f} s "
          f"({sim_s / result.wall_s:.2f}x real time); per simulated second:")
    for label, seconds in totals.most_common():
        print(f"  {label:34s} {1e3 * seconds / sim_s:7.1f} ms  ({calls[label]:6d} calls, "
              f"{1e6 * seconds / calls[label]:7.1f} us each)")
    rest = result.wall_s - sum(totals.values())
    print(f"  {'plant step and Drake (the rest)':34s} {1e3 * rest / sim_s:7.1f} ms")
    if isinstance(experiment.detector, MarkerDetector):
        regions, wholes = experiment.detector.region_counts(
            experiment.detector.GetMyContextFromRoot(result.context))
        frames = calls["TargetSensing._update"]
        print(f"rendered frames: {frames}, {regions} of them in a region of interest "
              f"({wholes} of those also rendered whole: the region missed a marker)")
    return 0
