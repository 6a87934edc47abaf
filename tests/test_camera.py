"""The eye-in-hand camera: intrinsics, configuration errors, the rendered frame {C}."""

import dataclasses
import math
import os

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydrake.geometry import kHasRenderEngineGl
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from dt2c_drake.config import ConfigError
from dt2c_drake.markers import marker_layout, marker_meshes
from dt2c_drake.models import add_robot, add_target
from dt2c_drake.perception.camera_model import (
    CameraConfig,
    Roi,
    camera_info,
    fov_y_rad,
    region_camera_info,
)
from dt2c_drake.perception.config import vision_config
from dt2c_drake.perception.projection import project_points
from dt2c_drake.sim.camera import add_eye_in_hand_camera
from dt2c_drake.sim.scene import TargetScene


def small_camera(renderer: str = "vtk") -> CameraConfig:
    return dataclasses.replace(vision_config().camera, width=320, height=200, renderer=renderer)


def test_intrinsics_follow_the_horizontal_fov():
    config = CameraConfig(width=848, height=480, fov_x_deg=90.0, rate_hz=30.0, near_m=0.05,
                          far_m=30.0)
    K = camera_info(config).intrinsic_matrix()
    assert K[0, 0] == pytest.approx(424.0)  # (w / 2) / tan(45 deg)
    assert K[1, 1] == pytest.approx(K[0, 0])
    assert K[0, 2] == pytest.approx(423.5) and K[1, 2] == pytest.approx(239.5)
    assert math.degrees(fov_y_rad(config)) == pytest.approx(
        2 * math.degrees(math.atan(240 / 424)))


def test_project_default_is_a_d455_like_colour_camera():
    camera = vision_config().camera
    assert camera.fov_x_deg == pytest.approx(90.0)
    assert camera.rate_hz == pytest.approx(30.0)
    assert camera.width / camera.height > 1.5


@pytest.mark.parametrize("change, key", [
    ({"width": 0}, "width"),
    ({"fov_x_deg": 180.0}, "fov_x_deg"),
    ({"rate_hz": -1.0}, "rate_hz"),
    ({"near_m": 2.0, "far_m": 1.0}, "near_m"),
    ({"renderer": "ogre"}, "renderer"),
])
def test_bad_camera_config_is_a_clear_error(change, key):
    with pytest.raises(ConfigError, match=key):
        camera_info(dataclasses.replace(vision_config().camera, **change))


def robot_and_target() -> tuple:
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    add_robot(plant)
    add_target(plant)
    plant.Finalize()
    return builder, plant, scene_graph


def test_camera_adds_the_renderer_and_connects_itself():
    builder, plant, scene_graph = robot_and_target()
    sensor = add_eye_in_hand_camera(builder, plant, scene_graph, small_camera())
    assert scene_graph.RendererCount() == 1
    assert sensor.get_name() == "eye_in_hand_camera"
    diagram = builder.Build()  # the query input is connected: the image can be evaluated
    context = diagram.CreateDefaultContext()
    image = sensor.color_image.Eval(sensor.GetMyContextFromRoot(context))
    assert (image.width(), image.height()) == (320, 200)


@pytest.mark.skipif(not kHasRenderEngineGl, reason="this Drake has no RenderEngineGl")
def test_gl_renderer_without_an_x_display_is_a_clear_error(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    builder, plant, scene_graph = robot_and_target()
    with pytest.raises(ConfigError, match=r"renderer 'gl'.*DISPLAY is not set"):
        add_eye_in_hand_camera(builder, plant, scene_graph, small_camera("gl"))


@pytest.mark.skipif(not kHasRenderEngineGl, reason="this Drake has no RenderEngineGl")
def test_gl_renderer_in_a_process_with_a_vtk_renderer_is_a_clear_error(monkeypatch):
    # Mesa cannot make RenderEngineGl's GLX context current after VTK's EGL one: the process
    # would die in glXMakeCurrent. (The GL renderer's own tests run in subprocesses.)
    builder, plant, scene_graph = robot_and_target()
    add_eye_in_hand_camera(builder, plant, scene_graph, small_camera("vtk"))
    monkeypatch.setenv("DISPLAY", ":9999")  # never opened: the check comes first
    builder, plant, scene_graph = robot_and_target()
    with pytest.raises(ConfigError, match="already has a 'vtk' renderer"):
        add_eye_in_hand_camera(builder, plant, scene_graph, small_camera("gl"))


def test_marker_textures_are_rgb():
    """RenderEngineGl ignores a one-channel texture (the markers would render white)."""
    for mesh in marker_meshes(marker_layout()).values():
        texture = cv2.imread(str(mesh.with_suffix(".png")), cv2.IMREAD_UNCHANGED)
        assert texture.ndim == 3 and texture.shape[2] == 3
        assert np.array_equal(texture[..., 0], texture[..., 2])  # grey levels in RGB


@pytest.fixture(scope="module")
def scene() -> TargetScene:
    return TargetScene(small_camera())


def test_rendered_image_is_rgba_of_the_configured_size(scene):
    scene.place(2.0)
    image = scene.render()
    assert image.shape == (200, 320, 4) and image.dtype == np.uint8


def test_camera_frame_is_C_looking_at_the_target(scene):
    """{T} straight ahead projects onto the white board at the image centre; a marker's
    centre is dark; the sky to the side is neither."""
    X_CT = scene.place(1.5)
    image = scene.render()
    info = camera_info(small_camera())
    uv, depth = project_points(X_CT.rotation().matrix(), X_CT.translation(),
                               np.array([[0.0, 0.0, 0.0], [-0.27, 0.17, 0.0]]), info)
    assert depth.min() > 0
    (u_T, v_T), (u_M, v_M) = np.round(uv).astype(int)
    assert abs(u_T - 159.5) < 5 and abs(v_T - 99.5) < 15  # {T} near the image centre
    assert image[v_T, u_T, :3].min() > 240                 # white board around {T}
    # Marker 0 (top left seen from the camera) has a black border: its edge is dark.
    corner_uv, _ = project_points(X_CT.rotation().matrix(), X_CT.translation(),
                                  np.array([[-0.27 - 0.09, 0.17 + 0.09, 0.0]]), info)
    u_b, v_b = np.round(corner_uv[0]).astype(int)
    assert image[v_b, u_b, :3].max() < 60
    assert u_M < u_T and v_M < v_T  # x right, y down in the image


def test_target_behind_the_camera_is_not_rendered(scene):
    scene.place(-2.0)
    image = scene.render()
    assert image[..., :3].min() > 150  # only background: no black marker pixels


def board_grey(scene: TargetScene, distance: float, view_deg: float, lateral: float
               ) -> tuple[float, float, int]:
    """(viewing angle, angle to the optical axis, grey level at {T}) of the board placed
    ``lateral`` to the camera's left and seen at ``view_deg`` from its line of sight, its
    normal turned away from the optical axis on the side of the board."""
    X_CT = scene.place(distance, -view_deg + math.degrees(math.atan2(lateral, distance)),
                       lateral)
    R, p = X_CT.rotation().matrix(), X_CT.translation()
    uv, _ = project_points(R, p, np.zeros((1, 3)), camera_info(small_camera()))
    u, v = np.round(uv[0]).astype(int)
    grey = cv2.cvtColor(scene.render(), cv2.COLOR_RGBA2GRAY)[v, u]
    return (math.degrees(math.acos(-R[:, 2] @ p / np.linalg.norm(p))),
            math.degrees(math.acos(-R[2, 2])), int(grey))


def test_a_surface_is_shaded_by_its_line_of_sight_not_by_the_optical_axis(scene):
    """The light is at the camera: the board seen at 60 degrees is as bright on the optical
    axis as 0.77 m to the side at 2.6 m, where its normal is 76.5 degrees off the axis (a
    light along the axis would shade it by cos 76.5 instead of cos 60)."""
    view, axis, on_axis = board_grey(scene, 2.6, 60.0, 0.0)
    assert view == pytest.approx(60.0, abs=1.5) and on_axis == pytest.approx(
        255 * math.cos(math.radians(view)), abs=6)
    view, axis, off_axis = board_grey(scene, 2.6, 60.0, -0.77)
    assert view == pytest.approx(60.0, abs=1.5) and axis > 75.0
    assert abs(off_axis - on_axis) <= 3


def test_sensor_noise_is_seeded_gaussian_independent_and_clipped():
    from dt2c_drake.sim.noise import SensorNoise

    image = np.full((120, 160, 4), 128, dtype=np.uint8)
    noise = SensorNoise((120, 160), 2.0, seed=3)
    a = noise(image, frame=7)
    assert a.dtype == np.uint8 and a.shape == (120, 160)
    np.testing.assert_array_equal(a, SensorNoise((120, 160), 2.0, seed=3)(image, frame=7))
    assert np.any(a != SensorNoise((120, 160), 2.0, seed=4)(image, frame=7))
    frames = np.array([noise(image, frame=k).astype(float) - 128.0 for k in range(40)])
    assert np.std(frames) == pytest.approx(2.0, rel=0.05)
    assert abs(np.mean(frames)) < 0.05
    # independent from frame to frame: consecutive frames' noise is uncorrelated
    correlations = [np.corrcoef(frames[k].ravel(), frames[k + 1].ravel())[0, 1]
                    for k in range(39)]
    assert max(np.abs(correlations)) < 0.05
    white = SensorNoise((20, 20), 5.0, seed=0)(np.full((20, 20), 255, dtype=np.uint8), 0)
    assert white.max() == 255 and white.min() < 255  # clipped, not wrapped
    with pytest.raises(ValueError, match="expected 160 x 120"):
        noise(np.zeros((100, 100), dtype=np.uint8), 0)


@pytest.mark.parametrize("roi", [Roi(100, 60, 90, 70), Roi(0, 0, 200, 120),
                                 Roi(150, 90, 170, 110), Roi(0, 0, 320, 200)])
def test_a_region_renders_the_whole_frames_pixels(scene, roi):
    """``roi_image`` is the whole frame's region: the same pixels, but for a few at the
    region's edge (VTK's FXAA reads across it) and, rarely, one grey level (the moved
    projection rounds differently)."""
    scene.place(1.2, 25.0, 0.1)
    whole = scene.render()
    region = scene.render(roi)
    assert region.shape == (roi.height, roi.width, 4)
    crop = whole[roi.y0:roi.y0 + roi.height, roi.x0:roi.x0 + roi.width]
    assert crop[..., :3].min() < 60  # a marker's border is in every region tested
    diff = np.abs(region.astype(int) - crop.astype(int)).max(axis=2)
    inner = diff[24:-24, 24:-24]  # away from the edge
    assert inner.max() <= 1 and np.mean(inner > 0) < 0.005
    assert np.count_nonzero(diff) < 2 * (roi.width + roi.height)  # under one ring of edge pixels


def test_a_region_without_the_principal_point_is_a_clear_error(scene):
    info = camera_info(small_camera())  # principal point (159.5, 99.5)
    with pytest.raises(ValueError, match="principal point"):
        region_camera_info(info, Roi(170, 0, 100, 100))
    with pytest.raises(ValueError, match="not inside"):
        region_camera_info(info, Roi(100, 50, 300, 100))
    with pytest.raises(ValueError, match="principal point"):
        scene.render(Roi(0, 0, 100, 100))


@given(u=st.floats(-50.0, 400.0), v=st.floats(-50.0, 300.0), w=st.floats(0.0, 400.0),
       h=st.floats(0.0, 300.0))
def test_roi_around_contains_its_box_and_the_principal_point(u, v, w, h):
    info = camera_info(small_camera())
    roi = Roi.around(u, v, u + w, v + h, info)
    region = region_camera_info(info, roi)  # valid: inside the image, principal point inside
    assert region.focal_x() == info.focal_x()
    assert roi.x0 <= max(u, 0.0) and roi.y0 <= max(v, 0.0)
    assert roi.x0 + roi.width >= min(u + w, info.width())
    assert roi.y0 + roi.height >= min(v + h, info.height())
    assert Roi.from_vector(roi.as_vector()) == roi


@pytest.mark.parametrize("preset, expected", [(None, "0"), ("3", "3")])
def test_llvmpipe_renders_in_the_calling_thread_unless_told_otherwise(monkeypatch, preset,
                                                                      expected):
    if preset is None:
        monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    else:
        monkeypatch.setenv("LP_NUM_THREADS", preset)
    builder, plant, scene_graph = robot_and_target()
    add_eye_in_hand_camera(builder, plant, scene_graph, small_camera())
    assert os.environ["LP_NUM_THREADS"] == expected
