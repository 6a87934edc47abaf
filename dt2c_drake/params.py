"""The paper's parameters (Tables II-III, Secs. IV-VI) as typed dataclasses.

The numbers live only in ``dt2c_drake/data/paper_parameters.yaml``; the defaults below are
deliberately absent (NaN / empty) so that a number can never silently come from code.
Use :func:`paper_params` everywhere. (No ``from __future__ import annotations`` in schema
modules: pydrake's YAML reader needs the field types as real types.)
"""


import dataclasses
import functools
import math
from pathlib import Path

import numpy as np

from dt2c_drake.config import load_typed

PAPER_PARAMETERS_FILE = Path(__file__).parent / "data" / "paper_parameters.yaml"

_NAN = math.nan


def _nan_list() -> list[float]:
    return []


@dataclasses.dataclass
class FramesParams:
    """The desired camera frame {C*} relative to the target frame {T} (Sec. VI)."""

    T_R_Cstar: list[list[float]] = dataclasses.field(default_factory=list)
    T_t_Cstar: list[float] = dataclasses.field(default_factory=_nan_list)

    def X_TCstar(self) -> np.ndarray:
        """The 4x4 homogeneous transform T_T_C*."""
        X = np.eye(4)
        X[:3, :3] = np.asarray(self.T_R_Cstar, dtype=float)
        X[:3, 3] = np.asarray(self.T_t_Cstar, dtype=float)
        return X


@dataclasses.dataclass
class WholeBodyQpParams:
    """DT2C's QP, Table III and eqs. (1)-(7)."""

    M: float = _NAN
    mu: float = _NAN
    eta: float = _NAN
    rho_s: float = _NAN
    rho_i: float = _NAN
    w_b: float = _NAN
    w_a: float = _NAN
    k_sigma: float = _NAN
    d0: float = _NAN
    w_fov: float = _NAN
    w_eps: float = _NAN
    k_fov: float = _NAN
    kappa_plus: list[float] = dataclasses.field(default_factory=_nan_list)
    kappa_minus: list[float] = dataclasses.field(default_factory=_nan_list)
    g_floor: float = _NAN
    # Ours, not the paper's: ProxQP's absolute tolerance, primal-infeasibility tolerance,
    # iteration cap and cap on the inner iterations of each outer one (every controller).
    qp_eps_abs: float = _NAN
    qp_eps_primal_inf: float = _NAN
    qp_max_iter: int = 0
    qp_max_iter_in: int = 0
    # Ours: the linear program of the largest feasible reference factor (reference_scaling
    # "exact"): ProxQP's tolerances, iteration cap and the regularisation of its variables.
    scale_lp_eps_abs: float = _NAN
    scale_lp_eps_infeasible: float = _NAN
    scale_lp_max_iter: int = 0
    scale_lp_regularization: float = _NAN
    scale_lp_certificate: float = _NAN
    scale_lp_vertex_tolerance: float = _NAN
    scale_lp_vertex_max_pivots: int = 0
    scale_margin: float = _NAN
    # Ours: the fraction of the box's fastest rate an unreachable damper is eased to.
    damper_easing: float = _NAN


@dataclasses.dataclass
class HmcParams:
    """The HMC baseline (Haviland et al., RA-L 2022): the weights of its public code, and
    that code's post-solve rescale (used by ``hmc_form: public_code`` only)."""

    w_arm: float = _NAN
    w_base: float = _NAN
    w_slack: float = _NAN
    k_eps: float = _NAN
    eta: float = _NAN
    rho_s: float = _NAN
    rho_i: float = _NAN
    slack_bound: float = _NAN
    e_floor: float = _NAN
    # The public example's post-solve rescale of qdot (hmc_form "public_code" only).
    rescale_far_m: float = _NAN
    rescale_far_gain: float = _NAN
    rescale_near_factor: float = _NAN


@dataclasses.dataclass
class Vdt2cParams:
    """vDT²C's detectability task (ours, docs/vdt2c.md): the velocity dampers (V3) of the
    viewing angle and of the image angles, and the soft viewing-angle term (V4). The
    viewing-angle limit itself is the detector's, measured (vision.yaml,
    ``projected.max_view_angle_deg``)."""

    eta: float = _NAN  # rad/s: the dampers' gain
    rho_i: float = _NAN  # rad: the viewing-angle damper's influence distance
    rho_s: float = _NAN  # rad: its stopping distance
    image_rho_i: float = _NAN  # rad: the image-angle dampers' influence distance
    image_rho_s: float = _NAN  # rad: their stopping distance
    w_view: float = _NAN  # the soft term's weight on the camera's velocity across the sight line
    k_view_sigma: float = _NAN  # 1/rad: its sigmoid's steepness in alpha
    k_view: float = _NAN  # 1/s: its desired rate alpha_dot* = -k_view (alpha - alpha_0)


@dataclasses.dataclass
class KlParams:
    """k_l: quadratic, constant and hyperbolic pieces (Table II)."""

    a_l: float = _NAN
    b_l: float = _NAN
    c_l: float = _NAN
    k_l_max: float = _NAN
    a_h: float = _NAN
    b_h: float = _NAN


@dataclasses.dataclass
class KflParams:
    """k_fl = min(Gamma_1 Gamma_2, k_fl_max): two flat-top trapezoids (Table II)."""

    t_min: float = _NAN
    t_low: float = _NAN
    t_high: float = _NAN
    t_max: float = _NAN
    v_min: float = _NAN
    v_low: float = _NAN
    v_high: float = _NAN
    v_max: float = _NAN
    k_fl_max: float = _NAN


@dataclasses.dataclass
class KoParams:
    """k_o = min(a_o theta^2 + b_o |theta| + c_o, k_o_max) (Table II)."""

    a_o: float = _NAN
    b_o: float = _NAN
    c_o: float = _NAN
    k_o_max: float = _NAN


@dataclasses.dataclass
class RecoveryParams:
    """Ours: the phases of ``loss_policy: recover`` (:mod:`dt2c_drake.control.recovery`)."""

    coast_s: float = _NAN
    search_s: float = _NAN


@dataclasses.dataclass
class PbvsParams:
    k_l: KlParams = dataclasses.field(default_factory=KlParams)
    k_fl: KflParams = dataclasses.field(default_factory=KflParams)
    k_o: KoParams = dataclasses.field(default_factory=KoParams)
    # Ours, not the paper's: without a valid measurement for longer than this the servo
    # outputs zero (the paper's "target lost" behaviour).
    lost_timeout_s: float = _NAN
    recovery: RecoveryParams = dataclasses.field(default_factory=RecoveryParams)


@dataclasses.dataclass
class KalmanParams:
    """The constant-acceleration Kalman filter, eqs. (9)-(13)."""

    r: float = _NAN
    a_s: float = _NAN
    b_s: float = _NAN
    # Ours, not the paper's: the initial covariance diag(r, p0_velocity_std^2,
    # p0_acceleration_std^2) per axis, and the measurement gap after which the filter restarts.
    p0_velocity_std: float = _NAN
    p0_acceleration_std: float = _NAN
    reset_timeout_s: float = _NAN


@dataclasses.dataclass
class IpvsParams:
    """Ours (the paper's future work): IPVS's interacting multiple models of the target
    vehicle's planar motion in {W} (:mod:`dt2c_drake.estimation.imm`), constant velocity (CV)
    and coordinated turn (CT) on the state [x, y, psi, v, omega].

    Process noise: white longitudinal acceleration ``acceleration_std`` (m/s^2, both models),
    white heading rate ``cv_heading_rate_std`` (rad/s, CV), white yaw acceleration
    ``ct_yaw_acceleration_std`` (rad/s^2, CT), and in both a velocity ``frame_drift_std``
    (m/s) of the position in any direction: the drift of the odometry's frame against {W},
    which moves a still vehicle sideways to its heading. Mode switching: mean sojourn times
    ``sojourn_s`` [CV, CT] (s). Measurement noise grows with the distance d to the board:
    position std ``position_std_base_m`` + ``position_std_per_m`` d, heading std
    ``heading_std_base_rad`` + ``heading_std_per_m`` d. Initial std of the speed and turn
    rate ``p0_speed_std``, ``p0_turn_rate_std``. A measurement whose innovation's squared
    Mahalanobis distance exceeds ``gate_chi2`` is rejected; after ``gate_max_rejections``
    in a row the filter restarts from the next one. ``z_window``: the board's height is the
    mean of at most this many measurements."""

    acceleration_std: float = _NAN
    cv_heading_rate_std: float = _NAN
    ct_yaw_acceleration_std: float = _NAN
    frame_drift_std: float = _NAN
    sojourn_s: list[float] = dataclasses.field(default_factory=_nan_list)
    position_std_base_m: float = _NAN
    position_std_per_m: float = _NAN
    heading_std_base_rad: float = _NAN
    heading_std_per_m: float = _NAN
    p0_speed_std: float = _NAN
    p0_turn_rate_std: float = _NAN
    gate_chi2: float = _NAN
    gate_max_rejections: int = 0
    z_window: int = 0


@dataclasses.dataclass
class VisionParams:
    """Sec. III: the distance-dependent low-pass is off below ``no_filter_below_m``."""

    no_filter_below_m: float = _NAN


@dataclasses.dataclass
class ExperimentParams:
    """Sec. VI: scenario figures and the metrics' tolerances."""

    qp_rate_hz: float = _NAN
    static_initial_distance_m: float = _NAN
    dynamic_initial_distance_m: float = _NAN
    dynamic_hold_s: float = _NAN
    dynamic_duration_s: float = _NAN
    dynamic_peak_speed_mps: float = _NAN
    settling_tolerance_position_m: float = _NAN
    settling_tolerance_angle_deg: float = _NAN
    runs_per_strategy: int = 0
    # Ours, not the paper's: the success criterion (target never undetected for longer
    # than success_lost_max_s; at the end e_p* < success_position_m, |yaw| < success_yaw_deg).
    success_lost_max_s: float = _NAN
    success_position_m: float = _NAN
    success_yaw_deg: float = _NAN


@dataclasses.dataclass
class BaseAccelerationLimits:
    """The base controller's acceleration limits on its command (m/s^2, rad/s^2)."""

    linear_acceleration: float = _NAN  # while the speed along x or y grows
    linear_deceleration: float = _NAN  # while it falls
    yaw_acceleration: float = _NAN


@dataclasses.dataclass
class CommandWatchdogParams:
    """Ours: the robot-side watchdog on the velocity command (like MoveIt Servo's): a command
    older than ``timeout_s`` (s) is stale, and the robot then decelerates to rest, the base
    within its deceleration limits, the arm's joints at ``arm_deceleration`` (rad/s^2)."""

    timeout_s: float = _NAN
    arm_deceleration: float = _NAN


@dataclasses.dataclass
class OdometryParams:
    """Ours: the errors of the base's odometry (:mod:`dt2c_drake.sim.odometry`): each
    displacement measured in the base frame is scaled by ``1 + scale_error`` (x, y), the yaw
    drifts at ``yaw_rate_bias`` (rad/s), and both random-walk with the noise densities
    ``translation_noise_density`` (m/sqrt(s)) and ``yaw_noise_density`` (rad/sqrt(s))."""

    scale_error: list[float] = dataclasses.field(default_factory=_nan_list)
    yaw_rate_bias: float = _NAN
    translation_noise_density: float = _NAN
    yaw_noise_density: float = _NAN


@dataclasses.dataclass
class RobotParams:
    """Published data of the paper's robot (Sec. VI) that its text does not give, our
    watchdog on its command and the errors of its odometry."""

    base_acceleration_limits: BaseAccelerationLimits = dataclasses.field(
        default_factory=BaseAccelerationLimits)
    command_watchdog: CommandWatchdogParams = dataclasses.field(
        default_factory=CommandWatchdogParams)
    odometry: OdometryParams = dataclasses.field(default_factory=OdometryParams)


@dataclasses.dataclass
class CollisionParams:
    """Ours (the paper's future work): NEO's velocity dampers against collisions
    (:mod:`dt2c_drake.control.collision`): gain ``xi`` (m/s), influence distance ``d_i`` and
    stopping distance ``d_s`` (m); at most ``max_rows`` pairs (the closest) per step; a
    target closing in, at its distance ``look_ahead_s`` (s) later; once the target is lost,
    the vehicle carried on for ``guard_horizon_s`` (s)
    (:func:`~dt2c_drake.control.controller.carried_target`)."""

    xi: float = _NAN
    d_i: float = _NAN
    d_s: float = _NAN
    max_rows: int = 0
    look_ahead_s: float = _NAN
    guard_horizon_s: float = _NAN


@dataclasses.dataclass
class PaperParams:
    frames: FramesParams = dataclasses.field(default_factory=FramesParams)
    robot: RobotParams = dataclasses.field(default_factory=RobotParams)
    whole_body_qp: WholeBodyQpParams = dataclasses.field(default_factory=WholeBodyQpParams)
    hmc: HmcParams = dataclasses.field(default_factory=HmcParams)
    vdt2c: Vdt2cParams = dataclasses.field(default_factory=Vdt2cParams)
    collision: CollisionParams = dataclasses.field(default_factory=CollisionParams)
    pbvs: PbvsParams = dataclasses.field(default_factory=PbvsParams)
    kalman: KalmanParams = dataclasses.field(default_factory=KalmanParams)
    ipvs: IpvsParams = dataclasses.field(default_factory=IpvsParams)
    vision: VisionParams = dataclasses.field(default_factory=VisionParams)
    experiments: ExperimentParams = dataclasses.field(default_factory=ExperimentParams)


def load_paper_params(filename: str | Path = PAPER_PARAMETERS_FILE) -> PaperParams:
    """Loads a parameter file of the same schema (e.g. a tuned copy)."""
    return load_typed(PaperParams, filename)


@functools.cache
def paper_params() -> PaperParams:
    """The paper's parameters, loaded once from the package's YAML file."""
    return load_paper_params()
