"""The eye-in-hand colour camera: a D455-like pinhole camera rendered by Drake.

:func:`camera_info` is the one place the intrinsics are computed from a :class:`CameraConfig`;
the rendered camera, the detector and the projected-camera mode all use it (never retype
intrinsics). The camera is attached to {C} (``CAMERA_FRAME``): Drake's RgbdSensor sensor frame
is x right, y down, z forward, the same convention as {C} and as OpenCV.

Only the colour image is used. RgbdSensor's constructor also needs a depth camera; its depth
ports are left unconnected and are never evaluated, so depth is never rendered. The colour
port is pulled: only the detector's camera-rate periodic event evaluates it, so the scene is
rendered once per camera frame (connect nothing else to it).

Two of Drake's renderers (``CameraConfig.renderer``): ``vtk`` (default; RenderEngineVtk on
EGL, headless) and ``gl`` (RenderEngineGl: it needs an X display, e.g. Xvfb on a headless
machine). On this machine's software rasteriser (llvmpipe) an 848 x 480 frame of the target
costs 14-17 ms with VTK and 1.5-3.7 ms with GL alone, about 17 and 7 ms in the simulation
loop (measured): VTK's colour pipeline runs a full-screen FXAA pass, which pydrake cannot
turn off. Both image pixel (i, j) along the same ray (``RENDERED_PIXEL_OFFSET_PX``); GL's
edges are aliased, VTK's smoothed, which gives the same corner and pose errors out to 4.75 m
and worse corners at 6 m straight on (``dt2c bench vision --renderer gl``: 1.4 against
0.4 px RMS). One process renders with one of them only (their OpenGL contexts conflict: see
``_make_render_engine``).
"""

import dataclasses
import math
import os

from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineGl,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngine,
    RenderEngineGlParams,
    RenderEngineVtkParams,
    SceneGraph,
    kHasRenderEngineGl,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from dt2c_drake.config import ConfigError
from dt2c_drake.models import CAMERA_FRAME

RENDERERS = ("vtk", "gl")
CAMERA_SYSTEM_NAME = "eye_in_hand_camera"

# Drake's renderers image pixel (i, j) along the ray through the OpenCV pixel coordinate
# (i + 0.5, j + 0.5) of camera_info()'s intrinsics (measured, both renderers: rendered
# marker edges sit 0.5 px up-left of their projections, at every distance, both axes, mean
# over 12 poses -0.47 / -0.52 px with VTK, -0.47 / -0.52 px with GL; fitted scale 1.000).
# The rendered-image detector adds this to the detected corners.
RENDERED_PIXEL_OFFSET_PX = 0.5


@dataclasses.dataclass
class CameraConfig:
    """Resolution, horizontal field of view, frame rate and clipping of the colour camera.

    The project's values are in ``dt2c_drake/data/vision.yaml`` (``vision_config().camera``
    in :mod:`dt2c_drake.vision`); the NaN / zero defaults make a missing value fail loudly.
    """

    width: int = 0
    height: int = 0
    fov_x_deg: float = math.nan  # horizontal field of view
    rate_hz: float = math.nan
    near_m: float = math.nan
    far_m: float = math.nan
    # Rendered camera: sigma of the Gaussian sensor noise added to each grey level (0: none).
    noise_sigma: float = 0.0
    renderer: str = dataclasses.field(default="vtk", metadata={"choices": RENDERERS})

    def validate(self, source: str = "camera") -> None:
        if self.width <= 0 or self.height <= 0:
            raise ConfigError(f"{source}: width and height must be positive, got "
                              f"{self.width} x {self.height}")
        if not 0.0 < self.fov_x_deg < 180.0:
            raise ConfigError(f"{source}: fov_x_deg must be in (0, 180), got {self.fov_x_deg}")
        if not self.rate_hz > 0.0:
            raise ConfigError(f"{source}: rate_hz must be positive, got {self.rate_hz}")
        if not self.noise_sigma >= 0.0:
            raise ConfigError(f"{source}: noise_sigma must be >= 0, got {self.noise_sigma}")
        if self.renderer not in RENDERERS:
            raise ConfigError(f"{source}: renderer must be one of {list(RENDERERS)}, got "
                              f"{self.renderer!r}")
        if not 0.0 < self.near_m < self.far_m:
            raise ConfigError(f"{source}: need 0 < near_m < far_m, got near_m {self.near_m}, "
                              f"far_m {self.far_m}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


def fov_y_rad(config: CameraConfig) -> float:
    """The vertical field of view (CameraInfo takes it) of square pixels with ``fov_x_deg``."""
    return 2.0 * math.atan(math.tan(math.radians(config.fov_x_deg) / 2.0)
                           * config.height / config.width)


def camera_info(config: CameraConfig) -> CameraInfo:
    """The camera's intrinsics: fx = fy = (width / 2) / tan(fov_x / 2), principal point at
    ((w - 1) / 2, (h - 1) / 2), no distortion (Drake's CameraInfo convention)."""
    config.validate()
    return CameraInfo(config.width, config.height, fov_y_rad(config))


# The renderers this process has made. VTK's EGL context and RenderEngineGl's GLX context
# cannot share a process (measured: GL after VTK dies in glXMakeCurrent with BadAccess and
# exits the process; VTK after GL fails eglMakeCurrent at every frame).
_RENDERERS_MADE: set[str] = set()


def _make_render_engine(renderer: str) -> RenderEngine:
    if renderer == "gl":
        if not kHasRenderEngineGl:
            raise ConfigError("camera.renderer 'gl': this build of Drake has no "
                              "RenderEngineGl (use 'vtk')")
        if not os.environ.get("DISPLAY"):
            raise ConfigError("camera.renderer 'gl': Drake's RenderEngineGl needs an X "
                              "display and DISPLAY is not set (headless: start Xvfb, e.g. "
                              "'Xvfb :99 &' and 'export DISPLAY=:99'; or use renderer 'vtk')")
    other = _RENDERERS_MADE - {renderer}
    if other:
        raise ConfigError(f"camera.renderer {renderer!r}: this process already has a "
                          f"{other.pop()!r} renderer, and the two renderers' OpenGL contexts "
                          "cannot share a process (run them in separate processes)")
    _RENDERERS_MADE.add(renderer)
    if renderer == "vtk":
        # EGL renders headless (no X display); GLX fails here.
        return MakeRenderEngineVtk(RenderEngineVtkParams(backend="EGL"))
    return MakeRenderEngineGl(RenderEngineGlParams())


def add_eye_in_hand_camera(builder: DiagramBuilder, plant: MultibodyPlant,
                           scene_graph: SceneGraph, config: CameraConfig) -> RgbdSensor:
    """Adds the renderer ``config.renderer`` (once per SceneGraph) and the colour camera
    fixed to {C}, named ``eye_in_hand_camera``; connects its geometry query input. Returns
    the sensor; its ``color_image`` output (ImageRgba8U) feeds
    :class:`dt2c_drake.vision.MarkerDetector`."""
    config.validate()
    name = f"dt2c_{config.renderer}"
    if not scene_graph.HasRenderer(name):
        scene_graph.AddRenderer(name, _make_render_engine(config.renderer))
    frame_C = plant.GetFrameByName(CAMERA_FRAME)
    core = RenderCameraCore(name, camera_info(config),
                            ClippingRange(config.near_m, config.far_m), RigidTransform())
    sensor = builder.AddNamedSystem(CAMERA_SYSTEM_NAME, RgbdSensor(
        plant.GetBodyFrameIdOrThrow(frame_C.body().index()),
        frame_C.GetFixedPoseInBodyFrame(),
        ColorRenderCamera(core, show_window=False),
        DepthRenderCamera(core, DepthRange(config.near_m, config.far_m))))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor
