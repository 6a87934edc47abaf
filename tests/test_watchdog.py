"""The robot-side command watchdog (sim/plant.py, ``command_watchdog``): a fresh command
passes unchanged, a stale one is braked to zero at the deceleration limits, and a stalled
controller in the closed loop stops the robot (or, with the watchdog off, does not)."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dt2c_drake.control.controller import WholeBodyController
from dt2c_drake.experiment import build_experiment, simulate
from dt2c_drake.models import N_ARM, N_BASE, N
from dt2c_drake.params import paper_params
from dt2c_drake.sim.plant import add_station, command_watchdog, velocity_interface
from dt2c_drake.sim.scenario import load_scenario, parse_strategy

PERIOD = 0.002
ROBOT = paper_params().robot
TIMEOUT = ROBOT.command_watchdog.timeout_s
DECELERATION = np.array([ROBOT.base_acceleration_limits.linear_deceleration] * 2
                        + [ROBOT.base_acceleration_limits.yaw_acceleration]
                        + [ROBOT.command_watchdog.arm_deceleration] * N_ARM)
COMMAND = np.array([0.8, -0.5, 0.6, 0.4, -0.3, 0.2, 0.1, -0.05, 0.45])


def _watchdog_outputs(commands: list[np.ndarray], command_times: list[float]) -> np.ndarray:
    """The watchdog's output as the interface reads it at the k-th update (t = k PERIOD),
    given the k-th command and its time."""
    watchdog = command_watchdog(PERIOD, ROBOT)
    context = watchdog.CreateDefaultContext()
    simulator = Simulator(watchdog, context)
    outputs = []
    for k, (command, command_time) in enumerate(zip(commands, command_times, strict=True)):
        if k:
            simulator.AdvanceTo(k * PERIOD)  # the updates before k PERIOD, on earlier inputs
        watchdog.get_input_port().FixValue(context, np.r_[command, command_time])
        outputs.append(watchdog.get_output_port().Eval(context).copy())
    return np.array(outputs)


def test_a_fresh_command_passes_unchanged():
    rng = np.random.default_rng(0)
    commands = list(rng.normal(size=(200, N)))
    # The controller's command of the previous period, and one exactly timeout_s old.
    ages = [PERIOD] * 199 + [TIMEOUT]
    outputs = _watchdog_outputs(commands, [k * PERIOD - a for k, a in enumerate(ages)])
    np.testing.assert_array_equal(outputs, np.array(commands))


def test_a_stale_command_is_braked_to_zero_at_the_deceleration_limits():
    steps = 400
    fresh_until = 10  # the last command is computed at 9 PERIOD
    times = [min(k, fresh_until - 1) * PERIOD for k in range(steps)]
    outputs = _watchdog_outputs([COMMAND] * steps, times)
    stale = np.array([k * PERIOD - t > TIMEOUT for k, t in enumerate(times)])
    first = int(np.argmax(stale))
    assert first == fresh_until - 1 + round(TIMEOUT / PERIOD) + 1
    np.testing.assert_array_equal(outputs[:first], np.tile(COMMAND, (first, 1)))
    braking = np.arange(1, steps - first + 1)[:, None] * PERIOD * DECELERATION
    expected = np.sign(COMMAND) * np.maximum(np.abs(COMMAND) - braking, 0.0)
    np.testing.assert_allclose(outputs[first:], expected, rtol=0, atol=1e-12)
    # Every rate reaches zero exactly, and stays there.
    stop = first + int(np.ceil(np.max(np.abs(COMMAND) / (PERIOD * DECELERATION))))
    assert stop < steps
    np.testing.assert_array_equal(outputs[stop:], 0.0)


def test_a_non_finite_command_stops_the_robot_fresh_and_stale():
    command = COMMAND.copy()
    command[4] = np.nan
    interface = velocity_interface(PERIOD, np.arange(9.0), ROBOT.base_acceleration_limits, ROBOT)
    context = interface.CreateDefaultContext()
    interface.GetInputPort("robot_state").FixValue(context, np.zeros(18))
    interface.GetInputPort("velocity_command").FixValue(context, command)
    interface.GetInputPort("command_time").FixValue(context, [0.0])  # stale after TIMEOUT
    simulator = Simulator(interface, context)
    for t in np.arange(1, 100) * PERIOD:
        simulator.AdvanceTo(t)
        np.testing.assert_array_equal(interface.GetOutputPort("desired_state").Eval(context),
                                      np.r_[np.arange(9.0), np.zeros(9)])
    # A fresh finite command is followed again.
    interface.GetInputPort("command_time").FixValue(context, [simulator.get_context().get_time()])
    interface.GetInputPort("velocity_command").FixValue(context, COMMAND)
    simulator.AdvanceTo(simulator.get_context().get_time() + 1.5 * PERIOD)
    desired = interface.GetOutputPort("desired_state").Eval(context)
    np.testing.assert_array_equal(desired[9 + N_BASE:], COMMAND[N_BASE:])


def _velocities_in_base_frame(v: np.ndarray, yaw: float) -> np.ndarray:
    """The robot's joint rates with the base's [xdot, ydot] seen in {B}: the command's frame."""
    v_B = RotationMatrix.MakeZRotation(yaw).inverse() @ np.r_[v[:2], 0.0]
    return np.r_[v_B[:2], v[2:]]


STALL_S = 1.0  # the robot drives toward the static target then


def _stalled_run(watchdog: bool, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Times and the robot's joint rates (rows; base in {B}) every control period of the
    static scenario, projected, whose controller stalls at STALL_S for good."""
    scenario = load_scenario("static_target")
    scenario.camera_mode = "projected"
    scenario.robot = dataclasses.replace(scenario.robot, command_watchdog=watchdog)
    scenario.faults.controller_stalls = [[STALL_S, 1e3]]  # the scenario key
    experiment = build_experiment(scenario)
    simulator = Simulator(experiment.diagram)
    station = experiment.station
    plant_context = station.plant.GetMyContextFromRoot(simulator.get_context())
    times = np.arange(0.0, duration_s, PERIOD)
    rates = []
    for t in times:
        simulator.AdvanceTo(t)
        q = station.plant.GetPositions(plant_context, station.robot)
        v = station.plant.GetVelocities(plant_context, station.robot)
        rates.append(_velocities_in_base_frame(v, q[N_BASE - 1]))
    return times, np.array(rates)


def test_a_stalled_controller_is_stopped_by_the_watchdog_within_the_limits():
    times, rates = _stalled_run(True, STALL_S + TIMEOUT + 1.4)
    at_stall = np.flatnonzero(times >= STALL_S)[0]
    held = rates[at_stall]
    assert np.linalg.norm(held[:2]) > 0.2  # the base is moving when the controller stalls
    # Until the timeout the robot follows the held command.
    tripped = np.flatnonzero(times >= STALL_S + TIMEOUT)[0]
    assert np.linalg.norm(rates[tripped][:2]) > 0.2
    # Then it decelerates within the limits and comes to rest. The command does so exactly
    # (above); the arm's stiff PD overshoots the braking's onset (16 % on one joint, measured;
    # the base's first-order lag cannot overshoot it).
    acceleration = np.abs(np.diff(rates[tripped:], axis=0)) / PERIOD
    assert np.all(acceleration[:, :N_BASE] <= DECELERATION[:N_BASE] + 1e-6)
    assert np.all(acceleration[:, N_BASE:] <= 1.2 * DECELERATION[N_BASE:])
    assert np.max(np.abs(rates[-1])) < 1e-3


def test_without_the_watchdog_a_stalled_controller_keeps_the_robot_moving():
    times, rates = _stalled_run(False, STALL_S + TIMEOUT + 0.5)
    at_stall = np.flatnonzero(times >= STALL_S)[0]
    assert np.linalg.norm(rates[at_stall][:2]) > 0.2
    after = times >= STALL_S
    assert np.all(np.linalg.norm(rates[after][:, :2], axis=1) > 0.2)  # the stale command
    settled = np.flatnonzero(times >= STALL_S + 0.2)[0]  # the arm on the held command
    np.testing.assert_allclose(rates[-1][N_BASE:], rates[settled][N_BASE:], atol=0.05)
    assert np.linalg.norm(rates[-1][N_BASE:]) > 0.5


def test_the_interface_with_fresh_commands_is_the_interface_without_the_watchdog():
    rng = np.random.default_rng(1)
    commands = rng.normal(size=(300, N))
    desired = []
    for watchdog in (ROBOT, None):
        interface = velocity_interface(PERIOD, np.arange(9.0), ROBOT.base_acceleration_limits,
                                       watchdog)
        context = interface.CreateDefaultContext()
        interface.GetInputPort("robot_state").FixValue(context, np.r_[np.zeros(2), 0.4,
                                                                      np.zeros(15)])
        simulator = Simulator(interface, context)
        rows = []
        for k, command in enumerate(commands):
            if k:
                simulator.AdvanceTo(k * PERIOD)
            interface.GetInputPort("velocity_command").FixValue(context, command)
            interface.GetInputPort("command_time").FixValue(context, [(k - 1) * PERIOD])
            rows.append(interface.GetOutputPort("desired_state").Eval(context).copy())
        desired.append(np.array(rows))
    np.testing.assert_array_equal(desired[0], desired[1])


def test_a_fault_free_run_is_the_same_with_and_without_the_watchdog():
    """HMC's: DT²C's runs differ in ProxQP's last bit from one run to the next in a process
    (docs/comparison.md, "Reproducibility"), HMC's repeat to the last bit."""
    logs = []
    for watchdog in (True, False):
        scenario = load_scenario("static_target")
        scenario.camera_mode = "projected"
        scenario.strategy = parse_strategy("apvs+hmc")
        scenario.robot = dataclasses.replace(scenario.robot, command_watchdog=watchdog)
        logs.append(simulate(build_experiment(scenario), duration_s=1.0).log)
    for name in ("velocity_command", "p_WC", "p_WB"):
        np.testing.assert_array_equal(logs[0][name], logs[1][name])
    assert np.abs(logs[0]["velocity_command"]).max() > 0.1  # the robot was commanded


def test_controller_stalls_hold_every_output_and_command_time_is_set_at_each_update():
    controller = WholeBodyController("dt2c", stalls=[(0.003, 0.004)])
    context = controller.CreateDefaultContext()
    for name in ("B_v_E", "valid", "tracking"):
        controller.GetInputPort(name).FixValue(context, np.zeros(controller.GetInputPort(
            name).size()))
    simulator = Simulator(controller, context)
    command_time = []
    for k in range(1, 7):
        simulator.AdvanceTo(k * PERIOD)
        command_time.append(controller.GetOutputPort("command_time").Eval(context)[0])
    # Updates at 0, 2 ms, then 4 and 6 ms stalled, then 8 and 10 ms.
    np.testing.assert_allclose(command_time, [0.0, 0.002, 0.002, 0.002, 0.008, 0.010])
    with pytest.raises(ValueError, match="stall"):
        WholeBodyController("dt2c", stalls=[(1.0, -0.1)])


def test_a_station_whose_command_time_is_not_connected_fails_loudly():
    builder = DiagramBuilder()
    station = add_station(builder, load_scenario("static_target"))
    source = builder.AddSystem(ConstantVectorSource(np.zeros(N)))
    builder.Connect(source.get_output_port(), station.velocity_command)
    with pytest.raises(RuntimeError, match="not connected"):
        Simulator(builder.Build()).AdvanceTo(0.01)
