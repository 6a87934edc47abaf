"""``dt2c bench plant``: the station's measured response to velocity steps.

Prints, for each step command, the time to reach 90 % of the commanded rate and the
overshoot, in the base frame, and the target's largest tracking error on the dynamic path.
``--time-step`` simulates the plant at another step than the scenarios' (the way to check
that the figures do not depend on it).
"""

import argparse
import dataclasses
import json

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from dt2c_drake.models import N
from dt2c_drake.sim.plant import add_station
from dt2c_drake.sim.scenario import Scenario, load_scenario

_STEPS = {
    "base v_x 1.0 m/s": (0, 1.0),
    "base v_y 0.5 m/s": (1, 0.5),
    "base yaw rate 0.5 rad/s": (2, 0.5),
    "elbow 0.5 rad/s": (5, 0.5),
}


def _scenario(name: str, time_step_s: float | None) -> Scenario:
    scenario = load_scenario(name)
    if time_step_s is not None:
        scenario = dataclasses.replace(scenario, plant_time_step_s=time_step_s)
        scenario.validate(f"--time-step {time_step_s}")
    return scenario


def step_response(axis: int, value: float, duration_s: float = 1.5,
                  time_step_s: float | None = None) -> dict[str, float]:
    """Simulates a step of ``value`` on command ``axis`` from rest (the static scenario's
    station, its plant step unless ``time_step_s``); returns t90 and overshoot."""
    scenario = _scenario("static_target", time_step_s)
    builder = DiagramBuilder()
    station = add_station(builder, scenario)
    command = np.zeros(N)
    command[axis] = value
    source = builder.AddSystem(ConstantVectorSource(command))
    builder.Connect(source.get_output_port(), station.velocity_command)
    logger = LogVectorOutput(station.robot_state, builder, scenario.plant_step_s)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(duration_s)
    log = logger.FindLog(simulator.get_context())
    t, x = log.sample_times(), log.data()
    yaw = x[2]
    rates = x[N + axis].copy()
    if axis < 2:  # base-frame rates
        vx, vy = x[N], x[N + 1]
        rates = (np.cos(yaw) * vx + np.sin(yaw) * vy) if axis == 0 else (
            -np.sin(yaw) * vx + np.cos(yaw) * vy)
    reached = np.flatnonzero(rates >= 0.9 * value)
    return {"t90_s": float(t[reached[0]]) if len(reached) else float("nan"),
            "overshoot_pct": float(100 * (rates.max() / value - 1)),
            "final_error_pct": float(100 * abs(rates[-1] / value - 1))}


def target_tracking_error(time_step_s: float | None = None) -> float:
    """The target's largest position error (m) on the dynamic scenario's path."""
    scenario = _scenario("dynamic_target", time_step_s)
    trajectory = scenario.target.trajectory()
    builder = DiagramBuilder()
    station = add_station(builder, scenario)
    source = builder.AddSystem(ConstantVectorSource(np.zeros(N)))
    builder.Connect(source.get_output_port(), station.velocity_command)
    logger = LogVectorOutput(station.plant.get_state_output_port(station.target), builder, 0.01)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(trajectory.end_time() + 0.5)
    log = logger.FindLog(simulator.get_context())
    return max(float(np.linalg.norm(x[:2] - trajectory.state(t).pose[:2]))
               for t, x in zip(log.sample_times(), log.data().T, strict=True))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c bench plant", description=__doc__)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    parser.add_argument("--time-step", type=float,
                        help="plant step (s) instead of the scenarios' (the control period)")
    args = parser.parse_args(argv)
    step = args.time_step
    print(f"plant step {_scenario('static_target', step).plant_step_s * 1e3:g} ms")
    results: dict[str, object] = {}
    for name, (axis, value) in _STEPS.items():
        r = step_response(axis, value, time_step_s=step)
        results[name] = r
        print(f"{name:28s} t90 {r['t90_s']:.3f} s  overshoot {r['overshoot_pct']:5.1f} %  "
              f"error at 1.5 s {r['final_error_pct']:.2f} %")
    error = target_tracking_error(step)
    results["target_max_error_m"] = error
    print(f"target path tracking: max position error {1000 * error:.3f} mm")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0
