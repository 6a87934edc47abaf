"""The eye-in-hand colour camera: a D455-like pinhole camera rendered by Drake.

:func:`camera_info` is the one place the intrinsics are computed from a :class:`CameraConfig`;
the rendered camera, the detector and the projected-camera mode all use it (never retype
intrinsics). The camera is attached to {C} (``CAMERA_FRAME``): its frame is x right, y down,
z forward, the same convention as Drake's render cameras and as OpenCV.

:class:`EyeInHandCamera` renders the colour image through SceneGraph's query object when an
output is pulled: only the detector's camera-rate event evaluates it, so the scene is rendered
once per camera frame (connect nothing else to it). Besides the whole frame (``color_image``)
it renders a region of interest of that frame alone (``roi_image``, the region :class:`Roi`
on its ``roi`` input): the same camera with its principal point moved into the region
(:func:`region_camera_info`). That gives the whole frame's pixels there, but for a few near
the region's edge (VTK's FXAA pass reads across it) and rare one-grey-level differences
(``tests/test_camera.py``); the markers found in a region and their corners are the whole
frame's, to float32 rounding (``dt2c bench vision``, both renderers). It costs what its
pixels cost (VTK here: 14.6 ms for the 848 x 480 frame, 3.3 ms for a 250 x 180 region).
Drake's cameras need the principal point strictly inside the image, so a region always
contains it (:meth:`Roi.around`).

The scene is lit by a point light at the camera (``SCENE_LIGHT``): a surface's shading
depends on its angle to its line of sight, not on where it is in the image.

Two of Drake's renderers (``CameraConfig.renderer``): ``vtk`` (default; RenderEngineVtk on
EGL, headless) and ``gl`` (RenderEngineGl: it needs an X display, e.g. Xvfb on a headless
machine). On this machine's software rasteriser (llvmpipe, on its two threads) a whole
848 x 480 frame of the target cost 14-17 ms with VTK and 1.5-3.7 ms with GL alone, about 17
and 7 ms in the simulation loop (measured): VTK's colour pipeline runs a full-screen FXAA
pass, which pydrake cannot turn off. With the regions of interest, rendered in the calling
thread (``_make_render_engine``), the two renderers run the scenarios about as fast. Both
image pixel (i, j) along the same ray (``RENDERED_PIXEL_OFFSET_PX``); GL's
edges are aliased, VTK's smoothed, which gives the same corner and pose errors out to 4.75 m
and worse corners at 6 m straight on (``dt2c bench vision --renderer gl``: 1.4 against
0.4 px RMS). One process renders with one of them only (their OpenGL contexts conflict: see
``_make_render_engine``).
"""

import dataclasses
import math
import os

from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    FrameId,
    LightParameter,
    MakeRenderEngineGl,
    MakeRenderEngineVtk,
    QueryObject,
    RenderCameraCore,
    RenderEngine,
    RenderEngineGlParams,
    RenderEngineVtkParams,
    SceneGraph,
    kHasRenderEngineGl,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageRgba8U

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


# The scene's one light, for both renderers: a white point light at the camera's centre with no
# fall-off, so that a matte surface is shaded by the cosine of the angle between its normal and
# its line of sight to the camera, wherever it is in the image. Drake's default light is
# directional along the camera's z axis: it shades by the angle to the optical axis instead,
# and a board away from the image centre turned dark (seen at 60 deg from 0.77 m off the axis
# at 2.6 m: its angle to the axis 76.5 deg, 60 grey levels against 128 on the axis; two markers
# found, none at 65 deg; with this light 128 levels and four markers, as on the axis; measured).
# On the optical axis the two lights render the same images.
SCENE_LIGHT = LightParameter(type="point", frame="camera", position=[0.0, 0.0, 0.0],
                             attenuation_values=[1.0, 0.0, 0.0], intensity=1.0)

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
    # Mesa's llvmpipe (the OpenGL of a machine without a GPU, as here; a GPU driver ignores
    # this) rasterises in a thread per core by default. For the small regions of interest
    # the hand-offs cost more than they save, and those threads share the caches with the
    # control loop: rendered in the calling thread, the dynamic scenario ran 1.59x and 1.63x
    # real time against 1.49x and 1.36x, on 1.1 cores instead of 1.2 (interleaved runs,
    # 2026-12-15). Read when Mesa makes its first context, i.e. after this; a value already
    # in the environment is kept.
    os.environ.setdefault("LP_NUM_THREADS", "0")
    if renderer == "vtk":
        # EGL renders headless (no X display); GLX fails here.
        return MakeRenderEngineVtk(RenderEngineVtkParams(backend="EGL", lights=[SCENE_LIGHT]))
    return MakeRenderEngineGl(RenderEngineGlParams(lights=[SCENE_LIGHT]))


@dataclasses.dataclass(frozen=True)
class Roi:
    """A region of interest of the image: the pixels [x0, x0 + width) x [y0, y0 + height)."""

    x0: int
    y0: int
    width: int
    height: int

    @classmethod
    def whole(cls, info: CameraInfo) -> "Roi":
        return cls(0, 0, info.width(), info.height())

    @classmethod
    def around(cls, u_min: float, v_min: float, u_max: float, v_max: float,
               info: CameraInfo) -> "Roi":
        """The smallest region of ``info``'s image that contains the pixel box [u_min, u_max]
        x [v_min, v_max] (clipped to the image) and, strictly inside, the principal point
        (Drake's cameras need it there)."""
        cx, cy = info.center_x(), info.center_y()
        x0 = max(0, min(math.floor(u_min), math.ceil(cx) - 1))
        y0 = max(0, min(math.floor(v_min), math.ceil(cy) - 1))
        x1 = min(info.width(), max(math.ceil(u_max) + 1, math.floor(cx) + 1))
        y1 = min(info.height(), max(math.ceil(v_max) + 1, math.floor(cy) + 1))
        return cls(x0, y0, x1 - x0, y1 - y0)

    def is_whole(self, info: CameraInfo) -> bool:
        return self == Roi.whole(info)

    def fits(self, width: int, height: int) -> bool:
        """Non-empty and inside a ``width`` x ``height`` image."""
        return (self.x0 >= 0 and self.y0 >= 0 and self.width > 0 and self.height > 0
                and self.x0 + self.width <= width and self.y0 + self.height <= height)

    def as_vector(self) -> list[float]:
        return [float(self.x0), float(self.y0), float(self.width), float(self.height)]

    @classmethod
    def from_vector(cls, v: list[float]) -> "Roi":
        x0, y0, width, height = (round(x) for x in v)
        return cls(x0, y0, width, height)


def region_camera_info(info: CameraInfo, roi: Roi) -> CameraInfo:
    """The intrinsics of the camera ``info`` that images only the region ``roi`` of its
    frame: the same focal lengths, the principal point moved by (-x0, -y0). Raises
    ValueError if the region is not inside the image or does not contain the principal
    point strictly (Drake's cameras need it inside their image)."""
    cx, cy = info.center_x() - roi.x0, info.center_y() - roi.y0
    if not roi.fits(info.width(), info.height()):
        raise ValueError(f"roi {roi} is not inside the {info.width()} x {info.height()} image")
    if not (0.0 < cx < roi.width and 0.0 < cy < roi.height):
        raise ValueError(f"roi {roi} does not contain the principal point "
                         f"({info.center_x()}, {info.center_y()}) strictly")
    return CameraInfo(roi.width, roi.height, info.focal_x(), info.focal_y(), cx, cy)


class EyeInHandCamera(LeafSystem):
    """The colour camera fixed to the frame ``X_PC`` of the SceneGraph frame ``parent``.

    Input ``query_object`` (SceneGraph's); ``roi`` (4) = [x0, y0, width, height] (a
    :class:`Roi`; needed only by ``roi_image``). Outputs, rendered when pulled (see the module
    docstring): ``color_image`` (ImageRgba8U, the whole frame) and ``roi_image`` (ImageRgba8U
    of the region ``roi``: the whole frame's pixels in it)."""

    def __init__(self, renderer_name: str, config: CameraConfig, parent: FrameId,
                 X_PC: RigidTransform) -> None:
        super().__init__()
        self.info = camera_info(config)
        self._renderer_name = renderer_name
        self._clipping = ClippingRange(config.near_m, config.far_m)
        self._parent = parent
        self._X_PC = X_PC
        self._whole = self._camera(self.info)
        self.query_object = self.DeclareAbstractInputPort(
            "query_object", AbstractValue.Make(QueryObject()))
        self.roi = self.DeclareVectorInputPort("roi", 4)
        image = AbstractValue.Make(ImageRgba8U(self.info.width(), self.info.height()))
        self.color_image = self.DeclareAbstractOutputPort(
            "color_image", lambda: image.Clone(), self._calc_color_image)
        self.roi_image = self.DeclareAbstractOutputPort(
            "roi_image", lambda: image.Clone(), self._calc_roi_image)

    def _camera(self, info: CameraInfo) -> ColorRenderCamera:
        return ColorRenderCamera(RenderCameraCore(self._renderer_name, info, self._clipping,
                                                  RigidTransform()), show_window=False)

    def _render(self, context: Context, camera: ColorRenderCamera) -> ImageRgba8U:
        return self.query_object.Eval(context).RenderColorImage(camera, self._parent, self._X_PC)

    def _calc_color_image(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self._render(context, self._whole))

    def _calc_roi_image(self, context: Context, output: AbstractValue) -> None:
        roi = Roi.from_vector(self.roi.Eval(context).tolist())
        output.set_value(self._render(context, self._camera(region_camera_info(self.info, roi))))


def add_eye_in_hand_camera(builder: DiagramBuilder, plant: MultibodyPlant,
                           scene_graph: SceneGraph, config: CameraConfig) -> EyeInHandCamera:
    """Adds the renderer ``config.renderer`` (once per SceneGraph) and the colour camera
    fixed to {C}, named ``eye_in_hand_camera``; connects its query input. Returns the camera;
    its ``color_image`` and ``roi_image`` outputs feed
    :class:`dt2c_drake.vision.MarkerDetector`."""
    config.validate()
    name = f"dt2c_{config.renderer}"
    if not scene_graph.HasRenderer(name):
        scene_graph.AddRenderer(name, _make_render_engine(config.renderer))
    frame_C = plant.GetFrameByName(CAMERA_FRAME)
    camera = builder.AddNamedSystem(CAMERA_SYSTEM_NAME, EyeInHandCamera(
        name, config, plant.GetBodyFrameIdOrThrow(frame_C.body().index()),
        frame_C.GetFixedPoseInBodyFrame()))
    builder.Connect(scene_graph.get_query_output_port(), camera.query_object)
    return camera
