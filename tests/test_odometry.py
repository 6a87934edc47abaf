"""The base's odometry (errors of scale, yaw bias and noise) and the frames through it."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dt2c_drake.models import N
from dt2c_drake.params import OdometryParams, paper_params
from dt2c_drake.sim.odometry import Odometry, WheelOdometry, odometry_correction, to_world

EXACT = OdometryParams(scale_error=[0.0, 0.0], yaw_rate_bias=0.0, translation_noise_density=0.0,
                       yaw_noise_density=0.0)
poses = st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-6, 6))


def _drive(params: OdometryParams, steps: int, dt: float, twist, seed: int = 0):
    """Integrates the base's true planar pose under a body twist (vx, vy, w)(t) and the
    odometry of it; returns both final poses."""
    rng = np.random.default_rng(seed)
    core = WheelOdometry(params)
    true = (0.3, -0.2, 0.4)
    odometry = true
    for k in range(steps):
        vx, vy, w = twist(k * dt)
        c, s = math.cos(true[2]), math.sin(true[2])
        nxt = (true[0] + (c * vx - s * vy) * dt, true[1] + (s * vx + c * vy) * dt,
               true[2] + w * dt)
        odometry = core.extend(odometry, true, nxt, dt, rng.standard_normal(3).tolist())
        true = nxt
    return true, odometry


def test_without_errors_the_odometry_is_the_true_pose() -> None:
    true, odometry = _drive(EXACT, 2000, 0.002, lambda t: (1.0, 0.5 * math.sin(t), 0.8))
    np.testing.assert_allclose(odometry, true, atol=1e-12)


def test_scale_error_and_yaw_bias_drift_as_modelled() -> None:
    params = dataclasses.replace(EXACT, scale_error=[0.02, -0.03], yaw_rate_bias=0.01)
    true, odometry = _drive(dataclasses.replace(params, yaw_rate_bias=0.0), 500, 0.002,
                            lambda t: (1.0, 0.0, 0.0))  # 1 m straight along the base's x
    assert math.hypot(odometry[0] - 0.3, odometry[1] + 0.2) == pytest.approx(1.02)
    _, sideways = _drive(dataclasses.replace(params, yaw_rate_bias=0.0), 500, 0.002,
                         lambda t: (0.0, 1.0, 0.0))
    assert math.hypot(sideways[0] - 0.3, sideways[1] + 0.2) == pytest.approx(0.97)
    true, odometry = _drive(params, 5000, 0.002, lambda t: (0.0, 0.0, 0.0))  # 10 s at rest
    assert odometry[2] - true[2] == pytest.approx(0.1)
    assert odometry[:2] == pytest.approx(true[:2])


def test_noise_is_a_random_walk_of_its_density() -> None:
    density = 0.02
    params = dataclasses.replace(EXACT, translation_noise_density=density)
    ends = np.array([_drive(params, 400, 0.005, lambda t: (0.0, 0.0, 0.0), seed)[1][:2]
                     for seed in range(300)])  # 2 s at rest
    assert np.std(ends[:, 0]) == pytest.approx(density * math.sqrt(2.0), rel=0.15)


@settings(max_examples=50, deadline=None)
@given(poses, poses, poses)
def test_correction_takes_true_poses_to_odometric_ones_and_to_world_inverts_it(
        odometric, true, other) -> None:
    X_OW = odometry_correction(odometric, true)

    def planar(pose):
        X = np.eye(4)
        X[:2, :2] = [[math.cos(pose[2]), -math.sin(pose[2])],
                     [math.sin(pose[2]), math.cos(pose[2])]]
        X[:2, 3] = pose[:2]
        return X

    np.testing.assert_allclose(X_OW @ planar(true), planar(odometric), atol=1e-9)
    X_O_other = X_OW @ planar(other)
    back = to_world((X_O_other[0, 3], X_O_other[1, 3],
                     math.atan2(X_O_other[1, 0], X_O_other[0, 0])), odometric, true)
    np.testing.assert_allclose(back[:2], other[:2], atol=1e-9)
    assert math.remainder(back[2] - other[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_the_system_reports_the_pose_between_its_samples() -> None:
    """A base pose held by a source: the output is the odometric pose now, from t = 0."""
    builder = DiagramBuilder()
    q = np.zeros(2 * N)
    q[:3] = [1.0, 2.0, 0.5]
    source = builder.AddSystem(ConstantVectorSource(q))
    params = dataclasses.replace(paper_params().robot.odometry)
    odometry = builder.AddSystem(Odometry(0.002, params, seed=3))
    builder.Connect(source.get_output_port(), odometry.robot_state)
    diagram = builder.Build()
    ends = []
    for _ in range(2):  # every simulation from the start draws the same noise
        simulator = Simulator(diagram)
        simulator.Initialize()
        context = odometry.GetMyContextFromRoot(simulator.get_context())
        np.testing.assert_allclose(odometry.x_OB.Eval(context), q[:3])  # starts at the truth
        simulator.AdvanceTo(1.0)
        ends.append(odometry.x_OB.Eval(context))
    np.testing.assert_array_equal(ends[0], ends[1])
    x_OB = ends[0]
    assert x_OB[2] - 0.5 == pytest.approx(params.yaw_rate_bias * 1.0,
                                          abs=4 * params.yaw_noise_density)
    assert np.all(np.isfinite(x_OB))
