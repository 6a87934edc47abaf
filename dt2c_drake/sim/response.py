"""Measured responses of the simulated station (``dt2c bench plant``): a velocity step's rise
time and overshoot in the base frame, and how closely the target follows its path."""

import dataclasses

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from dt2c_drake.models import N
from dt2c_drake.sim.plant import add_station, connect_command
from dt2c_drake.sim.scenario import Scenario, load_scenario


def station_scenario(name: str, time_step_s: float | None) -> Scenario:
    """The shipped scenario ``name``, its plant stepped at ``time_step_s`` if given (checked
    as ``--time-step``, the option of ``dt2c bench plant`` that sets it)."""
    scenario = load_scenario(name)
    if time_step_s is not None:
        scenario = dataclasses.replace(scenario, plant_time_step_s=time_step_s)
        scenario.validate(f"--time-step {time_step_s}")
    return scenario


def step_response(axis: int, value: float, duration_s: float = 1.5,
                  time_step_s: float | None = None) -> dict[str, float]:
    """Simulates a step of ``value`` on command ``axis`` from rest (the static scenario's
    station, its plant step unless ``time_step_s``); returns t90 and overshoot."""
    scenario = station_scenario("static_target", time_step_s)
    builder = DiagramBuilder()
    station = add_station(builder, scenario)
    command = np.zeros(N)
    command[axis] = value
    source = builder.AddSystem(ConstantVectorSource(command))
    connect_command(builder, station, source.get_output_port())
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
    scenario = station_scenario("dynamic_target", time_step_s)
    trajectory = scenario.target.trajectory()
    builder = DiagramBuilder()
    station = add_station(builder, scenario)
    source = builder.AddSystem(ConstantVectorSource(np.zeros(N)))
    connect_command(builder, station, source.get_output_port())
    logger = LogVectorOutput(station.plant.get_state_output_port(station.target), builder, 0.01)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(trajectory.end_time() + 0.5)
    log = logger.FindLog(simulator.get_context())
    return max(float(np.linalg.norm(x[:2] - trajectory.state(t).pose[:2]))
               for t, x in zip(log.sample_times(), log.data().T, strict=True))
