"""The Kalman predictor's LeafSystem (Sec. V): fuses each new measurement at the camera's
frame events and outputs the filter's model (:class:`TargetPredictor`); :func:`predict`
evaluates it at any time.
"""

import logging

import numpy as np
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from dt2c_drake.estimation.kalman import ConstantAccelerationPredictor
from dt2c_drake.estimation.measurement import TargetMeasurementInputs
from dt2c_drake.params import KalmanParams, paper_params

_log = logging.getLogger(__name__)


class TargetPredictor(LeafSystem):
    """The Kalman predictor as a discrete system (Sec. V), updated at every camera frame.

    Inputs: ``goal`` (:class:`~dt2c_drake.estimation.measurement.GoalMeasurement`'s: m =
    C_t_C* is its translation), ``valid`` (1), ``measurement_time`` (1).
    Output (state read): ``xi`` (``ConstantAccelerationPredictor.MODEL_SIZE``) = the filter's
    :meth:`~ConstantAccelerationPredictor.model` [xi (eq. 9), t_last, horizon cap]; a
    consumer evaluates the prediction at its own time with :func:`predict` (eq. 11), so the
    output changes only when a measurement is fused (t_last NaN before the first).

    Every ``frame_period_s`` (the camera's) at ``frame_offset_s`` (the detector's
    ``release_offset_s``: when it releases its frames): if a valid measurement newer than the
    last one seen is on the inputs, the filter fuses it and the output is updated; otherwise
    nothing is done. At one time Drake's simulator applies unrestricted updates (the
    detectors') before discrete ones, so this update sees the frame's measurement, and a
    consumer at the control rate (the PBVS) reads the fused model
    from its first period after the frame: where a frame falls between two periods, the
    period in which it reads the measurement itself. (Polled every control period instead,
    the filter fused one period later, and its system ran 15 times as often: about 3 % of
    the projected loop, measured.) The filter lives in the context (a discrete state group
    holding ``ConstantAccelerationPredictor.to_vector()``); the core object is only scratch.
    """

    def __init__(self, frame_period_s: float, params: KalmanParams | None = None,
                 frame_offset_s: float = 0.0) -> None:
        super().__init__()
        if not frame_period_s > 0.0:
            raise ValueError(f"TargetPredictor: frame_period_s must be > 0, got {frame_period_s}")
        if not 0.0 <= frame_offset_s < frame_period_s:
            raise ValueError(f"TargetPredictor: frame_offset_s must be in [0, frame_period_s), "
                             f"got {frame_offset_s}")
        self._params = params or paper_params().kalman
        self._core = ConstantAccelerationPredictor(self._params)
        self._measurement = TargetMeasurementInputs(self)
        self._filter_state = self.DeclareDiscreteState(self._core.to_vector())
        # measurement_time of the last measurement handed to the filter (accepted or not).
        self._last_seen_state = self.DeclareDiscreteState([-np.inf])
        self._model_state = self.DeclareDiscreteState(self._core.model())
        self.DeclarePeriodicDiscreteUpdateEvent(frame_period_s, frame_offset_s, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)  # CalcForcedDiscreteVariableUpdate
        self.xi = self.DeclareStateOutputPort("xi", self._model_state)
        self._warned_nan = False

    def filter_state(self, context: Context) -> ConstantAccelerationPredictor:
        """A core object holding this context's filter (for logging and tests)."""
        core = ConstantAccelerationPredictor(self._params)
        core.load_vector(context.get_discrete_state(self._filter_state).get_value())
        return core

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        # The update starts from the context's values (read them from discrete_state).
        t_meas = self._measurement.new_time(
            context, discrete_state.get_value(self._last_seen_state)[0])
        if t_meas is None:
            return
        core = self._core  # camera rate: run the filter
        core.load_vector(discrete_state.get_value(self._filter_state))
        discrete_state.set_value(self._last_seen_state, [t_meas])
        rejected_nan = core.num_rejected_nan
        m, _ = self._measurement.goal_of(context)
        accepted = core.update(t_meas, m)
        discrete_state.set_value(self._filter_state, core.to_vector())  # rejected: the counters
        if accepted:
            discrete_state.set_value(self._model_state, core.model())
        elif core.num_rejected_nan > rejected_nan and not self._warned_nan:
            _log.warning("TargetPredictor: ignoring non-finite measurements (t=%g)", t_meas)
            self._warned_nan = True
