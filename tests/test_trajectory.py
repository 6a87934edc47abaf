"""Target trajectories: hold, cubic timing law, heading along the tangent, consistency."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dt2c_drake.trajectory import TargetTrajectory, cubic_timing

PATH = [[3.0, 0.0], [5.0, 1.5], [6.0, 4.0]]


def test_static_trajectory_never_moves():
    trajectory = TargetTrajectory([1.0, 2.0, 0.3], [])
    assert trajectory.is_static and trajectory.peak_speed == 0.0
    for t in (0.0, 5.0, 100.0):
        sample = trajectory.state(t)
        np.testing.assert_allclose(sample.pose, [1.0, 2.0, 0.3])
        np.testing.assert_allclose(sample.velocity, 0.0)


def test_hold_then_cubic_law_peak_speed_and_end():
    trajectory = TargetTrajectory([0.0, 0.0, 0.0], PATH, hold_s=6.0, duration_s=10.0)
    np.testing.assert_allclose(trajectory.state(5.99).pose, [0.0, 0.0, 0.0])
    times = np.linspace(6.0, 16.0, 2001)
    speeds = [np.linalg.norm(trajectory.state(t).velocity[:2]) for t in times]
    assert max(speeds) == pytest.approx(1.5 * trajectory.length / 10.0, rel=1e-3)
    assert times[int(np.argmax(speeds))] == pytest.approx(11.0, abs=0.01)  # mid-way
    np.testing.assert_allclose(trajectory.state(16.0).pose[:2], PATH[-1], atol=1e-6)
    np.testing.assert_allclose(trajectory.state(20.0).velocity, 0.0)


def test_cubic_timing_law_boundary_values():
    assert cubic_timing(0.0) == (0.0, 0.0, 6.0)
    s, ds, _ = cubic_timing(1.0)
    assert s == 1.0 and ds == 0.0
    assert cubic_timing(0.5)[1] == 1.5


def test_heading_follows_the_tangent_and_starts_at_the_initial_heading():
    trajectory = TargetTrajectory([0.0, 0.0, 0.0], PATH, hold_s=0.0, duration_s=10.0)
    for t in np.linspace(0.5, 9.5, 19):
        sample = trajectory.state(t)
        direction = sample.velocity[:2] / np.linalg.norm(sample.velocity[:2])
        np.testing.assert_allclose(direction, [np.cos(sample.pose[2]), np.sin(sample.pose[2])],
                                   atol=1e-9)
    assert abs(trajectory.state(0.01).pose[2]) < 1e-3


@settings(max_examples=25, deadline=None)
@given(st.floats(0.2, 9.8))
def test_rates_are_the_derivatives_of_the_pose(t):
    trajectory = TargetTrajectory([1.0, -1.0, 0.4], PATH, hold_s=0.0, duration_s=10.0)
    h = 1e-4
    numeric = (trajectory.state(t + h).pose - trajectory.state(t - h).pose) / (2 * h)
    np.testing.assert_allclose(trajectory.state(t).velocity, numeric, atol=5e-3)
    numeric_acc = (trajectory.state(t + h).velocity - trajectory.state(t - h).velocity) / (2 * h)
    np.testing.assert_allclose(trajectory.state(t).acceleration, numeric_acc, atol=2e-2)


def test_bad_paths_are_rejected_clearly():
    with pytest.raises(ValueError, match="distinct"):
        TargetTrajectory([0.0, 0.0, 0.0], [[0.0, 0.0]], 0.0, 1.0)
    with pytest.raises(ValueError, match="duration_s"):
        TargetTrajectory([0.0, 0.0, 0.0], PATH, 0.0, 0.0)
