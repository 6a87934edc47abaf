"""The kinematics core against finite differences through the robot kinematics plant."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RotationMatrix

from dt2c_drake.control.kinematics import (
    RobotKinematics,
    angular_hessian,
    manipulability,
    manipulability_and_gradient,
    translational_hessian,
    translational_manipulability,
)
from dt2c_drake.models import (
    ARM_HOME,
    BASE_FRAME,
    CAMERA_FRAME,
    FLANGE_FRAME,
    N_BASE,
    N,
    make_robot_kinematics_plant,
)

HOME_ARM = list(ARM_HOME)  # diagrams/*.yaml: camera along +x_B


def _random_q(rng: np.random.Generator) -> np.ndarray:
    base = [rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)]
    return np.concatenate([base, np.asarray(HOME_ARM) + rng.uniform(-0.8, 0.8, 6)])


QS = [np.concatenate([[0.0, 0.0, 0.0], HOME_ARM])] + [
    _random_q(np.random.default_rng(seed)) for seed in range(3)]


@pytest.fixture(scope="module")
def kinematics() -> RobotKinematics:
    return RobotKinematics()


class _Fk:
    """Independent forward kinematics: X_WE, X_BE, X_BC from the plant, one call each."""

    def __init__(self) -> None:
        self.plant, robot = make_robot_kinematics_plant()
        self.context = self.plant.CreateDefaultContext()
        self.W = self.plant.world_frame()
        self.B, self.E, self.C = (self.plant.GetFrameByName(name, robot)
                                  for name in (BASE_FRAME, FLANGE_FRAME, CAMERA_FRAME))

    def X(self, q: np.ndarray, A, F) -> np.ndarray:
        self.plant.SetPositions(self.context, q)
        return self.plant.CalcRelativeTransform(self.context, A, F).GetAsMatrix4()


@pytest.fixture(scope="module")
def fk() -> _Fk:
    return _Fk()


def _base_frame_step(q: np.ndarray, column: int, h: float) -> np.ndarray:
    """q moved by h along generalised velocity ``column`` of the base-frame convention:
    v_x^B, v_y^B (B's x and y axes, i.e. rotated by yaw in {W}), yaw rate, or an arm joint."""
    q = q.copy()
    c, s = math.cos(q[2]), math.sin(q[2])
    if column == 0:
        q[:2] += h * np.array([c, s])
    elif column == 1:
        q[:2] += h * np.array([-s, c])
    else:
        q[column] += h
    return q


@pytest.mark.parametrize("q", QS)
def test_jacobian_matches_finite_differences_of_fk(kinematics, fk, q):
    J = kinematics.compute(q).B_J_E
    R_BW = fk.X(q, fk.W, fk.B)[:3, :3].T
    h = 1e-6
    for i in range(N):
        X_plus = fk.X(_base_frame_step(q, i, h), fk.W, fk.E)
        X_minus = fk.X(_base_frame_step(q, i, -h), fk.W, fk.E)
        v_W = (X_plus[:3, 3] - X_minus[:3, 3]) / (2 * h)
        angle_axis = RotationMatrix(X_plus[:3, :3] @ X_minus[:3, :3].T).ToAngleAxis()
        w_W = angle_axis.angle() * angle_axis.axis() / (2 * h)
        np.testing.assert_allclose(J[:3, i], R_BW @ v_W, atol=1e-7, err_msg=f"linear col {i}")
        np.testing.assert_allclose(J[3:, i], R_BW @ w_W, atol=1e-7, err_msg=f"angular col {i}")


def test_base_columns_are_the_base_axes(kinematics):
    r = kinematics.compute(QS[1])
    p_BE = r.X_BE[:3, 3]
    np.testing.assert_allclose(r.B_J_E[:, 0], [1, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(r.B_J_E[:, 1], [0, 1, 0, 0, 0, 0])
    np.testing.assert_allclose(r.B_J_E[:, 2], [-p_BE[1], p_BE[0], 0, 0, 0, 1])


@pytest.mark.parametrize("q", QS)
def test_poses_and_theta_eps(kinematics, fk, q):
    r = kinematics.compute(q)
    np.testing.assert_allclose(r.X_BE, fk.X(q, fk.B, fk.E), atol=1e-12)
    np.testing.assert_allclose(r.X_BC, fk.X(q, fk.B, fk.C), atol=1e-12)
    np.testing.assert_allclose(r.X_WB, fk.X(q, fk.W, fk.B), atol=1e-12)
    assert r.theta_eps == pytest.approx(math.atan2(r.X_BE[1, 3], r.X_BE[0, 3]))


@pytest.mark.parametrize("q", QS)
def test_hessian_and_manipulability_gradient_match_finite_differences(kinematics, q):
    r = kinematics.compute(q)
    Jv = r.B_J_E[:3, N_BASE:]
    assert r.m_t == pytest.approx(math.sqrt(np.linalg.det(Jv @ Jv.T)), rel=1e-10)
    H = translational_hessian(r.B_J_E[:, N_BASE:])
    h = 1e-6
    for j in range(N - N_BASE):
        plus = kinematics.compute(_base_frame_step(q, N_BASE + j, h))
        minus = kinematics.compute(_base_frame_step(q, N_BASE + j, -h))
        dJv = (plus.B_J_E[:3, N_BASE:] - minus.B_J_E[:3, N_BASE:]) / (2 * h)
        np.testing.assert_allclose(H[j], dJv, atol=1e-7, err_msg=f"H[{j}]")
        assert r.J_m[j] == pytest.approx((plus.m_t - minus.m_t) / (2 * h), abs=1e-7)


@pytest.mark.parametrize("q", QS)
def test_all_axes_manipulability_and_its_gradient_match_finite_differences(kinematics, q):
    """HMC's public code's measure: sqrt(det(J J^T)) of the arm's six rows."""
    def arm_jacobian(q: np.ndarray) -> np.ndarray:
        return kinematics.compute(q).B_J_E[:, N_BASE:]

    J = arm_jacobian(q)
    m, J_m = manipulability(J)
    assert m == pytest.approx(abs(np.linalg.det(J)), rel=1e-9)  # square: |det J|
    H_w = angular_hessian(J)
    h = 1e-6
    for j in range(N - N_BASE):
        plus = arm_jacobian(_base_frame_step(q, N_BASE + j, h))
        minus = arm_jacobian(_base_frame_step(q, N_BASE + j, -h))
        np.testing.assert_allclose(H_w[j], (plus[3:] - minus[3:]) / (2 * h), atol=1e-7,
                                   err_msg=f"angular H[{j}]")
        fd = (abs(np.linalg.det(plus)) - abs(np.linalg.det(minus))) / (2 * h)
        assert J_m[j] == pytest.approx(fd, abs=1e-7)


def test_a_step_along_the_manipulability_gradient_increases_m_t(kinematics):
    for q in QS:
        r = kinematics.compute(q)
        q_step = q.copy()
        q_step[N_BASE:] += 1e-2 * r.J_m / np.linalg.norm(r.J_m)
        assert kinematics.compute(q_step).m_t > r.m_t


def test_singular_chain_gives_zero_gradient():
    # A planar chain's translational Jacobian has rank 2: m_t = 0, and the gradient is 0.
    J = np.zeros((6, 3))
    J[0] = [1.0, 0.5, 0.2]
    J[1] = [0.3, 0.1, 0.7]
    J[5] = 1.0  # all axes along z
    m_t, J_m = manipulability_and_gradient(J[:3], translational_hessian(J))
    assert m_t == 0.0
    np.testing.assert_array_equal(J_m, np.zeros(3))


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(3, 7))
def test_translational_manipulability_matches_the_hessian_contraction(seed, n):
    """The O(n) form equals manipulability_and_gradient on the full manipulator Hessian."""
    J = np.random.default_rng(seed).normal(size=(6, n))  # rank 3: m > 0
    m, J_m = manipulability_and_gradient(J[:3], translational_hessian(J))
    m_fast, J_m_fast = translational_manipulability(J)
    # det(A) by cofactors against numpy: both round at the scale ||Jv||^3 of m, not m's own
    assert m_fast == pytest.approx(m, abs=1e-12 * np.linalg.norm(J[:3]) ** 3)
    np.testing.assert_allclose(J_m_fast, J_m, rtol=1e-6, atol=1e-9 * np.abs(J_m).max())
    np.testing.assert_allclose(translational_manipulability(J.tolist())[1], J_m_fast)


def test_translational_manipulability_of_a_singular_chain_is_zero():
    J = np.zeros((6, 3))
    J[0] = [1.0, 0.5, 0.2]
    J[1] = [0.3, 0.1, 0.7]
    J[5] = 1.0
    m_t, J_m = translational_manipulability(J)
    assert m_t == 0.0
    np.testing.assert_array_equal(J_m, np.zeros(3))


def test_results_are_independent_arrays_and_X_BE_X_WB_are_the_poses(kinematics, fk):
    a, b = kinematics.compute(QS[1]), kinematics.compute(QS[2])
    assert not np.shares_memory(a.B_J_E, b.B_J_E) and not np.shares_memory(a.J_m, b.J_m)
    np.testing.assert_allclose(a.X_WC, fk.X(QS[1], fk.W, fk.C), atol=1e-12)
    np.testing.assert_allclose(a.X_WB @ a.X_BE, fk.X(QS[1], fk.W, fk.E), atol=1e-12)
    np.testing.assert_allclose(a.R_BC, a.X_BC[:3, :3], atol=0.0)


def test_the_diagram_evaluates_the_kinematics_once_per_control_period():
    """The PBVS and the controller read one ControllerKinematics, on one robot plant: in
    a closed loop its kinematics run once per control period, not once per reader."""
    from dt2c_drake.experiment import build_experiment, simulate
    from dt2c_drake.sim.scenario import load_scenario

    # hold_fov: the controller reads the kinematics every period, the PBVS while it tracks
    scenario = load_scenario("static_target", ["camera_mode=projected", "loss_policy=hold_fov"])
    experiment = build_experiment(scenario)
    system = experiment.diagram.GetSubsystemByName("controller_kinematics")
    assert experiment.controller._qp.kinematics is system.robot_kinematics
    calls = []
    compute = system.robot_kinematics.compute
    system.robot_kinematics.compute = lambda x: calls.append(1) or compute(x)
    duration = 0.2
    result = simulate(experiment, duration_s=duration)
    pbvs = experiment.pbvs
    assert pbvs.GetOutputPort("tracking").Eval(pbvs.GetMyContextFromRoot(result.context))[0] == 1.0
    ticks = round(duration * scenario.control_rate_hz)  # t = 0, ..., duration - period
    assert len(calls) == ticks
