"""The velocity-controlled station: commands in the base frame are followed with a lag,
the target follows its trajectory, ground truth is consistent."""

import numpy as np
import pytest
from pydrake.math import RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import PidController
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from dt2c_drake.models import ARM_HOME, BASE_YAW
from dt2c_drake.params import paper_params
from dt2c_drake.sim.plant import (
    add_station,
    base_acceleration_limiter,
    base_command_to_joint_rates,
    connect_command,
    velocity_interface,
)
from dt2c_drake.sim.scenario import Scenario, load_scenario

HOME_ARM = list(ARM_HOME)


def _simulate(command, heading=0.0, duration=1.5, scenario=None):
    scenario = scenario or Scenario()
    scenario.robot.arm_q = list(HOME_ARM)
    scenario.robot.base_pose = [0.0, 0.0, heading]
    builder = DiagramBuilder()
    station = add_station(builder, scenario)
    source = builder.AddSystem(ConstantVectorSource(np.asarray(command, dtype=float)))
    connect_command(builder, station, source.get_output_port())
    logger = LogVectorOutput(station.robot_state, builder, 0.01)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    log = logger.FindLog(simulator.get_context())
    return log.sample_times(), log.data(), station, simulator


def _base_frame_rates(x: np.ndarray) -> np.ndarray:
    """[v_x^B, v_y^B, yaw rate] of the state x: the world-frame base rates seen in {B}."""
    yaw, v = x[2], x[9:12]
    return np.r_[(RotationMatrix.MakeZRotation(yaw).inverse() @ np.r_[v[:2], 0.0])[:2], v[2]]


def test_command_mapping_rotates_base_velocities_into_the_world():
    qdot = base_command_to_joint_rates(np.array([1.0, 0.0, 0.2, *range(6)]), np.pi / 2)
    np.testing.assert_allclose(qdot[:3], [0.0, 1.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(qdot[3:], range(6))


Q0 = np.arange(9.0)


def _interface_after(command, yaw, updates, period=0.002, base_limits=None):
    """desired_state of the velocity interface (from Q0) after ``updates`` periodic updates."""
    interface = velocity_interface(period, Q0, base_limits)
    context = interface.CreateDefaultContext()
    interface.GetInputPort("velocity_command").FixValue(context, np.asarray(command, float))
    robot_state = np.zeros(18)
    robot_state[BASE_YAW] = yaw
    interface.GetInputPort("robot_state").FixValue(context, robot_state)
    if updates:
        Simulator(interface, context).AdvanceTo((updates - 0.5) * period)  # at 0, period, ...
    return interface.GetOutputPort("desired_state").Eval(context)


LIMITS = paper_params().robot.base_acceleration_limits


def _limited_base_rates(commands: list[list[float]], period: float = 0.002) -> np.ndarray:
    """The limiter's base rates after each of ``commands``, one per period, at yaw 0."""
    limiter = base_acceleration_limiter(period, LIMITS)
    context = limiter.CreateDefaultContext()
    simulator = Simulator(limiter, context)
    rates = []
    for k, command in enumerate(commands):
        limiter.get_input_port().FixValue(context, np.asarray(command, float))
        rates.append(limiter.get_output_port().Eval(context)[:3].copy())
        simulator.AdvanceTo((k + 0.5) * period)  # the update at k * period
    return np.array(rates)


def test_base_acceleration_limits_ramp_the_base_command_and_pass_the_arm():
    period = 0.002
    step = [1.0, -0.6, 0.5, 0.3, 0.0, 0.0, 0.0, 0.0, -0.2]
    rates = _limited_base_rates([step] * 400, period)
    ramp = np.arange(1, 401) * period
    np.testing.assert_allclose(rates[:, 0], np.minimum(LIMITS.linear_acceleration * ramp, 1.0))
    np.testing.assert_allclose(rates[:, 1], -np.minimum(LIMITS.linear_acceleration * ramp, 0.6))
    np.testing.assert_allclose(rates[:, 2], np.minimum(LIMITS.yaw_acceleration * ramp, 0.5))
    # Braking is limited by the deceleration, and through zero the speed grows again.
    braking = _limited_base_rates([step] * 400 + [[-1.0, 0.0, 0.0, *step[3:]]] * 1000, period)
    before, after = braking[399:-1, 0], braking[400:, 0]
    dv = (after - before) / period
    assert dv[0] == pytest.approx(-LIMITS.linear_deceleration)
    reverse = (before <= 0.0) & (after < 0.0)  # from rest backwards: speeding up again
    assert reverse.any() and np.min(dv[reverse]) == pytest.approx(-LIMITS.linear_acceleration)
    assert braking[-1, 0] == pytest.approx(-1.0)
    desired = _interface_after(step, 0.0, 3, period, LIMITS)  # the arm is not limited
    np.testing.assert_allclose(desired[9 + 3:], step[3:])
    np.testing.assert_allclose(desired[9], 3 * LIMITS.linear_acceleration * period)


def test_a_non_finite_command_through_the_limits_stops_the_robot():
    command = np.array([1.0, 0.5, 0.2, 1, 2, 3, 4, 5, 6])
    command[1] = np.nan
    desired = _interface_after(command, 0.3, 4, base_limits=LIMITS)
    np.testing.assert_array_equal(desired, np.r_[Q0, np.zeros(9)])
    rates = _limited_base_rates([[1.0, 0, 0, 0, 0, 0, 0, 0, 0]] * 10
                                + [[np.nan] * 9] + [[1.0, 0, 0, 0, 0, 0, 0, 0, 0]])
    assert rates[-1, 0] == pytest.approx(LIMITS.linear_acceleration * 0.002)  # from rest


def test_velocity_interface_starts_at_q0_and_integrates_the_rotated_command():
    np.testing.assert_array_equal(_interface_after(np.ones(9), 0.3, 0), np.r_[Q0, np.zeros(9)])
    command = [1.0, 0.5, 0.2, 1, 2, 3, 4, 5, 6]
    desired = _interface_after(command, np.pi / 2, 3)
    qdot = np.array(base_command_to_joint_rates(command, np.pi / 2))
    np.testing.assert_allclose(qdot[:3], [-0.5, 1.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(desired[9:], qdot, atol=1e-12)
    np.testing.assert_allclose(desired[:9], Q0 + 3 * 0.002 * qdot, atol=1e-12)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", ["command", "yaw"])
def test_velocity_interface_stops_on_a_non_finite_command_or_yaw(bad, where):
    command = np.array([1.0, 0.5, 0.2, 1, 2, 3, 4, 5, 6])
    yaw = 0.3
    if where == "command":
        command[4] = bad
    else:
        yaw = bad
    desired = _interface_after(command, yaw, 4)
    np.testing.assert_array_equal(desired, np.r_[Q0, np.zeros(9)])


@pytest.mark.parametrize("heading", [0.0, 0.8, 2.5, -2.0])
def test_constant_base_command_is_followed_in_the_base_frame(heading):
    command = [0.6, -0.3, 0.0, 0.1, -0.1, 0.1, 0.0, 0.05, 0.2]
    t, x, _, _ = _simulate(command, heading)
    after = t >= 1.0
    for k in np.flatnonzero(after):
        v_B = _base_frame_rates(x[:, k])
        np.testing.assert_allclose(v_B[:2], command[:2], atol=0.02 * 0.6)
        np.testing.assert_allclose(x[12:, k], command[3:], atol=0.02 * 0.2)
    # The base has real inertia: the command is not reached at once.
    assert np.linalg.norm(_base_frame_rates(x[:, 2])[:2]) < 0.5 * np.linalg.norm(command[:2])


@pytest.mark.parametrize("heading", [0.0, 2.0])
def test_yaw_rate_command_is_followed(heading):
    t, x, _, _ = _simulate([0, 0, 0.4, 0, 0, 0, 0, 0, 0], heading)
    assert np.all(np.abs(x[11, t >= 1.0] - 0.4) < 0.02 * 0.4)


def test_turning_while_translating_lags_by_a_few_percent():
    command = [0.5, 0.2, 0.3, 0, 0, 0, 0, 0, 0]
    _, x, _, _ = _simulate(command, duration=2.0)
    v_B = _base_frame_rates(x[:, -1])
    # The centripetal force comes from a velocity error of the loops (documented in plant.py).
    np.testing.assert_allclose(v_B, command[:3], atol=0.1 * np.linalg.norm(command[:2]))


def test_target_follows_its_trajectory_within_a_millimetre():
    scenario = load_scenario("dynamic_target")
    scenario.target.hold_s = 0.5  # keep the test short: the motion is what matters
    trajectory = scenario.target.trajectory()
    builder = DiagramBuilder()
    station = add_station(builder, scenario)
    source = builder.AddSystem(ConstantVectorSource(np.zeros(9)))
    connect_command(builder, station, source.get_output_port())
    logger = LogVectorOutput(station.plant.get_state_output_port(station.target), builder, 0.02)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(trajectory.end_time() + 0.5)
    log = logger.FindLog(simulator.get_context())
    errors, speeds = [], []
    for t, x in zip(log.sample_times(), log.data().T, strict=True):
        expected = trajectory.state(t)
        errors.append(np.linalg.norm(x[:2] - expected.pose[:2]))
        errors.append(abs(x[2] - expected.pose[2]) * 0.5)  # heading error at the board's reach
        speeds.append(np.linalg.norm(x[3:5]))
    assert max(errors) < 1e-3
    assert max(speeds) == pytest.approx(trajectory.peak_speed, rel=0.01)
    assert trajectory.peak_speed == pytest.approx(1.5, abs=0.01)


def test_ground_truth_target_velocity_matches_its_pose_rate():
    scenario = load_scenario("dynamic_target")
    scenario.target.hold_s = 0.0
    builder = DiagramBuilder()
    station = add_station(builder, scenario)
    source = builder.AddSystem(ConstantVectorSource(np.zeros(9)))
    connect_command(builder, station, source.get_output_port())
    simulator = Simulator(builder.Build())
    truth = station.ground_truth
    samples = []
    for t in (4.0, 4.01):
        simulator.AdvanceTo(t)
        context = truth.GetMyContextFromRoot(simulator.get_context())
        samples.append((truth.X_WT.Eval(context).translation().copy(),
                        truth.V_WT.Eval(context).copy()))
    finite_difference = (samples[1][0] - samples[0][0]) / 0.01
    np.testing.assert_allclose(samples[0][1][3:], finite_difference, atol=0.02)
    assert np.linalg.norm(samples[0][1][3:]) > 0.5  # it is moving


@pytest.mark.parametrize("contact", [False, True])
def test_robot_target_contact_option(contact):
    scenario = Scenario()
    scenario.robot_target_contact = contact
    station = add_station(DiagramBuilder(), scenario)
    plant, inspector = station.plant, station.scene_graph.model_inspector()
    if not contact:  # nothing to collide: no geometry for SceneGraph to query every step
        assert plant.num_collision_geometries() == 0
        return
    pairs = inspector.GetCollisionCandidates()
    robot_geometry = {g for b in plant.GetBodyIndices(station.robot)
                      for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))}
    assert pairs, "robot and target must be able to touch"
    assert all(not (a in robot_geometry and b in robot_geometry) for a, b in pairs)
    assert all((a in robot_geometry) != (b in robot_geometry) for a, b in pairs)


def test_drives_split_the_pd_into_joint_damping_and_actuation():
    """tau = kp (q_d - q) + kd (v_d - v), Drake's PidController without the integral: the
    plant's joints carry -kd v as damping, the drive's actuation output is the rest."""
    from dt2c_drake.models import ARM_JOINTS, BASE_JOINTS
    from dt2c_drake.sim.plant import DriveGains

    builder = DiagramBuilder()
    station = add_station(builder, Scenario())
    plant = station.plant
    kp, kd = DriveGains().robot()
    for name, d in zip(BASE_JOINTS + ARM_JOINTS, kd, strict=True):
        assert plant.GetJointByName(name, station.robot).default_damping() == d
    drives = builder.GetSubsystemByName("robot_drives")
    context = drives.CreateDefaultContext()
    rng = np.random.default_rng(0)
    x, x_d = rng.normal(size=18), rng.normal(size=18)
    drives.GetInputPort("state").FixValue(context, x)
    drives.GetInputPort("desired_state").FixValue(context, x_d)
    pid = PidController(kp, np.zeros(9), kd)
    pid_context = pid.CreateDefaultContext()
    pid.get_input_port_estimated_state().FixValue(pid_context, x)
    pid.get_input_port_desired_state().FixValue(pid_context, x_d)
    damping = -kd * x[9:]
    np.testing.assert_allclose(drives.GetOutputPort("actuation").Eval(context) + damping,
                               pid.get_output_port_control().Eval(pid_context), rtol=1e-12,
                               atol=1e-12)


def test_bench_plant_responses_do_not_depend_on_the_plant_step():
    """The scenarios step the plant once per control period (2 ms); at 1 ms the base's step
    response reaches 90 % 3 ms sooner (0.235 against 0.238 s, measured): within two steps."""
    from dt2c_drake.sim.response import step_response

    at_2ms, at_1ms = step_response(0, 1.0), step_response(0, 1.0, time_step_s=0.001)
    assert abs(at_2ms["t90_s"] - at_1ms["t90_s"]) <= 2 * 0.002 + 1e-9
    assert abs(at_2ms["overshoot_pct"] - at_1ms["overshoot_pct"]) < 0.5


def test_bench_plant_rejects_a_bad_time_step(capsys):
    from dt2c_drake.cli import main as dt2c

    assert dt2c(["bench", "plant", "--time-step", "0.5"]) == 2
    assert "plant_time_step_s" in capsys.readouterr().err
