"""Behaviour of the whole-body QP controllers (DT²C, HMC, vDT²C) and of their LeafSystem."""

import dataclasses
import functools
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import fix_target
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation

from dt2c_drake.control.controller import STATUS_STOPPED, WholeBodyController
from dt2c_drake.control.kinematics import ControllerKinematics, RobotKinematics, manipulability
from dt2c_drake.control.policies import CONTROLLERS, fov_angular_velocity
from dt2c_drake.control.qp import N_SLACK, N_X, SOLVED, QpSolution, WarmStartedQp
from dt2c_drake.control.wholebody import REFERENCE_SCALINGS, STATUS_NONFINITE_INPUT, WholeBodyQp
from dt2c_drake.estimation.measurement import measured_pose_error
from dt2c_drake.floatmath import rigid_inverse
from dt2c_drake.models import ARM_HOME, N_BASE, N
from dt2c_drake.params import PaperParams, paper_params

P = paper_params()
HOME_ARM = list(ARM_HOME)  # diagrams/*.yaml: camera along +x_B
# Near a maximum of m_t (reached by ascending J_m from HOME_ARM), so that the manipulability
# term, which otherwise drives the arm at its bounds, does not mask the weights' effect.
MAX_M_T_ARM = [-0.27, -0.675, 1.104, -0.406, 1.725, 0.0]
Q_HOME = np.concatenate([[0.0, 0.0, 0.0], HOME_ARM])
Q_MAX_M = np.concatenate([[0.0, 0.0, 0.0], MAX_M_T_ARM])
TOL = 1e-5  # ProxQP's eps_abs is 1e-6


@functools.cache
def qp(controller: str, reference_scaling: str = "exact", hmc_form: str = "paper"
       ) -> WholeBodyQp:
    """One QP per configuration, shared by the tests (each step warm-starts from the last)."""
    return WholeBodyQp(controller, reference_scaling=reference_scaling, hmc_form=hmc_form)


def target_in_camera(distance: float, azimuth: float = 0.0, elevation: float = 0.0,
                     tilt: np.ndarray | None = None) -> np.ndarray:
    """X_CT: the board ``distance`` away, ``azimuth`` to the right (+x_C) and ``elevation``
    up (-y_C), facing the camera (R_CT = R_TC*^T), optionally tilted by rotation vector."""
    X = np.eye(4)
    X[:3, :3] = P.frames.X_TCstar()[:3, :3].T
    if tilt is not None:
        X[:3, :3] = Rotation.from_rotvec(tilt).as_matrix() @ X[:3, :3]
    X[:3, 3] = distance * np.array([math.sin(azimuth) * math.cos(elevation),
                                    -math.sin(elevation),
                                    math.cos(azimuth) * math.cos(elevation)])
    return X


def angular_reference(q: np.ndarray, C_omega: list[float]) -> np.ndarray:
    """B_v_E with no translation and the camera-frame angular velocity ``C_omega``."""
    R_BC = qp("dt2c").kinematics.compute(q).X_BC[:3, :3]
    return np.concatenate([np.zeros(3), R_BC @ np.asarray(C_omega)])


def realised(q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """B_J_E qdot: the flange twist the joint velocities produce."""
    return qp("dt2c").kinematics.compute(q).B_J_E @ qdot


# --- the FoV reference (Sec. IV-C) ---------------------------------------------------------

@pytest.mark.parametrize("seed", range(5))
def test_fov_angular_velocity_turns_the_camera_to_centre_the_target(seed):
    rng = np.random.default_rng(seed)
    R_BC = Rotation.from_rotvec([0.0, 0.0, rng.uniform(-3, 3)]).as_matrix() @ np.array(
        [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looking level, y_C down
    B_e_p = R_BC @ target_in_camera(rng.uniform(1, 5), rng.uniform(-0.7, 0.7),
                                    rng.uniform(-0.5, 0.5))[:3, 3]
    R_BC = R_BC @ Rotation.from_rotvec(rng.uniform(-0.3, 0.3, 3)).as_matrix()  # and rolled
    k_fov, dt = P.whole_body_qp.k_fov, 0.01

    def off_axis_angle(R: np.ndarray) -> float:
        return math.acos(np.clip(R[:, 2] @ B_e_p / np.linalg.norm(B_e_p), -1.0, 1.0))

    angles = [off_axis_angle(R_BC)]
    for _ in range(1000):  # 10 s at k_fov = 0.8: the error decays like exp(-k_fov t)
        B_omega = np.array(fov_angular_velocity(R_BC, B_e_p, k_fov))
        R_BC = Rotation.from_rotvec(B_omega * dt).as_matrix() @ R_BC
        angles.append(off_axis_angle(R_BC))
    assert np.all(np.diff(angles) <= 1e-12)  # turns toward the target all the way
    assert angles[-1] < 1e-3
    # ... and {C} ends as {F}: y_C as close to the base's down direction as z_C allows.
    assert R_BC[:, 0] @ [0.0, 0.0, 1.0] == pytest.approx(0.0, abs=1e-3)  # x_C horizontal
    assert R_BC[:, 1] @ [0.0, 0.0, -1.0] > 0.0
    np.testing.assert_allclose(fov_angular_velocity(R_BC, B_e_p, k_fov), 0.0, atol=1e-3)


def test_fov_angular_velocity_is_zero_when_undefined():
    R_BC = np.eye(3)
    np.testing.assert_array_equal(fov_angular_velocity(R_BC, np.zeros(3), 1.0), np.zeros(3))
    np.testing.assert_array_equal(fov_angular_velocity(R_BC, np.array([0, 0, 2.0]), 1.0),
                                  np.zeros(3))  # target straight above the camera


# --- invariants of every solution ----------------------------------------------------------

_lower, _upper = qp("dt2c").kinematics.q_lower[N_BASE:], qp("dt2c").kinematics.q_upper[N_BASE:]
_margin = P.whole_body_qp.rho_s + 0.05  # beyond rho_s a damper forces motion away


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    controller=st.sampled_from(CONTROLLERS),
    base=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-math.pi, math.pi)),
    arm_fraction=st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6),
    v=st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3),
    omega=st.lists(st.floats(-0.8, 0.8), min_size=3, max_size=3),
    target=st.tuples(st.floats(0.3, 6.0), st.floats(-0.6, 0.6), st.floats(-0.5, 0.5)),
    tilt=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    known=st.booleans(),
)
def test_solutions_satisfy_the_constraints(controller, base, arm_fraction, v, omega, target,
                                           tilt, known):
    arm = _lower + _margin + np.asarray(arm_fraction) * (_upper - _lower - 2 * _margin)
    q = np.concatenate([base, arm])
    B_v_E = np.concatenate([v, omega])
    X_CT = target_in_camera(*target, tilt=np.asarray(tilt)) if known else None
    solver = qp(controller)
    s = solver.step(q, B_v_E, X_CT)
    assert s.ok, f"status {s.status}"
    assert np.linalg.eigvalsh(solver.W).min() > 0.0  # W positive definite (4), (7)
    pol = solver.policy
    # (1b): J qdot + delta = v, for the reference scaled (direction kept) to be reachable
    assert 0.0 < s.reference_scale <= 1.0
    np.testing.assert_allclose(solver.G @ s.x, s.reference_scale * B_v_E, atol=TOL)
    assert np.all(s.qdot >= pol.x_lower[:N] - TOL)  # (1d), before any clipping
    assert np.all(s.qdot <= pol.x_upper[:N] + TOL)
    assert np.all(s.delta >= pol.x_lower[N:] - TOL)
    assert np.all(s.delta <= pol.x_upper[N:] + TOL)
    # (1c): the dampers
    qdot_a = s.qdot[N_BASE:]
    gain = pol.eta / (pol.rho_i - pol.rho_s)
    rho_up, rho_lo = _upper - arm, arm - _lower
    near_up, near_lo = rho_up < pol.rho_i, rho_lo < pol.rho_i
    assert np.all(qdot_a[near_up] <= gain * (rho_up[near_up] - pol.rho_s) + TOL)
    assert np.all(-qdot_a[near_lo] <= gain * (rho_lo[near_lo] - pol.rho_s) + TOL)


def test_a_joint_near_its_limit_is_slowed_by_its_damper():
    q = Q_MAX_M.copy()
    q[N_BASE + 2] = qp("dt2c").kinematics.q_upper[N_BASE + 2] - 0.2  # elbow 0.2 rad from it
    wqp = P.whole_body_qp
    bound = wqp.eta * (0.2 - wqp.rho_s) / (wqp.rho_i - wqp.rho_s)
    R_BC = qp("dt2c").kinematics.compute(q).X_BC[:3, :3]
    for sign in (1.0, -1.0):
        s = qp("dt2c").step(q, np.concatenate([R_BC @ [0, 0, sign * 0.3], np.zeros(3)]),
                            target_in_camera(2.0))
        assert s.ok and s.qdot[N_BASE + 2] <= bound + TOL


# --- what the weights do -------------------------------------------------------------------

def test_far_the_fov_term_turns_the_camera_and_the_slack_absorbs_the_command():
    """||e_p|| >> d0: h ~ w_fov, g ~ g_floor: the camera turns toward an off-centre target
    (here to the right, about +y_C) against a commanded turn to the left."""
    q = Q_MAX_M
    command = angular_reference(q, [0.0, -0.3, 0.0])
    X_CT = target_in_camera(3.0, azimuth=0.3)
    s = qp("dt2c").step(q, command, X_CT)
    R_BC = qp("dt2c").kinematics.compute(q).X_BC[:3, :3]
    C_omega = R_BC.T @ realised(q, s.qdot)[3:]
    assert C_omega[1] > 0.1  # turns right, toward the target
    assert np.linalg.norm(s.delta[3:]) > 0.4  # the angular slack took the command
    np.testing.assert_allclose(s.delta[:3], 0.0, atol=1e-3)  # translation still followed
    # HMC, without the FoV term, follows the command away from the target.
    s_hmc = qp("hmc").step(q, command, X_CT)
    np.testing.assert_allclose(realised(q, s_hmc.qdot)[3:], command[3:], atol=0.02)


def test_near_the_commanded_rotation_is_followed():
    q = Q_MAX_M
    command = angular_reference(q, [0.0, -0.3, 0.0])
    s = qp("dt2c").step(q, command, target_in_camera(0.5, azimuth=0.3))
    np.testing.assert_allclose(s.delta, 0.0, atol=1e-3)
    np.testing.assert_allclose(realised(q, s.qdot)[3:], command[3:], atol=1e-3)


def _base_share(q: np.ndarray, distance: float) -> float:
    """The base's share of the flange's linear velocity for a 0.2 m/s approach along z_C."""
    solver = qp("dt2c")
    kin = solver.kinematics.compute(q)
    B_v_E = np.concatenate([kin.X_BC[:3, :3] @ [0.0, 0.0, 0.2], np.zeros(3)])
    s = solver.step(q, B_v_E, target_in_camera(distance))
    base = np.linalg.norm(kin.B_J_E[:3, :N_BASE] @ s.qdot[:N_BASE])
    arm = np.linalg.norm(kin.B_J_E[:3, N_BASE:] @ s.qdot[N_BASE:])
    return base / (base + arm)


def test_lambda_q_favours_the_base_when_far_and_the_arm_when_near():
    assert np.abs(qp("dt2c").kinematics.compute(Q_MAX_M).J_m).max() < 1e-2
    far, near = _base_share(Q_MAX_M, 5.0), _base_share(Q_MAX_M, 0.8)  # ||e_p*|| 4.3, 0.14 m
    assert far > 0.6 and near < 0.45


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_a_parked_base_leaves_the_approach_to_the_arm(controller):
    """``move_base`` False: the base's rates stay zero and the arm alone makes a 0.2 m/s
    approach along z_C, which the whole-body QP shares with the base far from the target."""
    solver = WholeBodyQp(controller, move_base=False)
    kin = solver.kinematics.compute(Q_HOME)
    B_v_E = np.concatenate([kin.X_BC[:3, :3] @ [0.0, 0.0, 0.2], np.zeros(3)])
    s = solver.step(Q_HOME, B_v_E, target_in_camera(3.0))
    assert s.ok and np.abs(s.qdot[:N_BASE]).max() <= TOL  # to ProxQP's tolerance
    along = realised(Q_HOME, s.qdot)[:3] @ B_v_E[:3] / (B_v_E[:3] @ B_v_E[:3])
    assert 0.9 < along < 1.1  # the approach, by the arm (HMC's slack takes a little)
    moving = WholeBodyQp(controller).step(Q_HOME, B_v_E, target_in_camera(3.0))
    assert np.abs(moving.qdot[:N_BASE]).max() > 0.01


def test_with_no_reference_the_arm_climbs_the_manipulability_gradient():
    for controller in CONTROLLERS:
        kin = qp(controller).kinematics.compute(Q_HOME)
        s = qp(controller).step(Q_HOME, np.zeros(6), target_in_camera(1.0))
        assert s.ok and kin.J_m @ s.qdot[N_BASE:] > 0.0
        q_next = Q_HOME.copy()
        q_next[N_BASE:] += 0.01 * s.qdot[N_BASE:]
        assert qp(controller).kinematics.compute(q_next).m_t > kin.m_t


def test_hmc_equals_dt2c_when_fov_is_off_and_the_weights_are_made_equal():
    q = Q_HOME.copy()
    q[2] = 0.4
    B_v_E = np.array([0.3, -0.2, 0.1, 0.05, -0.1, 0.2])
    X_CT = target_in_camera(2.5, azimuth=0.2, elevation=0.1, tilt=np.array([0.1, 0.2, 0.0]))
    kin = qp("dt2c").kinematics.compute(q)
    errors = qp("dt2c").errors(kin, X_CT)
    wqp, hmc = P.whole_body_qp, P.hmc
    e_1 = max(np.abs(errors.C_p_Cstar).sum(), hmc.e_floor)
    e_2 = np.linalg.norm(errors.B_e_p_star)
    slack = [hmc.slack_bound] * 6
    P_dt2c = dataclasses.replace(P, whole_body_qp=dataclasses.replace(
        wqp, w_fov=0.0, d0=1e3, w_eps=hmc.k_eps,  # d0 far: g = M, no adaptive switch
        kappa_plus=wqp.kappa_plus[:N] + slack,
        kappa_minus=wqp.kappa_minus[:N] + [-x for x in slack]))
    P_hmc = dataclasses.replace(P, hmc=dataclasses.replace(
        hmc, w_arm=wqp.w_a, w_base=wqp.w_b * e_1 / (e_2 + wqp.mu), w_slack=wqp.M * e_1,
        eta=wqp.eta))
    s_dt2c = WholeBodyQp("dt2c", P_dt2c).step(q, B_v_E, X_CT)
    s_hmc = WholeBodyQp("hmc", P_hmc).step(q, B_v_E, X_CT)
    assert s_dt2c.ok and s_hmc.ok
    np.testing.assert_allclose(s_hmc.x, s_dt2c.x, atol=1e-5)
    # ... and with the paper's own weights they differ.
    assert np.abs(WholeBodyQp("hmc").step(q, B_v_E, X_CT).x - s_dt2c.x).max() > 1e-2


def test_hmc_public_code_form():
    """HMC as robotics-toolbox-python's holistic_mm_omni.py forms it: e of the flange-to-goal
    transform, epsilon on the base's x joint, all-axes J_m, and qdot rescaled after the
    solve (0.7 / e far, 1.4 near)."""
    public = qp("hmc", hmc_form="public_code")
    hmc = P.hmc
    X_CT = target_in_camera(3.0, azimuth=0.2, tilt=np.array([0.0, 0.3, 0.0]))
    kin = public.kinematics.compute(Q_HOME)
    X_WE = kin.X_WB @ kin.X_BE  # the flange's goal: where it is when {C} is at {C*}
    X_WEstar = kin.X_WC @ X_CT @ P.frames.X_TCstar() @ np.linalg.inv(kin.X_WC) @ X_WE
    E_p_Estar = (np.linalg.inv(X_WE) @ X_WEstar)[:3, 3]
    np.testing.assert_allclose(public.errors(kin, X_CT).E_p_Estar, E_p_Estar, atol=1e-12)
    B_v_E = np.array([0.4, 0.1, 0.0, 0.0, 0.0, 0.2])
    s = public.step(Q_HOME, B_v_E, X_CT)
    e = np.abs(E_p_Estar).sum()
    assert s.ok and e > hmc.rescale_far_m
    unscaled = WholeBodyQp("hmc", hmc_form="public_code")
    unscaled.policy = dataclasses.replace(unscaled.policy, rescale=None)
    u = unscaled.step(Q_HOME, B_v_E, X_CT)
    np.testing.assert_allclose(s.qdot, hmc.rescale_far_gain / e * u.qdot, atol=1e-9)
    np.testing.assert_allclose(s.delta, u.delta, atol=1e-9)  # the QP itself is the same
    assert public.c[0] == pytest.approx(-hmc.k_eps * kin.theta_eps)  # epsilon on x ...
    assert public.c[2] == 0.0  # ... not on the yaw joint
    np.testing.assert_allclose(-public.c[N_BASE:N], manipulability(kin.B_J_E[:, N_BASE:])[1])
    near = public.step(Q_HOME, B_v_E, rigid_inverse(P.frames.X_TCstar()))  # at the goal
    unscaled_near = unscaled.step(Q_HOME, B_v_E, rigid_inverse(P.frames.X_TCstar()))
    np.testing.assert_allclose(near.qdot, hmc.rescale_near_factor * unscaled_near.qdot,
                               atol=1e-9)
    with pytest.raises(ValueError, match="hmc form"):
        WholeBodyQp("hmc", hmc_form="rtb")


def test_a_never_seen_target_holds_the_base_still():
    s = qp("dt2c").step(Q_HOME, np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.1]), None)
    assert s.ok
    np.testing.assert_allclose(s.qdot[:N_BASE], 0.0, atol=1e-3)  # w_b / mu on the base


def test_non_finite_input_gives_a_failed_zero_solution():
    s = qp("dt2c").step(Q_HOME, np.array([np.nan, 0, 0, 0, 0, 0]), target_in_camera(1.0))
    assert not s.ok and s.status == STATUS_NONFINITE_INPUT
    np.testing.assert_array_equal(s.x, 0.0)


def largest_feasible_factor(solver: WholeBodyQp, B_v_E: np.ndarray, margin: float = 0.0,
                            rows: bool = False) -> float:
    """The oracle: max alpha in [0, 1] with G x = alpha B_v_E for some x in the solver's
    box (its last step's G and box), each bound moved inwards by ``margin`` / 2 of its
    range, and with ``rows`` its inequality rows C x <= u, by HiGHS's simplex (scipy), not
    ProxQP."""
    cost = np.zeros(N + 7)
    cost[-1] = -1.0
    inset = 0.5 * margin * (solver.x_upper - solver.x_lower)
    bounds = zip(solver.x_lower + inset, solver.x_upper - inset, strict=True)
    inequalities = {}
    if rows:
        inequalities = {"A_ub": np.hstack([solver.C, np.zeros((len(solver.u), 1))]),
                        "b_ub": solver.u}
    result = linprog(cost, A_eq=np.hstack([solver.G, -B_v_E[:, None]]), b_eq=np.zeros(6),
                     bounds=[*bounds, (0.0, 1.0)], method="highs", **inequalities)
    assert result.status == 0
    return float(result.x[-1])


def test_an_unreachable_reference_is_scaled_and_met_as_far_as_the_bounds_allow():
    B_v_E = np.array([3.0, 0.0, 0.0, 0.0, 0.0, 0.3])
    margin = P.whole_body_qp.scale_margin
    for scaling in REFERENCE_SCALINGS:
        solver = qp("dt2c", scaling)
        s = solver.step(Q_HOME, B_v_E, target_in_camera(4.5))
        pol = solver.policy
        alpha = largest_feasible_factor(solver, B_v_E)
        if scaling == "exact":  # as far as (1b)-(1d) allow, to the margin
            assert s.reference_scale == pytest.approx(
                largest_feasible_factor(solver, B_v_E, margin), rel=1e-7)
            assert alpha * (1.0 - margin) - 1e-12 <= s.reference_scale < alpha
        else:  # until the slack alone could realise it: more than the bounds need
            assert s.reference_scale == pytest.approx(pol.x_upper[N] / 3.0)
            assert s.reference_scale < 0.5 * alpha
        assert s.ok
        np.testing.assert_allclose(solver.b, s.reference_scale * B_v_E)  # direction kept
        np.testing.assert_allclose(solver.G @ s.x, solver.b, atol=TOL)  # and realised
        assert s.qdot[0] > 0.5 * pol.x_upper[0]  # the base drives ahead
        assert np.all(s.qdot >= pol.x_lower[:N] - TOL) and np.all(s.qdot <= pol.x_upper[:N] + TOL)
        assert np.all(s.delta >= pol.x_lower[N:] - TOL) and np.all(s.delta <= pol.x_upper[N:] + TOL)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    arm_fraction=st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6),
    v=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    omega=st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3),
)
def test_the_exact_factor_is_the_largest_the_bounds_allow(arm_fraction, v, omega):
    """Property: scaled only as much as (1b)-(1d) need (HiGHS's LP as the oracle), even near
    a joint limit (the dampers narrow the box), and the QP then solved."""
    arm = _lower + 0.05 + np.asarray(arm_fraction) * (_upper - _lower - 0.1)
    q = np.concatenate([[0.0, 0.0, 0.0], arm])
    B_v_E = np.concatenate([v, omega])
    solver = qp("dt2c", "exact")
    s = solver.step(q, B_v_E, target_in_camera(3.0))
    expected = largest_feasible_factor(solver, B_v_E, P.whole_body_qp.scale_margin)
    if np.abs(B_v_E / solver._slack_bound).max() <= 1.0:
        expected = 1.0  # the slack alone realises it
    assert s.reference_scale == pytest.approx(expected, rel=1e-6)
    assert s.ok, f"status {s.status}"
    np.testing.assert_allclose(solver.G @ s.x, s.reference_scale * B_v_E, atol=TOL)


def test_unknown_controller_is_refused():
    with pytest.raises(ValueError, match="controller"):
        WholeBodyQp("mpc")


# --- the LeafSystem ------------------------------------------------------------------------

def _controller_context(controller: str, B_v_E: np.ndarray, valid: float = 1.0,
                        X_CT: np.ndarray | None = None, params: PaperParams | None = None,
                        loss_policy: str = "stop", tracking: float = 1.0):
    system = WholeBodyController(controller, params=params, loss_policy=loss_policy)
    context = system.CreateDefaultContext()
    at_rest = RobotKinematics().compute(np.concatenate([Q_HOME, np.zeros(N)]))
    system.GetInputPort("kinematics").FixValue(context, AbstractValue.Make(at_rest))
    system.GetInputPort("B_v_E").FixValue(context, B_v_E)
    fix_target(system, context,
               RigidTransform(target_in_camera(2.0, azimuth=0.2) if X_CT is None else X_CT))
    system.GetInputPort("valid").FixValue(context, [valid])
    system.GetInputPort("tracking").FixValue(context, [tracking])
    return system, context


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_controller_commands_within_bounds(controller):
    B_v_E = np.array([3.0, 0.5, 0.0, 0.0, 0.0, 0.6])  # beyond what DT²C's bounds reach
    system, context = _controller_context(controller, B_v_E)
    simulator = Simulator(system, context)
    simulator.AdvanceTo(0.02)  # 11 updates at 500 Hz
    command = system.GetOutputPort("velocity_command").Eval(context)
    policy = system._qp.policy
    assert np.all(command >= policy.x_lower[:N]) and np.all(command <= policy.x_upper[:N])
    assert np.abs(command).max() > 0.1
    assert system.GetOutputPort("failures").Eval(context)[0] == 0
    iterations, solve_us, status, scale = system.GetOutputPort("qp_info").Eval(context)
    assert iterations >= 0 and solve_us > 0 and status == 0
    if controller != "hmc":  # DT²C's bounds kappa
        assert 1.0 / 3.0 < scale < 1.0  # more than the slack alone could realise
    else:
        assert scale == 1.0  # HMC's slack bounds: +-10


def test_nan_input_commands_zero_and_counts_one_failure(caplog):
    system, context = _controller_context("dt2c", np.array([np.nan, 0, 0, 0, 0, 0]))
    simulator = Simulator(system, context)
    simulator.AdvanceTo(0.5 / P.experiments.qp_rate_hz)  # exactly one update, at t = 0
    np.testing.assert_array_equal(system.GetOutputPort("velocity_command").Eval(context), 0.0)
    assert system.GetOutputPort("failures").Eval(context)[0] == 1
    assert system.GetOutputPort("qp_info").Eval(context)[2] == STATUS_NONFINITE_INPUT
    assert "non-finite" in caplog.text
    simulator.AdvanceTo(4.5 / P.experiments.qp_rate_hz)
    assert system.GetOutputPort("failures").Eval(context)[0] == 5
    assert caplog.text.count("non-finite") == 1  # logged once


def test_hold_fov_holds_a_lost_target_in_the_world_frame():
    B_v_E = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    system, context = _controller_context("dt2c", B_v_E, loss_policy="hold_fov")
    simulator = Simulator(system, context)
    simulator.AdvanceTo(0.01)
    seen = system.GetOutputPort("velocity_command").Eval(context).copy()
    fix_target(system, context, RigidTransform())  # stale and meaningless
    system.GetInputPort("valid").FixValue(context, [0.0])
    simulator.AdvanceTo(0.02)
    held = system.GetOutputPort("velocity_command").Eval(context)
    np.testing.assert_allclose(held, seen, atol=1e-4)  # the robot stood still: same target
    # The servo gives up (zero reference, not tracking): the FoV term still turns the camera.
    system.GetInputPort("B_v_E").FixValue(context, np.zeros(6))
    system.GetInputPort("tracking").FixValue(context, [0.0])
    simulator.AdvanceTo(0.03)
    turning = system.GetOutputPort("velocity_command").Eval(context)
    assert np.abs(turning).max() > 0.05
    # Never seen at all: the fallback (camera at {C*}), no failure.
    system, context = _controller_context("dt2c", B_v_E, valid=0.0, loss_policy="hold_fov",
                                          tracking=0.0)
    Simulator(system, context).AdvanceTo(0.01)
    assert system.GetOutputPort("failures").Eval(context)[0] == 0
    assert np.all(np.isfinite(system.GetOutputPort("velocity_command").Eval(context)))


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_stop_commands_zero_while_the_servo_has_lost_the_target(controller):
    system, context = _controller_context(controller, np.zeros(6), valid=0.0, tracking=0.0)
    simulator = Simulator(system, context)
    simulator.AdvanceTo(0.01)
    np.testing.assert_array_equal(system.GetOutputPort("velocity_command").Eval(context), 0.0)
    assert system.GetOutputPort("qp_info").Eval(context)[2] == STATUS_STOPPED
    assert system.GetOutputPort("failures").Eval(context)[0] == 0  # not a failure
    system.GetInputPort("B_v_E").FixValue(context, np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.1]))
    system.GetInputPort("valid").FixValue(context, [1.0])
    system.GetInputPort("tracking").FixValue(context, [1.0])  # seen again: moves again
    simulator.AdvanceTo(0.02)
    assert np.abs(system.GetOutputPort("velocity_command").Eval(context)).max() > 0.05
    with pytest.raises(ValueError, match="loss_policy"):
        WholeBodyController(controller, loss_policy="search")


def test_on_the_station_the_flange_moves_as_referenced():
    """End to end with the velocity-controlled plant: the command's convention
    ([v_x^B, v_y^B, yaw rate, arm rates]) is the plant's, so B_v_E is realised."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import (
        ConstantValueSource,
        ConstantVectorSource,
        LogVectorOutput,
    )

    from dt2c_drake.sim.plant import add_station, connect_command
    from dt2c_drake.sim.scenario import load_scenario

    builder = DiagramBuilder()
    station = add_station(builder, load_scenario("static_target"))
    controller = builder.AddSystem(WholeBodyController("dt2c"))
    B_v_E = np.array([0.2, 0.1, 0.0, 0.0, 0.0, 0.1])
    X_CT = RigidTransform(target_in_camera(np.linalg.norm(P.frames.T_t_Cstar)))  # near: the
    # command is followed
    sources = {
        "B_v_E": ConstantVectorSource(B_v_E),
        "X_CT": ConstantValueSource(AbstractValue.Make(X_CT)),
        "goal": ConstantValueSource(AbstractValue.Make(measured_pose_error(
            X_CT.GetAsMatrix4().tolist(), P.frames.X_TCstar().tolist()))),
        "valid": ConstantVectorSource([1.0]),
        "tracking": ConstantVectorSource([1.0]),
    }
    for name, source in sources.items():
        builder.Connect(builder.AddSystem(source).get_output_port(),
                        controller.GetInputPort(name))
    kinematics = builder.AddSystem(ControllerKinematics())
    builder.Connect(station.robot_state, kinematics.robot_state)
    builder.Connect(kinematics.kinematics, controller.GetInputPort("kinematics"))
    connect_command(builder, station, controller.GetOutputPort("velocity_command"),
                    controller.GetOutputPort("command_time"))
    logger = LogVectorOutput(station.robot_state, builder, 0.05)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(1.5)
    q = logger.FindLog(simulator.get_context()).data()[:N]
    kinematics = qp("dt2c").kinematics
    a, b = kinematics.compute(q[:, -3]), kinematics.compute(q[:, -1])  # 0.1 s apart
    X_WE_a, X_WE_b = a.X_WB @ a.X_BE, b.X_WB @ b.X_BE
    R_WB = Rotation.from_matrix(a.X_WB[:3, :3]) * Rotation.from_rotvec([0, 0, 0.005])  # mid
    v_B = R_WB.inv().apply(X_WE_b[:3, 3] - X_WE_a[:3, 3]) / 0.1
    w_W = Rotation.from_matrix(X_WE_b[:3, :3] @ X_WE_a[:3, :3].T).as_rotvec() / 0.1
    # The station's drives lag the command by a few per cent; the direction is the test.
    V, V_ref = np.concatenate([v_B, w_W]), B_v_E  # rotation about z: same in {W} and {B}
    assert V @ V_ref / (np.linalg.norm(V) * np.linalg.norm(V_ref)) > 0.999
    assert np.linalg.norm(V) == pytest.approx(np.linalg.norm(V_ref), rel=0.1)
    assert controller.GetOutputPort("failures").Eval(
        controller.GetMyContextFromRoot(simulator.get_context()))[0] == 0


# --- vDT²C's detectability task (V1)-(V4) --------------------------------------------------


def _oblique_board(alpha_deg: float, distance: float = 2.5) -> np.ndarray:
    """X_CT: the board ahead, turned about its vertical axis so that it is seen at
    ``alpha_deg`` from its normal."""
    return target_in_camera(distance, tilt=np.array([0.0, math.radians(alpha_deg), 0.0]))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    arm_fraction=st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6),
    v=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    omega=st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3),
    target=st.tuples(st.floats(0.5, 6.0), st.floats(-0.75, 0.75), st.floats(-0.5, 0.5)),
    tilt=st.lists(st.floats(-1.45, 1.45), min_size=3, max_size=3),
)
def test_vdt2c_keeps_its_dampers_and_scales_only_as_they_need(arm_fraction, v, omega, target,
                                                               tilt):
    """Property: the rows C x <= u hold (or the step was solved without them, counted), and
    the exact factor is the largest that (1b)-(1d) and the rows allow (HiGHS's LP)."""
    arm = _lower + 0.05 + np.asarray(arm_fraction) * (_upper - _lower - 0.1)
    q = np.concatenate([[0.0, 0.0, 0.0], arm])
    B_v_E = np.concatenate([v, omega])
    solver = qp("vdt2c")
    relaxed = solver.relaxed_steps
    s = solver.step(q, B_v_E, target_in_camera(*target, tilt=np.asarray(tilt)))
    assert s.ok, f"status {s.status}"
    np.testing.assert_allclose(solver.G @ s.x, s.reference_scale * B_v_E, atol=TOL)
    if solver.relaxed_steps == relaxed:
        assert np.all(solver.C @ s.x <= solver.u + TOL)
    margin = P.whole_body_qp.scale_margin
    zero_feasible = np.all(solver.u >= 0.0) and np.all(solver.x_lower[:N] <= 0.0)
    if np.abs(B_v_E / solver._slack_bound).max() <= 1.0 and zero_feasible:
        assert s.reference_scale == 1.0
    elif s.reference_scale < 1.0:
        assert s.reference_scale == pytest.approx(
            largest_feasible_factor(solver, B_v_E, margin, rows=True), rel=1e-6, abs=1e-7)


def test_a_board_turning_edge_on_is_turned_back_and_dt2c_lets_it_turn():
    """Seen at 73 degrees (within rho_s of the 75 degree limit), with a reference that
    slides the camera sideways, away from the board's normal: vDT²C moves the camera so
    that the board turns back toward it, at least as fast as its damper asks; DT²C follows
    the reference, turning the board further away."""
    X_CT = _oblique_board(73.0)
    det_qp = qp("vdt2c")
    # The board's normal points back and to -x_C: a camera sliding to +x_C turns it away.
    B_v_E = np.concatenate([det_qp.kinematics.compute(Q_MAX_M).X_BC[:3, :3] @ [0.4, 0, 0],
                            np.zeros(3)])
    rates = {}
    for controller in ("vdt2c", "dt2c"):
        s = qp(controller).step(Q_MAX_M, B_v_E, X_CT)
        assert s.ok
        rates[controller] = det_qp.detectability.J_alpha @ s.qdot
    det = det_qp.detectability
    assert math.degrees(det.alpha) == pytest.approx(73.0, abs=1e-6)
    v = P.vdt2c
    bound = v.eta * (det_qp.policy.limits.max_view_angle - det.alpha - v.rho_s) / (
        v.rho_i - v.rho_s)
    assert bound < 0.0
    assert rates["vdt2c"] <= bound + TOL
    assert rates["dt2c"] > 0.05


def test_the_viewing_angle_weight_rises_toward_the_limit():
    """(V4): h_view = w_view sigma(alpha) sigma(||e_p||): nothing while the board faces the
    camera, half of w_view (far from {C*}) where the damper starts, nearly w_view at the
    limit, and the desired rate turns the board back beyond alpha_0."""
    solver = WholeBodyQp("vdt2c")
    kin = solver.kinematics.compute(Q_HOME)
    limit = math.degrees(solver.policy.limits.max_view_angle)
    alpha_0 = limit - math.degrees(P.vdt2c.rho_i)
    weights = {a: solver.build(kin, Q_HOME, np.zeros(6), _oblique_board(a, 4.0))
               for a in (0.0, alpha_0, limit)}
    w_view = P.vdt2c.w_view
    assert weights[0.0].h_view < 1e-6 * w_view
    assert weights[alpha_0].h_view == pytest.approx(0.5 * w_view, rel=1e-3)
    assert weights[limit].h_view > 0.99 * w_view
    assert weights[alpha_0].view_rate == pytest.approx(0.0, abs=1e-9)
    assert weights[limit].view_rate < 0.0
    # near {C*}, the pose task: the term is off
    near = solver.build(kin, Q_HOME, np.zeros(6), _oblique_board(limit, 0.7))
    assert near.h_view < 0.1 * w_view


def test_a_step_the_dampers_make_infeasible_is_solved_without_them():
    solver = WholeBodyQp("vdt2c")
    kin = solver.kinematics.compute(Q_HOME)
    solver.build(kin, Q_HOME, np.zeros(6), _oblique_board(10.0))
    solver.C[0, 0], solver.u[0] = 1.0, -5.0  # v_x <= -5 m/s: beyond the base's bound
    solver._rows_active = 1
    s = solver.solve_built()
    assert s.ok and solver.relaxed_steps == 1
    assert np.all(s.qdot >= solver.x_lower[:N] - TOL) and np.all(s.qdot <= solver.x_upper[:N] + TOL)


def test_vdt2c_equals_dt2c_while_the_board_faces_the_camera():
    """Far from every limit the task is inactive: the same solution as DT²C's (the soft
    term's weight ~1e-11 of w_view)."""
    X_CT = target_in_camera(3.0, azimuth=0.1)
    B_v_E = np.array([0.3, 0.1, 0.0, 0.0, 0.05, 0.1])
    solutions = [WholeBodyQp(c).step(Q_MAX_M, B_v_E, X_CT) for c in ("dt2c", "vdt2c")]
    np.testing.assert_allclose(solutions[0].x, solutions[1].x, atol=TOL)


def test_proxqp_can_report_a_feasible_scaled_reference_infeasible():
    """The QP of one vDT²C step on the static target turned 72 degrees (the reference scaled
    to 0.879 by the exact LP, one damper row loose): HiGHS finds it feasible; ProxQP reports
    it primal infeasible, with or without the rows; backed off by scale_margin it solves.
    Why WholeBodyQp.step backs the reference off once after a failed solve."""
    data = np.load(Path(__file__).parent / "data" / "proxqp_false_infeasible.npz")
    W, c, G, b, lower, upper, C, u = (data[k] for k in ("W", "c", "G", "b", "lo", "hi", "C", "u"))
    feasible = linprog(np.zeros(N_X), A_eq=G, b_eq=b, A_ub=C, b_ub=u,
                       bounds=list(zip(lower, upper, strict=True)), method="highs")
    assert feasible.status == 0
    p = P.whole_body_qp
    for factor in (1.0, 1.0 - p.scale_margin):
        solver = WarmStartedQp(N_X, N_SLACK, p.qp_eps_abs, p.qp_eps_primal_inf, p.qp_max_iter,
                               len(u), p.qp_max_iter_in)
        status, _ = solver.solve((W, c, G, factor * b, lower, upper, C, u), True)
        assert (status == SOLVED) == (factor < 1.0)


def test_a_failed_solve_is_tried_once_more_with_the_reference_backed_off(monkeypatch):
    solver = WholeBodyQp("dt2c")
    solve_built = WholeBodyQp.solve_built
    calls = []

    def fail_first(self):
        calls.append(self.b.copy())
        if len(calls) == 1:
            return QpSolution(np.zeros(N_X), False, 2, 7, 1.0)
        return solve_built(self)

    monkeypatch.setattr(WholeBodyQp, "solve_built", fail_first)
    B_v_E = np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.1])
    s = solver.step(Q_HOME, B_v_E, target_in_camera(2.0))
    backoff = 1.0 - P.whole_body_qp.scale_margin
    assert s.ok and solver.backoff_steps == 1 and len(calls) == 2
    np.testing.assert_allclose(calls[1], backoff * calls[0])
    assert s.reference_scale == pytest.approx(backoff)
    np.testing.assert_allclose(solver.G @ s.x, backoff * B_v_E, atol=TOL)
    assert s.iterations >= 7


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_the_solvers_settings_come_from_the_yaml(controller):
    """ProxQP's tolerance, iteration cap and inner iterations' cap (a warm start after the
    collision rows change can otherwise spend ProxQP's default 1500 in one outer iteration,
    docs/performance.md) are the YAML's."""
    p = P.whole_body_qp
    settings = WholeBodyQp(controller, collision=P.collision)._solver.qp.settings
    assert (settings.eps_abs, settings.max_iter, settings.max_iter_in) == (
        p.qp_eps_abs, p.qp_max_iter, p.qp_max_iter_in)
