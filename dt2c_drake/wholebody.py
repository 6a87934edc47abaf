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
reference of Sec. IV-C) or :func:`hmc_policy` (Haviland et al., RA-L 2022, as its paper or
its public code forms it). The same structure for both, W = blockdiag(diag(lambda_q) + 2 h
J_w^T J_w, diag(lambda_delta)), c = [-J_m on the arm, -eps_gain theta_eps on the yaw joint,
-2 h J_w^T B_omega_E,FOV; 0], with J_w the angular rows of B_J_E and h = 0 for HMC.

qdot is [v_x^B, v_y^B, yaw rate, six arm rates]: the base-frame convention of
:mod:`dt2c_drake.kinematics`, which is what the plant's ``velocity_command`` takes.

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

import atexit
import dataclasses
import logging
import math
import time
import weakref
from collections.abc import Callable
from typing import Literal

import numpy as np
import proxsuite
from pydrake.systems.framework import Context, DiscreteValues, EventStatus, LeafSystem

from dt2c_drake.kinematics import (
    KinematicsResult,
    RobotKinematics,
    Rows3,
    Vec3,
    all_finite,
    axis_angle,
    manipulability,
    mat_vec,
)
from dt2c_drake.measurement import TargetMeasurementInputs
from dt2c_drake.models import BASE_YAW, N_BASE, N
from dt2c_drake.params import PaperParams, paper_params

_log = logging.getLogger(__name__)

ControllerName = Literal["dt2c", "hmc"]
CONTROLLERS: tuple[str, ...] = ("dt2c", "hmc")
# How an unreachable reference is scaled (see WholeBodyQp.reference_factor): "exact", the
# largest factor the bounds allow; "slack_box", until the slack alone could realise it.
REFERENCE_SCALINGS: tuple[str, ...] = ("exact", "slack_box")
# HMC as the HMC paper writes it (with this robot's bounds and the paper's PBVS reference) or
# as its public example code forms it (hmc_policy).
HMC_FORMS: tuple[str, ...] = ("paper", "public_code")
# What the controller does once the servo has lost the target (WholeBodyController): "stop",
# the paper's (Sec. VI-B: the servo outputs zero and the robot stops), or "hold_fov", ours
# (the QP runs on with the servo's zero reference, DT²C's FoV term turning the camera toward
# the last pose seen, held in {W}).
LOSS_POLICIES: tuple[str, ...] = ("stop", "hold_fov")

N_SLACK = 6
N_X = N + N_SLACK
_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
_COLD_START = proxsuite.proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
_WARM_START = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
STATUS_NONFINITE_INPUT = -1  # qp_info status when the solver was not run (non-finite input)
STATUS_STOPPED = -2  # qp_info status when the solver was not run (target lost, "stop")
_SUCCEEDED = EventStatus.Succeeded()


def sigmoid(x: float, k_sigma: float, d0: float) -> float:
    """sigma(x) = 1 / (1 + exp(-k_sigma (x - d0))) (Sec. IV-B), without overflow."""
    z = k_sigma * (x - d0)
    if z >= 0.0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z)
    return e / (1.0 + e)


def fov_angular_velocity(R_BC: np.ndarray, B_e_p: np.ndarray, k_fov: float) -> np.ndarray:
    """B_omega_E,FOV (3) that turns {C} toward the FoV frame {F} (Sec. IV-C).

    ``R_BC``: the camera orientation in {B}; ``B_e_p`` = B_p_T - B_p_C, the target seen from
    the camera, in {B}. {F}: z_F = e_p / ||e_p||, x_F = (-z_B) x z_F normalised,
    y_F = z_F x x_F (its y axis as close as possible to the base's downward direction, like
    the camera's). With (theta, u) the axis-angle of F_R_C = exp(theta [u]x),
    C_omega = -k_fov theta u turns {C} toward {F}: u is the same vector in {F} and {C}
    (F_R_C u = u) and commutes with F_R_C, so d/dt F_R_C = F_R_C [C_omega]x =
    exp(theta [u]x) [-k_fov theta u]x: the same axis with theta_dot = -k_fov theta.
    {C} and {E} share the angular velocity: B_omega_E,FOV = B_R_C C_omega_E,FOV.
    Zero when the target is at the camera or straight above or below it (z_F parallel to
    z_B: {F} undefined).
    """
    return np.array(_fov_angular_velocity(
        np.asarray(R_BC, dtype=float).tolist(), np.asarray(B_e_p, dtype=float).tolist(), k_fov))


def _fov_angular_velocity(R_BC: Rows3, B_e_p: Vec3, k_fov: float) -> Vec3:
    """:func:`fov_angular_velocity` on floats (``R_BC`` as rows)."""
    zx, zy, zz = B_e_p
    norm_z = math.sqrt(zx * zx + zy * zy + zz * zz)
    norm_xy = math.hypot(zx, zy)  # ||(-z_B) x e_p|| = ||(e_y, -e_x, 0)||
    if norm_z < 1e-9 or norm_xy < 1e-9 * norm_z:
        return (0.0, 0.0, 0.0)
    zx, zy, zz = zx / norm_z, zy / norm_z, zz / norm_z
    xx, xy = zy * norm_z / norm_xy, -zx * norm_z / norm_xy
    # y_F = z_F x x_F with x_F = (xx, xy, 0); rows of F_R_B = R_BF^T are x_F, y_F, z_F;
    # F_R_C = F_R_B B_R_C, column by column.
    R_FB = ((xx, xy, 0.0), (-zz * xy, zz * xx, zx * xy - zy * xx), (zx, zy, zz))
    columns_FC = [mat_vec(R_FB, column) for column in zip(*R_BC, strict=True)]
    theta, (ux, uy, uz) = axis_angle(tuple(zip(*columns_FC, strict=True)))
    gain = -k_fov * theta
    return mat_vec(R_BC, (gain * ux, gain * uy, gain * uz))


@dataclasses.dataclass(slots=True)
class TrackingErrors:
    """The errors the weights depend on, from X_CT and X_TC* (Sec. IV-B)."""

    B_e_p: Vec3  # p_T - p_C, in {B}
    B_e_p_star: Vec3  # p_C* - p_C, in {B}
    C_p_Cstar: Vec3  # p_C* - p_C, in {C} (the translation of X_CC*)
    E_p_Estar: Vec3 | None = None  # the flange's goal in {E}, if the policy asks for it


@dataclasses.dataclass(slots=True)
class CostWeights:
    """The diagonal weights of W and h of W_FOV (7c): Lambda_q = diag(base (3 entries),
    arm (6)), Lambda_delta = diag(delta_linear (3), delta_angular (3))."""

    base: float
    arm: float
    delta_linear: float
    delta_angular: float
    h: float


def translational_J_m(kin: KinematicsResult) -> np.ndarray:
    """The paper's J_m: the gradient of the arm's translational manipulability."""
    return kin.J_m


def all_axes_J_m(kin: KinematicsResult) -> np.ndarray:
    """HMC's public code's J_m: the gradient of the arm's manipulability of all six rows."""
    return manipulability(kin.B_J_E[:, N_BASE:])[1]


@dataclasses.dataclass(frozen=True)
class CostPolicy:
    """What distinguishes the controllers: the weights, the alignment gain, dampers, bounds."""

    name: ControllerName
    weights: Callable[[TrackingErrors], CostWeights]
    eps_gain: float  # w_eps (DT²C) or k_eps (HMC): c[eps_index] = -eps_gain theta_eps
    eta: float  # damper gain
    rho_s: float  # damper: minimum distance to a limit
    rho_i: float  # damper: influence distance
    x_lower: np.ndarray  # (15) bounds (1d)
    x_upper: np.ndarray
    fov_gain: float  # k_fov (DT²C); 0 for HMC (no FoV reference)
    J_m: Callable[[KinematicsResult], np.ndarray] = translational_J_m  # c = [0; -J_m] on q
    eps_index: int = BASE_YAW  # the joint the alignment term epsilon acts on
    flange_error: bool = False  # the weights read TrackingErrors.E_p_Estar
    # A factor on qdot after the solve (None: none), from the step's errors.
    rescale: Callable[[TrackingErrors], float] | None = None


def dt2c_policy(params: PaperParams) -> CostPolicy:
    """DT²C's adaptive weights (7a)-(7c), epsilon and the FoV term (Sec. IV-B, IV-C)."""
    p = params.whole_body_qp

    def weights(errors: TrackingErrors) -> CostWeights:
        x, y, z = errors.B_e_p_star
        e_p_star = math.sqrt(x * x + y * y + z * z)
        x, y, z = errors.B_e_p
        e_p = math.sqrt(x * x + y * y + z * z)
        return CostWeights(
            base=p.w_b / (e_p_star + p.mu),  # (7a)
            arm=p.w_a,
            delta_linear=p.M,
            # (7b): g = M (1 - sigma(||e_p||)) = M sigma reflected about d0, floored
            delta_angular=max(p.M * sigmoid(-e_p, p.k_sigma, -p.d0), p.g_floor),
            h=p.w_fov * sigmoid(e_p, p.k_sigma, p.d0))  # (7c)

    return CostPolicy(
        name="dt2c", weights=weights, eps_gain=p.w_eps, eta=p.eta, rho_s=p.rho_s,
        rho_i=p.rho_i, x_lower=np.asarray(p.kappa_minus, dtype=float),
        x_upper=np.asarray(p.kappa_plus, dtype=float), fov_gain=p.k_fov)


def hmc_policy(params: PaperParams, form: str = "paper") -> CostPolicy:
    """HMC: Q = blockdiag(w_base/e (base), w_arm (arm), w_slack/e (slack)), e = ||X_p_X*||_1.

    ``form`` "paper": X = {C}, the camera; J_m translational; epsilon on the yaw joint; no
    rescale (see the module docstring). "public_code": as ``examples/holistic_mm_omni.py``
    of robotics-toolbox-python forms it: X = {E}, the flange (e of the flange-to-goal
    transform); J_m of all six rows; epsilon written to index 0, the base's x joint; and qdot
    scaled after the solve by ``rescale_far_gain / e`` when e > ``rescale_far_m``, else by
    ``rescale_near_factor`` (which can break the bounds: the controller clips the command).
    Both forms take this robot's bounds kappa and the paper's PBVS reference."""
    if form not in HMC_FORMS:
        raise ValueError(f"hmc form must be one of {HMC_FORMS}, got {form!r}")
    p = params.hmc
    kappa_minus = np.asarray(params.whole_body_qp.kappa_minus, dtype=float)
    kappa_plus = np.asarray(params.whole_body_qp.kappa_plus, dtype=float)
    x_lower = np.concatenate([kappa_minus[:N], np.full(N_SLACK, -p.slack_bound)])
    x_upper = np.concatenate([kappa_plus[:N], np.full(N_SLACK, p.slack_bound)])
    public = form == "public_code"

    def l1_error(errors: TrackingErrors) -> float:
        x, y, z = errors.E_p_Estar if public else errors.C_p_Cstar
        return max(abs(x) + abs(y) + abs(z), p.e_floor)

    def weights(errors: TrackingErrors) -> CostWeights:
        e = l1_error(errors)
        return CostWeights(base=p.w_base / e, arm=p.w_arm, delta_linear=p.w_slack / e,
                           delta_angular=p.w_slack / e, h=0.0)

    def rescale(errors: TrackingErrors) -> float:
        e = l1_error(errors)
        return p.rescale_far_gain / e if e > p.rescale_far_m else p.rescale_near_factor

    if not public:
        return CostPolicy(
            name="hmc", weights=weights, eps_gain=p.k_eps, eta=p.eta, rho_s=p.rho_s,
            rho_i=p.rho_i, x_lower=x_lower, x_upper=x_upper, fov_gain=0.0)
    return CostPolicy(
        name="hmc", weights=weights, eps_gain=p.k_eps, eta=p.eta, rho_s=p.rho_s,
        rho_i=p.rho_i, x_lower=x_lower, x_upper=x_upper, fov_gain=0.0, J_m=all_axes_J_m,
        eps_index=0, flange_error=True, rescale=rescale)


def make_policy(controller: ControllerName, params: PaperParams,
                hmc_form: str = "paper") -> CostPolicy:
    """The policy called ``controller`` ("dt2c" or "hmc"; HMC in ``hmc_form``)."""
    if controller == "dt2c":
        return dt2c_policy(params)
    if controller == "hmc":
        return hmc_policy(params, hmc_form)
    raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")


@dataclasses.dataclass(slots=True)
class QpSolution:
    """One control step's result. ``x`` = [qdot (9), delta (6)] as the solver returned it
    (not clipped); ``ok`` False: the solver failed or an input was not finite (then x is 0)."""

    x: np.ndarray
    ok: bool
    status: int  # ProxQP's QPSolverOutput value, or STATUS_NONFINITE_INPUT
    iterations: int
    solve_us: float  # wall time of ProxQP update (or init) + solve
    reference_scale: float = 1.0  # the factor B_v_E was scaled by to be reachable (<= 1)
    kinematics_us: float = 0.0  # wall time of the kinematics (Jacobian, Hessian, poses)
    build_us: float = 0.0  # wall time of the errors, weights, FoV reference, W, c, dampers
    X_WC: np.ndarray | None = None  # the camera pose at this step (None: not computed)

    @property
    def qdot(self) -> np.ndarray:
        return self.x[:N]

    @property
    def delta(self) -> np.ndarray:
        return self.x[N:]


def rigid_inverse(X: np.ndarray) -> np.ndarray:
    """The inverse of a 4x4 rigid transform."""
    X_inv = np.eye(4)
    R_T = X[:3, :3].T
    X_inv[:3, :3] = R_T
    X_inv[:3, 3] = -R_T @ X[:3, 3]
    return X_inv


# Every live solver, so that the ProxQP objects can be released at interpreter exit: pydrake
# never frees a Python LeafSystem (nor what it holds), and nanobind then reports each ProxQP
# object still alive as a leak on stderr.
_LIVE_SOLVERS: "weakref.WeakSet[_WarmStartedQp]" = weakref.WeakSet()


@atexit.register
def _release_solvers() -> None:
    for solver in list(_LIVE_SOLVERS):
        solver.qp = None


class _WarmStartedQp:
    """One ProxQP dense solver of ``n`` variables (``n_eq`` equalities and a box, no other
    inequalities): ``init`` at the first solve (and after a failed one), then ``update`` + a
    solve warm-started from its previous result."""

    def __init__(self, n: int, n_eq: int, eps_abs: float, eps_infeasible: float,
                 max_iter: int) -> None:
        self.qp = proxsuite.proxqp.dense.QP(n, n_eq, 0, True)
        _LIVE_SOLVERS.add(self)
        self.qp.settings.eps_abs = eps_abs
        self.qp.settings.eps_primal_inf = eps_infeasible
        self.qp.settings.eps_dual_inf = eps_infeasible
        self.qp.settings.max_iter = max_iter
        self.needs_init = True

    def solve_or_restart(self, problem: tuple[np.ndarray, ...], box_changed: bool
                         ) -> tuple[proxsuite.proxqp.QPSolverOutput, int]:
        """:meth:`solve`; if that does not converge (a problem far from the last one can
        exhaust the iteration cap), once more from a cold start. The iterations of both."""
        status, iterations = self.solve(problem, box_changed)
        if status != _SOLVED:
            self.needs_init = True
            status, more = self.solve(problem, True)
            iterations += more
        if status != _SOLVED:
            self.needs_init = True
        return status, iterations

    def solve(self, problem: tuple[np.ndarray, ...], box_changed: bool
              ) -> tuple[proxsuite.proxqp.QPSolverOutput, int]:
        """Solves ``problem`` = (W, c, G, b, x_lower, x_upper), warm-started from this
        solver's previous result; the box is handed to the solver only if ``box_changed``
        (since the last solve)."""
        qp = self.qp
        W, c, G, b, x_lower, x_upper = problem
        if self.needs_init:
            qp.settings.initial_guess = _COLD_START
            qp.init(W, c, G, b, None, None, None, x_lower, x_upper)
            qp.solve()
            # Only now: ProxQP 0.8 crashes warm-starting a first solve (no previous result).
            qp.settings.initial_guess = _WARM_START
            self.needs_init = False
        else:
            if box_changed:
                qp.update(H=W, g=c, A=G, b=b, l_box=x_lower, u_box=x_upper)
            else:
                qp.update(H=W, g=c, A=G, b=b)
            qp.solve()
        info = qp.results.info
        return info.status, info.iter


class _LargestFeasibleScale:
    """The largest factor in (0, 1] of b for which (1b)-(1d) stay feasible: with alpha the
    largest for which G x = alpha b has a solution x in the box [x_lower, x_upper], the
    factor is 1 if alpha >= 1, else alpha (1 - ``scale_margin``). alpha: the linear program
    max alpha s.t. [G  -b] [x; alpha] = 0, the box and 0 <= alpha <= 1 / (1 - margin),
    solved by ProxQP (warm-started, with a tiny regularisation of every variable and strict
    infeasibility tolerances, from the YAML); the same alpha as HiGHS's simplex to 1e-9
    (tests)."""

    def __init__(self, params: PaperParams) -> None:
        p = params.whole_body_qp
        n = N_X + 1
        self._solver = _WarmStartedQp(n, N_SLACK, p.scale_lp_eps_abs, p.scale_lp_eps_infeasible,
                                      p.scale_lp_max_iter)
        settings = self._solver.qp.settings
        settings.check_duality_gap = True  # an LP's residuals alone do not bound its optimum
        settings.eps_duality_gap_abs = p.scale_lp_eps_abs
        self._H = np.eye(n) * p.scale_lp_regularization
        self._g = np.zeros(n)
        self._g[N_X] = -1.0  # maximise alpha
        self._e_alpha = -self._g
        self._tolerance = p.scale_lp_certificate
        self._A = np.zeros((N_SLACK, n))
        self._rhs = np.zeros(N_SLACK)
        self._margin = p.scale_margin
        self._lower, self._upper = np.zeros(n), np.ones(n)  # alpha in [0, 1]

    def solve(self, G: np.ndarray, b: np.ndarray, x_lower: np.ndarray, x_upper: np.ndarray
              ) -> float | None:
        """The factor, or None if the solver failed. (The margin: at alpha itself the
        feasible set of (1b)-(1d) is a single face of the box, on which ProxQP's strict
        infeasibility test fires.)

        A warm start can stop at a point whose residuals pass ProxQP's tests while alpha is
        short of the optimum: the result is certified by weak duality (for any multipliers
        y of the equalities, max alpha <= sum_i max(d_i l_i, d_i u_i), d = e_alpha - A^T y,
        with ProxQP's y), and solved again from a cold start if the bound is further than
        ``scale_lp_certificate`` above the alpha found."""
        self._A[:, :N_X] = G
        self._A[:, N_X] = -b
        inset = (0.5 * self._margin) * (x_upper - x_lower)
        self._lower[:N_X] = x_lower + inset
        self._upper[:N_X] = x_upper - inset
        problem = (self._H, self._g, self._A, self._rhs, self._lower, self._upper)
        for _ in range(2):
            status, _ = self._solver.solve_or_restart(problem, True)
            if status != _SOLVED:
                return None
            results = self._solver.qp.results
            alpha = float(results.x[N_X])
            if not math.isfinite(alpha):
                return None
            if self._dual_bound(results.y) - alpha <= self._tolerance:
                break
            self._solver.needs_init = True
        return min(max(alpha, 0.0), 1.0)

    def _dual_bound(self, y: np.ndarray) -> float:
        """An upper bound of the largest alpha from equality multipliers ``y`` (either sign
        convention: the smaller bound)."""
        bounds = []
        for sign in (1.0, -1.0):
            d = self._e_alpha - sign * (self._A.T @ y)
            bounds.append(float(np.maximum(d * self._lower, d * self._upper).sum()))
        return min(bounds)


class WholeBodyQp:
    """The whole-body QP of one controller (``policy``), on ProxQP dense solvers reused
    every step (``update`` + warm-started ``solve``; see :meth:`solve_built`).

    :meth:`step` = ``kinematics.compute`` + :meth:`build` + :meth:`reference_factor` (B_v_E
    scaled, its direction kept, where (1b)-(1d) cannot realise it) + :meth:`solve_built`.
    The arrays of the last step's QP are kept: ``W``, ``c``, ``G``, ``b`` and the box
    ``x_lower``, ``x_upper``: ``policy.x_lower/upper`` with the active dampers (1c) folded in.
    ``reference_scaling`` (:data:`REFERENCE_SCALINGS`) and ``hmc_form`` (:data:`HMC_FORMS`):
    see :meth:`reference_factor` and :func:`hmc_policy`.
    """

    def __init__(self, controller: ControllerName = "dt2c",
                 params: PaperParams | None = None, reference_scaling: str = "exact",
                 hmc_form: str = "paper") -> None:
        P = params or paper_params()
        if reference_scaling not in REFERENCE_SCALINGS:
            raise ValueError(f"reference_scaling must be one of {REFERENCE_SCALINGS}, got "
                             f"{reference_scaling!r}")
        self.reference_scaling = reference_scaling
        self.policy = make_policy(controller, P, hmc_form)
        self.kinematics = RobotKinematics()
        self._q_lower = self.kinematics.q_lower[N_BASE:]
        self._q_upper = self.kinematics.q_upper[N_BASE:]
        self._X_TCstar = P.frames.X_TCstar()
        self._X_CT_fallback = rigid_inverse(self._X_TCstar)  # the camera at {C*}
        self.W = np.zeros((N_X, N_X))
        # Views into W: its q block, and the parts of its diagonal the weights set.
        self._W_q = self.W[:N, :N]
        diagonal = self.W.reshape(-1)[:: N_X + 1]
        self._W_diag_q, self._W_diag_delta = diagonal[:N], diagonal[N:]
        self._J_w_T_J_w = np.zeros((N, N))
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
        self._solver = _WarmStartedQp(N_X, N_SLACK, p.qp_eps_abs, p.qp_eps_primal_inf,
                                      p.qp_max_iter)
        self._largest_scale = _LargestFeasibleScale(P) if reference_scaling == "exact" else None
        self._slack_bound = np.minimum(-self.policy.x_lower[N:], self.policy.x_upper[N:])
        self._slack_bound_list = self._slack_bound.tolist()
        self._zero_in_box = True  # qdot = 0 within the box (a damper beyond rho_s excludes it)
        self._T_p_Cstar = tuple(self._X_TCstar[:3, 3].tolist())
        self._X_CE = self.kinematics.compute(np.zeros(N)).X_CE

    def errors(self, kin: KinematicsResult, X_CT: np.ndarray) -> TrackingErrors:
        """e_p, e_p* in {B} and C_p_C* from the target pose X_CT (4x4) and X_TC*; and, for
        a policy that asks, E_p_E*, the flange's goal X_WC* X_CE seen from the flange."""
        (r00, r01, r02, x), (r10, r11, r12, y), (r20, r21, r22, z), _ = X_CT.tolist()
        C_p_T = (x, y, z)
        T_p_Cstar = mat_vec(((r00, r01, r02), (r10, r11, r12), (r20, r21, r22)), self._T_p_Cstar)
        C_p_Cstar = (x + T_p_Cstar[0], y + T_p_Cstar[1], z + T_p_Cstar[2])
        errors = TrackingErrors(mat_vec(kin.R_BC, C_p_T), mat_vec(kin.R_BC, C_p_Cstar),
                                C_p_Cstar)
        if self.policy.flange_error:  # X_EE* = X_EC X_CC* X_CE, X_CC* = X_CT X_TC*
            X_EEstar = rigid_inverse(self._X_CE) @ X_CT @ self._X_TCstar @ self._X_CE
            x, y, z = X_EEstar[:3, 3].tolist()
            errors.E_p_Estar = (x, y, z)
        return errors

    def build(self, kin: KinematicsResult, q: np.ndarray, B_v_E: np.ndarray,
              X_CT: np.ndarray | None) -> CostWeights:
        """Fills W (4), c (5), G (2), b = B_v_E and the damper bounds (3) for this step.
        ``X_CT`` None: no target known (see the module docstring)."""
        pol = self.policy
        errors = self.errors(kin, self._X_CT_fallback if X_CT is None else X_CT)
        weights = pol.weights(errors)
        J = kin.B_J_E
        J_w = J[3:]
        two_h = 2.0 * weights.h
        if two_h > 0.0:  # 2 J^T W_FOV J (4); ufuncs are slow into the strided W_q: a buffer
            J_w_T_J_w = np.matmul(J_w.T, J_w, out=self._J_w_T_J_w)
            np.multiply(J_w_T_J_w, two_h, out=J_w_T_J_w)
            self._W_q[...] = J_w_T_J_w
        else:
            self._W_q.fill(0.0)
        base, arm = weights.base, weights.arm
        self._W_diag_q += (base, base, base, arm, arm, arm, arm, arm, arm)
        linear, angular = weights.delta_linear, weights.delta_angular
        self._W_diag_delta[:] = (linear, linear, linear, angular, angular, angular)
        if two_h > 0.0 and X_CT is not None:  # -2 J^T W_FOV v_FOV (5), v_FOV = [0; omega_FOV]
            wx, wy, wz = _fov_angular_velocity(kin.R_BC, errors.B_e_p, pol.fov_gain)
            c_q = [-two_h * (x * wx + y * wy + z * wz)
                   for x, y, z in zip(*J_w.tolist(), strict=True)]
        else:
            c_q = [0.0] * N
        for i, J_m_i in enumerate(pol.J_m(kin).tolist(), N_BASE):
            c_q[i] -= J_m_i  # J_m-hat = [0; -J_m]
        c_q[pol.eps_index] -= pol.eps_gain * kin.theta_eps  # epsilon
        self._c_q[:] = c_q
        self.G[:, :N] = J
        self.b[:] = B_v_E
        self._dampers(q[N_BASE:].tolist())
        self._errors = errors
        return weights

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
        problem = (self.W, self.c, self.G, self.b, self.x_lower, self.x_upper)
        t0 = time.perf_counter()
        status, iterations = self._solver.solve_or_restart(problem, self._box_changed)
        self._box_changed = False
        solve_us = (time.perf_counter() - t0) * 1e6
        x = self._solver.qp.results.x.copy()
        if not (status == _SOLVED and all_finite(x)):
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
          (:class:`_LargestFeasibleScale`): the reference is scaled only as much as the
          bounds need. If that solver fails, "slack_box"'s factor.
        - "slack_box": scaled until the slack alone could realise it, |alpha b_i| <= the
          slack bound of row i: always feasible (qdot = 0, delta = alpha b), and not
          necessary (it scales references the joints could have realised).
        """
        worst = 0.0
        for v, bound in zip(self.b.tolist(), self._slack_bound_list, strict=True):
            worst = max(worst, abs(v) / bound)
        if worst <= 1.0 and (self._zero_in_box or self._largest_scale is None):
            return 1.0
        if self._largest_scale is not None:
            alpha = self._largest_scale.solve(self.G, self.b, self.x_lower, self.x_upper)
            if alpha is not None and alpha > 0.0:
                return alpha
        return 1.0 / max(worst, 1.0)

    def step(self, q: np.ndarray, B_v_E: np.ndarray, X_CT: np.ndarray | None = None,
             X_WT: np.ndarray | None = None) -> QpSolution:
        """One control step at positions ``q`` (9) with the reference ``B_v_E`` (6).

        The target: ``X_CT`` (4x4), its pose measured in {C}; else ``X_WT`` (4x4), a pose
        held in {W}, seen from the current camera pose; neither: no target known. Never
        raises on a non-finite input (returns ok False)."""
        if not (all_finite(q) and all_finite(B_v_E)
                and (X_CT is None or all_finite(X_CT))
                and (X_WT is None or all_finite(X_WT))):
            return QpSolution(np.zeros(N_X), False, STATUS_NONFINITE_INPUT, 0, 0.0)
        t0 = time.perf_counter()
        kin = self.kinematics.compute(q)
        t1 = time.perf_counter()
        X_WC = kin.X_WC
        if X_CT is None and X_WT is not None:
            X_CT = rigid_inverse(X_WC) @ X_WT
        self.build(kin, q, B_v_E, X_CT)
        scale = self.reference_factor()
        if scale < 1.0:
            self.b *= scale
        t2 = time.perf_counter()
        solution = self.solve_built()
        solution.reference_scale = scale
        solution.kinematics_us = (t1 - t0) * 1e6
        solution.build_us = (t2 - t1) * 1e6
        solution.X_WC = X_WC
        return solution


# Layout of the "target" discrete state group: [known (0/1), X_WT[:3, :] row-major (12)].
_TARGET_KNOWN, _TARGET_POSE = 0, slice(1, 13)
_ZEROS_N = [0.0] * N
_STOPPED_INFO = [0.0, 0.0, float(STATUS_STOPPED), 1.0]  # qp_info while stopped


class WholeBodyController(LeafSystem):
    """DT²C or HMC at ``rate_hz`` as a periodic discrete update (default: the paper's QP rate).

    Inputs: ``robot_state`` (18) = [q, v] (v's base rates are world-frame; only q is used),
    ``B_v_E`` (6), ``X_CT`` (AbstractValue RigidTransform, the target pose estimate),
    ``valid`` (1; > 0.5: X_CT is a current estimate), ``tracking`` (1; > 0.5: B_v_E is the
    servo's command from a live measurement, :class:`~dt2c_drake.pbvs.AdaptivePbvs`).
    Outputs (state reads): ``velocity_command`` (9) = [v_x^B, v_y^B, yaw rate, arm rates],
    always within the bounds kappa (clipped after the solve as a guarantee);
    ``failures`` (1): the number of steps whose solve failed or whose input was not finite
    (the command is then zero; the first one is logged); ``qp_info`` (4) = [iterations,
    solve time (us, wall clock), status (ProxQP's QPSolverOutput value; -1: non-finite input;
    -2: not solved, the target lost under "stop"), reference scale (1: B_v_E as given; < 1:
    scaled to be reachable, see ``WholeBodyQp.reference_factor``)], [0, 0, 0, 1] before the
    first update.

    ``loss_policy`` (:data:`LOSS_POLICIES`): with "stop" the command is zero while
    ``tracking`` is 0 (the target lost, or not yet seen). With "hold_fov" the QP runs on: the
    last valid target pose is held in {W} (a discrete state group) and, while ``valid`` is
    0, seen from the current camera pose (a stale camera-frame estimate would keep the FoV
    term turning the camera after the target); a target never seen: see the module
    docstring. ``reference_scaling`` and ``hmc_form``: :class:`WholeBodyQp`.
    The ProxQP solvers' warm starts are the one memory outside the context (they change the
    iterations, not the solution beyond the solver's tolerance).
    """

    def __init__(self, controller: ControllerName = "dt2c", rate_hz: float | None = None,
                 params: PaperParams | None = None, loss_policy: str = "stop",
                 reference_scaling: str = "exact", hmc_form: str = "paper") -> None:
        super().__init__()
        P = params or paper_params()
        rate_hz = P.experiments.qp_rate_hz if rate_hz is None else rate_hz
        if not rate_hz > 0.0:
            raise ValueError(f"WholeBodyController: rate_hz must be > 0, got {rate_hz}")
        if loss_policy not in LOSS_POLICIES:
            raise ValueError(f"WholeBodyController: loss_policy must be one of "
                             f"{LOSS_POLICIES}, got {loss_policy!r}")
        self._stop_when_lost = loss_policy == "stop"
        self._qp = WholeBodyQp(controller, P, reference_scaling, hmc_form)
        self._command_lower = self._qp.policy.x_lower[:N]
        self._command_upper = self._qp.policy.x_upper[:N]
        self._logged = False
        self._robot_state = self.DeclareVectorInputPort("robot_state", 2 * N)
        self._B_v_E = self.DeclareVectorInputPort("B_v_E", 6)
        self._measurement = TargetMeasurementInputs(self, with_time=False)
        self._tracking = self.DeclareVectorInputPort("tracking", 1)
        self._command = self.DeclareDiscreteState(N)
        self._failures = self.DeclareDiscreteState(1)
        self._info = self.DeclareDiscreteState([0.0, 0.0, 0.0, 1.0])  # nothing scaled yet
        self._target = self.DeclareDiscreteState(13)
        self._target_memory = np.zeros(13)  # a known target's value of that group
        self._target_memory[_TARGET_KNOWN] = 1.0
        self._X_WT_rows = self._target_memory[_TARGET_POSE].reshape(3, 4)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self._velocity_command = self.DeclareStateOutputPort("velocity_command", self._command)
        self._failures_out = self.DeclareStateOutputPort("failures", self._failures)
        self._qp_info = self.DeclareStateOutputPort("qp_info", self._info)

    @property
    def controller(self) -> str:
        return self._qp.policy.name

    def _update(self, context: Context, discrete_state: DiscreteValues) -> EventStatus:
        if self._stop_when_lost and not self._tracking.Eval(context)[0] > 0.5:
            discrete_state.set_value(self._command, _ZEROS_N)
            discrete_state.set_value(self._info, _STOPPED_INFO)
            return _SUCCEEDED
        q = self._robot_state.Eval(context)[:N]
        X_CT = X_WT = None
        if self._measurement.is_valid(context):
            X_CT = self._measurement.X_CT.Eval(context).GetAsMatrix4()
        else:  # the update starts from the context's values: the memory is there
            memory = discrete_state.get_value(self._target)
            if memory[_TARGET_KNOWN] > 0.5:
                X_WT = np.eye(4)
                X_WT[:3] = memory[_TARGET_POSE].reshape(3, 4)
        solution = self._qp.step(q, self._B_v_E.Eval(context), X_CT, X_WT)
        discrete_state.set_value(self._command, np.minimum(  # np.clip, without its wrapper
            np.maximum(solution.qdot, self._command_lower), self._command_upper))
        discrete_state.set_value(self._info, [
            solution.iterations, solution.solve_us, solution.status, solution.reference_scale])
        if solution.ok:
            if X_CT is not None:
                np.matmul(solution.X_WC[:3], X_CT, out=self._X_WT_rows)  # X_WT[:3]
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
                             "logged)", self.controller, context.get_time(), what)
        return _SUCCEEDED
