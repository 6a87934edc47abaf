"""Adaptive(-Predictive) PBVS: the camera velocity law (14a)-(14b) and its LeafSystem (Sec. V).

Core (numpy): :func:`pbvs_law` gives the camera twist ``C_V_C = [C_v_C, C_omega_C]`` and the
gains used; :func:`camera_to_flange_in_base` turns it into the reference ``B_V_E =
[B_v_E, B_omega_E]`` of constraint (1b), from ``B_R_C``, ``C_t_E`` and ``C_v_C_hat`` of the
robot's kinematics (:class:`~dt2c_drake.control.kinematics.ControllerKinematics`).

Three modes: the paper's (Sec. VI) ``"apvs"`` uses the Kalman prediction (C_t_C*,KF,
C_v_C*,KF) with the k_fl feedforward; ``"avs"`` uses the latest measured C_t_C* and no
feedforward. Ours, ``"ipvs"``: the same law on the goal predicted from the IMM of the target
vehicle's motion in the odometry's frame (:mod:`dt2c_drake.estimation.imm`): position,
rotation and feedforward velocity of {C*} predicted now, seen from the camera.
"""

import dataclasses
import logging
import math
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from dt2c_drake.control import gains
from dt2c_drake.control.kinematics import KinematicsResult
from dt2c_drake.control.recovery import LossPhase, loss_phase, predicted_position, search_twist
from dt2c_drake.estimation.imm import PlanarTargetImm, frame_on_vehicle
from dt2c_drake.estimation.kalman import ConstantAccelerationPredictor, predict
from dt2c_drake.estimation.measurement import TargetMeasurementInputs
from dt2c_drake.estimation.world_predictor import vehicle_in_world
from dt2c_drake.floatmath import Rows3, Vec3, all_finite, axis_angle, mat_vec
from dt2c_drake.models import Board, on_vehicle
from dt2c_drake.params import PbvsParams, RecoveryParams, paper_params

_log = logging.getLogger(__name__)

SERVOS = ("avs", "apvs", "ipvs")  # the paper's AVS and APVS (Sec. VI), and ours
PAPER_SERVOS = SERVOS[:2]  # Table IV's
PREDICTIVE_SERVOS = ("apvs", "ipvs")  # with a predictor (and a feedforward)


@dataclasses.dataclass(slots=True)
class PbvsCommand:
    """The camera twist of eqs. (14a)-(14b), in {C}, and the gains that produced it."""

    C_v_C: Vec3  # m/s
    C_omega_C: Vec3  # rad/s
    k_l: float
    k_fl: float
    k_o: float


def pbvs_law(
    C_t_Cstar: Sequence[float],
    theta: float,
    u: Sequence[float],
    C_v_Cstar_ff: Sequence[float] | None = None,
    params: PbvsParams | None = None,
) -> PbvsCommand:
    """The Adaptive(-Predictive) PBVS law, eqs. (14a)-(14b).

        C_v_C     = k_l C_t_C* + k_fl C_v_C*,FF                         (14a)
        C_omega_C = -k_o theta u                                        (14b)

    with C_v_C*,FF = C_v_C*,KF + C_v_C_hat in APVS (:func:`apvs_feedforward`).
    ``C_t_Cstar`` is the position of {C*}'s origin in {C} (C_t_C*,KF in APVS, the measured
    C_t_C* in AVS); (``theta``, ``u``) is the axis-angle of C*_R_C, theta in [0, pi] (the
    printed C_R_C is a typo: paper_parameters.yaml, pbvs.readings.axis_angle). The axis of a
    rotation is the same in both frames it relates (C*_R_C u = u), so "C_u_C" is u itself.

    Why it converges (static {C*}): d/dt C_t_C* = -C_v_C - C_omega_C x C_t_C*, and the
    cross term is orthogonal to C_t_C*, so d/dt ||C_t_C*||^2 = -2 k_l ||C_t_C*||^2; and
    d/dt C*_R_C = C*_R_C [C_omega_C]x = exp(theta [u]x) [-k_o theta u]x, i.e. the same axis
    with theta_dot = -k_o theta.

    Gains (Sec. V-A): k_l(||C_t_C*||), k_o(theta), and, with a feedforward
    (``C_v_Cstar_ff``, the velocity of {C*} expressed in {C}: APVS and IPVS),
    k_fl(||C_t_C*||, ||C_v_C*,FF||). In AVS the feedforward term is absent and k_fl is
    reported as 0. Vectors are three floats (arrays work too); the result's vectors are
    tuples of floats.
    """
    p = params or paper_params().pbvs
    tx, ty, tz = C_t_Cstar
    ux, uy, uz = u
    t = math.sqrt(tx * tx + ty * ty + tz * tz)
    k_l = gains.k_l(t, p.k_l)
    k_o = gains.k_o(theta, p.k_o)
    vx, vy, vz = k_l * tx, k_l * ty, k_l * tz  # (14a), feedback part
    k_fl = 0.0
    if C_v_Cstar_ff is not None:
        fx, fy, fz = C_v_Cstar_ff
        k_fl = gains.k_fl(t, math.sqrt(fx * fx + fy * fy + fz * fz), p.k_fl)
        vx, vy, vz = vx + k_fl * fx, vy + k_fl * fy, vz + k_fl * fz  # (14a), feedforward
    w = -k_o * theta  # (14b)
    return PbvsCommand((vx, vy, vz), (w * ux, w * uy, w * uz), k_l, k_fl, k_o)


def apvs_feedforward(C_v_Cstar_kf: Sequence[float], C_v_C_hat: Sequence[float]) -> Vec3:
    """APVS's C_v_C*,FF = C_v_C*,KF + C_v_C_hat (eq. 14a). C_v_C*,KF is the rate of C_t_C*
    seen from the moving camera, so adding the camera's own velocity gives (up to the
    omega x C_t_C* term, which the paper omits) the velocity of {C*} itself: the feedforward
    of a moving target."""
    (ax, ay, az), (bx, by, bz) = C_v_Cstar_kf, C_v_C_hat
    return (ax + bx, ay + by, az + bz)


def camera_to_flange_in_base(C_v_C: Sequence[float], C_omega_C: Sequence[float], B_R_C: Rows3,
                             C_t_E: Sequence[float]) -> list[float]:
    """B_V_E = [B_v_E, B_omega_E] (6) from the camera twist in {C} (end of Sec. V).

    {C} and {E} are fixed to the same body, so they share the angular velocity:
        B_omega_E = B_R_C C_omega_C.
    For two points of one rigid body, v_E = v_C + omega x p_CE, where p_CE is E's origin
    relative to C's origin; in {B}, p_CE = B_R_C C_t_E (C_t_E: E's origin in {C}). Hence
        B_v_E = B_R_C C_v_C + B_omega_E x (B_R_C C_t_E).
    (The paper prints "B_omega_E C_t_E": the cross product, with C_t_E rotated into {B}.)
    Floats in (``B_R_C`` as rows; arrays work too), a list of six floats out.
    """
    wx, wy, wz = mat_vec(B_R_C, C_omega_C)
    px, py, pz = mat_vec(B_R_C, C_t_E)
    vx, vy, vz = mat_vec(B_R_C, C_v_C)
    return [vx + (wy * pz - wz * py), vy + (wz * px - wx * pz), vz + (wx * py - wy * px),
            wx, wy, wz]


# Layout of the "memory" discrete state group of AdaptivePbvs.
# _MEASUREMENT: [t_last, C_t_C* (3), theta, u (3)] with (theta, u) the axis-angle of C*_R_C;
# with recovery, _P_WT and _V_WT: the target's position in {W} at the last measurement and
# its estimated velocity.
_T_LAST, _MEASUREMENT, _NUM_REJECTED = 0, slice(0, 8), 8
_P_WT, _V_WT, _MEMORY_SIZE = slice(9, 12), slice(12, 15), 15
_ZEROS_6, _ZEROS_3 = [0.0] * 6, [0.0] * 3


class AdaptivePbvs(LeafSystem):
    """The AVS / APVS reference generator at the control rate (Sec. V, Sec. VI).

    Inputs: ``kinematics`` (the robot's, :class:`~dt2c_drake.control.kinematics.
    ControllerKinematics`), ``goal`` (C_t_C* and C*_R_C of the measurement, from
    :class:`~dt2c_drake.estimation.measurement.GoalMeasurement`), ``valid`` (1),
    ``measurement_time`` (1)
    (:class:`~dt2c_drake.estimation.measurement.TargetMeasurementInputs`); in APVS mode also
    ``xi``, the Kalman predictor's model
    (:class:`~dt2c_drake.estimation.predictor.TargetPredictor`), evaluated at the current time for
    (C_t_C*,KF, C_v_C*,KF); in IPVS mode ``vehicle``, the IMM's model
    (:class:`~dt2c_drake.estimation.world_predictor.WorldTargetPredictor`), and ``x_OB`` (3),
    the base's odometric pose (:class:`~dt2c_drake.sim.odometry.Odometry`).
    Outputs (state reads): ``B_v_E`` (6) = [B_v_E, B_omega_E], ``gains`` (3) = [k_l, k_fl,
    k_o] used for it, ``tracking`` (1): 1.0 while ``B_v_E`` is a servo command from a live
    measurement, 0.0 while the outputs are zero because the target is lost (or not yet
    seen, or the predictor not ready, or an input was non-finite); ``phase`` (1): the
    :class:`~dt2c_drake.control.recovery.LossPhase` (0 lost, 1 tracking, 2 coasting, 3
    searching); ``v_WT`` (3): the target's velocity in {W} estimated at the last
    measurement (with ``target_motion`` or ``recovery``, APVS and IPVS; else zero).

    Every control period it remembers the latest valid measurement (C_t_C*, the axis-angle
    of C*_R_C and its measurement_time; a measurement is identified by its time, as in
    :class:`~dt2c_drake.estimation.predictor.TargetPredictor`: the goal is read only when the time
    is new or the last one was rejected). The target is lost, and both outputs are zero, if no valid
    measurement was ever seen or the latest is older than ``lost_timeout_s``. Otherwise:
    AVS applies :func:`pbvs_law` to the measured C_t_C*; APVS to C_t_C*,KF with the
    feedforward from C_v_C*,KF and C_v_C_hat (zero output until the predictor has fused a
    measurement: one control period after the first); the rotation is the measured one in
    both modes (the paper does not estimate it). IPVS applies it to the goal the IMM
    predicts now, put from the odometry's frame into {W} through the base's odometric and
    true poses now (the odometry's drift cancels), seen from the camera now: C_t_C*, C*_R_C
    and the feedforward C_v_C*,FF = C_R_W v_WC* (the velocity of {C*}'s origin, omega x r
    included). A non-finite input is ignored (zero output for that period if it is needed),
    counted, and logged once.

    With ``recovery`` (``loss_policy: recover``), a loss goes through the phases of
    :mod:`dt2c_drake.control.recovery` instead of stopping at once: coasting on the
    prediction (APVS, IPVS), then a search that turns the camera toward the target's predicted
    position; ``tracking`` stays 1 until the search ends. It then needs the ``X_CT`` input
    too (the target's position in {W} is remembered at every measurement).
    """

    def __init__(
        self,
        mode: str,
        control_rate_hz: float,
        C_t_E: Sequence[float],
        lost_timeout_s: float | None = None,
        params: PbvsParams | None = None,
        recovery: RecoveryParams | None = None,
        target_motion: bool = False,
        X_TCstar: np.ndarray | None = None,
        board: Board = None,
    ) -> None:
        """``C_t_E``: the flange's origin in {C} (``RobotKinematics.C_t_E``); ``X_TCstar``
        (4 x 4, IPVS only): the goal {C*} in {T}, on the vehicle as ``board`` puts the board
        (:data:`~dt2c_drake.models.Board`); ``recovery``:
        the phases of a loss (None: the paper's, a loss stops the servo); ``target_motion``:
        remember the target's position and velocity in {W} at every measurement (recovery
        does) and output the velocity (``v_WT``, for the collision dampers)."""
        super().__init__()
        if mode not in SERVOS:
            raise ValueError(f"AdaptivePbvs: mode must be one of {SERVOS}, got {mode!r}")
        if not control_rate_hz > 0.0:
            raise ValueError(f"AdaptivePbvs: control_rate_hz must be > 0, got {control_rate_hz}")
        self._mode = mode
        self._params = params or paper_params().pbvs
        self._lost_timeout_s = (
            self._params.lost_timeout_s if lost_timeout_s is None else lost_timeout_s
        )
        if not self._lost_timeout_s > 0.0:
            raise ValueError(f"AdaptivePbvs: lost_timeout_s must be > 0, got {lost_timeout_s}")
        x, y, z = (float(c) for c in C_t_E)
        self._C_t_E = (x, y, z)
        self._recovery = recovery
        coast_s = (recovery.coast_s if recovery is not None and mode in PREDICTIVE_SERVOS
                   else 0.0)
        self._prediction_horizon_s = self._lost_timeout_s + coast_s

        self._kinematics = self.DeclareAbstractInputPort("kinematics", AbstractValue.Make(None))
        self._remember = recovery is not None or target_motion
        self._measurement = TargetMeasurementInputs(self, with_X_CT=self._remember)
        if mode == "apvs":
            self._xi = self.DeclareVectorInputPort(
                "xi", ConstantAccelerationPredictor.MODEL_SIZE)
        if mode == "ipvs":
            if X_TCstar is None:
                raise ValueError("AdaptivePbvs: IPVS needs X_TCstar")
            # (R as rows, p) of the board and the goal on the vehicle
            self._X_VT = on_vehicle(np.eye(4), board)
            self._X_VCstar = on_vehicle(np.asarray(X_TCstar, dtype=float), board)
            self._vehicle = self.DeclareVectorInputPort("vehicle", PlanarTargetImm.MODEL_SIZE)
            self._x_OB = self.DeclareVectorInputPort("x_OB", 3)

        memory = np.zeros(_MEMORY_SIZE)
        memory[_T_LAST] = np.nan  # no valid measurement yet
        self._memory = self.DeclareDiscreteState(memory)
        self._B_v_E_state = self.DeclareDiscreteState(6)
        self._gains_state = self.DeclareDiscreteState(3)
        self._tracking_state = self.DeclareDiscreteState(1)
        self._phase_state = self.DeclareDiscreteState(1)
        self._v_WT_state = self.DeclareDiscreteState(3)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / control_rate_hz, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)  # CalcForcedDiscreteVariableUpdate
        self.DeclareStateOutputPort("B_v_E", self._B_v_E_state)
        self.DeclareStateOutputPort("gains", self._gains_state)
        self.DeclareStateOutputPort("tracking", self._tracking_state)
        self.DeclareStateOutputPort("phase", self._phase_state)
        self.DeclareStateOutputPort("v_WT", self._v_WT_state)
        self._warned = False

    def num_rejected(self, context: Context) -> int:
        """Control periods in which a needed input was non-finite."""
        return int(context.get_discrete_state(self._memory).get_value()[_NUM_REJECTED])

    def _reject(self, memory: np.ndarray, what: str, t: float) -> None:
        memory[_NUM_REJECTED] += 1
        if not self._warned:
            _log.warning("AdaptivePbvs: ignoring a non-finite %s at t=%g", what, t)
            self._warned = True

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        t = context.get_time()
        # The update starts from the context's values: change the memory in place.
        memory = discrete_state.get_mutable_value(self._memory)
        # memory[_T_LAST] is the last accepted measurement: a rejected one is read again
        # (and counted) while it stays on the inputs.
        t_meas = self._measurement.new_time(context, memory[_T_LAST])
        if t_meas is not None:
            C_t_Cstar, Cstar_R_C = self._measurement.goal_of(context)
            values = [t_meas, *C_t_Cstar, *Cstar_R_C[0], *Cstar_R_C[1], *Cstar_R_C[2]]
            if all_finite(values):
                theta, u = axis_angle(Cstar_R_C)  # of the rotation: per measurement
                memory[_MEASUREMENT] = [t_meas, *C_t_Cstar, theta, *u]
                if self._remember:
                    self._remember_target(context, discrete_state, memory, t)
            else:
                self._reject(memory, "measurement", t)
        B_V_E, used_gains = _ZEROS_6, _ZEROS_3
        phase = loss_phase(t - memory[_T_LAST], self._lost_timeout_s, self._recovery,
                           self._mode in PREDICTIVE_SERVOS)
        command = None
        if phase in (LossPhase.TRACKING, LossPhase.COASTING):
            command = self._command(context, memory, t)
        elif phase == LossPhase.SEARCHING:
            command = self._search(context, memory, t)
        if command is None:
            phase = LossPhase.LOST
        else:
            B_V_E, used_gains = command
        discrete_state.set_value(self._B_v_E_state, B_V_E)
        discrete_state.set_value(self._gains_state, used_gains)
        discrete_state.get_mutable_vector(self._tracking_state).SetAtIndex(
            0, 0.0 if phase == LossPhase.LOST else 1.0)
        discrete_state.get_mutable_vector(self._phase_state).SetAtIndex(0, float(phase))

    def _remember_target(self, context: Context, discrete_state: DiscreteValues,
                         memory: np.ndarray, t: float) -> None:
        """The target's position in {W} from the measurement on the inputs and the current
        camera pose, and its velocity from the prediction (APVS, IPVS; AVS: none)."""
        kinematics = self._kinematics.Eval(context)
        if kinematics is None:
            return
        R_WC = kinematics.X_WC[:3, :3]
        p_CT = self._measurement.X_CT.Eval(context).translation()
        p_WT = R_WC @ p_CT + kinematics.X_WC[:3, 3]
        v_WT = np.zeros(3)
        if self._mode == "apvs" and kinematics.C_v_C_hat is not None:
            prediction = predict(self._xi.Eval(context).tolist(), t)
            if prediction is not None:
                v_WT = R_WC @ (np.asarray(prediction[1]) + np.asarray(kinematics.C_v_C_hat))
        elif self._mode == "ipvs":
            vehicle = self._vehicle_now(context, kinematics, t)
            if vehicle is not None:
                v_WT = np.array(frame_on_vehicle(vehicle, *self._X_VT)[2])
        if np.all(np.isfinite(p_WT)) and np.all(np.isfinite(v_WT)):
            memory[_P_WT], memory[_V_WT] = p_WT, v_WT
            discrete_state.set_value(self._v_WT_state, v_WT)

    def _search(self, context: Context, memory: np.ndarray, t: float
                ) -> tuple[list[float], list[float]] | None:
        """The search's reference: the camera turning in place toward the target's
        predicted position (:func:`~dt2c_drake.control.recovery.search_twist`)."""
        kinematics = self._kinematics.Eval(context)
        if kinematics is None:
            self._reject(memory, "robot_state", t)
            return None
        p_WT = predicted_position(memory[_P_WT].tolist(), memory[_V_WT].tolist(),
                                  t - memory[_T_LAST], self._prediction_horizon_s)
        X_WC = kinematics.X_WC
        C_p_T = X_WC[:3, :3].T @ (np.asarray(p_WT) - X_WC[:3, 3])
        C_omega_C = search_twist(C_p_T.tolist(), self._params.k_o)
        return (camera_to_flange_in_base(_ZEROS_3, C_omega_C, kinematics.R_BC, self._C_t_E),
                _ZEROS_3)

    def _command(
        self, context: Context, memory: np.ndarray, t: float
    ) -> tuple[list[float], list[float]] | None:
        kinematics = self._kinematics.Eval(context)
        if kinematics is None:  # a non-finite robot state
            self._reject(memory, "robot_state", t)
            return None
        B_R_C, C_v_C_hat = kinematics.R_BC, kinematics.C_v_C_hat
        _, *C_t_Cstar, theta, u_x, u_y, u_z = memory[_MEASUREMENT].tolist()
        u = (u_x, u_y, u_z)
        if self._mode == "avs":
            command = pbvs_law(C_t_Cstar, theta, u, None, self._params)
        elif self._mode == "ipvs":
            goal = self._predicted_goal(context, kinematics, t)
            if goal is None:
                return None
            if not all_finite(goal[0]) or not all_finite(goal[3]):
                self._reject(memory, "IMM prediction", t)
                return None
            command = pbvs_law(*goal, self._params)
        else:
            prediction = predict(self._xi.Eval(context).tolist(), t)  # eq. (11)
            if prediction is None:  # the predictor has not fused a measurement yet
                return None
            C_t_Cstar_kf, C_v_Cstar_kf = prediction
            if not (all_finite(C_t_Cstar_kf) and all_finite(C_v_Cstar_kf)):
                self._reject(memory, "Kalman prediction", t)
                return None
            command = pbvs_law(C_t_Cstar_kf, theta, u,
                               apvs_feedforward(C_v_Cstar_kf, C_v_C_hat), self._params)
        return (camera_to_flange_in_base(command.C_v_C, command.C_omega_C, B_R_C, self._C_t_E),
                [command.k_l, command.k_fl, command.k_o])

    def _vehicle_now(self, context: Context, kinematics: KinematicsResult, t: float
                     ) -> list[float] | None:
        """The vehicle's [x, y, psi, v, omega, height] the IMM predicts now, put from the
        odometry's frame into {W} through the base's odometric and true poses now (the
        drift cancels; the robot's kinematics are in {W}); None before its first
        measurement."""
        return vehicle_in_world(self._vehicle.Eval(context).tolist(), t,
                                self._x_OB.Eval(context).tolist(), kinematics.q[:3].tolist())

    def _predicted_goal(self, context: Context, kinematics: KinematicsResult, t: float
                        ) -> tuple[Vec3, float, Vec3, Vec3] | None:
        """IPVS's (C_t_C*, theta, u, C_v_C*,FF) of the goal the IMM predicts now, seen from
        the camera now; None before the IMM's first measurement."""
        vehicle = self._vehicle_now(context, kinematics, t)
        if vehicle is None:
            return None
        R_WCstar, p_WCstar, v_WCstar = frame_on_vehicle(vehicle, *self._X_VCstar)
        X_WC = kinematics.X_WC
        R_WC, (x, y, z) = X_WC[:3, :3].tolist(), X_WC[:3, 3].tolist()
        R_CW = tuple(zip(*R_WC, strict=True))
        Cstar_R_C = [mat_vec(R_CW, column) for column in zip(*R_WCstar, strict=True)]
        theta, u = axis_angle(Cstar_R_C)  # rows of R_C*W R_WC: R_CW times C*'s axes
        C_t_Cstar = mat_vec(R_CW, (p_WCstar[0] - x, p_WCstar[1] - y, p_WCstar[2] - z))
        return C_t_Cstar, theta, u, mat_vec(R_CW, v_WCstar)
