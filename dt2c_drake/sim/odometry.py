"""The base's odometry: the robot's own estimate of its planar pose, with the errors of wheel
odometry and a gyro (:class:`~dt2c_drake.params.OdometryParams`).

Each control period the odometry reads the base's true displacement since the last sample,
expressed in the base's frame at that sample (what the wheels measure), scales it by
``1 + scale_error`` per axis, adds the gyro's yaw bias times the period, adds white noise of
the given densities, and integrates the result from its own pose. With no error the
odometry equals the true pose to the last digit. It starts at the true pose: the odometry's
frame {O} is {W} at t = 0, and drifts from it.

Core: :class:`WheelOdometry` (floats), :func:`odometry_correction` (the drift as the planar
transform X_OW that takes the true pose of anything on the robot to the odometric one).
System: :class:`Odometry`.
"""

import math
from collections.abc import Sequence

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from dt2c_drake.models import N_BASE, N
from dt2c_drake.params import OdometryParams, paper_params

Pose2 = tuple[float, float, float]  # [x, y, yaw]


class WheelOdometry:
    """The odometry's integration (module docstring): :meth:`advance` adds one measured
    displacement, with noise drawn from ``rng``; :meth:`extend` the deterministic part of
    the displacement since the last sample (the pose at any instant between samples)."""

    def __init__(self, params: OdometryParams | None = None) -> None:
        self._params = p = params or paper_params().robot.odometry
        if len(p.scale_error) != 2:
            raise ValueError(f"odometry.scale_error must have 2 entries (x, y), got "
                             f"{p.scale_error}")

    def extend(self, odometry: Pose2, last_true: Pose2, true: Pose2, dt: float,
               noise: Sequence[float] = (0.0, 0.0, 0.0)) -> Pose2:
        """The odometric pose after the base moved from ``last_true`` to ``true`` in
        ``dt``, from ``odometry`` (the odometric pose at ``last_true``), with ``noise``
        [x, y, yaw] (standard normal draws, scaled by the densities here)."""
        p = self._params
        x0, y0, yaw0 = last_true
        c, s = math.cos(yaw0), math.sin(yaw0)
        dx, dy = true[0] - x0, true[1] - y0
        root_dt = math.sqrt(max(dt, 0.0))
        # The displacement in the base's frame at the last sample, as measured.
        d_x = (c * dx + s * dy) * (1.0 + p.scale_error[0]) \
            + p.translation_noise_density * root_dt * noise[0]
        d_y = (-s * dx + c * dy) * (1.0 + p.scale_error[1]) \
            + p.translation_noise_density * root_dt * noise[1]
        d_yaw = (true[2] - yaw0) + p.yaw_rate_bias * dt + p.yaw_noise_density * root_dt * noise[2]
        ox, oy, oyaw = odometry
        co, so = math.cos(oyaw), math.sin(oyaw)
        return (ox + co * d_x - so * d_y, oy + so * d_x + co * d_y, oyaw + d_yaw)


def odometry_correction(odometric: Pose2, true: Pose2) -> np.ndarray:
    """X_OW (4 x 4): the planar transform with X_OW X_WB = X_OB for the base's true pose
    ``true`` and its odometric pose ``odometric`` ([x, y, yaw] each); it maps the true pose of
    any frame on the robot (the camera's X_WC) to the odometric one."""
    yaw = odometric[2] - true[2]
    c, s = math.cos(yaw), math.sin(yaw)
    X = np.eye(4)
    X[:2, :2] = [[c, -s], [s, c]]
    X[0, 3] = odometric[0] - (c * true[0] - s * true[1])
    X[1, 3] = odometric[1] - (s * true[0] + c * true[1])
    return X


def to_world(pose_O: Sequence[float], odometric: Pose2, true: Pose2) -> Pose2:
    """A planar pose [x, y, yaw] in the odometry's frame {O} expressed in {W}, with the
    base's odometric and true poses now (the inverse of :func:`odometry_correction`)."""
    yaw = odometric[2] - true[2]
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = pose_O[0] - odometric[0], pose_O[1] - odometric[1]
    return (true[0] + c * dx + s * dy, true[1] - s * dx + c * dy, pose_O[2] - yaw)


# The discrete state: the odometric pose, the true pose and the time of the last sample.
_LAST_T, _SIZE = 6, 7


class Odometry(LeafSystem):
    """The base's odometry at the control rate (module docstring).

    Input ``robot_state`` (18) = [q, v] (the base's true pose: q's first three). Output
    ``x_OB`` (3): the odometric pose [x, y, yaw] now: the last sample's, extended by the
    displacement since (without noise), so a reader between samples, or at a sample's
    instant before its update, sees the current pose. Noise is drawn per sample from a
    generator seeded with ``seed`` at the simulation's initialization, so every simulation
    of the system from its start draws the same noise."""

    def __init__(self, period_s: float, params: OdometryParams | None = None,
                 seed: int = 0) -> None:
        super().__init__()
        self._core = WheelOdometry(params)
        self._seed = seed
        self._rng = np.random.default_rng()
        self.robot_state = self.DeclareVectorInputPort("robot_state", 2 * N)
        state = np.zeros(_SIZE)
        state[_LAST_T] = math.nan
        self._state = self.DeclareDiscreteState(state)
        self.DeclareInitializationDiscreteUpdateEvent(self._start)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._sample)
        self.x_OB = self.DeclareVectorOutputPort(
            "x_OB", 3, self._calc,
            prerequisites_of_calc={self.input_port_ticket(self.robot_state.get_index()),
                                   self.discrete_state_ticket(self._state)})

    def _true_pose(self, context: Context) -> Pose2:
        x, y, yaw = self.robot_state.Eval(context)[:N_BASE].tolist()
        return (x, y, yaw)

    def _start(self, context: Context, discrete_state: DiscreteValues) -> None:
        self._rng = np.random.default_rng([self._seed, 0x0D0])
        true = self._true_pose(context)
        discrete_state.set_value(self._state, [*true, *true, context.get_time()])

    def _sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        state = discrete_state.get_mutable_value(self._state)
        x, y, yaw, x_t, y_t, yaw_t, last_t = state.tolist()
        true, t = self._true_pose(context), context.get_time()
        if not all(math.isfinite(c) for c in true):
            return  # a broken state: the odometry keeps its last pose
        state[:] = (*self._core.extend((x, y, yaw), (x_t, y_t, yaw_t), true, t - last_t,
                                       self._rng.standard_normal(3).tolist()), *true, t)

    def _calc(self, context: Context, output: BasicVector) -> None:
        x, y, yaw, x_t, y_t, yaw_t, last_t = (
            context.get_discrete_state(self._state).get_value().tolist())
        output.SetFromVector(self._core.extend((x, y, yaw), (x_t, y_t, yaw_t),
                                               self._true_pose(context),
                                               context.get_time() - last_t))
