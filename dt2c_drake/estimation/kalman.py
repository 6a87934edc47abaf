"""Constant-acceleration Kalman predictor of {C*} seen from the camera (Sec. V, eqs. 9-13).

Core: :class:`ConstantAccelerationPredictor` (numpy + filterpy's KalmanFilter), fed with the
measurement ``m = C_t_C*`` (the translation of ``X_CC* = X_CT X_TC*``) at the vision's
irregular times and queried at any time for ``(C_t_C*,KF, C_v_C*,KF)``.
System: :class:`TargetPredictor`, a thin LeafSystem that fuses each new measurement (at the
camera's frame events) and outputs the filter's model; :func:`predict` evaluates it at any
time.
"""


import math
from collections.abc import Sequence

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import ArrayLike

from dt2c_drake.params import KalmanParams, paper_params

_DIM_X = 9  # xi, eq. (9): [x xd xdd y yd ydd z zd zdd] of C_t_C*
_DIM_Z = 3  # m = C_t_C*, eq. (10b)
_POS = slice(0, _DIM_X, 3)  # x, y, z entries of xi
_VEL = slice(1, _DIM_X, 3)  # their rates
_ACC = slice(2, _DIM_X, 3)  # their accelerations
# Entries of A holding T (position <- velocity, velocity <- acceleration) and T^2 / 2.
_ROW_T, _COL_T = np.array([0, 1, 3, 4, 6, 7]), np.array([1, 2, 4, 5, 7, 8])
_ROW_T2, _COL_T2 = np.array([0, 3, 6]), np.array([2, 5, 8])
# Indices (axis, row, column) of the three 3x3 diagonal blocks of a 9x9 matrix.
_BLOCK_ROWS = 3 * np.arange(3)[:, None, None] + np.arange(3)[None, :, None]
_BLOCK_COLS = 3 * np.arange(3)[:, None, None] + np.arange(3)[None, None, :]


def _extrapolate(xi: Sequence[float], T: float) -> tuple[list[float], list[float]]:
    """(position, velocity) of A(T) xi (eq. 11) per axis: p + v T + a T^2 / 2, v + a T
    (floats)."""
    half_T2 = 0.5 * T * T
    p, v, a = xi[_POS], xi[_VEL], xi[_ACC]
    return ([p_i + v_i * T + half_T2 * a_i for p_i, v_i, a_i in zip(p, v, a, strict=True)],
            [v_i + a_i * T for v_i, a_i in zip(v, a, strict=True)])


def predict(model: Sequence[float], t: float) -> tuple[list[float], list[float]] | None:
    """(C_t_C*,KF, C_v_C*,KF) at time ``t`` from a predictor's
    :meth:`~ConstantAccelerationPredictor.model` [xi, t_last, horizon cap]: A(T) xi (eq. 11)
    with T = t - t_last, capped at the horizon (floats: the control-rate path); None if the
    filter has no measurement yet (t_last NaN)."""
    *xi, t_last, horizon = model
    if t_last != t_last:
        return None
    return _extrapolate(xi, min(t - t_last, horizon))


def transition_matrix(T: float) -> np.ndarray:
    """A = diag(A_x, A_y, A_z), A_i = [[1, T, T^2/2], [0, 1, T], [0, 0, 1]] (eq. 11)."""
    A = np.eye(_DIM_X)
    A[_ROW_T, _COL_T] = T
    A[_ROW_T2, _COL_T2] = 0.5 * T * T
    return A


def process_noise(T: float, zeta: np.ndarray) -> np.ndarray:
    """Q = diag(Q_x, Q_y, Q_z), Q_i = zeta_i^2 [[T^5/20, T^4/8, T^3/6], ...] (eq. 12).

    The continuous white-noise (jerk) discretisation, written out as filterpy's
    ``Q_continuous_white_noise(3, T, zeta_i^2)`` forms it (the same matrix, bit for bit, in a
    twentieth of the time).
    """
    M = np.array([[T**5 / 20.0, T**4 / 8.0, T**3 / 6.0],
                  [T**4 / 8.0, T**3 / 3.0, T**2 / 2.0],
                  [T**3 / 6.0, T**2 / 2.0, T]])
    Q = np.zeros((_DIM_X, _DIM_X))
    Q[_BLOCK_ROWS, _BLOCK_COLS] = M * (np.asarray(zeta, dtype=float) ** 2)[:, None, None]
    return Q


class ConstantAccelerationPredictor:
    """Kalman filter of the constant-acceleration model of C_t_C* (eqs. 9-13).

    * T in A (eq. 11) and Q (eq. 12) is the actual time between two accepted measurements,
      so irregular vision rates and dropped frames are handled by the model itself.
    * R = r I_3 (eq. 10b). Q is adaptive: zeta_i = a_s |(C_t_C*)_i| + b_s (eq. 13), with
      (C_t_C*)_i the filter's latest estimate (the posterior of the previous update, i.e. the
      estimate available when the new measurement arrives).
    * Initialisation on the first accepted measurement: position = m, velocity and
      acceleration = 0; covariance diag(r, p0_velocity_std^2, p0_acceleration_std^2) per axis
      (position as uncertain as one measurement; the std values are ours, in the YAML).
    * Rejected (the filter state is untouched): a NaN/inf measurement or time
      (``num_rejected_nan``), a measurement not later than the last accepted one, T <= 0
      (``num_rejected_time``).
    * A gap longer than ``reset_timeout_s`` (target lost for long) restarts the filter from
      the new measurement (``num_resets``).
    * :meth:`predict_to` evaluates A(t - t_last) xi without advancing the filter.

    The whole state is exported by :meth:`to_vector` / restored by :meth:`load_vector`
    (``STATE_SIZE`` floats), so that a Drake context can own it.
    """

    STATE_SIZE = _DIM_X + _DIM_X * _DIM_X + 5
    MODEL_SIZE = _DIM_X + 2  # model(): [xi, t_last, horizon cap]

    def __init__(self, params: KalmanParams | None = None) -> None:
        self._params = params or paper_params().kalman
        p = self._params
        self._kf = KalmanFilter(dim_x=_DIM_X, dim_z=_DIM_Z)
        self._kf.H = np.kron(np.eye(3), np.array([[1.0, 0.0, 0.0]]))  # H_i = [1 0 0], eq. (11)
        self._kf.R = p.r * np.eye(_DIM_Z)  # R = r I_3
        self._P0 = np.kron(
            np.eye(3), np.diag([p.r, p.p0_velocity_std**2, p.p0_acceleration_std**2])
        )
        self.initialized = False
        self.t_last = np.nan  # time of the last accepted measurement
        self.num_rejected_nan = 0
        self.num_rejected_time = 0
        self.num_resets = 0

    @property
    def reset_timeout_s(self) -> float:
        return self._params.reset_timeout_s

    @property
    def xi(self) -> np.ndarray:
        """The filter's state (eq. 9), a copy, shape (9,)."""
        return self._kf.x[:, 0].copy()

    @property
    def P(self) -> np.ndarray:
        """The filter's covariance, a copy, shape (9, 9)."""
        return self._kf.P.copy()

    def _start(self, t_meas: float, m: np.ndarray) -> None:
        self._kf.x = np.zeros((_DIM_X, 1))
        self._kf.x[_POS, 0] = m
        self._kf.P = self._P0.copy()
        self.t_last = t_meas
        self.initialized = True

    def update(self, t_meas: float, C_t_Cstar_meas: ArrayLike) -> bool:
        """Fuses the measurement m = C_t_C* taken at ``t_meas``; False if it was rejected."""
        m = np.asarray(C_t_Cstar_meas, dtype=float).reshape(_DIM_Z)
        if not (np.all(np.isfinite(m)) and np.isfinite(t_meas)):
            self.num_rejected_nan += 1
            return False
        if not self.initialized:
            self._start(t_meas, m)
            return True
        dt = t_meas - self.t_last  # T of eqs. (11)-(12)
        if dt <= 0.0:
            self.num_rejected_time += 1
            return False
        if dt > self._params.reset_timeout_s:
            self.num_resets += 1
            self._start(t_meas, m)
            return True
        zeta = self._params.a_s * np.abs(self._kf.x[_POS, 0]) + self._params.b_s  # eq. (13)
        self._kf.predict(F=transition_matrix(dt), Q=process_noise(dt, zeta))  # eq. (10a)
        self._kf.update(m.reshape(_DIM_Z, 1))  # eq. (10b)
        self.t_last = t_meas
        return True

    def predict_to(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(C_t_C*,KF, C_v_C*,KF) at time ``t``: A(t - t_last) xi, the filter is unchanged.

        The horizon is capped at ``reset_timeout_s`` (a target unseen for longer is lost and
        its extrapolation meaningless; the next measurement restarts the filter).
        """
        prediction = predict(self.model(), t)
        if prediction is None:
            raise RuntimeError("ConstantAccelerationPredictor.predict_to before any measurement")
        return np.array(prediction[0]), np.array(prediction[1])

    def model(self) -> list[float]:
        """What a consumer needs to evaluate the prediction at any time (:func:`predict`):
        [xi (9), t_last, horizon cap] (``MODEL_SIZE`` floats); t_last NaN before the first
        measurement."""
        t_last = self.t_last if self.initialized else math.nan
        return [*self._kf.x[:, 0].tolist(), t_last, self._params.reset_timeout_s]

    def to_vector(self) -> np.ndarray:
        """[xi (9), P (81, row-major), t_last, initialized, 3 counters]."""
        return np.concatenate(
            [
                self._kf.x[:, 0],
                self._kf.P.ravel(),
                [
                    self.t_last,
                    float(self.initialized),
                    self.num_rejected_nan,
                    self.num_rejected_time,
                    self.num_resets,
                ],
            ]
        )

    def load_vector(self, vector: ArrayLike) -> None:
        """Restores the state written by :meth:`to_vector`."""
        v = np.asarray(vector, dtype=float)
        if v.shape != (self.STATE_SIZE,):
            raise ValueError(f"predictor state must have {self.STATE_SIZE} entries, got {v.shape}")
        n = _DIM_X * _DIM_X
        self._kf.x = v[:_DIM_X].reshape(_DIM_X, 1).copy()
        self._kf.P = v[_DIM_X : _DIM_X + n].reshape(_DIM_X, _DIM_X).copy()
        tail = v[_DIM_X + n :]
        self.t_last = float(tail[0])
        self.initialized = bool(tail[1])
        self.num_rejected_nan, self.num_rejected_time, self.num_resets = (int(c) for c in tail[2:])
