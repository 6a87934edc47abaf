"""Target trajectories: hold, cubic timing law, heading along the tangent, consistency."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dt2c_drake.sim.trajectory import TargetTrajectory, cubic_timing, line_arc_line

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


@pytest.mark.parametrize(("turn_deg", "radius_m", "side"), [
    (90.0, 1.0, "left"), (180.0, 0.5, "right"), (45.0, 4.0, "left"), (135.0, 2.0, "right"),
])
def test_line_arc_line_turns_by_its_angle_along_its_length_on_its_radius(turn_deg, radius_m,
                                                                          side):
    pose0 = np.array([6.0, -1.0, 0.4])
    lead, exit_ = 3.0, 2.5
    waypoints = line_arc_line(pose0, lead, turn_deg, radius_m, side, exit_)
    trajectory = TargetTrajectory(pose0, waypoints, hold_s=0.0, duration_s=10.0)
    sign = 1.0 if side == "left" else -1.0
    heading_change = trajectory.state(10.0).pose[2] - pose0[2]
    assert np.degrees(heading_change) == pytest.approx(sign * turn_deg, abs=0.01)
    arc = radius_m * np.radians(turn_deg)
    assert trajectory.length == pytest.approx(lead + arc + exit_, rel=1e-4)
    # the samples: at most 0.25 m apart, and 10 degrees on the arc (about its centre)
    points = np.vstack([pose0[:2], waypoints])
    assert np.linalg.norm(np.diff(points, axis=0), axis=1).max() <= 0.25 + 1e-9
    heading0 = np.array([np.cos(pose0[2]), np.sin(pose0[2])])
    centre = pose0[:2] + lead * heading0 + sign * radius_m * np.array([-heading0[1],
                                                                        heading0[0]])
    on_arc = points[np.abs(np.linalg.norm(points - centre, axis=1) - radius_m) < 1e-9]
    bearings = np.unwrap(np.arctan2(*(on_arc - centre).T[::-1]))
    assert np.degrees(np.abs(bearings[-1] - bearings[0])) == pytest.approx(turn_deg)
    assert np.degrees(np.abs(np.diff(bearings))).max() <= 10.0 + 1e-9
    # curvature 1/r (signed) on the arc away from its ends (the spline smooths the jump from
    # the straight pieces' zero over a few samples); about zero on the straight pieces
    s = np.linspace(0.0, trajectory.length, 4001)
    times = 10.0 * np.array([_cubic_inverse(x / trajectory.length) for x in s[1:-1]])
    kappa = np.array([_curvature(trajectory.state(t)) for t in times])
    s = s[1:-1]
    middle = (s > lead + 0.2 * arc) & (s < lead + 0.8 * arc)
    np.testing.assert_allclose(kappa[middle] * radius_m, sign, rtol=0.05)
    straight = (s < lead - 1.0) | (s > lead + arc + 1.0)
    assert np.abs(kappa[straight]).max() < 0.05 / radius_m


def _cubic_inverse(fraction: float) -> float:
    """tau in [0, 1] with 3 tau^2 - 2 tau^3 = fraction (bisection: it is increasing)."""
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cubic_timing(mid)[0] < fraction else (lo, mid)
    return 0.5 * (lo + hi)


def _curvature(sample) -> float:
    """Path curvature of a moving sample: yaw rate over speed."""
    return sample.velocity[2] / np.linalg.norm(sample.velocity[:2])


def test_line_arc_line_rejects_a_bad_side_or_radius():
    with pytest.raises(ValueError, match="side"):
        line_arc_line([0.0, 0.0, 0.0], 3.0, 90.0, 1.0, "up", 3.0)
    with pytest.raises(ValueError, match=r"radius 0\.0"):
        line_arc_line([0.0, 0.0, 0.0], 3.0, 90.0, 0.0, "left", 3.0)
    with pytest.raises(ValueError, match=r"turn 400\.0"):
        line_arc_line([0.0, 0.0, 0.0], 3.0, 400.0, 1.0, "left", 3.0)


def test_legs_drive_away_stop_and_reverse():
    """A leg that follows another starts where it ends, after its own hold; driving backwards
    the vehicle keeps its heading and moves against it."""
    trajectory = TargetTrajectory([1.0, 0.0, 0.0], [[4.0, 0.0]], hold_s=2.0, duration_s=3.0,
                                  then=[([[0.5, 0.0]], 1.0, 6.0, True)])
    assert trajectory.end_time() == pytest.approx(2.0 + 3.0 + 1.0 + 6.0)
    assert trajectory.total_length == pytest.approx(3.0 + 3.5, abs=1e-3)
    assert trajectory.peak_speed == pytest.approx(1.5, abs=1e-3)  # the first leg's
    stop = trajectory.state(5.5)  # between the legs
    assert np.allclose(stop.pose, [4.0, 0.0, 0.0], atol=1e-6)
    assert np.allclose(stop.velocity, 0.0)
    backing = trajectory.state(9.0)  # the middle of the reverse leg
    assert backing.pose[2] == pytest.approx(0.0, abs=1e-9)  # still heading +x
    assert backing.velocity[0] == pytest.approx(-1.5 * 3.5 / 6.0, rel=1e-3)
    assert np.allclose(trajectory.state(20.0).pose, [0.5, 0.0, 0.0], atol=1e-6)
    for t in (4.999, 5.0, 5.001, 6.0, 6.001):  # continuous through the stop
        assert np.all(np.isfinite(trajectory.state(t).pose))
    assert np.allclose(trajectory.state(5.999).pose, trajectory.state(6.001).pose, atol=1e-4)
