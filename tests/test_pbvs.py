"""The Adaptive(-Predictive) PBVS law (eqs. 14a-14b), its frame change and its LeafSystem."""

import math

import numpy as np
import pytest
from helpers import fix_target
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from scipy.spatial.transform import Rotation

from dt2c_drake.control import gains
from dt2c_drake.control.kinematics import RobotKinematics
from dt2c_drake.control.pbvs import (
    AdaptivePbvs,
    PbvsCommand,
    apvs_feedforward,
    camera_to_flange_in_base,
    pbvs_law,
)
from dt2c_drake.estimation.kalman import ConstantAccelerationPredictor
from dt2c_drake.estimation.measurement import measured_pose_error
from dt2c_drake.models import (
    BASE_FRAME,
    CAMERA_FRAME,
    FLANGE_FRAME,
    make_robot_kinematics_plant,
    vehicle_in_board,
)
from dt2c_drake.params import paper_params

PP = paper_params()
X_TCstar = RigidTransform(PP.frames.X_TCstar())
CONTROL_HZ = 500.0
ROBOT = RobotKinematics()  # the kinematics the systems under test are fed with
CAMERA_HZ = 30.0
# Detector-like noise: position 2 mm per metre of distance (at least 2 mm), 0.2 deg per axis.
SIGMA_P_PER_M, SIGMA_ANGLE = 0.002, np.deg2rad(0.2)

vectors = st.lists(st.floats(min_value=-3.0, max_value=3.0), min_size=3, max_size=3).map(np.array)
rotvecs = st.lists(st.floats(min_value=-1.7, max_value=1.7), min_size=3, max_size=3).map(np.array)


# ---------------------------------------------------------------- the law


def law(C_t_Cstar, Cstar_R_C, *feedforward) -> PbvsCommand:
    """pbvs_law for the rotation matrix C*_R_C (its axis-angle from Drake), with arrays."""
    angle_axis = RotationMatrix(np.asarray(Cstar_R_C, dtype=float)).ToAngleAxis()
    cmd = pbvs_law(C_t_Cstar, angle_axis.angle(), angle_axis.axis(), *feedforward)
    return PbvsCommand(np.array(cmd.C_v_C), np.array(cmd.C_omega_C), cmd.k_l, cmd.k_fl, cmd.k_o)


def test_avs_law_is_eq_14_without_feedforward() -> None:
    C_t_Cstar = np.array([0.3, -0.2, 1.0])
    theta_u = np.array([0.1, -0.2, 0.05])
    cmd = law(C_t_Cstar, Rotation.from_rotvec(theta_u).as_matrix())
    k_l = gains.k_l(np.linalg.norm(C_t_Cstar))
    k_o = gains.k_o(np.linalg.norm(theta_u))
    np.testing.assert_allclose(cmd.C_v_C, k_l * C_t_Cstar)
    np.testing.assert_allclose(cmd.C_omega_C, -k_o * theta_u)
    assert (cmd.k_l, cmd.k_fl, cmd.k_o) == pytest.approx((k_l, 0.0, k_o))


def test_apvs_law_adds_the_gated_feedforward() -> None:
    C_t_Cstar = np.array([0.2, 0.1, 0.3])  # ||.|| inside (t_min, t_max)
    C_v_Cstar_kf, C_v_C_hat = np.array([0.1, 0.0, 0.2]), np.array([0.2, 0.1, -0.1])
    C_v_Cstar_FF = C_v_Cstar_kf + C_v_C_hat
    cmd = law(C_t_Cstar, np.eye(3), apvs_feedforward(C_v_Cstar_kf, C_v_C_hat))
    k_fl = gains.k_fl(np.linalg.norm(C_t_Cstar), np.linalg.norm(C_v_Cstar_FF))
    assert k_fl > 0.0 and cmd.k_fl == pytest.approx(k_fl)
    np.testing.assert_allclose(cmd.C_v_C, cmd.k_l * C_t_Cstar + k_fl * C_v_Cstar_FF)
    np.testing.assert_allclose(cmd.C_omega_C, 0.0)
    # Far from {C*} (beyond t_max) the feedforward is off: APVS = AVS on the same C_t_C*.
    far = law(4.0 * C_t_Cstar / np.linalg.norm(C_t_Cstar), np.eye(3), C_v_Cstar_FF)
    assert far.k_fl == 0.0


@settings(max_examples=50, deadline=None)
@given(vectors, rotvecs)
def test_law_decreases_both_errors_for_a_static_target(C_t_Cstar, theta_u) -> None:
    """d/dt C_t_C* = -v - omega x C_t_C*; d/dt C*_R_C = C*_R_C [omega]x (camera twist in {C})."""
    Cstar_R_C = Rotation.from_rotvec(theta_u).as_matrix()
    cmd = law(C_t_Cstar, Cstar_R_C)
    d_t = -cmd.C_v_C - np.cross(cmd.C_omega_C, C_t_Cstar)
    assert C_t_Cstar @ d_t <= 1e-12  # ||C_t_C*|| does not grow
    h = 1e-4
    theta_next = Rotation.from_matrix(
        Cstar_R_C @ Rotation.from_rotvec(h * cmd.C_omega_C).as_matrix()
    ).magnitude()
    assert theta_next <= np.linalg.norm(theta_u) + 1e-12


@settings(max_examples=50, deadline=None)
@given(vectors, vectors, rotvecs, vectors)
def test_flange_velocity_is_the_rigid_body_shift(C_v_C, C_omega_C, B_rotvec, C_t_E) -> None:
    B_R_C = Rotation.from_rotvec(B_rotvec).as_matrix()
    B_V_E = np.array(camera_to_flange_in_base(C_v_C, C_omega_C, B_R_C, C_t_E))
    # A point p_E = p_C + R C_t_E of the body: differentiate along the motion numerically.
    h = 1e-6
    R_next = B_R_C @ Rotation.from_rotvec(h * C_omega_C).as_matrix()
    p_E_next = h * (B_R_C @ C_v_C) + R_next @ C_t_E
    np.testing.assert_allclose(B_V_E[:3], (p_E_next - B_R_C @ C_t_E) / h, atol=1e-4)
    np.testing.assert_allclose(B_V_E[3:], B_R_C @ C_omega_C, atol=1e-12)


# ---------------------------------------------------------------- kinematic camera loop


def _closed_loop(mode: str, duration: float, p_CstarC0, rotvec_CstarC0, v_WT, rate_hz, seed=0):
    """A camera that moves exactly as commanded (no robot), servoing on 30 Hz noisy poses.

    Returns (times, ||C_t_C*||, angle of C*_R_C in degrees), the true errors per period.
    """
    rng = np.random.default_rng(seed)
    R_WT = RotationMatrix(RollPitchYaw(np.pi / 2, 0.0, -np.pi / 2)).matrix()  # board faces -x
    p_WT0 = np.array([5.0, 0.0, 0.8])
    X_WCstar0 = RigidTransform(RotationMatrix(R_WT), p_WT0) @ X_TCstar
    X_WC = X_WCstar0 @ RigidTransform(
        RotationMatrix(Rotation.from_rotvec(rotvec_CstarC0).as_matrix()), p_CstarC0
    )
    R_WC, p_WC = X_WC.rotation().matrix(), X_WC.translation()
    kf = ConstantAccelerationPredictor()
    dt, frame_every = 1.0 / rate_hz, round(rate_hz / CAMERA_HZ)
    C_v_C_hat = np.zeros(3)  # exact differential kinematics: the twist being applied
    log = []
    for k in range(int(duration * rate_hz)):
        t = k * dt
        p_WT = p_WT0 + v_WT * t
        if k % frame_every == 0:
            noise_R = Rotation.from_rotvec(rng.normal(0.0, SIGMA_ANGLE, 3)).as_matrix()
            sigma_p = SIGMA_P_PER_M * max(1.0, np.linalg.norm(p_WT - p_WC))
            X_CT = RigidTransform(
                RotationMatrix(R_WC.T @ R_WT @ noise_R),
                R_WC.T @ (p_WT - p_WC) + rng.normal(0.0, sigma_p, 3),
            )
            C_t_Cstar, Cstar_R_C = measured_pose_error(X_CT.GetAsMatrix4(), X_TCstar.GetAsMatrix4())
            kf.update(t, C_t_Cstar)
        if mode == "avs":
            cmd = law(C_t_Cstar, Cstar_R_C)
        else:
            C_t_Cstar_kf, C_v_Cstar_kf = kf.predict_to(t)
            cmd = law(C_t_Cstar_kf, Cstar_R_C, apvs_feedforward(C_v_Cstar_kf, C_v_C_hat))
        C_v_C_hat = cmd.C_v_C
        p_WC = p_WC + R_WC @ cmd.C_v_C * dt
        R_WC = R_WC @ Rotation.from_rotvec(cmd.C_omega_C * dt).as_matrix()
        X_CCstar = RigidTransform(RotationMatrix(R_WC), p_WC).inverse() @ (
            RigidTransform(RotationMatrix(R_WT), p_WT) @ X_TCstar
        )
        angle = np.rad2deg(Rotation.from_matrix(X_CCstar.rotation().matrix()).magnitude())
        log.append((t + dt, np.linalg.norm(X_CCstar.translation()), angle))
    return np.array(log).T


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["avs", "apvs"])
def test_kinematic_camera_converges_to_Cstar_from_4_m(mode: str) -> None:
    p0 = np.array([0.8, -0.5, -3.88])  # behind {C*}, off axis: ||.|| = 4 m
    assert np.linalg.norm(p0) == pytest.approx(4.0, abs=0.01)
    t, dist, angle = _closed_loop(mode, 30.0, p0, [0.2, -0.3, 0.25], np.zeros(3), 250.0)
    tol_p = PP.experiments.settling_tolerance_position_m
    tol_deg = PP.experiments.settling_tolerance_angle_deg
    assert angle[0] > 20.0
    assert dist[-1] < tol_p and angle[-1] < tol_deg, (dist[-1], angle[-1])
    # Settled for good: the last 2 s stay within the paper's settling tolerances.
    last = t > t[-1] - 2.0
    assert dist[last].max() < tol_p and angle[last].max() < tol_deg
    assert np.all(np.diff(dist[t < 10.0]) < 1e-3)  # no overshoot on the way in


@pytest.mark.slow
def test_apvs_feedforward_reduces_the_tracking_lag_of_a_moving_target() -> None:
    v_WT = np.array([0.0, 0.3, 0.0])
    errors = {}
    for mode in ("avs", "apvs"):
        t, dist, _ = _closed_loop(mode, 10.0, np.array([0.0, 0.0, -0.5]), np.zeros(3), v_WT, 250.0)
        errors[mode] = dist[t > 6.0].mean()
    assert errors["apvs"] < 0.75 * errors["avs"], errors


# ---------------------------------------------------------------- kinematics helper


@pytest.fixture(scope="module")
def robot():
    return RobotKinematics()


@pytest.fixture(scope="module")
def robot_plant():
    """A second robot plant, the oracle's (independent of ``robot``'s context)."""
    return make_robot_kinematics_plant()


def _camera(robot, x) -> tuple[np.ndarray, np.ndarray]:
    """(B_R_C, C_v_C_hat) of the robot's kinematics at the state ``x``."""
    kin = robot.compute(x)
    return np.array(kin.R_BC), np.array(kin.C_v_C_hat)


def _robot_state(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.concatenate([[0.4, -0.3, 0.7], [0.1, -1.2, 1.4, -1.7, -1.5, 0.3]])
    return np.concatenate([q + 0.1 * rng.standard_normal(9), 0.3 * rng.standard_normal(9)])


def test_camera_kinematics_matches_finite_differences(robot, robot_plant) -> None:
    plant, instance = robot_plant
    x = _robot_state()
    B_R_C, C_v_C_hat = _camera(robot, x)
    context = plant.CreateDefaultContext()

    def X_W(frame_name: str, q: np.ndarray) -> RigidTransform:
        plant.SetPositions(context, instance, q)
        return plant.GetFrameByName(frame_name, instance).CalcPoseInWorld(context)

    q, v, h = x[:9], x[9:], 1e-6  # base velocities are world-frame rates of x, y, yaw: qdot = v
    X_WC = X_W(CAMERA_FRAME, q)
    v_WC = (X_W(CAMERA_FRAME, q + h * v).translation() - X_WC.translation()) / h
    np.testing.assert_allclose(C_v_C_hat, X_WC.rotation().matrix().T @ v_WC, atol=1e-5)
    X_BC = X_W(BASE_FRAME, q).inverse() @ X_WC
    np.testing.assert_allclose(B_R_C, X_BC.rotation().matrix(), atol=1e-12)
    X_CE = X_WC.inverse() @ X_W(FLANGE_FRAME, q)
    np.testing.assert_allclose(robot.C_t_E, X_CE.translation(), atol=1e-12)


def test_B_v_E_realised_by_the_robot_moves_the_camera_as_commanded(robot, robot_plant) -> None:
    """Any joint velocity with B_J_E v = B_V_E gives the camera exactly the twist of (14)."""
    plant, instance = robot_plant
    x = _robot_state(4)
    B_R_C, _ = _camera(robot, x)
    cmd = law([0.3, -0.2, 1.5], RotationMatrix(RollPitchYaw(0.2, -0.1, 0.4)).matrix())
    B_V_E = np.array(camera_to_flange_in_base(cmd.C_v_C, cmd.C_omega_C, B_R_C, robot.C_t_E))
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, instance, x[:9])
    B = plant.GetFrameByName(BASE_FRAME, instance)
    E = plant.GetFrameByName(FLANGE_FRAME, instance)
    C = plant.GetFrameByName(CAMERA_FRAME, instance)
    J_WE_B = plant.CalcJacobianSpatialVelocity(
        context, JacobianWrtVariable.kV, E, np.zeros(3), plant.world_frame(), B
    )  # rows [angular; linear]
    v = np.linalg.pinv(J_WE_B) @ np.concatenate([B_V_E[3:], B_V_E[:3]])
    plant.SetVelocities(context, instance, v)
    V_WC_C = C.CalcSpatialVelocity(context, plant.world_frame(), C)
    np.testing.assert_allclose(V_WC_C.translational(), cmd.C_v_C, atol=1e-9)
    np.testing.assert_allclose(V_WC_C.rotational(), cmd.C_omega_C, atol=1e-9)


# ---------------------------------------------------------------- LeafSystem


def _X_CT(C_t_Cstar, rpy_CCstar) -> RigidTransform:
    return RigidTransform(RollPitchYaw(*rpy_CCstar), C_t_Cstar) @ X_TCstar.inverse()


def _pbvs(robot, mode: str) -> AdaptivePbvs:
    return AdaptivePbvs(mode, CONTROL_HZ, robot.C_t_E, X_TCstar=X_TCstar.GetAsMatrix4())


def _pbvs_fixture(robot, mode: str):
    system = _pbvs(robot, mode)
    simulator = Simulator(system)
    return system, simulator, simulator.get_mutable_context()


def _fix(system, context, X_CT, valid, t_meas, robot_state, kf=None) -> None:
    # The kinematics input as ControllerKinematics gives it: None for a non-finite state.
    kin = (ROBOT.compute(robot_state) if np.isfinite(robot_state).all()
           else None)
    system.GetInputPort("kinematics").FixValue(context, AbstractValue.Make(kin))
    fix_target(system, context, X_CT)
    system.GetInputPort("valid").FixValue(context, [valid])
    system.GetInputPort("measurement_time").FixValue(context, [t_meas])
    if kf is not None:  # the predictor's model of (C_t_C*,KF, C_v_C*,KF): no acceleration,
        # horizon 0, so that it predicts exactly kf at any time
        xi = np.zeros(9)
        xi[0::3], xi[1::3] = kf
        system.GetInputPort("xi").FixValue(context, [*xi, 0.0, 0.0])


def _expected(robot, robot_state, C_t_Cstar, Cstar_R_C, kf=None) -> tuple[np.ndarray, np.ndarray]:
    B_R_C, C_v_C_hat = _camera(robot, robot_state)
    cmd = (law(C_t_Cstar, Cstar_R_C) if kf is None
           else law(kf[0], Cstar_R_C, apvs_feedforward(kf[1], C_v_C_hat)))
    B_V_E = np.array(camera_to_flange_in_base(cmd.C_v_C, cmd.C_omega_C, B_R_C, robot.C_t_E))
    return B_V_E, np.array([cmd.k_l, cmd.k_fl, cmd.k_o])


def test_ports_and_mode_validation(robot) -> None:
    avs, apvs = _pbvs(robot, "avs"), _pbvs(robot, "apvs")
    names = {avs.get_input_port(i).get_name() for i in range(avs.num_input_ports())}
    assert names == {"kinematics", "goal", "valid", "measurement_time"}
    assert apvs.num_input_ports() == 5 and apvs.HasInputPort("xi")
    assert avs.GetOutputPort("B_v_E").size() == 6 and avs.GetOutputPort("gains").size() == 3
    assert avs.GetOutputPort("tracking").size() == 1
    ipvs = _pbvs(robot, "ipvs")
    assert ipvs.HasInputPort("vehicle") and ipvs.HasInputPort("x_OB")
    with pytest.raises(ValueError, match="mode"):
        _pbvs(robot, "ibvs")
    with pytest.raises(ValueError, match="X_TCstar"):
        AdaptivePbvs("ipvs", CONTROL_HZ, robot.C_t_E)


@pytest.mark.parametrize("mode", ["avs", "apvs"])
def test_never_seen_target_gives_zero_output(robot, mode: str) -> None:
    system, simulator, context = _pbvs_fixture(robot, mode)
    kf = (np.array([0.3, 0.1, 0.5]), np.array([0.1, 0.2, 0.0])) if mode == "apvs" else None
    _fix(system, context, _X_CT([0.5, 0.2, 1.0], [0.1, 0, 0]), 0.0, 0.0, _robot_state(), kf)
    simulator.AdvanceTo(0.1)
    np.testing.assert_array_equal(system.GetOutputPort("B_v_E").Eval(context), 0.0)
    np.testing.assert_array_equal(system.GetOutputPort("gains").Eval(context), 0.0)
    assert system.GetOutputPort("tracking").Eval(context)[0] == 0.0


def test_avs_output_matches_the_core_law_then_zero_after_the_timeout(robot) -> None:
    system, simulator, context = _pbvs_fixture(robot, "avs")
    C_t_Cstar, rpy = np.array([0.5, -0.2, 1.2]), [0.1, -0.2, 0.3]
    X_CT, x = _X_CT(C_t_Cstar, rpy), _robot_state(1)
    _fix(system, context, X_CT, 1.0, 0.0, x)
    simulator.AdvanceTo(0.01)
    Cstar_R_C = RotationMatrix(RollPitchYaw(*rpy)).matrix().T
    B_V_E, used = _expected(robot, x, C_t_Cstar, Cstar_R_C)
    np.testing.assert_allclose(system.GetOutputPort("B_v_E").Eval(context), B_V_E, atol=1e-9)
    np.testing.assert_allclose(system.GetOutputPort("gains").Eval(context), used, atol=1e-12)
    assert np.linalg.norm(B_V_E) > 0.1
    tracking = system.GetOutputPort("tracking")
    assert tracking.Eval(context)[0] == 1.0
    # Detection lost: the last valid measurement is used until lost_timeout_s, then zero.
    _fix(system, context, RigidTransform(), 0.0, 0.05, x)
    timeout = PP.pbvs.lost_timeout_s
    simulator.AdvanceTo(timeout - 0.01)
    np.testing.assert_allclose(system.GetOutputPort("B_v_E").Eval(context), B_V_E, atol=1e-9)
    assert tracking.Eval(context)[0] == 1.0
    simulator.AdvanceTo(timeout + 0.01)
    np.testing.assert_array_equal(system.GetOutputPort("B_v_E").Eval(context), 0.0)
    assert tracking.Eval(context)[0] == 0.0  # lost
    # Seen again: servoing resumes.
    _fix(system, context, X_CT, 1.0, timeout + 0.02, x)
    simulator.AdvanceTo(timeout + 0.03)
    np.testing.assert_allclose(system.GetOutputPort("B_v_E").Eval(context), B_V_E, atol=1e-9)
    assert tracking.Eval(context)[0] == 1.0


def test_apvs_output_matches_the_core_law(robot) -> None:
    system, simulator, context = _pbvs_fixture(robot, "apvs")
    rpy = [0.05, 0.1, -0.1]
    kf = (np.array([0.2, -0.1, 0.4]), np.array([0.3, 0.1, -0.2]))
    x = _robot_state(2)
    _fix(system, context, _X_CT([0.25, -0.1, 0.42], rpy), 1.0, 0.0, x, kf)
    simulator.AdvanceTo(0.01)
    Cstar_R_C = RotationMatrix(RollPitchYaw(*rpy)).matrix().T
    B_V_E, used = _expected(robot, x, None, Cstar_R_C, kf)
    assert used[1] > 0.0  # the feedforward is active here
    np.testing.assert_allclose(system.GetOutputPort("B_v_E").Eval(context), B_V_E, atol=1e-9)
    np.testing.assert_allclose(system.GetOutputPort("gains").Eval(context), used, atol=1e-12)


def test_apvs_waits_for_the_predictors_first_fusion(robot) -> None:
    system, simulator, context = _pbvs_fixture(robot, "apvs")
    _fix(system, context, _X_CT([0.25, -0.1, 0.42], [0, 0, 0]), 1.0, 0.0, _robot_state(2))
    system.GetInputPort("xi").FixValue(context, [0.0] * 9 + [np.nan, 0.3])  # none yet
    simulator.AdvanceTo(0.01)
    np.testing.assert_array_equal(system.GetOutputPort("B_v_E").Eval(context), 0.0)
    assert system.num_rejected(context) == 0  # not an error


def test_non_finite_inputs_give_zero_and_are_counted(robot) -> None:
    system, simulator, context = _pbvs_fixture(robot, "avs")
    x = _robot_state(3)
    x[4] = np.nan
    _fix(system, context, _X_CT([0.5, -0.2, 1.2], [0, 0, 0]), 1.0, 0.0, x)
    simulator.AdvanceTo(0.01)
    np.testing.assert_array_equal(system.GetOutputPort("B_v_E").Eval(context), 0.0)
    assert system.num_rejected(context) > 0


def test_forced_update_computes_the_output_without_a_simulator(robot) -> None:
    system = _pbvs(robot, "avs")
    context = system.CreateDefaultContext()
    C_t_Cstar, rpy, x = np.array([0.4, 0.1, 0.9]), [0.0, 0.1, 0.2], _robot_state(5)
    _fix(system, context, _X_CT(C_t_Cstar, rpy), 1.0, 0.0, x)
    update = system.AllocateDiscreteVariables()
    system.CalcForcedDiscreteVariableUpdate(context, update)
    context.SetDiscreteState(update)
    Cstar_R_C = RotationMatrix(RollPitchYaw(*rpy)).matrix().T
    B_V_E, _ = _expected(robot, x, C_t_Cstar, Cstar_R_C)
    np.testing.assert_allclose(system.GetOutputPort("B_v_E").Eval(context), B_V_E, atol=1e-9)


def _planar(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = RotationMatrix.MakeZRotation(yaw).matrix()
    X[:3, 3] = [x, y, z]
    return X


def test_ipvs_output_is_the_law_on_the_imm_goal_seen_through_the_odometry(robot) -> None:
    """The IMM's vehicle (in the drifted odometry frame {O}) and the odometric base pose: the
    command is eq. (14) on X_CC* = X_CW X_WV X_VC* and the rigid velocity of {C*}, the drift
    cancelled."""
    system, simulator, context = _pbvs_fixture(robot, "ipvs")
    x = _robot_state(4)
    kin = ROBOT.compute(x)
    X_WV = _planar(*(kin.X_WC[:2, 3] + [1.0, 0.3]), 0.4, 0.05)  # 1 m ahead, turned
    v, omega = 0.6, 0.3
    X_OW = _planar(0.2, -0.1, 0.03)  # the odometry's drift
    X_OV = X_OW @ X_WV
    x_OB = X_OW @ _planar(x[0], x[1], x[2])
    fix_target(system, context, RigidTransform(kin.X_WC).inverse() @ RigidTransform(X_WV)
               @ RigidTransform(vehicle_in_board()).inverse())
    system.GetInputPort("kinematics").FixValue(context, AbstractValue.Make(kin))
    system.GetInputPort("valid").FixValue(context, [1.0])
    system.GetInputPort("measurement_time").FixValue(context, [0.0])
    system.GetInputPort("x_OB").FixValue(context, [x_OB[0, 3], x_OB[1, 3],
                                                   math.atan2(x_OB[1, 0], x_OB[0, 0])])
    system.GetInputPort("vehicle").FixValue(  # horizon 0: the pose stays where it is
        context, [X_OV[0, 3], X_OV[1, 3], math.atan2(X_OV[1, 0], X_OV[0, 0]), v, omega,
                  X_OV[2, 3], 0.0, 0.0, 0.5])
    simulator.AdvanceTo(0.01)
    X_VCstar = np.linalg.inv(vehicle_in_board()) @ X_TCstar.GetAsMatrix4()
    X_CCstar = np.linalg.inv(kin.X_WC) @ X_WV @ X_VCstar
    r = X_WV[:3, :3] @ X_VCstar[:3, 3]
    v_WCstar = v * X_WV[:3, 0] + np.cross([0.0, 0.0, omega], r)
    cmd = law(X_CCstar[:3, 3], X_CCstar[:3, :3].T, kin.X_WC[:3, :3].T @ v_WCstar)
    B_R_C, _ = _camera(robot, x)
    expected = camera_to_flange_in_base(cmd.C_v_C, cmd.C_omega_C, B_R_C, robot.C_t_E)
    np.testing.assert_allclose(system.GetOutputPort("B_v_E").Eval(context), expected, atol=1e-9)
    assert system.GetOutputPort("gains").Eval(context)[1] == pytest.approx(cmd.k_fl)
    np.testing.assert_allclose(system.GetOutputPort("tracking").Eval(context), [1.0])
