"""Controller-side kinematics of the mobile manipulator (Sec. IV): arrays in, arrays out.

:class:`RobotKinematics` evaluates, for the robot's 9 positions q = [x_W, y_W, yaw, q_a (6)],
everything the whole-body QP needs, on one context of the robot kinematics plant
(``models.make_robot_kinematics_plant``) that is reused every call:

- ``B_J_E`` (6 x 9): geometric Jacobian of the origin of {E}, rows [linear; angular],
  expressed in {B}, for the velocity of {E} in {W}. The base's virtual joints are taken in
  the CURRENT base frame (re-rooted at q_b = 0): its columns are B's x axis, B's y axis and
  [z x B_p_E; z], i.e. the Jacobian w.r.t. [v_x^B, v_y^B, yaw rate, qdot_a], the ordering and
  frame of the plant's ``velocity_command``. It depends on q_a only.
- ``X_WB``, ``X_BE``, ``X_BC`` (4 x 4): the base pose in {W}, the flange and camera poses in {B}.
- ``m_t = sqrt(det(J_T J_T^T))``: the arm's translational manipulability (Yoshikawa; the
  paper prints the exponent -0.5, our reading is +0.5), J_T the linear rows of the arm
  columns of ``B_J_E``; ``J_m`` (6): its gradient w.r.t. q_a through the manipulator Hessian
  (Haviland & Corke), so that m_t_dot = J_m . qdot_a.
- ``theta_eps = atan2(y, x)`` of B_p_E, the base-to-end-effector angle of the term epsilon.
"""

import dataclasses
import functools
import math

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable

from dt2c_drake.models import (
    BASE_FRAME,
    CAMERA_FRAME,
    FLANGE_FRAME,
    N_BASE,
    N,
    joint_position_limits,
    make_robot_kinematics_plant,
)

# Below this m_t the arm is treated as singular: J_m = 0 (sqrt(det) has no finite gradient there).
_SINGULAR_M_T = 1e-9


@dataclasses.dataclass
class KinematicsResult:
    """The kinematic quantities at one q (see the module docstring)."""

    B_J_E: np.ndarray
    X_WB: np.ndarray
    X_BE: np.ndarray
    X_BC: np.ndarray
    m_t: float
    J_m: np.ndarray
    theta_eps: float


@functools.cache
def _hessian_gather(n: int) -> np.ndarray:
    """Indices into vec([Jv; w]) (6 x n, row-major) of the four factors of
    (w_a x Jv_b)_k = w[k+1, a] Jv[k+2, b] - w[k+2, a] Jv[k+1, b] (row indices mod 3), for
    every (j, k, i) with a = min(i, j), b = max(i, j): shape (4, n, 3, n)."""
    j, k, i = np.meshgrid(np.arange(n), np.arange(3), np.arange(n), indexing="ij")
    a, b = np.minimum(i, j), np.maximum(i, j)
    row_1, row_2 = (k + 1) % 3 * n, (k + 2) % 3 * n  # offsets of rows k+1, k+2 of Jv
    w = 3 * n  # w is rows 3-5
    return np.stack([w + row_1 + a, row_2 + b, w + row_2 + a, row_1 + b])


def translational_hessian(J: np.ndarray) -> np.ndarray:
    """Linear rows of the manipulator Hessian of a revolute serial chain (Haviland & Corke).

    ``J`` (6 x n): the chain's geometric Jacobian [Jv; w] in its root frame, columns in joint
    order. Returns ``H`` (n, 3, n) with ``H[j] = d Jv / d q_j``: its column i is
    w_min(i,j) x Jv_max(i,j). Vectorised: one gather and one product, no loop.
    """
    f = J.ravel()[_hessian_gather(J.shape[1])]
    return f[0] * f[1] - f[2] * f[3]


def manipulability_and_gradient(Jv: np.ndarray, H: np.ndarray) -> tuple[float, np.ndarray]:
    """m = sqrt(det(A)), A = Jv Jv^T, and J_m[j] = m vec(Jv H_j^T) . vec(A^-1) (Haviland &
    Corke), i.e. J_m[j] = sum(adj(A) Jv * H[j]) / m.

    ``Jv`` (3 x n), ``H`` (n, 3, n) from :func:`translational_hessian`. At a singularity
    (m below 1e-9) the gradient is returned as zeros.
    """
    (a, b, c), (_, d, e), (_, _, f) = (Jv @ Jv.T).tolist()  # symmetric
    adj = np.array([[d * f - e * e, c * e - b * f, b * e - c * d],
                    [c * e - b * f, a * f - c * c, b * c - a * e],
                    [b * e - c * d, b * c - a * e, a * d - b * b]])
    det = a * adj[0, 0] + b * adj[0, 1] + c * adj[0, 2]
    m = math.sqrt(det) if det > 0.0 else 0.0
    if m < _SINGULAR_M_T:
        return m, np.zeros(H.shape[0])
    n = H.shape[0]
    return m, H.reshape(n, 3 * n) @ (adj @ Jv).ravel() / m


class RobotKinematics:
    """Kinematics of the robot on one reused context of the robot kinematics plant.

    ``q_lower``, ``q_upper`` (9): the joints' position limits (base: +-inf).
    """

    def __init__(self) -> None:
        self.plant, robot = make_robot_kinematics_plant()
        self.q_lower, self.q_upper = joint_position_limits(self.plant, robot)
        self._context = self.plant.CreateDefaultContext()
        self._frame_W = self.plant.world_frame()
        self._frame_B = self.plant.GetFrameByName(BASE_FRAME, robot)
        self._frame_E = self.plant.GetFrameByName(FLANGE_FRAME, robot)
        frame_C = self.plant.GetFrameByName(CAMERA_FRAME, robot)
        # {C} is fixed to {E}: X_EC is a constant of the model.
        self.X_EC = self.plant.CalcRelativeTransform(
            self._context, self._frame_E, frame_C).GetAsMatrix4()
        self._p_EoEo = np.zeros(3)
        self._B_J_E = np.zeros((6, N))
        # Constant base columns in {B}: x and y axes (linear); yaw axis z (angular).
        self._B_J_E[0, 0] = self._B_J_E[1, 1] = self._B_J_E[5, 2] = 1.0

    def compute(self, q: np.ndarray) -> KinematicsResult:
        """All quantities at the robot positions ``q`` (9)."""
        self.plant.SetPositions(self._context, q)
        # Drake's rows are [angular; linear]; measured in {B} (the arm columns), expressed in {B}.
        J_drake = self.plant.CalcJacobianSpatialVelocity(
            self._context, JacobianWrtVariable.kV, self._frame_E, self._p_EoEo,
            self._frame_B, self._frame_B)[:, N_BASE:]
        X_BE = self.plant.CalcRelativeTransform(
            self._context, self._frame_B, self._frame_E).GetAsMatrix4()
        X_WB = self.plant.CalcRelativeTransform(
            self._context, self._frame_W, self._frame_B).GetAsMatrix4()
        J = self._B_J_E.copy()
        J[:3, N_BASE:] = J_drake[3:]
        J[3:, N_BASE:] = J_drake[:3]
        p_BE = X_BE[:3, 3]
        J[0, 2] = -p_BE[1]  # z x p_BE
        J[1, 2] = p_BE[0]
        J_arm = J[:, N_BASE:]
        m_t, J_m = manipulability_and_gradient(J_arm[:3], translational_hessian(J_arm))
        return KinematicsResult(
            B_J_E=J, X_WB=X_WB, X_BE=X_BE, X_BC=X_BE @ self.X_EC, m_t=m_t, J_m=J_m,
            theta_eps=math.atan2(p_BE[1], p_BE[0]))
