"""The detectability task of vDT²C (ours, docs/vdt2c.md): what keeps the marker board
detectable, as functions of the estimated target pose X_CT and the robot's kinematics.

Three angles, each with its Jacobian with respect to the 9 joint rates qdot (the base-frame
convention of :mod:`dt2c_drake.control.kinematics`), for a target at rest (its motion is the
PBVS feedforward's business, eq. 14):

- the viewing angle alpha, between the board's normal z_T and the line of sight from {T} to
  {C}: cos alpha = n . l, n = C_R_T e_z, l = -C_p_T / d, d = ||C_p_T||. With v_C the
  camera's linear velocity, l_dot = (I - l l^T) v_C / d, so (V1)
      alpha_dot = -u . v_C / d,   u = (n - cos(alpha) l) / sin(alpha),
  u the unit vector normal to l toward n: only the camera's motion across the line of sight
  turns the board toward it, never its rotation.
- the image angles of {T}, phi_x = atan2(x, z) and phi_y = atan2(y, z) of C_p_T = (x, y, z).
  With C_p_T_dot = -v_C + [C_p_T]x omega_C (V2),
      phi_x_dot = (z x_dot - x z_dot) / (x^2 + z^2),  phi_y_dot = (z y_dot - y z_dot) / (y^2 + z^2).

v_C = J_vC qdot, J_vC = J_vE + [C_p_CE]x J_w (the camera's origin on the flange's body), with
the rows of B_J_E rotated into {C}; omega_C = J_w qdot.

Each angle s has an upper limit s_max (the detector's viewing-angle limit, the image's half
fields of view) and a velocity damper in NEO's form, as the paper's eq. (3) for the joints:
within rho_i of the limit, s_dot <= eta (rho - rho_s) / (rho_i - rho_s), rho = s_max - s (V3).
:func:`detectability_rows` writes them as rows A qdot <= b of the QP. The soft term whose
weight rises as alpha nears the limit (V4) is in vDT²C's policy
(:func:`~dt2c_drake.control.policies.vdt2c_policy`).
"""

import dataclasses
import math

import numpy as np

from dt2c_drake.floatmath import Rows3, Vec3, cross, mat_vec, norm
from dt2c_drake.perception.camera_model import fov_y_rad
from dt2c_drake.perception.config import VisionConfig

N_ROWS = 3  # the dampers: viewing angle, horizontal and vertical image angle
# An inactive row: 0 qdot <= 1, always satisfied (ProxQP's dense solver keeps a fixed size).
_INACTIVE_BOUND = 1.0
_MIN_SQUARED_M = 1e-12  # below (1 um)^2 from the optical axis's plane: the angles undefined


@dataclasses.dataclass(frozen=True)
class DetectabilityLimits:
    """Where the detector stops seeing the board (radians): ``max_view_angle``, the viewing
    angle beyond which markers are not found (measured: ``projected.max_view_angle_deg``);
    ``half_fov_x``, ``half_fov_y``: the image's half fields of view."""

    max_view_angle: float
    half_fov_x: float
    half_fov_y: float

    @classmethod
    def from_vision(cls, vision: VisionConfig) -> "DetectabilityLimits":
        """From a vision configuration (a scenario's ``vision()``, or the project's
        ``vision_config()``): its detector's viewing-angle limit and its camera's fields of
        view."""
        camera = vision.camera
        return cls(math.radians(vision.projected.max_view_angle_deg),
                   math.radians(camera.fov_x_deg) / 2.0, fov_y_rad(camera) / 2.0)


@dataclasses.dataclass(slots=True)
class Detectability:
    """The three angles (rad) at one step and their Jacobians, the rows of ``J`` (3 x 9):
    alpha, phi_x, phi_y (see the module docstring); ``d`` the distance to {T}."""

    alpha: float
    phi_x: float
    phi_y: float
    J: np.ndarray
    d: float

    @property
    def J_alpha(self) -> np.ndarray:
        return self.J[0]

    @property
    def J_phi_x(self) -> np.ndarray:
        return self.J[1]

    @property
    def J_phi_y(self) -> np.ndarray:
        return self.J[2]


def detectability(B_J_E: np.ndarray, R_BC: Rows3, C_p_CE: Vec3, X_CT: np.ndarray
                  ) -> Detectability | None:
    """The angles and their Jacobians for the target pose ``X_CT`` (4 x 4); None where they
    are undefined ({T} on the camera's optical centre or in its image plane, z <= 0 and
    x = 0 or y = 0: no damper can act there).

    ``B_J_E`` (6 x 9): the flange's Jacobian [linear; angular] in {B}; ``R_BC``: the camera's
    orientation in {B} (rows); ``C_p_CE``: the flange's origin in {C}.

    Each Jacobian is a row k = [k_v, k_w] on the camera twist [v_C; omega_C] in {C}, mapped
    through J_vC = C_J_vE + [C_p_CE]x C_J_w (s^T [a]x = (s x a)^T) and C_J = C_R_B B_J_E:
    J_s = [R_BC k_v, R_BC k_w] B_J_E, one product for the three. Floats but for that."""
    (_, _, r02, x), (_, _, r12, y), (_, _, r22, z), _ = X_CT.tolist()
    d = norm((x, y, z))
    if x * x + z * z < _MIN_SQUARED_M or y * y + z * z < _MIN_SQUARED_M:
        return None
    n = (r02, r12, r22)  # z_T in {C}
    los = (-x / d, -y / d, -z / d)  # l, the line of sight from {T} to {C}
    cos_alpha = max(-1.0, min(1.0, n[0] * los[0] + n[1] * los[1] + n[2] * los[2]))
    alpha = math.acos(cos_alpha)
    sin_alpha = math.sin(alpha)
    rows: list[tuple[Vec3, Vec3]] = []
    if sin_alpha > 1e-9:  # (V1): alpha_dot = -u . v_C / d; at alpha = 0 no direction is down
        k = -1.0 / (d * sin_alpha)
        u = tuple(k * (n_i - cos_alpha * l_i) for n_i, l_i in zip(n, los, strict=True))
        rows.append((u, cross(u, C_p_CE)))
    else:
        rows.append(((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    # (V2): C_p_T_dot = -v_C + [p]x omega = -(C_J_vE + [p_CE]x C_J_w) + [p]x C_J_w
    p_rel = (x - C_p_CE[0], y - C_p_CE[1], z - C_p_CE[2])
    for g in ((z / (x * x + z * z), 0.0, -x / (x * x + z * z)),
              (0.0, z / (y * y + z * z), -y / (y * y + z * z))):
        rows.append(((-g[0], -g[1], -g[2]), cross(g, p_rel)))
    K = np.array([mat_vec(R_BC, k_v) + mat_vec(R_BC, k_w) for k_v, k_w in rows])
    return Detectability(alpha, math.atan2(x, z), math.atan2(y, z), K @ B_J_E, d)


def velocity_damper(rho: float, rho_i: float, rho_s: float, eta: float) -> float | None:
    """(V3): the largest rate toward a limit at distance ``rho`` from it,
    eta (rho - rho_s) / (rho_i - rho_s), or None beyond the influence distance ``rho_i``."""
    if rho >= rho_i:
        return None
    return eta * (rho - rho_s) / (rho_i - rho_s)


def eased(bound: float, fastest: float, easing: float) -> float:
    """A damper's bound a . qdot <= ``bound``, eased where the joints' box cannot meet it:
    to no less than the fraction ``easing`` (``whole_body_qp.damper_easing``) of its fastest
    reachable rate ``fastest`` (the least a . qdot over the box), so that the row alone is
    satisfiable with room to spare."""
    return max(bound, easing * fastest)


def detectability_rows(det: Detectability, limits: DetectabilityLimits, rho_i: float,
                       rho_s: float, eta: float, image_rho_i: float, image_rho_s: float,
                       lower: np.ndarray, upper: np.ndarray, A: np.ndarray, b: np.ndarray,
                       easing: float) -> int:
    """Fills ``A`` (3 x 9) and ``b`` (3) with the dampers (V3) A qdot <= b of the viewing angle
    (``rho_i``, ``rho_s``) and of the image angles on the side {T} is toward
    (``image_rho_i``, ``image_rho_s``), all with gain ``eta``; an inactive row is
    0 qdot <= 1. Returns the number of active rows.

    A damper that asks for more than the joints' box [``lower``, ``upper``] can deliver
    (beyond rho_s the bound is negative) is :func:`eased` by ``easing``."""
    sign_x = 1.0 if det.phi_x >= 0.0 else -1.0
    sign_y = 1.0 if det.phi_y >= 0.0 else -1.0
    bounds = (velocity_damper(limits.max_view_angle - det.alpha, rho_i, rho_s, eta),
              velocity_damper(limits.half_fov_x - abs(det.phi_x), image_rho_i, image_rho_s,
                              eta),
              velocity_damper(limits.half_fov_y - abs(det.phi_y), image_rho_i, image_rho_s,
                              eta))
    if bounds == (None, None, None):
        A.fill(0.0)
        b.fill(_INACTIVE_BOUND)
        return 0
    np.multiply(det.J, ((1.0,), (sign_x,), (sign_y,)), out=A)
    fastest = np.minimum(A * lower, A * upper).sum(axis=1).tolist()
    active = 0
    for k, bound in enumerate(bounds):
        if bound is None:
            A[k] = 0.0
            b[k] = _INACTIVE_BOUND
        else:
            b[k] = eased(bound, fastest[k], easing)
            active += 1
    return active
