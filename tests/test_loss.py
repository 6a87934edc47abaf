"""Where and why a run loses the target: the view geometry and the failure classifier, on
synthetic poses and logs with known answers."""

import dataclasses
import math

import numpy as np
import pytest
from helpers import R_LOOK_X, rot_y, rot_z
from hypothesis import given, settings
from hypothesis import strategies as st

from dt2c_drake.analysis.loss import (
    FAILURE_CAUSES,
    bearing_deg,
    board_view_angle_deg,
    camera_speed,
    classify_failure,
    first_loss_sample,
    true_X_CT,
    undetected_time_s,
    view_cause,
    view_hold_speed,
)
from dt2c_drake.analysis.metrics import longest_detection_gap, run_summary
from dt2c_drake.markers import marker_layout
from dt2c_drake.params import paper_params
from dt2c_drake.perception.camera_model import camera_info
from dt2c_drake.perception.config import vision_config

CAMERA = vision_config().camera
PROJECTED = vision_config().projected
INFO = camera_info(CAMERA)
LAYOUT = marker_layout()
LOST_MAX_S = paper_params().experiments.success_lost_max_s

# {T} straight ahead of {C}, the board facing the camera: x_T = x_C (right), y_T = -y_C (up),
# z_T = -z_C (out of the board, towards the camera).
R_FACING = np.diag([1.0, -1.0, -1.0])
# The same in the world, the camera looking along +x: R_WT = R_WC R_CT.
R_WT_FACING = R_LOOK_X @ R_FACING


def cause(R_CT: np.ndarray, p_CT: list[float], min_side_px: float = PROJECTED.min_marker_side_px,
          max_view_angle_deg: float = PROJECTED.max_view_angle_deg,
          far_m: float = CAMERA.far_m) -> str:
    return view_cause(R_CT, np.asarray(p_CT, dtype=float), INFO, LAYOUT, min_side_px,
                      max_view_angle_deg, far_m)


def turned(angle_deg: float) -> np.ndarray:
    """R_CT of a board facing the camera, turned by ``angle_deg`` about its vertical axis."""
    return R_FACING @ rot_y(math.radians(angle_deg))


# ------------------------------------------------------------------------------------ geometry

@pytest.mark.parametrize(("p_WT", "expected"), [
    ([3.0, 0.0, 1.0], 0.0),
    ([3.0, 3.0 * math.tan(math.radians(30.0)), 1.0], 30.0),
    ([3.0, 0.0, 1.0 + 3.0 * math.tan(math.radians(20.0))], 20.0),
    ([0.0, -2.0, 1.0], 90.0),
    ([-3.0, 0.0, 1.0], 180.0),  # behind the camera
])
def test_bearing_is_the_angle_of_T_off_the_optical_axis(p_WT, expected):
    p_WC = np.array([[0.0, 0.0, 1.0]])
    assert bearing_deg(p_WC, R_LOOK_X[None], np.array([p_WT]))[0] == pytest.approx(expected)


@pytest.mark.parametrize(("turn_deg", "expected"), [
    (0.0, 0.0), (30.0, 30.0), (-75.0, 75.0), (120.0, 120.0), (180.0, 180.0)])
def test_board_view_angle_is_the_angle_between_its_normal_and_the_line_of_sight(turn_deg,
                                                                                 expected):
    # the board 3 m ahead of the camera, turned about the vertical
    R_WT = rot_z(math.radians(turn_deg)) @ R_WT_FACING
    angle = board_view_angle_deg(np.array([[0.0, 0.0, 1.0]]), np.array([[3.0, 0.0, 1.0]]),
                                 R_WT[None])
    assert angle[0] == pytest.approx(expected)


def test_the_view_angle_depends_on_where_the_camera_is_not_where_it_looks():
    # the camera 2 m to the side of the board's normal, looking anywhere
    p_WC = np.array([[0.0, 2.0, 1.0]])
    p_WT = np.array([[2.0, 0.0, 1.0]])
    for heading in (0.0, 45.0, 170.0):
        R_WC = rot_z(math.radians(heading)) @ R_LOOK_X
        R_CT, _ = true_X_CT({"R_WC": R_WC[None], "R_WT": R_WT_FACING[None], "p_WT": p_WT,
                             "p_WC": p_WC})
        np.testing.assert_allclose(R_WC @ R_CT[0], R_WT_FACING, atol=1e-12)
        assert board_view_angle_deg(p_WC, p_WT, R_WT_FACING[None])[0] == pytest.approx(45.0)


# ---------------------------------------------------------------------------------- view_cause

def test_a_board_straight_ahead_is_visible_by_every_rule():
    assert cause(R_FACING, [0.0, 0.0, 3.0]) == "undetected_while_visible"


@pytest.mark.parametrize("p_CT", [
    [0.0, 0.0, -3.0],   # behind the camera
    [5.0, 0.0, 3.0],    # off to the right: {T} outside the image
    [0.0, 0.0, 0.3],    # {T} in the image but no marker wholly inside (too close)
])
def test_left_fov(p_CT):
    assert cause(R_FACING, p_CT) == "left_fov"


def test_a_marker_partly_outside_the_image_is_not_inside():
    # {T} near the right edge: its right markers are cut by the edge, the left ones inside
    z = 3.0
    x = (INFO.width() - 0.5 - INFO.center_x()) * z / INFO.focal_x() - 0.2
    assert cause(R_FACING, [x, 0.0, z]) == "undetected_while_visible"
    assert cause(R_FACING, [x, 0.0, z], max_view_angle_deg=10.0) == "too_oblique"


def test_too_oblique():
    assert cause(turned(80.0), [0.0, 0.0, 3.0], max_view_angle_deg=60.0) == "too_oblique"
    assert cause(turned(50.0), [0.0, 0.0, 3.0], max_view_angle_deg=60.0) != "too_oblique"
    # seen from behind: over 90 degrees, dropped by the facing rule of any limit
    assert cause(turned(180.0), [0.0, 0.0, 3.0], max_view_angle_deg=90.0) == "too_oblique"


def test_the_view_angle_rule_is_per_marker():
    # Turned by 60 degrees at 3 m: every marker lies in the board's plane, 3 cos 60 = 1.5 m
    # from the camera, so a marker at distance d is seen at acos(1.5 / d): the nearer markers
    # under 60 degrees, the farther ones over.
    plane_m = 3.0 * math.cos(math.radians(60.0))
    angles = []
    for marker in LAYOUT.ids:
        distance = np.linalg.norm(turned(60.0) @ LAYOUT.p_TM(marker) + [0.0, 0.0, 3.0])
        angles.append(math.degrees(math.acos(plane_m / distance)))
    limit = float(np.mean(angles))
    assert min(angles) < limit < max(angles)
    assert cause(turned(60.0), [0.0, 0.0, 3.0], max_view_angle_deg=limit) != "too_oblique"


def test_too_small_or_far():
    side_px = INFO.focal_x() * LAYOUT.edge_m / 3.0  # straight ahead at 3 m
    assert cause(R_FACING, [0.0, 0.0, 3.0], min_side_px=side_px + 1.0) == "too_small_or_far"
    assert cause(R_FACING, [0.0, 0.0, 3.0], min_side_px=side_px - 1.0) != "too_small_or_far"
    assert cause(R_FACING, [0.0, 0.0, 3.0], far_m=2.5) == "too_small_or_far"


def test_the_rules_are_tested_in_order():
    # out of the image, too oblique and too small at once: the first rule's cause
    assert cause(turned(80.0), [5.0, 0.0, 3.0], min_side_px=1e3,
                 max_view_angle_deg=60.0) == "left_fov"
    assert cause(turned(80.0), [0.0, 0.0, 3.0], min_side_px=1e3,
                 max_view_angle_deg=60.0) == "too_oblique"


# --------------------------------------------------------------------------- first_loss_sample

LOG_RATE_HZ, CAMERA_RATE_HZ = 50.0, 30.0


def detector_signals(t: np.ndarray, detected) -> tuple[np.ndarray, np.ndarray]:
    """detection_age_s and detection_valid at the sample times ``t`` of a camera at 30 Hz
    whose frame at time f gives a pose iff ``detected(f)``, as the detector outputs them."""
    frames = np.arange(0.0, t[-1] + 1e-9, 1.0 / CAMERA_RATE_HZ)
    good = np.array([bool(detected(f)) for f in frames])
    age, valid = np.full(t.size, np.inf), np.zeros(t.size, dtype=bool)
    for k, tk in enumerate(t):
        latest = np.flatnonzero(frames <= tk + 1e-9)[-1]
        valid[k] = good[latest]
        seen = np.flatnonzero(good[:latest + 1])
        if seen.size:
            age[k] = tk - frames[seen[-1]]
    return age, valid


T = np.arange(0.0, 20.0, 1.0 / LOG_RATE_HZ)


@pytest.mark.parametrize("gap_s", [0.5, 0.9])
def test_a_short_gap_is_no_loss(gap_s):
    age, valid = detector_signals(T, lambda f: not 5.0 <= f < 5.0 + gap_s)
    assert first_loss_sample(T, age, valid, LOST_MAX_S) is None


def test_a_long_gap_is_classified_at_the_first_sample_showing_the_missed_frame():
    age, valid = detector_signals(T, lambda f: not 5.0 <= f < 7.0)
    k = first_loss_sample(T, age, valid, LOST_MAX_S)
    last_detection = np.arange(0.0, 5.0, 1.0 / CAMERA_RATE_HZ)[-1]
    assert T[k - 1] <= 5.0 <= T[k] and not valid[k] and valid[k - 1]
    assert T[k] > last_detection + 1.0 / LOG_RATE_HZ  # not the first sample after it
    # the second loss of a run is not the first
    age, valid = detector_signals(T, lambda f: not (5.0 <= f < 7.0 or 10.0 <= f < 12.0))
    assert first_loss_sample(T, age, valid, LOST_MAX_S) == k


def test_a_late_first_detection_or_none_is_a_loss_from_the_start():
    age, valid = detector_signals(T, lambda f: f >= 2.0)
    assert first_loss_sample(T, age, valid, LOST_MAX_S) == 0
    age, valid = detector_signals(T, lambda f: False)
    assert first_loss_sample(T, age, valid, LOST_MAX_S) == 0
    age, valid = detector_signals(T, lambda f: f >= 0.5)
    assert first_loss_sample(T, age, valid, LOST_MAX_S) is None


def test_undetected_time_sums_the_samples_without_a_detection():
    t = np.arange(0.0, 2.0, 0.02)
    assert undetected_time_s(t, np.ones(t.size, dtype=bool)) == 0.0
    assert undetected_time_s(t, ~((t >= 0.5) & (t < 1.0 - 1e-9))) == pytest.approx(0.5)
    assert undetected_time_s(t, np.zeros(t.size, dtype=bool)) == pytest.approx(t[-1])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 8.0), st.floats(0.0, 2.5)), max_size=3))
def test_a_loss_is_found_exactly_when_the_success_criterion_counts_one(gaps):
    t = T[T < 10.0]
    age, valid = detector_signals(t, lambda f: not any(a <= f < a + d for a, d in gaps))
    k = first_loss_sample(t, age, valid, LOST_MAX_S)
    assert (k is not None) == (longest_detection_gap(t, age) > LOST_MAX_S)
    if k is not None:
        assert not valid[k]


# --------------------------------------------------------------------------- classify_failure

def run_log(target_at, detected, position_error_m: float = 0.0,
            qp_failure_time_s: float | None = None) -> dict[str, np.ndarray]:
    """A log of the camera standing at (0, 0, 1) and looking along +x, the board at pose
    ``target_at(t)`` = (p_WT, R_WT), the detector seeing frame f iff ``detected(f)``; {C*}
    ``position_error_m`` ahead of {C}, with its orientation."""
    k = T.size
    poses = [target_at(t) for t in T]
    age, valid = detector_signals(T, detected)
    p_WC = np.tile([0.0, 0.0, 1.0], (k, 1))
    qp = np.zeros(k) if qp_failure_time_s is None else 3.0 * (qp_failure_time_s <= T)
    return {
        "t": T, "p_WC": p_WC, "R_WC": np.repeat(R_LOOK_X[None], k, axis=0),
        "p_WCstar": p_WC + np.array([position_error_m, 0.0, 0.0]),
        "R_WCstar": np.repeat(R_LOOK_X[None], k, axis=0),
        "p_WT": np.array([p for p, _ in poses]), "R_WT": np.array([R for _, R in poses]),
        "detection_age_s": age, "detection_valid": valid, "qp_failures": qp,
    }


def ahead(t: float) -> tuple[list[float], np.ndarray]:
    return [3.0, 0.0, 1.0], R_WT_FACING


def from_5s(p_WT: list[float], R_WT: np.ndarray):
    """The board ahead until t = 5 s, then at (p_WT, R_WT)."""
    return lambda t: ahead(t) if t < 5.0 else (p_WT, R_WT)


def lost_from_5s(f: float) -> bool:
    return f < 5.0


OBLIQUE = rot_z(math.radians(80.0)) @ R_WT_FACING


@pytest.mark.parametrize(("target_at", "projected", "expected"), [
    (from_5s([3.0, 10.0, 1.0], R_WT_FACING), PROJECTED, "left_fov"),
    (from_5s([3.0, 0.0, 1.0], OBLIQUE), dataclasses.replace(PROJECTED, max_view_angle_deg=60.0),
     "too_oblique"),
    (from_5s([40.0, 0.0, 1.0], R_WT_FACING), PROJECTED, "too_small_or_far"),
    (ahead, PROJECTED, "undetected_while_visible"),
])
def test_a_lost_target_is_classified_by_the_true_geometry_at_the_loss(target_at, projected,
                                                                     expected):
    log = run_log(target_at, lost_from_5s)
    failure = classify_failure(log, CAMERA, projected)
    assert failure.cause == expected
    assert failure.time_s == pytest.approx(5.0, abs=1.5 / LOG_RATE_HZ)
    assert T[failure.loss_sample] == failure.time_s
    assert run_summary(log)["success"] is False


def test_a_loss_comes_first_whatever_the_final_error_and_the_qp():
    log = run_log(from_5s([3.0, 10.0, 1.0], R_WT_FACING), lost_from_5s, position_error_m=1.0,
                  qp_failure_time_s=2.0)
    assert classify_failure(log, CAMERA, PROJECTED).cause == "left_fov"


def test_a_failed_run_with_qp_failures_and_no_loss_is_a_qp_failure():
    log = run_log(ahead, lambda f: True, position_error_m=0.2, qp_failure_time_s=7.0)
    failure = classify_failure(log, CAMERA, PROJECTED)
    assert (failure.cause, failure.loss_sample) == ("qp_failure", None)
    assert failure.time_s == pytest.approx(7.0, abs=1.0 / LOG_RATE_HZ)


def test_a_failed_run_without_loss_or_qp_failure_never_converged():
    log = run_log(ahead, lambda f: True, position_error_m=0.2)
    failure = classify_failure(log, CAMERA, PROJECTED)
    assert (failure.cause, failure.time_s, failure.loss_sample) == ("never_converged", None,
                                                                    None)


@pytest.mark.parametrize("qp_failure_time_s", [None, 7.0])
def test_a_successful_run_has_no_cause(qp_failure_time_s):
    # a short gap and QP failures do not make a failure
    log = run_log(ahead, lambda f: not 5.0 <= f < 5.5, qp_failure_time_s=qp_failure_time_s)
    failure = classify_failure(log, CAMERA, PROJECTED)
    assert failure.cause is None and failure.time_s is None
    assert run_summary(log)["success"] is True


def test_every_cause_is_named():
    assert FAILURE_CAUSES == ("left_fov", "too_oblique", "too_small_or_far",
                              "undetected_while_visible", "qp_failure", "never_converged")


def test_the_hold_speed_is_the_speed_of_a_camera_fixed_in_the_target_frame():
    # The target drives a circle of radius 2 m at 1 m/s, turning with its path; a camera
    # held 1.5 m behind its board (in {T}) moves exactly that fast, one at rest does not.
    t = np.linspace(0.0, 4.0, 401)
    heading = 0.5 * t
    p_WT = np.column_stack([2.0 * np.sin(heading), 2.0 * (1.0 - np.cos(heading)),
                            np.ones_like(t)])
    R_WT = np.stack([rot_z(h) for h in heading])
    p_WC_held = p_WT + np.einsum("kij,j->ki", R_WT, [-1.5, 0.0, 0.0])
    hold = view_hold_speed(t, p_WC_held, p_WT, R_WT)
    np.testing.assert_allclose(hold[1:-1], camera_speed(t, p_WC_held)[1:-1], rtol=1e-3)
    np.testing.assert_allclose(hold[1:-1], 0.5 * math.hypot(2.0, 1.5), rtol=1e-3)  # omega r_C
    assert np.all(camera_speed(t, np.zeros_like(p_WT)) == 0.0)
