"""IPVS's predictor as a LeafSystem: each measurement X_CT put in the odometry's frame {O}
through the camera's odometric pose at the frame's capture time, fused by the IMM of
:mod:`dt2c_drake.estimation.imm` (:class:`WorldTargetPredictor`).
"""

import logging
import math
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from dt2c_drake.control.kinematics import KinematicsResult
from dt2c_drake.estimation.imm import PlanarTargetImm, predict_vehicle
from dt2c_drake.estimation.measurement import TargetMeasurementInputs
from dt2c_drake.models import Board, vehicle_in_board, vehicle_measurement
from dt2c_drake.params import IpvsParams
from dt2c_drake.sim.odometry import odometry_correction, to_world

_log = logging.getLogger(__name__)

# A capture time matches a measurement_time to this (the same event time, recomputed).
_TIME_MATCH_S = 1e-9
_POSE_SIZE = 13  # [t, X_OC's top 3 x 4 rows (12)]


def odometric_camera_pose(x_OB: np.ndarray, kinematics: KinematicsResult) -> np.ndarray:
    """X_OC (4 x 4): the camera's pose as the robot knows it, its arm's kinematics
    (``kinematics.X_WC`` at the true base) moved by the odometry's drift, X_OW X_WC
    (:func:`~dt2c_drake.sim.odometry.odometry_correction`)."""
    q = kinematics.q
    return odometry_correction(x_OB.tolist(), (q[0], q[1], q[2])) @ kinematics.X_WC


def vehicle_in_world(model: Sequence[float], t: float, x_OB: Sequence[float],
                     base_pose: Sequence[float]) -> list[float] | None:
    """The vehicle's [x, y, psi, v, omega, height] the IMM's ``model`` predicts at ``t``
    (:func:`~dt2c_drake.estimation.imm.predict_vehicle`), put from the odometry's frame into
    {W} through the base's odometric pose ``x_OB`` and true pose ``base_pose`` ([x, y, yaw])
    at ``t`` (the odometry's drift cancels); None before the IMM's first measurement."""
    vehicle = predict_vehicle(model, t)
    if vehicle is None:
        return None
    x, y, yaw = base_pose
    vehicle[:3] = to_world(vehicle[:3], x_OB, (x, y, yaw))
    return vehicle


class WorldTargetPredictor(LeafSystem):
    """IPVS's IMM at the camera's frames (cf. :class:`~dt2c_drake.estimation.predictor.
    TargetPredictor`, the paper's).

    Inputs: ``valid`` (1), ``measurement_time`` (1), ``X_CT``
    (:class:`~dt2c_drake.estimation.measurement.TargetMeasurementInputs`), ``kinematics``
    (:class:`~dt2c_drake.control.kinematics.ControllerKinematics`'s), ``x_OB`` (3, the
    :class:`~dt2c_drake.sim.odometry.Odometry`'s). Output (state read): ``vehicle``
    (``PlanarTargetImm.MODEL_SIZE``) = :meth:`~dt2c_drake.estimation.imm.PlanarTargetImm.
    model`, evaluated at any time with :func:`~dt2c_drake.estimation.imm.predict_vehicle`.

    Two periodic events of the camera's period:

    - at the capture times (offset 0), the camera's odometric pose X_OC
      (:func:`odometric_camera_pose`) is kept in a ring of the last ``ring_size`` frames
      (enough for ``max_latency_s``): the pose the frame was taken from;
    - at ``frame_offset_s`` (the detector's release), a new valid measurement is put in {O},
      X_OT = X_OC(capture) X_CT, and fused as the vehicle's planar pose
      X_OV = X_OT X_TV (the vehicle's known geometry, its board where ``board`` puts it:
      :func:`~dt2c_drake.models.vehicle_in_board`). A measurement whose capture pose is not
      in the ring (older than ``max_latency_s``) is rejected and counted (``num_no_pose``),
      logged once.

    The filter lives in the context (a discrete state group of
    ``PlanarTargetImm.to_vector()``); the core object is only scratch.
    """

    def __init__(self, frame_period_s: float, frame_offset_s: float, max_latency_s: float,
                 params: IpvsParams | None = None, board: Board = None) -> None:
        super().__init__()
        if not frame_period_s > 0.0:
            raise ValueError(f"WorldTargetPredictor: frame_period_s must be > 0, got "
                             f"{frame_period_s}")
        if not 0.0 <= frame_offset_s < frame_period_s:
            raise ValueError(f"WorldTargetPredictor: frame_offset_s must be in "
                             f"[0, frame_period_s), got {frame_offset_s}")
        if not max_latency_s >= 0.0:
            raise ValueError(f"WorldTargetPredictor: max_latency_s must be >= 0, got "
                             f"{max_latency_s}")
        self._params, self._frame_period_s = params, frame_period_s
        self._core = PlanarTargetImm(frame_period_s, params)
        self._X_TV = vehicle_in_board(board)
        self.ring_size = math.ceil(max_latency_s / frame_period_s) + 2
        self._measurement = TargetMeasurementInputs(self, with_X_CT=True, with_goal=False)
        self.kinematics = self.DeclareAbstractInputPort("kinematics", AbstractValue.Make(None))
        self.x_OB = self.DeclareVectorInputPort("x_OB", 3)
        self._filter_state = self.DeclareDiscreteState(self._core.to_vector())
        # [measurement_time of the last measurement handed on, frames kept, no-pose count]
        self._seen_state = self.DeclareDiscreteState([-np.inf, 0.0, 0.0])
        ring = np.full((self.ring_size, _POSE_SIZE), np.nan)
        self._ring_state = self.DeclareDiscreteState(ring.ravel())
        self._model_state = self.DeclareDiscreteState(self._core.model())
        self.DeclarePeriodicDiscreteUpdateEvent(frame_period_s, 0.0, self._keep_pose)
        self.DeclarePeriodicDiscreteUpdateEvent(frame_period_s, frame_offset_s, self._fuse)
        self.DeclareForcedDiscreteUpdateEvent(self._fuse)
        self.vehicle = self.DeclareStateOutputPort("vehicle", self._model_state)
        self._warned = False

    def filter_state(self, context: Context) -> PlanarTargetImm:
        """A core object holding this context's filter (for logging and tests)."""
        core = PlanarTargetImm(self._frame_period_s, self._params)
        core.load_vector(context.get_discrete_state(self._filter_state).get_value())
        return core

    def num_no_pose(self, context: Context) -> int:
        """Measurements rejected because their capture pose had left the ring."""
        return int(context.get_discrete_state(self._seen_state).get_value()[2])

    def _pose_now(self, context: Context) -> np.ndarray | None:
        kinematics = self.kinematics.Eval(context)
        x_OB = self.x_OB.Eval(context)
        if kinematics is None or not np.all(np.isfinite(x_OB)):
            return None
        return odometric_camera_pose(x_OB, kinematics)

    def _keep_pose(self, context: Context, discrete_state: DiscreteValues) -> None:
        X_OC = self._pose_now(context)
        if X_OC is None:
            return
        seen = discrete_state.get_mutable_value(self._seen_state)
        ring = discrete_state.get_mutable_value(self._ring_state).reshape(self.ring_size,
                                                                          _POSE_SIZE)
        ring[int(seen[1]) % self.ring_size] = [context.get_time(), *X_OC[:3].ravel()]
        seen[1] += 1

    def _capture_pose(self, context: Context, discrete_state: DiscreteValues, t_meas: float
                      ) -> np.ndarray | None:
        if abs(t_meas - context.get_time()) <= _TIME_MATCH_S:  # no latency: this instant
            return self._pose_now(context)
        ring = discrete_state.get_value(self._ring_state).reshape(self.ring_size, _POSE_SIZE)
        match = np.flatnonzero(np.abs(ring[:, 0] - t_meas) <= _TIME_MATCH_S)
        if not len(match):
            return None
        X_OC = np.eye(4)
        X_OC[:3] = ring[match[0], 1:].reshape(3, 4)
        return X_OC

    def _fuse(self, context: Context, discrete_state: DiscreteValues) -> None:
        seen = discrete_state.get_mutable_value(self._seen_state)
        t_meas = self._measurement.new_time(context, seen[0])
        if t_meas is None:
            return
        seen[0] = t_meas
        X_OC = self._capture_pose(context, discrete_state, t_meas)
        if X_OC is None:
            seen[2] += 1
            if not self._warned:
                _log.warning("WorldTargetPredictor: no camera pose for the frame captured at "
                             "t=%g (more than the ring's %d frames ago); measurement ignored",
                             t_meas, self.ring_size)
                self._warned = True
            return
        X_CT = self._measurement.X_CT.Eval(context).GetAsMatrix4()
        z, height = vehicle_measurement(X_OC @ X_CT, self._X_TV)
        core = self._core
        core.load_vector(discrete_state.get_value(self._filter_state))
        accepted = core.update(t_meas, z, height, float(np.linalg.norm(X_CT[:3, 3])))
        discrete_state.set_value(self._filter_state, core.to_vector())  # the counters too
        if accepted:
            discrete_state.set_value(self._model_state, core.model())
