"""vDT²C's detectability task: the angles, their Jacobians, the dampers (V1)-(V3)."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dt2c_drake.control.detectability import (
    DetectabilityLimits,
    detectability,
    detectability_rows,
    velocity_damper,
)
from dt2c_drake.control.kinematics import RobotKinematics
from dt2c_drake.models import ARM_HOME, N_BASE, N
from dt2c_drake.params import paper_params
from dt2c_drake.perception.config import vision_config

P = paper_params()
V = P.vdt2c
EASING = P.whole_body_qp.damper_easing
KIN = RobotKinematics()
C_P_CE = tuple(KIN.compute(np.zeros(N)).X_CE[:3, 3].tolist())
LIMITS = DetectabilityLimits.from_vision(vision_config())
_lower, _upper = KIN.q_lower[N_BASE:], KIN.q_upper[N_BASE:]
_BOX = np.asarray(P.whole_body_qp.kappa_plus[:N])


def board_in_world(X_WC: np.ndarray, C_p_CT: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    """X_WT: the board at ``C_p_CT`` from the camera, facing it (R_CT = R_TC*^T), tilted by the
    rotation vector ``tilt`` about its centre."""
    X_CT = np.eye(4)
    X_CT[:3, :3] = Rotation.from_rotvec(tilt).as_matrix() @ P.frames.X_TCstar()[:3, :3].T
    X_CT[:3, 3] = C_p_CT
    return X_WC @ X_CT


def angles_at(q: np.ndarray, X_WT: np.ndarray):
    kin = KIN.compute(q)
    return detectability(kin.B_J_E, kin.R_BC, C_P_CE, np.linalg.inv(kin.X_WC) @ X_WT)


def moved(q: np.ndarray, qdot: np.ndarray, h: float) -> np.ndarray:
    """q after h of qdot, whose base rates are in the current base frame (kinematics.py)."""
    c, s = math.cos(q[2]), math.sin(q[2])
    out = q + h * qdot
    out[0] = q[0] + h * (c * qdot[0] - s * qdot[1])
    out[1] = q[1] + h * (s * qdot[0] + c * qdot[1])
    return out


configurations = st.tuples(
    st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi)),
    st.lists(st.floats(0.1, 0.9), min_size=6, max_size=6),
    st.tuples(st.floats(0.5, 6.0), st.floats(-0.6, 0.6), st.floats(-0.5, 0.5)),
    st.lists(st.floats(-1.4, 1.4), min_size=3, max_size=3))


def _q_and_board(configuration):
    base, fraction, (distance, azimuth, elevation), tilt = configuration
    q = np.concatenate([base, _lower + np.asarray(fraction) * (_upper - _lower)])
    X_WC = KIN.compute(q).X_WC
    C_p_CT = distance * np.array([math.sin(azimuth) * math.cos(elevation), -math.sin(elevation),
                                  math.cos(azimuth) * math.cos(elevation)])
    return q, board_in_world(X_WC, C_p_CT, np.asarray(tilt))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(configurations)
def test_the_jacobians_are_the_angles_derivatives(configuration):
    """(V1), (V2) against central differences along each of the 9 joint rates (alpha away
    from 0, where it is not differentiable)."""
    q, X_WT = _q_and_board(configuration)
    det = angles_at(q, X_WT)
    assume(det.alpha > 1e-3)
    h = 1e-6
    for j in range(N):
        e = np.zeros(N)
        e[j] = 1.0
        after, before = angles_at(moved(q, e, h), X_WT), angles_at(moved(q, e, -h), X_WT)
        finite = [(getattr(after, a) - getattr(before, a)) / (2 * h)
                  for a in ("alpha", "phi_x", "phi_y")]
        np.testing.assert_allclose(det.J[:, j], finite, atol=1e-6, rtol=1e-5)


@settings(max_examples=40, deadline=None)
@given(configurations)
def test_the_angles_are_the_geometric_ones(configuration):
    q, X_WT = _q_and_board(configuration)
    det = angles_at(q, X_WT)
    X_WC = KIN.compute(q).X_WC
    sight = X_WC[:3, 3] - X_WT[:3, 3]  # from {T} to {C}
    d = np.linalg.norm(sight)
    assert det.d == pytest.approx(d)
    n = X_WT[:3, 2]
    assert det.alpha == pytest.approx(math.atan2(np.linalg.norm(np.cross(n, sight)), n @ sight),
                                      abs=1e-7)  # acos's rounding near 0: ~1.5e-8
    x, y, z = X_WC[:3, :3].T @ -sight
    assert det.phi_x == pytest.approx(math.atan2(x, z)) and det.phi_y == pytest.approx(
        math.atan2(y, z))


def test_a_board_facing_the_camera_has_no_viewing_angle_gradient():
    q = np.concatenate([[0.0, 0.0, 0.0], ARM_HOME])
    X_WC = KIN.compute(q).X_WC
    det = angles_at(q, board_in_world(X_WC, np.array([0.0, 0.0, 2.0]), np.zeros(3)))
    assert det.alpha == pytest.approx(0.0, abs=1e-7)
    np.testing.assert_array_equal(det.J_alpha, 0.0)


def test_undefined_where_the_target_is_in_the_image_plane():
    X_CT = np.eye(4)
    X_CT[:3, 3] = [0.0, 0.5, 0.0]  # beside the camera, on its image plane's y axis
    kin = KIN.compute(np.concatenate([[0.0, 0.0, 0.0], ARM_HOME]))
    assert detectability(kin.B_J_E, kin.R_BC, C_P_CE, X_CT) is None


def test_the_limits_are_the_detectors_and_the_cameras():
    vision = vision_config()
    vision.projected.max_view_angle_deg = 75.0
    vision.camera = dataclasses.replace(vision.camera, width=848, height=480, fov_x_deg=90.0)
    limits = DetectabilityLimits.from_vision(vision)
    assert math.degrees(limits.max_view_angle) == pytest.approx(75.0)
    assert math.degrees(limits.half_fov_x) == pytest.approx(45.0)
    assert math.degrees(limits.half_fov_y) == pytest.approx(math.degrees(math.atan(480 / 848)))
    assert LIMITS.max_view_angle > 0.0  # from vision.yaml


@given(rho=st.floats(-1.0, 2.0), rho_i=st.floats(0.2, 1.0), rho_s=st.floats(0.0, 0.15),
       eta=st.floats(0.1, 2.0))
def test_the_damper_has_neos_form(rho, rho_i, rho_s, eta):
    """(V3): inactive beyond rho_i; below it at most eta, zero at rho_s, negative within it."""
    bound = velocity_damper(rho, rho_i, rho_s, eta)
    if rho >= rho_i:
        assert bound is None
        return
    assert bound <= eta
    assert (bound < 0.0) == (rho < rho_s)
    assert velocity_damper(rho_s, rho_i, rho_s, eta) == 0.0


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(configurations)
def test_each_row_is_the_damper_or_satisfiable_within_the_box(configuration):
    q, X_WT = _q_and_board(configuration)
    det = angles_at(q, X_WT)
    A, b = np.full((3, N), np.nan), np.full(3, np.nan)
    active = detectability_rows(det, LIMITS, V.rho_i, V.rho_s, V.eta, V.image_rho_i,
                                V.image_rho_s, -_BOX, _BOX, A, b, EASING)
    distances = (LIMITS.max_view_angle - det.alpha, LIMITS.half_fov_x - abs(det.phi_x),
                 LIMITS.half_fov_y - abs(det.phi_y))
    influence = (V.rho_i, V.image_rho_i, V.image_rho_i)
    assert active == sum(r < r_i for r, r_i in zip(distances, influence, strict=True))
    for k, (rho, rho_i) in enumerate(zip(distances, influence, strict=True)):
        if rho >= rho_i:  # inactive: 0 qdot <= 1
            np.testing.assert_array_equal(A[k], 0.0)
            assert b[k] == 1.0
            continue
        sign = 1.0 if k == 0 else math.copysign(1.0, (det.phi_x, det.phi_y)[k - 1])
        np.testing.assert_array_equal(A[k], sign * det.J[k])  # s_dot of |angle|
        fastest = np.minimum(A[k] * -_BOX, A[k] * _BOX).sum()
        assert b[k] >= EASING * fastest - 1e-12  # satisfiable: a fraction of the fastest
        r_s = V.rho_s if k == 0 else V.image_rho_s
        assert b[k] == pytest.approx(max(velocity_damper(rho, rho_i, r_s, V.eta),
                                         EASING * fastest))
