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
from pydrake.systems.framework import (
    Context,
    DiagramBuilder,
    LeafSystem,
    OutputPort,
)
from pydrake.systems.sensors import CameraInfo, ImageRgba8U

from dt2c_drake.config import ConfigError
from dt2c_drake.markers import MarkerLayout
from dt2c_drake.models import CAMERA_FRAME
from dt2c_drake.perception.camera_model import CameraConfig, Roi, camera_info, region_camera_info
from dt2c_drake.perception.config import VisionConfig
from dt2c_drake.perception.detector import (
    DETECTOR_SYSTEM_NAME,
    FrameFaultModel,
    MarkerDetector,
    TargetSensing,
)
from dt2c_drake.sim.noise import sensor_noise
from dt2c_drake.sim.projected import ProjectedMarkerDetector

# The rendered image, or marker corners projected from ground truth (sim/projected.py).
CAMERA_MODES = ("rendered", "projected")
CAMERA_SYSTEM_NAME = "eye_in_hand_camera"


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
    # control loop: rendered in the calling thread, the dynamic scenario runs at 1.59x and
    # 1.63x real time against 1.49x and 1.36x with two threads, on 1.1 cores instead of 1.2
    # (interleaved single runs; docs/performance.md, "Renderer threads"). Read when Mesa
    # makes its first context, i.e. after this; a value already in the environment is kept.
    os.environ.setdefault("LP_NUM_THREADS", "0")
    if renderer == "vtk":
        # EGL renders headless (no X display); GLX fails here.
        return MakeRenderEngineVtk(RenderEngineVtkParams(backend="EGL", lights=[SCENE_LIGHT]))
    return MakeRenderEngineGl(RenderEngineGlParams(lights=[SCENE_LIGHT]))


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
    :class:`dt2c_drake.perception.detector.MarkerDetector`."""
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


def add_target_sensing(builder: DiagramBuilder, mode: str, config: VisionConfig, *,
                       X_WC: OutputPort, X_WT: OutputPort,
                       plant: MultibodyPlant | None = None,
                       scene_graph: SceneGraph | None = None,
                       layout: MarkerLayout | None = None,
                       faults: FrameFaultModel | None = None) -> TargetSensing:
    """Adds the target sensing of camera ``mode`` ("rendered": camera + MarkerDetector, needs
    ``plant`` and ``scene_graph``; "projected": ProjectedMarkerDetector on the ground-truth
    ports ``X_WC``, ``X_WT``), named ``marker_detector``. Both have the same outputs; both
    apply ``faults`` to their frames (:class:`TargetSensing`)."""
    if mode == "rendered":
        if plant is None or scene_graph is None:
            raise ValueError("add_target_sensing: the rendered camera needs plant and "
                             "scene_graph")
        camera = add_eye_in_hand_camera(builder, plant, scene_graph, config.camera)
        detector = builder.AddNamedSystem(DETECTOR_SYSTEM_NAME, MarkerDetector(
            config.camera, config.detector, layout,
            noise=sensor_noise(config.camera, config.projected.seed), faults=faults))
        builder.Connect(camera.color_image, detector.color_image)
        builder.Connect(camera.roi_image, detector.roi_image)
        builder.Connect(detector.roi, camera.roi)
    elif mode == "projected":
        detector = builder.AddNamedSystem(DETECTOR_SYSTEM_NAME, ProjectedMarkerDetector(
            config.camera, config.projected, config.detector, layout, faults))
        builder.Connect(X_WC, detector.X_WC)
        builder.Connect(X_WT, detector.X_WT)
    else:
        raise ValueError(f"add_target_sensing: mode must be one of {CAMERA_MODES}, got "
                         f"{mode!r}")
    return detector
