"""IPVS's interacting multiple models (CV + CT) of the vehicle's planar motion: the models,
the filter on synthetic ground-plane tracks against ground truth, and the goal it predicts."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dt2c_drake.estimation.imm import (
    PlanarTargetImm,
    ct_jacobian,
    ct_step,
    cv_jacobian,
    cv_step,
    frame_on_vehicle,
    predict_vehicle,
    wrap_angle,
)
from dt2c_drake.models import vehicle_in_board, vehicle_measurement
from dt2c_drake.params import paper_params

PERIOD = 1.0 / 30.0
DISTANCE = 2.0  # m from the camera: the measurement noise's scale
states = st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-4, 4), st.floats(-2.5, 2.5),
                   st.floats(-4, 4))


@settings(max_examples=60, deadline=None)
@given(states, st.floats(0.005, 0.5), st.booleans())
def test_jacobians_match_central_differences(x, T, small_turn) -> None:
    x = np.array(x)
    if small_turn:  # the series branch of sinc'
        x[4] *= 1e-6
    for step, jacobian in ((ct_step, ct_jacobian), (cv_step, cv_jacobian)):
        numeric = np.empty((5, 5))
        for i in range(5):
            e = np.zeros(5)
            e[i] = 1e-6
            numeric[:, i] = (np.array(step(x + e, T)) - np.array(step(x - e, T))) / 2e-6
        np.testing.assert_allclose(jacobian(x, T), numeric, atol=1e-6)


def test_coordinated_turn_stays_on_its_circle_and_is_straight_without_turn() -> None:
    radius, v = 1.5, 1.2
    x = [radius, 0.0, math.pi / 2, v, v / radius]  # counter-clockwise about the origin
    for _ in range(200):
        x = ct_step(x, 0.05)
        assert math.hypot(x[0], x[1]) == pytest.approx(radius, abs=1e-12)
    assert x[2] == pytest.approx(math.pi / 2 + 200 * 0.05 * v / radius)
    straight = ct_step([0.0, 0.0, 0.3, 2.0, 0.0], 0.5)
    assert straight[:2] == pytest.approx([math.cos(0.3), math.sin(0.3)])
    assert ct_step([0.0, 0.0, 0.3, 2.0, 1e-9], 0.5)[:2] == pytest.approx(straight[:2])
    assert cv_step([0.0, 0.0, 0.3, 2.0, 0.7], 0.5) == pytest.approx([*straight[:3], 2.0, 0.0])


def _track(omega_of_t, duration_s: float, v: float = 1.5, noise: float = 0.02, seed: int = 0
           ) -> tuple[PlanarTargetImm, list[np.ndarray], list[float], list[float]]:
    """Feeds the IMM a vehicle driving at v with turn rate omega_of_t(t), measured at 30 Hz
    with ``noise`` std (m, rad); returns it, the true states, the errors of its position and
    its CT probabilities per frame."""
    rng = np.random.default_rng(seed)
    imm = PlanarTargetImm(PERIOD)
    x = np.array([0.0, 0.0, 0.0, v, 0.0])
    truth, errors, mu_ct = [], [], []
    for k in range(round(duration_s / PERIOD)):
        t = k * PERIOD
        x[4] = omega_of_t(t)
        x = np.array(ct_step(x, PERIOD))
        z = x[:3] + rng.normal(0.0, noise, 3)
        assert imm.update(t, z, 0.6, DISTANCE)
        truth.append(x.copy())
        errors.append(float(np.hypot(*(imm.x[:2] - x[:2]))))
        mu_ct.append(float(imm.mu[1]))
    return imm, truth, errors, mu_ct


def test_straight_track_is_cv_and_its_speed_is_estimated() -> None:
    imm, _, errors, mu_ct = _track(lambda t: 0.0, 4.0)
    assert max(mu_ct[30:]) < 0.3  # after a second, CV explains it
    assert imm.x[3] == pytest.approx(1.5, abs=0.05)
    assert abs(imm.x[4]) < 0.05
    assert np.sqrt(np.mean(np.square(errors[30:]))) < 0.02  # below the measurement's 0.02


def test_constant_turn_is_ct_and_its_turn_rate_is_estimated() -> None:
    imm, truth, _, mu_ct = _track(lambda t: 1.0, 5.0)
    assert min(mu_ct[45:]) > 0.8
    assert imm.x[4] == pytest.approx(1.0, abs=0.1)
    assert imm.x[3] == pytest.approx(1.5, abs=0.1)
    # Its prediction 0.5 s ahead stays on the circle: within 5 cm of the truth.
    future = ct_step(truth[-1], 0.5)
    predicted = predict_vehicle(imm.model(), imm.t_last + 0.5)
    assert np.hypot(predicted[0] - future[0], predicted[1] - future[1]) < 0.05


def test_mode_probabilities_switch_at_a_turn_onset() -> None:
    onset = 3.0
    _, _, _, mu_ct = _track(lambda t: 0.0 if t < onset else 1.2, 6.0)
    k_onset = round(onset / PERIOD)
    assert max(mu_ct[30:k_onset]) < 0.3
    switched = next(k for k in range(k_onset, len(mu_ct)) if mu_ct[k] > 0.8)
    assert (switched - k_onset) * PERIOD < 0.5  # within half a second of the turn
    assert min(mu_ct[switched + 15:]) > 0.7


def test_measurement_noise_grows_with_the_distance() -> None:
    p = paper_params().ipvs
    imm = PlanarTargetImm(PERIOD)
    R_near, R_far = imm.measurement_noise(1.0), imm.measurement_noise(5.0)
    assert math.sqrt(R_near[0, 0]) == pytest.approx(p.position_std_base_m + p.position_std_per_m)
    assert np.all(np.diag(R_far) > np.diag(R_near))


def test_outliers_are_gated_and_a_persistent_jump_restarts_the_filter() -> None:
    imm, truth, _, _ = _track(lambda t: 0.0, 2.0, noise=0.01)
    before = imm.to_vector()
    t = imm.t_last + PERIOD
    flipped = truth[-1][:3] + np.array([0.0, 0.0, math.pi])  # the board's pose flipped
    assert not imm.update(t, flipped, 0.6, DISTANCE)
    assert imm.num_gated == 1
    np.testing.assert_array_equal(imm.to_vector()[:-2], before[:-2])  # counters aside
    jumped = truth[-1][:3] + np.array([2.0, 0.0, 0.0])  # the flip was the first rejection in a row
    limit = paper_params().ipvs.gate_max_rejections
    for k in range(1, limit):
        assert not imm.update(t + k * PERIOD, jumped, 0.6, DISTANCE)
    assert imm.update(t + limit * PERIOD, jumped, 0.6, DISTANCE)
    assert imm.num_resets == 1 and imm.x[:2] == pytest.approx(jumped[:2])


def test_rejects_non_finite_and_old_measurements_and_restarts_after_a_long_gap() -> None:
    imm, truth, _, _ = _track(lambda t: 0.0, 1.0)
    state = imm.to_vector()
    assert not imm.update(imm.t_last + PERIOD, [np.nan, 0.0, 0.0], 0.6, DISTANCE)
    assert not imm.update(imm.t_last, truth[-1][:3], 0.6, DISTANCE)
    assert (imm.num_rejected_nan, imm.num_rejected_time) == (1, 1)
    np.testing.assert_array_equal(imm.to_vector()[:-5], state[:-5])
    gap = paper_params().kalman.reset_timeout_s + 0.1
    assert imm.update(imm.t_last + gap, [5.0, 5.0, 1.0], 0.6, DISTANCE)
    assert imm.num_resets == 1 and imm.x[3] == 0.0


def test_state_vector_round_trip_and_heading_unwrapping() -> None:
    imm = PlanarTargetImm(PERIOD)
    x = [0.0, 0.0, math.pi - 0.05, 1.0, 0.4]  # crosses +-pi while turning left
    for k in range(60):
        x = ct_step(x, PERIOD)
        assert imm.update(k * PERIOD, [x[0], x[1], wrap_angle(x[2])], 0.6, DISTANCE)
    assert imm.x[2] == pytest.approx(x[2], abs=0.05)  # unwrapped, no 2 pi jump
    copy = PlanarTargetImm(PERIOD)
    copy.load_vector(imm.to_vector())
    np.testing.assert_array_equal(copy.to_vector(), imm.to_vector())
    assert copy.model() == imm.model()
    with pytest.raises(ValueError, match="entries"):
        copy.load_vector(np.zeros(3))


@settings(max_examples=40, deadline=None)
@given(states, st.floats(0.0, 1.0))
def test_frame_on_vehicle_is_X_WV_X_VF_and_its_rigid_velocity(x, height) -> None:
    X_VT = np.linalg.inv(vehicle_in_board())
    vehicle = [*x, height]

    def pose(vehicle):
        px, py, psi, *_ = vehicle
        X_WV = np.eye(4)
        X_WV[:2, :2] = [[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]]
        X_WV[:3, 3] = [px, py, height]
        return X_WV @ X_VT

    R, p, v = frame_on_vehicle(vehicle, X_VT[:3, :3].tolist(), X_VT[:3, 3].tolist())
    np.testing.assert_allclose(R, pose(vehicle)[:3, :3], atol=1e-12)
    np.testing.assert_allclose(p, pose(vehicle)[:3, 3], atol=1e-12)
    dt = 1e-6
    later = [*ct_step(x, dt), height]
    np.testing.assert_allclose(v, (pose(later)[:3, 3] - pose(vehicle)[:3, 3]) / dt, atol=1e-4)


def test_vehicle_measurement_inverts_the_board_on_the_vehicle() -> None:
    X_TV = vehicle_in_board()
    X_WV = np.eye(4)
    c, s = math.cos(2.5), math.sin(2.5)
    X_WV[:2, :2] = [[c, -s], [s, c]]
    X_WV[:3, 3] = [1.0, -2.0, 0.1]
    z, height = vehicle_measurement(X_WV @ np.linalg.inv(X_TV), X_TV)
    np.testing.assert_allclose(z, [1.0, -2.0, 2.5], atol=1e-12)
    assert height == pytest.approx(0.1)


def _still_vehicle_through_a_drifting_odometry(params, seconds: float = 12.0) -> float:
    """A vehicle at rest 1.2 m ahead of a base at rest whose odometry's yaw drifts at 0.0035
    rad/s: the measurements in {O} turn about the base. Returns the error, in {W}, of the
    IMM's final estimate (put back through the drift, as IPVS does)."""
    rng = np.random.default_rng(1)
    imm = PlanarTargetImm(PERIOD, params)
    drift = 0.0035
    for k in range(round(seconds / PERIOD)):
        a = drift * k * PERIOD  # X_OW: a rotation by a about the base at the origin
        z = np.array([1.2 * math.cos(a), 1.2 * math.sin(a), math.pi + a])
        z += rng.normal(0.0, 0.005, 3)
        assert imm.update(k * PERIOD, z, 0.6, 1.0)
    a = drift * imm.t_last
    x, y = imm.x[:2]
    return math.hypot(math.cos(a) * x + math.sin(a) * y - 1.2, -math.sin(a) * x + math.cos(a) * y)


def test_a_drifting_odometry_frame_is_followed_sideways_to_the_heading() -> None:
    """The frame drift's process noise lets the estimate follow a still vehicle that the
    odometry's drift moves sideways (the nonholonomic models alone lag it by centimetres)."""
    params = paper_params().ipvs
    assert _still_vehicle_through_a_drifting_odometry(params) < 0.005
    without = dataclasses.replace(params, frame_drift_std=0.0)
    assert _still_vehicle_through_a_drifting_odometry(without) > 0.01
