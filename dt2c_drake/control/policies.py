"""The cost of the whole-body QP (Sec. IV): DT²C's adaptive weights (eqs. 4, 5, 7 and the
FoV reference of Sec. IV-C), HMC's (Haviland et al., RA-L 2022) and vDT²C's (DT²C's with the
detectability task, ours: docs/vdt2c.md), as a :class:`CostPolicy` that maps the tracking
errors and the kinematics to the QP's weights.
"""

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Literal

import numpy as np

from dt2c_drake.control.detectability import Detectability, DetectabilityLimits
from dt2c_drake.control.kinematics import KinematicsResult, manipulability
from dt2c_drake.control.qp import N_SLACK
from dt2c_drake.floatmath import Rows3, Vec3, axis_angle, mat_vec, norm
from dt2c_drake.models import BASE_YAW, N_BASE, N
from dt2c_drake.params import PaperParams, Vdt2cParams

ControllerName = Literal["dt2c", "hmc", "vdt2c"]
CONTROLLERS: tuple[str, ...] = ("dt2c", "hmc", "vdt2c")


# HMC as the HMC paper writes it (with this robot's bounds and the paper's PBVS reference) or
# as its public example code forms it (hmc_policy).
HMC_FORMS: tuple[str, ...] = ("paper", "public_code")


def sigmoid(x: float, k_sigma: float, d0: float) -> float:
    """sigma(x) = 1 / (1 + exp(-k_sigma (x - d0))) (Sec. IV-B), without overflow."""
    z = k_sigma * (x - d0)
    if z >= 0.0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z)
    return e / (1.0 + e)


def fov_angular_velocity(R_BC: Rows3, B_e_p: Vec3, k_fov: float) -> Vec3:
    """B_omega_E,FOV (3, floats) that turns {C} toward the FoV frame {F} (Sec. IV-C).

    ``R_BC``: the camera orientation in {B}; ``B_e_p`` = B_p_T - B_p_C, the target seen from
    the camera, in {B}. {F}: z_F = e_p / ||e_p||, x_F = (-z_B) x z_F normalised,
    y_F = z_F x x_F (its y axis as close as possible to the base's downward direction, like
    the camera's). With (theta, u) the axis-angle of F_R_C = exp(theta [u]x),
    C_omega = -k_fov theta u turns {C} toward {F}: u is the same vector in {F} and {C}
    (F_R_C u = u) and commutes with F_R_C, so d/dt F_R_C = F_R_C [C_omega]x =
    exp(theta [u]x) [-k_fov theta u]x: the same axis with theta_dot = -k_fov theta.
    {C} and {E} share the angular velocity: B_omega_E,FOV = B_R_C C_omega_E,FOV.
    Zero when the target is at the camera or straight above or below it (z_F parallel to
    z_B: {F} undefined). ``R_BC`` as rows, ``B_e_p`` as three floats (arrays work too, at the
    cost of numpy scalars).
    """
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
    detectability: Detectability | None = None  # if the policy has the task and {T} is seen


@dataclasses.dataclass(slots=True)
class CostWeights:
    """The diagonal weights of W and h of W_FOV (7c): Lambda_q = diag(base (3 entries),
    arm (6)), Lambda_delta = diag(delta_linear (3), delta_angular (3)); vDT²C's soft
    viewing-angle term (V4): h_view (d J_alpha qdot - view_rate)^2."""

    base: float
    arm: float
    delta_linear: float
    delta_angular: float
    h: float
    h_view: float = 0.0
    view_rate: float = 0.0  # d alpha_dot* (m/s)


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
    # vDT²C's detectability task: its gains and the detector's limits (None: no task).
    detectability: Vdt2cParams | None = None
    limits: DetectabilityLimits | None = None


def dt2c_weights(params: PaperParams, errors: TrackingErrors) -> CostWeights:
    """DT²C's adaptive weights (7a)-(7c)."""
    p = params.whole_body_qp
    e_p_star, e_p = norm(errors.B_e_p_star), norm(errors.B_e_p)
    return CostWeights(
        base=p.w_b / (e_p_star + p.mu),  # (7a)
        arm=p.w_a,
        delta_linear=p.M,
        # (7b): g = M (1 - sigma(||e_p||)) = M sigma reflected about d0, floored
        delta_angular=max(p.M * sigmoid(-e_p, p.k_sigma, -p.d0), p.g_floor),
        h=p.w_fov * sigmoid(e_p, p.k_sigma, p.d0))  # (7c)


def dt2c_policy(params: PaperParams) -> CostPolicy:
    """DT²C's adaptive weights (7a)-(7c), epsilon and the FoV term (Sec. IV-B, IV-C)."""
    p = params.whole_body_qp
    return CostPolicy(
        name="dt2c", weights=functools.partial(dt2c_weights, params), eps_gain=p.w_eps,
        eta=p.eta, rho_s=p.rho_s, rho_i=p.rho_i, x_lower=np.asarray(p.kappa_minus, dtype=float),
        x_upper=np.asarray(p.kappa_plus, dtype=float), fov_gain=p.k_fov)


def vdt2c_policy(params: PaperParams, limits: DetectabilityLimits) -> CostPolicy:
    """vDT²C: DT²C's policy and, where {T} is seen, the detectability task (docs/vdt2c.md):
    the dampers (V3) of the viewing angle and the image angles against ``limits``, and the
    soft viewing-angle term (V4), weighted like (7c): h_view = w_view s_v sigma(||e_p||),
    s_v = sigma(alpha; k_view_sigma, alpha_0) with alpha_0 = the limit - rho_i. The FoV task
    leads while the board faces the camera (s_v ~ 0), the detectability task as alpha nears
    the limit, the pose task near {C*} (sigma(||e_p||) ~ 0)."""
    p, v = params.whole_body_qp, params.vdt2c
    alpha_0 = limits.max_view_angle - v.rho_i

    def weights(errors: TrackingErrors) -> CostWeights:
        w = dt2c_weights(params, errors)
        det = errors.detectability
        if det is not None:
            pose_far = sigmoid(norm(errors.B_e_p), p.k_sigma, p.d0)  # sigma(||e_p||), as h
            w.h_view = v.w_view * sigmoid(det.alpha, v.k_view_sigma, alpha_0) * pose_far
            w.view_rate = -det.d * v.k_view * max(det.alpha - alpha_0, 0.0)
        return w

    return dataclasses.replace(dt2c_policy(params), name="vdt2c", weights=weights,
                               detectability=v, limits=limits)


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


def make_policy(controller: ControllerName, params: PaperParams, hmc_form: str = "paper",
                limits: DetectabilityLimits | None = None) -> CostPolicy:
    """The policy called ``controller`` (:data:`CONTROLLERS`; HMC in ``hmc_form``; vDT²C
    against the detector's ``limits``, required for it)."""
    if controller == "dt2c":
        return dt2c_policy(params)
    if controller == "hmc":
        return hmc_policy(params, hmc_form)
    if controller == "vdt2c":
        if limits is None:
            raise ValueError("the vdt2c policy needs the detector's limits")
        return vdt2c_policy(params, limits)
    raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
