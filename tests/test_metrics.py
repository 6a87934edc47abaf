"""Metrics of Sec. VI on synthetic logs with known answers."""

import json
import math
import statistics

import numpy as np
import pytest
from helpers import (
    R_LOOK_X,
    RUN_A,
    RUN_B,
    RUN_FAILED,
    TS,
    camera,
    record,
    rot_x,
    rot_z,
    synthetic_log,
)
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dt2c_drake.analysis.metrics import (
    METRICS,
    camera_angles,
    longest_detection_gap,
    pose_errors,
    rmse,
    rmse_until,
    run_summary,
    settling_time,
    strategy_table,
    wrap_deg,
)
from dt2c_drake.params import paper_params

P = paper_params().experiments


def one_pose_log(R_WC: np.ndarray, R_WCstar: np.ndarray,
                 p_WC: np.ndarray | None = None, p_WCstar: np.ndarray | None = None) -> dict:
    return {
        "t": np.zeros(1),
        "p_WC": np.zeros((1, 3)) if p_WC is None else np.asarray(p_WC, dtype=float)[None],
        "p_WCstar": np.zeros((1, 3)) if p_WCstar is None else np.asarray(p_WCstar)[None],
        "R_WC": np.asarray(R_WC)[None],
        "R_WCstar": np.asarray(R_WCstar)[None],
    }


def errors_of(R_WC: np.ndarray, R_WCstar: np.ndarray) -> dict[str, float]:
    return {k: float(v[0]) for k, v in pose_errors(one_pose_log(R_WC, R_WCstar)).items()}


# ---------------------------------------------------------------------------------- pose_errors

def test_position_error_is_the_distance_between_the_origins():
    e = pose_errors(one_pose_log(np.eye(3), np.eye(3), [1.0, 2.0, 3.0], [4.0, 6.0, 3.0]))
    assert e["position_m"][0] == pytest.approx(5.0)


@pytest.mark.parametrize(("heading_C", "heading_Cstar", "expected_yaw"), [
    (30.0, 0.0, -30.0),
    (0.0, 45.0, 45.0),
    (-170.0, 170.0, -20.0),    # wraps: 170 - (-170) = 340 -> -20
    (170.0, -170.0, 20.0),
    (0.0, 179.0, 179.0),
    (0.0, -179.0, -179.0),
    (-90.0, 90.0, 180.0),      # the half turn is +180, never -180
])
def test_yaw_error_is_the_wrapped_heading_difference(heading_C, heading_Cstar, expected_yaw):
    e = errors_of(camera(heading_C), camera(heading_Cstar))
    assert e["yaw_deg"] == pytest.approx(expected_yaw, abs=1e-9)
    assert e["pitch_deg"] == pytest.approx(0.0, abs=1e-9)
    assert e["roll_deg"] == pytest.approx(0.0, abs=1e-9)


def test_pitch_error_is_the_elevation_difference():
    e = errors_of(camera(20.0, elevation_deg=10.0), camera(20.0, elevation_deg=-5.0))
    assert e["pitch_deg"] == pytest.approx(-15.0)
    assert e["yaw_deg"] == pytest.approx(0.0, abs=1e-9)
    assert e["roll_deg"] == pytest.approx(0.0, abs=1e-9)


def test_tilting_the_camera_up_about_its_x_axis_is_a_negative_pitch_error():
    # +10 deg about C's x (right) raises the optical axis: C is 10 deg above C*.
    e = errors_of(R_LOOK_X @ rot_x(math.radians(10.0)), R_LOOK_X)
    assert e["pitch_deg"] == pytest.approx(-10.0)


@pytest.mark.parametrize(("roll_C", "expected_roll"), [
    (20.0, -20.0),
    (-90.0, 90.0),
    (179.0, -179.0),
    (181.0, 179.0),    # wraps
    (180.0, 180.0),
])
def test_pure_roll_about_the_optical_axis(roll_C, expected_roll):
    e = errors_of(camera(35.0, 5.0, roll_deg=roll_C), camera(35.0, 5.0))
    assert e["roll_deg"] == pytest.approx(expected_roll, abs=1e-9)
    assert e["yaw_deg"] == pytest.approx(0.0, abs=1e-9)
    assert e["pitch_deg"] == pytest.approx(0.0, abs=1e-9)


def test_antiparallel_optical_axes():
    e = errors_of(camera(180.0, roll_deg=30.0), camera(0.0))
    assert e["yaw_deg"] == pytest.approx(180.0)
    assert e["pitch_deg"] == pytest.approx(0.0, abs=1e-9)
    assert e["roll_deg"] == pytest.approx(-30.0)


def test_level_cameras_with_yaw_and_pitch_errors_have_no_roll_error():
    e = errors_of(camera(0.0), camera(30.0, elevation_deg=20.0))
    assert (e["yaw_deg"], e["pitch_deg"]) == pytest.approx((30.0, 20.0))
    assert e["roll_deg"] == pytest.approx(0.0, abs=1e-9)


def test_pose_errors_names_a_missing_or_misshapen_key():
    log = one_pose_log(np.eye(3), np.eye(3))
    del log["R_WCstar"]
    with pytest.raises(ValueError, match="R_WCstar"):
        pose_errors(log)
    log = one_pose_log(np.eye(3), np.eye(3))
    log["p_WC"] = np.zeros((1, 2))
    with pytest.raises(ValueError, match="p_WC"):
        pose_errors(log)
    log = one_pose_log(np.eye(3), np.eye(3))
    log["t"] = np.zeros(2)
    with pytest.raises(ValueError, match="samples"):
        pose_errors(log)


def test_wrap_deg_range():
    assert wrap_deg(np.array([-180.0, 180.0, 540.0, -190.0, 0.0])).tolist() == [
        180.0, 180.0, 180.0, 170.0, 0.0]


angles = st.floats(-180.0, 180.0)
elevations = st.floats(-70.0, 70.0)  # keep the heading well defined


@settings(max_examples=60, deadline=None)
@given(angles, elevations, angles, angles, elevations, angles, angles,
       st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3))
def test_errors_are_invariant_to_a_common_world_yaw_and_translation(
        h1, e1, r1, h2, e2, r2, world_yaw, shift):
    R_WC, R_WCstar = camera(h1, e1, r1), camera(h2, e2, r2)
    p_WC, p_WCstar = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.4, 1.2])
    before = pose_errors(one_pose_log(R_WC, R_WCstar, p_WC, p_WCstar))
    R = rot_z(math.radians(world_yaw))
    after = pose_errors(one_pose_log(R @ R_WC, R @ R_WCstar, R @ p_WC + shift,
                                     R @ p_WCstar + shift))
    assert after["position_m"][0] == pytest.approx(before["position_m"][0])
    for metric in ("roll_deg", "pitch_deg", "yaw_deg"):
        assert wrap_deg(after[metric][0] - before[metric][0]) == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(angles, elevations, angles, angles, elevations, angles)
def test_angle_errors_are_antisymmetric(h1, e1, r1, h2, e2, r2):
    R_WC, R_WCstar = camera(h1, e1, r1), camera(h2, e2, r2)
    forward = errors_of(R_WC, R_WCstar)
    backward = errors_of(R_WCstar, R_WC)
    for metric in ("roll_deg", "pitch_deg", "yaw_deg"):
        assert wrap_deg(forward[metric] + backward[metric]) == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(angles, elevations, angles, angles, st.floats(-60.0, 60.0), angles)
def test_errors_are_the_heading_elevation_bank_differences(heading, elevation, bank,
                                                           d_yaw, d_pitch, d_roll):
    assume(abs(elevation + d_pitch) <= 70.0)
    e = errors_of(camera(heading, elevation, bank),
                  camera(heading + d_yaw, elevation + d_pitch, bank + d_roll))
    assert wrap_deg(e["yaw_deg"] - d_yaw) == pytest.approx(0.0, abs=1e-6)
    assert e["pitch_deg"] == pytest.approx(d_pitch, abs=1e-6)
    assert wrap_deg(e["roll_deg"] - d_roll) == pytest.approx(0.0, abs=1e-6)


# ------------------------------------------------------------------------------- settling_time

def test_settling_time_of_an_exponential_decay():
    t = np.linspace(0.0, 10.0, 10001)
    err = 4.75 * np.exp(-t)
    expected = math.log(4.75 / 0.005)
    assert settling_time(t, err, 0.005) == pytest.approx(expected, abs=1e-3)


def test_settling_time_when_always_within_is_the_start():
    t = np.arange(1.0, 2.0, 0.1)
    assert settling_time(t, np.zeros_like(t), 0.1) == t[0]


def test_a_run_that_never_settles_counts_its_end():
    t = np.linspace(0.0, 5.0, 51)
    assert settling_time(t, np.ones_like(t), 0.5) == 5.0


def test_leaving_the_band_moves_the_settling_time_later():
    t = np.arange(11.0)
    err = np.array([5, 1, 0, 0, 0, 3, 0, 0, 0, 0, 0], dtype=float)
    assert settling_time(t, err, 0.5) == 6.0
    err[-1] = 3.0  # leaves again at the very end: never settles
    assert settling_time(t, err, 0.5) == 10.0


def test_settling_time_uses_the_magnitude_and_treats_nan_as_outside():
    t = np.arange(6.0)
    assert settling_time(t, np.array([-3.0, -0.4, 0.4, -0.1, 0.0, 0.2]), 0.5) == 1.0
    assert settling_time(t, np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0]), 0.5) == 3.0


def test_settling_time_rejects_mismatched_signals():
    with pytest.raises(ValueError, match="settling_time"):
        settling_time(np.arange(3.0), np.arange(4.0), 1.0)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=1, max_size=40), st.floats(0.1, 2.0))
def test_settling_time_is_the_start_of_the_final_in_band_stretch(values, tol):
    err = np.asarray(values)
    t = 0.5 * np.arange(err.size)
    ts = settling_time(t, err, tol)
    i = int(np.flatnonzero(t == ts)[0])
    if abs(err[-1]) > tol:
        assert ts == t[-1]
    else:
        assert np.all(np.abs(err[i:]) <= tol)
        assert i == 0 or abs(err[i - 1]) > tol


# ------------------------------------------------------------------------------------- summary

T = np.linspace(0.0, 20.0, 2001)


def decaying_log(**kwargs) -> dict[str, np.ndarray]:
    return synthetic_log(T, 4.75 * np.exp(-T), 30.0 * np.exp(-T), **kwargs)


def test_a_converging_run_with_steady_detections_succeeds():
    s = run_summary(decaying_log())
    assert s["success"] is True
    assert s["failure_reasons"] == []
    assert s["sim_s"] == 20.0
    assert s["lost_max_s"] == pytest.approx(0.03)
    assert s["final_position_error_m"] == pytest.approx(4.75 * math.exp(-20.0))
    assert s["final_yaw_error_deg"] == pytest.approx(30.0 * math.exp(-20.0), abs=1e-9)
    # the samples 4.75 q^k, q = exp(-dt): the mean of their squares is a geometric series
    r, n = math.exp(-2.0 * (T[1] - T[0])), T.size
    assert s["rmse_position_m"] == pytest.approx(4.75 * math.sqrt((1.0 - r**n) / ((1.0 - r) * n)))
    assert s["settling_time_s"]["position_m"] == pytest.approx(math.log(4.75 / 0.005), abs=0.01)
    assert s["settling_time_s"]["yaw_deg"] == pytest.approx(math.log(30.0 / 2.0), abs=0.01)
    assert s["qp_failures"] == 0
    assert s["target_in_image_fraction"] == 1.0
    json.dumps(s)


def detection_gap(length_s: float, start_s: float = 5.0) -> np.ndarray:
    t = T
    age = np.full(t.size, 0.03)
    gap = (t >= start_s) & (t < start_s + length_s)
    age[gap] = t[gap] - start_s
    return age


def test_losing_the_target_for_more_than_a_second_fails():
    s = run_summary(decaying_log(detection_age_s=detection_gap(1.5)))
    assert s["success"] is False
    assert s["lost_max_s"] == pytest.approx(1.49)
    assert "undetected" in s["failure_reasons"][0]


def test_a_gap_within_the_limit_still_succeeds():
    s = run_summary(decaying_log(detection_age_s=detection_gap(0.9)))
    assert s["success"] is True
    assert s["lost_max_s"] == pytest.approx(0.89)


def test_waiting_for_the_first_detection_counts_as_lost():
    age = np.where(T < 2.0, np.inf, T - 2.0)
    age[T >= 2.05] = 0.03
    s = run_summary(decaying_log(detection_age_s=age))
    assert s["lost_max_s"] == pytest.approx(2.0)
    assert s["success"] is False


def test_never_detecting_the_target_is_lost_for_the_whole_run():
    assert longest_detection_gap(T, np.full(T.size, np.inf)) == 20.0


@pytest.mark.parametrize(("final_position", "final_yaw", "reason"), [
    (0.06, 0.0, "e_p*"),
    (0.0, 6.0, "yaw"),
    (0.0, -6.0, "yaw"),
])
def test_a_large_final_error_fails(final_position, final_yaw, reason):
    e_p = np.where(T < 19.0, 0.0, final_position)
    e_yaw = np.where(T < 19.0, 0.0, final_yaw)
    s = run_summary(synthetic_log(T, e_p, e_yaw))
    assert s["success"] is False
    assert len(s["failure_reasons"]) == 1
    assert reason in s["failure_reasons"][0]


def test_run_summary_names_a_missing_key():
    log = decaying_log()
    del log["detection_age_s"]
    with pytest.raises(ValueError, match="detection_age_s"):
        run_summary(log)


# ------------------------------------------------------------------------------ strategy_table

def hand_rmse(values: list[float]) -> float:
    """The RMSE as the Euclidean norm over sqrt(n) (numpy.linalg)."""
    return float(np.linalg.norm(values)) / math.sqrt(len(values))


def test_settling_time_is_the_largest_over_runs_and_rmse_runs_up_to_it():
    table = strategy_table({"apvs+dt2c": [record(TS, RUN_A), record(TS, RUN_B)]})
    entry = table["apvs+dt2c"]
    assert (entry["runs"], entry["successes"]) == (2, 2)
    pos = entry["position_m"]
    assert pos["settling_time_s"] == 3.0
    rmse_a, rmse_b = hand_rmse(RUN_A[:4]), hand_rmse(RUN_B[:4])  # t = 0, 1, 2, 3
    assert pos["mean"] == pytest.approx((rmse_a + rmse_b) / 2)
    assert pos["sd"] == pytest.approx(statistics.stdev([rmse_a, rmse_b]))  # sample SD
    assert pos["whole_run_mean"] == pytest.approx((hand_rmse(RUN_A) + hand_rmse(RUN_B)) / 2)
    assert pos["whole_run_sd"] == pytest.approx(statistics.stdev([hand_rmse(RUN_A),
                                                                  hand_rmse(RUN_B)]))
    assert pos["settled_at_start"] is False
    for metric in ("roll_deg", "pitch_deg", "yaw_deg"):  # zero throughout: no approach
        assert entry[metric]["settling_time_s"] == 0.0
        assert entry[metric]["settled_at_start"] is True
        assert entry[metric]["mean"] is None and entry[metric]["sd"] is None
        assert entry[metric]["whole_run_mean"] == 0.0
    json.dumps(table)


def test_a_metric_settled_at_start_in_one_run_only_takes_the_others_rmse():
    late = [4.0, 3.0, 1.0, 0.001, 0.0, 0.0]  # settles at t = 3: the window t = 0..3
    settled = [0.001] * 6  # within tolerance throughout
    pos = strategy_table({"s": [record(TS, late), record(TS, settled)]})["s"]["position_m"]
    assert pos["settling_time_s"] == 3.0
    assert pos["settled_at_start"] is False
    assert pos["mean"] == pytest.approx((hand_rmse(late[:4]) + hand_rmse(settled[:4])) / 2)


def test_rmse_of_known_samples_and_of_none():
    assert rmse(np.array([3.0, -4.0])) == pytest.approx(math.sqrt(12.5))
    assert rmse(np.full(7, -2.0)) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="empty"):
        rmse(np.array([]))


def test_rmse_until_needs_two_samples():
    assert rmse_until(TS, np.ones(6), 0.0) is None
    assert rmse_until(TS, np.ones(6), -1.0) is None
    assert rmse_until(TS, np.array([3.0, 4.0, 9.0, 9.0, 9.0, 9.0]), 1.0) == pytest.approx(
        math.sqrt(12.5))


def test_failed_runs_are_left_out_of_the_mean_sd_and_settling_time():
    table = strategy_table({"avs+dt2c": [record(TS, RUN_A), record(TS, RUN_FAILED, False)]})
    pos = table["avs+dt2c"]["position_m"]
    assert table["avs+dt2c"]["successes"] == 1
    assert pos["settling_time_s"] == 2.0
    assert pos["settling_time_all_runs_s"] == 5.0
    assert pos["mean"] == pytest.approx(hand_rmse(RUN_A[:3]))
    assert pos["sd"] == 0.0  # one successful run
    assert pos["whole_run_all_mean"] == pytest.approx((hand_rmse(RUN_A) + 4.0) / 2)


def test_a_strategy_without_successful_runs_reports_nulls():
    table = strategy_table({"apvs+hmc": [record(TS, RUN_FAILED, False)] * 2})
    entry = table["apvs+hmc"]
    assert (entry["runs"], entry["successes"]) == (2, 0)
    for metric in METRICS:
        for key in ("settling_time_s", "mean", "sd", "whole_run_mean", "whole_run_sd"):
            assert entry[metric][key] is None
    assert entry["position_m"]["whole_run_all_mean"] == pytest.approx(4.0)
    json.dumps(table)


def test_strategy_table_takes_logs_and_plain_records():
    log = decaying_log()
    from_log = strategy_table({"s": [log]})["s"]
    e = pose_errors(log)
    from_dict = strategy_table({"s": [{"t": T, "errors": e, "success": True}]})["s"]
    assert from_log == from_dict
    assert from_log["successes"] == 1
    with pytest.raises(ValueError, match="errors"):
        strategy_table({"s": [{"t": T, "success": True}]})


def test_a_saved_npz_log_gives_the_same_summary(tmp_path):
    log = decaying_log()
    np.savez(tmp_path / "run.npz", **log)
    with np.load(tmp_path / "run.npz") as npz:
        assert run_summary(npz) == run_summary(log)
        assert strategy_table({"s": [npz]}) == strategy_table({"s": [log]})


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_camera_angles_are_the_optical_axis_direction_and_the_bank_about_it(seed):
    """Heading and elevation are the direction of the optical axis z; bank is the signed angle
    about z from the level right axis to the image's x axis (the docstring's definitions)."""
    R = Rotation.random(random_state=seed).as_matrix()
    x, z = R[:, 0], R[:, 2]
    assume(np.hypot(z[0], z[1]) > 1e-3)  # not a vertical axis
    heading, elevation, bank = (float(a) for a in camera_angles(R))
    assert heading == pytest.approx(math.degrees(math.atan2(z[1], z[0])), abs=1e-9)
    assert elevation == pytest.approx(math.degrees(math.asin(z[2])), abs=1e-9)
    h = np.array([math.sin(math.radians(heading)), -math.cos(math.radians(heading)), 0.0])
    expected_bank = math.degrees(math.atan2(np.cross(h, x) @ z, h @ x))
    assert wrap_deg(bank - expected_bank) == pytest.approx(0.0, abs=1e-7)
