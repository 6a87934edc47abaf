"""The whole-body controller's LeafSystem: the QP of :mod:`dt2c_drake.control.wholebody` at
the control rate, and what it does once the target is lost (``loss_policy``).
"""

import logging
import math
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, DiscreteValues, EventStatus, LeafSystem

from dt2c_drake.control.detectability import DetectabilityLimits
from dt2c_drake.control.kinematics import RobotKinematics
from dt2c_drake.control.policies import ControllerName
from dt2c_drake.control.qp import N_X, QpSolution
from dt2c_drake.control.wholebody import STATUS_NONFINITE_INPUT, WholeBodyQp
from dt2c_drake.estimation.measurement import TargetMeasurementInputs
from dt2c_drake.models import Board, N, vehicle_in_board
from dt2c_drake.params import CollisionParams, PaperParams, paper_params

_log = logging.getLogger(__name__)


# What the controller does once the servo has lost the target (WholeBodyController): "stop",
# the paper's (Sec. VI-B: the servo outputs zero and the robot stops), "hold_fov", ours
# (the QP runs on with the servo's zero reference, DT²C's FoV term turning the camera toward
# the last pose seen, held in {W}), or "recover", ours: the servo coasts and searches
# (dt2c_drake.control.recovery) and the controller stops, as with "stop", once the servo
# gives up.
LOSS_POLICIES: tuple[str, ...] = ("stop", "hold_fov", "recover")


STATUS_STOPPED = -2  # qp_info status when the solver was not run (target lost, the robot stopped)
_SUCCEEDED = EventStatus.Succeeded()


# Layout of the "target" discrete state group: [known (0/1), X_WT[:3, :] row-major (12),
# its capture time (with the dampers; else the update's), the target's ground velocity in
# {W} along its heading (3, z = 0; with the dampers)].
_TARGET_KNOWN, _TARGET_POSE, _TARGET_TIME, _TARGET_VELOCITY = 0, slice(1, 13), 13, slice(14, 17)
_TARGET_SIZE = 17
_ZEROS_N = [0.0] * N
_ZEROS_6 = np.zeros(6)
_STOPPED_INFO = [0.0, 0.0, float(STATUS_STOPPED), 1.0]  # qp_info while stopped


def along_heading(v_WT: np.ndarray, R_WT: np.ndarray, x_T_V: np.ndarray) -> np.ndarray:
    """The target's ground velocity along its vehicle's heading (3, z = 0): ``v_WT``'s
    component along the vehicle's x axis {V}_x = R_WT ``x_T_V`` laid on the ground. A
    wheeled vehicle moves along its heading, forward or back; a velocity estimate's part
    across it is an error of the estimate."""
    h = R_WT @ x_T_V
    norm = math.hypot(h[0], h[1])
    if not norm > 0.0:  # a heading straight up: a broken estimate (the vehicle stays upright)
        return np.zeros(3)
    hx, hy = h[0] / norm, h[1] / norm
    speed = v_WT[0] * hx + v_WT[1] * hy
    return np.array([speed * hx, speed * hy, 0.0])


def carried_target(X_WT: np.ndarray, v_0: np.ndarray, since_s: float, horizon_s: float,
                   acceleration: float, moving_speed: float, top_speed: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The guard's worst case of a lost target (:class:`WholeBodyController`): its pose
    ``X_WT`` (4 x 4) when last measured, ``since_s`` ago, at ground velocity ``v_0`` (3),
    carried on for at most ``horizon_s`` and then held; a target faster than
    ``moving_speed`` keeps accelerating along its motion at ``acceleration`` up to
    ``top_speed``. Returns the carried X_WT and its velocity (zero once held)."""
    elapsed = min(since_s, horizon_s)
    speed_0 = math.hypot(v_0[0], v_0[1])
    travel, speed = speed_0 * elapsed, speed_0
    if speed_0 > moving_speed:  # accelerating, then at the top speed
        accelerating = min(elapsed, max(top_speed - speed_0, 0.0) / acceleration)
        speed = speed_0 + acceleration * accelerating
        travel += acceleration * accelerating * (elapsed - 0.5 * accelerating)
    X = X_WT.copy()
    if not speed_0 > 0.0:
        return X, np.zeros(3)
    X[:3, 3] += (travel / speed_0) * v_0
    return X, ((speed / speed_0) * v_0 if since_s < horizon_s else np.zeros(3))


class WholeBodyController(LeafSystem):
    """DT²C, HMC or vDT²C at ``rate_hz`` as a periodic discrete update (default: the paper's
    QP rate).

    Inputs: ``kinematics`` (the robot's at this instant,
    :class:`~dt2c_drake.control.kinematics.ControllerKinematics`), ``B_v_E`` (6), ``goal`` (X_CT's
    X_CC*, :class:`~dt2c_drake.estimation.measurement.GoalMeasurement`), ``X_CT``
    (AbstractValue RigidTransform, the target pose estimate),
    ``valid`` (1; > 0.5: X_CT is a current estimate), ``tracking`` (1; > 0.5: B_v_E is the
    servo's command from a live measurement, :class:`~dt2c_drake.control.pbvs.AdaptivePbvs`).
    Outputs (state reads): ``velocity_command`` (9) = [v_x^B, v_y^B, yaw rate, arm rates],
    always within the bounds kappa (clipped after the solve as a guarantee);
    ``failures`` (1): the number of steps whose solve failed or whose input was not finite
    (the command is then zero; the first one is logged); ``qp_info`` (4) = [iterations,
    solve time (us, wall clock), status (ProxQP's QPSolverOutput value; -1: non-finite input;
    -2: not solved, the target lost under "stop" or "recover"), reference scale (1: B_v_E as
    given; < 1: scaled to be reachable, see ``WholeBodyQp.reference_factor``)], [0, 0, 0, 1]
    before the first update; ``command_time`` (1): the time at which ``velocity_command`` was
    computed (set at every update; the robot's watchdog,
    :func:`dt2c_drake.sim.plant.command_watchdog`, stops the robot when it grows old).

    ``loss_policy`` (:data:`LOSS_POLICIES`): with "stop" the command is zero while
    ``tracking`` is 0 (the target lost, or not yet seen), unless the collision dampers are on
    and one of them acts (the guard): the vehicle, carried on from its last estimated pose
    (from the frame's capture time: input ``measurement_time``, declared with the dampers)
    for ``collision.guard_horizon_s`` and then held, is kept off by the QP with a zero
    reference, so that a stopped robot still gives way to a target that drives into it. The
    carry is the worst case the robot can still give way to (:func:`carried_target`): from
    its last estimated velocity along its heading (:func:`along_heading`), a vehicle that was
    moving (faster than ``ipvs.frame_drift_std``) keeps accelerating along its motion at
    ``ipvs.acceleration_std`` up to the base's top speed (kappa); one at rest stays at rest.
    With "hold_fov" (and while "recover" coasts and searches) the QP runs on: the last valid
    target pose is held in {W} (a discrete state group) and, while ``valid`` is 0, seen
    from the current camera pose (a stale camera-frame estimate would keep the FoV term
    turning the camera after the target); the collision dampers take the guard's carried
    pose instead. A target never seen: see the module docstring. ``reference_scaling`` and
    ``hmc_form``: :class:`WholeBodyQp`.
    The ProxQP solvers' warm starts are the one memory outside the context (they change the
    iterations, not the solution beyond the solver's tolerance).

    ``stalls``: intervals (t_start_s, duration_s) in which the controller's process is
    stalled, for fault tests: an update at a time in [t_start, t_start + duration) changes
    nothing (every output held), so no new command is sent.
    """

    def __init__(self, controller: ControllerName = "dt2c", rate_hz: float | None = None,
                 params: PaperParams | None = None, loss_policy: str = "stop",
                 reference_scaling: str = "exact", hmc_form: str = "paper",
                 kinematics: RobotKinematics | None = None,
                 X_TCstar: np.ndarray | None = None,
                 limits: DetectabilityLimits | None = None,
                 collision: CollisionParams | None = None, board: Board = None,
                 move_base: bool = True, stalls: Sequence[tuple[float, float]] = ()) -> None:
        """``kinematics``, ``X_TCstar``, ``limits`` (vDT²C's), ``collision`` (the collision
        dampers), ``board`` and ``move_base``: see :class:`WholeBodyQp`."""
        super().__init__()
        P = params or paper_params()
        rate_hz = P.experiments.qp_rate_hz if rate_hz is None else rate_hz
        if not rate_hz > 0.0:
            raise ValueError(f"WholeBodyController: rate_hz must be > 0, got {rate_hz}")
        if loss_policy not in LOSS_POLICIES:
            raise ValueError(f"WholeBodyController: loss_policy must be one of "
                             f"{LOSS_POLICIES}, got {loss_policy!r}")
        self._stop_when_lost = loss_policy in ("stop", "recover")
        if any(not duration >= 0.0 for _, duration in stalls):
            raise ValueError(f"WholeBodyController: stall durations must be >= 0, got {stalls}")
        self._stalls = tuple((float(start), float(start + duration)) for start, duration in stalls)
        self._qp = WholeBodyQp(controller, P, reference_scaling, hmc_form, kinematics, X_TCstar,
                               limits, collision, board, move_base)
        self._command_lower = self._qp.policy.x_lower[:N]
        self._command_upper = self._qp.policy.x_upper[:N]
        self._logged = False
        self._kinematics = self.DeclareAbstractInputPort("kinematics", AbstractValue.Make(None))
        self._B_v_E = self.DeclareVectorInputPort("B_v_E", 6)
        self._measurement = TargetMeasurementInputs(self, with_time=collision is not None,
                                                    with_X_CT=True)
        self._tracking = self.DeclareVectorInputPort("tracking", 1)
        self._v_WT = (self.DeclareVectorInputPort("v_WT", 3) if collision is not None
                      else None)
        self._command = self.DeclareDiscreteState(N)
        self._failures = self.DeclareDiscreteState(1)
        self._info = self.DeclareDiscreteState([0.0, 0.0, 0.0, 1.0])  # nothing scaled yet
        self._target = self.DeclareDiscreteState(_TARGET_SIZE)
        self._time = self.DeclareDiscreteState(1)
        self._target_memory = np.zeros(_TARGET_SIZE)  # a known target's value of that group
        self._target_memory[_TARGET_KNOWN] = 1.0
        self._X_WT_rows = self._target_memory[_TARGET_POSE].reshape(3, 4)
        self._guard_horizon_s = collision.guard_horizon_s if collision is not None else None
        # The guard's worst case (class docstring): the vehicle's acceleration (the IMM's
        # scale), from a speed that is motion rather than the odometry's drift, up to the
        # base's top speed.
        self._guard_acceleration = P.ipvs.acceleration_std
        self._guard_moving_speed = P.ipvs.frame_drift_std
        self._guard_top_speed = float(self._command_upper[0])
        self._x_T_V = vehicle_in_board()[:3, 0]  # the vehicle's heading axis in {T}
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self._velocity_command = self.DeclareStateOutputPort("velocity_command", self._command)
        self._failures_out = self.DeclareStateOutputPort("failures", self._failures)
        self._qp_info = self.DeclareStateOutputPort("qp_info", self._info)
        self._command_time = self.DeclareStateOutputPort("command_time", self._time)

    @property
    def controller(self) -> str:
        return self._qp.policy.name

    def _update(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        t = context.get_time()
        if self._stalls and any(start <= t < end for start, end in self._stalls):
            return _SUCCEEDED  # stalled: the state (every output) held
        discrete_state.get_mutable_vector(self._time).SetAtIndex(0, t)
        # The update starts from the context's values: the memory is there.
        memory = discrete_state.get_value(self._target)
        lost = self._stop_when_lost and not self._tracking.Eval(context)[0] > 0.5
        if lost and (self._guard_horizon_s is None or not memory[_TARGET_KNOWN] > 0.5):
            return self._stop(discrete_state)
        kin = self._kinematics.Eval(context)
        X_CT = X_WT = X_WT_obstacle = goal = None
        v_WT = None if self._v_WT is None else self._v_WT.Eval(context)
        B_v_E = _ZEROS_6 if lost else self._B_v_E.Eval(context)
        q = None if kin is None else kin.q
        if lost:
            X_WT, v_WT = self._guarded_target(memory, t, q)
        elif self._measurement.is_valid(context):
            X_CT = self._measurement.X_CT.Eval(context).GetAsMatrix4()
            goal = self._measurement.goal_of(context)
        elif memory[_TARGET_KNOWN] > 0.5:  # held for the FoV term; carried for the dampers
            X_WT = np.eye(4)
            X_WT[:3] = memory[_TARGET_POSE].reshape(3, 4)
            if self._guard_horizon_s is not None:
                X_WT_obstacle, v_WT = self._guarded_target(memory, t, q)
        if kin is None:  # a non-finite robot state
            solution = QpSolution(np.zeros(N_X), False, STATUS_NONFINITE_INPUT, 0, 0.0)
        else:
            solution = self._qp.step(q, B_v_E, X_CT, X_WT, kin, goal, v_WT, X_WT_obstacle)
        if lost and solution.ok and not self._qp.collision_rows_active:
            return self._stop(discrete_state)  # no damper acts: the paper's stop
        discrete_state.set_value(self._command, np.minimum(  # np.clip, without its wrapper
            np.maximum(solution.qdot, self._command_lower), self._command_upper))
        discrete_state.set_value(self._info, [
            solution.iterations, solution.solve_us, solution.status, solution.reference_scale])
        if solution.ok:
            if X_CT is not None:
                np.matmul(solution.X_WC[:3], X_CT, out=self._X_WT_rows)  # X_WT[:3]
                captured = (t if self._measurement.measurement_time is None
                            else self._measurement.measurement_time.Eval(context)[0])
                self._target_memory[_TARGET_TIME] = captured if math.isfinite(captured) else t
                if v_WT is not None:
                    self._target_memory[_TARGET_VELOCITY] = along_heading(
                        v_WT, self._X_WT_rows[:, :3], self._x_T_V)
                discrete_state.set_value(self._target, self._target_memory)
        else:
            failures = discrete_state.get_mutable_vector(self._failures)
            failures.SetAtIndex(0, failures.GetAtIndex(0) + 1.0)
            if not self._logged:
                self._logged = True
                what = ("a non-finite input" if solution.status == STATUS_NONFINITE_INPUT
                        else f"ProxQP status {solution.status}")
                _log.warning("WholeBodyController (%s) at t = %.3f s: %s; commanding zero "
                             "(further failures are counted in the 'failures' output, not "
                             "logged)", self.controller, t, what)
        return _SUCCEEDED

    def _stop(self, discrete_state: DiscreteValues) -> EventStatus:
        """The zero command of a lost target, the solver not run (or its result not used)."""
        discrete_state.set_value(self._command, _ZEROS_N)
        discrete_state.set_value(self._info, _STOPPED_INFO)
        return _SUCCEEDED

    def _guarded_target(self, memory: np.ndarray, t: float, q: np.ndarray | None
                        ) -> tuple[np.ndarray, np.ndarray]:
        """The guard's target (:func:`carried_target`) from the remembered one, cut back off
        the robot at ``q`` (:meth:`WholeBodyQp.carried_off_robot`; None: not cut)."""
        X_WT = np.eye(4)
        X_WT[:3] = memory[_TARGET_POSE].reshape(3, 4)
        v_0 = memory[_TARGET_VELOCITY]
        X, v = carried_target(X_WT, v_0, t - memory[_TARGET_TIME], self._guard_horizon_s,
                              self._guard_acceleration, self._guard_moving_speed,
                              self._guard_top_speed)
        speed_0 = math.hypot(v_0[0], v_0[1])
        if q is not None and speed_0 > 0.0:
            travel = math.dist(X[:3, 3], X_WT[:3, 3])
            X = self._qp.carried_off_robot(q, X, v_0 / speed_0, travel)
        return X, v
