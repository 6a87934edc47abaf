"""The simulated faults (dt2c_drake.sim.faults): the scenario keys and their errors, each fault
on a frame's corners or pose, and both camera modes honouring them."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageRgba8U

from dt2c_drake.config import ConfigError
from dt2c_drake.markers import marker_layout
from dt2c_drake.perception.camera_model import camera_info
from dt2c_drake.perception.config import vision_config
from dt2c_drake.perception.detector import MarkerDetector
from dt2c_drake.perception.projection import visible_marker_corners
from dt2c_drake.sim.faults import (
    FaultsConfig,
    FrameFaults,
    MarkerOcclusion,
    flipped_pose,
    gross_pose,
)
from dt2c_drake.sim.projected import ProjectedMarkerDetector
from dt2c_drake.sim.scenario import load_scenario
from dt2c_drake.sim.scene import TargetScene

CONFIG = vision_config()
CONFIG.detector.latency_s = 0.0
PERIOD = CONFIG.camera.period_s
INFO = camera_info(CONFIG.camera)
R_FRONT = np.diag([1.0, -1.0, -1.0])  # {T} facing the camera, upright
X_FRONT = RigidTransform(RotationMatrix(R_FRONT), [0.0, 0.0, 2.0])


def corners() -> dict[int, np.ndarray]:
    return visible_marker_corners(R_FRONT, X_FRONT.translation(), INFO, marker_layout())


def faults(**keys) -> FrameFaults:
    return FrameFaults(FaultsConfig(**keys), seed=3, period_s=PERIOD)


# --------------------------------------------------------------------------- scenario keys

@pytest.mark.parametrize("override, named", [
    ("faults.drop_probability=1.5", "faults.drop_probability"),
    ("faults.burst_frames=0", "faults.burst_frames"),
    ("faults.occlusions=[[11.0]]", "faults.occlusions[0]"),
    ("faults.occlusions=[[1.0, 1.0], [5.0, -1.0]]", "faults.occlusions[1]"),
    ("faults.controller_stalls=[[-1.0, 0.5]]", "faults.controller_stalls[0]"),
    ("faults.marker_occlusions=[{start_s: 1.0, duration_s: 1.0, markers: [7]}]",
     "faults.marker_occlusions[0].markers"),
    ("faults.marker_occlusions=[{start_s: 1.0, duration_s: 1.0, markers: [0, 1, 2, 3]}]",
     "faults.marker_occlusions[0].markers"),
    ("faults.extra_latency_s=-0.1", "faults.extra_latency_s"),
    ("faults.outlier_probability=1.0", "faults.outlier_probability"),
    ("faults.frame_drops=0.1", "frame_drops"),  # an unknown key
])
def test_a_bad_fault_key_is_named(override, named):
    with pytest.raises(ConfigError, match=named.replace("[", r"\[").replace("]", r"\]")):
        load_scenario("dynamic_target", [override])


def test_the_fault_keys_load():
    scenario = load_scenario("dynamic_target", [
        "faults.occlusions=[[11.0, 2.0]]", "faults.drop_probability=0.1",
        "faults.marker_occlusions=[{start_s: 1.0, duration_s: 2.0, markers: [0, 2]}]",
        "faults.controller_stalls=[[3.0, 0.5]]"])
    assert scenario.faults.occlusions == [[11.0, 2.0]]
    assert scenario.faults.marker_occlusions == [MarkerOcclusion(1.0, 2.0, [0, 2])]
    assert scenario.faults.stall_intervals() == [(3.0, 0.5)]
    assert scenario.frame_faults() is not None
    assert load_scenario("dynamic_target").frame_faults() is None  # none by default


# --------------------------------------------------------------------------- frame faults

def test_occlusions_hide_the_board_or_markers_for_their_intervals():
    f = faults(occlusions=[[1.0, 0.5]],
               marker_occlusions=[MarkerOcclusion(3.0, 1.0, [1, 3])])
    assert f.corrupt(0.9, corners()).keys() == {0, 1, 2, 3}
    assert f.corrupt(1.0, corners()) == {}
    assert f.corrupt(1.49, corners()) == {}
    assert f.corrupt(1.5, corners()).keys() == {0, 1, 2, 3}
    assert f.corrupt(3.5, corners()).keys() == {0, 2}
    assert f.corrupt(0.0, None) is None  # a frame lost already stays lost


def test_frame_drops_and_bursts():
    times = np.arange(3000) * PERIOD
    dropped = np.array([faults(drop_probability=0.2).corrupt(t, corners()) is None
                        for t in times])
    assert 0.17 < dropped.mean() < 0.23
    bursts = np.array([faults(burst_probability=0.01, burst_frames=10).corrupt(
        t, corners()) is None for t in times])
    edges = np.flatnonzero(np.diff(bursts.astype(int)))
    runs = np.diff(edges)[::2] if not bursts[0] else np.diff(edges)[1::2]
    assert bursts.any() and np.all(runs >= 10)  # drops come in runs of the burst's length
    assert 0.05 < bursts.mean() < 0.15  # about 1 - 0.99^10


def test_faults_are_reproducible_and_their_streams_independent():
    base = [faults(drop_probability=0.3).corrupt(k * PERIOD, corners()) is None
            for k in range(300)]
    again = [faults(drop_probability=0.3, corner_noise_px=1.0, nonfinite_probability=0.2)
             .corrupt(k * PERIOD, corners()) is None for k in range(300)]
    assert base == again  # other faults on: the same frames lost


def test_corner_noise_and_nonfinite_corners():
    clean = corners()
    noisy = faults(corner_noise_px=1.0).corrupt(0.0, clean)
    errors = np.concatenate([(noisy[k] - clean[k]).ravel() for k in clean])
    assert 0.3 < np.std(errors) < 2.0
    hits = 0
    for k in range(200):
        out = faults(nonfinite_probability=0.25).corrupt(k * PERIOD, clean)
        bad = [m for m, c in out.items() if not np.all(np.isfinite(c))]
        assert len(bad) <= 1
        hits += len(bad)
    assert 30 < hits < 70


def _normal_angle_to_sight(R: np.ndarray, p: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip(R[:, 2] @ (-p / np.linalg.norm(p)), -1.0, 1.0)))


@settings(max_examples=60, deadline=None)
@given(yaw=st.floats(-70.0, 70.0), pitch=st.floats(-40.0, 40.0), x=st.floats(-1.0, 1.0),
       z=st.floats(1.0, 6.0))
def test_the_flipped_pose_mirrors_the_normal_about_the_line_of_sight(yaw, pitch, x, z):
    R = (RotationMatrix(R_FRONT) @ RotationMatrix.MakeYRotation(math.radians(yaw))
         @ RotationMatrix.MakeXRotation(math.radians(pitch))).matrix()
    p = np.array([x, 0.2, z])
    R_f, p_f = flipped_pose(R, p)
    assert np.allclose(R_f @ R_f.T, np.eye(3), atol=1e-9) and np.linalg.det(R_f) > 0.0
    assert np.array_equal(p_f, p)
    sight = -p / np.linalg.norm(p)
    # the same viewing angle, the normal on the other side of the line of sight
    assert _normal_angle_to_sight(R_f, p) == pytest.approx(_normal_angle_to_sight(R, p),
                                                           abs=1e-6)
    assert np.allclose(R_f[:, 2] + R[:, 2], 2.0 * (R[:, 2] @ sight) * sight, atol=1e-9)


def test_a_gross_pose_is_off_within_its_ranges():
    rng = np.random.default_rng(0)
    for _ in range(50):
        R, p = gross_pose(X_FRONT.rotation().matrix(), X_FRONT.translation(), rng)
        turn = math.degrees(math.acos(np.clip((np.trace(R @ R_FRONT.T) - 1.0) / 2.0, -1, 1)))
        assert 20.0 - 1e-6 <= turn <= 60.0 + 1e-6
        assert 0.5 * 2.0 - 0.31 <= np.linalg.norm(p) <= 1.5 * 2.0 + 0.31
        assert np.linalg.norm(p - X_FRONT.translation()) > 0.09


# --------------------------------------------------------------------------- both modes

def _projected(f: FrameFaults):
    detector = ProjectedMarkerDetector(CONFIG.camera, CONFIG.projected, CONFIG.detector,
                                       faults=f)
    context = detector.CreateDefaultContext()
    detector.X_WC.FixValue(context, RigidTransform())
    detector.X_WT.FixValue(context, X_FRONT)
    return detector, context, Simulator(detector, context)


def test_the_projected_camera_honours_occlusions_outliers_and_latency():
    f = faults(occlusions=[[5 * PERIOD, 3 * PERIOD]], outlier_probability=0.3)
    detector, context, simulator = _projected(f)
    valid, outliers = [], 0
    for k in range(40):
        simulator.AdvanceTo(k * PERIOD + 1e-9)
        valid.append(detector.valid.Eval(context)[0])
        if valid[-1]:
            outliers += np.linalg.norm(detector.X_CT.Eval(context).translation()
                                       - X_FRONT.translation()) > 0.05 or not np.allclose(
                detector.X_CT.Eval(context).rotation().matrix(), R_FRONT, atol=0.05)
    assert valid[5:8] == [0.0, 0.0, 0.0] and all(valid[:5]) and all(valid[8:])
    assert 4 <= outliers <= 20  # about 30 % of the 37 frames seen (the flip seen straight on
    # is the pose itself, so fewer)
    late = faults(extra_latency_s=2 * PERIOD)
    detector, context, simulator = _projected(late)
    simulator.AdvanceTo(2 * PERIOD - 1e-6)
    assert detector.valid.Eval(context)[0] == 0.0
    simulator.AdvanceTo(2 * PERIOD + 1e-9)
    assert detector.measurement_time.Eval(context)[0] == 0.0


def test_the_projected_camera_survives_non_finite_corners():
    detector, context, simulator = _projected(faults(nonfinite_probability=0.5))
    for k in range(30):
        simulator.AdvanceTo(k * PERIOD + 1e-9)
        assert detector.valid.Eval(context)[0] == 1.0
        assert np.all(np.isfinite(detector.X_CT.Eval(context).GetAsMatrix4()))
        assert detector.num_markers.Eval(context)[0] >= 3


@pytest.mark.slow
def test_the_rendered_camera_honours_occlusions():
    scene = TargetScene(CONFIG.camera)
    scene.place(2.0)
    image = ImageRgba8U(CONFIG.camera.width, CONFIG.camera.height)
    image.mutable_data[:] = scene.render()
    f = faults(occlusions=[[PERIOD, PERIOD]], marker_occlusions=[
        MarkerOcclusion(2 * PERIOD, PERIOD, [0, 1, 2])])
    detector = MarkerDetector(CONFIG.camera, dataclasses.replace(
        CONFIG.detector, region_of_interest=False), faults=f)
    context = detector.CreateDefaultContext()
    detector.color_image.FixValue(context, image)
    simulator = Simulator(detector, context)
    seen = []
    for k in range(4):
        simulator.AdvanceTo(k * PERIOD + 1e-9)
        seen.append(detector.num_markers.Eval(context)[0])
    assert seen == [4.0, 0.0, 1.0, 4.0]
