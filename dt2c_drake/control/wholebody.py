"""Whole-body QP controllers: DT²C (Sec. IV, eqs. 1-7) and the HMC baseline, one ProxQP QP.

Core (numpy): :class:`WholeBodyQp` solves, every control step, on x = [qdot (9), delta (6)]

    min 1/2 x^T W x + c^T x                                                        (1a)
    s.t. [B_J_E I6] x = B_v_E                                                      (1b), (2)
         joint-limit velocity dampers on the arm joints                           (1c), (3)
         x_lower <= x <= x_upper                                                   (1d)

on a ProxQP dense solver set up once and warm-started every step (``update`` + ``solve``);
(1c) and (1d) are one box: each arm joint's damper bound, where active, narrows its velocity
bounds (the same feasible set as separate rows, and a QP with no general inequalities).
A reference the bounds cannot realise makes (1b)-(1d) infeasible
(e.g. ||B_v_E|| above about 2.2 m/s with DT²C's kappa): the reference is first scaled down,
its direction kept, by the largest factor the bounds allow, or until the slack alone could
realise it (ours; :meth:`WholeBodyQp.reference_factor`), so the QP always has a solution.
W and c come from a :class:`CostPolicy`: :func:`dt2c_policy` (eqs. 4, 5, 7 and the FoV
reference of Sec. IV-C), :func:`hmc_policy` (Haviland et al., RA-L 2022, as its paper or
its public code forms it) or :func:`vdt2c_policy` (DT²C's, ours: with the detectability
task of :mod:`dt2c_drake.control.detectability`, whose dampers are three inequality rows of
the QP and of the reference factor's linear program, and whose soft term adds to W and c;
a step those rows make infeasible is solved again without them, and counted).
The same structure for all, W = blockdiag(diag(lambda_q) + 2 h
J_w^T J_w, diag(lambda_delta)), c = [-J_m on the arm, -eps_gain theta_eps on the yaw joint,
-2 h J_w^T B_omega_E,FOV; 0], with J_w the angular rows of B_J_E and h = 0 for HMC.

qdot is [v_x^B, v_y^B, yaw rate, six arm rates]: the base-frame convention of
:mod:`dt2c_drake.control.kinematics`, which is what the plant's ``velocity_command`` takes.

Our readings and choices (paper_parameters.yaml, whole_body_qp.readings):
- (1c): the base rows of eq. (3) (b = M) are dropped: with the bounds (1d) they never act.
  Each arm joint's damper is NEO's, toward the nearer limit, active only within rho_i of it
  (upper: qdot_j <= eta (rho_j - rho_s) / (rho_i - rho_s); lower: -qdot_j <= the same), and
  narrows that joint's box (1d). A damper bound is clipped into the velocity bounds so that
  the QP stays feasible even beyond a limit.
- (7b): g(e_p) = max(M (1 - sigma(||e_p||)), g_floor) (the printed M sigma(-||e_p||) is ~0
  for every e_p); so W is positive definite: lambda_q > 0, lambda_delta > 0, J_w^T J_w >= 0.
- m_t = sqrt(det(J_T J_T^T)) (the paper prints the exponent -0.5).
- e_p = p_T - p_C and e_p* = p_C* - p_C, in {B}, from the estimate X_CT and X_TC*.
- A target never seen: the camera is taken to be at {C*} (X_CT = X_TC*^-1), so e_p* = 0
  (base weight w_b / mu: the base holds still), ||e_p|| = ||T_t_C*|| < d0 (the commanded
  rotation is followed) and a zero FoV reference (B_omega_E,FOV = 0).
- ProxQP settings (ours): eps_abs, an iteration cap, and a strict primal-infeasibility
  tolerance (with ProxQP's default 1e-4, about 1 in 4 warm-started steps it reported
  infeasible on our closed-loop benchmark were feasible, measured).

The HMC policy's "paper" form against the public code (examples/holistic_mm_omni.py of
robotics-toolbox-python), whose differences its "public_code" form takes on:
- e is the L1 norm of C_p_C*, the translation of the camera-to-goal transform ({C} is the
  end effector here, {C*} the goal; the public code uses its flange-to-goal transform).
- c uses the same translational manipulability gradient as DT²C (the paper's comparison;
  the public example takes the all-axes one).
- The alignment term is on the yaw joint, c[2] = -k_eps theta_eps (the omni example writes it
  to index 0, the x joint, a slip carried over from its non-holonomic example).
- No post-solve rescaling of qdot (the example scales it by 0.7/e or 1.4, which can break the
  bounds).
Both forms keep: the velocity bounds DT²C's kappa and the slack bounds +-slack_bound (the
example: its robot's limits), the paper's PBVS reference (the example: its ``p_servo``), the
base-frame Jacobian (the example's end-effector-frame one gives the same QP: the slack's
weights are isotropic and its bounds never act), and the dampers as for DT²C (the public
code has separate rows with +-inf when inactive).

LeafSystem: :class:`WholeBodyController`.
"""


import dataclasses
import math
import time

import numpy as np

from dt2c_drake.control.active_set_lp import COUNTS
from dt2c_drake.control.collision import CollisionModel, DistancePair, damper_rows
from dt2c_drake.control.detectability import (
    N_ROWS,
    Detectability,
    DetectabilityLimits,
    detectability,
    detectability_rows,
)
from dt2c_drake.control.kinematics import KinematicsResult, RobotKinematics
from dt2c_drake.control.policies import (
    ControllerName,
    CostWeights,
    TrackingErrors,
    fov_angular_velocity,
    make_policy,
)
from dt2c_drake.control.qp import (
    N_SLACK,
    N_X,
    SOLVED,
    FastestRate,
    LargestFeasibleScale,
    QpSolution,
    WarmStartedQp,
)
from dt2c_drake.estimation.measurement import Goal, measured_pose_error
from dt2c_drake.floatmath import all_finite, mat_vec, rigid_inverse
from dt2c_drake.models import N_BASE, Board, N
from dt2c_drake.params import CollisionParams, PaperParams, paper_params
from dt2c_drake.perception.config import vision_config

# How an unreachable reference is scaled (see WholeBodyQp.reference_factor): "exact", the
# largest factor the bounds allow; "slack_box", until the slack alone could realise it.
REFERENCE_SCALINGS: tuple[str, ...] = ("exact", "slack_box")


STATUS_NONFINITE_INPUT = -1  # qp_info status when the solver was not run (non-finite input)


class WholeBodyQp:
    """The whole-body QP of one controller (``policy``), on ProxQP dense solvers reused
    every step (``update`` + warm-started ``solve``; see :meth:`solve_built`).

    :meth:`step` = ``kinematics.compute`` + :meth:`build` + :meth:`reference_factor` (B_v_E
    scaled, its direction kept, where (1b)-(1d) cannot realise it) + :meth:`solve_built`
    (once more, the reference backed off, if that fails).
    The arrays of the last step's QP are kept: ``W``, ``c``, ``G``, ``b`` and the box
    ``x_lower``, ``x_upper``: ``policy.x_lower/upper`` with the active dampers (1c) folded in.
    ``reference_scaling`` (:data:`REFERENCE_SCALINGS`) and ``hmc_form`` (:data:`HMC_FORMS`):
    see :meth:`reference_factor` and :func:`hmc_policy`. With a detectability task (vDT²C)
    also its rows ``C`` (3 x 15) x <= ``u`` and the last step's angles ``detectability``;
    ``relaxed_steps`` counts the steps solved without the rows (they made the QP infeasible);
    ``collision_relaxed_steps`` those solved again with the closest collision damper alone
    (the collision dampers together made it infeasible: a vehicle closing in faster than the
    robot can give way along every pair).
    ``backoff_steps`` counts the steps whose solve failed and was tried once more with the
    reference backed off by ``scale_margin``: ProxQP can report a feasible reference
    infeasible where its feasible set is thin (a recorded case:
    ``tests/data/proxqp_false_infeasible.npz``, docs/vdt2c.md "Fallbacks").
    """

    def __init__(self, controller: ControllerName = "dt2c",
                 params: PaperParams | None = None, reference_scaling: str = "exact",
                 hmc_form: str = "paper", kinematics: RobotKinematics | None = None,
                 X_TCstar: np.ndarray | None = None,
                 limits: DetectabilityLimits | None = None,
                 collision: CollisionParams | None = None, board: Board = None,
                 move_base: bool = True) -> None:
        """``kinematics``: the robot's (shared with the system that evaluates it, see
        :meth:`step`; default: a new one); ``X_TCstar`` (4 x 4): the goal {C*} in {T}
        (default: ``params.frames.X_TCstar()``); ``limits``: the detector's, for vDT²C
        (default: the project's vision configuration's); ``collision``: NEO's collision
        dampers (:mod:`dt2c_drake.control.collision`; None: none, the paper's), against the
        vehicle with its board where ``board`` puts it (:data:`~dt2c_drake.models.Board`);
        ``move_base`` False: the base's three rates are bounded to zero in (1d), an arm-only
        controller (a base parked)."""
        P = params or paper_params()
        if reference_scaling not in REFERENCE_SCALINGS:
            raise ValueError(f"reference_scaling must be one of {REFERENCE_SCALINGS}, got "
                             f"{reference_scaling!r}")
        self.reference_scaling = reference_scaling
        if controller == "vdt2c" and limits is None:
            limits = DetectabilityLimits.from_vision(vision_config())
        self.policy = make_policy(controller, P, hmc_form, limits)
        if not move_base:  # (1d) with the base's three rates bounded to zero
            lower, upper = self.policy.x_lower.copy(), self.policy.x_upper.copy()
            lower[:N_BASE] = upper[:N_BASE] = 0.0
            self.policy = dataclasses.replace(self.policy, x_lower=lower, x_upper=upper)
        self.kinematics = kinematics or RobotKinematics()
        self._q_lower = self.kinematics.q_lower[N_BASE:]
        self._q_upper = self.kinematics.q_upper[N_BASE:]
        self._X_TCstar = P.frames.X_TCstar() if X_TCstar is None else np.asarray(X_TCstar)
        self._X_CT_fallback = rigid_inverse(self._X_TCstar)  # the camera at {C*}
        self.W = np.zeros((N_X, N_X))
        # Views into W: its q block, and the parts of its diagonal the weights set.
        self._W_q = self.W[:N, :N]
        diagonal = self.W.reshape(-1)[:: N_X + 1]
        self._W_diag_q, self._W_diag_delta = diagonal[:N], diagonal[N:]
        self._J_w_T_J_w = np.zeros((N, N))
        self._view_outer = np.zeros((N, N))
        self.c = np.zeros(N_X)  # its slack part stays 0
        self._c_q = self.c[:N]
        self.G = np.zeros((N_SLACK, N_X))
        self.G[:, N:] = np.eye(N_SLACK)  # (2)
        self.b = np.zeros(N_SLACK)
        self.x_lower = self.policy.x_lower.copy()
        self.x_upper = self.policy.x_upper.copy()
        self._dampers_active = False  # no damper narrows the box
        self._box_changed = True  # since the last solve
        self._q_lower_list = self._q_lower.tolist()
        self._q_upper_list = self._q_upper.tolist()
        p = P.whole_body_qp
        n_det = N_ROWS if self.policy.detectability is not None else 0
        self._collision_params = collision
        self._collision = CollisionModel(board=board) if collision is not None else None
        # eases a collision damper that asks for motion away to the fastest rate its row can
        # have under (1b)-(1d) (damper_rows)
        self._rate = FastestRate(P) if collision is not None else None
        self.fastest_rate_lps = 0  # FastestRate's LPs solved
        n_in = n_det + (collision.max_rows if collision is not None else 0)
        self._solver = WarmStartedQp(N_X, N_SLACK, p.qp_eps_abs, p.qp_eps_primal_inf,
                                      p.qp_max_iter, n_in, p.qp_max_iter_in)
        self._largest_scale = (LargestFeasibleScale(P, n_in) if reference_scaling == "exact"
                               else None)
        # The rows C x <= u (on qdot only): the detectability dampers, then the collision
        # dampers; all inactive: 0 x <= 1.
        self.C = np.zeros((n_in, N_X))
        self.u = np.ones(n_in)
        self._A_det, self._u_det = self.C[:n_det, :N], self.u[:n_det]
        self._A_collision, self._u_collision = self.C[n_det:, :N], self.u[n_det:]
        self._n_det = n_det
        self._easing = p.damper_easing
        self._rows_active = 0
        self._collision_active = 0
        self.collision_pairs: list[DistancePair] = []
        self.collision_steps = 0  # steps with a collision damper active
        self._rows_changed = True  # since the last solve
        self._u_relaxed = np.ones(n_in)
        self._C_relaxed = np.zeros((n_in, N_X))
        self.relaxed_steps = 0
        self.collision_relaxed_steps = 0
        self.backoff_steps = 0
        self._backoff = 1.0 - p.scale_margin
        self.detectability = None
        self._slack_bound = np.minimum(-self.policy.x_lower[N:], self.policy.x_upper[N:])
        self._slack_bound_list = self._slack_bound.tolist()
        self._zero_in_box = True  # qdot = 0 within the box (a damper beyond rho_s excludes it)
        self._X_TCstar_rows = self._X_TCstar.tolist()
        self._X_CE = self.kinematics.compute(np.zeros(N)).X_CE
        self._C_p_CE = tuple(self._X_CE[:3, 3].tolist())

    def errors(self, kin: KinematicsResult, X_CT: np.ndarray, goal: Goal | None = None,
               seen: bool = True) -> TrackingErrors:
        """e_p, e_p* in {B} and C_p_C* from the target pose X_CT (4x4) and the goal's
        (C_t_C*, C*_R_C) of X_CC* = X_CT X_TC* (``goal``; None: computed here); for a
        policy that asks, E_p_E*, the flange's goal X_WC* X_CE seen from the flange; for one
        with the detectability task and a target ``seen`` (not the never-seen fallback),
        its angles."""
        if goal is None:
            goal = measured_pose_error(X_CT.tolist(), self._X_TCstar_rows)
        C_p_Cstar, Cstar_R_C = goal
        C_p_T = tuple(X_CT[:3, 3].tolist())
        errors = TrackingErrors(mat_vec(kin.R_BC, C_p_T), mat_vec(kin.R_BC, C_p_Cstar),
                                C_p_Cstar)
        if self.policy.flange_error:  # X_EE* = X_EC X_CC* X_CE
            X_CCstar = np.eye(4)
            X_CCstar[:3, :3] = np.transpose(Cstar_R_C)
            X_CCstar[:3, 3] = C_p_Cstar
            x, y, z = (rigid_inverse(self._X_CE) @ X_CCstar @ self._X_CE)[:3, 3].tolist()
            errors.E_p_Estar = (x, y, z)
        if self.policy.detectability is not None and seen:
            errors.detectability = detectability(kin.B_J_E, kin.R_BC, self._C_p_CE, X_CT)
        return errors

    def build(self, kin: KinematicsResult, q: np.ndarray, B_v_E: np.ndarray,
              X_CT: np.ndarray | None, goal: Goal | None = None,
              v_WT: np.ndarray | None = None,
              X_WT_obstacle: np.ndarray | None = None) -> CostWeights:
        """Fills W (4), c (5), G (2), b = B_v_E and the damper bounds (3) for this step.
        ``X_CT`` None: no target known (see the module docstring); ``goal``: its X_CC*
        (see :meth:`errors`); ``v_WT``: the target's velocity, for the collision dampers
        (None: static); ``X_WT_obstacle``: where the collision dampers place the target
        (None: at X_CT)."""
        pol = self.policy
        seen = X_CT is not None
        if not seen:
            X_CT, goal = self._X_CT_fallback, None
        errors = self.errors(kin, X_CT, goal, seen)
        weights = pol.weights(errors)
        J = kin.B_J_E
        J_w = J[3:]
        two_h = 2.0 * weights.h
        det = errors.detectability
        view = det is not None and weights.h_view > 0.0
        if two_h > 0.0 or view:  # 2 J^T W_FOV J (4); ufuncs are slow into the strided W_q
            J_w_T_J_w = np.matmul(J_w.T, J_w, out=self._J_w_T_J_w)
            np.multiply(J_w_T_J_w, two_h, out=J_w_T_J_w)
            if view:  # (V4): h_view (a qdot - view_rate)^2 with a = d J_alpha
                a = det.d * det.J_alpha
                two_h_view = 2.0 * weights.h_view
                J_w_T_J_w += np.outer(two_h_view * a, a, out=self._view_outer)
            self._W_q[...] = J_w_T_J_w
        else:
            self._W_q.fill(0.0)
        base, arm = weights.base, weights.arm
        self._W_diag_q += (base, base, base, arm, arm, arm, arm, arm, arm)
        linear, angular = weights.delta_linear, weights.delta_angular
        self._W_diag_delta[:] = (linear, linear, linear, angular, angular, angular)
        if two_h > 0.0 and X_CT is not None:  # -2 J^T W_FOV v_FOV (5), v_FOV = [0; omega_FOV]
            wx, wy, wz = fov_angular_velocity(kin.R_BC, errors.B_e_p, pol.fov_gain)
            c_q = [-two_h * (x * wx + y * wy + z * wz)
                   for x, y, z in zip(*J_w.tolist(), strict=True)]
        else:
            c_q = [0.0] * N
        for i, J_m_i in enumerate(pol.J_m(kin).tolist(), N_BASE):
            c_q[i] -= J_m_i  # J_m-hat = [0; -J_m]
        c_q[pol.eps_index] -= pol.eps_gain * kin.theta_eps  # epsilon
        if view:  # (V4): -2 h_view view_rate a
            k = two_h_view * weights.view_rate
            c_q = [c - k * a_i for c, a_i in zip(c_q, a.tolist(), strict=True)]
        self._c_q[:] = c_q
        self.G[:, :N] = J
        self.b[:] = B_v_E
        self._dampers(q[N_BASE:].tolist())
        if pol.detectability is not None:
            self._detectability_rows(det)
        if self._collision is not None:
            if X_WT_obstacle is None and seen:
                X_WT_obstacle = kin.X_WC @ X_CT
            self._collision_rows(q, X_WT_obstacle, v_WT, kin)
        self.detectability = det
        self._errors = errors
        return weights

    def _detectability_rows(self, det: Detectability | None) -> None:
        """(V3): the dampers as rows C x <= u, within the box of this step (all inactive
        while {T} has not been seen)."""
        was_active = self._rows_active
        if det is None:
            if was_active:
                self._A_det.fill(0.0)
                self._u_det.fill(1.0)
            self._rows_active = 0
        else:
            v = self.policy.detectability
            self._rows_active = detectability_rows(
                det, self.policy.limits, v.rho_i, v.rho_s, v.eta, v.image_rho_i,
                v.image_rho_s, self.x_lower[:N], self.x_upper[:N], self._A_det, self._u_det,
                self._easing)
        self._rows_changed = self._rows_changed or bool(was_active or self._rows_active)

    def _collision_rows(self, q: np.ndarray, X_WT: np.ndarray | None,
                        v_WT: np.ndarray | None, kin: KinematicsResult) -> None:
        """(C2): the collision dampers of the pairs within d_i, as rows C x <= u, within the
        box of this step; the target placed from its estimate X_WT (None: none known),
        moving at ``v_WT`` (None: static); ``kin``: the kinematics at ``q``."""
        params, was_active = self._collision_params, self._collision_active
        self._collision.set_state(q, X_WT, kin=kin)
        reach = params.d_i  # a target closing in counts look_ahead_s later (damper_rows)
        if v_WT is not None:
            reach += params.look_ahead_s * math.sqrt(float(v_WT @ v_WT))
        self.collision_pairs = self._collision.pairs(reach)
        self._collision_active = damper_rows(self.collision_pairs, params, self.x_lower[:N],
                                             self.x_upper[:N], self._A_collision,
                                             self._u_collision, self._easing, v_WT,
                                             self._fastest, self._zero_in_box)
        self.collision_steps += bool(self._collision_active)
        self._rows_changed = self._rows_changed or bool(was_active or self._collision_active)

    def _fastest(self, a: np.ndarray, key: tuple[str, str]) -> float | None:
        """The fastest rate of a collision damper's row ``a`` of pair ``key`` under this
        step's (1b)-(1d) (:class:`~dt2c_drake.control.qp.FastestRate`), counted."""
        self.fastest_rate_lps += 1
        return self._rate.solve(a, self.G, self.b, self.x_lower, self.x_upper, key)

    def carried_off_robot(self, q: np.ndarray, X_WT: np.ndarray, direction: np.ndarray,
                          travel: float) -> np.ndarray:
        """A carried vehicle's pose ``X_WT`` (moved by ``travel`` along ``direction``, 3, unit)
        cut back so that no robot link is within d_s of it (:meth:`CollisionModel.back_off`):
        the guard's worst case never lies inside the robot (docs/collision.md)."""
        return self._collision.back_off(q, X_WT, direction, travel, self._collision_params.d_s)

    def lp_counts(self) -> dict[str, dict[str, int]]:
        """How the LPs of the reference factor (``scale``) and of the collision dampers'
        fastest rates (``rate``) were answered: at their last optimum's vertex, after
        pivots, or by ProxQP (``missed``) (:mod:`dt2c_drake.control.active_set_lp`)."""
        return {lp: dict.fromkeys(COUNTS, 0) if solver is None else solver.counts()
                for lp, solver in (("scale", self._largest_scale), ("rate", self._rate))}

    @property
    def detectability_rows_active(self) -> int:
        """How many of the last step's detectability dampers were active (0 without the task)."""
        return self._rows_active

    @property
    def collision_rows_active(self) -> int:
        """How many of the last step's collision dampers were active (0 without them)."""
        return self._collision_active

    def _dampers(self, q_a: list[float]) -> None:
        """(3): NEO's velocity dampers, each active only within rho_i of its limit, folded
        into the arm joints' box."""
        pol = self.policy
        rho_i = pol.rho_i
        arm = slice(N_BASE, N)
        if all(upper - x >= rho_i and x - lower >= rho_i for x, lower, upper in zip(
                q_a, self._q_lower_list, self._q_upper_list, strict=True)):
            # all inactive (the usual case): the box is the policy's unless just released
            if self._dampers_active:
                self.x_lower[arm] = pol.x_lower[arm]
                self.x_upper[arm] = pol.x_upper[arm]
                self._dampers_active = False
                self._box_changed = True
                self._zero_in_box = True
            return
        rho_up = self._q_upper - q_a
        rho_lo = q_a - self._q_lower
        gain = pol.eta / (pol.rho_i - pol.rho_s)
        upper = np.where(rho_up < rho_i, gain * (rho_up - pol.rho_s), np.inf)
        lower = np.where(rho_lo < rho_i, -gain * (rho_lo - pol.rho_s), -np.inf)
        # clipped into the velocity bounds: feasible even beyond a limit
        upper = np.clip(upper, pol.x_lower[arm], pol.x_upper[arm])
        lower = np.clip(lower, pol.x_lower[arm], pol.x_upper[arm])
        self.x_upper[arm] = upper
        self.x_lower[arm] = np.minimum(lower, upper)  # both sides active: a joint range < 2 rho_i
        self._dampers_active = self._box_changed = True
        self._zero_in_box = bool(np.all(self.x_lower[arm] <= 0.0) and np.all(upper >= 0.0))

    def solve_built(self) -> QpSolution:
        """Solves the QP last filled by :meth:`build`, warm-started from the last step; if
        that does not converge (a reference far from the last one can exhaust the iteration
        cap), once more from a cold start. A policy's ``rescale`` then scales qdot."""
        problem: tuple = (self.W, self.c, self.G, self.b, self.x_lower, self.x_upper)
        if self.C.shape[0]:
            problem = (*problem, self.C, self.u)
        t0 = time.perf_counter()
        status, iterations = self._solver.solve_or_restart(problem, self._box_changed,
                                                           self._rows_changed)
        self._box_changed = self._rows_changed = False
        if status != SOLVED and self._rows_active:  # the dampers made it infeasible
            self.relaxed_steps += 1
            # without the detectability dampers; the collision dampers stay
            self._C_relaxed[self._n_det:] = self.C[self._n_det:]
            self._u_relaxed[self._n_det:] = self.u[self._n_det:]
            status, more = self._solver.solve_or_restart(
                (*problem[:6], self._C_relaxed, self._u_relaxed), True)
            self._rows_changed = True  # the solver holds the relaxed rows
            iterations += more
        if status != SOLVED and self._collision_active > 1:  # the collision dampers together
            self.collision_relaxed_steps += 1
            # only the closest pair's (eased: satisfiable alone), and no detectability rows
            self._C_relaxed.fill(0.0)
            self._u_relaxed.fill(1.0)
            self._C_relaxed[self._n_det] = self.C[self._n_det]
            self._u_relaxed[self._n_det] = self.u[self._n_det]
            status, more = self._solver.solve_or_restart(
                (*problem[:6], self._C_relaxed, self._u_relaxed), True)
            self._rows_changed = True
            iterations += more
        solve_us = (time.perf_counter() - t0) * 1e6
        x = self._solver.qp.results.x.copy()
        if not (status == SOLVED and all_finite(x)):
            self._solver.needs_init = True
            return QpSolution(np.zeros(N_X), False, status.value, iterations, solve_us)
        if self.policy.rescale is not None:
            x[:N] *= self.policy.rescale(self._errors)
        return QpSolution(x, True, status.value, iterations, solve_us)

    def reference_factor(self) -> float:
        """The factor in (0, 1] that the reference ``b`` of the QP last filled by
        :meth:`build` is scaled by, its direction kept, so that (1b)-(1d) have a solution
        (ours; the paper says nothing of an unreachable reference).

        (1b)-(1d) have no solution when the reference exceeds what the bounded qdot and
        delta can deliver together: AVS asks for about 2.5 m/s at 4.75 m (k_l's hyperbolic
        piece, Table II), beyond DT²C's bounds. Whenever the slack alone can realise b
        (|b_i| <= the slack bound of row i, and qdot = 0 in the box) the factor is 1.
        Otherwise ``reference_scaling``:

        - "exact": the largest factor for which (1b)-(1d) are feasible
          (:class:`LargestFeasibleScale`): the reference is scaled only as much as the
          bounds need. If that solver fails, "slack_box"'s factor.
        - "slack_box": scaled until the slack alone could realise it, |alpha b_i| <= the
          slack bound of row i: always feasible (qdot = 0, delta = alpha b), and not
          necessary (it scales references the joints could have realised).

        With the detectability rows the LP has them too, and qdot = 0 is feasible only where
        no damper asks for motion (u >= 0).
        """
        worst = 0.0
        for v, bound in zip(self.b.tolist(), self._slack_bound_list, strict=True):
            worst = max(worst, abs(v) / bound)
        zero_feasible = self._zero_in_box and not (
            (self._rows_active or self._collision_active) and self.u.min() < 0.0)
        if worst <= 1.0 and (zero_feasible or self._largest_scale is None):
            return 1.0
        if self._largest_scale is not None:
            rows = (self.C, self.u) if self.C.shape[0] else ()
            alpha = self._largest_scale.solve(self.G, self.b, self.x_lower, self.x_upper,
                                              *rows)
            if alpha is not None and alpha > 0.0:
                return alpha
        return 1.0 / max(worst, 1.0)

    def step(self, q: np.ndarray, B_v_E: np.ndarray, X_CT: np.ndarray | None = None,
             X_WT: np.ndarray | None = None, kin: KinematicsResult | None = None,
             goal: Goal | None = None, v_WT: np.ndarray | None = None,
             X_WT_obstacle: np.ndarray | None = None) -> QpSolution:
        """One control step at positions ``q`` (9) with the reference ``B_v_E`` (6);
        ``kin``: the kinematics at ``q`` if already evaluated (else computed here); ``goal``:
        X_CT's (C_t_C*, C*_R_C) if already evaluated (:meth:`errors`).

        The target: ``X_CT`` (4x4), its pose measured in {C}; else ``X_WT`` (4x4), a pose
        held in {W}, seen from the current camera pose; neither: no target known. The
        collision dampers place it there too, or at ``X_WT_obstacle`` (4x4) if given. Never
        raises on a non-finite input (returns ok False)."""
        if not (all_finite(q) and all_finite(B_v_E)
                and (X_CT is None or all_finite(X_CT))
                and (X_WT is None or all_finite(X_WT))
                and (X_WT_obstacle is None or all_finite(X_WT_obstacle))):
            return QpSolution(np.zeros(N_X), False, STATUS_NONFINITE_INPUT, 0, 0.0)
        t0 = time.perf_counter()
        if kin is None:
            kin = self.kinematics.compute(q)
        t1 = time.perf_counter()
        X_WC = kin.X_WC
        if X_CT is None and X_WT is not None:
            X_CT, goal = rigid_inverse(X_WC) @ X_WT, None
        self.build(kin, q, B_v_E, X_CT, goal, v_WT, X_WT_obstacle)
        scale = self.reference_factor()
        if scale < 1.0:
            self.b *= scale
        t2 = time.perf_counter()
        solution = self.solve_built()
        if not solution.ok:  # ProxQP's false infeasibility at the box's edge: backed off once
            self.backoff_steps += 1
            self.b *= self._backoff
            scale *= self._backoff
            retry = self.solve_built()
            retry.iterations += solution.iterations
            retry.solve_us += solution.solve_us
            solution = retry
        solution.reference_scale = scale
        solution.kinematics_us = (t1 - t0) * 1e6
        solution.build_us = (t2 - t1) * 1e6
        solution.X_WC = X_WC
        return solution
