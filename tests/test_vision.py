"""The marker detector (Sec. III): core on projected corners, rendered images, the systems
and the projected-camera mode.

Thresholds on rendered images come from ``dt2c bench vision`` (848 x 480,
whole-board method, one frame): worst over the bench runs made (8 and 12 jittered poses)
0.23 % / 0.3 deg at 1 m, 0.12 % / 0.5 deg at 2.5 m and 45 deg, 0.45 % / 3.9 deg at 4.75 m
and 45 deg, 1.6 % / 11.6 deg at 6 m straight on (where one frame's tilt is ill-conditioned);
the limits below leave about 2x.
"""

import dataclasses
import json
import math

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from dt2c_drake.analysis.accuracy import estimate_errors
from dt2c_drake.cli import main as dt2c
from dt2c_drake.config import ConfigError
from dt2c_drake.markers import marker_layout
from dt2c_drake.models import add_robot, add_target
from dt2c_drake.params import paper_params
from dt2c_drake.perception.camera_model import RENDERED_PIXEL_OFFSET_PX, Roi, camera_info
from dt2c_drake.perception.config import VISION_CONFIG_FILE, load_vision_config, vision_config
from dt2c_drake.perception.detector import MarkerDetector
from dt2c_drake.perception.pose import EstimatorState, MarkerPoseEstimator
from dt2c_drake.perception.pose import _rotation_mean as rotation_mean
from dt2c_drake.perception.pose import _slerp as slerp
from dt2c_drake.perception.projection import (
    project_points,
    target_visibility,
    visible_marker_corners,
)
from dt2c_drake.sim.camera import add_target_sensing
from dt2c_drake.sim.noise import sensor_noise
from dt2c_drake.sim.projected import ProjectedMarkerDetector, TargetVisibility
from dt2c_drake.sim.scene import TargetScene

CONFIG = vision_config()
CONFIG.detector.latency_s = 0.0  # each frame's output at its capture (latency: its own tests)
INFO = camera_info(CONFIG.camera)
LAYOUT = marker_layout()
PERIOD = CONFIG.camera.period_s
R_FRONT = RotationMatrix(np.diag([1.0, -1.0, -1.0]))  # {T} facing the camera, upright


def X_CT_at(distance: float, yaw_deg: float = 0.0, x: float = 0.0, y: float = 0.0
            ) -> RigidTransform:
    """{T} ``distance`` ahead of the camera, turned by ``yaw_deg`` about its vertical axis."""
    return RigidTransform(R_FRONT @ RotationMatrix.MakeYRotation(math.radians(yaw_deg)),
                          [x, y, distance])


def corners_of(X_CT: RigidTransform, ids=None, noise_px: float = 0.0,
               rng: np.random.Generator | None = None) -> dict[int, np.ndarray]:
    seen = visible_marker_corners(X_CT.rotation().matrix(), X_CT.translation(), INFO, LAYOUT)
    rng = rng or np.random.default_rng(0)
    return {k: uv + rng.normal(0.0, noise_px, uv.shape) for k, uv in seen.items()
            if ids is None or k in ids}


def estimator(**changes) -> MarkerPoseEstimator:
    return MarkerPoseEstimator(INFO, LAYOUT, dataclasses.replace(CONFIG.detector, **changes))


# --------------------------------------------------------------------------- core

@pytest.mark.parametrize("method", ["board", "markers"])
@pytest.mark.parametrize("distance, yaw", [(1.0, 0.0), (3.0, 30.0), (6.0, -45.0)])
def test_exact_corners_give_the_true_pose(method, distance, yaw):
    X = X_CT_at(distance, yaw, x=0.2, y=-0.1)
    e = estimator(method=method)
    estimate = e.update(e.new_state(), corners_of(X), 0.0)
    assert estimate is not None and estimate.num_markers == 4
    assert np.allclose(estimate.p_CT, X.translation(), atol=1e-6)
    assert np.allclose(estimate.R_CT, X.rotation().matrix(), atol=1e-6)


@pytest.mark.parametrize("method", ["board", "markers"])
@pytest.mark.parametrize("ids", [[0], [1, 2], [0, 1, 3]])
def test_one_to_three_markers_still_give_the_pose(method, ids):
    X = X_CT_at(2.0, 20.0)
    e = estimator(method=method)
    estimate = e.update(e.new_state(), corners_of(X, ids), 0.0)
    assert estimate is not None and estimate.num_markers == len(ids)
    assert np.allclose(estimate.p_CT, X.translation(), atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(distance=st.floats(0.8, 7.0), yaw=st.floats(-70.0, 70.0), x=st.floats(-1.0, 1.0),
       y=st.floats(-0.5, 0.5), method=st.sampled_from(["board", "markers"]))
def test_any_visible_marker_gives_the_exact_pose_from_exact_corners(distance, yaw, x, y,
                                                                    method):
    X = X_CT_at(distance, yaw, x * distance, y * distance)
    corners = corners_of(X)
    e = estimator(method=method)
    estimate = e.update(e.new_state(), corners, 0.0)
    if not corners:
        assert estimate is None
        return
    assert estimate is not None and estimate.num_markers == len(corners)
    assert np.allclose(estimate.p_CT, X.translation(), atol=1e-5 * distance)
    assert np.allclose(estimate.R_CT, X.rotation().matrix(), atol=1e-5)


@settings(max_examples=50, deadline=None)
@given(distance=st.floats(0.5, 8.0), yaw=st.floats(-70.0, 70.0), angle=st.floats(0.0, 3.1),
       axis=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       offset=st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3))
def test_estimate_errors_are_the_offset_per_distance_and_the_turn(distance, yaw, angle, axis,
                                                                  offset):
    """An estimate turned by ``angle`` about any axis (Drake's AngleAxis) and moved by
    ``offset``: the errors are |offset| in % of the distance and the angle in degrees."""
    assume(np.linalg.norm(axis) > 0.1)
    X = X_CT_at(distance, yaw, x=0.1)
    turn = RotationMatrix(AngleAxis(angle, np.asarray(axis) / np.linalg.norm(axis)))
    position, orientation = estimate_errors(X, (X.rotation() @ turn).matrix(),
                                            X.translation() + offset)
    assert position == pytest.approx(
        100.0 * np.linalg.norm(offset) / np.linalg.norm(X.translation()), abs=1e-9)
    assert orientation == pytest.approx(math.degrees(angle), abs=1e-5)


def test_no_usable_marker_gives_no_pose():
    e = estimator()
    state = e.new_state()
    assert e.update(state, {}, 0.0) is None
    assert e.update(state, {0: np.full((4, 2), np.nan)}, 0.0) is None
    assert e.update(state, {7: corners_of(X_CT_at(2.0))[0]}, 0.0) is None  # not our id
    assert e.update(state, {0: np.zeros((3, 2))}, 0.0) is None
    # Corners that no planar square explains (a bow tie) are rejected, not fitted.
    assert e.update(state, {0: np.array([[100.0, 100], [200, 200], [200, 100],
                                         [100, 200]])}, 0.0) is None


@settings(max_examples=50, deadline=None)
@given(d1=st.floats(0.1, 20.0), d2=st.floats(0.1, 20.0))
def test_lowpass_gain_falls_linearly_with_distance(d1, d2):
    e = estimator()
    near, far = paper_params().vision.no_filter_below_m, CONFIG.detector.lowpass_far_m
    g1, g2 = e.lowpass_gain(d1), e.lowpass_gain(d2)
    assert CONFIG.detector.lowpass_gain_far <= g1 <= 1.0
    if d1 <= d2:
        assert g1 >= g2
    if d1 <= near:
        assert g1 == 1.0  # the paper: no filtering below 2.5 m
    if d1 >= far:
        assert g1 == pytest.approx(CONFIG.detector.lowpass_gain_far)
    assert e.lowpass_gain(0.5 * (near + far)) == pytest.approx(
        0.5 * (1.0 + CONFIG.detector.lowpass_gain_far))


@pytest.mark.parametrize("distance", [2.0, 6.0])
def test_lowpass_off_near_and_on_far(distance):
    e = estimator(moving_average_window=1)
    state = e.new_state()
    e.update(state, corners_of(X_CT_at(distance)), 0.0)
    step = X_CT_at(distance, x=0.1)
    estimate = e.update(state, corners_of(step), PERIOD)
    moved = estimate.p_CT[0] / 0.1
    assert moved == pytest.approx(e.lowpass_gain(distance), abs=1e-3)
    assert (moved == pytest.approx(1.0, abs=1e-3)) == (distance < 2.5)


def test_moving_average_per_window_and_forgetting():
    e = estimator(moving_average_window=3)
    state = e.new_state()
    for k, x in enumerate([0.05, 0.0, -0.05]):
        estimate = e.update(state, corners_of(X_CT_at(1.5, x=x)), k * PERIOD)
    assert estimate.p_CT[0] == pytest.approx(0.0, abs=1e-6)
    # After a gap longer than the history timeout, the mean restarts at the new pose.
    t = 2 * PERIOD + 1.01 * CONFIG.detector.history_timeout_s
    estimate = e.update(state, corners_of(X_CT_at(1.5, x=0.05)), t)
    assert estimate.p_CT[0] == pytest.approx(0.05, abs=1e-6)


@pytest.mark.parametrize("method", ["board", "markers"])
def test_rotation_average_is_sign_free(method):
    """R_FRONT is a half turn (quaternion w = 0): poses 3 degrees either side of it have
    quaternions of opposite signs; their mean must still be R_FRONT."""
    e = estimator(method=method, moving_average_window=2)
    state = e.new_state()
    e.update(state, corners_of(X_CT_at(1.5, 3.0)), 0.0)
    estimate = e.update(state, corners_of(X_CT_at(1.5, -3.0)), PERIOD)
    assert np.allclose(estimate.R_CT, R_FRONT.matrix(), atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 1.0), st.floats(0.01, 3.1))
def test_rotation_mean_and_slerp_are_the_geodesic_ones(seed, alpha, turn):
    """Rotations spread symmetrically about R average to R; slerp goes alpha of the way along
    the geodesic: its angles to both ends add up to the whole angle, in the ratio alpha."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    base = Rotation.from_rotvec(rng.uniform(-3.0, 3.0, 3))
    spread = Rotation.from_rotvec(rng.normal(0.0, 0.05, (2, 3)))
    Rs = [(base * s).as_matrix() for s in spread] + [(base * s.inv()).as_matrix()
                                                        for s in spread]
    np.testing.assert_allclose(rotation_mean(Rs), base.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(rotation_mean(Rs[1:]),  # any set: scipy's chordal mean
                               Rotation.from_matrix(np.stack(Rs[1:])).mean().as_matrix(),
                               atol=1e-12)
    R0 = Rs[0]
    R1 = R0 @ Rotation.from_rotvec(turn * np.array([0.6, -0.64, 0.48])).as_matrix()
    R = slerp(R0, R1, alpha)

    def angle(A, B):
        return RotationMatrix(A.T @ B).ToAngleAxis().angle()

    assert angle(R0, R) == pytest.approx(alpha * turn, abs=1e-9)
    assert angle(R, R1) == pytest.approx((1.0 - alpha) * turn, abs=1e-9)


def test_estimator_state_copy_is_independent_of_the_original():
    e = estimator(moving_average_window=3, method="board")  # one window: the board's
    state = e.new_state()
    e.update(state, corners_of(X_CT_at(1.5)), 0.0)
    copied = state.copy()
    e.update(copied, corners_of(X_CT_at(1.5, x=0.05)), PERIOD)
    assert [len(w) for w in state.windows.values()] == [1]
    assert [len(w) for w in copied.windows.values()] == [2]
    assert state.filtered[0] == 0.0 and copied.filtered[0] == PERIOD
    assert isinstance(copied, EstimatorState)


@pytest.mark.parametrize("method", ["board", "markers"])
def test_a_far_single_marker_does_not_flip_after_a_board_start(method):
    """6 m, 45 degrees, 0.3 px noise: one marker's flipped pose often fits its corners better
    (measured 30 % of frames); with the board's earlier pose as reference, no frame flips."""
    X = X_CT_at(6.0, 45.0, x=0.3)
    e = estimator(method=method)
    flips = accepted = 0
    for seed in range(30):
        rng = np.random.default_rng(seed)
        state = e.new_state()
        for k in range(4):
            assert e.update(state, corners_of(X, noise_px=0.3, rng=rng), k * PERIOD)
        for k in range(4, 9):
            estimate = e.update(state, corners_of(X, [1], 0.3, rng), k * PERIOD)
            if estimate is not None:
                accepted += 1
                flips += estimate_errors(X, estimate.R_CT, estimate.p_CT)[1] > 20.0
    assert flips == 0
    assert accepted >= 0.8 * 30 * 5


@pytest.mark.parametrize("ids, distance, yaw", [([1, 2], 6.0, 0.0), (None, 6.0, 20.0)])
def test_an_ambiguous_first_board_frame_gives_the_midpoint_of_its_flips(ids, distance, yaw):
    """Far away, a board's two IPPE poses can fit its noisy corners equally well with normals
    more than max_normal_deviation_deg apart (measured: 10 % of first frames of two markers
    at 6 m straight on, 6 % of the whole board at 6 m and 20 degrees). Such a frame gives the
    poses' midpoint, whose normal is within max_normal_deviation_deg of either (were one of
    them true) instead of being rejected: every first frame is accepted, none off by more."""
    X = X_CT_at(distance, yaw)
    e = estimator()
    for seed in range(100):
        estimate = e.update(e.new_state(), corners_of(X, ids, 0.3, np.random.default_rng(seed)),
                            0.0)
        assert estimate is not None, seed
        normal_error = math.degrees(math.acos(np.clip(
            estimate.R_CT[:, 2] @ X.rotation().matrix()[:, 2], -1.0, 1.0)))
        assert normal_error < CONFIG.detector.max_normal_deviation_deg, seed


def test_visibility_from_ground_truth():
    assert target_visibility(X_CT_at(3.0), INFO, LAYOUT) == (True, 4)
    assert target_visibility(X_CT_at(-3.0), INFO, LAYOUT) == (False, 0)  # behind
    assert target_visibility(X_CT_at(3.0, 180.0), INFO, LAYOUT) == (True, 0)  # from behind
    # Half the board out of the image on the right: {T} still inside, two markers seen.
    u_edge = INFO.width() - 1
    x_edge = (u_edge - INFO.center_x()) / INFO.focal_x() * 1.0
    T_in, n = target_visibility(X_CT_at(1.0, x=x_edge - 0.05), INFO, LAYOUT)
    assert T_in and n == 2
    assert target_visibility(X_CT_at(1.0, x=x_edge + 0.5), INFO, LAYOUT) == (False, 0)


def test_small_far_markers_are_clipped_by_size():
    X = X_CT_at(20.0)
    sides = INFO.focal_x() * LAYOUT.edge_m / 20.0  # about 4 px
    assert len(visible_marker_corners(X.rotation().matrix(), X.translation(), INFO,
                                      LAYOUT)) == 4
    assert visible_marker_corners(X.rotation().matrix(), X.translation(), INFO, LAYOUT,
                                  min_side_px=sides + 1.0) == {}


def X_CT_marker_ahead(marker_id: int, distance: float, view_deg: float) -> RigidTransform:
    """{T} turned by ``view_deg`` about its vertical axis, placed so that the centre of marker
    ``marker_id`` is ``distance`` straight ahead: that marker is seen at ``view_deg``."""
    R_CT = R_FRONT @ RotationMatrix.MakeYRotation(math.radians(view_deg))
    return RigidTransform(R_CT, np.array([0.0, 0.0, distance]) - R_CT @ LAYOUT.p_TM(marker_id))


@pytest.mark.parametrize("view_deg", [30.0, 60.0, 75.0])
def test_markers_seen_too_aslant_are_dropped(view_deg):
    X = X_CT_marker_ahead(0, 1.5, view_deg)
    R, p = X.rotation().matrix(), X.translation()

    def sees_marker_0(**limits) -> bool:
        return 0 in visible_marker_corners(R, p, INFO, LAYOUT, **limits)

    assert sees_marker_0()
    assert sees_marker_0(max_view_angle_deg=view_deg + 0.5)
    assert not sees_marker_0(max_view_angle_deg=view_deg - 0.5)
    # the side rule still holds within the angle
    side = np.linalg.norm(corners_of(X)[0] - np.roll(corners_of(X)[0], -1, axis=0),
                          axis=1).min()
    assert sees_marker_0(min_side_px=side - 0.5, max_view_angle_deg=view_deg + 0.5)
    assert not sees_marker_0(min_side_px=side + 0.5, max_view_angle_deg=view_deg + 0.5)


def test_projected_camera_loses_a_board_turned_beyond_its_limit():
    """The shipped limit: a board at 2 m turned well inside it is seen, all four markers;
    turned beyond it (every marker more aslant than max_view_angle_deg), none is, also with
    no side limit; with no angle limit either, it is seen."""
    limit = CONFIG.projected.max_view_angle_deg
    assert limit < 90.0

    def markers_seen(yaw: float, **changes) -> float:
        detector, context, simulator = projected(X_CT_at(2.0, yaw), **changes)
        simulator.AdvanceTo(1e-9)
        return detector.num_markers.Eval(context)[0]

    assert markers_seen(limit - 15.0) == 4.0
    assert markers_seen(limit + 8.0, min_marker_side_px=0.0) == 0.0
    assert markers_seen(limit + 8.0, min_marker_side_px=0.0, max_view_angle_deg=90.0) == 4.0


def test_unusable_images_give_no_markers_or_a_clear_error():
    e = estimator()
    h, w = INFO.height(), INFO.width()
    assert e.detect_corners(np.zeros((h, w, 4), np.uint8)) == {}
    assert e.detect_corners(np.full((h, w), 255, np.uint8)) == {}
    noise = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
    assert e.detect_corners(noise) == {}
    with pytest.raises(ValueError, match="uint8"):
        e.detect_corners(np.zeros((h, w, 4), np.float32))
    with pytest.raises(ValueError, match=f"expected {w} x {h}"):
        e.detect_corners(np.zeros((10, 10, 4), np.uint8))
    with pytest.raises(ValueError, match="shape"):
        e.detect_corners(np.zeros((h, w, 2), np.uint8))


def test_bad_vision_yaml_names_the_key(tmp_path):
    bad = tmp_path / "vision.yaml"
    bad.write_text("detector: {methd: board}\n")
    with pytest.raises(ConfigError, match=r"detector\.methd"):
        load_vision_config(bad)
    bad.write_text("detector: {method: magic}\n")
    with pytest.raises(ConfigError, match="method"):
        load_vision_config(bad)
    shipped = VISION_CONFIG_FILE.read_text()
    assert "roi_margin_px: 32.0" in shipped
    bad.write_text(shipped.replace("roi_margin_px: 32.0", "roi_margin_px: 4.0"))
    with pytest.raises(ConfigError, match=r"detector: roi_margin_px must be >= 16.*got 4.0"):
        load_vision_config(bad)
    assert "max_view_angle_deg: 75.0" in shipped
    for angle in ("0.0", "95.0", ".nan"):
        bad.write_text(shipped.replace("max_view_angle_deg: 75.0", f"max_view_angle_deg: {angle}"))
        with pytest.raises(ConfigError,
                           match=r"projected: max_view_angle_deg must be in \(0, 90\]"):
            load_vision_config(bad)


# --------------------------------------------------------------------------- rendered

@pytest.fixture(scope="module")
def scene() -> TargetScene:
    return TargetScene(CONFIG.camera)


@pytest.mark.parametrize("method, distance, angle, n_min, pos_pct, rot_deg", [
    ("board", 1.0, 0.0, 4, 0.5, 1.0),
    ("board", 2.5, 45.0, 4, 0.5, 1.5),
    ("board", 4.75, 45.0, 2, 1.0, 6.0),
    ("board", 6.0, 0.0, 4, 3.0, 20.0),
    ("markers", 1.0, 0.0, 4, 0.5, 1.0),  # single markers: 2-3x the board's position error
    ("markers", 2.5, 45.0, 4, 0.5, 1.5),
    ("markers", 4.75, 45.0, 2, 2.5, 6.0),
    ("markers", 6.0, 0.0, 4, 4.0, 20.0),
])
def test_rendered_pose_accuracy(scene, method, distance, angle, n_min, pos_pct, rot_deg):
    X = scene.place(distance, angle, 0.03 * distance)
    e = estimator(method=method)
    estimate = e.update_from_image(e.new_state(), scene.render(), 0.0, RENDERED_PIXEL_OFFSET_PX)
    assert estimate.num_markers >= n_min
    position, orientation = estimate_errors(X, estimate.R_CT, estimate.p_CT)
    assert position < pos_pct and orientation < rot_deg


@pytest.mark.parametrize("lateral", [0.0, 0.77, -0.77])
def test_an_oblique_board_is_found_anywhere_in_the_image(scene, lateral):
    """At 2.6 m and 60 degrees all four markers are found on the optical axis and 0.77 m to
    either side, also where the board's normal is 76.5 degrees off the axis (as in the
    U-turn: a light along the optical axis would leave the board dark there, and two markers,
    then none, found)."""
    X = scene.place_seen_at(2.6, -60.0, lateral)
    R, p = X.rotation().matrix(), X.translation()
    assert math.degrees(math.acos(-R[:, 2] @ p / np.linalg.norm(p))) == pytest.approx(
        60.0, abs=1.5)
    if lateral < 0.0:  # the board's normal far off the optical axis
        assert math.degrees(math.acos(-R[2, 2])) > 75.0
    assert len(estimator().detect_corners(scene.render(), RENDERED_PIXEL_OFFSET_PX)) == 4


def test_bench_vision_limits_measures_markers_found_and_poses(tmp_path):
    """``dt2c bench vision --limits`` on a small grid: straight on at 2 m every marker is
    found and gives a pose; at 85 degrees none is."""
    path = tmp_path / "limits.json"
    assert dt2c(["bench", "vision", "--limits", "--frames", "2", "--limit-distances", "2",
                 "--limit-angles", "0", "85", "--json", str(path)]) == 0
    figures = json.loads(path.read_text())
    front, edge_on = figures["cells"]
    assert (front["angle_deg"], front["found_fraction"], edge_on["found_fraction"]) == (
        0.0, 1.0, 0.0)
    for key in ("board_first", "board_tracked", "markers_first", "markers_tracked"):
        assert front[key]["pose_fraction"] == 1.0 and front[key]["rotation_deg_median"] < 3.0
        assert edge_on[key]["pose_fraction"] == 0.0
    assert len(figures["markers"]) == 2 * 2 * 4  # cells x frames x markers in the image
    assert {m["view_deg"] > 80.0 for m in figures["markers"] if m["angle_deg"] == 85.0} == {
        True}


def test_rendered_corners_match_their_projection(scene):
    """Edge-refined corners plus the rendered pixel offset are unbiased over sub-pixel
    phases (mean < 0.1 px; without the offset it would be 0.5 px) and within a pixel's
    quantisation of the true projections (RMS per coordinate < 0.45 px; one image alone can
    be 0.2 px off on average: straight edges are quantised alike along their length)."""
    errors = []
    for k in range(6):
        X = scene.place(1.5 + 0.2 * k, 30.0 * (k % 2), 0.013 * k)
        corners = estimator().detect_corners(scene.render(), RENDERED_PIXEL_OFFSET_PX)
        assert len(corners) == 4
        errors += [c - project_points(X.rotation().matrix(), X.translation(),
                                      LAYOUT.corners_T(i), INFO)[0]
                   for i, c in corners.items()]
    error = np.concatenate(errors)
    assert np.all(np.abs(error.mean(axis=0)) < 0.1)
    assert np.sqrt(np.mean(error ** 2)) < 0.45


def paint_out(image: np.ndarray, X: RigidTransform, ids) -> np.ndarray:
    """The image with the markers ``ids`` covered by white (the board)."""
    image = image.copy()
    for k in ids:
        uv, _ = project_points(X.rotation().matrix(), X.translation(),
                               LAYOUT.corners_M() * 1.15 + LAYOUT.p_TM(k), INFO)
        cv2.fillConvexPoly(image, np.round(uv).astype(np.int32), (255, 255, 255, 255))
    return image


def image_value(pixels: np.ndarray) -> ImageRgba8U:
    value = ImageRgba8U(pixels.shape[1], pixels.shape[0])
    value.mutable_data[:] = pixels
    return value


WHOLE_FRAMES = dataclasses.replace(CONFIG.detector, region_of_interest=False)


def test_detector_system_with_occlusion_no_markers_and_bad_images(scene):
    X = scene.place(2.5, 20.0)
    image = scene.render()
    # only color_image is fixed
    detector = MarkerDetector(CONFIG.camera, WHOLE_FRAMES, noise=sensor_noise(CONFIG.camera, 0))
    context = detector.CreateDefaultContext()
    simulator = Simulator(detector, context)

    def frame(pixels: np.ndarray, k: int) -> None:
        detector.color_image.FixValue(context, image_value(pixels))
        simulator.AdvanceTo(k * PERIOD + 1e-9)

    def outputs():
        return (detector.valid.Eval(context)[0], detector.measurement_time.Eval(context)[0],
                detector.num_markers.Eval(context)[0], detector.X_CT.Eval(context))

    frame(image, 0)
    valid, t, n, X_CT = outputs()
    assert (valid, t, n) == (1.0, 0.0, 4.0)
    assert estimate_errors(X, X_CT.rotation().matrix(), X_CT.translation())[0] < 0.5
    frame(paint_out(image, X, [0, 2]), 1)  # two markers hidden
    valid, t, n, X_CT = outputs()
    assert (valid, n) == (1.0, 2.0) and t == pytest.approx(PERIOD)
    assert estimate_errors(X, X_CT.rotation().matrix(), X_CT.translation())[0] < 0.5
    held = X_CT
    frame(paint_out(image, X, LAYOUT.ids), 2)  # all hidden: invalid, pose and time held
    valid, t, n, X_CT = outputs()
    assert (valid, n) == (0.0, 0.0) and t == pytest.approx(PERIOD)
    assert X_CT.IsExactlyEqualTo(held)
    frame(np.zeros_like(image), 3)  # black
    assert outputs()[0] == 0.0
    frame(np.zeros((10, 10, 4), np.uint8), 4)  # wrong size: counted, no crash
    assert outputs()[0] == 0.0 and detector.bad_frame_count(context) == 1
    with pytest.raises(TypeError, match="Rgba8U"):
        detector.color_image.FixValue(context, ImageDepth32F(10, 10))


def detect_frames(scene: TargetScene, poses, region_of_interest: bool = True):
    """A MarkerDetector (sensor noise on) fed by the scene's camera as the diagram wires
    them: every frame, the whole image and the region on the detector's ``roi`` output.
    Returns per frame (X_CT, markers used, the region the frame was rendered in) and the
    detector's region counts."""
    detector = MarkerDetector(CONFIG.camera, dataclasses.replace(
        CONFIG.detector, region_of_interest=region_of_interest),
        noise=sensor_noise(CONFIG.camera, 1))
    context = detector.CreateDefaultContext()
    simulator = Simulator(detector, context)
    frames = []
    for k, pose in enumerate(poses):
        scene.place(*pose)
        roi = Roi.from_vector(detector.roi.Eval(context).tolist())
        detector.color_image.FixValue(context, image_value(scene.render()))
        detector.roi_image.FixValue(context, image_value(scene.render(roi)))
        simulator.AdvanceTo(k * PERIOD + 1e-9)
        frames.append((detector.X_CT.Eval(context), detector.num_markers.Eval(context)[0], roi))
    return frames, detector.region_counts(context)


def assert_same_estimates(frames, reference):
    for (X, n, _), (X_ref, n_ref, _) in zip(frames, reference, strict=True):
        assert n == n_ref
        assert np.abs(X.GetAsMatrix4() - X_ref.GetAsMatrix4()).max() < 1e-6


def test_region_of_interest_gives_the_whole_frames_estimates(scene):
    poses = [(2.0, 10.0, 0.0), (2.0, 12.0, 0.02), (1.95, 14.0, 0.04), (1.9, 16.0, 0.06)]
    frames, counts = detect_frames(scene, poses)
    whole, no_regions = detect_frames(scene, poses, region_of_interest=False)
    assert counts == (3, 0) and no_regions == (0, 0)
    assert frames[0][2].is_whole(INFO)  # the first frame is searched whole
    for _, _, roi in frames[1:]:
        assert roi.width * roi.height < 0.25 * INFO.width() * INFO.height()
    assert_same_estimates(frames, whole)


def test_a_region_that_misses_a_marker_is_followed_by_the_whole_frame(scene):
    """The target jumps out of the region planned from the last frame: the same instant's
    whole frame finds it, so nothing is lost; the next region is around its new place."""
    poses = [(2.0, 10.0, 0.0), (2.0, 10.0, 0.0), (2.0, 10.0, 0.8), (2.0, 10.0, 0.8)]
    frames, counts = detect_frames(scene, poses)
    whole, _ = detect_frames(scene, poses, region_of_interest=False)
    assert counts == (3, 1)
    assert [n for _, n, _ in frames] == [4.0] * 4
    assert frames[3][2].x0 < frames[2][2].x0  # moved left with the target
    assert_same_estimates(frames, whole)


def test_no_measurement_before_the_first_frame():
    detector = MarkerDetector(CONFIG.camera, noise=sensor_noise(CONFIG.camera, 0))
    context = detector.CreateDefaultContext()
    assert detector.valid.Eval(context)[0] == 0.0
    assert detector.measurement_time.Eval(context)[0] == -np.inf
    assert detector.num_markers.Eval(context)[0] == 0.0


def projected(X_CT: RigidTransform, moving_average_window: int = 3, method: str | None = None,
              **changes):
    """A ProjectedMarkerDetector with the camera at the origin and {T} at X_CT."""
    detector = ProjectedMarkerDetector(
        CONFIG.camera, dataclasses.replace(CONFIG.projected, **changes),
        dataclasses.replace(CONFIG.detector, moving_average_window=moving_average_window,
                            method=method or CONFIG.detector.method))
    context = detector.CreateDefaultContext()
    detector.X_WC.FixValue(context, RigidTransform())
    detector.X_WT.FixValue(context, X_CT)
    return detector, context, Simulator(detector, context)


@pytest.mark.parametrize("method, distance, angle, pos_pct, rot_deg, markers_apart", [
    ("board", 1.0, 0.0, 0.5, 1.0, 0),
    ("board", 2.5, 30.0, 0.5, 1.5, 0),
    ("board", 4.75, 45.0, 1.0, 6.0, 0),
    ("markers", 1.0, 0.0, 0.5, 1.0, 0),
    ("markers", 2.5, 30.0, 1.0, 1.5, 0),
    ("markers", 4.75, 45.0, 2.0, 6.0, 1),  # a far oblique marker's pose: kept in one only
])
def test_projected_and_rendered_modes_agree(scene, method, distance, angle, pos_pct, rot_deg,
                                            markers_apart):
    X_CT = scene.place(distance, angle)
    rendered = MarkerDetector(CONFIG.camera, dataclasses.replace(CONFIG.detector, method=method),
                              noise=sensor_noise(CONFIG.camera, 0))
    r_context = rendered.CreateDefaultContext()
    rendered.color_image.FixValue(r_context, image_value(scene.render()))
    Simulator(rendered, r_context).AdvanceTo(1e-9)
    detector, p_context, simulator = projected(X_CT, method=method)
    simulator.AdvanceTo(1e-9)
    X_r, X_p = rendered.X_CT.Eval(r_context), detector.X_CT.Eval(p_context)
    assert abs(rendered.num_markers.Eval(r_context)[0]
               - detector.num_markers.Eval(p_context)[0]) <= markers_apart
    position, orientation = estimate_errors(X_p, X_r.rotation().matrix(), X_r.translation())
    assert position < pos_pct and orientation < rot_deg


# --------------------------------------------------------------------------- projected mode

def test_projected_fov_clipping():
    x_edge = (INFO.width() - 1 - INFO.center_x()) / INFO.focal_x() * 1.0
    detector, context, simulator = projected(X_CT_at(1.0), moving_average_window=1,
                                             pixel_noise_px=0.0)
    seen = []
    for k, x in enumerate([0.0, x_edge - 0.05, x_edge + 0.5]):
        detector.X_WT.FixValue(context, X_CT_at(1.0, x=x))
        simulator.AdvanceTo(k * PERIOD + 1e-9)
        seen.append((detector.num_markers.Eval(context)[0], detector.valid.Eval(context)[0],
                     detector.measurement_time.Eval(context)[0]))
    assert seen[0] == (4.0, 1.0, 0.0)
    assert seen[1][:2] == (2.0, 1.0)
    assert seen[2] == (0.0, 0.0, pytest.approx(PERIOD))  # out of view: last time held
    assert detector.X_CT.Eval(context).translation()[0] == pytest.approx(x_edge - 0.05,
                                                                         abs=1e-6)


def test_projected_camera_behind_or_target_turned_away_sees_nothing():
    for X in (X_CT_at(-2.0), X_CT_at(2.0, 180.0)):
        detector, context, simulator = projected(X)
        simulator.AdvanceTo(1e-9)
        assert detector.valid.Eval(context)[0] == 0.0


def measurement_times(drop_probability: float, seed: int, frames: int = 150,
                      latency_s: float = 0.0) -> np.ndarray:
    detector = ProjectedMarkerDetector(
        CONFIG.camera, dataclasses.replace(CONFIG.projected, drop_probability=drop_probability,
                                           seed=seed),
        dataclasses.replace(CONFIG.detector, latency_s=latency_s))
    context = detector.CreateDefaultContext()
    detector.X_WC.FixValue(context, RigidTransform())
    detector.X_WT.FixValue(context, X_CT_at(2.0))
    simulator = Simulator(detector, context)
    times = []
    for k in range(frames):
        simulator.AdvanceTo(k * PERIOD + 1e-9)
        times.append(detector.measurement_time.Eval(context)[0])
    return np.array(times)


@pytest.mark.slow
def test_projected_dropped_frames_are_seeded_and_hold_the_output():
    times = measurement_times(0.3, seed=1)
    frame_times = np.arange(len(times)) * PERIOD
    fresh = np.isclose(times, frame_times)
    assert 0.2 < 1.0 - fresh.mean() < 0.4  # about 30 % dropped
    assert np.all(times[~fresh] < frame_times[~fresh])  # a dropped frame holds the last time
    assert np.array_equal(times, measurement_times(0.3, seed=1))
    assert not np.array_equal(times, measurement_times(0.3, seed=2))
    assert np.isclose(measurement_times(0.0, seed=1), frame_times).all()


@pytest.mark.parametrize("latency_s, frames_late", [(0.1, 3), (0.05, 2)])
def test_projected_latency(latency_s, frames_late):
    """A frame captured at t is output at t + latency (seen here at the frame events), with
    its capture time as measurement_time."""
    times = measurement_times(0.0, seed=0, frames=10, latency_s=latency_s)
    assert np.all(times[:frames_late] == -np.inf)
    k = np.arange(frames_late, 10)
    assert np.allclose(times[frames_late:], (k - frames_late) * PERIOD)


@pytest.mark.parametrize("latency_s, frames_whole", [(0.0, 0), (0.05, 1), (0.07, 2), (0.1, 3)])
def test_a_frame_is_released_at_its_capture_time_plus_the_latency(latency_s, frames_whole):
    """The release event's offset in the frame period: what the latency leaves after its whole
    frame periods (0.1 s is three periods at 30 Hz: released with the frame events)."""
    assert CONFIG.camera.rate_hz == 30.0
    detector = ProjectedMarkerDetector(CONFIG.camera, CONFIG.projected,
                                       dataclasses.replace(CONFIG.detector, latency_s=latency_s))
    assert detector.release_offset_s == pytest.approx(latency_s - frames_whole / 30.0,
                                                      abs=1e-9)
    context = detector.CreateDefaultContext()
    detector.X_WC.FixValue(context, RigidTransform())
    detector.X_WT.FixValue(context, X_CT_at(2.0))
    simulator = Simulator(detector, context)
    for k in range(4):  # the frame of k * PERIOD: not out just before its release, out at it
        release = k * PERIOD + latency_s
        if release > 0.0:
            simulator.AdvanceTo(release - 1e-6)
            assert detector.measurement_time.Eval(context)[0] < k * PERIOD - 1e-9
        simulator.AdvanceTo(release + 1e-9)
        assert detector.measurement_time.Eval(context)[0] == pytest.approx(k * PERIOD)


def test_projected_noise_is_configured():
    X = X_CT_at(2.0, 20.0)
    for sigma, tolerance in [(0.0, 1e-6), (1.0, 0.05)]:
        detector, context, simulator = projected(X, pixel_noise_px=sigma)
        simulator.AdvanceTo(1e-9)
        error = np.linalg.norm(detector.X_CT.Eval(context).translation() - X.translation())
        assert error < tolerance
        if sigma > 0:
            assert error > 1e-4


# --------------------------------------------------------------------------- wiring

PORTS = ["X_CT", "valid", "measurement_time", "num_markers"]


def pose_source(builder: DiagramBuilder, X: RigidTransform):
    return builder.AddSystem(ConstantValueSource(AbstractValue.Make(X))).get_output_port()


@pytest.mark.parametrize("mode", ["rendered", "projected"])
def test_add_target_sensing_modes_have_the_same_outputs(mode):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    add_robot(plant)
    add_target(plant)
    plant.Finalize()
    config = dataclasses.replace(
        CONFIG, camera=dataclasses.replace(CONFIG.camera, width=160, height=100))
    detector = add_target_sensing(builder, mode, config, X_WC=pose_source(builder, X_CT_at(0)),
                                  X_WT=pose_source(builder, X_CT_at(2.0)), plant=plant,
                                  scene_graph=scene_graph)
    assert detector.get_name() == "marker_detector"
    # the same measurement outputs; the rendered one also tells its camera where to look
    assert [detector.get_output_port(i).get_name()
            for i in range(detector.num_output_ports())] == PORTS + (
                ["roi"] if mode == "rendered" else [])
    diagram = builder.Build()
    Simulator(diagram).AdvanceTo(PERIOD)


def test_add_target_sensing_bad_arguments():
    builder = DiagramBuilder()
    source = pose_source(builder, RigidTransform())
    with pytest.raises(ValueError, match="mode"):
        add_target_sensing(builder, "imagined", CONFIG, X_WC=source, X_WT=source)
    with pytest.raises(ValueError, match="plant"):
        add_target_sensing(builder, "rendered", CONFIG, X_WC=source, X_WT=source)


def test_target_visibility_system():
    system = TargetVisibility(INFO, LAYOUT)
    context = system.CreateDefaultContext()
    X_WC = RigidTransform(RotationMatrix.MakeZRotation(0.3), [1.0, 2.0, 1.0])
    system.X_WC.FixValue(context, X_WC)
    system.X_WT.FixValue(context, X_WC @ X_CT_at(3.0))
    assert system.T_in_image.Eval(context)[0] == 1.0
    assert system.n_markers_visible.Eval(context)[0] == 4.0
    system.X_WT.FixValue(context, X_WC @ X_CT_at(-3.0))
    assert system.T_in_image.Eval(context)[0] == 0.0
