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
  (Haviland & Corke), so that m_t_dot = J_m . qdot_a (:func:`translational_manipulability`,
  which contracts the Hessian of :func:`translational_hessian` without forming it).
- ``theta_eps = atan2(y, x)`` of B_p_E, the base-to-end-effector angle of the term epsilon.
- ``C_v_C_hat`` (given the velocities too): the camera's linear velocity in {W}, expressed in
  {C}, by differential kinematics (J v), for the PBVS's feedforward (eq. 14a).

:class:`ControllerKinematics` is the LeafSystem that evaluates them once per control period
for both the PBVS and the whole-body controller.

Speed: this runs at the control rate between plant steps that evict the caches, where every
numpy or pydrake call costs a few microseconds; the small fixed-size algebra is therefore
done on Python floats (``tolist()`` once), with numpy arrays only where they are handed on.
"""


import dataclasses
import functools
import math
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import Context, LeafSystem

from dt2c_drake.floatmath import Rows3, Vec3, all_finite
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


@dataclasses.dataclass(slots=True)
class KinematicsResult:
    """The kinematic quantities at one q (see the module docstring).

    ``X_BE`` and ``X_WB`` are computed when read (from X_BC, X_WC and the constant X_CE):
    the controller needs only X_BC and X_WC."""

    B_J_E: np.ndarray
    X_WC: np.ndarray  # the camera pose in {W} (4 x 4)
    X_BC: np.ndarray
    R_BC: Rows3  # the rotation of X_BC as rows of floats
    m_t: float
    J_m: np.ndarray
    theta_eps: float
    X_CE: np.ndarray  # constant: {E} in {C}
    q: np.ndarray  # the positions they were evaluated at (9)
    C_v_C_hat: Vec3 | None = None  # with the velocities: the camera's velocity in {C}

    @property
    def X_BE(self) -> np.ndarray:
        return self.X_BC @ self.X_CE

    @property
    def X_WB(self) -> np.ndarray:
        X_CB = np.eye(4)
        R_CB = self.X_BC[:3, :3].T
        X_CB[:3, :3] = R_CB
        X_CB[:3, 3] = -R_CB @ self.X_BC[:3, 3]
        return self.X_WC @ X_CB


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


def angular_hessian(J: np.ndarray) -> np.ndarray:
    """Angular rows of the manipulator Hessian of a revolute serial chain (Haviland & Corke):
    ``H[j] = d w / d q_j`` (n, 3, n), column i being w_j x w_i for j < i and zero otherwise
    (a joint turns the axes after it, not those before). ``J`` as for
    :func:`translational_hessian`."""
    w = J[3:].T  # (n, 3): the joint axes
    n = w.shape[0]
    H = np.cross(w[:, None, :], w[None, :, :])  # (j, i, 3): w_j x w_i
    H[np.tril_indices(n)] = 0.0  # i <= j
    return H.transpose(0, 2, 1)


def manipulability(J: np.ndarray) -> tuple[float, np.ndarray]:
    """Yoshikawa's manipulability of all six rows, m = sqrt(det(J J^T)), and its gradient J_m
    (n) through the whole manipulator Hessian (Haviland & Corke): J_m[j] = m vec(J H_j^T) .
    vec((J J^T)^-1). ``J`` (6 x n) as for :func:`translational_hessian`. At a singularity
    (m below 1e-9) the gradient is zeros. (HMC's public code takes this measure; the paper's
    DT²C, the translational one: :func:`translational_manipulability`.)"""
    A = J @ J.T
    det = float(np.linalg.det(A))
    m = math.sqrt(det) if det > 0.0 else 0.0
    if m < _SINGULAR_M_T:
        return m, np.zeros(J.shape[1])
    H = np.concatenate([translational_hessian(J), angular_hessian(J)], axis=1)  # (n, 6, n)
    return m, m * np.einsum("ab,jab->j", np.linalg.solve(A, J), H)


def translational_manipulability(J: np.ndarray | Sequence[Sequence[float]]
                                 ) -> tuple[float, np.ndarray]:
    """m = sqrt(det(A)), A = Jv Jv^T, and its gradient J_m (n) of a revolute chain, in O(n).

    ``J`` (6 x n): the chain's geometric Jacobian [Jv; w] as for
    :func:`translational_hessian`. The same values as
    ``manipulability_and_gradient(J[:3], translational_hessian(J))`` without forming H:
    with M = adj(A) Jv / m and column i of H[j] equal to w_min(i,j) x Jv_max(i,j), the
    scalar triple product splits J_m[j] = sum_i M_i . H[j][:, i] into two running sums,
        J_m[j] = Jv_j . sum_{i<=j} (M_i x w_i) + w_j . sum_{i>j} (Jv_i x M_i).
    At a singularity (m below 1e-9) the gradient is zeros. Python floats throughout (for a
    6-joint arm cheaper than numpy's per-call cost).
    """
    v0, v1, v2, w0, w1, w2 = J.tolist() if isinstance(J, np.ndarray) else J
    a = b = c = d = e = f = 0.0
    for x, y, z in zip(v0, v1, v2, strict=True):
        a += x * x
        b += x * y
        c += x * z
        d += y * y
        e += y * z
        f += z * z
    adj_00, adj_01, adj_02 = d * f - e * e, c * e - b * f, b * e - c * d
    adj_11, adj_12, adj_22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * adj_00 + b * adj_01 + c * adj_02
    m = math.sqrt(det) if det > 0.0 else 0.0
    if m < _SINGULAR_M_T:
        return m, np.zeros(len(v0))
    J_m = []
    JvxM = []  # Jv_i x M_i
    s0 = s1 = s2 = 0.0  # sum_{i<=j} M_i x w_i
    for x, y, z, p, q, r in zip(v0, v1, v2, w0, w1, w2, strict=True):
        M0 = (adj_00 * x + adj_01 * y + adj_02 * z) / m
        M1 = (adj_01 * x + adj_11 * y + adj_12 * z) / m
        M2 = (adj_02 * x + adj_12 * y + adj_22 * z) / m
        s0 += M1 * r - M2 * q
        s1 += M2 * p - M0 * r
        s2 += M0 * q - M1 * p
        J_m.append(x * s0 + y * s1 + z * s2)
        JvxM.append((y * M2 - z * M1, z * M0 - x * M2, x * M1 - y * M0))
    s0 = s1 = s2 = 0.0  # sum_{i>j} Jv_i x M_i
    for j in range(len(J_m) - 1, -1, -1):
        J_m[j] += w0[j] * s0 + w1[j] * s1 + w2[j] * s2
        g0, g1, g2 = JvxM[j]
        s0 += g0
        s1 += g1
        s2 += g2
    return m, np.array(J_m)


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
        self._frame_C = self.plant.GetFrameByName(CAMERA_FRAME, robot)
        # {C} is fixed to {E}: X_EC is a constant of the model.
        X_EC = self.plant.CalcRelativeTransform(self._context, self._frame_E, self._frame_C)
        self.X_EC = X_EC.GetAsMatrix4()
        self._X_CE = X_EC.inverse().GetAsMatrix4()
        self._C_p_E = tuple(self._X_CE[:3, 3].tolist())
        self.C_t_E = tuple(self.plant.CalcRelativeTransform(  # E's origin in {C}
            self._context, self._frame_C, self._frame_E).translation().tolist())
        self._p_EoEo = np.zeros(3)

    def compute(self, x: np.ndarray) -> KinematicsResult:
        """All quantities at the robot positions ``x`` (9); or at the robot state ``x`` (18)
        = [q, v] (v: the plant's, world-frame base rates), then also ``C_v_C_hat``."""
        plant, context = self.plant, self._context
        with_velocities = len(x) == 2 * N
        q = x[:N]
        if with_velocities:
            plant.SetPositionsAndVelocities(context, x)
        else:
            plant.SetPositions(context, x)
        # Drake's rows are [angular; linear]; measured in {B} (the arm columns), expressed in {B}.
        w0, w1, w2, v0, v1, v2 = plant.CalcJacobianSpatialVelocity(
            context, JacobianWrtVariable.kV, self._frame_E, self._p_EoEo,
            self._frame_B, self._frame_B).tolist()
        X_BC = plant.CalcRelativeTransform(context, self._frame_B, self._frame_C).GetAsMatrix4()
        X_WC = plant.CalcRelativeTransform(context, self._frame_W, self._frame_C).GetAsMatrix4()
        (r00, r01, r02, x_BC), (r10, r11, r12, y_BC), (r20, r21, r22, _), _ = X_BC.tolist()
        R_BC = ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22))
        x_CE, y_CE, z_CE = self._C_p_E
        x_BE = x_BC + (r00 * x_CE + r01 * y_CE + r02 * z_CE)  # B_p_E = B_p_C + R_BC C_p_E
        y_BE = y_BC + (r10 * x_CE + r11 * y_CE + r12 * z_CE)
        m_t, J_m = translational_manipulability(
            (v0[N_BASE:], v1[N_BASE:], v2[N_BASE:], w0[N_BASE:], w1[N_BASE:], w2[N_BASE:]))
        # The base columns in {B}: x and y axes (linear), yaw: [z x p_BE; z].
        v0[:N_BASE] = 1.0, 0.0, -y_BE
        v1[:N_BASE] = 0.0, 1.0, x_BE
        v2[:N_BASE] = w0[:N_BASE] = w1[:N_BASE] = 0.0, 0.0, 0.0
        w2[:N_BASE] = 0.0, 0.0, 1.0
        return KinematicsResult(
            B_J_E=np.array((v0, v1, v2, w0, w1, w2)), X_WC=X_WC, X_BC=X_BC, R_BC=R_BC,
            m_t=m_t, J_m=J_m,
            theta_eps=math.atan2(y_BE, x_BE), X_CE=self._X_CE, q=q,
            C_v_C_hat=None if not with_velocities else tuple(self._frame_C.CalcSpatialVelocity(
                context, self._frame_W, self._frame_C).translational().tolist()))


class ControllerKinematics(LeafSystem):
    """The robot's kinematics, evaluated once per control period for every controller stage.

    Input ``robot_state`` (18) = [q, v]; output ``kinematics``: a :class:`KinematicsResult`
    at that state (with ``C_v_C_hat``), or None if the state is not finite. The output is
    computed when pulled and cached on its input: the PBVS's and the whole-body controller's
    periodic events pull it at the same instant, so it is evaluated once per control period
    (nothing else may pull it at the plant's rate)."""

    def __init__(self, kinematics: RobotKinematics | None = None) -> None:
        super().__init__()
        self.robot_kinematics = kinematics or RobotKinematics()
        self.robot_state = self.DeclareVectorInputPort("robot_state", 2 * N)
        self.kinematics = self.DeclareAbstractOutputPort(
            "kinematics", lambda: AbstractValue.Make(None), self._calc,
            prerequisites_of_calc={self.input_port_ticket(self.robot_state.get_index())})

    def _calc(self, context: Context, output: AbstractValue) -> None:
        x = self.robot_state.Eval(context)
        output.set_value(self.robot_kinematics.compute(x) if all_finite(x) else None)
