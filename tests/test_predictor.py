"""The constant-acceleration Kalman predictor (Sec. V, eqs. 9-13) and its LeafSystem."""

import dataclasses

import numpy as np
import pytest
from helpers import fix_target
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from dt2c_drake.estimation.kalman import (
    ConstantAccelerationPredictor,
    predict,
    process_noise,
    transition_matrix,
)
from dt2c_drake.estimation.measurement import GoalMeasurement, measured_pose_error
from dt2c_drake.estimation.predictor import TargetPredictor
from dt2c_drake.params import paper_params
from dt2c_drake.perception.config import vision_config
from dt2c_drake.sim.projected import ProjectedMarkerDetector

KP = paper_params().kalman
CAMERA_PERIOD = 1.0 / 30.0
X_TCSTAR = paper_params().frames.X_TCstar()
# Detector-like noise on C_t_C*: 2 mm per axis, i.e. an ArUco board pose at about 1 m
# (a few tenths of a degree of orientation noise times the 0.7 m lever arm of X_TC*).
SIGMA_M = 0.002


def _feed_constant_velocity(
    kf: ConstantAccelerationPredictor, p0: np.ndarray, v: np.ndarray, rng, duration: float
) -> float:
    """30 Hz measurements (+-5 ms jitter) of p0 + v t with SIGMA_M noise; returns the last t."""
    t = 0.0
    while t <= duration:
        kf.update(t, p0 + v * t + rng.normal(0.0, SIGMA_M, 3))
        t_last = t
        t += CAMERA_PERIOD + rng.uniform(-0.005, 0.005)
    return t_last


def test_model_matrices_are_eqs_11_and_12() -> None:
    T = 0.04
    A = transition_matrix(T)
    A_i = np.array([[1, T, T**2 / 2], [0, 1, T], [0, 0, 1]])
    np.testing.assert_allclose(A, np.kron(np.eye(3), A_i))
    zeta = np.array([0.5, 1.0, 2.0])
    Q = process_noise(T, zeta)
    M = np.array(
        [[T**5 / 20, T**4 / 8, T**3 / 6], [T**4 / 8, T**3 / 3, T**2 / 2], [T**3 / 6, T**2 / 2, T]]
    )
    for i in range(3):
        np.testing.assert_allclose(Q[3 * i : 3 * i + 3, 3 * i : 3 * i + 3], zeta[i] ** 2 * M)
    Q[0:3, 0:3] = Q[3:6, 3:6] = Q[6:9, 6:9] = 0.0
    assert not Q.any()  # block diagonal


def test_first_measurement_initialises_with_zero_rates() -> None:
    kf = ConstantAccelerationPredictor()
    with pytest.raises(RuntimeError, match="before any measurement"):
        kf.predict_to(0.0)
    m = np.array([0.1, -0.2, 1.5])
    assert kf.update(2.0, m)
    p, v = kf.predict_to(2.5)
    np.testing.assert_allclose(p, m)
    np.testing.assert_allclose(v, 0.0)
    assert np.diag(kf.P)[0] == pytest.approx(KP.r)
    assert np.diag(kf.P)[1] == pytest.approx(KP.p0_velocity_std**2)


def test_tracks_constant_velocity_within_5_percent_after_1_s() -> None:
    p0 = np.array([-0.4, 0.1, 0.3])
    v = np.array([0.8, -0.2, 0.3])
    vel_errors, pos_errors = [], []
    for seed in range(20):
        kf = ConstantAccelerationPredictor()
        t_last = _feed_constant_velocity(kf, p0, v, np.random.default_rng(seed), 1.0)
        p_kf, v_kf = kf.predict_to(1.0)
        p_true = p0 + v * 1.0
        vel_errors.append(np.linalg.norm(v_kf - v) / np.linalg.norm(v))
        pos_errors.append(np.linalg.norm(p_kf - p_true) / np.linalg.norm(p_true))
        assert t_last > 0.95
    assert np.median(vel_errors) < 0.05, vel_errors
    assert max(pos_errors) < 0.05, pos_errors


def test_predict_to_does_not_change_the_filter() -> None:
    kf = ConstantAccelerationPredictor()
    _feed_constant_velocity(
        kf, np.zeros(3), np.array([0.5, 0.0, 0.0]), np.random.default_rng(1), 0.5
    )
    xi, P, t_last = kf.xi, kf.P, kf.t_last
    p1, v1 = kf.predict_to(t_last + 0.02)
    kf.predict_to(t_last + 0.3)
    np.testing.assert_array_equal(kf.xi, xi)
    np.testing.assert_array_equal(kf.P, P)
    p2, v2 = kf.predict_to(t_last + 0.02)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(v1, v2)
    # A(dt) xi: position moves on with the estimated velocity and acceleration.
    acc = xi[2::3]
    np.testing.assert_allclose(p1, xi[0::3] + 0.02 * xi[1::3] + 0.5 * 0.02**2 * acc)


def test_rejects_nan_and_non_increasing_times_without_touching_the_state() -> None:
    kf = ConstantAccelerationPredictor()
    kf.update(0.0, [0.1, 0.2, 0.3])
    kf.update(0.033, [0.11, 0.2, 0.3])
    before = kf.to_vector()
    assert not kf.update(0.05, [np.nan, 0.2, 0.3])
    assert not kf.update(np.nan, [0.1, 0.2, 0.3])
    assert not kf.update(0.033, [0.5, 0.5, 0.5])  # repeated time, T = 0
    assert not kf.update(0.01, [0.5, 0.5, 0.5])  # out of order, T < 0
    assert kf.num_rejected_nan == 2 and kf.num_rejected_time == 2
    after = kf.to_vector()
    np.testing.assert_array_equal(after[:-5], before[:-5])


def test_long_gap_restarts_the_filter() -> None:
    kf = ConstantAccelerationPredictor()
    _feed_constant_velocity(
        kf, np.zeros(3), np.array([0.5, 0.0, 0.0]), np.random.default_rng(2), 0.5
    )
    t_back = kf.t_last + 1.5 * KP.reset_timeout_s
    m = np.array([1.0, 1.0, 1.0])
    assert kf.update(t_back, m)
    assert kf.num_resets == 1
    p, v = kf.predict_to(t_back)
    np.testing.assert_allclose(p, m)
    np.testing.assert_allclose(v, 0.0)
    # An unseen target's prediction is capped at the reset horizon.
    far_1, _ = kf.predict_to(t_back + 10 * KP.reset_timeout_s)
    far_2, _ = kf.predict_to(t_back + 20 * KP.reset_timeout_s)
    np.testing.assert_array_equal(far_1, far_2)


def test_state_vector_round_trip() -> None:
    kf = ConstantAccelerationPredictor()
    _feed_constant_velocity(
        kf, np.ones(3), np.array([0.1, 0.2, 0.3]), np.random.default_rng(3), 0.3
    )
    kf.update(np.nan, np.zeros(3))
    other = ConstantAccelerationPredictor()
    other.load_vector(kf.to_vector())
    np.testing.assert_array_equal(other.to_vector(), kf.to_vector())
    assert other.predict_to(1.0)[0] == pytest.approx(kf.predict_to(1.0)[0])
    with pytest.raises(ValueError, match="entries"):
        other.load_vector(np.zeros(3))


@settings(max_examples=60, deadline=None)
@given(
    gaps=st.lists(
        st.one_of(
            st.floats(min_value=0.005, max_value=0.1),  # irregular camera period
            st.floats(min_value=0.1, max_value=2.0),  # dropped frames, up to beyond the reset
            st.just(0.0),  # repeated timestamp
        ),
        min_size=1,
        max_size=60,
    ),
    scale=st.floats(min_value=0.0, max_value=5.0),
    seed=st.integers(min_value=0, max_value=2**16),
)
def test_state_stays_finite_under_irregular_and_dropped_frames(
    gaps: list[float], scale: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    kf = ConstantAccelerationPredictor()
    t = 0.0
    for gap in gaps:
        t += gap
        kf.update(t, scale * rng.uniform(-1.0, 1.0, 3))
        p, v = kf.predict_to(t + rng.uniform(0.0, 0.05))
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(v))
    P = kf.P
    assert np.all(np.isfinite(kf.xi)) and np.all(np.isfinite(P))
    np.testing.assert_allclose(P, P.T, atol=1e-9)
    assert np.linalg.eigvalsh(0.5 * (P + P.T)).min() > -1e-9


# ---------------------------------------------------------------- LeafSystem


def _X_CT_for(C_t_Cstar: np.ndarray, X_CCstar_R: RollPitchYaw) -> RigidTransform:
    """The target pose that puts {C*} at C_t_C* with orientation X_CCstar_R."""
    X_TCstar = RigidTransform(paper_params().frames.X_TCstar())
    return RigidTransform(X_CCstar_R, C_t_Cstar) @ X_TCstar.inverse()


def _fixture():
    system = TargetPredictor(CAMERA_PERIOD)
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    return system, simulator, context


def _fix_inputs(system, context, X_CT: RigidTransform, valid: float, t_meas: float) -> None:
    fix_target(system, context, X_CT)
    system.GetInputPort("valid").FixValue(context, [valid])
    system.GetInputPort("measurement_time").FixValue(context, [t_meas])


def test_measured_pose_error_composes_X_CT_and_X_TCstar() -> None:
    C_t_Cstar = np.array([0.2, -0.1, 1.3])
    R = RollPitchYaw(0.1, -0.2, 0.3)
    m, Cstar_R_C = measured_pose_error(
        _X_CT_for(C_t_Cstar, R).GetAsMatrix4(), paper_params().frames.X_TCstar())
    np.testing.assert_allclose(m, C_t_Cstar, atol=1e-12)
    np.testing.assert_allclose(Cstar_R_C, R.ToRotationMatrix().matrix().T, atol=1e-12)


def test_measured_pose_error_is_the_rigid_transform_product() -> None:
    X_CT = _X_CT_for(np.array([0.3, 0.2, -1.1]), RollPitchYaw(-0.4, 0.2, 1.3))
    X_TCstar = RigidTransform(paper_params().frames.X_TCstar())
    C_t_Cstar, Cstar_R_C = measured_pose_error(
        X_CT.GetAsMatrix4().tolist(), X_TCstar.GetAsMatrix4()[:3].tolist())
    X_CCstar = X_CT @ X_TCstar
    np.testing.assert_allclose(C_t_Cstar, X_CCstar.translation(), atol=1e-15)
    np.testing.assert_allclose(Cstar_R_C, X_CCstar.rotation().matrix().T, atol=1e-15)


def test_system_outputs_zero_until_a_valid_measurement() -> None:
    system, simulator, context = _fixture()
    _fix_inputs(system, context, _X_CT_for(np.ones(3), RollPitchYaw(0, 0, 0)), 0.0, 0.0)
    simulator.AdvanceTo(0.05)
    assert predict(system.GetOutputPort("xi").Eval(context), 0.05) is None
    assert not system.filter_state(context).initialized


def test_system_matches_the_core_on_a_30_hz_stream() -> None:
    system, simulator, context = _fixture()
    core = ConstantAccelerationPredictor()
    rng = np.random.default_rng(4)
    p0, v = np.array([0.3, -0.2, 0.8]), np.array([0.4, 0.1, -0.3])
    R = RollPitchYaw(0.05, 0.1, -0.2)
    t_meas = 0.0
    for k in range(15):
        m = p0 + v * t_meas + rng.normal(0.0, SIGMA_M, 3)
        valid = 0.0 if k == 7 else 1.0  # one missed detection
        _fix_inputs(system, context, _X_CT_for(m, R), valid, t_meas)
        if valid:
            core.update(t_meas, m)
        t_meas += CAMERA_PERIOD
        simulator.AdvanceTo(t_meas)
    # Discrete updates at the final time run on the next step: step past the tick at t_meas.
    simulator.AdvanceTo(t_meas + 0.001)
    model = system.GetOutputPort("xi").Eval(context)
    for t in (t_meas, t_meas + 0.05):  # the model predicts at any time, as the core does
        p_core, v_core = core.predict_to(t)
        p, v = predict(model, t)
        np.testing.assert_allclose(p, p_core, atol=1e-9)
        np.testing.assert_allclose(v, v_core, atol=1e-9)
    # The held measurement is fused once, not at every control period.
    assert system.filter_state(context).num_rejected_time == 0


@pytest.mark.parametrize("latency_s", [0.0, 0.07])
def test_system_fuses_each_frame_at_the_frame_event(latency_s) -> None:
    """Behind the projected detector: Drake applies the detector's (unrestricted) update
    before the predictor's (discrete) one at the same time, so each frame's measurement is
    fused when the detector releases it (at its capture, or with a latency at capture +
    latency, the predictor's event then at the detector's release offset), and a bad period
    or offset is an error naming it."""
    config = vision_config()
    builder = DiagramBuilder()
    detector = builder.AddSystem(ProjectedMarkerDetector(
        config.camera, detector=dataclasses.replace(config.detector, latency_s=latency_s)))
    predictor = builder.AddSystem(TargetPredictor(
        config.camera.period_s, frame_offset_s=detector.release_offset_s))
    X_CT = RigidTransform(RollPitchYaw(np.pi, 0.0, 0.0), [0.0, 0.0, 2.0])
    for port, X in ((detector.X_WC, RigidTransform()), (detector.X_WT, X_CT)):
        source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(X)))
        builder.Connect(source.get_output_port(), port)
    goal = builder.AddSystem(GoalMeasurement(X_TCSTAR))
    builder.Connect(detector.GetOutputPort("X_CT"), goal.X_CT)
    builder.Connect(goal.goal, predictor.GetInputPort("goal"))
    for name in ("valid", "measurement_time"):
        builder.Connect(detector.GetOutputPort(name), predictor.GetInputPort(name))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = predictor.GetMyContextFromRoot(simulator.get_context())
    for k in range(3):  # just past frame k's release
        simulator.AdvanceTo(k * config.camera.period_s + latency_s + 1e-6)
        assert predictor.filter_state(context).t_last == pytest.approx(
            k * config.camera.period_s, abs=1e-12)
    with pytest.raises(ValueError, match="frame_period_s"):
        TargetPredictor(0.0)
    with pytest.raises(ValueError, match="frame_offset_s"):
        TargetPredictor(0.1, frame_offset_s=0.1)


def test_system_ignores_a_nan_measurement() -> None:
    system, simulator, context = _fixture()
    _fix_inputs(system, context, _X_CT_for(np.array([0.1, 0.0, 1.0]), RollPitchYaw(0, 0, 0)), 1, 0)
    simulator.AdvanceTo(0.02)
    before = system.GetOutputPort("xi").Eval(context).copy()
    nan_pose = RigidTransform(RollPitchYaw(0, 0, 0), [np.nan, 0.0, 1.0])
    _fix_inputs(system, context, nan_pose, 1.0, 0.033)
    simulator.AdvanceTo(0.06)
    after = system.GetOutputPort("xi").Eval(context)
    np.testing.assert_array_equal(after, before)  # the model is untouched
    assert system.filter_state(context).num_rejected_nan == 1


def test_predict_evaluates_the_model_up_to_its_horizon() -> None:
    core = ConstantAccelerationPredictor()
    assert predict(core.model(), 1.0) is None  # no measurement yet
    core.update(0.0, [0.1, 0.2, 1.0])
    core.update(0.1, [0.2, 0.2, 1.1])
    model = core.model()
    assert len(model) == ConstantAccelerationPredictor.MODEL_SIZE
    horizon = core.reset_timeout_s
    for t in (0.1, 0.15, 0.1 + horizon, 0.1 + 3 * horizon):
        p, v = predict(model, t)
        p_core, v_core = core.predict_to(t)  # capped the same way
        np.testing.assert_allclose(p, p_core, atol=1e-12)
        np.testing.assert_allclose(v, v_core, atol=1e-12)
    assert predict(model, 0.1 + 3 * horizon) == predict(model, 0.1 + horizon)
