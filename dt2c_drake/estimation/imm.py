"""Interacting multiple models of the target vehicle's planar motion on the ground (IPVS),
in the frame {O} of the robot's odometry, its estimate of {W}.

The paper's predictor (:mod:`dt2c_drake.estimation.kalman`) models C_t_C* in the moving camera
frame, so the robot's own motion and the target's turns both enter it as acceleration. IPVS
models what moves: the vehicle, on the ground, with a heading, a speed and a turn rate. The state is

    x = [x, y, psi, v, omega]

of the vehicle's frame {V}: its position on the ground, heading (unwrapped), speed along
the heading (negative when it backs up) and turn rate. Two models share it:

- CV, constant velocity: straight along psi at speed v, omega = 0;
- CT, coordinated turn (constant speed and turn rate), an EKF about its nonlinear step.

filterpy's :class:`~filterpy.kalman.IMMEstimator` mixes them (Blom and Bar-Shalom's IMM):
the mode probabilities follow the models' likelihoods, the switching matrix comes from the
mean sojourn times in each mode. The measurement z = [x, y, psi] of {V} is the board's pose
X_OT (the detector's X_CT put in {O} through the robot's odometry) times the vehicle's known
X_TV (:func:`~dt2c_drake.models.vehicle_measurement`); its noise grows with the distance to
the board.

Core: :class:`PlanarTargetImm` (numpy + filterpy). The control-rate path evaluates a
filter's :meth:`~PlanarTargetImm.model` at any time with :func:`predict_vehicle` and turns
the vehicle's state into the goal {C*} with :func:`frame_on_vehicle`.
"""

import math
import sys
from collections.abc import Callable, Sequence

import numpy as np
from filterpy.kalman import IMMEstimator, KalmanFilter
from numpy.typing import ArrayLike

from dt2c_drake.floatmath import Rows3, Vec3
from dt2c_drake.params import IpvsParams, paper_params

_DIM_X, _DIM_Z = 5, 3
_H = np.eye(_DIM_Z, _DIM_X)  # z = [x, y, psi]
# CV's turn rate is 0 by its model; this variance only keeps P positive definite.
_CV_OMEGA_VARIANCE = 1e-8
# Below this |b| sinc'(b) is evaluated by its series (-b/3 + b^3/30).
_SMALL_ANGLE = 1e-4


def _sinc(b: float) -> float:
    """sin(b) / b (1 at 0)."""
    return math.sin(b) / b if abs(b) > _SMALL_ANGLE else 1.0 - b * b / 6.0


def _sinc_prime(b: float) -> float:
    """d/db sin(b) / b."""
    if abs(b) > _SMALL_ANGLE:
        return (b * math.cos(b) - math.sin(b)) / (b * b)
    return -b / 3.0 + b**3 / 30.0


def ct_step(x: Sequence[float], T: float) -> list[float]:
    """The coordinated turn over T: with a = omega T, the chord of the arc is
    v T sinc(a / 2) along psi + a / 2 (the exact arc, also for omega -> 0: no branch)."""
    px, py, psi, v, omega = x
    half = 0.5 * omega * T
    chord = v * T * _sinc(half)
    mid = psi + half
    return [px + chord * math.cos(mid), py + chord * math.sin(mid), psi + omega * T, v, omega]


def ct_jacobian(x: Sequence[float], T: float) -> np.ndarray:
    """d ct_step / dx (5 x 5)."""
    _, _, psi, v, omega = x
    half = 0.5 * omega * T
    S, dS = _sinc(half), _sinc_prime(half)
    c, s = math.cos(psi + half), math.sin(psi + half)
    F = np.eye(_DIM_X)
    F[0, 2:] = [-v * T * s * S, T * c * S, v * T * 0.5 * T * (c * dS - s * S)]
    F[1, 2:] = [v * T * c * S, T * s * S, v * T * 0.5 * T * (s * dS + c * S)]
    F[2, 4] = T
    return F


def cv_step(x: Sequence[float], T: float) -> list[float]:
    """Constant velocity over T: straight along psi, and the turn rate set to 0."""
    px, py, psi, v, _ = x
    return [px + v * T * math.cos(psi), py + v * T * math.sin(psi), psi, v, 0.0]


def cv_jacobian(x: Sequence[float], T: float) -> np.ndarray:
    """d cv_step / dx (5 x 5)."""
    _, _, psi, v, _ = x
    c, s = math.cos(psi), math.sin(psi)
    F = np.eye(_DIM_X)
    F[0, 2:4] = [-v * T * s, T * c]
    F[1, 2:4] = [v * T * c, T * s]
    F[4, 4] = 0.0
    return F


def _acceleration_noise(psi: float, T: float, std: float) -> np.ndarray:
    """Piecewise-constant white longitudinal acceleration over T (Bar-Shalom's DWNA):
    G std^2 G^T, G = [T^2/2 cos psi, T^2/2 sin psi, 0, T, 0]."""
    G = np.array([0.5 * T * T * math.cos(psi), 0.5 * T * T * math.sin(psi), 0.0, T, 0.0])
    return std * std * np.outer(G, G)


def _common_noise(psi: float, T: float, p: IpvsParams) -> np.ndarray:
    """Both models' Q: the longitudinal acceleration, and the odometry frame's drift, a
    velocity of the position in any direction; piecewise-constant white noise over T."""
    Q = _acceleration_noise(psi, T, p.acceleration_std)
    Q[0, 0] += (p.frame_drift_std * T) ** 2
    Q[1, 1] += (p.frame_drift_std * T) ** 2
    return Q


def cv_noise(x: Sequence[float], T: float, p: IpvsParams) -> np.ndarray:
    """CV's Q: the common noise and a heading rate, piecewise-constant white noise over T."""
    Q = _common_noise(x[2], T, p)
    Q[2, 2] += (p.cv_heading_rate_std * T) ** 2
    Q[4, 4] += _CV_OMEGA_VARIANCE
    return Q


def ct_noise(x: Sequence[float], T: float, p: IpvsParams) -> np.ndarray:
    """CT's Q: the common noise and the yaw acceleration (G = [0, 0, T^2/2, 0, T]),
    piecewise-constant white noise over T."""
    Q = _common_noise(x[2], T, p)
    G = np.array([0.0, 0.0, 0.5 * T * T, 0.0, T])
    return Q + p.ct_yaw_acceleration_std**2 * np.outer(G, G)


class _ModeFilter(KalmanFilter):
    """One mode of the IMM: filterpy's KalmanFilter with a nonlinear step and its Jacobian
    (an EKF; the measurement is linear, so the update is the KalmanFilter's). The step's T
    is set on ``T`` before the IMM predicts (IMMEstimator calls ``predict()`` without it)."""

    def __init__(self, step: Callable, jacobian: Callable, noise: Callable,
                 params: IpvsParams) -> None:
        super().__init__(dim_x=_DIM_X, dim_z=_DIM_Z)
        self.H = _H.copy()
        self.T = math.nan
        self._step, self._jacobian, self._noise, self._params = step, jacobian, noise, params

    def predict(self, u: None = None, B: None = None, F: None = None, Q: None = None) -> None:
        x = self.x[:, 0].tolist()
        F = self._jacobian(x, self.T)
        self.x = np.array(self._step(x, self.T)).reshape(_DIM_X, 1)
        self.P = F @ self.P @ F.T + self._noise(x, self.T, self._params)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()

    @property
    def likelihood(self) -> float:
        """N(y; 0, S) of the last update's innovation, what the IMM weighs the modes by,
        computed directly (filterpy's goes through scipy's multivariate_normal, whose
        per-call checks outweigh a 3 x 3 density); floored at the smallest float as
        filterpy's is."""
        y = self.y[:, 0]
        d2 = y @ np.linalg.solve(self.S, y)
        value = math.exp(-0.5 * d2) / math.sqrt((2.0 * math.pi) ** _DIM_Z
                                                * np.linalg.det(self.S))
        return max(value, sys.float_info.min)


def switching_matrix(frame_period_s: float, sojourn_s: Sequence[float]) -> np.ndarray:
    """The IMM's Markov matrix for one frame period: leave mode i with probability
    1 - exp(-period / sojourn_i)."""
    leave = [1.0 - math.exp(-frame_period_s / s) for s in sojourn_s]
    return np.array([[1.0 - leave[0], leave[0]], [leave[1], 1.0 - leave[1]]])


def wrap_angle(a: float) -> float:
    """a in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class PlanarTargetImm:
    """The IMM of CV and CT on [x, y, psi, v, omega] of the vehicle (module docstring).

    * The IMM predicts over the actual time T between two accepted measurements (dropped
      frames and irregular rates included); the switching matrix is for the camera's frame
      period.
    * Measurement noise: std ``position_std_base_m + position_std_per_m d`` on x and y,
      ``heading_std_base_rad + heading_std_per_m d`` on psi, d the camera-to-board distance.
      The measured psi is unwrapped to the estimate's.
    * Gating: a measurement whose innovation (against the mixed prior) has a squared
      Mahalanobis distance above ``gate_chi2`` is rejected (the filter is untouched,
      ``num_gated``); after ``gate_max_rejections`` in a row the next one restarts it.
    * Initialisation on the first accepted measurement: [z, 0, 0], covariance from the
      measurement's noise and ``p0_speed_std``, ``p0_turn_rate_std``; equal mode
      probabilities. The height of {V} (flat ground) is the mean of the measured heights,
      the first ``z_window`` equally weighted, then a moving exponential mean of that
      window.
    * Rejected as by the paper's filter: non-finite input (``num_rejected_nan``), a time not
      after the last (``num_rejected_time``); a gap over ``reset_timeout_s`` restarts the
      filter (``num_resets``), and it also caps the prediction's horizon.

    The whole state is exported by :meth:`to_vector` / restored by :meth:`load_vector`
    (``STATE_SIZE`` floats), so that a Drake context can own it.
    """

    # [x (5), P (25)] per mode, mu (2), height mean and count, t_last, initialized,
    # 5 counters.
    STATE_SIZE = 2 * (_DIM_X + _DIM_X * _DIM_X) + 2 + 2 + 2 + 5
    MODEL_SIZE = _DIM_X + 4  # model(): [x (5), height, t_last, horizon cap, mu_ct]

    def __init__(self, frame_period_s: float, params: IpvsParams | None = None,
                 reset_timeout_s: float | None = None) -> None:
        self._params = p = params or paper_params().ipvs
        self._reset_timeout_s = (paper_params().kalman.reset_timeout_s
                                 if reset_timeout_s is None else reset_timeout_s)
        self._filters = [_ModeFilter(cv_step, cv_jacobian, cv_noise, p),
                         _ModeFilter(ct_step, ct_jacobian, ct_noise, p)]
        self._M = switching_matrix(frame_period_s, p.sojourn_s)
        self._imm = IMMEstimator(self._filters, [0.5, 0.5], self._M)
        self.height, self._height_count = math.nan, 0
        self.t_last = math.nan
        self.initialized = False
        self.num_rejected_nan = self.num_rejected_time = self.num_resets = 0
        self.num_gated = self._gated_in_row = 0

    @property
    def x(self) -> np.ndarray:
        """The mixed estimate [x, y, psi, v, omega] (a copy)."""
        return self._imm.x[:, 0].copy()

    @property
    def P(self) -> np.ndarray:
        return self._imm.P.copy()

    @property
    def mu(self) -> np.ndarray:
        """The mode probabilities [CV, CT] (a copy)."""
        return self._imm.mu.copy()

    def measurement_noise(self, distance_m: float) -> np.ndarray:
        """R (3 x 3) for a board ``distance_m`` from the camera."""
        p = self._params
        s_p = p.position_std_base_m + p.position_std_per_m * distance_m
        s_psi = p.heading_std_base_rad + p.heading_std_per_m * distance_m
        return np.diag([s_p * s_p, s_p * s_p, s_psi * s_psi])

    def _start(self, t_meas: float, z: np.ndarray, height: float, R: np.ndarray) -> None:
        p = self._params
        P0 = np.zeros((_DIM_X, _DIM_X))
        P0[:3, :3] = R
        P0[3, 3], P0[4, 4] = p.p0_speed_std**2, p.p0_turn_rate_std**2
        for f in self._filters:
            f.x = np.array([*z, 0.0, 0.0]).reshape(_DIM_X, 1)
            f.P = P0.copy()
        self._imm = IMMEstimator(self._filters, [0.5, 0.5], self._M)
        self.height, self._height_count = height, 1
        self.t_last = t_meas
        self.initialized = True
        self._gated_in_row = 0

    def update(self, t_meas: float, z: ArrayLike, height: float, distance_m: float) -> bool:
        """Fuses z = [x, y, psi] of {V} (and its height) measured at ``t_meas`` from a board
        ``distance_m`` away; False if it was rejected."""
        z = np.asarray(z, dtype=float).reshape(_DIM_Z)
        if not (np.all(np.isfinite(z)) and math.isfinite(t_meas) and math.isfinite(height)
                and math.isfinite(distance_m)):
            self.num_rejected_nan += 1
            return False
        R = self.measurement_noise(distance_m)
        if not self.initialized or self._gated_in_row >= self._params.gate_max_rejections:
            if self.initialized:
                self.num_resets += 1
            self._start(t_meas, z, height, R)
            return True
        T = t_meas - self.t_last
        if T <= 0.0:
            self.num_rejected_time += 1
            return False
        if self._reset_timeout_s < T:
            self.num_resets += 1
            self._start(t_meas, z, height, R)
            return True
        before = self.to_vector()
        for f in self._filters:
            f.T, f.R = T, R
        self._imm.predict()
        z[2] = self._imm.x[2, 0] + wrap_angle(z[2] - self._imm.x[2, 0])
        innovation = z - self._imm.x[:_DIM_Z, 0]
        S = self._imm.P[:_DIM_Z, :_DIM_Z] + R
        if innovation @ np.linalg.solve(S, innovation) > self._params.gate_chi2:
            gated_in_row = self._gated_in_row + 1
            self.load_vector(before)
            self.num_gated += 1
            self._gated_in_row = gated_in_row
            return False
        self._imm.update(z.reshape(_DIM_Z, 1))
        n = min(self._height_count + 1, self._params.z_window)
        self.height += (height - self.height) / n
        self._height_count = n
        self.t_last = t_meas
        self._gated_in_row = 0
        return True

    def model(self) -> list[float]:
        """What a consumer needs to evaluate the prediction at any time
        (:func:`predict_vehicle`): [x (5), height, t_last, horizon cap, mu_ct]
        (``MODEL_SIZE`` floats); t_last NaN before the first measurement."""
        t_last = self.t_last if self.initialized else math.nan
        return [*self._imm.x[:, 0].tolist(), self.height, t_last, self._reset_timeout_s,
                float(self._imm.mu[1])]

    def to_vector(self) -> np.ndarray:
        return np.concatenate([
            *(np.concatenate([f.x[:, 0], f.P.ravel()]) for f in self._filters),
            self._imm.mu,
            [self.height, self._height_count, self.t_last, float(self.initialized),
             self.num_rejected_nan, self.num_rejected_time, self.num_resets, self.num_gated,
             self._gated_in_row]])

    def load_vector(self, vector: ArrayLike) -> None:
        v = np.asarray(vector, dtype=float)
        if v.shape != (self.STATE_SIZE,):
            raise ValueError(f"IMM state must have {self.STATE_SIZE} entries, got {v.shape}")
        size = _DIM_X + _DIM_X * _DIM_X
        for i, f in enumerate(self._filters):
            block = v[i * size:(i + 1) * size]
            f.x = block[:_DIM_X].reshape(_DIM_X, 1).copy()
            f.P = block[_DIM_X:].reshape(_DIM_X, _DIM_X).copy()
        mu, tail = v[2 * size:2 * size + 2], v[2 * size + 2:]
        self._imm = IMMEstimator(self._filters, mu, self._M)  # mixes from the filters
        self.height, self._height_count, self.t_last = float(tail[0]), int(tail[1]), float(tail[2])
        self.initialized = bool(tail[3])
        (self.num_rejected_nan, self.num_rejected_time, self.num_resets, self.num_gated,
         self._gated_in_row) = (int(c) for c in tail[4:])


def predict_vehicle(model: Sequence[float], t: float) -> list[float] | None:
    """[x, y, psi, v, omega, height] of the vehicle at time ``t`` from a
    :meth:`PlanarTargetImm.model`: the mixed estimate carried by the coordinated turn (CV's
    share of the mix has already pulled omega toward 0) over t - t_last, capped at the
    horizon (floats: the control-rate path); None before the first measurement."""
    *x, height, t_last, horizon, _ = model
    if t_last != t_last:
        return None
    return [*ct_step(x, min(t - t_last, horizon)), height]


def frame_on_vehicle(vehicle: Sequence[float], R_VF: Rows3, p_VF: Vec3
                     ) -> tuple[Rows3, Vec3, Vec3]:
    """(R_WF as rows, p_WF, v_WF) of a frame {F} fixed on the vehicle at (``R_VF`` as rows,
    ``p_VF``) (the goal {C*}, the board {T}), X_WF = X_WV X_VF, for the vehicle's
    [x, y, psi, v, omega, height] (flat ground: {V} upright); v_WF = v_WV + omega z x
    (R_WV p_VF), the velocity of F's origin. Floats (the control-rate path)."""
    px, py, psi, v, omega, height = vehicle
    c, s = math.cos(psi), math.sin(psi)
    (a0, a1, a2), (b0, b1, b2), row_z = R_VF
    R_WF = ((c * a0 - s * b0, c * a1 - s * b1, c * a2 - s * b2),
            (s * a0 + c * b0, s * a1 + c * b1, s * a2 + c * b2), tuple(row_z))
    rx, ry = c * p_VF[0] - s * p_VF[1], s * p_VF[0] + c * p_VF[1]
    return (R_WF, (px + rx, py + ry, height + p_VF[2]),
            (v * c - omega * ry, v * s + omega * rx, 0.0))
